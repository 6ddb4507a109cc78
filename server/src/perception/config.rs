//! The `[perception]` configuration: which detector, its model files, the ONNX Runtime library,
//! and the decoding thresholds.
//!
//! ```toml
//! [perception]
//! # "ssd_mobilenet_v2" (built in), or "owl_vit" / "sam": a user-supplied ONNX file in `model`
//! # (the hook for the paper's open-vocabulary detector and segmenter).
//! detector = "ssd_mobilenet_v2"
//! # Default: ssd_oidv4.onnx in the models folder ($NOIR_MODELS_DIR, else ../shared/models beside
//! # the repository, else build/models from scripts/fetch-models: docs/models.md). A relative path
//! # is taken from the working directory.
//! model = "../shared/models/ssd_oidv4.onnx"
//! # Default: labelmap.txt beside the model.
//! labels = "../shared/models/labelmap.txt"
//! # libonnxruntime.so, used when neither $NOIR_ONNXRUNTIME nor build/onnxruntime.env names one.
//! onnxruntime = "/opt/onnxruntime/lib/libonnxruntime.so"
//! score_min = 0.3
//! iou_max = 0.5
//! max_detections = 20
//! intra_threads = 2
//! # OWL-ViT only: the text queries, one class each.
//! queries = ["cup", "bowl"]
//! ```

use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::PerceptionError;

pub use noir_onnx::ENV_MODELS_DIR;
/// The SSD model's file name in the models folder.
pub const SSD_MODEL_FILE: &str = "ssd_oidv4.onnx";
/// The label map's file name beside a model.
pub const LABELS_FILE: &str = "labelmap.txt";

/// Which implementation of [`super::Detector`] to open.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DetectorKind {
    /// SSD-MobileNetV2 with raw box encodings and class logits (built in).
    SsdMobilenetV2,
    /// OWL-ViT: text-queried open-vocabulary boxes (hook, no implementation yet).
    OwlVit,
    /// Segment Anything: masks for prompted boxes (hook, no implementation yet).
    Sam,
}

impl DetectorKind {
    /// The name used in the config.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::SsdMobilenetV2 => "ssd_mobilenet_v2",
            Self::OwlVit => "owl_vit",
            Self::Sam => "sam",
        }
    }
}

/// The `[perception]` table. Every key is optional; see the module docs for the defaults.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PerceptionConfig {
    pub detector: DetectorKind,
    /// The ONNX model file; `None`: [`SSD_MODEL_FILE`] in [`models_dir`].
    pub model: Option<PathBuf>,
    /// The label map; `None`: [`LABELS_FILE`] beside the model.
    pub labels: Option<PathBuf>,
    /// `libonnxruntime.so`, the last place [`super::runtime::locate`] looks.
    pub onnxruntime: Option<PathBuf>,
    /// Detections scoring below this are dropped, in [0, 1].
    pub score_min: f32,
    /// Non-maximum suppression: a box overlapping a better one of its class by more than this
    /// intersection-over-union is dropped, in (0, 1].
    pub iou_max: f32,
    /// At most this many detections an image, best first.
    pub max_detections: usize,
    /// ONNX Runtime's threads within one operator (the machine is shared: keep it small).
    pub intra_threads: usize,
    /// OWL-ViT's text queries.
    pub queries: Vec<String>,
}

impl Default for PerceptionConfig {
    fn default() -> Self {
        Self {
            detector: DetectorKind::SsdMobilenetV2,
            model: None,
            labels: None,
            onnxruntime: None,
            score_min: 0.3,
            iou_max: 0.5,
            max_detections: 20,
            intra_threads: 2,
            queries: Vec::new(),
        }
    }
}

impl PerceptionConfig {
    /// The `[perception]` table of a TOML document (other tables are ignored, so it can be the
    /// server's config file); no table gives the defaults.
    pub fn from_toml(text: &str, origin: &Path) -> Result<Self, PerceptionError> {
        let bad = |problem: String| PerceptionError::Config {
            key: "perception".into(),
            problem: format!("in {}: {problem}", origin.display()),
        };
        let mut doc: toml::Table = toml::from_str(text).map_err(|e| bad(e.to_string()))?;
        let config = match doc.remove("perception") {
            None => Self::default(),
            Some(table) => table
                .try_into()
                .map_err(|e: toml::de::Error| bad(e.to_string()))?,
        };
        config.validate()?;
        Ok(config)
    }

    /// [`Self::from_toml`] of a file.
    pub fn from_file(path: &Path) -> Result<Self, PerceptionError> {
        let text = std::fs::read_to_string(path).map_err(|e| PerceptionError::Config {
            key: "perception".into(),
            problem: format!("cannot read {}: {e}", path.display()),
        })?;
        Self::from_toml(&text, path)
    }

    /// Ranges of the numeric keys.
    pub fn validate(&self) -> Result<(), PerceptionError> {
        let bad = |key: &str, problem: String| {
            Err(PerceptionError::Config {
                key: format!("perception.{key}"),
                problem,
            })
        };
        if !(0.0..=1.0).contains(&self.score_min) {
            return bad("score_min", format!("{} is not in [0, 1]", self.score_min));
        }
        if !(self.iou_max > 0.0 && self.iou_max <= 1.0) {
            return bad("iou_max", format!("{} is not in (0, 1]", self.iou_max));
        }
        if self.max_detections == 0 {
            return bad("max_detections", "must be at least 1".into());
        }
        if self.intra_threads == 0 {
            return bad("intra_threads", "must be at least 1".into());
        }
        Ok(())
    }

    /// The model file: the configured one, else [`SSD_MODEL_FILE`] in [`models_dir`].
    pub fn model_path(&self) -> PathBuf {
        match &self.model {
            Some(p) => p.clone(),
            None => models_dir().join(SSD_MODEL_FILE),
        }
    }

    /// The label map: the configured one, else [`LABELS_FILE`] beside the model.
    pub fn labels_path(&self) -> PathBuf {
        match &self.labels {
            Some(p) => p.clone(),
            None => {
                let model = self.model_path();
                model.parent().unwrap_or(Path::new(".")).join(LABELS_FILE)
            }
        }
    }
}

pub use noir_onnx::{models_dir, workspace_root};

/// How to get a missing model file, for error messages.
pub fn model_hint(path: &Path) -> String {
    noir_onnx::model_hint(path, "perception.model")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_and_a_table() {
        let c = PerceptionConfig::from_toml("[server]\nport = 1\n", Path::new("x.toml")).unwrap();
        assert_eq!(c, PerceptionConfig::default());
        let c = PerceptionConfig::from_toml(
            "[perception]\ndetector = \"owl_vit\"\nmodel = \"owl.onnx\"\nqueries = [\"cup\"]\nscore_min = 0.1\n",
            Path::new("x.toml"),
        )
        .unwrap();
        assert_eq!(c.detector, DetectorKind::OwlVit);
        assert_eq!(c.labels_path(), Path::new("labelmap.txt"));
        assert_eq!(c.queries, ["cup"]);
    }

    #[test]
    fn bad_keys_are_named() {
        let err =
            PerceptionConfig::from_toml("[perception]\nscore_mn = 0.1\n", Path::new("x.toml"))
                .unwrap_err()
                .to_string();
        assert!(err.contains("score_mn") && err.contains("x.toml"), "{err}");
        let err = PerceptionConfig::from_toml("[perception]\niou_max = 0\n", Path::new("x.toml"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("perception.iou_max"), "{err}");
        let c = PerceptionConfig {
            score_min: f32::NAN,
            ..PerceptionConfig::default()
        };
        assert!(c.validate().is_err());
    }
}
