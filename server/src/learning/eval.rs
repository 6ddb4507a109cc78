//! `noir learn eval`: the simulator dataset encoded by the frozen encoder, the retrieval model
//! trained on its training split, and its accuracy on each held-out split next to two
//! baselines (paper NOIR, App. 7.1, Table 3):
//! - **random**: a label drawn uniformly from the task's labels; its expected accuracy, 1 / K,
//!   is reported (no draw);
//! - **classifier**: nearest class mean on the frozen features (cosine similarity to each
//!   label's mean training feature vector), the plainest classifier that needs no training loop.
//!
//! And the one-shot point prediction (App. 7.2, [`run_points`]): for each stage with a position,
//! its first training observation and the point on it are remembered; the point is predicted on
//! every held-out observation of that stage, and the squared pixel error is averaged per split,
//! for the feature-map predictor (`noir_learn::PointPredictor` on `[learn.points]`'s backbone,
//! at the best cell's centre and refined) next to three baselines:
//! - **random**: a pixel drawn uniformly over the image;
//! - **random on mask**: a pixel drawn uniformly from the mask of the object the point is about
//!   (a uniform image pixel when that object is out of view);
//! - **pixel**: the same window matching on raw RGB patches on the same grid
//!   ([`noir_learn::FeatureMap::from_rgb`], 8 × 8 pixels a cell).
//!
//! Draws come from one stream seeded by the dataset's seed.

use std::time::Instant;

use noir_learn::{
    Encoder, FeatureMap, Label, LearnConfig, LearnError, OnnxEncoder, OnnxFeatureMaps,
    PointPredictor, RetrievalModel, Sample,
};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{RngCore, SeedableRng};
use serde::Serialize;
use thiserror::Error;

use super::dataset::{self, DatasetConfig, DatasetError, Observation, Split};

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
    /// The one-shot point prediction on the same dataset.
    pub points: PointsReport,
}

/// A method's pixel errors on one split.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PointError {
    /// Mean squared distance to the true point, px².
    pub mse_px2: f64,
    /// Mean distance, px.
    pub mean_error_px: f64,
}

/// One held-out split's point errors per method.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PointsSplitResult {
    pub split: Split,
    /// Observations with a point in view and a remembered example of their stage.
    pub n: usize,
    pub random: PointError,
    pub random_on_mask: PointError,
    pub pixel: PointError,
    /// The feature-map predictor at the best cell's centre.
    pub feature_cell: PointError,
    /// The feature-map predictor refined to sub-cell precision.
    pub feature: PointError,
}

/// The one-shot point prediction's evaluation.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PointsReport {
    pub task: String,
    /// "efficientnet_lite0.onnx:add_92".
    pub backbone: String,
    /// The feature map: `[width_cells, height_cells, dim]`.
    pub map: [usize; 3],
    pub window_cells: usize,
    pub image_width_px: u32,
    pub image_height_px: u32,
    /// Remembered examples: one per stage with a position.
    pub n_examples: usize,
    pub seed: u64,
    pub splits: Vec<PointsSplitResult>,
    /// Wall time of the feature maps and the predictions, s.
    pub predict_s: f64,
    /// Wall time of the whole run (rendering included), s.
    pub total_s: f64,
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
    // The models first: a missing one is reported before minutes of rendering.
    let mut encoder = OnnxEncoder::open(&config.learn.encoder)?;
    let mut maps = OnnxFeatureMaps::open(&config.learn.points)?;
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
    progress(&format!("one-shot points with {}", maps.name()));
    let mut points = points_eval(config, &mut maps, &observations)?;
    points.total_s = started.elapsed().as_secs_f64();
    Ok(EvalReport {
        points,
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

/// The one-shot point prediction alone: render, map, predict and score (see the module docs).
pub fn run_points(
    config: &EvalConfig,
    mut progress: impl FnMut(&str),
) -> Result<PointsReport, EvalError> {
    let started = Instant::now();
    let mut maps = OnnxFeatureMaps::open(&config.learn.points)?;
    let observations = dataset::generate(&config.dataset, |split| {
        progress(&format!("rendering the {} split", split.as_str()));
    })?;
    progress(&format!("one-shot points with {}", maps.name()));
    let mut report = points_eval(config, &mut maps, &observations)?;
    report.total_s = started.elapsed().as_secs_f64();
    Ok(report)
}

/// Side of a pixel-similarity cell's patch, px.
const PIXEL_PATCH_PX: usize = 8;

/// Running sums of one method's errors.
#[derive(Debug, Default, Clone, Copy)]
struct ErrorSum {
    sq_px2: f64,
    dist_px: f64,
    n: usize,
}

impl ErrorSum {
    fn add(&mut self, got: [f64; 2], truth: [f64; 2]) {
        let sq = (got[0] - truth[0]).powi(2) + (got[1] - truth[1]).powi(2);
        self.sq_px2 += sq;
        self.dist_px += sq.sqrt();
        self.n += 1;
    }

    fn mean(&self) -> PointError {
        let n = self.n.max(1) as f64;
        PointError {
            mse_px2: self.sq_px2 / n,
            mean_error_px: self.dist_px / n,
        }
    }
}

/// A uniform draw in `[0, 1)`.
fn unit_draw(rng: &mut ChaCha8Rng) -> f64 {
    f64::from(rng.next_u32() >> 8) / f64::from(1u32 << 24)
}

fn points_eval(
    config: &EvalConfig,
    maps: &mut OnnxFeatureMaps,
    observations: &[Observation],
) -> Result<PointsReport, EvalError> {
    let t = Instant::now();
    let window = config.learn.points.window_cells;
    // One remembered example per stage: its first training observation with the point in view.
    struct Example {
        stage: usize,
        feature_cell: PointPredictor,
        feature: PointPredictor,
        pixel: PointPredictor,
    }
    let mut examples: Vec<Example> = Vec::new();
    let mut shape = [0usize; 3];
    for o in observations.iter().filter(|o| o.split == Split::Train) {
        let Some(point_px) = o.point_px else { continue };
        if examples.iter().any(|e| e.stage == o.stage) {
            continue;
        }
        let map = maps.map(&o.image)?;
        shape = [map.width_cells(), map.height_cells(), map.dim()];
        let pixel_map = FeatureMap::from_rgb(&o.image, shape[0], shape[1], PIXEL_PATCH_PX)?;
        examples.push(Example {
            stage: o.stage,
            feature_cell: PointPredictor::remember(&map, point_px, window, false)?,
            feature: PointPredictor::remember(&map, point_px, window, true)?,
            pixel: PointPredictor::remember(&pixel_map, point_px, window, true)?,
        });
    }
    let mut rng = ChaCha8Rng::seed_from_u64(config.dataset.seed ^ 0x706f_696e_7473);
    let mut splits = Vec::new();
    for split in Split::TESTS {
        let [mut random, mut on_mask, mut pixel, mut cell, mut feature] = [ErrorSum::default(); 5];
        for o in observations.iter().filter(|o| o.split == split) {
            let (Some(truth), Some(example)) =
                (o.point_px, examples.iter().find(|e| e.stage == o.stage))
            else {
                continue;
            };
            let (w, h) = (
                f64::from(o.image.width_px()),
                f64::from(o.image.height_px()),
            );
            let uniform = [unit_draw(&mut rng) * w, unit_draw(&mut rng) * h];
            random.add(uniform, truth);
            let masked = if o.mask_px.is_empty() {
                [unit_draw(&mut rng) * w, unit_draw(&mut rng) * h]
            } else {
                let k = (unit_draw(&mut rng) * o.mask_px.len() as f64) as usize;
                let i = o.mask_px[k.min(o.mask_px.len() - 1)];
                let row_px = o.image.width_px();
                [f64::from(i % row_px) + 0.5, f64::from(i / row_px) + 0.5]
            };
            on_mask.add(masked, truth);
            let map = maps.map(&o.image)?;
            let pixel_map = FeatureMap::from_rgb(&o.image, shape[0], shape[1], PIXEL_PATCH_PX)?;
            pixel.add(example.pixel.predict(&pixel_map)?.point_px, truth);
            cell.add(example.feature_cell.predict(&map)?.point_px, truth);
            feature.add(example.feature.predict(&map)?.point_px, truth);
        }
        splits.push(PointsSplitResult {
            split,
            n: feature.n,
            random: random.mean(),
            random_on_mask: on_mask.mean(),
            pixel: pixel.mean(),
            feature_cell: cell.mean(),
            feature: feature.mean(),
        });
    }
    Ok(PointsReport {
        task: config.dataset.task.clone(),
        backbone: maps.name().to_owned(),
        map: shape,
        window_cells: window,
        image_width_px: config.dataset.width_px,
        image_height_px: config.dataset.height_px,
        n_examples: examples.len(),
        seed: config.dataset.seed,
        splits,
        predict_s: t.elapsed().as_secs_f64(),
        total_s: 0.0,
    })
}

impl PointsReport {
    /// The error table and what it was measured on, as Markdown.
    pub fn markdown(&self) -> String {
        let [w, h, dim] = self.map;
        let mut out = format!(
            "One-shot point prediction on {} ({} remembered examples, one per stage; \
             {}×{} px images; backbone {}, a {w}×{h} map of {dim}; {}×{} window; seed {})\n\n\
             MSE, px² (mean error, px)\n\n",
            self.task,
            self.n_examples,
            self.image_width_px,
            self.image_height_px,
            self.backbone,
            self.window_cells,
            self.window_cells,
            self.seed
        );
        out.push_str(
            "| split | n | random | random on mask | pixel | feature (cell) | feature |\n",
        );
        out.push_str("|---|---:|---:|---:|---:|---:|---:|\n");
        let cell = |e: &PointError| format!("{:.0} ({:.1})", e.mse_px2, e.mean_error_px);
        for s in &self.splits {
            out.push_str(&format!(
                "| {} | {} | {} | {} | {} | {} | {} |\n",
                s.split.as_str(),
                s.n,
                cell(&s.random),
                cell(&s.random_on_mask),
                cell(&s.pixel),
                cell(&s.feature_cell),
                cell(&s.feature)
            ));
        }
        out.push_str(&format!(
            "\nmaps and predictions {:.1} s, total {:.1} s\n",
            self.predict_s, self.total_s
        ));
        out
    }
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
        out.push('\n');
        out.push_str(&self.points.markdown());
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
