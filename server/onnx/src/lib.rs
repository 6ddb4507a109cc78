//! What the server's ONNX vision models share: finding and loading ONNX Runtime once per process
//! ([`runtime`]), 8-bit RGB images read from PNG and resized into a model's planar float input
//! ([`image`]), and where the model files live ([`models_dir`]).
//!
//! Perception (the detector, `noir-server`'s `perception`) and learning (the image encoders of
//! `noir-learn`) both run models through one `ort` environment: `ort` keeps the first library it
//! is given for the life of the process, so both go through [`runtime::init`], which loads it once
//! and refuses a second, different library with an error instead of a panic.

pub mod image;
pub mod runtime;

use std::path::{Path, PathBuf};

use thiserror::Error;

pub use image::RgbImage;

/// Environment variable naming the folder of the model files (overrides `../shared/models`).
pub const ENV_MODELS_DIR: &str = "NOIR_MODELS_DIR";

/// The repository this crate was built in (the workspace root; this crate is `server/onnx`).
pub fn workspace_root() -> PathBuf {
    let crate_dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    crate_dir
        .ancestors()
        .nth(2)
        .unwrap_or(crate_dir)
        .to_path_buf()
}

/// Where the models are: `$NOIR_MODELS_DIR`, else `../shared/models` from the working
/// directory when it exists there (running from the repository root), else beside the workspace
/// root this crate was built in.
pub fn models_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os(ENV_MODELS_DIR).filter(|d| !d.is_empty()) {
        return PathBuf::from(dir);
    }
    let relative = Path::new("..").join("shared").join("models");
    if relative.is_dir() {
        return std::path::absolute(&relative).unwrap_or(relative);
    }
    workspace_root().join(relative)
}

/// How to get a missing model file, for error messages; `config_key` is the key that names the
/// file (e.g. `perception.model`).
pub fn model_hint(path: &Path, config_key: &str) -> String {
    format!(
        "the models live in ../shared/models beside the repository; set ${ENV_MODELS_DIR} or \
         {config_key} to another place (looked at {})",
        std::path::absolute(path)
            .unwrap_or_else(|_| path.to_path_buf())
            .display()
    )
}

/// Why the runtime could not be loaded or an image could not be read. Every variant names the
/// file concerned.
#[derive(Debug, Error)]
pub enum OnnxError {
    #[error("cannot read image {path}: {source}")]
    ImageRead {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("image {path} is not a readable PNG: {detail}")]
    ImageDecode { path: PathBuf, detail: String },
    #[error(
        "image buffer has {got} bytes, expected {expected} for {width_px}×{height_px} RGB (8 bits a channel, row-major)"
    )]
    ImageBuffer {
        got: usize,
        expected: usize,
        width_px: u32,
        height_px: u32,
    },
    #[error(
        "ONNX Runtime library (libonnxruntime.so) not found: {looked}. Run scripts/setup: it installs the onnxruntime wheel into build/onnxruntime-venv and writes build/onnxruntime.env"
    )]
    RuntimeNotFound { looked: String },
    #[error("cannot load ONNX Runtime from {path}: {detail}")]
    RuntimeLoad { path: PathBuf, detail: String },
    #[error(
        "ONNX Runtime was already loaded (or tried) from {loaded} in this process; cannot also load {wanted}"
    )]
    RuntimeConflict { loaded: PathBuf, wanted: PathBuf },
}
