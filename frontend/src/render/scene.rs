//! What one frame shows, and its layout in device pixels (pure: tested natively). Sizes are given in CSS pixels so a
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

/// The most flicker targets one frame modulates (the shader's intensity array).
pub const MAX_TARGETS: usize = 16;

/// What fills the canvas under the overlays.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Layer {
    /// Background colour only.
    Plain,
    /// The scene image (`width_px` × `height_px`), letterboxed, with its masks.
    Scene { width_px: u32, height_px: u32 },
    /// A `cols` × `rows` grid of full cells, target k in cell k (row-major): the photodiode
    /// test pattern.
    Pattern { cols: u32, rows: u32 },
}

/// The cursor over the scene image: x, y, z as fractions (see the protocol's `CursorPosition`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CursorOverlay {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub color: Srgb,
}

/// Everything one frame shows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scene<'a> {
    pub background: Srgb,
    /// What a mask blends towards at intensity 1.
    pub flicker: Srgb,
    /// Modulation depth of masks over the image, [0, 1] (the pattern always uses full depth).
    pub contrast: f64,
    pub layer: Layer,
    /// Intensity of each target this frame, [0, 1]; at most [`MAX_TARGETS`] are used.
    pub intensities: &'a [f32],
    pub fixation: Option<Fixation>,
    pub cursor: Option<CursorOverlay>,
}

impl Scene<'_> {
    /// Mid-grey with a white 40 × 4 CSS px fixation cross (about 1 cm on a nominal 96 dpi
    /// screen, roughly 1° of visual angle at 60 cm).
    pub const FIXATION: Fixation = Fixation {
        size_css_px: 40.0,
        thickness_css_px: 4.0,
        color: Srgb::WHITE,
    };

    pub fn plain(background: Srgb) -> Scene<'static> {
        Scene {
            background,
            flicker: Srgb::WHITE,
            contrast: 1.0,
            layer: Layer::Plain,
            intensities: &[],
            fixation: None,
            cursor: None,
        }
    }
}

impl Scene<'_> {
    /// Nothing but the background colour.
    pub fn is_plain(&self) -> bool {
        matches!(self.layer, Layer::Plain) && self.fixation.is_none() && self.cursor.is_none()
    }
}

/// Most pixels the canvas's backing store gets on a software rasterizer (SwiftShader, llvmpipe:
/// a lab PC or CI machine without a GPU), 480 × 270. Such a rasterizer spends its frame time per
/// shaded pixel, and keeping 60 Hz matters more than sharpness: the browser scales the canvas up
/// to the window, and text is in the DOM at full resolution. Measured on SwiftShader here: a
/// 960 × 540 backing store held 21 frames per second with 4 flickering masks, 480 × 270 held 60.
pub const SOFTWARE_MAX_BACKING_PX: f64 = 480.0 * 270.0;

/// Most pixels with a real GPU: 4K.
pub const HARDWARE_MAX_BACKING_PX: f64 = 3840.0 * 2160.0;

/// Backing-store pixels per CSS pixel for a canvas of this CSS size: the device pixel ratio,
/// reduced so the backing store holds at most `max_px` pixels.
pub fn backing_ratio(css_width: f64, css_height: f64, device_pixel_ratio: f64, max_px: f64) -> f64 {
    let dpr = if device_pixel_ratio.is_finite() && device_pixel_ratio > 0.0 {
        device_pixel_ratio
    } else {
        1.0
    };
    let full_px = css_width * css_height * dpr * dpr;
    if full_px.is_finite() && full_px > max_px {
        dpr * (max_px / full_px).sqrt()
    } else {
        dpr
    }
}

/// The part of the canvas the shader must run on (x, y, w, h in device px): everything for a
/// pattern, else the union of the image with its gauge and cursor, and the fixation cross.
pub fn drawn_rect(
    scene: &Scene<'_>,
    width_px: u32,
    height_px: u32,
    device_pixel_ratio: f64,
) -> [u32; 4] {
    let full = [0, 0, width_px, height_px];
    let mut rects: [Option<[f32; 4]>; 3] = [None; 3];
    match scene.layer {
        Layer::Plain => {}
        Layer::Pattern { .. } => return full,
        Layer::Scene {
            width_px: iw,
            height_px: ih,
        } => {
            let image = image_rect(iw, ih, width_px, height_px);
            rects[0] = Some(image);
            if scene.cursor.is_some() {
                let r = (CURSOR_RADIUS_CSS_PX * device_pixel_ratio) as f32 + 1.0;
                let g = gauge_rect(image, width_px);
                // Image and gauge, grown by the cursor's radius (it may sit on the image edge).
                rects[1] = Some([
                    image[0] - r,
                    image[1] - r,
                    g[0] + g[2] - image[0] + 2.0 * r,
                    image[3] + 2.0 * r,
                ]);
            }
        }
    }
    if let Some(fixation) = &scene.fixation {
        let [h, v] = fixation_rects(fixation, width_px, height_px, device_pixel_ratio);
        rects[2] = Some([h.x as f32, v.y as f32, h.width as f32, v.height as f32]);
    }
    let (mut x0, mut y0, mut x1, mut y1) = (f32::MAX, f32::MAX, f32::MIN, f32::MIN);
    for [x, y, w, h] in rects.into_iter().flatten() {
        x0 = x0.min(x);
        y0 = y0.min(y);
        x1 = x1.max(x + w);
        y1 = y1.max(y + h);
    }
    if x1 <= x0 || y1 <= y0 {
        return [0, 0, 0, 0];
    }
    let clamp_x = |v: f32| v.floor().clamp(0.0, width_px as f32) as u32;
    let clamp_y = |v: f32| v.floor().clamp(0.0, height_px as f32) as u32;
    let (ax, ay) = (clamp_x(x0), clamp_y(y0));
    let (bx, by) = (clamp_x(x1.ceil()), clamp_y(y1.ceil()));
    [ax, ay, bx.saturating_sub(ax), by.saturating_sub(ay)]
}

/// Cursor disc radius, CSS px.
pub const CURSOR_RADIUS_CSS_PX: f64 = 14.0;

/// The image's rectangle (x, y, w, h in device px): as large as fits in the canvas with a 4 %
/// margin and room on the right for the z gauge, centred, aspect kept.
pub fn image_rect(image_w: u32, image_h: u32, canvas_w: u32, canvas_h: u32) -> [f32; 4] {
    let (cw, ch) = (f64::from(canvas_w), f64::from(canvas_h));
    let (avail_w, avail_h) = (cw * 0.86, ch * 0.92);
    let (iw, ih) = (f64::from(image_w.max(1)), f64::from(image_h.max(1)));
    let scale = (avail_w / iw).min(avail_h / ih);
    let (w, h) = ((iw * scale).floor(), (ih * scale).floor());
    let x = ((cw - w) / 2.0).floor();
    let y = ((ch - h) / 2.0).floor();
    [x as f32, y as f32, w as f32, h as f32]
}

/// The z gauge: a bar right of the image, 3 % of the canvas wide, as tall as the image.
pub fn gauge_rect(image: [f32; 4], canvas_w: u32) -> [f32; 4] {
    let w = (canvas_w as f32 * 0.03).max(6.0);
    [image[0] + image[2] + w * 0.8, image[1], w, image[3]]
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

/// Size of the shader's uniform block, bytes: 16 `vec4<f32>` (see `shaders/stimulus.wgsl`).
pub const UNIFORM_BYTES: usize = 256;

/// The uniform block of `shaders/stimulus.wgsl` for `scene` on a `width_px` × `height_px`
/// target, as little-endian f32. Writes into a fixed array: nothing is allocated per frame.
pub fn uniform_bytes(
    scene: &Scene<'_>,
    width_px: u32,
    height_px: u32,
    device_pixel_ratio: f64,
    target_is_srgb: bool,
) -> [u8; UNIFORM_BYTES] {
    let mut v = [0f32; UNIFORM_BYTES / 4];
    let rgb = |c: Srgb| c.for_target(target_is_srgb).map(|x| x as f32);
    let n_targets = scene.intensities.len().min(MAX_TARGETS);
    let (mode, image, grid) = match scene.layer {
        Layer::Plain => (0.0, [0.0; 4], [1.0, 1.0]),
        Layer::Scene {
            width_px: iw,
            height_px: ih,
        } => (1.0, image_rect(iw, ih, width_px, height_px), [1.0, 1.0]),
        Layer::Pattern { cols, rows } => (2.0, [0.0; 4], [cols.max(1) as f32, rows.max(1) as f32]),
    };
    v[0..4].copy_from_slice(&[width_px as f32, height_px as f32, mode, n_targets as f32]);
    v[4..8].copy_from_slice(&image);
    let [r, g, b] = rgb(scene.background);
    v[8..12].copy_from_slice(&[r, g, b, scene.contrast.clamp(0.0, 1.0) as f32]);
    let [r, g, b] = rgb(scene.flicker);
    v[12..16].copy_from_slice(&[r, g, b, 0.0]);
    if let (Some(cursor), Layer::Scene { .. }) = (scene.cursor, scene.layer) {
        let radius = (CURSOR_RADIUS_CSS_PX * device_pixel_ratio) as f32;
        let x = image[0] + image[2] * cursor.x.clamp(0.0, 1.0) as f32;
        let y = image[1] + image[3] * cursor.y.clamp(0.0, 1.0) as f32;
        v[16..20].copy_from_slice(&[x, y, radius, 1.0]);
        let [r, g, b] = rgb(cursor.color);
        v[20..24].copy_from_slice(&[r, g, b, 1.0]);
        v[24..28].copy_from_slice(&gauge_rect(image, width_px));
        v[28..32].copy_from_slice(&[cursor.z.clamp(0.0, 1.0) as f32, 1.0, 0.0, 0.0]);
    }
    if let Some(fixation) = &scene.fixation {
        let [h, vbar] = fixation_rects(fixation, width_px, height_px, device_pixel_ratio);
        let rect = |r: RectPx| [r.x as f32, r.y as f32, r.width as f32, r.height as f32];
        v[32..36].copy_from_slice(&rect(h));
        v[36..40].copy_from_slice(&rect(vbar));
        let [r, g, b] = rgb(fixation.color);
        v[40..44].copy_from_slice(&[r, g, b, 1.0]);
    }
    v[44..46].copy_from_slice(&grid);
    for (slot, &level) in v[48..64].iter_mut().zip(&scene.intensities[..n_targets]) {
        *slot = level.clamp(0.0, 1.0);
    }
    let mut bytes = [0u8; UNIFORM_BYTES];
    for (chunk, value) in bytes.chunks_exact_mut(4).zip(v) {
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
        let fixation = Scene::FIXATION;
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

    fn floats(bytes: &[u8; UNIFORM_BYTES]) -> Vec<f32> {
        bytes
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect()
    }

    #[test]
    fn uniform_layout_for_a_flickering_scene_with_a_cursor() {
        let intensities = [1.0, 0.0, 0.25, 2.0];
        let scene = Scene {
            background: Srgb {
                r: 0.0,
                g: 0.0,
                b: 0.0,
            },
            flicker: Srgb::WHITE,
            contrast: 0.8,
            layer: Layer::Scene {
                width_px: 640,
                height_px: 480,
            },
            intensities: &intensities,
            fixation: None,
            cursor: Some(CursorOverlay {
                x: 0.5,
                y: 0.0,
                z: 0.3,
                color: Srgb::WHITE,
            }),
        };
        let f = floats(&uniform_bytes(&scene, 1000, 800, 1.0, false));
        assert_eq!(&f[0..4], &[1000.0, 800.0, 1.0, 4.0]);
        // 640x480 into 860x736: width-limited, scale 1.344.
        assert_eq!(&f[4..8], &[70.0, 77.0, 860.0, 645.0][..]);
        assert!((f[11] - 0.8).abs() < 1e-6, "contrast");
        assert_eq!(
            (f[16], f[17], f[19]),
            (500.0, 77.0, 1.0),
            "cursor at image x 0.5"
        );
        assert!((f[28] - 0.3).abs() < 1e-6 && f[29] == 1.0, "gauge");
        assert_eq!(f[43], 0.0, "no fixation");
        assert_eq!(&f[48..52], &[1.0, 0.0, 0.25, 1.0], "clamped intensities");
        assert_eq!(&f[52..64], &[0.0; 12][..]);
    }

    #[test]
    fn pattern_grid_and_target_cap() {
        let intensities = [0.5f32; 20];
        let scene = Scene {
            layer: Layer::Pattern { cols: 2, rows: 2 },
            intensities: &intensities,
            ..Scene::plain(Srgb::WHITE)
        };
        let f = floats(&uniform_bytes(&scene, 640, 480, 2.0, false));
        assert_eq!((f[2], f[3]), (2.0, MAX_TARGETS as f32));
        assert_eq!((f[44], f[45]), (2.0, 2.0));
        assert_eq!(f[19], 0.0, "no cursor outside a scene");
    }

    #[test]
    fn only_what_can_change_is_shaded() {
        let scene = Scene {
            layer: Layer::Scene {
                width_px: 640,
                height_px: 480,
            },
            ..Scene::plain(Srgb::WHITE)
        };
        assert_eq!(drawn_rect(&scene, 1000, 800, 1.0), [70, 77, 860, 645]);
        let with_cursor = Scene {
            cursor: Some(CursorOverlay {
                x: 0.0,
                y: 0.0,
                z: 0.0,
                color: Srgb::WHITE,
            }),
            ..scene
        };
        let [x, y, w, h] = drawn_rect(&with_cursor, 1000, 800, 1.0);
        assert!(
            x < 70 && y < 77 && x + w > 930 && y + h > 722,
            "{x} {y} {w} {h}"
        );
        let pattern = Scene {
            layer: Layer::Pattern { cols: 2, rows: 2 },
            ..Scene::plain(Srgb::WHITE)
        };
        assert_eq!(drawn_rect(&pattern, 1000, 800, 1.0), [0, 0, 1000, 800]);
        let cross = Scene {
            fixation: Some(Scene::FIXATION),
            ..Scene::plain(Srgb::WHITE)
        };
        assert_eq!(drawn_rect(&cross, 1280, 720, 1.0), [620, 340, 40, 40]);
    }

    #[test]
    fn backing_store_is_capped() {
        let max = 960.0 * 540.0;
        assert_eq!(backing_ratio(800.0, 600.0, 1.0, max), 1.0);
        let r = backing_ratio(1920.0, 1080.0, 1.0, max);
        assert!((r - 0.5).abs() < 1e-12, "{r}");
        let r = backing_ratio(1920.0, 1080.0, 2.0, max);
        assert!((r - 0.5).abs() < 1e-12, "{r}");
        assert_eq!(backing_ratio(10.0, 10.0, f64::NAN, max), 1.0);
        assert_eq!(
            backing_ratio(1920.0, 1080.0, 2.0, HARDWARE_MAX_BACKING_PX),
            2.0
        );
        assert!(Scene::plain(Srgb::WHITE).is_plain());
    }

    #[test]
    fn image_rect_is_centred_and_keeps_aspect() {
        let [x, y, w, h] = image_rect(640, 480, 1920, 1080);
        assert!((w / h - 640.0 / 480.0).abs() < 0.01);
        assert!(((1920.0 - w) / 2.0 - x).abs() <= 1.0 && ((1080.0 - h) / 2.0 - y).abs() <= 1.0);
        assert!(h <= 1080.0 * 0.92);
    }
}
