//! Frozen image encoders: an image in, one feature vector out.
//!
//! [`OnnxEncoder`] runs any ONNX image model named in [`EncoderConfig`]: the image is resized
//! (bilinear, aspect ratio not kept, as `noir_onnx::image::resize_to_planar` does for the
//! detector) to the configured size, normalised per channel, fed as `(1, 3, height, width)` RGB,
//! and the configured output is the feature vector. The default is EfficientNet-Lite0
//! (`../shared/models/efficientnet_lite0.onnx`): `features` is its 1280-d pooled vector, `logits`
//! its 1000 ImageNet classes.

use std::fmt;
use std::path::{Path, PathBuf};

use noir_onnx::image::resize_to_planar;
use noir_onnx::{RgbImage, runtime};
use ort::session::Session;
use ort::session::builder::GraphOptimizationLevel;
use ort::tensor::TensorElementType;
use ort::value::{Tensor, ValueType};

use crate::{EncoderConfig, LearnError};

/// Anything that turns an image into a fixed-length feature vector.
///
/// `encode` takes `&mut self` because an ONNX Runtime session is run mutably; share an encoder
/// between tasks behind a mutex, or give each its own.
pub trait Encoder: Send + fmt::Debug {
    /// A short name for logs and reports ("efficientnet_lite0.onnx:features").
    fn name(&self) -> &str;
    /// The feature vector's length.
    fn dim(&self) -> usize;
    /// The features of `image`: [`Self::dim`] finite values.
    fn encode(&mut self, image: &RgbImage) -> Result<Vec<f32>, LearnError>;
}

/// An ONNX image encoder run by ONNX Runtime.
#[derive(Debug)]
pub struct OnnxEncoder {
    session: Session,
    name: String,
    model_path: PathBuf,
    input_name: String,
    output_name: String,
    dim: usize,
    width_px: usize,
    height_px: usize,
    mean: [f32; 3],
    std: [f32; 3],
}

/// `path` when the model file is there, else the error naming it, the config `key` that names
/// it and how to get it (checked before the runtime, so a missing model is reported as such).
pub(crate) fn existing_model(path: PathBuf, key: &str) -> Result<PathBuf, LearnError> {
    if path.is_file() {
        return Ok(path);
    }
    Err(LearnError::ModelNotFound {
        hint: noir_onnx::model_hint(&path, key),
        path,
    })
}

/// Load ONNX Runtime (once per process) and a session of the model at `path`, from `edited`
/// bytes when given (a graph changed in memory), else from the file.
pub(crate) fn load_session(
    path: &Path,
    edited: Option<&[u8]>,
    onnxruntime: Option<&Path>,
    intra_threads: usize,
) -> Result<Session, LearnError> {
    runtime::init(&runtime::locate(onnxruntime)?)?;
    Session::builder()
        .and_then(|b| b.with_optimization_level(GraphOptimizationLevel::Level3))
        .and_then(|b| b.with_intra_threads(intra_threads))
        .and_then(|b| match edited {
            Some(bytes) => b.commit_from_memory(bytes),
            None => b.commit_from_file(path),
        })
        .map_err(|source| LearnError::ModelLoad {
            path: path.to_owned(),
            source,
        })
}

/// "efficientnet_lite0.onnx:features": the model's file name and the output used.
pub(crate) fn model_name(path: &Path, output: &str) -> String {
    let file = path.file_name().map_or_else(
        || path.display().to_string(),
        |f| f.to_string_lossy().into_owned(),
    );
    format!("{file}:{output}")
}

impl OnnxEncoder {
    /// Find ONNX Runtime, load the model, and check its input is an RGB image of the configured
    /// size and its output one vector.
    pub fn open(config: &EncoderConfig) -> Result<Self, LearnError> {
        config.validate()?;
        let model_path = existing_model(config.model_path(), "learn.encoder.model")?;
        let session = load_session(
            &model_path,
            None,
            config.onnxruntime.as_deref(),
            config.intra_threads,
        )?;
        let (input_name, dim) = check_model(&session, &model_path, config)?;
        Ok(Self {
            session,
            name: model_name(&model_path, &config.output),
            model_path,
            input_name,
            output_name: config.output.clone(),
            dim,
            width_px: config.input_width_px,
            height_px: config.input_height_px,
            mean: config.mean,
            std: config.std,
        })
    }

    /// The model's input for `image`: `(1, 3, height, width)`, RGB, `(v - mean) / std`.
    pub fn preprocess(&self, image: &RgbImage) -> Vec<f32> {
        let mut planar = resize_to_planar(image, self.width_px, self.height_px, 1.0, 0.0);
        let plane = self.width_px * self.height_px;
        for ((values, mean), std) in planar.chunks_exact_mut(plane).zip(self.mean).zip(self.std) {
            for v in values {
                *v = (*v - mean) / std;
            }
        }
        planar
    }

    /// Run the model on `image` and return the named outputs, flattened, in the order asked
    /// (e.g. `["features", "logits"]` for EfficientNet-Lite0's features and class logits).
    pub fn outputs(
        &mut self,
        image: &RgbImage,
        names: &[&str],
    ) -> Result<Vec<Vec<f32>>, LearnError> {
        let path = self.model_path.clone();
        let inference = |source| LearnError::Inference {
            path: path.clone(),
            source,
        };
        let input = self.preprocess(image);
        let tensor = Tensor::from_array(([1usize, 3, self.height_px, self.width_px], input))
            .map_err(inference)?;
        let outputs = self
            .session
            .run(ort::inputs![self.input_name.as_str() => tensor])
            .map_err(inference)?;
        names
            .iter()
            .map(|&name| {
                let value = outputs.get(name).ok_or_else(|| LearnError::ModelShape {
                    path: path.clone(),
                    what: format!("output `{name}`"),
                    got: "missing".into(),
                    expected: "present".into(),
                })?;
                let (_, data) = value.try_extract_tensor::<f32>().map_err(inference)?;
                Ok(data.to_vec())
            })
            .collect()
    }
}

impl Encoder for OnnxEncoder {
    fn name(&self) -> &str {
        &self.name
    }

    fn dim(&self) -> usize {
        self.dim
    }

    fn encode(&mut self, image: &RgbImage) -> Result<Vec<f32>, LearnError> {
        let output = self.output_name.clone();
        let features = self.outputs(image, &[&output])?.pop().unwrap_or_default();
        if features.len() != self.dim {
            return Err(LearnError::ModelShape {
                path: self.model_path.clone(),
                what: format!("output `{output}`"),
                got: format!("{} values", features.len()),
                expected: format!("{} (the size it declares)", self.dim),
            });
        }
        if let Some(i) = features.iter().position(|v| !v.is_finite()) {
            return Err(LearnError::ModelShape {
                path: self.model_path.clone(),
                what: format!("output `{output}` value {i}"),
                got: features[i].to_string(),
                expected: "a finite number".into(),
            });
        }
        Ok(features)
    }
}

/// The input's name and the feature vector's length, once the model has a float32
/// `(1|-1, 3, height|-1, width|-1)` input and an output of one vector (every dimension but one
/// is 1, and that one is fixed).
fn check_model(
    session: &Session,
    path: &Path,
    config: &EncoderConfig,
) -> Result<(String, usize), LearnError> {
    let shape_error = |what: String, got: String, expected: String| LearnError::ModelShape {
        path: path.to_path_buf(),
        what,
        got,
        expected,
    };
    let dims = |t: &ValueType| -> Option<Vec<i64>> { t.tensor_shape().map(|s| s.to_vec()) };
    let input = match &config.input {
        Some(name) => session.inputs.iter().find(|i| &i.name == name),
        None => match session.inputs.as_slice() {
            [only] => Some(only),
            _ => None,
        },
    };
    let Some(input) = input else {
        let names = session
            .inputs
            .iter()
            .map(|i| format!("`{}`", i.name))
            .collect::<Vec<_>>()
            .join(", ");
        let wanted = match &config.input {
            Some(name) => format!("an input `{name}` (learn.encoder.input)"),
            None => "one input, or learn.encoder.input naming one".into(),
        };
        return Err(shape_error("the inputs".into(), names, wanted));
    };
    let (w, h) = (config.input_width_px as i64, config.input_height_px as i64);
    let fits = |want: i64, got: i64| got == want || got < 0;
    let input_ok = input.input_type.tensor_type() == Some(TensorElementType::Float32)
        && dims(&input.input_type).is_some_and(|d| {
            d.len() == 4 && fits(1, d[0]) && fits(3, d[1]) && fits(h, d[2]) && fits(w, d[3])
        });
    if !input_ok {
        return Err(shape_error(
            format!("input `{}`", input.name),
            input.input_type.to_string(),
            format!(
                "float32 [1, 3, {h}, {w}] (NCHW RGB; learn.encoder.input_height_px / input_width_px)"
            ),
        ));
    }
    let Some(output) = session.outputs.iter().find(|o| o.name == config.output) else {
        let names = session
            .outputs
            .iter()
            .map(|o| format!("`{}`", o.name))
            .collect::<Vec<_>>()
            .join(", ");
        return Err(shape_error(
            "the outputs".into(),
            names,
            format!("an output `{}` (learn.encoder.output)", config.output),
        ));
    };
    let output_dims = dims(&output.output_type).unwrap_or_default();
    let not_one: Vec<i64> = output_dims.iter().copied().filter(|&d| d != 1).collect();
    // The batch dimension may be dynamic (-1); one feature dimension must be fixed.
    let dim = match (output_dims.first(), not_one.as_slice()) {
        (_, [d]) if *d > 0 => Some(*d),
        (Some(&b), [first, d]) if b < 0 && *first == b && *d > 0 => Some(*d),
        _ => None,
    };
    let Some(dim) = dim.and_then(|d| usize::try_from(d).ok()) else {
        return Err(shape_error(
            format!("output `{}`", output.name),
            output.output_type.to_string(),
            "one feature vector of fixed length, [1, dim] (or [1, dim, 1, 1])".into(),
        ));
    };
    Ok((input.name.clone(), dim))
}
