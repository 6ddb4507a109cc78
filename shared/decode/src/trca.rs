//! Task-related component analysis for SSVEP (Nakanishi et al. 2018): from calibration trials
//! with phase-locked onsets, one spatial filter per class maximising the covariance between trials
//! relative to their variance, and a per-class template (the trial mean). A window is scored
//! against each class by the correlation of the filtered window with the filtered template;
//! ensemble TRCA uses all classes' filters at once.

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::filter::{FilterError, Sos};
use crate::gev::{GevError, generalized_eigh};

/// Version of [`FittedTrca`]'s serialized form.
pub const TRCA_MODEL_VERSION: u32 = 1;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrcaConfig {
    pub sfreq_hz: f64,
    /// Mains frequency notched out of every trial and window first, if any.
    pub line_hz: Option<f64>,
    pub notch_q: f64,
}

impl TrcaConfig {
    fn notch(&self) -> Result<Option<Sos>, FilterError> {
        Sos::optional_notch(self.line_hz, self.notch_q, self.sfreq_hz)
    }
}

#[derive(Debug, Error, Clone, PartialEq)]
pub enum TrcaError {
    #[error("{n_trials} trials but {n_labels} labels")]
    Labels { n_trials: usize, n_labels: usize },
    #[error("class {class} has {n_trials} calibration trial(s); TRCA needs at least 2 per class")]
    TooFewTrials { class: usize, n_trials: usize },
    #[error(
        "trial {trial} holds {n_values} values, not {n_channels} channels x {n_samples} samples"
    )]
    Shape {
        trial: usize,
        n_values: usize,
        n_channels: usize,
        n_samples: usize,
    },
    #[error(
        "trial {trial}: channel {channel}, sample {sample} is {value}: every sample must be finite"
    )]
    NotFinite {
        trial: usize,
        channel: usize,
        sample: usize,
        value: f64,
    },
    #[error("class {class}: {source}")]
    Filter { class: usize, source: GevError },
    #[error(transparent)]
    Design(#[from] FilterError),
    #[error("TRCA model version {got} is not supported (this build reads v{want})")]
    Version { got: u32, want: u32 },
    #[error("target {target}: class {class} is not one of the model's {n_classes}")]
    Class {
        target: usize,
        class: usize,
        n_classes: usize,
    },
}

/// A fitted TRCA model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FittedTrca {
    pub model_version: u32,
    pub config: TrcaConfig,
    pub n_channels: usize,
    pub n_samples: usize,
    /// One spatial filter per class, `(n_classes, n_channels)`.
    pub filters: Vec<Vec<f64>>,
    /// One template per class, `(n_classes, n_channels, n_samples)`, notched and centred.
    pub templates: Vec<Vec<f64>>,
}

/// Notch (if configured) and centre each channel: `(n_samples, n_channels)`.
fn prepare(
    notch: Option<&Sos>,
    trial: usize,
    x: &[f64],
    n_channels: usize,
    n_samples: usize,
) -> Result<DMatrix<f64>, TrcaError> {
    if x.len() != n_channels * n_samples {
        return Err(TrcaError::Shape {
            trial,
            n_values: x.len(),
            n_channels,
            n_samples,
        });
    }
    if let Some((i, &value)) = x.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(TrcaError::NotFinite {
            trial,
            channel: i / n_samples,
            sample: i % n_samples,
            value,
        });
    }
    let mut m = DMatrix::from_column_slice(n_samples, n_channels, x);
    if let Some(notch) = notch {
        notch.filtfilt_channels(m.as_mut_slice(), n_channels)?;
    }
    for mut col in m.column_iter_mut() {
        let mean = col.mean();
        col.add_scalar_mut(-mean);
    }
    Ok(m)
}

/// Pearson correlation of two equally long sequences (0 when either is constant).
fn pearson(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        let (dx, dy) = (x - ma, y - mb);
        sab += dx * dy;
        saa += dx * dx;
        sbb += dy * dy;
    }
    if saa == 0.0 || sbb == 0.0 {
        0.0
    } else {
        sab / (saa * sbb).sqrt()
    }
}

impl FittedTrca {
    /// Fit on calibration trials, each `(n_channels, n_samples)` channel-major, labels `0..n_classes`.
    pub fn fit(
        config: TrcaConfig,
        trials: &[&[f64]],
        labels: &[usize],
        n_channels: usize,
        n_samples: usize,
    ) -> Result<Self, TrcaError> {
        if trials.len() != labels.len() {
            return Err(TrcaError::Labels {
                n_trials: trials.len(),
                n_labels: labels.len(),
            });
        }
        let n_classes = labels.iter().max().map_or(0, |m| m + 1);
        let notch = config.notch()?;
        let prepared: Vec<DMatrix<f64>> = trials
            .iter()
            .enumerate()
            .map(|(i, x)| prepare(notch.as_ref(), i, x, n_channels, n_samples))
            .collect::<Result<_, _>>()?;
        let mut filters = Vec::with_capacity(n_classes);
        let mut templates = Vec::with_capacity(n_classes);
        for class in 0..n_classes {
            let members: Vec<&DMatrix<f64>> = prepared
                .iter()
                .zip(labels)
                .filter(|(_, l)| **l == class)
                .map(|(x, _)| x)
                .collect();
            if members.len() < 2 {
                return Err(TrcaError::TooFewTrials {
                    class,
                    n_trials: members.len(),
                });
            }
            // S = sum over trial pairs h1 != h2 of X1^T X2 = (sum X)^T (sum X) - sum X^T X.
            let mut total = DMatrix::zeros(n_samples, n_channels);
            let mut q = DMatrix::zeros(n_channels, n_channels);
            for x in &members {
                total += *x;
                q += x.transpose() * *x;
            }
            let s = total.transpose() * &total - &q;
            let (_, w) =
                generalized_eigh(&s, &q).map_err(|source| TrcaError::Filter { class, source })?;
            filters.push(w.column(0).iter().copied().collect());
            let template = total / members.len() as f64;
            templates.push(template.as_slice().to_vec());
        }
        Ok(Self {
            model_version: TRCA_MODEL_VERSION,
            config,
            n_channels,
            n_samples,
            filters,
            templates,
        })
    }

    pub fn n_classes(&self) -> usize {
        self.filters.len()
    }

    /// Refuse a deserialized model from another version.
    pub fn check_version(&self) -> Result<(), TrcaError> {
        if self.model_version != TRCA_MODEL_VERSION {
            return Err(TrcaError::Version {
                got: self.model_version,
                want: TRCA_MODEL_VERSION,
            });
        }
        Ok(())
    }

    /// The model for windows of the first `n_samples` (at most the calibration's) of each
    /// trial: the templates are cut, the filters kept. A decision may end before the
    /// calibration's window did.
    pub fn truncated(&self, n_samples: usize) -> Self {
        let n = n_samples.min(self.n_samples);
        let templates = self
            .templates
            .iter()
            .map(|t| {
                t.chunks(self.n_samples)
                    .flat_map(|channel| channel[..n].iter().copied())
                    .collect()
            })
            .collect();
        Self {
            n_samples: n,
            templates,
            ..self.clone()
        }
    }

    /// `(n_samples, n_filters)` projection of `x` on the given filters.
    fn project(&self, x: &DMatrix<f64>, classes: &[usize]) -> Vec<f64> {
        let mut out = Vec::with_capacity(self.n_samples * classes.len());
        for &c in classes {
            let w = nalgebra::DVector::from_column_slice(&self.filters[c]);
            out.extend((x * w).iter().copied());
        }
        out
    }

    /// Correlation with each class: plain TRCA (each class's own filter) or ensemble TRCA
    /// (every class's filter) when `ensemble`.
    pub fn scores(&self, window: &[f64], ensemble: bool) -> Result<Vec<f64>, TrcaError> {
        let notch = self.config.notch()?;
        let x = prepare(notch.as_ref(), 0, window, self.n_channels, self.n_samples)?;
        let all: Vec<usize> = (0..self.n_classes()).collect();
        Ok((0..self.n_classes())
            .map(|c| {
                let template =
                    DMatrix::from_column_slice(self.n_samples, self.n_channels, &self.templates[c]);
                let classes = if ensemble { all.clone() } else { vec![c] };
                pearson(
                    &self.project(&x, &classes),
                    &self.project(&template, &classes),
                )
            })
            .collect())
    }
}

/// What [`TrcaWindow`]s are planned from.
#[derive(Debug, Clone, PartialEq)]
pub struct TrcaWindowConfig {
    pub model: FittedTrca,
    /// The model's class of each target, in target order.
    pub classes: Vec<usize>,
    /// Ensemble TRCA (every class's filter) rather than each class's own.
    pub ensemble: bool,
}

/// A fitted model as the decoder of one window length (dynamic stopping's
/// [`crate::stopping::WindowScorer`]): its templates cut to the window, its scores in target
/// order.
#[derive(Debug, Clone)]
pub struct TrcaWindow {
    model: FittedTrca,
    classes: Vec<usize>,
    ensemble: bool,
}

impl TrcaWindow {
    /// The decoder of windows of `n_samples` (longer than the calibration's: its first part).
    pub fn new(config: &TrcaWindowConfig, n_samples: usize) -> Result<Self, TrcaError> {
        let n_classes = config.model.n_classes();
        if let Some((target, &class)) = config
            .classes
            .iter()
            .enumerate()
            .find(|(_, c)| **c >= n_classes)
        {
            return Err(TrcaError::Class {
                target,
                class,
                n_classes,
            });
        }
        Ok(Self {
            model: config.model.truncated(n_samples),
            classes: config.classes.clone(),
            ensemble: config.ensemble,
        })
    }

    /// Samples of the window the model reads.
    pub fn n_samples(&self) -> usize {
        self.model.n_samples
    }

    /// Correlation of each target's class for a `(n_channels, n_samples)` channel-major window
    /// of at least [`TrcaWindow::n_samples`], read for its first that many.
    pub fn target_scores(&self, window: &[f64], n_channels: usize) -> Result<Vec<f64>, TrcaError> {
        let m = self.model.n_samples;
        let n = window.len() / n_channels.max(1);
        if n_channels != self.model.n_channels || n * n_channels != window.len() || n < m {
            return Err(TrcaError::Shape {
                trial: 0,
                n_values: window.len(),
                n_channels: self.model.n_channels,
                n_samples: m,
            });
        }
        let cut: Vec<f64> = window
            .chunks(n.max(1))
            .flat_map(|channel| channel[..m].iter().copied())
            .collect();
        let scores = self.model.scores(&cut, self.ensemble)?;
        Ok(self.classes.iter().map(|&c| scores[c]).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Trials of class `c`: a phase-locked response (fixed per class) on 4 channels plus noise.
    fn trial(c: usize, k: u64) -> Vec<f64> {
        let mut seed = 0x9e37_79b9_7f4a_7c15u64 ^ (k * 7919 + c as u64);
        let mut noise = move || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let f = [8.0, 11.0, 14.0][c];
        (0..4)
            .flat_map(|ch| (0..200).map(move |i| (ch, i)))
            .map(|(ch, i)| {
                let t = i as f64 / 200.0;
                0.4 * (1.0 + ch as f64 * 0.2)
                    * (2.0 * std::f64::consts::PI * f * t + c as f64).sin()
                    + noise()
            })
            .collect()
    }

    #[test]
    fn fits_classifies_and_round_trips() {
        let config = TrcaConfig {
            sfreq_hz: 200.0,
            line_hz: Some(50.0),
            notch_q: 30.0,
        };
        let data: Vec<(Vec<f64>, usize)> = (0..3)
            .flat_map(|c| (0..4).map(move |k| (trial(c, k), c)))
            .collect();
        let trials: Vec<&[f64]> = data.iter().map(|(x, _)| x.as_slice()).collect();
        let labels: Vec<usize> = data.iter().map(|(_, c)| *c).collect();
        let model = FittedTrca::fit(config.clone(), &trials, &labels, 4, 200).unwrap();
        for c in 0..3 {
            for ensemble in [false, true] {
                let s = model.scores(&trial(c, 99), ensemble).unwrap();
                let best = (0..3).max_by(|&a, &b| s[a].total_cmp(&s[b])).unwrap();
                assert_eq!(best, c, "class {c} ensemble {ensemble}: {s:?}");
            }
        }
        let back: FittedTrca =
            serde_json::from_str(&serde_json::to_string(&model).unwrap()).unwrap();
        assert_eq!(back, model);
        back.check_version().unwrap();

        // The first 150 samples of each window still decide, against templates cut as much.
        let short = model.truncated(150);
        assert_eq!((short.n_samples, short.templates[0].len()), (150, 4 * 150));
        assert_eq!(short.templates[1][150..300], model.templates[1][200..350]);
        for c in 0..3 {
            let w: Vec<f64> = trial(c, 98)
                .chunks(200)
                .flat_map(|ch| ch[..150].iter().copied())
                .collect();
            let s = short.scores(&w, true).unwrap();
            let best = (0..3).max_by(|&a, &b| s[a].total_cmp(&s[b])).unwrap();
            assert_eq!(best, c, "class {c}, 150 samples: {s:?}");
        }

        assert!(matches!(
            FittedTrca::fit(config.clone(), &trials[..5], &labels[..5], 4, 200),
            Err(TrcaError::TooFewTrials {
                class: 1,
                n_trials: 1
            })
        ));
        assert!(matches!(
            FittedTrca::fit(config.clone(), &trials, &labels[..3], 4, 200),
            Err(TrcaError::Labels { .. })
        ));
        assert!(matches!(
            model.scores(&[0.0; 10], false),
            Err(TrcaError::Shape { .. })
        ));
    }
}
