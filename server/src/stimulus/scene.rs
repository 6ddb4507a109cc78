//! Scenes: an RGB image of the robot's workspace with one exact mask per selectable object,
//! stored as the PNG the participant page fetches and the [`SceneInfo`] it is told about.
//!
//! Images come from a [`SceneSource`]. Until the robot simulator's camera exists (a later
//! issue) the one source is [`Tabletop`], a table top with four objects drawn in Rust; the
//! camera will implement the same trait, so the store, the routes and the protocol stay as
//! they are.

use std::collections::BTreeMap;
use std::fmt;

use axum::body::Bytes;
use noir_protocol::SceneInfo;
use noir_protocol::stimulus::{Rle, RleError, SceneObject};
use thiserror::Error;

/// Scenes kept in memory; the oldest (never the current one) goes first beyond this.
pub const MAX_SCENES: usize = 64;

/// One object of a captured scene, before encoding: its pixels as a row-major boolean mask.
#[derive(Debug, Clone, PartialEq)]
pub struct RawObject {
    /// An id the robot knows the object by.
    pub object_id: String,
    /// What the experimenter and logs call it.
    pub label: String,
    /// `width_px * height_px` values, row-major: whether the pixel belongs to the object.
    pub inside: Vec<bool>,
}

/// A captured scene: 8-bit RGB pixels, row-major, and its objects.
#[derive(Debug, Clone, PartialEq)]
pub struct RawScene {
    pub width_px: u32,
    pub height_px: u32,
    /// `width_px * height_px * 3` bytes, row-major RGB.
    pub rgb: Vec<u8>,
    pub objects: Vec<RawObject>,
}

/// Where scene images come from: today the drawn [`Tabletop`], later the simulator's camera.
pub trait SceneSource: Send + Sync + fmt::Debug {
    /// A short name for logs ("tabletop", "sim camera").
    fn name(&self) -> &str;
    /// The scene as it is now.
    fn capture(&self) -> Result<RawScene, SceneError>;
}

/// Why a scene could not be stored or used.
#[derive(Debug, Error)]
pub enum SceneError {
    #[error("scene image is {got} bytes, expected {expected} for {width_px}×{height_px} RGB")]
    WrongImageSize {
        got: usize,
        expected: usize,
        width_px: u32,
        height_px: u32,
    },
    #[error("mask of object {object_id:?}: {source}")]
    Mask { object_id: String, source: RleError },
    #[error("cannot encode the scene as PNG: {source}")]
    Png { source: png::EncodingError },
    #[error("no scene {scene_id} on this server")]
    Unknown { scene_id: u64 },
    #[error("the {source_name} could not capture a scene: {reason}")]
    Capture { source_name: String, reason: String },
}

/// A stored scene: what the page is told, and the image it fetches.
#[derive(Debug, Clone)]
struct StoredScene {
    info: SceneInfo,
    png: Bytes,
}

/// Every scene of this server run by id (from 1), with its PNG.
#[derive(Debug, Default)]
pub struct SceneStore {
    scenes: BTreeMap<u64, StoredScene>,
    last_id: u64,
}

impl SceneStore {
    /// Encode and store `raw` as a new scene. `keep` (the current scene) is never evicted.
    pub fn insert(&mut self, raw: &RawScene, keep: Option<u64>) -> Result<SceneInfo, SceneError> {
        let scene_id = self.last_id + 1;
        let png = encode_png(raw)?;
        let mut objects = Vec::with_capacity(raw.objects.len());
        for object in &raw.objects {
            let mask =
                Rle::encode(raw.width_px, raw.height_px, &object.inside).map_err(|source| {
                    SceneError::Mask {
                        object_id: object.object_id.clone(),
                        source,
                    }
                })?;
            objects.push(SceneObject {
                object_id: object.object_id.clone(),
                label: object.label.clone(),
                mask,
            });
        }
        let info = SceneInfo {
            scene_id,
            image_url: scene_url(scene_id),
            width_px: raw.width_px,
            height_px: raw.height_px,
            objects,
        };
        info.validate().map_err(|source| SceneError::Mask {
            object_id: "(any)".into(),
            source,
        })?;
        self.last_id = scene_id;
        self.scenes.insert(
            scene_id,
            StoredScene {
                info: info.clone(),
                png: Bytes::from(png),
            },
        );
        while self.scenes.len() > MAX_SCENES {
            let Some(oldest) = self.scenes.keys().copied().find(|id| Some(*id) != keep) else {
                break;
            };
            self.scenes.remove(&oldest);
        }
        Ok(info)
    }

    pub fn info(&self, scene_id: u64) -> Option<&SceneInfo> {
        self.scenes.get(&scene_id).map(|s| &s.info)
    }

    /// The PNG bytes (a cheap clone of shared bytes).
    pub fn png(&self, scene_id: u64) -> Option<Bytes> {
        self.scenes.get(&scene_id).map(|s| s.png.clone())
    }
}

/// The same-origin path a scene's image is served at.
pub fn scene_url(scene_id: u64) -> String {
    format!("/scenes/{scene_id}.png")
}

/// The scene id in a `/scenes/{file}` path segment: "3.png" (or a bare "3").
pub fn parse_scene_file(file: &str) -> Option<u64> {
    file.strip_suffix(".png").unwrap_or(file).parse().ok()
}

fn encode_png(raw: &RawScene) -> Result<Vec<u8>, SceneError> {
    let expected = raw.width_px as usize * raw.height_px as usize * 3;
    if raw.rgb.len() != expected {
        return Err(SceneError::WrongImageSize {
            got: raw.rgb.len(),
            expected,
            width_px: raw.width_px,
            height_px: raw.height_px,
        });
    }
    let mut out = Vec::new();
    let mut encoder = png::Encoder::new(&mut out, raw.width_px, raw.height_px);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let png_err = |source| SceneError::Png { source };
    let mut writer = encoder.write_header().map_err(png_err)?;
    writer.write_image_data(&raw.rgb).map_err(png_err)?;
    writer.finish().map_err(png_err)?;
    Ok(out)
}

/// The stand-in scene source: a wooden table top seen from above and in front, with a mug, a
/// bowl, a sponge and a kettle in distinct colours, shaded as lit from the top left. Masks are
/// exactly the pixels each object is drawn on; objects do not overlap.
#[derive(Debug, Clone, Copy, Default)]
pub struct Tabletop;

/// Image size of the tabletop scene.
pub const TABLETOP_WIDTH_PX: u32 = 640;
pub const TABLETOP_HEIGHT_PX: u32 = 480;

impl SceneSource for Tabletop {
    fn name(&self) -> &str {
        "tabletop"
    }

    fn capture(&self) -> Result<RawScene, SceneError> {
        Ok(draw_tabletop())
    }
}

/// The four objects of the tabletop, each a shape that knows its pixels and their colour.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Item {
    Mug,
    Bowl,
    Sponge,
    Kettle,
}

const ITEMS: [Item; 4] = [Item::Mug, Item::Bowl, Item::Sponge, Item::Kettle];

/// Light from the top left, towards the viewer (unit vector).
const LIGHT: [f64; 3] = [-0.42, -0.52, 0.744];

fn ellipse(x: f64, y: f64, cx: f64, cy: f64, rx: f64, ry: f64) -> f64 {
    let (u, v) = ((x - cx) / rx, (y - cy) / ry);
    u * u + v * v
}

fn in_circle_ring(x: f64, y: f64, cx: f64, cy: f64, r_in: f64, r_out: f64) -> bool {
    let d2 = (x - cx).powi(2) + (y - cy).powi(2);
    d2 <= r_out * r_out && d2 >= r_in * r_in
}

/// Lambert shading of a dome (ellipsoid cap) at normalised coordinates (u, v), in [0.3, 1].
fn dome(u: f64, v: f64) -> f64 {
    let nz = (1.0 - u * u - v * v).max(0.0).sqrt();
    let lambert = (u * LIGHT[0] + v * LIGHT[1] + nz * LIGHT[2]).max(0.0);
    0.3 + 0.7 * lambert
}

/// Lambert shading across a vertical cylinder at normalised horizontal position u in [-1, 1].
fn cylinder(u: f64) -> f64 {
    let u = u.clamp(-1.0, 1.0);
    let nz = (1.0 - u * u).sqrt();
    let lambert =
        (u * LIGHT[0] + nz * LIGHT[2]).max(0.0) / (LIGHT[0].powi(2) + LIGHT[2].powi(2)).sqrt();
    0.3 + 0.7 * lambert
}

fn shade(rgb: [f64; 3], k: f64) -> [u8; 3] {
    rgb.map(|c| (c * k).round().clamp(0.0, 255.0) as u8)
}

/// A cheap deterministic hash of a pixel, in [0, 1): texture without a random generator.
fn hash01(x: u32, y: u32) -> f64 {
    let mut h = x.wrapping_mul(0x9E37_79B9) ^ y.wrapping_mul(0x85EB_CA6B);
    h ^= h >> 15;
    h = h.wrapping_mul(0x2C1B_3C6D);
    h ^= h >> 12;
    f64::from(h & 0xFFFF) / 65536.0
}

impl Item {
    fn id(self) -> &'static str {
        match self {
            Item::Mug => "mug",
            Item::Bowl => "bowl",
            Item::Sponge => "sponge",
            Item::Kettle => "kettle",
        }
    }

    fn label(self) -> &'static str {
        match self {
            Item::Mug => "red mug",
            Item::Bowl => "blue bowl",
            Item::Sponge => "yellow sponge",
            Item::Kettle => "teal kettle",
        }
    }

    /// Centre and radii of the soft shadow it casts on the table.
    fn shadow(self) -> (f64, f64, f64, f64) {
        match self {
            Item::Mug => (162.0, 212.0, 52.0, 20.0),
            Item::Bowl => (482.0, 162.0, 88.0, 40.0),
            Item::Sponge => (192.0, 402.0, 80.0, 18.0),
            Item::Kettle => (478.0, 410.0, 80.0, 26.0),
        }
    }

    fn contains(self, x: f64, y: f64) -> bool {
        match self {
            Item::Mug => {
                let body = (110.0..=190.0).contains(&x) && (110.0..=200.0).contains(&y);
                let bottom = ellipse(x, y, 150.0, 200.0, 40.0, 12.0) <= 1.0;
                let top = ellipse(x, y, 150.0, 110.0, 40.0, 12.0) <= 1.0;
                let handle = x > 188.0 && in_circle_ring(x, y, 192.0, 155.0, 17.0, 29.0);
                body || bottom || top || handle
            }
            Item::Bowl => ellipse(x, y, 470.0, 135.0, 82.0, 46.0) <= 1.0,
            Item::Sponge => {
                // A rounded rectangle: corners of radius 10.
                let (x0, x1, y0, y1, r) = (108.0, 252.0, 322.0, 396.0, 10.0);
                let cx = x.clamp(x0 + r, x1 - r);
                let cy = y.clamp(y0 + r, y1 - r);
                (x0..=x1).contains(&x)
                    && (y0..=y1).contains(&y)
                    && (x - cx).powi(2) + (y - cy).powi(2) <= r * r
            }
            Item::Kettle => {
                let body = ellipse(x, y, 462.0, 352.0, 66.0, 58.0) <= 1.0;
                let lid = ellipse(x, y, 462.0, 296.0, 34.0, 10.0) <= 1.0;
                let knob = (x - 462.0).powi(2) + (y - 283.0).powi(2) <= 64.0;
                // The spout: a band from the body's left side up to the tip at (368, 300).
                let t = ((x - 405.0) * -37.0 + (y - 345.0) * -45.0)
                    / (37.0f64.powi(2) + 45.0f64.powi(2));
                let px = 405.0 - 37.0 * t;
                let py = 345.0 - 45.0 * t;
                let half_width = 11.0 - 6.0 * t.clamp(0.0, 1.0);
                let spout = (0.0..=1.0).contains(&t)
                    && (x - px).powi(2) + (y - py).powi(2) <= half_width * half_width;
                let handle =
                    x > 505.0 && in_circle_ring(x, y, 512.0, 330.0, 30.0, 40.0) && y < 362.0;
                body || lid || knob || spout || handle
            }
        }
    }

    fn colour(self, x: f64, y: f64, px: u32, py: u32) -> [u8; 3] {
        match self {
            Item::Mug => {
                let red = [205.0, 38.0, 44.0];
                if ellipse(x, y, 150.0, 110.0, 34.0, 9.0) <= 1.0 {
                    // Coffee inside, darker towards the far rim.
                    let v = (y - 101.0) / 18.0;
                    shade([70.0, 38.0, 22.0], 0.6 + 0.4 * v.clamp(0.0, 1.0))
                } else if ellipse(x, y, 150.0, 110.0, 40.0, 12.0) <= 1.0 {
                    shade(red, 1.08)
                } else if x > 190.0 {
                    let d = ((x - 192.0).powi(2) + (y - 155.0).powi(2)).sqrt();
                    shade(red, cylinder((d - 23.0) / 6.0 * 0.8) * 0.85)
                } else {
                    shade(red, cylinder((x - 150.0) / 40.0))
                }
            }
            Item::Bowl => {
                let blue = [42.0, 92.0, 205.0];
                let inner = ellipse(x, y, 470.0, 131.0, 68.0, 34.0);
                if inner <= 1.0 {
                    // The hollow: lit on the far side, in shadow near the light's side.
                    let (u, v) = ((x - 470.0) / 68.0, (y - 131.0) / 34.0);
                    shade(
                        [205.0, 222.0, 248.0],
                        0.6 + 0.35 * dome(-u, -v) * (1.0 - 0.3 * inner),
                    )
                } else {
                    shade(blue, dome((x - 470.0) / 82.0, (y - 135.0) / 46.0) * 1.05)
                }
            }
            Item::Sponge => {
                let pores = if hash01(px, py) < 0.12 { 0.78 } else { 1.0 };
                if y < 342.0 {
                    shade([40.0, 150.0, 72.0], (0.95 - (y - 322.0) / 80.0) * pores)
                } else {
                    let k = 1.0 - 0.2 * (y - 342.0) / 54.0 - 0.08 * (x - 108.0) / 144.0;
                    shade([252.0, 218.0, 64.0], k * pores)
                }
            }
            Item::Kettle => {
                let teal = [34.0, 160.0, 150.0];
                if (x - 462.0).powi(2) + (y - 283.0).powi(2) <= 64.0 {
                    shade(
                        [40.0, 40.0, 44.0],
                        0.8 + 0.4 * dome((x - 462.0) / 8.0, (y - 283.0) / 8.0),
                    )
                } else if ellipse(x, y, 462.0, 296.0, 34.0, 10.0) <= 1.0 {
                    shade(teal, 0.75)
                } else if ellipse(x, y, 462.0, 352.0, 66.0, 58.0) <= 1.0 {
                    let (u, v) = ((x - 462.0) / 66.0, (y - 352.0) / 58.0);
                    let k = dome(u, v);
                    // A specular highlight on the upper left.
                    let spec = (-((u + 0.38).powi(2) + (v + 0.42).powi(2)) / 0.02).exp() * 120.0;
                    let base = shade(teal, k);
                    base.map(|c| (f64::from(c) + spec).round().clamp(0.0, 255.0) as u8)
                } else {
                    shade(teal, 0.7)
                }
            }
        }
    }
}

/// The table: warm wood, lighter towards the back, with faint grain and plank seams.
fn table_colour(x: f64, y: f64, px: u32, py: u32) -> [f64; 3] {
    let depth = 0.82 + 0.22 * (y / f64::from(TABLETOP_HEIGHT_PX));
    let vignette = 1.0 - 0.12 * ((x - 320.0) / 320.0).powi(2);
    let grain = 0.035 * (y * 0.21 + 4.0 * (x * 0.013).sin()).sin() + 0.02 * (hash01(px, py) - 0.5);
    let seam = if py % 120 < 2 { 0.82 } else { 1.0 };
    let k = depth * vignette * (1.0 + grain) * seam;
    [172.0 * k, 118.0 * k, 70.0 * k]
}

fn draw_tabletop() -> RawScene {
    let (w, h) = (TABLETOP_WIDTH_PX, TABLETOP_HEIGHT_PX);
    let n = w as usize * h as usize;
    let mut rgb = Vec::with_capacity(n * 3);
    let mut insides: Vec<Vec<bool>> = ITEMS.iter().map(|_| vec![false; n]).collect();
    for py in 0..h {
        for px in 0..w {
            // Sample at the pixel centre.
            let (x, y) = (f64::from(px) + 0.5, f64::from(py) + 0.5);
            let i = py as usize * w as usize + px as usize;
            let hit = ITEMS.iter().position(|item| item.contains(x, y));
            let colour = match hit {
                Some(k) => {
                    if let Some(mask) = insides.get_mut(k) {
                        mask[i] = true;
                    }
                    ITEMS[k].colour(x, y, px, py)
                }
                None => {
                    let mut c = table_colour(x, y, px, py);
                    for item in ITEMS {
                        let (cx, cy, rx, ry) = item.shadow();
                        let d = ellipse(x, y, cx, cy, rx, ry);
                        // Soft edge: full shadow inside, fading out to 1.6 radii.
                        let s = (1.0 - (d - 0.6) / 1.0).clamp(0.0, 1.0);
                        c = c.map(|v| v * (1.0 - 0.32 * s));
                    }
                    c.map(|v| v.round().clamp(0.0, 255.0) as u8)
                }
            };
            rgb.extend_from_slice(&colour);
        }
    }
    let objects = ITEMS
        .iter()
        .zip(insides)
        .map(|(item, inside)| RawObject {
            object_id: item.id().to_owned(),
            label: item.label().to_owned(),
            inside,
        })
        .collect();
    RawScene {
        width_px: w,
        height_px: h,
        rgb,
        objects,
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn tabletop_objects_are_disjoint_solid_and_coloured() {
        let raw = Tabletop.capture().unwrap();
        assert_eq!((raw.width_px, raw.height_px), (640, 480));
        let n = 640 * 480;
        // No pixel is claimed by two shapes: the drawing order never decides a mask.
        let mut n_shared = 0;
        for py in 0..480u32 {
            for px in 0..640u32 {
                let (x, y) = (f64::from(px) + 0.5, f64::from(py) + 0.5);
                if ITEMS.iter().filter(|i| i.contains(x, y)).count() > 1 {
                    n_shared += 1;
                }
            }
        }
        assert_eq!(n_shared, 0);
        let mut mean_rgb = Vec::new();
        for object in &raw.objects {
            let area = object.inside.iter().filter(|&&v| v).count();
            assert!(
                area > 3000 && area < n / 8,
                "{}: {area} px",
                object.object_id
            );
            let mut sum = [0.0f64; 3];
            for (i, _) in object.inside.iter().enumerate().filter(|(_, v)| **v) {
                for (c, total) in sum.iter_mut().enumerate() {
                    *total += f64::from(raw.rgb[i * 3 + c]);
                }
            }
            mean_rgb.push(sum.map(|s| s / area as f64));
        }
        // Distinct colours: every pair of objects differs clearly in mean colour.
        for a in 0..mean_rgb.len() {
            for b in a + 1..mean_rgb.len() {
                let d: f64 = (0..3)
                    .map(|c| (mean_rgb[a][c] - mean_rgb[b][c]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                assert!(d > 60.0, "objects {a} and {b}: {:?}", mean_rgb);
            }
        }
    }

    #[test]
    fn store_encodes_png_and_masks() {
        let mut store = SceneStore::default();
        let info = store.insert(&Tabletop.capture().unwrap(), None).unwrap();
        assert_eq!(info.scene_id, 1);
        assert_eq!(info.image_url, "/scenes/1.png");
        assert_eq!(parse_scene_file("1.png"), Some(1));
        assert_eq!(parse_scene_file("x.png"), None);
        let png_bytes = store.png(1).unwrap();
        let decoder = png::Decoder::new(std::io::Cursor::new(png_bytes.to_vec()));
        let reader = decoder.read_info().unwrap();
        assert_eq!((reader.info().width, reader.info().height), (640, 480));
        let mut labels = vec![0u8; 640 * 480];
        for (k, o) in info.objects.iter().enumerate() {
            o.mask.paint(&mut labels, k as u8 + 1).unwrap();
        }
        for (k, o) in info.objects.iter().enumerate() {
            let painted = labels.iter().filter(|&&l| l == k as u8 + 1).count() as u64;
            assert_eq!(
                painted,
                o.mask.area_px(),
                "{} overlaps another",
                o.object_id
            );
        }
    }

    #[test]
    fn store_refuses_bad_buffers_and_evicts_old_scenes() {
        let mut store = SceneStore::default();
        let bad = RawScene {
            width_px: 2,
            height_px: 2,
            rgb: vec![0; 5],
            objects: vec![],
        };
        assert!(matches!(
            store.insert(&bad, None),
            Err(SceneError::WrongImageSize { got: 5, .. })
        ));
        let small = RawScene {
            width_px: 2,
            height_px: 1,
            rgb: vec![0; 6],
            objects: vec![RawObject {
                object_id: "a".into(),
                label: "a".into(),
                inside: vec![true],
            }],
        };
        let e = store.insert(&small, None).unwrap_err();
        assert!(e.to_string().contains("\"a\""), "{e}");
        let ok = RawScene {
            objects: vec![],
            ..small
        };
        for _ in 0..MAX_SCENES + 3 {
            store.insert(&ok, Some(1)).unwrap();
        }
        assert!(store.info(1).is_some(), "the kept scene stays");
        assert!(store.info(2).is_none(), "the oldest other went");
        assert_eq!(store.scenes.len(), MAX_SCENES);
    }
}
