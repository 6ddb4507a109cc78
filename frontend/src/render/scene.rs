//! What one frame shows, and its layout in device pixels. Sizes are given in CSS pixels so a
//! stimulus looks the same on any screen; the renderer scales them by `devicePixelRatio`.

/// A colour as CSS writes it: sRGB-encoded components in [0, 1].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Srgb {
    pub r: f64,
    pub g: f64,
    pub b: f64,
}

impl Srgb {
    pub const WHITE: Srgb = Srgb {
        r: 1.0,
        g: 1.0,
        b: 1.0,
    };
    /// CSS `rgb(128 128 128)`.
    pub const MID_GREY: Srgb = Srgb {
        r: 128.0 / 255.0,
        g: 128.0 / 255.0,
        b: 128.0 / 255.0,
    };

    /// The components a render target expects: linear light for an sRGB-format target (the GPU
    /// encodes on write), the sRGB values themselves for a plain UNORM target.
    pub fn for_target(self, target_is_srgb: bool) -> [f64; 3] {
        if target_is_srgb {
            [
                srgb_to_linear(self.r),
                srgb_to_linear(self.g),
                srgb_to_linear(self.b),
            ]
        } else {
            [self.r, self.g, self.b]
        }
    }
}

/// The sRGB transfer function, inverted: encoded component in [0, 1] to linear light.
pub fn srgb_to_linear(encoded: f64) -> f64 {
    let c = encoded.clamp(0.0, 1.0);
    if c <= 0.040_45 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

/// A fixation cross at the centre of the canvas.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fixation {
    /// Length of each bar, end to end, CSS px.
    pub size_css_px: f64,
    /// Width of each bar, CSS px.
    pub thickness_css_px: f64,
    pub color: Srgb,
}

/// Everything one frame shows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scene {
    pub background: Srgb,
    pub fixation: Option<Fixation>,
}

impl Default for Scene {
    /// Mid-grey with a white 40 × 4 CSS px fixation cross (about 1 cm on a nominal 96 dpi
    /// screen, roughly 1° of visual angle at 60 cm).
    fn default() -> Self {
        Self {
            background: Srgb::MID_GREY,
            fixation: Some(Fixation {
                size_css_px: 40.0,
                thickness_css_px: 4.0,
                color: Srgb::WHITE,
            }),
        }
    }
}

/// An axis-aligned rectangle in device pixels, origin at the top-left of the canvas.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RectPx {
    pub x: u32,
    pub y: u32,
    pub width: u32,
    pub height: u32,
}

/// The cross's horizontal and vertical bars on a `width_px` × `height_px` canvas at
/// `device_pixel_ratio`, snapped to whole device pixels (at least one pixel thick).
pub fn fixation_rects(
    fixation: &Fixation,
    width_px: u32,
    height_px: u32,
    device_pixel_ratio: f64,
) -> [RectPx; 2] {
    let to_px = |css: f64| -> u32 {
        let px = (css * device_pixel_ratio).round();
        if px.is_finite() && px >= 1.0 {
            px.min(f64::from(u32::MAX)) as u32
        } else {
            1
        }
    };
    let size = to_px(fixation.size_css_px);
    let thickness = to_px(fixation.thickness_css_px);
    // Centre each bar; a bar larger than the canvas is clipped to it.
    let span = |len: u32, total: u32| -> (u32, u32) {
        let len = len.min(total);
        ((total - len) / 2, len)
    };
    let (hx, hw) = span(size, width_px);
    let (hy, hh) = span(thickness, height_px);
    let (vx, vw) = span(thickness, width_px);
    let (vy, vh) = span(size, height_px);
    [
        RectPx {
            x: hx,
            y: hy,
            width: hw,
            height: hh,
        },
        RectPx {
            x: vx,
            y: vy,
            width: vw,
            height: vh,
        },
    ]
}

/// Size of the shader's uniform block, bytes (see `shaders/fixation.wgsl`).
pub const UNIFORM_BYTES: usize = 64;

/// The uniform block of `shaders/fixation.wgsl`: viewport size, the two bars, the colour, as
/// little-endian f32 (the layout WGSL gives `vec4<f32>` fields and arrays).
pub fn uniform_bytes(
    width_px: u32,
    height_px: u32,
    rects: &[RectPx; 2],
    color: [f64; 3],
) -> [u8; UNIFORM_BYTES] {
    let [h, v] = rects;
    let values: [f32; 16] = [
        width_px as f32,
        height_px as f32,
        0.0,
        0.0,
        h.x as f32,
        h.y as f32,
        h.width as f32,
        h.height as f32,
        v.x as f32,
        v.y as f32,
        v.width as f32,
        v.height as f32,
        color[0] as f32,
        color[1] as f32,
        color[2] as f32,
        1.0,
    ];
    let mut bytes = [0u8; UNIFORM_BYTES];
    for (chunk, value) in bytes.chunks_exact_mut(4).zip(values) {
        chunk.copy_from_slice(&value.to_le_bytes());
    }
    bytes
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn srgb_decoding_matches_the_standard() {
        assert_eq!(srgb_to_linear(0.0), 0.0);
        assert!((srgb_to_linear(1.0) - 1.0).abs() < 1e-12);
        assert!((srgb_to_linear(0.5) - 0.214_041).abs() < 1e-6);
        assert!((srgb_to_linear(0.04) - 0.04 / 12.92).abs() < 1e-12);
        assert_eq!(Srgb::MID_GREY.for_target(false), [128.0 / 255.0; 3]);
        assert!((Srgb::MID_GREY.for_target(true)[0] - 0.215_861).abs() < 1e-6);
    }

    #[test]
    fn the_cross_keeps_its_css_size_at_any_pixel_ratio() {
        let r = |x, y, width, height| RectPx {
            x,
            y,
            width,
            height,
        };
        let fixation = Scene::default().fixation.unwrap();
        let bars = fixation_rects(&fixation, 1280, 720, 1.0);
        assert_eq!(bars, [r(620, 358, 40, 4), r(638, 340, 4, 40)]);
        // Same CSS size on a 2x screen: twice the device pixels, still centred.
        let bars = fixation_rects(&fixation, 2560, 1440, 2.0);
        assert_eq!(bars, [r(1240, 716, 80, 8), r(1276, 680, 8, 80)]);
    }

    #[test]
    fn tiny_and_degenerate_canvases_do_not_overflow() {
        let fixation = Fixation {
            size_css_px: 24.0,
            thickness_css_px: 0.1,
            color: Srgb::WHITE,
        };
        let [h, v] = fixation_rects(&fixation, 10, 7, 1.0);
        assert_eq!(
            h,
            RectPx {
                x: 0,
                y: 3,
                width: 10,
                height: 1
            }
        );
        assert_eq!(
            v,
            RectPx {
                x: 4,
                y: 0,
                width: 1,
                height: 7
            }
        );
        let [h, _] = fixation_rects(&fixation, 0, 0, f64::NAN);
        assert_eq!((h.width, h.height), (0, 0));
    }

    #[test]
    fn uniform_layout() {
        let rects = [
            RectPx {
                x: 1,
                y: 2,
                width: 3,
                height: 4,
            },
            RectPx {
                x: 5,
                y: 6,
                width: 7,
                height: 8,
            },
        ];
        let bytes = uniform_bytes(640, 480, &rects, [0.25, 0.5, 1.0]);
        let f = |i: usize| {
            f32::from_le_bytes([
                bytes[4 * i],
                bytes[4 * i + 1],
                bytes[4 * i + 2],
                bytes[4 * i + 3],
            ])
        };
        assert_eq!((f(0), f(1)), (640.0, 480.0));
        assert_eq!((f(4), f(7), f(8), f(11)), (1.0, 4.0, 5.0, 8.0));
        assert_eq!((f(12), f(13), f(14), f(15)), (0.25, 0.5, 1.0, 1.0));
    }
}
