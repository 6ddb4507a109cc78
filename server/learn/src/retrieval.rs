//! Retrieval-based few-shot object and skill selection (paper NOIR, Sec. 3.3, Appendix 7.1).
//!
//! Frozen encoder features go through a trainable MLP ([`RetrievalConfig`]: by default 5 hidden
//! layers of 1024 with ReLU, a linear 1024-d output) trained with the triplet loss
//! `max(0, |a - p| - |a - n| + margin)` (Euclidean distances as PyTorch's `TripletMarginLoss`,
//! margin 1) by Adam (lr 1e-3), 40 triplets a batch, 100 epochs. Each epoch every training sample
//! is an anchor once, in a seeded random order; its positive is another sample of the same
//! (object, skill) label and its negative a sample of another label, both drawn from the same
//! seeded stream, so one seed gives one model. The weights start as PyTorch's `nn.Linear` does,
//! uniform in `±1/sqrt(fan_in)`, also from the seed. Gradients are candle's autograd; the Adam
//! update is candle-nn's, fused into one pass ([`crate::adam`]).
//!
//! After training, the memory holds every training sample's embedding and label;
//! [`RetrievalModel::suggest`] embeds new features and proposes the nearest memory entry's label.
//!
//! **Confidence.** With `d_best` the distance to that nearest entry and `d_other` the distance
//! to the nearest entry of any *other* label, `confidence = clamp((d_other - d_best) / margin,
//! 0, 1)`. Training pushes exactly this gap to at least the margin for every training triplet,
//! so 1 means the query is as clearly placed as a satisfied training triplet, 0.5 that the
//! runner-up label is only half a margin farther, 0 a tie. A memory with a single label gives 1
//! (there is nothing to confuse it with); the distance is reported too, so a caller can also
//! refuse queries far from everything seen.

use std::time::Instant;

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::optim::{Optimizer, ParamsAdamW};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{RngCore, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::adam::FusedAdamW;
use crate::{LearnError, RetrievalConfig};

/// Added to the difference before the norm, as PyTorch's `pairwise_distance` does, so the
/// distance between identical embeddings has a gradient.
const DISTANCE_EPS: f32 = 1e-6;

/// What the person chose for an observation.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Label {
    /// The object (e.g. "pot").
    pub object: String,
    /// The skill applied to it (e.g. "pick").
    pub skill: String,
}

impl Label {
    pub fn new(object: impl Into<String>, skill: impl Into<String>) -> Self {
        Self {
            object: object.into(),
            skill: skill.into(),
        }
    }
}

/// One training observation: its encoder features and the label chosen for it.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    pub features: Vec<f32>,
    pub label: Label,
}

/// A proposed (object, skill) for an observation.
#[derive(Debug, Clone, PartialEq)]
pub struct Suggestion {
    pub label: Label,
    /// Euclidean distance in embedding space to the nearest memory entry (whose label this is).
    pub distance: f32,
    /// In [0, 1]; see the module docs for the mapping from distances.
    pub confidence: f32,
}

/// How training went.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainReport {
    /// The mean triplet loss of each epoch, in order.
    pub epoch_loss: Vec<f32>,
    pub n_samples: usize,
    pub n_labels: usize,
    /// Wall time of the whole training, memory included.
    pub train_s: f64,
}

/// The MLP: `layers[i]` is (weight `(in, out)`, bias `(out,)`); a ReLU after every layer but
/// the last. The weights are stored `(in, out)`, not PyTorch's `(out, in)`, so neither the
/// forward product nor the weight gradient needs a transposed operand (a transposed weight made
/// candle's backward pass 2.5 times slower).
#[derive(Debug)]
pub(crate) struct Mlp {
    pub(crate) layers: Vec<(Var, Var)>,
}

impl Mlp {
    fn new(widths: &[usize], rng: &mut ChaCha8Rng) -> Result<Self, candle_core::Error> {
        let layers = widths
            .windows(2)
            .map(|w| {
                let (fan_in, fan_out) = (w[0], w[1]);
                let bound = 1.0 / (fan_in as f32).sqrt();
                let mut uniform = |n: usize| -> Vec<f32> {
                    (0..n).map(|_| bound * (2.0 * unit(rng) - 1.0)).collect()
                };
                let weight =
                    Tensor::from_vec(uniform(fan_in * fan_out), (fan_in, fan_out), &Device::Cpu)?;
                let bias = Tensor::from_vec(uniform(fan_out), fan_out, &Device::Cpu)?;
                Ok((Var::from_tensor(&weight)?, Var::from_tensor(&bias)?))
            })
            .collect::<Result<_, candle_core::Error>>()?;
        Ok(Self { layers })
    }

    fn vars(&self) -> Vec<Var> {
        self.layers
            .iter()
            .flat_map(|(w, b)| [w.clone(), b.clone()])
            .collect()
    }

    /// `(rows, in)` → `(rows, out)`.
    fn forward(&self, x: &Tensor) -> Result<Tensor, candle_core::Error> {
        let last = self.layers.len().saturating_sub(1);
        let mut x = x.clone();
        for (i, (w, b)) in self.layers.iter().enumerate() {
            x = x.matmul(w.as_tensor())?.broadcast_add(b.as_tensor())?;
            if i < last {
                x = x.relu()?;
            }
        }
        Ok(x)
    }
}

/// A uniform number in [0, 1) from the top 24 bits of the stream (exact in f32).
fn unit(rng: &mut ChaCha8Rng) -> f32 {
    (rng.next_u32() >> 8) as f32 / (1u32 << 24) as f32
}

/// A uniform index in `0..n` (`n > 0`); the modulo bias is below 2^-32 · n, irrelevant here.
fn below(rng: &mut ChaCha8Rng, n: usize) -> usize {
    (rng.next_u64() % n as u64) as usize
}

/// The trained MLP and its memory of the training set.
#[derive(Debug)]
pub struct RetrievalModel {
    pub(crate) config: RetrievalConfig,
    pub(crate) feature_dim: usize,
    pub(crate) mlp: Mlp,
    /// Sorted.
    pub(crate) labels: Vec<Label>,
    /// Row-major `(memory_labels.len(), config.output)`.
    pub(crate) memory: Vec<f32>,
    /// Index into `labels` of each memory row.
    pub(crate) memory_labels: Vec<usize>,
}

impl RetrievalModel {
    /// Train on `samples` (at least two labels, each with at least two samples, all with the
    /// same number of finite features) and build the memory from them.
    pub fn train(
        config: &RetrievalConfig,
        samples: &[Sample],
    ) -> Result<(Self, TrainReport), LearnError> {
        let started = Instant::now();
        config.validate()?;
        let (feature_dim, labels, sample_labels) = check_samples(samples)?;
        let tensor = |during| move |source| LearnError::Tensor { during, source };
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        let widths: Vec<usize> = std::iter::once(feature_dim)
            .chain(config.hidden.iter().copied())
            .chain(std::iter::once(config.output))
            .collect();
        let mlp = Mlp::new(&widths, &mut rng).map_err(tensor("initialising the MLP"))?;
        let mut optimizer = FusedAdamW::new(
            mlp.vars(),
            // Adam: AdamW without weight decay is Adam exactly (candle-nn's update, fused).
            ParamsAdamW {
                lr: config.learning_rate,
                weight_decay: 0.0,
                ..ParamsAdamW::default()
            },
        )
        .map_err(tensor("creating the optimiser"))?;
        // The samples of each label, to draw positives and negatives from.
        let mut by_label: Vec<Vec<usize>> = vec![Vec::new(); labels.len()];
        for (i, &l) in sample_labels.iter().enumerate() {
            by_label[l].push(i);
        }
        let n = samples.len();
        let mut order: Vec<usize> = (0..n).collect();
        let mut epoch_loss = Vec::with_capacity(config.epochs);
        let mut rows = Vec::with_capacity(3 * config.batch_size * feature_dim);
        for _ in 0..config.epochs {
            // Fisher-Yates with the seeded stream.
            for i in (1..n).rev() {
                order.swap(i, below(&mut rng, i + 1));
            }
            let mut loss_sum = 0.0f64;
            for anchors in order.chunks(config.batch_size) {
                let b = anchors.len();
                let (mut positives, mut negatives) = (Vec::with_capacity(b), Vec::with_capacity(b));
                for &a in anchors {
                    let same = &by_label[sample_labels[a]];
                    // Another sample of the anchor's label: pick among the others.
                    let k = below(&mut rng, same.len() - 1);
                    let p = same.iter().copied().filter(|&s| s != a).nth(k).unwrap_or(a);
                    // A sample of another label: pick among the n - |same| of them.
                    let k = below(&mut rng, n - same.len());
                    let neg = (0..n)
                        .filter(|&s| sample_labels[s] != sample_labels[a])
                        .nth(k)
                        .unwrap_or(a);
                    positives.push(p);
                    negatives.push(neg);
                }
                rows.clear();
                for &i in anchors.iter().chain(&positives).chain(&negatives) {
                    rows.extend_from_slice(&samples[i].features);
                }
                let loss = triplet_step(&mlp, &mut optimizer, &rows, b, feature_dim, config.margin)
                    .map_err(tensor("training"))?;
                loss_sum += f64::from(loss) * b as f64;
            }
            epoch_loss.push((loss_sum / n as f64) as f32);
        }
        let mut model = Self {
            config: config.clone(),
            feature_dim,
            mlp,
            memory: Vec::new(),
            memory_labels: sample_labels,
            labels,
        };
        let all: Vec<&[f32]> = samples.iter().map(|s| s.features.as_slice()).collect();
        model.memory = model.embed_rows(&all)?;
        let report = TrainReport {
            epoch_loss,
            n_samples: n,
            n_labels: model.labels.len(),
            train_s: started.elapsed().as_secs_f64(),
        };
        Ok((model, report))
    }

    /// Add one observation to the memory without retraining (e.g. a choice the person just
    /// confirmed): later queries near it are answered with `label`, which may be new. The MLP is
    /// unchanged, so a new label is only as well separated as the frozen embedding makes it.
    pub fn remember(&mut self, features: &[f32], label: Label) -> Result<(), LearnError> {
        self.check_features(features, "the remembered observation")?;
        let embedding = self.embed_rows(&[features])?;
        let index = match self.labels.binary_search(&label) {
            Ok(i) => i,
            Err(i) => {
                // Keep `labels` sorted: the rows of labels after the new one move up by one.
                self.labels.insert(i, label);
                for l in &mut self.memory_labels {
                    if *l >= i {
                        *l += 1;
                    }
                }
                i
            }
        };
        self.memory.extend_from_slice(&embedding);
        self.memory_labels.push(index);
        Ok(())
    }

    /// How many observations the memory holds.
    pub fn memory_len(&self) -> usize {
        self.memory_labels.len()
    }

    /// The features' length the model takes.
    pub fn feature_dim(&self) -> usize {
        self.feature_dim
    }

    /// The embedding's length.
    pub fn embedding_dim(&self) -> usize {
        self.config.output
    }

    /// The labels seen in training, sorted.
    pub fn labels(&self) -> &[Label] {
        &self.labels
    }

    /// The embeddings of `features` (each [`Self::feature_dim`] long).
    pub fn embed(&self, features: &[&[f32]]) -> Result<Vec<Vec<f32>>, LearnError> {
        for (i, f) in features.iter().enumerate() {
            self.check_features(f, &format!("feature vector {i}"))?;
        }
        let flat = self.embed_rows(features)?;
        Ok(flat
            .chunks_exact(self.config.output)
            .map(<[f32]>::to_vec)
            .collect())
    }

    /// The (object, skill) of the nearest memory entry to `features`' embedding, with its
    /// distance and confidence (see the module docs).
    pub fn suggest(&self, features: &[f32]) -> Result<Suggestion, LearnError> {
        self.check_features(features, "the query")?;
        let query = self.embed_rows(&[features])?;
        let width = self.config.output;
        // The nearest entry of each label.
        let mut nearest = vec![f32::INFINITY; self.labels.len()];
        for (row, &label) in self.memory.chunks_exact(width).zip(&self.memory_labels) {
            let d2: f32 = row.iter().zip(&query).map(|(m, q)| (m - q) * (m - q)).sum();
            nearest[label] = nearest[label].min(d2);
        }
        let mut best = 0;
        for (l, &d2) in nearest.iter().enumerate() {
            if d2 < nearest[best] {
                best = l;
            }
        }
        let d_best = nearest[best].sqrt();
        let d_other = nearest
            .iter()
            .enumerate()
            .filter(|&(l, _)| l != best)
            .map(|(_, d2)| d2.sqrt())
            .fold(f32::INFINITY, f32::min);
        let confidence = if d_other.is_infinite() {
            1.0
        } else {
            ((d_other - d_best) / self.config.margin).clamp(0.0, 1.0)
        };
        Ok(Suggestion {
            label: self.labels[best].clone(),
            distance: d_best,
            confidence,
        })
    }

    fn check_features(&self, features: &[f32], what: &str) -> Result<(), LearnError> {
        if features.len() != self.feature_dim {
            return Err(LearnError::FeatureCount {
                what: what.to_owned(),
                got: features.len(),
                expected: self.feature_dim,
            });
        }
        if let Some(i) = features.iter().position(|v| !v.is_finite()) {
            return Err(LearnError::Dataset {
                problem: format!(
                    "{what}: feature {i} is {}, not a finite number",
                    features[i]
                ),
            });
        }
        Ok(())
    }

    /// Row-major embeddings of rows already checked to be `feature_dim` long.
    fn embed_rows(&self, rows: &[&[f32]]) -> Result<Vec<f32>, LearnError> {
        let flat: Vec<f32> = rows.iter().flat_map(|r| r.iter().copied()).collect();
        let run = || -> Result<Vec<f32>, candle_core::Error> {
            let x = Tensor::from_vec(flat, (rows.len(), self.feature_dim), &Device::Cpu)?;
            self.mlp.forward(&x)?.flatten_all()?.to_vec1::<f32>()
        };
        run().map_err(|source| LearnError::Tensor {
            during: "embedding",
            source,
        })
    }
}

/// One optimiser step on a batch of `b` triplets: `rows` holds the `b` anchors' features, then
/// the positives', then the negatives'. Returns the batch's mean loss before the step.
fn triplet_step(
    mlp: &Mlp,
    optimizer: &mut FusedAdamW,
    rows: &[f32],
    b: usize,
    feature_dim: usize,
    margin: f32,
) -> Result<f32, candle_core::Error> {
    let x = Tensor::from_slice(rows, (3 * b, feature_dim), &Device::Cpu)?;
    let e = mlp.forward(&x)?;
    let (ea, ep, en) = (
        e.narrow(0, 0, b)?,
        e.narrow(0, b, b)?,
        e.narrow(0, 2 * b, b)?,
    );
    let d_ap = distances(&ea, &ep)?;
    let d_an = distances(&ea, &en)?;
    let loss = ((d_ap - d_an)? + f64::from(margin))?.relu()?.mean_all()?;
    optimizer.backward_step(&loss)?;
    loss.to_dtype(DType::F32)?.to_scalar::<f32>()
}

/// Row-wise `|a - b + eps|`, `(rows, d)` → `(rows,)`.
fn distances(a: &Tensor, b: &Tensor) -> Result<Tensor, candle_core::Error> {
    ((a - b)? + f64::from(DISTANCE_EPS))?.sqr()?.sum(1)?.sqrt()
}

/// The feature length, the sorted labels, and each sample's index into them; refuses data a
/// triplet cannot be drawn from.
fn check_samples(samples: &[Sample]) -> Result<(usize, Vec<Label>, Vec<usize>), LearnError> {
    let bad = |problem: String| Err(LearnError::Dataset { problem });
    let Some(first) = samples.first() else {
        return bad("no samples".into());
    };
    let dim = first.features.len();
    if dim == 0 {
        return bad("sample 0 has no features".into());
    }
    for (i, s) in samples.iter().enumerate() {
        if s.features.len() != dim {
            return Err(LearnError::FeatureCount {
                what: format!(
                    "training sample {i} ({} / {})",
                    s.label.object, s.label.skill
                ),
                got: s.features.len(),
                expected: dim,
            });
        }
        if let Some(j) = s.features.iter().position(|v| !v.is_finite()) {
            return bad(format!(
                "sample {i} ({} / {}): feature {j} is {}, not a finite number",
                s.label.object, s.label.skill, s.features[j]
            ));
        }
    }
    let mut labels: Vec<Label> = samples.iter().map(|s| s.label.clone()).collect();
    labels.sort();
    labels.dedup();
    if labels.len() < 2 {
        return bad(format!(
            "{} label(s); a triplet needs at least two (object, skill) labels",
            labels.len()
        ));
    }
    let index: Vec<usize> = samples
        .iter()
        .map(|s| labels.binary_search(&s.label).unwrap_or_default())
        .collect();
    for (l, label) in labels.iter().enumerate() {
        let count = index.iter().filter(|&&i| i == l).count();
        if count < 2 {
            return bad(format!(
                "{} / {} has {count} sample; each label needs at least two (an anchor and a positive)",
                label.object, label.skill
            ));
        }
    }
    Ok((dim, labels, index))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)] // test code

    use super::*;

    /// `n` points around each of `centres`, Gaussian noise of `spread` (Box-Muller).
    fn clusters(centres: &[Vec<f32>], n: usize, spread: f32, seed: u64) -> Vec<Sample> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut gauss = || {
            let u1 = unit(&mut rng).max(1e-7);
            let u2 = unit(&mut rng);
            (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
        };
        let mut out = Vec::new();
        for (c, centre) in centres.iter().enumerate() {
            for _ in 0..n {
                out.push(Sample {
                    features: centre.iter().map(|&x| x + spread * gauss()).collect(),
                    label: Label::new(
                        format!("object{c}"),
                        if c % 2 == 0 { "pick" } else { "push" },
                    ),
                });
            }
        }
        out
    }

    fn centres(dim: usize, k: usize, seed: u64) -> Vec<Vec<f32>> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..k)
            .map(|_| (0..dim).map(|_| 2.0 * unit(&mut rng) - 1.0).collect())
            .collect()
    }

    fn small() -> RetrievalConfig {
        RetrievalConfig {
            hidden: vec![32, 32],
            output: 16,
            batch_size: 8,
            epochs: 30,
            ..RetrievalConfig::default()
        }
    }

    #[test]
    fn triplet_training_separates_three_clusters() {
        // 3 clusters in 12-d, noise 0.35 a feature: a point lies ~1.2 from its centre, the
        // centres are ~2.8 apart. 15 training samples each, as the dataset has.
        let centres = centres(12, 3, 1);
        let train = clusters(&centres, 15, 0.35, 2);
        let held_out = clusters(&centres, 10, 0.35, 3);
        let (model, report) = RetrievalModel::train(&small(), &train).unwrap();
        let (first, last) = (report.epoch_loss[0], *report.epoch_loss.last().unwrap());
        assert!(
            first > 0.3,
            "untrained loss {first} should be near the margin"
        );
        assert!(
            last < 0.2 * first,
            "loss {first} -> {last}: {:?}",
            report.epoch_loss
        );
        assert_eq!((report.n_samples, report.n_labels), (45, 3));
        let mut right = 0;
        let mut confidence = 0.0;
        for s in &held_out {
            let got = model.suggest(&s.features).unwrap();
            assert!(
                (0.0..=1.0).contains(&got.confidence) && got.distance >= 0.0,
                "{got:?}"
            );
            right += usize::from(got.label == s.label);
            confidence += got.confidence / held_out.len() as f32;
        }
        assert_eq!(
            right,
            held_out.len(),
            "held-out accuracy {right}/{}",
            held_out.len()
        );
        assert!(confidence > 0.5, "mean held-out confidence {confidence}");
        // A point between two clusters is not confident.
        let midpoint: Vec<f32> = centres[0]
            .iter()
            .zip(&centres[1])
            .map(|(a, b)| (a + b) / 2.0)
            .collect();
        let mid = model.suggest(&midpoint).unwrap();
        let near = model.suggest(&centres[0]).unwrap();
        assert!(
            mid.confidence < near.confidence,
            "midpoint {mid:?} vs centre {near:?}"
        );
        assert_eq!(near.label, Label::new("object0", "pick"));
    }

    #[test]
    fn one_seed_one_model() {
        let train = clusters(&centres(6, 2, 4), 4, 0.3, 5);
        let config = RetrievalConfig {
            epochs: 3,
            ..small()
        };
        let (a, ra) = RetrievalModel::train(&config, &train).unwrap();
        let (b, rb) = RetrievalModel::train(&config, &train).unwrap();
        assert_eq!(ra.epoch_loss, rb.epoch_loss);
        assert_eq!(a.memory, b.memory);
        let (c, rc) =
            RetrievalModel::train(&RetrievalConfig { seed: 1, ..config }, &train).unwrap();
        assert_ne!(ra.epoch_loss, rc.epoch_loss);
        assert_ne!(a.memory, c.memory);
        assert_eq!(a.embed(&[&train[0].features]).unwrap()[0].len(), 16);
    }

    #[test]
    fn remembered_observations_answer_later_queries() {
        let centres = centres(8, 3, 6);
        let train = clusters(&centres[..2], 6, 0.1, 7);
        let (mut model, _) = RetrievalModel::train(&small(), &train).unwrap();
        assert_eq!(model.memory_len(), 12);
        let far: Vec<f32> = centres[2].iter().map(|c| c * 4.0 + 3.0).collect();
        let new = Label::new("aaa-first-when-sorted", "pour");
        assert_ne!(model.suggest(&far).unwrap().label, new);
        model.remember(&far, new.clone()).unwrap();
        assert_eq!(model.memory_len(), 13);
        let got = model.suggest(&far).unwrap();
        assert_eq!((got.label, got.distance), (new.clone(), 0.0));
        // The new label sorts first: the old rows still answer with their own labels.
        assert_eq!(model.labels()[0], new);
        for s in &train {
            assert_eq!(model.suggest(&s.features).unwrap().label, s.label);
        }
        // A known label just adds a row.
        model
            .remember(&train[0].features, train[0].label.clone())
            .unwrap();
        assert_eq!((model.memory_len(), model.labels().len()), (14, 3));
        assert!(model.remember(&[1.0], new).is_err());
    }

    #[test]
    fn data_no_triplet_fits_is_refused_by_name() {
        let config = RetrievalConfig {
            epochs: 1,
            ..small()
        };
        let train = |s: &[Sample]| RetrievalModel::train(&config, s).unwrap_err().to_string();
        let sample = |f: Vec<f32>, object: &str| Sample {
            features: f,
            label: Label::new(object, "pick"),
        };
        assert!(train(&[]).contains("no samples"));
        let one_label = [sample(vec![0.0], "cup"), sample(vec![1.0], "cup")];
        assert!(train(&one_label).contains("at least two (object, skill) labels"));
        let lonely = [
            sample(vec![0.0], "cup"),
            sample(vec![1.0], "cup"),
            sample(vec![2.0], "pot"),
        ];
        let e = train(&lonely);
        assert!(e.contains("pot / pick has 1 sample"), "{e}");
        let ragged = [sample(vec![0.0], "cup"), sample(vec![1.0, 2.0], "pot")];
        let e = train(&ragged);
        assert!(
            e.contains("training sample 1 (pot / pick) has 2 features"),
            "{e}"
        );
        let nan = [sample(vec![0.0], "cup"), sample(vec![f32::NAN], "cup")];
        assert!(train(&nan).contains("sample 1 (cup / pick): feature 0 is NaN"));
        let ok = [
            sample(vec![0.0], "cup"),
            sample(vec![0.1], "cup"),
            sample(vec![5.0], "pot"),
            sample(vec![5.1], "pot"),
        ];
        let (model, _) = RetrievalModel::train(&config, &ok).unwrap();
        let e = model.suggest(&[1.0, 2.0]).unwrap_err().to_string();
        assert!(
            e.contains("the query has 2 features, the retrieval model takes 1"),
            "{e}"
        );
        assert!(model.suggest(&[f32::INFINITY]).is_err());
        assert_eq!(model.labels().len(), 2);
    }
}
