//! Perception: a camera image in, labelled boxes with scores and one mask per detection out.
//!
//! [`Detector`] is the one interface the session and the scene code use. The built-in
//! implementation, [`ssd::SsdDetector`], runs the real SSD-MobileNetV2 (Open Images V4 head, from
//! `../shared/models/ssd_oidv4.onnx`) through ONNX Runtime: [`image`] resizes and normalises,
//! the model gives raw box encodings and class logits, [`anchors`] generates the SSD anchors and
//! decodes the boxes, [`nms`] keeps the best box per object and class. A box detector's mask is
//! its box ([`MaskKind::Box`]); a segmenter (a SAM or OWL-ViT ONNX file named in
//! [`config::PerceptionConfig`]) plugs in behind the same trait with [`MaskKind::Segmentation`].
//!
//! ONNX Runtime is not linked at build time: [`runtime`] (crate `noir-onnx`, shared with the
//! learning crate's encoders) finds `libonnxruntime.so` (from
//! `$NOIR_ONNXRUNTIME`, then `build/onnxruntime.env` written by `scripts/setup`, then the config)
//! and loads it once per process. Every failure — a missing library or model, an image that is not
//! a PNG, a model whose inputs or outputs are not the expected shape — is a [`PerceptionError`]
//! naming the file, never a panic.
//!
//! Masks from depth, for a real robot known only through its RGB-D camera: [`geometry`] is the
//! camera as ROS has it (intrinsics, extrinsics, pixel → base-frame point), [`depth_noise`] what
//! a real depth camera does to the simulator's exact depth, and [`tabletop`] the class-agnostic
//! segmentation of what stands on a table (docs/perception.md, "Masks from depth").

pub mod anchors;
pub mod config;
pub mod depth_noise;
pub mod geometry;
pub mod labels;
pub mod nms;
pub mod ros_camera;
pub mod ssd;
pub mod tabletop;

// Shared with the image encoders of `noir-learn`: one ONNX Runtime per process.
pub use noir_onnx::{OnnxError, image, runtime};

use std::fmt;
use std::path::PathBuf;

use serde::Serialize;
use thiserror::Error;

pub use config::{DetectorKind, PerceptionConfig};
pub use noir_onnx::RgbImage;
pub use ssd::SsdDetector;

/// An axis-aligned box in the pixel coordinates of the image given to [`Detector::detect`]:
/// `0 <= x_min_px <= x_max_px <= width_px`, same for y (pixel edges, not centres: a box over the
/// whole image is `0, 0, width_px, height_px`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BoxPx {
    pub x_min_px: f32,
    pub y_min_px: f32,
    pub x_max_px: f32,
    pub y_max_px: f32,
}

impl BoxPx {
    pub fn width_px(&self) -> f32 {
        self.x_max_px - self.x_min_px
    }

    pub fn height_px(&self) -> f32 {
        self.y_max_px - self.y_min_px
    }

    pub fn area_px2(&self) -> f32 {
        self.width_px().max(0.0) * self.height_px().max(0.0)
    }
}

/// Whether a detector's masks follow the object's outline or are its box.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum MaskKind {
    /// Every mask is exactly its detection's box (a box-only detector such as SSD).
    Box,
    /// Masks follow the object (a segmenter such as SAM).
    Segmentation,
}

/// A binary mask over the whole input image, row-major: the layout
/// [`crate::stimulus::scene::RawObject::inside`] takes, so a detection can become a scene object.
#[derive(Clone, PartialEq, Eq)]
pub struct Mask {
    pub width_px: u32,
    pub height_px: u32,
    /// `width_px * height_px` values, row-major: whether the pixel belongs to the object.
    pub inside: Vec<bool>,
}

impl Mask {
    /// The pixels whose centres lie inside `bbox` (so a box-shaped mask has exactly the pixels a
    /// renderer would fill for that box).
    pub fn from_box(width_px: u32, height_px: u32, bbox: &BoxPx) -> Mask {
        let (w, h) = (width_px as usize, height_px as usize);
        let mut inside = vec![false; w * h];
        // Pixel `i` has its centre at i + 0.5: inside when x_min <= i + 0.5 < x_max.
        let first = |min_px: f32, n: usize| ((min_px - 0.5).ceil().max(0.0) as usize).min(n);
        let end = |max_px: f32, n: usize| ((max_px - 0.5).ceil().max(0.0) as usize).min(n);
        let (x0, x1) = (first(bbox.x_min_px, w), end(bbox.x_max_px, w));
        let (y0, y1) = (first(bbox.y_min_px, h), end(bbox.y_max_px, h));
        if x0 < x1 {
            for row in inside.chunks_exact_mut(w).take(y1).skip(y0) {
                row[x0..x1].fill(true);
            }
        }
        Mask {
            width_px,
            height_px,
            inside,
        }
    }

    /// How many pixels are inside.
    pub fn area_px(&self) -> usize {
        self.inside.iter().filter(|&&v| v).count()
    }
}

impl fmt::Debug for Mask {
    // The pixels would flood any log; their count says enough.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Mask")
            .field("width_px", &self.width_px)
            .field("height_px", &self.height_px)
            .field("area_px", &self.area_px())
            .finish()
    }
}

/// One detected object.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Detection {
    /// The class name from the model's label map (e.g. "Coffee cup").
    pub label: String,
    /// Index into the label map (0 is the background class and never reported).
    pub class_id: usize,
    /// Confidence in [0, 1] (for SSD, the sigmoid of the class logit).
    pub score: f32,
    pub bbox_px: BoxPx,
    /// Which pixels belong to the object; see [`Detector::mask_kind`]. Left out of JSON.
    #[serde(skip)]
    pub mask: Mask,
}

/// Anything that finds objects in an image: SSD boxes today, a SAM or OWL-ViT model later.
///
/// `detect` takes `&mut self` because an ONNX Runtime session is run mutably; share a detector
/// between tasks behind a mutex, or give each its own.
pub trait Detector: Send + fmt::Debug {
    /// A short name for logs and reports ("ssd-mobilenet-v2 (ssd_oidv4.onnx)").
    fn name(&self) -> &str;
    /// Whether the masks are boxes or outlines.
    fn mask_kind(&self) -> MaskKind;
    /// The detections in `image`, best score first, at most the configured number, each with a
    /// mask of the image's size.
    fn detect(&mut self, image: &RgbImage) -> Result<Vec<Detection>, PerceptionError>;
}

/// The detector `config` names, loaded and checked.
pub fn open_detector(config: &PerceptionConfig) -> Result<Box<dyn Detector>, PerceptionError> {
    config.validate()?;
    match config.detector {
        DetectorKind::SsdMobilenetV2 => Ok(Box::new(SsdDetector::open(config)?)),
        // The hook: a SAM / OWL-ViT implementation of `Detector` goes here, reading
        // `config.model` (and `config.queries` for OWL-ViT's text prompts).
        kind @ (DetectorKind::OwlVit | DetectorKind::Sam) => Err(PerceptionError::NotBuiltIn {
            kind: kind.as_str(),
            model: config.model.clone().unwrap_or_default(),
        }),
    }
}

/// Why perception could not run. Every variant names the file or key concerned.
#[derive(Debug, Error)]
pub enum PerceptionError {
    /// The runtime library or an image (see [`OnnxError`]).
    #[error(transparent)]
    Onnx(#[from] OnnxError),
    /// A depth image, its camera or the tabletop segmentation's parameters.
    #[error(transparent)]
    Depth(#[from] geometry::DepthError),
    #[error("model file {path} not found ({hint})")]
    ModelNotFound { path: PathBuf, hint: String },
    #[error("cannot load the ONNX model {path}: {source}")]
    ModelLoad { path: PathBuf, source: ort::Error },
    #[error(
        "ONNX model {path} does not fit the {detector} detector: {what} is {got}, expected {expected}"
    )]
    ModelShape {
        path: PathBuf,
        detector: &'static str,
        what: String,
        got: String,
        expected: String,
    },
    #[error("running the ONNX model {path} failed: {source}")]
    Inference { path: PathBuf, source: ort::Error },
    #[error("cannot read the label map {path}: {source}")]
    LabelsRead {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("label map {path} has {got} labels but the model {model} has {expected} classes")]
    LabelsCount {
        path: PathBuf,
        model: PathBuf,
        got: usize,
        expected: usize,
    },
    #[error("perception config key `{key}`: {problem}")]
    Config { key: String, problem: String },
    #[error(
        "perception config: detector `{kind}` (model {model}) has no implementation built in yet; implement `Detector` for it in server/src/perception and add it to `open_detector`"
    )]
    NotBuiltIn { kind: &'static str, model: PathBuf },
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_mask_takes_pixels_whose_centres_are_inside() {
        let bbox = BoxPx {
            x_min_px: 0.6,
            y_min_px: 1.0,
            x_max_px: 2.5,
            y_max_px: 2.6,
        };
        let mask = Mask::from_box(4, 3, &bbox);
        // Columns 1 (centre 1.5) and 2 (2.5 is not < 2.5, so out); rows 1 (1.5) and 2 (2.5).
        let expected = [
            false, false, false, false, //
            false, true, false, false, //
            false, true, false, false,
        ];
        assert_eq!(mask.inside, expected);
        assert_eq!(mask.area_px(), 2);
    }

    #[test]
    fn box_mask_clips_to_the_image_and_survives_nonsense() {
        let whole = BoxPx {
            x_min_px: -10.0,
            y_min_px: -10.0,
            x_max_px: 100.0,
            y_max_px: 100.0,
        };
        assert_eq!(Mask::from_box(5, 4, &whole).area_px(), 20);
        let inverted = BoxPx {
            x_min_px: 3.0,
            y_min_px: 3.0,
            x_max_px: 1.0,
            y_max_px: 1.0,
        };
        assert_eq!(Mask::from_box(5, 4, &inverted).area_px(), 0);
        let nan = BoxPx {
            x_min_px: f32::NAN,
            y_min_px: 0.0,
            x_max_px: f32::NAN,
            y_max_px: 4.0,
        };
        assert_eq!(Mask::from_box(5, 4, &nan).area_px(), 0);
        assert_eq!(Mask::from_box(0, 0, &whole).area_px(), 0);
    }
}
