//! `noir learn eval`: the simulator dataset encoded by the frozen encoder, the retrieval model
//! trained on its training split, and its accuracy on each held-out split next to two
//! baselines (paper NOIR, App. 7.1, Table 3):
//! - **random**: a label drawn uniformly from the task's labels; its expected accuracy, 1 / K,
//!   is reported (no draw);
//! - **classifier**: nearest class mean on the frozen features (cosine similarity to each
//!   label's mean training feature vector), the plainest classifier that needs no training loop.

use std::time::Instant;

use noir_learn::{Encoder, Label, LearnConfig, LearnError, OnnxEncoder, RetrievalModel, Sample};
use serde::Serialize;
use thiserror::Error;

use super::dataset::{self, DatasetConfig, DatasetError, Split};

/// What to evaluate.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct EvalConfig {
    pub dataset: DatasetConfig,
    /// The encoder and the retrieval model's training (`[learn]`).
    pub learn: LearnConfig,
}

/// One held-out split's accuracies, each in [0, 1].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SplitResult {
    pub split: Split,
    pub n: usize,
    pub random: f64,
    pub classifier: f64,
    pub retrieval: f64,
    /// The retrieval's mean confidence.
    pub mean_confidence: f64,
}

/// Wall times, s.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Timings {
    pub render_s: f64,
    pub encode_s: f64,
    pub train_s: f64,
    pub total_s: f64,
}

/// The whole evaluation.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvalReport {
    pub task: String,
    pub encoder: String,
    pub labels: Vec<Label>,
    pub n_train: usize,
    pub epochs: usize,
    pub seed: u64,
    /// The last epoch's mean triplet loss.
    pub final_loss: f32,
    pub splits: Vec<SplitResult>,
    pub timings: Timings,
}

#[derive(Debug, Error)]
pub enum EvalError {
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error(transparent)]
    Learn(#[from] LearnError),
}

/// Render, encode, train and score (see the module docs). `progress` gets one line per phase.
pub fn run(config: &EvalConfig, mut progress: impl FnMut(&str)) -> Result<EvalReport, EvalError> {
    let started = Instant::now();
    // The encoder first: a missing model is reported before minutes of rendering.
    let mut encoder = OnnxEncoder::open(&config.learn.encoder)?;
    let observations = dataset::generate(&config.dataset, |split| {
        progress(&format!("rendering the {} split", split.as_str()));
    })?;
    let render_s = started.elapsed().as_secs_f64();
    progress(&format!(
        "encoding {} images with {}",
        observations.len(),
        encoder.name()
    ));
    let t = Instant::now();
    let mut encoded = Vec::with_capacity(observations.len());
    for o in &observations {
        encoded.push((o.split, o.label.clone(), encoder.encode(&o.image)?));
    }
    let encode_s = t.elapsed().as_secs_f64();
    let train: Vec<Sample> = encoded
        .iter()
        .filter(|(s, _, _)| *s == Split::Train)
        .map(|(_, label, features)| Sample {
            features: features.clone(),
            label: label.clone(),
        })
        .collect();
    progress(&format!(
        "training the retrieval model on {} samples, {} epochs",
        train.len(),
        config.learn.retrieval.epochs
    ));
    let (model, report) = RetrievalModel::train(&config.learn.retrieval, &train)?;
    let means = ClassMeans::fit(&train);
    let labels = model.labels().to_vec();
    let mut splits = Vec::new();
    for split in Split::TESTS {
        let rows: Vec<_> = encoded.iter().filter(|(s, _, _)| *s == split).collect();
        let (mut by_classifier, mut by_retrieval, mut confidence) = (0usize, 0usize, 0.0f64);
        for (_, label, features) in &rows {
            by_classifier += usize::from(means.predict(features) == Some(label));
            let s = model.suggest(features)?;
            by_retrieval += usize::from(s.label == *label);
            confidence += f64::from(s.confidence);
        }
        let n = rows.len().max(1) as f64;
        splits.push(SplitResult {
            split,
            n: rows.len(),
            random: 1.0 / labels.len() as f64,
            classifier: by_classifier as f64 / n,
            retrieval: by_retrieval as f64 / n,
            mean_confidence: confidence / n,
        });
    }
    Ok(EvalReport {
        task: config.dataset.task.clone(),
        encoder: encoder.name().to_owned(),
        labels,
        n_train: train.len(),
        epochs: config.learn.retrieval.epochs,
        seed: config.learn.retrieval.seed,
        final_loss: report.epoch_loss.last().copied().unwrap_or(f32::NAN),
        splits,
        timings: Timings {
            render_s,
            encode_s,
            train_s: report.train_s,
            total_s: started.elapsed().as_secs_f64(),
        },
    })
}

impl EvalReport {
    /// The accuracy table and what it was measured on, as Markdown.
    pub fn markdown(&self) -> String {
        let mut out = format!(
            "Object + skill retrieval on {} ({} labels, {} training samples, {} epochs, seed {}; \
             encoder {}; final triplet loss {:.4})\n\n",
            self.task,
            self.labels.len(),
            self.n_train,
            self.epochs,
            self.seed,
            self.encoder,
            self.final_loss
        );
        out.push_str("| split | n | random | classifier | retrieval | confidence |\n");
        out.push_str("|---|---:|---:|---:|---:|---:|\n");
        for s in &self.splits {
            out.push_str(&format!(
                "| {} | {} | {:.2} | {:.2} | {:.2} | {:.2} |\n",
                s.split.as_str(),
                s.n,
                s.random,
                s.classifier,
                s.retrieval,
                s.mean_confidence
            ));
        }
        let t = &self.timings;
        out.push_str(&format!(
            "\nrender {:.1} s, encode {:.1} s, train {:.1} s, total {:.1} s\n",
            t.render_s, t.encode_s, t.train_s, t.total_s
        ));
        out
    }
}

/// Nearest class mean by cosine similarity on the frozen features.
#[derive(Debug)]
struct ClassMeans {
    /// Each label with its unit-length mean feature vector.
    means: Vec<(Label, Vec<f32>)>,
}

impl ClassMeans {
    fn fit(samples: &[Sample]) -> Self {
        let mut sums: Vec<(Label, Vec<f32>)> = Vec::new();
        for s in samples {
            let unit = unit(&s.features);
            match sums.iter_mut().find(|(l, _)| *l == s.label) {
                Some((_, sum)) => sum.iter_mut().zip(&unit).for_each(|(a, b)| *a += b),
                None => sums.push((s.label.clone(), unit)),
            }
        }
        Self {
            means: sums.into_iter().map(|(l, sum)| (l, unit(&sum))).collect(),
        }
    }

    fn predict(&self, features: &[f32]) -> Option<&Label> {
        let q = unit(features);
        self.means
            .iter()
            .map(|(l, m)| (l, m.iter().zip(&q).map(|(a, b)| a * b).sum::<f32>()))
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(l, _)| l)
    }
}

fn unit(v: &[f32]) -> Vec<f32> {
    let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt().max(1e-12);
    v.iter().map(|x| x / norm).collect()
}
