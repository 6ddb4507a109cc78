//! A trained [`RetrievalModel`] on disk, so a participant's model is trained once and reused:
//! `retrieval.json` (format, version, the training config, the labels and which label each
//! memory row has) beside `retrieval.safetensors` (the MLP's weights `layerN.weight` `(in, out)`
//! and `layerN.bias`, and the memory's embeddings `memory` `(rows, output)`), in one folder
//! (e.g. the participant's models folder). Each file is written to a `.tmp` name and renamed, the
//! tensors first, so a folder with a `retrieval.json` holds a complete model.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor, Var};
use serde::{Deserialize, Serialize};

use crate::retrieval::Mlp;
use crate::{Label, LearnError, RetrievalConfig, RetrievalModel};

pub const RETRIEVAL_JSON: &str = "retrieval.json";
pub const RETRIEVAL_TENSORS: &str = "retrieval.safetensors";
const FORMAT: &str = "noir-retrieval";
const VERSION: u32 = 1;

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Header {
    format: String,
    version: u32,
    config: RetrievalConfig,
    feature_dim: usize,
    labels: Vec<Label>,
    memory_labels: Vec<usize>,
}

fn file_error(path: &Path, problem: impl std::fmt::Display) -> LearnError {
    LearnError::ModelFile {
        path: path.to_path_buf(),
        problem: problem.to_string(),
    }
}

impl RetrievalModel {
    /// Write the model into `dir` (created if missing): [`RETRIEVAL_TENSORS`], then
    /// [`RETRIEVAL_JSON`].
    pub fn save(&self, dir: &Path) -> Result<(), LearnError> {
        std::fs::create_dir_all(dir).map_err(|e| file_error(dir, e))?;
        let tensors_path = dir.join(RETRIEVAL_TENSORS);
        let tensors = || -> Result<HashMap<String, Tensor>, candle_core::Error> {
            let mut map = HashMap::new();
            for (i, (w, b)) in self.mlp.layers.iter().enumerate() {
                map.insert(format!("layer{i}.weight"), w.as_tensor().clone());
                map.insert(format!("layer{i}.bias"), b.as_tensor().clone());
            }
            let rows = self.memory_labels.len();
            let memory =
                Tensor::from_slice(&self.memory, (rows, self.config.output), &Device::Cpu)?;
            map.insert("memory".into(), memory);
            Ok(map)
        };
        let tensors = tensors().map_err(|e| file_error(&tensors_path, e))?;
        let tmp = dir.join(format!("{RETRIEVAL_TENSORS}.tmp"));
        candle_core::safetensors::save(&tensors, &tmp).map_err(|e| file_error(&tmp, e))?;
        std::fs::rename(&tmp, &tensors_path).map_err(|e| file_error(&tensors_path, e))?;
        let header = Header {
            format: FORMAT.into(),
            version: VERSION,
            config: self.config.clone(),
            feature_dim: self.feature_dim,
            labels: self.labels.clone(),
            memory_labels: self.memory_labels.clone(),
        };
        let json_path = dir.join(RETRIEVAL_JSON);
        let json = serde_json::to_string_pretty(&header).map_err(|e| file_error(&json_path, e))?;
        let tmp = dir.join(format!("{RETRIEVAL_JSON}.tmp"));
        std::fs::write(&tmp, json).map_err(|e| file_error(&tmp, e))?;
        std::fs::rename(&tmp, &json_path).map_err(|e| file_error(&json_path, e))
    }

    /// Read a model [`Self::save`] wrote into `dir`, checking every tensor's shape against the
    /// config it was trained with.
    pub fn load(dir: &Path) -> Result<Self, LearnError> {
        let json_path = dir.join(RETRIEVAL_JSON);
        let text = std::fs::read_to_string(&json_path).map_err(|e| file_error(&json_path, e))?;
        let header: Header = serde_json::from_str(&text).map_err(|e| {
            file_error(
                &json_path,
                format!("line {}, column {}: {e}", e.line(), e.column()),
            )
        })?;
        if header.format != FORMAT || header.version != VERSION {
            return Err(file_error(
                &json_path,
                format!(
                    "format {} version {}, this build reads {FORMAT} version {VERSION}",
                    header.format, header.version
                ),
            ));
        }
        header
            .config
            .validate()
            .map_err(|e| file_error(&json_path, e))?;
        if header.labels.is_empty() || header.memory_labels.is_empty() {
            return Err(file_error(&json_path, "no labels or an empty memory"));
        }
        if let Some(bad) = header
            .memory_labels
            .iter()
            .find(|&&l| l >= header.labels.len())
        {
            return Err(file_error(
                &json_path,
                format!("memory label {bad} with {} labels", header.labels.len()),
            ));
        }
        let tensors_path = dir.join(RETRIEVAL_TENSORS);
        let mut tensors = candle_core::safetensors::load(&tensors_path, &Device::Cpu)
            .map_err(|e| file_error(&tensors_path, e))?;
        let mut take = |name: String, shape: &[usize]| -> Result<Tensor, LearnError> {
            let t = tensors
                .remove(&name)
                .ok_or_else(|| file_error(&tensors_path, format!("no tensor `{name}`")))?;
            if t.dims() != shape || t.dtype() != candle_core::DType::F32 {
                return Err(file_error(
                    &tensors_path,
                    format!(
                        "`{name}` is {:?} {:?}, expected F32 {shape:?} (from {RETRIEVAL_JSON})",
                        t.dtype(),
                        t.dims()
                    ),
                ));
            }
            Ok(t)
        };
        let widths: Vec<usize> = std::iter::once(header.feature_dim)
            .chain(header.config.hidden.iter().copied())
            .chain(std::iter::once(header.config.output))
            .collect();
        let mut layers = Vec::new();
        for (i, w) in widths.windows(2).enumerate() {
            let weight = take(format!("layer{i}.weight"), &[w[0], w[1]])?;
            let bias = take(format!("layer{i}.bias"), &[w[1]])?;
            let var = |t: &Tensor| Var::from_tensor(t).map_err(|e| file_error(&tensors_path, e));
            layers.push((var(&weight)?, var(&bias)?));
        }
        let rows = header.memory_labels.len();
        let memory = take("memory".into(), &[rows, header.config.output])?
            .flatten_all()
            .and_then(|t| t.to_vec1::<f32>())
            .map_err(|e| file_error(&tensors_path, e))?;
        Ok(Self {
            config: header.config,
            feature_dim: header.feature_dim,
            mlp: Mlp { layers },
            labels: header.labels,
            memory,
            memory_labels: header.memory_labels,
        })
    }

    /// Where [`Self::save`] puts the header in `dir`.
    pub fn header_path(dir: &Path) -> PathBuf {
        dir.join(RETRIEVAL_JSON)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)] // test code

    use super::*;
    use crate::Sample;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("noir-learn-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    fn trained() -> (RetrievalModel, Vec<Sample>) {
        let samples: Vec<Sample> = (0..8)
            .map(|i| Sample {
                features: vec![(i / 4) as f32 * 3.0 + (i % 4) as f32 * 0.1, 1.0, -0.5],
                label: Label::new(if i < 4 { "cup" } else { "pot" }, "pick"),
            })
            .collect();
        let config = RetrievalConfig {
            hidden: vec![8, 6],
            output: 4,
            epochs: 3,
            batch_size: 4,
            ..RetrievalConfig::default()
        };
        (RetrievalModel::train(&config, &samples).unwrap().0, samples)
    }

    #[test]
    fn a_saved_model_loads_and_suggests_the_same() {
        let dir = scratch("roundtrip");
        let (model, samples) = trained();
        model.save(&dir).unwrap();
        assert!(RetrievalModel::header_path(&dir).is_file());
        assert!(!dir.join(format!("{RETRIEVAL_JSON}.tmp")).exists());
        let loaded = RetrievalModel::load(&dir).unwrap();
        assert_eq!(loaded.labels(), model.labels());
        assert_eq!(loaded.memory, model.memory);
        for s in &samples {
            assert_eq!(
                loaded.suggest(&s.features).unwrap(),
                model.suggest(&s.features).unwrap()
            );
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn broken_files_are_named() {
        let dir = scratch("broken");
        let e = RetrievalModel::load(&dir).unwrap_err().to_string();
        assert!(
            e.contains(RETRIEVAL_JSON) && e.contains(&dir.display().to_string()),
            "{e}"
        );
        let (model, _) = trained();
        model.save(&dir).unwrap();
        let json_path = dir.join(RETRIEVAL_JSON);
        let json = std::fs::read_to_string(&json_path).unwrap();
        // A header that disagrees with the tensors: the tensor and both shapes are named.
        std::fs::write(&json_path, json.replace("\"output\": 4", "\"output\": 5")).unwrap();
        let e = RetrievalModel::load(&dir).unwrap_err().to_string();
        assert!(
            e.contains(RETRIEVAL_TENSORS) && e.contains("`layer2.weight`"),
            "{e}"
        );
        assert!(e.contains("[6, 4]") && e.contains("[6, 5]"), "{e}");
        std::fs::write(&json_path, json.replace("\"version\": 1", "\"version\": 9")).unwrap();
        let e = RetrievalModel::load(&dir).unwrap_err().to_string();
        assert!(e.contains("version 9"), "{e}");
        std::fs::write(&json_path, "{").unwrap();
        let e = RetrievalModel::load(&dir).unwrap_err().to_string();
        assert!(e.contains("line 1"), "{e}");
        std::fs::write(&json_path, &json).unwrap();
        std::fs::write(dir.join(RETRIEVAL_TENSORS), b"not safetensors").unwrap();
        let e = RetrievalModel::load(&dir).unwrap_err().to_string();
        assert!(e.contains(RETRIEVAL_TENSORS), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
