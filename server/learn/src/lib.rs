//! Robot learning (paper NOIR, Sec. 3.3 and Appendix 7.1): the robot learns which object and
//! skill this person tends to choose for what it sees, so it can propose them.
//!
//! Two parts, both independent of the session (which will call them, between perception and the
//! decoders' selection):
//! - [`encoder`]: a frozen image encoder, image in, feature vector out. [`OnnxEncoder`] runs any
//!   ONNX model through ONNX Runtime (loaded once per process by `noir-onnx`, shared with the
//!   detector); the default is EfficientNet-Lite0's 1280-d `features` output.
//! - [`retrieval`]: a small MLP over those features, trained with a triplet loss (candle, CPU)
//!   so that observations with the same (object, skill) label embed close together, and a memory
//!   of the training set's embeddings; [`RetrievalModel::suggest`] proposes the nearest
//!   neighbour's label with a distance-based confidence.
//! - [`store`]: a trained model saved to and loaded from a folder (JSON header + safetensors).
//! - [`points`]: one-shot skill-parameter prediction (App. 7.2): a remembered point found on a
//!   new image by matching a window of a backbone's spatial feature map ([`PointPredictor`]).
//!
//! Configuration is the `[learn]` table ([`LearnConfig`]): `[learn.encoder]`,
//! `[learn.retrieval]` and `[learn.points]`. Every failure is a [`LearnError`] naming the file or the key.

pub mod adam;
pub mod config;
pub mod encoder;
pub mod points;
pub mod retrieval;
pub mod store;

use std::path::PathBuf;

use thiserror::Error;

pub use config::{EncoderConfig, LearnConfig, MapLayout, PointsConfig, RetrievalConfig};
pub use encoder::{Encoder, OnnxEncoder};
pub use noir_onnx::{OnnxError, RgbImage};
pub use points::{FeatureMap, OnnxFeatureMaps, PointPrediction, PointPredictor};
pub use retrieval::{Label, RetrievalModel, Sample, Suggestion, TrainReport};

/// Why learning could not run. Every variant names the file, key or data concerned.
#[derive(Debug, Error)]
pub enum LearnError {
    /// The runtime library or an image (see [`OnnxError`]).
    #[error(transparent)]
    Onnx(#[from] OnnxError),
    #[error("encoder model file {path} not found ({hint})")]
    ModelNotFound { path: PathBuf, hint: String },
    #[error("cannot load the ONNX encoder {path}: {source}")]
    ModelLoad { path: PathBuf, source: ort::Error },
    #[error("ONNX encoder {path} does not fit its config: {what} is {got}, expected {expected}")]
    ModelShape {
        path: PathBuf,
        what: String,
        got: String,
        expected: String,
    },
    #[error("running the ONNX encoder {path} failed: {source}")]
    Inference { path: PathBuf, source: ort::Error },
    #[error("ONNX model {path} ({key}): {source}")]
    ModelGraph {
        path: PathBuf,
        key: &'static str,
        source: noir_onnx::graph::GraphError,
    },
    #[error("point prediction: {problem}")]
    PointMap { problem: String },
    #[error("learn config key `{key}`: {problem}")]
    Config { key: String, problem: String },
    #[error("training set: {problem}")]
    Dataset { problem: String },
    #[error("{what} has {got} features, the retrieval model takes {expected}")]
    FeatureCount {
        what: String,
        got: usize,
        expected: usize,
    },
    #[error("retrieval model file {path}: {problem}")]
    ModelFile { path: PathBuf, problem: String },
    #[error("the retrieval model failed while {during}: {source}")]
    Tensor {
        during: &'static str,
        source: candle_core::Error,
    },
}
