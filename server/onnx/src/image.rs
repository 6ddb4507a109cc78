//! Images for the detectors: 8-bit RGB in memory, read from PNG, and resized into a model's
//! planar float input.

use std::io::Read as _;
use std::path::Path;

use crate::OnnxError;

/// PNG images above this many pixels are refused before decoding (a 64-megapixel camera frame is
/// far beyond anything the detectors use, and the decoder would allocate for it first).
pub const MAX_PIXELS: u64 = 64 * 1024 * 1024;

/// An 8-bit RGB image, row-major, 3 bytes a pixel (the layout of
/// `noir-server`'s `stimulus::scene::RawScene::rgb`).
#[derive(Clone, PartialEq, Eq)]
pub struct RgbImage {
    width_px: u32,
    height_px: u32,
    rgb: Vec<u8>,
}

impl std::fmt::Debug for RgbImage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RgbImage")
            .field("width_px", &self.width_px)
            .field("height_px", &self.height_px)
            .finish_non_exhaustive()
    }
}

impl RgbImage {
    /// Wrap `rgb` (`width_px * height_px * 3` bytes, row-major); a buffer of another length is an
    /// error.
    pub fn new(width_px: u32, height_px: u32, rgb: Vec<u8>) -> Result<Self, OnnxError> {
        let expected = width_px as usize * height_px as usize * 3;
        if rgb.len() != expected {
            return Err(OnnxError::ImageBuffer {
                got: rgb.len(),
                expected,
                width_px,
                height_px,
            });
        }
        Ok(Self {
            width_px,
            height_px,
            rgb,
        })
    }

    pub fn width_px(&self) -> u32 {
        self.width_px
    }

    pub fn height_px(&self) -> u32 {
        self.height_px
    }

    /// `width_px * height_px * 3` bytes, row-major RGB.
    pub fn rgb(&self) -> &[u8] {
        &self.rgb
    }

    /// Read a PNG file (any colour type and bit depth: palette and grey are expanded, 16-bit
    /// is reduced to 8, alpha is dropped).
    pub fn read_png(path: &Path) -> Result<Self, OnnxError> {
        let mut bytes = Vec::new();
        std::fs::File::open(path)
            .and_then(|mut f| f.read_to_end(&mut bytes))
            .map_err(|source| OnnxError::ImageRead {
                path: path.to_path_buf(),
                source,
            })?;
        Self::decode_png(&bytes, path)
    }

    /// Decode PNG bytes; `path` only names the image in errors.
    pub fn decode_png(bytes: &[u8], path: &Path) -> Result<Self, OnnxError> {
        let bad = |detail: String| OnnxError::ImageDecode {
            path: path.to_path_buf(),
            detail,
        };
        if !bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
            let what = if bytes.starts_with(&[0xff, 0xd8, 0xff]) {
                "a JPEG file; only PNG is supported, convert it first"
            } else if bytes.is_empty() {
                "an empty file"
            } else {
                "no PNG signature in its first 8 bytes"
            };
            return Err(bad(what.to_owned()));
        }
        let mut decoder = png::Decoder::new(bytes);
        decoder.set_transformations(png::Transformations::normalize_to_color8());
        let mut reader = decoder.read_info().map_err(|e| bad(e.to_string()))?;
        let (width_px, height_px) = {
            let info = reader.info();
            (info.width, info.height)
        };
        let n_pixels = u64::from(width_px) * u64::from(height_px);
        if n_pixels == 0 || n_pixels > MAX_PIXELS {
            return Err(bad(format!(
                "{width_px}×{height_px} pixels (at least 1 and at most {MAX_PIXELS} allowed)"
            )));
        }
        let mut buf = vec![0u8; reader.output_buffer_size()];
        let frame = reader
            .next_frame(&mut buf)
            .map_err(|e| bad(e.to_string()))?;
        buf.truncate(frame.buffer_size());
        let rgb = match frame.color_type {
            png::ColorType::Rgb => buf,
            png::ColorType::Rgba => buf
                .chunks_exact(4)
                .flat_map(|p| [p[0], p[1], p[2]])
                .collect(),
            png::ColorType::Grayscale => buf.iter().flat_map(|&g| [g, g, g]).collect(),
            png::ColorType::GrayscaleAlpha => buf
                .chunks_exact(2)
                .flat_map(|p| [p[0], p[0], p[0]])
                .collect(),
            png::ColorType::Indexed => {
                return Err(bad("palette image was not expanded".to_owned()));
            }
        };
        Self::new(width_px, height_px, rgb)
    }
}

/// Resize `image` to `width_px` × `height_px` (bilinear, pixel centres aligned as OpenCV's
/// `INTER_LINEAR` and TensorFlow's `half_pixel_centers` do; the aspect ratio is not kept, as SSD
/// was trained on stretched images) and write it planar, `(3, height_px, width_px)`, each byte
/// mapped to `scale * v + offset`.
pub fn resize_to_planar(
    image: &RgbImage,
    width_px: usize,
    height_px: usize,
    scale: f32,
    offset: f32,
) -> Vec<f32> {
    let plane = width_px * height_px;
    let mut out = vec![0.0f32; 3 * plane];
    let (src_w, src_h) = (image.width_px as usize, image.height_px as usize);
    if src_w == 0 || src_h == 0 {
        return out;
    }
    // For each output column: the two source columns and the weight of the second.
    let taps = |n_out: usize, n_src: usize| -> Vec<(usize, usize, f32)> {
        let ratio = n_src as f32 / n_out as f32;
        (0..n_out)
            .map(|i| {
                let s = ((i as f32 + 0.5) * ratio - 0.5).max(0.0);
                let i0 = (s.floor() as usize).min(n_src - 1);
                let i1 = (i0 + 1).min(n_src - 1);
                (i0, i1, s - i0 as f32)
            })
            .collect()
    };
    let xs = taps(width_px, src_w);
    let ys = taps(height_px, src_h);
    let rgb = &image.rgb;
    let stride = src_w * 3;
    for (oy, &(y0, y1, wy)) in ys.iter().enumerate() {
        let (row0, row1) = (&rgb[y0 * stride..][..stride], &rgb[y1 * stride..][..stride]);
        for (ox, &(x0, x1, wx)) in xs.iter().enumerate() {
            for c in 0..3 {
                let top =
                    f32::from(row0[x0 * 3 + c]) * (1.0 - wx) + f32::from(row0[x1 * 3 + c]) * wx;
                let bottom =
                    f32::from(row1[x0 * 3 + c]) * (1.0 - wx) + f32::from(row1[x1 * 3 + c]) * wx;
                let v = top * (1.0 - wy) + bottom * wy;
                out[c * plane + oy * width_px + ox] = scale * v + offset;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrong_buffer_is_refused() {
        assert!(matches!(
            RgbImage::new(2, 2, vec![0; 11]),
            Err(OnnxError::ImageBuffer { expected: 12, .. })
        ));
    }

    #[test]
    fn not_png_names_the_file_and_says_what_it_is() {
        let path = Path::new("photo.jpg");
        let err = RgbImage::decode_png(&[0xff, 0xd8, 0xff, 0xe0, 0, 0], path).unwrap_err();
        let text = err.to_string();
        assert!(
            text.contains("photo.jpg") && text.contains("JPEG"),
            "{text}"
        );
        let err = RgbImage::decode_png(b"\x89PNG\r\n\x1a\ngarbage", path).unwrap_err();
        assert!(matches!(err, OnnxError::ImageDecode { .. }), "{err}");
    }

    #[test]
    fn png_round_trip_with_alpha_and_grey() {
        let encode = |color: png::ColorType, data: &[u8]| {
            let mut out = Vec::new();
            let mut enc = png::Encoder::new(&mut out, 2, 1);
            enc.set_color(color);
            enc.set_depth(png::BitDepth::Eight);
            enc.write_header().unwrap().write_image_data(data).unwrap();
            out
        };
        let rgba = encode(png::ColorType::Rgba, &[1, 2, 3, 255, 4, 5, 6, 0]);
        let img = RgbImage::decode_png(&rgba, Path::new("a.png")).unwrap();
        assert_eq!(img.rgb(), &[1, 2, 3, 4, 5, 6]);
        let grey = encode(png::ColorType::Grayscale, &[7, 9]);
        let img = RgbImage::decode_png(&grey, Path::new("g.png")).unwrap();
        assert_eq!(img.rgb(), &[7, 7, 7, 9, 9, 9]);
    }

    #[test]
    fn resize_keeps_constants_and_interpolates_halfway() {
        // 2×1 image, black then white, upsampled to 4×1: half-pixel centres give 0, 1/4, 3/4, 1.
        let img = RgbImage::new(2, 1, vec![0, 0, 0, 255, 255, 255]).unwrap();
        let out = resize_to_planar(&img, 4, 1, 1.0 / 255.0, 0.0);
        let red = &out[..4];
        let expected = [0.0, 0.25, 0.75, 1.0];
        for (got, want) in red.iter().zip(expected) {
            assert!((got - want).abs() < 1e-6, "{red:?}");
        }
        // Planes: R then G then B, all equal here.
        assert_eq!(&out[..4], &out[4..8]);
        // The SSD normalisation maps 0 → -1 and 255 → 1.
        let flat = RgbImage::new(3, 3, vec![255; 27]).unwrap();
        let out = resize_to_planar(&flat, 2, 2, 2.0 / 255.0, -1.0);
        assert!(out.iter().all(|v| (v - 1.0).abs() < 1e-6));
    }
}
