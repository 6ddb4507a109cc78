//! The `[learn]` configuration: the image encoder and the retrieval model's training.
//!
//! ```toml
//! [learn.encoder]
//! # Default: efficientnet_lite0.onnx in the models folder ($NOIR_MODELS_DIR, else
//! # ../shared/models beside the repository). Any ONNX image encoder (R3M, ResNet-50, DINOv2
//! # exported by the lab) plugs in with its input and output names, size and normalisation.
//! model = "../shared/models/efficientnet_lite0.onnx"
//! # The model's image input; default: its only input.
//! input = "input"
//! # The output holding one feature vector (the pooled features, not the class logits).
//! output = "features"
//! input_width_px = 224
//! input_height_px = 224
//! # Per channel (R, G, B), in 8-bit pixel units: the model sees (v - mean) / std.
//! # EfficientNet-Lite0: 127 / 128. ImageNet-normalised models (ResNet, R3M, DINOv2):
//! # mean = [123.675, 116.28, 103.53], std = [58.395, 57.12, 57.375].
//! mean = [127.0, 127.0, 127.0]
//! std = [128.0, 128.0, 128.0]
//! # libonnxruntime.so, used when neither $NOIR_ONNXRUNTIME nor build/onnxruntime.env names one.
//! onnxruntime = "/opt/onnxruntime/lib/libonnxruntime.so"
//! intra_threads = 1
//!
//! [learn.retrieval]
//! # The paper's MLP: 5 hidden layers of 1024 (ReLU), a 1024-d embedding.
//! hidden = [1024, 1024, 1024, 1024, 1024]
//! output = 1024
//! # Triplet loss margin, Adam's learning rate, triplets a batch, passes over the training set.
//! margin = 1.0
//! learning_rate = 0.001
//! batch_size = 40
//! epochs = 100
//! # Seeds the weights' initialisation and the triplet sampling: same seed, same model.
//! seed = 0
//!
//! [learn.points]
//! # One-shot skill-parameter (point) prediction: a spatial feature map from inside an ONNX
//! # backbone. Default: EfficientNet-Lite0's `add_92` (the 14×14×80 output of its fourth stage
//! # at 224×224), exposed as an extra output when the model is loaded (the file is not changed).
//! model = "../shared/models/efficientnet_lite0.onnx"
//! input = "input"
//! output = "add_92"
//! # "nchw": the output is [1, C, H, W]. "tokens": a ViT's [1, N, C] tokens, the last
//! # (input_height_px / patch_px) × (input_width_px / patch_px) of them the patch grid (DINOv2
//! # ViT-B/14: patch_px = 14, the class and register tokens come first and are skipped).
//! layout = "nchw"
//! patch_px = 14
//! input_width_px = 224
//! input_height_px = 224
//! mean = [127.0, 127.0, 127.0]
//! std = [128.0, 128.0, 128.0]
//! onnxruntime = "/opt/onnxruntime/lib/libonnxruntime.so"
//! intra_threads = 1
//! # The remembered window: window_cells × window_cells feature vectors around the point (odd).
//! window_cells = 3
//! # Refine the best cell by a parabola through its neighbours' scores (sub-cell precision).
//! refine = true
//! ```

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::LearnError;

/// The default encoder's file name in the models folder.
pub const EFFICIENTNET_LITE0_FILE: &str = "efficientnet_lite0.onnx";

/// The `[learn]` table.
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LearnConfig {
    pub encoder: EncoderConfig,
    pub retrieval: RetrievalConfig,
    pub points: PointsConfig,
}

impl LearnConfig {
    /// The `[learn]` table of a TOML document (other tables are ignored, so it can be the
    /// server's config file); no table gives the defaults.
    pub fn from_toml(text: &str, origin: &Path) -> Result<Self, LearnError> {
        let bad = |problem: String| LearnError::Config {
            key: "learn".into(),
            problem: format!("in {}: {problem}", origin.display()),
        };
        let mut doc: toml::Table = toml::from_str(text).map_err(|e| bad(e.to_string()))?;
        let config: Self = match doc.remove("learn") {
            None => Self::default(),
            Some(table) => table
                .try_into()
                .map_err(|e: toml::de::Error| bad(e.to_string()))?,
        };
        config.validate()?;
        Ok(config)
    }

    pub fn validate(&self) -> Result<(), LearnError> {
        self.encoder.validate()?;
        self.retrieval.validate()?;
        self.points.validate()
    }
}

fn bad<T>(key: &str, problem: String) -> Result<T, LearnError> {
    Err(LearnError::Config {
        key: key.to_owned(),
        problem,
    })
}

/// `[learn.encoder]`: an ONNX image encoder and how to feed it.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EncoderConfig {
    /// The ONNX file; `None`: [`EFFICIENTNET_LITE0_FILE`] in [`noir_onnx::models_dir`].
    pub model: Option<PathBuf>,
    /// The image input's name; `None`: the model's only input.
    pub input: Option<String>,
    /// The output holding the feature vector (`(1, dim)`, or `(1, dim, 1, 1)` unpooled-shaped).
    pub output: String,
    pub input_width_px: usize,
    pub input_height_px: usize,
    /// Per channel (R, G, B) in 8-bit units: the model's input is `(v - mean) / std`.
    pub mean: [f32; 3],
    pub std: [f32; 3],
    /// `libonnxruntime.so`, the last place `noir_onnx::runtime::locate` looks.
    pub onnxruntime: Option<PathBuf>,
    /// ONNX Runtime's threads within one operator (the machine is shared: keep it small).
    pub intra_threads: usize,
}

impl Default for EncoderConfig {
    /// EfficientNet-Lite0 (see `../shared/models/PROVENANCE.md`).
    fn default() -> Self {
        Self {
            model: None,
            input: None,
            output: "features".into(),
            input_width_px: 224,
            input_height_px: 224,
            mean: [127.0; 3],
            std: [128.0; 3],
            onnxruntime: None,
            intra_threads: 1,
        }
    }
}

impl EncoderConfig {
    pub fn validate(&self) -> Result<(), LearnError> {
        if self.output.is_empty() {
            return bad(
                "learn.encoder.output",
                "must name the model's output".into(),
            );
        }
        if self.input.as_deref() == Some("") {
            return bad(
                "learn.encoder.input",
                "is empty; leave it out to use the model's only input".into(),
            );
        }
        for (key, side) in [
            ("learn.encoder.input_width_px", self.input_width_px),
            ("learn.encoder.input_height_px", self.input_height_px),
        ] {
            if !(1..=4096).contains(&side) {
                return bad(key, format!("{side} is not in [1, 4096]"));
            }
        }
        if let Some(m) = self.mean.iter().find(|m| !m.is_finite()) {
            return bad("learn.encoder.mean", format!("{m} is not a finite number"));
        }
        if let Some(s) = self.std.iter().find(|s| !(s.is_finite() && **s > 0.0)) {
            return bad("learn.encoder.std", format!("{s} is not a positive number"));
        }
        if self.intra_threads == 0 {
            return bad("learn.encoder.intra_threads", "must be at least 1".into());
        }
        Ok(())
    }

    /// The model file: the configured one, else [`EFFICIENTNET_LITE0_FILE`] in the models folder.
    pub fn model_path(&self) -> PathBuf {
        match &self.model {
            Some(p) => p.clone(),
            None => noir_onnx::models_dir().join(EFFICIENTNET_LITE0_FILE),
        }
    }
}

/// `[learn.retrieval]`: the MLP's sizes and its triplet training.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RetrievalConfig {
    /// Hidden layer widths, each followed by a ReLU.
    pub hidden: Vec<usize>,
    /// The embedding's width (the last layer is linear).
    pub output: usize,
    /// Triplet loss margin: a triplet costs nothing once the negative is this much farther from
    /// the anchor than the positive.
    pub margin: f32,
    /// Adam's learning rate.
    pub learning_rate: f64,
    /// Triplets a batch.
    pub batch_size: usize,
    /// Passes over the training set (each sample is an anchor once an epoch).
    pub epochs: usize,
    /// Seeds the weights' initialisation and the triplet sampling.
    pub seed: u64,
}

impl Default for RetrievalConfig {
    /// The paper's (Appendix 7.1).
    fn default() -> Self {
        Self {
            hidden: vec![1024; 5],
            output: 1024,
            margin: 1.0,
            learning_rate: 1e-3,
            batch_size: 40,
            epochs: 100,
            seed: 0,
        }
    }
}

impl RetrievalConfig {
    pub fn validate(&self) -> Result<(), LearnError> {
        // A layer over 16384 wide is a typo, not a design: its weights alone would be gigabytes.
        const MAX_WIDTH: usize = 16_384;
        if let Some(w) = self.hidden.iter().find(|w| !(1..=MAX_WIDTH).contains(*w)) {
            return bad(
                "learn.retrieval.hidden",
                format!("a layer of width {w} is not in [1, {MAX_WIDTH}]"),
            );
        }
        if !(1..=MAX_WIDTH).contains(&self.output) {
            return bad(
                "learn.retrieval.output",
                format!("{} is not in [1, {MAX_WIDTH}]", self.output),
            );
        }
        if !(self.margin.is_finite() && self.margin > 0.0) {
            return bad(
                "learn.retrieval.margin",
                format!("{} is not a positive number", self.margin),
            );
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return bad(
                "learn.retrieval.learning_rate",
                format!("{} is not a positive number", self.learning_rate),
            );
        }
        if self.batch_size == 0 {
            return bad("learn.retrieval.batch_size", "must be at least 1".into());
        }
        if self.epochs == 0 {
            return bad("learn.retrieval.epochs", "must be at least 1".into());
        }
        Ok(())
    }
}

/// The default point backbone's feature map: EfficientNet-Lite0's fourth stage, 14×14×80 at a
/// 224×224 input (measured against the 28×28 `add_57` and the 14×14×112 `add_127`:
/// docs/learning.md).
pub const DEFAULT_POINTS_OUTPUT: &str = "add_92";

/// How a feature map output is laid out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MapLayout {
    /// `[1, C, H, W]` (a convolutional stage).
    Nchw,
    /// `[1, N, C]` tokens of a ViT; the last `H * W` are the patch grid, row-major.
    Tokens,
}

/// `[learn.points]`: the backbone whose spatial feature map the one-shot point predictor
/// matches, and the matching's window.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PointsConfig {
    /// The ONNX file; `None`: [`EFFICIENTNET_LITE0_FILE`] in [`noir_onnx::models_dir`].
    pub model: Option<PathBuf>,
    /// The image input's name; `None`: the model's only input.
    pub input: Option<String>,
    /// The tensor holding the feature map: a graph output, or any node's output (it is added to
    /// the graph's outputs when the model is loaded).
    pub output: String,
    pub layout: MapLayout,
    /// A ViT's patch side in input pixels (`layout = "tokens"` only).
    pub patch_px: usize,
    pub input_width_px: usize,
    pub input_height_px: usize,
    /// Per channel (R, G, B) in 8-bit units: the model's input is `(v - mean) / std`.
    pub mean: [f32; 3],
    pub std: [f32; 3],
    /// `libonnxruntime.so`, the last place `noir_onnx::runtime::locate` looks.
    pub onnxruntime: Option<PathBuf>,
    pub intra_threads: usize,
    /// The remembered window's side in cells (odd; the paper: 3).
    pub window_cells: usize,
    /// Refine the best cell to sub-cell precision (a parabola through the neighbours' scores).
    pub refine: bool,
}

impl Default for PointsConfig {
    fn default() -> Self {
        Self {
            model: None,
            input: None,
            output: DEFAULT_POINTS_OUTPUT.into(),
            layout: MapLayout::Nchw,
            patch_px: 14,
            input_width_px: 224,
            input_height_px: 224,
            mean: [127.0; 3],
            std: [128.0; 3],
            onnxruntime: None,
            intra_threads: 1,
            window_cells: 3,
            refine: true,
        }
    }
}

impl PointsConfig {
    pub fn validate(&self) -> Result<(), LearnError> {
        if self.output.is_empty() {
            return bad(
                "learn.points.output",
                "must name a tensor of the model".into(),
            );
        }
        if self.input.as_deref() == Some("") {
            return bad(
                "learn.points.input",
                "is empty; leave it out to use the model's only input".into(),
            );
        }
        for (key, side) in [
            ("learn.points.input_width_px", self.input_width_px),
            ("learn.points.input_height_px", self.input_height_px),
        ] {
            if !(1..=4096).contains(&side) {
                return bad(key, format!("{side} is not in [1, 4096]"));
            }
        }
        if self.layout == MapLayout::Tokens
            && (self.patch_px == 0
                || !self.input_width_px.is_multiple_of(self.patch_px)
                || !self.input_height_px.is_multiple_of(self.patch_px))
        {
            return bad(
                "learn.points.patch_px",
                format!(
                    "{} does not divide the input {}×{} (layout = \"tokens\")",
                    self.patch_px, self.input_width_px, self.input_height_px
                ),
            );
        }
        if let Some(m) = self.mean.iter().find(|m| !m.is_finite()) {
            return bad("learn.points.mean", format!("{m} is not a finite number"));
        }
        if let Some(s) = self.std.iter().find(|s| !(s.is_finite() && **s > 0.0)) {
            return bad("learn.points.std", format!("{s} is not a positive number"));
        }
        if self.intra_threads == 0 {
            return bad("learn.points.intra_threads", "must be at least 1".into());
        }
        if self.window_cells.is_multiple_of(2) || self.window_cells > 15 {
            return bad(
                "learn.points.window_cells",
                format!("{} is not odd and in [1, 15]", self.window_cells),
            );
        }
        Ok(())
    }

    /// The model file: the configured one, else [`EFFICIENTNET_LITE0_FILE`] in the models folder.
    pub fn model_path(&self) -> PathBuf {
        match &self.model {
            Some(p) => p.clone(),
            None => noir_onnx::models_dir().join(EFFICIENTNET_LITE0_FILE),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<LearnConfig, LearnError> {
        LearnConfig::from_toml(text, Path::new("lab.toml"))
    }

    fn err(text: &str) -> String {
        match parse(text) {
            Ok(c) => panic!("{text} was accepted: {c:?}"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn defaults_are_the_papers_and_tables_are_read() {
        let c = parse("[server]\nport = 1\n").unwrap();
        assert_eq!(c, LearnConfig::default());
        assert_eq!(c.retrieval.hidden, [1024; 5]);
        assert_eq!(
            c.encoder.model_path().file_name().unwrap(),
            EFFICIENTNET_LITE0_FILE
        );
        let c = parse(
            "[learn.encoder]\nmodel = \"r3m.onnx\"\noutput = \"embedding\"\nmean = [123.675, 116.28, 103.53]\n\
             [learn.retrieval]\nhidden = [256, 128]\noutput = 64\nseed = 7\n",
        )
        .unwrap();
        assert_eq!(c.encoder.model_path(), Path::new("r3m.onnx"));
        assert_eq!(c.encoder.output, "embedding");
        assert_eq!(c.encoder.std, [128.0; 3]);
        assert_eq!(
            (c.retrieval.hidden.as_slice(), c.retrieval.output),
            (&[256, 128][..], 64)
        );
        assert_eq!(c.retrieval.epochs, 100);
        let c = parse(
            "[learn.points]\nmodel = \"dinov2.onnx\"\noutput = \"last_hidden_state\"\n\
             layout = \"tokens\"\nmean = [123.675, 116.28, 103.53]\nwindow_cells = 5\n",
        )
        .unwrap();
        assert_eq!(c.points.layout, MapLayout::Tokens);
        assert_eq!(
            (c.points.patch_px, c.points.window_cells, c.points.refine),
            (14, 5, true)
        );
        assert_eq!(LearnConfig::default().points.output, DEFAULT_POINTS_OUTPUT);
    }

    #[test]
    fn bad_fields_are_named() {
        // Unknown keys: serde names the key, and the file is named.
        let e = err("[learn.encoder]\noutptu = \"features\"\n");
        assert!(e.contains("outptu") && e.contains("lab.toml"), "{e}");
        let e = err("[learn.retrieval]\nhiden = [8]\n");
        assert!(e.contains("hiden"), "{e}");
        // Wrong types.
        let e = err("[learn.encoder]\nmean = 127\n");
        assert!(e.contains("mean"), "{e}");
        // Out of range: the full key.
        for (text, key) in [
            (
                "[learn.encoder]\nstd = [128.0, 0.0, 128.0]\n",
                "learn.encoder.std",
            ),
            (
                "[learn.encoder]\ninput_width_px = 0\n",
                "learn.encoder.input_width_px",
            ),
            ("[learn.encoder]\noutput = \"\"\n", "learn.encoder.output"),
            ("[learn.encoder]\ninput = \"\"\n", "learn.encoder.input"),
            (
                "[learn.encoder]\nintra_threads = 0\n",
                "learn.encoder.intra_threads",
            ),
            (
                "[learn.retrieval]\nhidden = [1024, 0]\n",
                "learn.retrieval.hidden",
            ),
            ("[learn.retrieval]\noutput = 0\n", "learn.retrieval.output"),
            (
                "[learn.retrieval]\nmargin = -1.0\n",
                "learn.retrieval.margin",
            ),
            (
                "[learn.retrieval]\nlearning_rate = nan\n",
                "learn.retrieval.learning_rate",
            ),
            (
                "[learn.retrieval]\nbatch_size = 0\n",
                "learn.retrieval.batch_size",
            ),
            ("[learn.retrieval]\nepochs = 0\n", "learn.retrieval.epochs"),
        ] {
            let e = err(text);
            assert!(e.contains(&format!("`{key}`")), "{text}: {e}");
        }
        for (text, key) in [
            (
                "[learn.points]\nwindow_cells = 4\n",
                "learn.points.window_cells",
            ),
            (
                "[learn.points]\nlayout = \"tokens\"\npatch_px = 15\n",
                "learn.points.patch_px",
            ),
            ("[learn.points]\noutput = \"\"\n", "learn.points.output"),
            (
                "[learn.points]\nstd = [1.0, 1.0, -1.0]\n",
                "learn.points.std",
            ),
        ] {
            let e = err(text);
            assert!(e.contains(&format!("`{key}`")), "{text}: {e}");
        }
        let e = err("[learn.points]\nlayout = \"nhwc\"\n");
        assert!(e.contains("nhwc"), "{e}");
        // No hidden layers is allowed: a linear embedding.
        assert!(parse("[learn.retrieval]\nhidden = []\n").is_ok());
    }
}
