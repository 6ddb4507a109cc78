//! SSVEP dynamic stopping and a "no target" outcome, over any window decoder ([`WindowScorer`]).
//!
//! A trial is scored on growing windows that all start `offset_s` after stimulus onset:
//! `min_window_s`, `min_window_s + step_s`, ... up to `max_window_s` (one planned decoder per
//! length, built once). Each step yields two numbers from the target scores:
//!
//! - the **margin** `(best - second) / best`, in [0, 1]: how clearly the best target beats the
//!   runner-up. It is `1 - second / best`, a monotone map onto [0, 1] of the best-to-second
//!   ratio that dynamic-window SSVEP decoders stop on (MetaBCI's dynamic-window FBECCA uses that
//!   ratio as its confidence). It is scale-free, so it means the same for CCA correlations and
//!   for FBCCA's weighted sums, and needs nothing fitted; a softmax probability would need a
//!   temperature per decoder and window length, fitted on the few calibration trials there are.
//! - the **strength** `best / rest_baseline[step]`: the best score over the mean best score of
//!   the calibration rest trials at that window length. Chance correlations grow as windows get
//!   shorter, so one raw-score threshold would reject short-window targets or accept
//!   short-window rest; dividing by the rest level of each length puts all steps on one scale.
//!
//! Decision: a target is selected at the first step whose margin reaches the margin threshold
//! and whose strength is above the strength threshold; at the longest window the best target is
//! selected if it is strong enough, else the outcome is "no target". "No target" waits for the
//! longest window because SSVEPs build up: in a simulation over all 12 Kalunga subjects (0.5 to
//! 4 s windows, calibrated on one session and tested on the other), gating only the stopping step
//! accepted 38 % of the target trials and this rule 54 %, rejecting 90 % and 85 % of rest trials.
//!
//! Calibration ([`Stopper::fit`]), from labelled target trials and rest trials:
//! 1. Margin threshold: for each candidate, the accuracy and mean decision time of the margin
//!    rule alone on the target trials (stop at the first step whose margin reaches it, else at the
//!    longest window). The smallest candidate whose accuracy reaches the target accuracy is
//!    chosen; if none does, the most accurate one, with a [`StoppingWarning`].
//! 2. Strength threshold: each rest trial would be selected if any step where it may be (margin
//!    reached, or the last step) has a strength above the threshold. The threshold is the
//!    `(m+1)`-th largest of the rest trials' largest such strength, `m = floor(rate * n_rest)`,
//!    so at most `m` calibration rest trials are selected.

use std::fmt;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::ssvep::{CcaConfig, CcaPlan, FbccaConfig, FbccaPlan, SsvepError};
use crate::trca::{TrcaWindow, TrcaWindowConfig};

/// Version of [`FittedStopping`]'s serialized form.
pub const STOPPING_MODEL_VERSION: u32 = 1;

/// Most steps a schedule may have: each step plans a decoder.
pub const MAX_STEPS: usize = 256;

/// A decoder planned for one window length that scores every target of a window. Scores must be
/// non-negative, higher meaning more likely (as CCA correlations and FBCCA sums are).
pub trait WindowScorer: Sized {
    /// The settings plans are built from.
    type Config: fmt::Debug;
    /// Short name of the decoder, part of [`WindowScorer::identity`].
    const KIND: &'static str;

    /// Plan the decoder for windows of `n_samples`.
    fn plan(config: &Self::Config, n_samples: usize) -> Result<Self, SsvepError>;

    fn sfreq_hz(config: &Self::Config) -> f64;

    fn n_targets(config: &Self::Config) -> usize;

    /// Score of each target, in target order, for a `(n_channels, n_samples)` window.
    fn scores(&self, window: &[f64], n_channels: usize) -> Result<Vec<f64>, SsvepError>;

    /// The decoder and all its settings, stored in a fitted model: thresholds calibrated on one
    /// decoder mean nothing for another.
    fn identity(config: &Self::Config) -> String {
        format!("{} {config:?}", Self::KIND)
    }
}

impl WindowScorer for CcaPlan {
    type Config = CcaConfig;
    const KIND: &'static str = "cca";

    fn plan(config: &CcaConfig, n_samples: usize) -> Result<Self, SsvepError> {
        CcaPlan::new(config.clone(), n_samples)
    }

    fn sfreq_hz(config: &CcaConfig) -> f64 {
        config.sfreq_hz
    }

    fn n_targets(config: &CcaConfig) -> usize {
        config.freqs_hz.len()
    }

    fn scores(&self, window: &[f64], n_channels: usize) -> Result<Vec<f64>, SsvepError> {
        self.correlations(window, n_channels)
    }
}

impl WindowScorer for FbccaPlan {
    type Config = FbccaConfig;
    const KIND: &'static str = "fbcca";

    fn plan(config: &FbccaConfig, n_samples: usize) -> Result<Self, SsvepError> {
        FbccaPlan::new(config.clone(), n_samples)
    }

    fn sfreq_hz(config: &FbccaConfig) -> f64 {
        config.cca.sfreq_hz
    }

    fn n_targets(config: &FbccaConfig) -> usize {
        config.cca.freqs_hz.len()
    }

    fn scores(&self, window: &[f64], n_channels: usize) -> Result<Vec<f64>, SsvepError> {
        FbccaPlan::scores(self, window, n_channels)
    }
}

impl WindowScorer for TrcaWindow {
    type Config = TrcaWindowConfig;
    const KIND: &'static str = "trca";

    fn plan(config: &TrcaWindowConfig, n_samples: usize) -> Result<Self, SsvepError> {
        Ok(TrcaWindow::new(config, n_samples)?)
    }

    fn sfreq_hz(config: &TrcaWindowConfig) -> f64 {
        config.model.config.sfreq_hz
    }

    fn n_targets(config: &TrcaWindowConfig) -> usize {
        config.classes.len()
    }

    /// Template correlations, a negative one as 0 (no likeness at all).
    fn scores(&self, window: &[f64], n_channels: usize) -> Result<Vec<f64>, SsvepError> {
        let scores = self.target_scores(window, n_channels)?;
        Ok(scores.into_iter().map(|s| s.max(0.0)).collect())
    }

    /// The model's shape and settings, not its numbers (a stored stopping model names it).
    fn identity(config: &TrcaWindowConfig) -> String {
        let m = &config.model;
        format!(
            "{} ensemble {} classes {:?} of {} x {} samples at {} Hz, {:?}",
            Self::KIND,
            config.ensemble,
            config.classes,
            m.n_channels,
            m.n_samples,
            m.config.sfreq_hz,
            m.config
        )
    }
}

/// Which windows a trial is scored on. Times are from stimulus onset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StoppingSchedule {
    /// From onset to the start of every window (gaze shift and visual latency), s.
    pub offset_s: f64,
    /// Length of the first window, s.
    pub min_window_s: f64,
    /// Growth of the window per step, s (at least one sample).
    pub step_s: f64,
    /// Length of the last window, where the decision is made anyway, s.
    pub max_window_s: f64,
}

/// What the calibration aims for.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StoppingCalibration {
    /// Accuracy the margin rule must reach on the calibration targets, in (0, 1].
    pub target_accuracy: f64,
    /// Largest fraction of calibration rest trials that may be selected as a target, in [0, 1).
    pub max_false_selection_rate: f64,
    /// Candidate margin thresholds, each in [0, 1]; the smallest good one wins.
    pub thresholds: Vec<f64>,
}

impl StoppingCalibration {
    /// Candidates 0, 0.01, ..., 1.
    pub fn new(target_accuracy: f64, max_false_selection_rate: f64) -> Self {
        Self {
            target_accuracy,
            max_false_selection_rate,
            thresholds: (0..=100).map(|i| f64::from(i) / 100.0).collect(),
        }
    }

    /// The candidates sorted and without repeats, or what is out of range.
    fn checked_thresholds(&self) -> Result<Vec<f64>, StoppingError> {
        if !(self.target_accuracy > 0.0 && self.target_accuracy <= 1.0) {
            return Err(StoppingError::Setting {
                name: "target_accuracy",
                value: self.target_accuracy,
                expected: "in (0, 1]",
            });
        }
        let rate = self.max_false_selection_rate;
        if !(0.0..1.0).contains(&rate) {
            return Err(StoppingError::Setting {
                name: "max_false_selection_rate",
                value: rate,
                expected: "in [0, 1)",
            });
        }
        if self.thresholds.is_empty() {
            return Err(StoppingError::NoThresholds);
        }
        if let Some((index, &value)) = self
            .thresholds
            .iter()
            .enumerate()
            .find(|(_, t)| !(0.0..=1.0).contains(*t))
        {
            return Err(StoppingError::Threshold { index, value });
        }
        let mut sorted = self.thresholds.clone();
        sorted.sort_by(f64::total_cmp);
        sorted.dedup();
        Ok(sorted)
    }
}

/// Why a stopper cannot be built, calibrated or used.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum StoppingError {
    #[error("{name} is {value}: it must be {expected}")]
    Setting {
        name: &'static str,
        value: f64,
        expected: &'static str,
    },
    #[error("no candidate thresholds given")]
    NoThresholds,
    #[error("candidate threshold {index} is {value}: thresholds must lie in [0, 1]")]
    Threshold { index: usize, value: f64 },
    #[error("step {step} ({window_s} s window): {source}")]
    Plan {
        step: usize,
        window_s: f64,
        source: SsvepError,
    },
    #[error("calibration needs at least one {kind} trial")]
    NoTrials { kind: &'static str },
    #[error("{n_trials} target trials but {n_labels} labels")]
    Labels { n_trials: usize, n_labels: usize },
    #[error("target trial {trial} is labelled {label}, but there are {n_targets} targets")]
    Label {
        trial: usize,
        label: usize,
        n_targets: usize,
    },
    #[error(
        "{kind} trial {trial} holds {n_values} values, not a whole number of {n_channels}-channel samples"
    )]
    Shape {
        kind: &'static str,
        trial: usize,
        n_values: usize,
        n_channels: usize,
    },
    #[error(
        "{kind} trial {trial} has {n_samples} samples after onset; the window needs {needed} (offset included)"
    )]
    TrialTooShort {
        kind: &'static str,
        trial: usize,
        n_samples: usize,
        needed: usize,
    },
    #[error(
        "{kind} trial {trial}: channel {channel}, sample {sample} is {value}: every sample must be finite"
    )]
    NotFinite {
        kind: &'static str,
        trial: usize,
        channel: usize,
        sample: usize,
        value: f64,
    },
    #[error("{kind} trial {trial}, step {step}: {source}")]
    Score {
        kind: &'static str,
        trial: usize,
        step: usize,
        source: SsvepError,
    },
    #[error(
        "rest trials score {baseline} on average at step {step}: no rest level to compare with"
    )]
    FlatRest { step: usize, baseline: f64 },
    #[error("step {step} does not exist: the schedule has {n_steps} steps")]
    Step { step: usize, n_steps: usize },
    #[error("the model was fitted for {field} {model}, but this stopper has {stopper}")]
    Mismatch {
        field: &'static str,
        model: String,
        stopper: String,
    },
    #[error("stopping model version {got} is not supported (this build reads v{want})")]
    Version { got: u32, want: u32 },
}

/// What a trial's windows so far say. Window lengths are s, from `offset_s` after onset;
/// `score` is the decoder's score of the best target, `strength` that score over the rest level.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Decision {
    /// The person looks at target `class`.
    Target {
        class: usize,
        step: usize,
        window_s: f64,
        score: f64,
        strength: f64,
        margin: f64,
    },
    /// At the longest window even the best target was too weak: the person looks at none.
    NoTarget {
        best_class: usize,
        step: usize,
        window_s: f64,
        score: f64,
        strength: f64,
    },
    /// Not yet decided: score the next step when its data has arrived. Never the last step.
    Undecided {
        best_class: usize,
        step: usize,
        window_s: f64,
        strength: f64,
        margin: f64,
    },
}

impl Decision {
    /// The step this decision was made at.
    pub fn step(&self) -> usize {
        match self {
            Self::Target { step, .. }
            | Self::NoTarget { step, .. }
            | Self::Undecided { step, .. } => *step,
        }
    }

    /// The selected target, if any.
    pub fn class(&self) -> Option<usize> {
        match self {
            Self::Target { class, .. } => Some(*class),
            _ => None,
        }
    }
}

/// Accuracy and speed of the margin rule alone at one candidate threshold.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ThresholdOutcome {
    pub margin_threshold: f64,
    /// Fraction of target trials decided as the right target.
    pub accuracy: f64,
    /// Mean time from onset to the decision (offset plus window), s.
    pub mean_decision_s: f64,
    /// Wolpaw ITR at that accuracy and mean decision time.
    pub itr_bits_per_min: f64,
}

/// How the full rule (stopping and "no target" gate) does on a set of trials.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StoppingOutcome {
    pub n_target_trials: usize,
    pub n_rest_trials: usize,
    /// Of the target trials where a target was selected, the fraction with the right one (0 when
    /// none was selected).
    pub selection_accuracy: f64,
    /// Fraction of target trials decided "no target" (0 without target trials).
    pub miss_rate: f64,
    /// Fraction of rest trials where a target was selected (0 without rest trials).
    pub false_selection_rate: f64,
    /// Mean over target trials of the time from onset to the decision, s (0 without targets).
    pub mean_decision_s: f64,
    /// Wolpaw ITR over target trials: accuracy = correct selections / target trials.
    pub itr_bits_per_min: f64,
}

/// Something the calibration could not achieve; the model is still usable.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum StoppingWarning {
    /// No candidate threshold reached the target accuracy; the most accurate one was chosen.
    TargetAccuracyNotReached {
        target_accuracy: f64,
        best_accuracy: f64,
    },
    /// The "no target" gate rejected every calibration target trial: rest and target trials do
    /// not separate.
    NoTargetSelected,
}

impl fmt::Display for StoppingWarning {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::TargetAccuracyNotReached {
                target_accuracy,
                best_accuracy,
            } => write!(
                f,
                "no threshold reaches accuracy {target_accuracy}; the best reaches {best_accuracy}"
            ),
            Self::NoTargetSelected => write!(
                f,
                "the no-target gate rejects every calibration target: targets and rest do not separate"
            ),
        }
    }
}

/// A calibrated stopping rule and no-target gate, for one decoder and schedule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FittedStopping {
    pub model_version: u32,
    /// The decoder and settings it was calibrated with ([`WindowScorer::identity`]).
    pub scorer: String,
    pub n_targets: usize,
    pub n_channels: usize,
    pub sfreq_hz: f64,
    pub schedule: StoppingSchedule,
    /// Window length of each step, samples.
    pub window_samples: Vec<usize>,
    pub calibration: StoppingCalibration,
    /// A step may select its best target when its margin is at least this.
    pub margin_threshold: f64,
    /// The margin rule alone on the calibration targets at `margin_threshold`.
    pub stopping: ThresholdOutcome,
    /// The margin rule alone at every candidate threshold, ascending.
    pub curve: Vec<ThresholdOutcome>,
    /// Mean best score of the calibration rest trials at each step.
    pub rest_baseline: Vec<f64>,
    /// A target is selected only when its strength is above this.
    pub strength_threshold: f64,
    /// The full rule on the calibration trials.
    pub calibrated: StoppingOutcome,
    pub warnings: Vec<StoppingWarning>,
}

impl FittedStopping {
    /// Refuse a deserialized model from another version.
    pub fn check_version(&self) -> Result<(), StoppingError> {
        if self.model_version != STOPPING_MODEL_VERSION {
            return Err(StoppingError::Version {
                got: self.model_version,
                want: STOPPING_MODEL_VERSION,
            });
        }
        Ok(())
    }

    /// The decision at `step` (of `n_steps`) given its scores: the one place the rule lives.
    fn rule(&self, step: usize, n_steps: usize, s: StepScore) -> Decision {
        let window_s = self.window_samples[step] as f64 / self.sfreq_hz;
        let strength = s.score / self.rest_baseline[step];
        let last = step + 1 == n_steps;
        if (last || s.margin >= self.margin_threshold) && strength > self.strength_threshold {
            Decision::Target {
                class: s.best,
                step,
                window_s,
                score: s.score,
                strength,
                margin: s.margin,
            }
        } else if last {
            Decision::NoTarget {
                best_class: s.best,
                step,
                window_s,
                score: s.score,
                strength,
            }
        } else {
            Decision::Undecided {
                best_class: s.best,
                step,
                window_s,
                strength,
                margin: s.margin,
            }
        }
    }

    /// The full rule over precomputed score tables.
    fn outcome(
        &self,
        targets: &[Vec<StepScore>],
        labels: &[usize],
        rest: &[Vec<StepScore>],
    ) -> StoppingOutcome {
        let decide = |steps: &[StepScore]| {
            let n = steps.len();
            steps
                .iter()
                .enumerate()
                .map(|(k, &s)| self.rule(k, n, s))
                .find(|d| !matches!(d, Decision::Undecided { .. }))
        };
        let (mut n_selected, mut n_correct, mut total_s) = (0, 0, 0.0);
        for (steps, &label) in targets.iter().zip(labels) {
            if let Some(d) = decide(steps) {
                total_s += self.decision_time_s(d.step());
                if let Some(class) = d.class() {
                    n_selected += 1;
                    n_correct += usize::from(class == label);
                }
            }
        }
        let n_false = rest
            .iter()
            .filter(|steps| decide(steps).and_then(|d| d.class()).is_some())
            .count();
        let ratio = |a: usize, b: usize| if b == 0 { 0.0 } else { a as f64 / b as f64 };
        let mean_decision_s = if targets.is_empty() {
            0.0
        } else {
            total_s / targets.len() as f64
        };
        StoppingOutcome {
            n_target_trials: targets.len(),
            n_rest_trials: rest.len(),
            selection_accuracy: ratio(n_correct, n_selected),
            miss_rate: ratio(targets.len() - n_selected, targets.len()),
            false_selection_rate: ratio(n_false, rest.len()),
            mean_decision_s,
            itr_bits_per_min: itr_bits_per_min(
                self.n_targets,
                ratio(n_correct, targets.len()),
                mean_decision_s,
            ),
        }
    }

    fn decision_time_s(&self, step: usize) -> f64 {
        self.schedule.offset_s + self.window_samples[step] as f64 / self.sfreq_hz
    }
}

/// Bits per selection by Wolpaw et al. 2002 (Clin. Neurophysiol. 113:767): `log2 N + P log2 P +
/// (1 - P) log2((1 - P) / (N - 1))` for `N` targets at accuracy `P`; 0 at or below chance.
pub fn wolpaw_bits(n_targets: usize, accuracy: f64) -> f64 {
    let n = n_targets as f64;
    if n_targets < 2 || accuracy.is_nan() || accuracy <= 1.0 / n {
        return 0.0;
    }
    let p = accuracy.min(1.0);
    let mut bits = n.log2() + p * p.log2();
    if p < 1.0 {
        bits += (1.0 - p) * ((1.0 - p) / (n - 1.0)).log2();
    }
    bits
}

/// Wolpaw ITR in bits per minute at `decision_s` seconds per selection (0 if that is not positive).
pub fn itr_bits_per_min(n_targets: usize, accuracy: f64, decision_s: f64) -> f64 {
    if decision_s > 0.0 {
        wolpaw_bits(n_targets, accuracy) * 60.0 / decision_s
    } else {
        0.0
    }
}

/// The scores of one step that the rule needs.
#[derive(Debug, Clone, Copy, PartialEq)]
struct StepScore {
    best: usize,
    score: f64,
    margin: f64,
}

impl StepScore {
    fn from_scores(scores: &[f64]) -> Self {
        let (mut best, mut score, mut second) = (0, f64::NEG_INFINITY, 0.0f64);
        for (i, &s) in scores.iter().enumerate() {
            if s > score {
                second = score.max(0.0);
                best = i;
                score = s;
            } else {
                second = second.max(s);
            }
        }
        let margin = if score > 0.0 {
            ((score - second) / score).clamp(0.0, 1.0)
        } else {
            0.0
        };
        Self {
            best,
            score: score.max(0.0),
            margin,
        }
    }
}

/// Dynamic stopping over a decoder `S`, planned once for every window length of a schedule.
#[derive(Debug, Clone)]
pub struct Stopper<S> {
    identity: String,
    sfreq_hz: f64,
    n_targets: usize,
    schedule: StoppingSchedule,
    offset_samples: usize,
    /// Per step: window length in samples and the decoder planned for it.
    steps: Vec<(usize, S)>,
}

impl<S: WindowScorer> Stopper<S> {
    /// Plan the decoder for each window length of `schedule`.
    pub fn new(config: &S::Config, schedule: StoppingSchedule) -> Result<Self, StoppingError> {
        let sfreq_hz = S::sfreq_hz(config);
        if !(sfreq_hz.is_finite() && sfreq_hz > 0.0) {
            return Err(StoppingError::Setting {
                name: "sfreq_hz",
                value: sfreq_hz,
                expected: "positive and finite",
            });
        }
        let (offset_samples, windows) = window_samples(&schedule, sfreq_hz)?;
        let steps = windows
            .into_iter()
            .enumerate()
            .map(|(step, n)| {
                S::plan(config, n)
                    .map(|plan| (n, plan))
                    .map_err(|source| StoppingError::Plan {
                        step,
                        window_s: n as f64 / sfreq_hz,
                        source,
                    })
            })
            .collect::<Result<_, _>>()?;
        Ok(Self {
            identity: S::identity(config),
            sfreq_hz,
            n_targets: S::n_targets(config),
            schedule,
            offset_samples,
            steps,
        })
    }

    pub fn schedule(&self) -> &StoppingSchedule {
        &self.schedule
    }

    pub fn n_steps(&self) -> usize {
        self.steps.len()
    }

    /// Window length of `step`, s.
    pub fn window_s(&self, step: usize) -> Option<f64> {
        self.steps.get(step).map(|(n, _)| *n as f64 / self.sfreq_hz)
    }

    /// Samples after onset a trial must hold before `step` can be scored.
    pub fn samples_needed(&self, step: usize) -> Option<usize> {
        self.steps.get(step).map(|(n, _)| self.offset_samples + n)
    }

    /// Calibrate from target trials (`labels` are target indices) and rest trials, each
    /// `(n_channels, n_samples)` channel-major from onset, long enough for the longest window.
    pub fn fit(
        &self,
        calibration: &StoppingCalibration,
        targets: &[&[f64]],
        labels: &[usize],
        rest: &[&[f64]],
        n_channels: usize,
    ) -> Result<FittedStopping, StoppingError> {
        let thresholds = calibration.checked_thresholds()?;
        if targets.is_empty() {
            return Err(StoppingError::NoTrials { kind: "target" });
        }
        if rest.is_empty() {
            return Err(StoppingError::NoTrials { kind: "rest" });
        }
        self.check_labels(targets, labels)?;
        let target_table = self.table("target", targets, n_channels)?;
        let rest_table = self.table("rest", rest, n_channels)?;
        let n_steps = self.n_steps();
        let curve = self.stopping_curve(&target_table, labels, &thresholds);
        let mut warnings = Vec::new();
        let stopping = match curve
            .iter()
            .find(|row| row.accuracy >= calibration.target_accuracy)
        {
            Some(row) => row.clone(),
            None => {
                // The first of the most accurate: the fastest of them.
                let best = curve.iter().fold(&curve[0], |best, row| {
                    if row.accuracy > best.accuracy {
                        row
                    } else {
                        best
                    }
                });
                warnings.push(StoppingWarning::TargetAccuracyNotReached {
                    target_accuracy: calibration.target_accuracy,
                    best_accuracy: best.accuracy,
                });
                best.clone()
            }
        };
        let margin_threshold = stopping.margin_threshold;

        let rest_baseline: Vec<f64> = (0..n_steps)
            .map(|k| rest_table.iter().map(|steps| steps[k].score).sum::<f64>() / rest.len() as f64)
            .collect();
        if let Some((step, &baseline)) = rest_baseline
            .iter()
            .enumerate()
            .find(|(_, b)| !(b.is_finite() && **b > 0.0))
        {
            return Err(StoppingError::FlatRest { step, baseline });
        }
        let strength_threshold = rest_gate(
            &rest_table,
            &rest_baseline,
            margin_threshold,
            calibration.max_false_selection_rate,
        );

        let mut model = FittedStopping {
            model_version: STOPPING_MODEL_VERSION,
            scorer: self.identity.clone(),
            n_targets: self.n_targets,
            n_channels,
            sfreq_hz: self.sfreq_hz,
            schedule: self.schedule.clone(),
            window_samples: self.steps.iter().map(|(n, _)| *n).collect(),
            calibration: calibration.clone(),
            margin_threshold,
            stopping,
            curve,
            rest_baseline,
            strength_threshold,
            calibrated: StoppingOutcome::default(),
            warnings,
        };
        model.calibrated = model.outcome(&target_table, labels, &rest_table);
        if model.calibrated.miss_rate >= 1.0 {
            model.warnings.push(StoppingWarning::NoTargetSelected);
        }
        Ok(model)
    }

    /// A rule with thresholds set by hand, for a session without SSVEP calibration trials:
    /// select the best target at the first step whose margin reaches `margin_threshold` and
    /// whose raw score is above `min_score` (the rest level is taken as 1 at every step, so
    /// strength is the score itself); at the longest window the best target if its score is
    /// above `min_score`, else no target. Nothing was calibrated: `curve` is empty, `stopping`
    /// and `calibrated` hold no trials (accuracy NaN) and `calibration` lists only the margin.
    pub fn fixed_rule(
        &self,
        n_channels: usize,
        margin_threshold: f64,
        min_score: f64,
    ) -> Result<FittedStopping, StoppingError> {
        if !(0.0..=1.0).contains(&margin_threshold) {
            return Err(StoppingError::Setting {
                name: "margin_threshold",
                value: margin_threshold,
                expected: "in [0, 1]",
            });
        }
        if !(min_score.is_finite() && min_score >= 0.0) {
            return Err(StoppingError::Setting {
                name: "min_score",
                value: min_score,
                expected: "non-negative and finite",
            });
        }
        Ok(FittedStopping {
            model_version: STOPPING_MODEL_VERSION,
            scorer: self.identity.clone(),
            n_targets: self.n_targets,
            n_channels,
            sfreq_hz: self.sfreq_hz,
            schedule: self.schedule.clone(),
            window_samples: self.steps.iter().map(|(n, _)| *n).collect(),
            calibration: StoppingCalibration {
                target_accuracy: 1.0,
                max_false_selection_rate: 0.0,
                thresholds: vec![margin_threshold],
            },
            margin_threshold,
            stopping: ThresholdOutcome {
                margin_threshold,
                accuracy: f64::NAN,
                mean_decision_s: f64::NAN,
                itr_bits_per_min: f64::NAN,
            },
            curve: Vec::new(),
            rest_baseline: vec![1.0; self.steps.len()],
            strength_threshold: min_score,
            calibrated: StoppingOutcome::default(),
            warnings: Vec::new(),
        })
    }

    /// The full rule of `model` on labelled target trials and rest trials (either may be empty),
    /// e.g. held-out ones.
    pub fn evaluate(
        &self,
        model: &FittedStopping,
        targets: &[&[f64]],
        labels: &[usize],
        rest: &[&[f64]],
        n_channels: usize,
    ) -> Result<StoppingOutcome, StoppingError> {
        self.check_model(model, n_channels)?;
        self.check_labels(targets, labels)?;
        let target_table = self.table("target", targets, n_channels)?;
        let rest_table = self.table("rest", rest, n_channels)?;
        Ok(model.outcome(&target_table, labels, &rest_table))
    }

    /// The decision at `step` alone, for a live loop that scores each step once its data has
    /// arrived and stops at the first answer that is not [`Decision::Undecided`]. `trial` is
    /// `(n_channels, n_samples)` channel-major from onset and holds at least
    /// [`Stopper::samples_needed`]`(step)` samples.
    pub fn decide_step(
        &self,
        model: &FittedStopping,
        step: usize,
        trial: &[f64],
        n_channels: usize,
    ) -> Result<Decision, StoppingError> {
        self.check_model(model, n_channels)?;
        if step >= self.n_steps() {
            return Err(StoppingError::Step {
                step,
                n_steps: self.n_steps(),
            });
        }
        let n_samples = self.check_trial("live", 0, trial, n_channels, step)?;
        let s = self.score("live", 0, step, trial, n_samples, n_channels)?;
        Ok(model.rule(step, self.n_steps(), s))
    }

    /// The decision on as much of `trial` (`(n_channels, n_samples)` channel-major from onset) as
    /// it holds: the first decisive step, else [`Decision::Undecided`] at the last step it
    /// covers. It must cover the first step.
    pub fn decide(
        &self,
        model: &FittedStopping,
        trial: &[f64],
        n_channels: usize,
    ) -> Result<Decision, StoppingError> {
        self.check_model(model, n_channels)?;
        let n_samples = self.check_trial("live", 0, trial, n_channels, 0)?;
        // The last step the data covers; then every sample those windows use is checked.
        let covered = self
            .steps
            .iter()
            .take_while(|(n, _)| self.offset_samples + n <= n_samples)
            .count();
        self.check_trial("live", 0, trial, n_channels, covered - 1)?;
        let mut decision = None;
        for step in 0..covered {
            let s = self.score("live", 0, step, trial, n_samples, n_channels)?;
            let d = model.rule(step, self.n_steps(), s);
            if !matches!(d, Decision::Undecided { .. }) {
                return Ok(d);
            }
            decision = Some(d);
        }
        // `covered` >= 1: the first check refuses trials too short for the first step.
        decision.ok_or(StoppingError::Step {
            step: 0,
            n_steps: self.n_steps(),
        })
    }

    /// Time from onset to a decision at `step`, s.
    pub fn decision_time_s(&self, step: usize) -> Option<f64> {
        self.window_s(step).map(|w| self.schedule.offset_s + w)
    }

    /// The margin rule alone on the target trials at each candidate threshold.
    fn stopping_curve(
        &self,
        target_table: &[Vec<StepScore>],
        labels: &[usize],
        thresholds: &[f64],
    ) -> Vec<ThresholdOutcome> {
        let times_s: Vec<f64> = (0..self.n_steps())
            .filter_map(|k| self.decision_time_s(k))
            .collect();
        let n_trials = target_table.len() as f64;
        thresholds
            .iter()
            .map(|&threshold| {
                let (mut n_correct, mut total_s) = (0, 0.0);
                for (steps, &label) in target_table.iter().zip(labels) {
                    let k = steps
                        .iter()
                        .position(|s| s.margin >= threshold)
                        .unwrap_or(steps.len() - 1);
                    n_correct += usize::from(steps[k].best == label);
                    total_s += times_s[k];
                }
                let accuracy = n_correct as f64 / n_trials;
                let mean_decision_s = total_s / n_trials;
                ThresholdOutcome {
                    margin_threshold: threshold,
                    accuracy,
                    mean_decision_s,
                    itr_bits_per_min: itr_bits_per_min(self.n_targets, accuracy, mean_decision_s),
                }
            })
            .collect()
    }

    fn check_labels(&self, targets: &[&[f64]], labels: &[usize]) -> Result<(), StoppingError> {
        if targets.len() != labels.len() {
            return Err(StoppingError::Labels {
                n_trials: targets.len(),
                n_labels: labels.len(),
            });
        }
        if let Some((trial, &label)) = labels
            .iter()
            .enumerate()
            .find(|(_, l)| **l >= self.n_targets)
        {
            return Err(StoppingError::Label {
                trial,
                label,
                n_targets: self.n_targets,
            });
        }
        Ok(())
    }

    /// Refuse a model fitted for another decoder, schedule or montage.
    fn check_model(&self, model: &FittedStopping, n_channels: usize) -> Result<(), StoppingError> {
        model.check_version()?;
        let mismatch = |field, model: String, stopper: String| StoppingError::Mismatch {
            field,
            model,
            stopper,
        };
        if model.scorer != self.identity {
            return Err(mismatch(
                "decoder",
                model.scorer.clone(),
                self.identity.clone(),
            ));
        }
        let windows: Vec<usize> = self.steps.iter().map(|(n, _)| *n).collect();
        if model.schedule != self.schedule || model.window_samples != windows {
            return Err(mismatch(
                "schedule",
                format!("{:?} {:?}", model.schedule, model.window_samples),
                format!("{:?} {windows:?}", self.schedule),
            ));
        }
        if model.n_channels != n_channels {
            return Err(mismatch(
                "n_channels",
                model.n_channels.to_string(),
                n_channels.to_string(),
            ));
        }
        if model.rest_baseline.len() != windows.len() {
            return Err(mismatch(
                "rest_baseline length",
                model.rest_baseline.len().to_string(),
                windows.len().to_string(),
            ));
        }
        Ok(())
    }

    /// Samples per channel of a trial that covers `step` with finite values, or what is wrong.
    fn check_trial(
        &self,
        kind: &'static str,
        index: usize,
        trial: &[f64],
        n_channels: usize,
        step: usize,
    ) -> Result<usize, StoppingError> {
        if n_channels == 0 || !trial.len().is_multiple_of(n_channels) {
            return Err(StoppingError::Shape {
                kind,
                trial: index,
                n_values: trial.len(),
                n_channels,
            });
        }
        let n_samples = trial.len() / n_channels;
        let needed = self.offset_samples + self.steps[step].0;
        if n_samples < needed {
            return Err(StoppingError::TrialTooShort {
                kind,
                trial: index,
                n_samples,
                needed,
            });
        }
        for (channel, x) in trial.chunks_exact(n_samples).enumerate() {
            let span = &x[self.offset_samples..needed];
            if let Some((i, &value)) = span.iter().enumerate().find(|(_, v)| !v.is_finite()) {
                return Err(StoppingError::NotFinite {
                    kind,
                    trial: index,
                    channel,
                    sample: self.offset_samples + i,
                    value,
                });
            }
        }
        Ok(n_samples)
    }

    /// Scores of `step`'s window of a checked trial.
    fn score(
        &self,
        kind: &'static str,
        index: usize,
        step: usize,
        trial: &[f64],
        n_samples: usize,
        n_channels: usize,
    ) -> Result<StepScore, StoppingError> {
        let (n, plan) = &self.steps[step];
        let window: Vec<f64> = trial
            .chunks_exact(n_samples)
            .flat_map(|x| &x[self.offset_samples..self.offset_samples + n])
            .copied()
            .collect();
        let scores = plan
            .scores(&window, n_channels)
            .map_err(|source| StoppingError::Score {
                kind,
                trial: index,
                step,
                source,
            })?;
        Ok(StepScore::from_scores(&scores))
    }

    /// Every step's scores of every trial, `(n_trials, n_steps)`.
    fn table(
        &self,
        kind: &'static str,
        trials: &[&[f64]],
        n_channels: usize,
    ) -> Result<Vec<Vec<StepScore>>, StoppingError> {
        let last = self.n_steps() - 1;
        trials
            .iter()
            .enumerate()
            .map(|(i, trial)| {
                let n_samples = self.check_trial(kind, i, trial, n_channels, last)?;
                (0..self.n_steps())
                    .map(|k| self.score(kind, i, k, trial, n_samples, n_channels))
                    .collect()
            })
            .collect()
    }
}

/// The strength threshold: the `(m+1)`-th largest, `m = floor(rate * n_rest)`, of each rest
/// trial's largest strength over the steps where it may be selected (margin reached, or the last
/// step), so that at most `m` of them are selected. `rest_table` is not empty and `rate` < 1.
fn rest_gate(
    rest_table: &[Vec<StepScore>],
    rest_baseline: &[f64],
    margin_threshold: f64,
    rate: f64,
) -> f64 {
    let mut peaks: Vec<f64> = rest_table
        .iter()
        .map(|steps| {
            let last = steps.len() - 1;
            steps
                .iter()
                .enumerate()
                .filter(|(k, s)| *k == last || s.margin >= margin_threshold)
                .map(|(k, s)| s.score / rest_baseline[k])
                .fold(f64::NEG_INFINITY, f64::max)
        })
        .collect();
    peaks.sort_by(|a, b| b.total_cmp(a));
    let n_allowed = (rate * peaks.len() as f64).floor() as usize;
    peaks[n_allowed.min(peaks.len() - 1)]
}

/// Offset and per-step window lengths in samples, or the setting that is out of range.
fn window_samples(
    schedule: &StoppingSchedule,
    sfreq_hz: f64,
) -> Result<(usize, Vec<usize>), StoppingError> {
    let StoppingSchedule {
        offset_s,
        min_window_s,
        step_s,
        max_window_s,
    } = *schedule;
    let setting = |name, value, expected| StoppingError::Setting {
        name,
        value,
        expected,
    };
    if !(offset_s.is_finite() && offset_s >= 0.0) {
        return Err(setting("offset_s", offset_s, "finite and not negative"));
    }
    if !(min_window_s.is_finite() && min_window_s > 0.0) {
        return Err(setting("min_window_s", min_window_s, "positive and finite"));
    }
    if !(step_s.is_finite() && step_s * sfreq_hz >= 1.0) {
        return Err(setting("step_s", step_s, "finite and at least one sample"));
    }
    if !(max_window_s.is_finite() && max_window_s >= min_window_s) {
        return Err(setting(
            "max_window_s",
            max_window_s,
            "finite and at least min_window_s",
        ));
    }
    // The tolerance keeps e.g. (1.0 - 0.5) / 0.1 = 4.999... from losing its last step.
    let n_steps = ((max_window_s - min_window_s) / step_s + 1e-9).floor() + 1.0;
    if n_steps > MAX_STEPS as f64 {
        return Err(setting(
            "max_window_s",
            max_window_s,
            "within MAX_STEPS steps of min_window_s",
        ));
    }
    let samples = |s: f64| (s * sfreq_hz).round() as usize;
    let mut windows: Vec<usize> = (0..n_steps as usize)
        .map(|k| samples(min_window_s + k as f64 * step_s))
        .collect();
    let last = samples(max_window_s);
    if windows.last().is_some_and(|&n| n < last) {
        windows.push(last);
    }
    if windows.len() > MAX_STEPS {
        return Err(setting(
            "max_window_s",
            max_window_s,
            "within MAX_STEPS steps of min_window_s",
        ));
    }
    Ok((samples(offset_s), windows))
}

#[cfg(test)]
mod tests {
    use super::*;

    const SFREQ_HZ: f64 = 256.0;
    const N_CHANNELS: usize = 4;
    const FREQS_HZ: [f64; 3] = [13.0, 17.0, 21.0];
    /// 0.25 s offset + 2 s longest window.
    const TRIAL_SAMPLES: usize = 576;

    fn cca() -> CcaConfig {
        CcaConfig {
            freqs_hz: FREQS_HZ.to_vec(),
            n_harmonics: 2,
            sfreq_hz: SFREQ_HZ,
            line_hz: Some(50.0),
            notch_q: 30.0,
        }
    }

    fn schedule() -> StoppingSchedule {
        StoppingSchedule {
            offset_s: 0.25,
            min_window_s: 0.5,
            step_s: 0.25,
            max_window_s: 2.0,
        }
    }

    /// A `(4, 576)` trial from onset: an SSVEP at target `class` (with a harmonic) of amplitude
    /// `amp`, or none, plus uniform noise in [-0.5, 0.5) (std 0.29) from `seed`.
    fn trial(class: Option<usize>, amp: f64, seed: u64) -> Vec<f64> {
        let mut state = 0x9e37_79b9_7f4a_7c15u64 ^ seed.wrapping_mul(0x2545_f491_4f6c_dd1d);
        let mut noise = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let mut x = Vec::with_capacity(N_CHANNELS * TRIAL_SAMPLES);
        for c in 0..N_CHANNELS {
            for i in 0..TRIAL_SAMPLES {
                let t = i as f64 / SFREQ_HZ;
                let s = class.map_or(0.0, |k| {
                    let w = 2.0 * std::f64::consts::PI * FREQS_HZ[k];
                    (1.0 - 0.15 * c as f64) * (w * t + 0.4 * c as f64).sin()
                        + 0.3 * (2.0 * w * t).cos()
                });
                x.push(amp * s + noise());
            }
        }
        x
    }

    /// 18 target trials (6 amplitudes per class, weak to strong) and 8 rest trials.
    struct Set {
        targets: Vec<Vec<f64>>,
        labels: Vec<usize>,
        rest: Vec<Vec<f64>>,
    }

    impl Set {
        fn new(seed: u64) -> Self {
            let mut set = Set {
                targets: Vec::new(),
                labels: Vec::new(),
                rest: Vec::new(),
            };
            for class in 0..3 {
                for (k, amp) in [0.04, 0.06, 0.09, 0.13, 0.2, 0.4].into_iter().enumerate() {
                    set.targets
                        .push(trial(Some(class), amp, seed + 10 * class as u64 + k as u64));
                    set.labels.push(class);
                }
            }
            set.rest = (0..8).map(|k| trial(None, 0.0, seed + 100 + k)).collect();
            set
        }

        fn targets(&self) -> Vec<&[f64]> {
            self.targets.iter().map(Vec::as_slice).collect()
        }

        fn rest(&self) -> Vec<&[f64]> {
            self.rest.iter().map(Vec::as_slice).collect()
        }
    }

    fn fitted() -> (Stopper<CcaPlan>, FittedStopping) {
        let stopper = Stopper::<CcaPlan>::new(&cca(), schedule()).unwrap();
        let set = Set::new(1);
        let model = stopper
            .fit(
                &StoppingCalibration::new(0.9, 0.1),
                &set.targets(),
                &set.labels,
                &set.rest(),
                N_CHANNELS,
            )
            .unwrap();
        (stopper, model)
    }

    #[test]
    fn schedule_steps_end_at_the_longest_window() {
        let stopper = Stopper::<CcaPlan>::new(&cca(), schedule()).unwrap();
        let windows: Vec<f64> = (0..stopper.n_steps())
            .map(|k| stopper.window_s(k).unwrap())
            .collect();
        assert_eq!(windows, [0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0]);
        assert_eq!(stopper.samples_needed(6), Some(TRIAL_SAMPLES));
        assert_eq!(stopper.window_s(7), None);
        // Steps that do not divide the span: rounded to samples, and the longest window added.
        let odd = StoppingSchedule {
            offset_s: 0.0,
            min_window_s: 0.5,
            step_s: 0.1,
            max_window_s: 1.05,
        };
        let stopper = Stopper::<CcaPlan>::new(&cca(), odd).unwrap();
        let samples: Vec<usize> = (0..stopper.n_steps())
            .map(|k| stopper.samples_needed(k).unwrap())
            .collect();
        assert_eq!(samples, [128, 154, 179, 205, 230, 256, 269]);
    }

    #[test]
    fn calibration_reaches_the_target_accuracy_with_the_smallest_threshold() {
        let (stopper, model) = fitted();
        assert!(model.warnings.is_empty(), "{:?}", model.warnings);
        assert!(model.stopping.accuracy >= 0.9, "{:?}", model.stopping);
        // Smallest: every smaller candidate falls short of the target.
        for row in model
            .curve
            .iter()
            .filter(|r| r.margin_threshold < model.margin_threshold)
        {
            assert!(row.accuracy < 0.9, "{row:?} before {:?}", model.stopping);
        }
        assert!(
            model.margin_threshold > 0.0,
            "stopping at once would be as good"
        );
        // Strong trials stop early, so the mean is well below the longest decision (2.25 s).
        assert!(model.stopping.mean_decision_s < 1.5, "{:?}", model.stopping);
        assert_eq!(model.calibrated.false_selection_rate, 0.0);
        assert_eq!(model.calibrated.n_target_trials, 18);
        assert!(model.calibrated.miss_rate < 0.3, "{:?}", model.calibrated);
        assert!(
            model.rest_baseline.windows(2).all(|w| w[0] > w[1]),
            "{model:?}"
        );

        // Held-out trials of the same kind.
        let test = Set::new(1000);
        let outcome = stopper
            .evaluate(
                &model,
                &test.targets(),
                &test.labels,
                &test.rest(),
                N_CHANNELS,
            )
            .unwrap();
        assert!(outcome.selection_accuracy >= 0.85, "{outcome:?}");
        assert!(outcome.false_selection_rate <= 0.25, "{outcome:?}");
        assert!(outcome.mean_decision_s < 2.25, "{outcome:?}");
        // Measured: margin >= 0.06, right 17 / 18 by stopping alone at 0.83 s on average; with
        // the gate no rest selected and 3 / 18 targets missed. Held out: all 16 selections
        // right, 2 / 18 missed, no rest selected, 1.15 s on average.
    }

    #[test]
    fn strong_trials_stop_early_weak_ones_wait_and_noise_is_no_target() {
        let (stopper, model) = fitted();
        let strong = trial(Some(1), 0.5, 77);
        match stopper.decide(&model, &strong, N_CHANNELS).unwrap() {
            Decision::Target {
                class: 1, step: 0, ..
            } => {}
            d => panic!("strong 17 Hz trial: {d:?}"),
        }
        let weak = trial(Some(2), 0.07, 78);
        let d = stopper.decide(&model, &weak, N_CHANNELS).unwrap();
        assert!(d.step() > 0, "weak trial decided at once: {d:?}");
        for seed in 80..84 {
            match stopper
                .decide(&model, &trial(None, 0.0, seed), N_CHANNELS)
                .unwrap()
            {
                Decision::NoTarget {
                    step: 6, strength, ..
                } => {
                    assert!(strength <= model.strength_threshold)
                }
                d => panic!("rest trial {seed}: {d:?}"),
            }
        }
        // Only the first step's data: not decided yet, and step by step gives the same answer.
        let first = stopper.samples_needed(0).unwrap();
        let partial: Vec<f64> = weak
            .chunks_exact(TRIAL_SAMPLES)
            .flat_map(|x| &x[..first])
            .copied()
            .collect();
        assert!(matches!(
            stopper.decide(&model, &partial, N_CHANNELS).unwrap(),
            Decision::Undecided { step: 0, .. }
        ));
        let stepwise = (0..stopper.n_steps())
            .map(|k| stopper.decide_step(&model, k, &weak, N_CHANNELS).unwrap())
            .find(|d| !matches!(d, Decision::Undecided { .. }));
        assert_eq!(stepwise, Some(d));
    }

    #[test]
    fn a_fixed_rule_stops_on_its_margin_and_score_floor() {
        let stopper = Stopper::<CcaPlan>::new(&cca(), schedule()).unwrap();
        let model = stopper.fixed_rule(N_CHANNELS, 0.5, 0.3).unwrap();
        assert_eq!(model.rest_baseline.len(), stopper.n_steps());
        // A clear SSVEP clears both at the first step.
        match stopper
            .decide_step(&model, 0, &trial(Some(2), 0.5, 5), N_CHANNELS)
            .unwrap()
        {
            Decision::Target {
                class: 2,
                step: 0,
                margin,
                score,
                ..
            } => assert!(margin >= 0.5 && score > 0.3, "{margin} {score}"),
            d => panic!("strong 21 Hz trial: {d:?}"),
        }
        // Noise: never confident before the end, and too weak at the longest window.
        let rest = trial(None, 0.0, 6);
        let last = stopper.n_steps() - 1;
        for k in 0..last {
            let d = stopper.decide_step(&model, k, &rest, N_CHANNELS).unwrap();
            assert!(matches!(d, Decision::Undecided { .. }), "step {k}: {d:?}");
        }
        assert!(matches!(
            stopper
                .decide_step(&model, last, &rest, N_CHANNELS)
                .unwrap(),
            Decision::NoTarget { .. }
        ));
        // A margin of 1 can never be reached early: only the longest window decides.
        let strict = stopper.fixed_rule(N_CHANNELS, 1.0, 0.0).unwrap();
        let d = stopper
            .decide(&strict, &trial(Some(0), 0.5, 7), N_CHANNELS)
            .unwrap();
        assert!(
            matches!(d, Decision::Target { class: 0, step, .. } if step == last),
            "{d:?}"
        );
        for (margin, floor) in [(1.5, 0.1), (-0.1, 0.1), (0.5, f64::NAN), (0.5, -1.0)] {
            assert!(
                matches!(
                    stopper.fixed_rule(N_CHANNELS, margin, floor),
                    Err(StoppingError::Setting { .. })
                ),
                "{margin} {floor}"
            );
        }
    }

    #[test]
    fn an_unreachable_target_is_reported_not_fatal() {
        // Labels that do not match the signals: no threshold is right 95 % of the time.
        let stopper = Stopper::<CcaPlan>::new(&cca(), schedule()).unwrap();
        let set = Set::new(5);
        let shuffled: Vec<usize> = set.labels.iter().map(|l| (l + 1) % 3).collect();
        let model = stopper
            .fit(
                &StoppingCalibration::new(0.95, 0.1),
                &set.targets(),
                &shuffled,
                &set.rest(),
                N_CHANNELS,
            )
            .unwrap();
        let best = model.curve.iter().map(|r| r.accuracy).fold(0.0, f64::max);
        assert_eq!(
            model.warnings.first(),
            Some(&StoppingWarning::TargetAccuracyNotReached {
                target_accuracy: 0.95,
                best_accuracy: best,
            })
        );
        assert_eq!(model.stopping.accuracy, best);
        // The fastest of the most accurate.
        let first_best = model.curve.iter().find(|r| r.accuracy == best).unwrap();
        assert_eq!(model.margin_threshold, first_best.margin_threshold);
        assert!(!model.warnings[0].to_string().is_empty());
    }

    #[test]
    fn works_over_fbcca_too() {
        // On these synthetic targets FBCCA's best threshold is right 16 / 18 times: aim lower.
        let stopper = Stopper::<FbccaPlan>::new(&FbccaConfig::chen2015(cca()), schedule()).unwrap();
        let set = Set::new(1);
        let model = stopper
            .fit(
                &StoppingCalibration::new(0.85, 0.1),
                &set.targets(),
                &set.labels,
                &set.rest(),
                N_CHANNELS,
            )
            .unwrap();
        assert!(model.scorer.starts_with("fbcca "), "{}", model.scorer);
        assert!(model.warnings.is_empty(), "{:?}", model.warnings);
        assert!(model.stopping.accuracy >= 0.85, "{:?}", model.stopping);
        assert!(matches!(
            stopper.decide(&model, &trial(Some(0), 0.5, 9), N_CHANNELS),
            Ok(Decision::Target { class: 0, .. })
        ));
        // A CCA stopper refuses a model calibrated on FBCCA.
        let cca_stopper = Stopper::<CcaPlan>::new(&cca(), schedule()).unwrap();
        assert!(matches!(
            cca_stopper.decide(&model, &trial(Some(0), 0.5, 9), N_CHANNELS),
            Err(StoppingError::Mismatch {
                field: "decoder",
                ..
            })
        ));
    }

    #[test]
    fn round_trips_and_refuses_other_versions_and_setups() {
        let (stopper, model) = fitted();
        let json = serde_json::to_string(&model).unwrap();
        let back: FittedStopping = serde_json::from_str(&json).unwrap();
        assert_eq!(back, model);
        let x = trial(Some(0), 0.1, 3);
        assert_eq!(
            stopper.decide(&back, &x, N_CHANNELS),
            stopper.decide(&model, &x, N_CHANNELS)
        );

        let newer = FittedStopping {
            model_version: STOPPING_MODEL_VERSION + 1,
            ..model.clone()
        };
        let newer: FittedStopping =
            serde_json::from_str(&serde_json::to_string(&newer).unwrap()).unwrap();
        let refused = Err(StoppingError::Version {
            got: STOPPING_MODEL_VERSION + 1,
            want: STOPPING_MODEL_VERSION,
        });
        assert_eq!(newer.check_version(), refused.clone());
        assert_eq!(stopper.decide(&newer, &x, N_CHANNELS).map(|_| ()), refused);

        let longer = Stopper::<CcaPlan>::new(
            &cca(),
            StoppingSchedule {
                max_window_s: 1.5,
                ..schedule()
            },
        )
        .unwrap();
        assert!(matches!(
            longer.decide(&model, &x, N_CHANNELS),
            Err(StoppingError::Mismatch {
                field: "schedule",
                ..
            })
        ));
        let notch_60 = Stopper::<CcaPlan>::new(
            &CcaConfig {
                line_hz: Some(60.0),
                ..cca()
            },
            schedule(),
        )
        .unwrap();
        assert!(matches!(
            notch_60.decide(&model, &x, N_CHANNELS),
            Err(StoppingError::Mismatch {
                field: "decoder",
                ..
            })
        ));
        assert!(matches!(
            stopper.decide(&model, &x[..3 * TRIAL_SAMPLES], 3),
            Err(StoppingError::Mismatch {
                field: "n_channels",
                ..
            })
        ));
        assert_eq!(
            stopper.decide_step(&model, 7, &x, N_CHANNELS),
            Err(StoppingError::Step {
                step: 7,
                n_steps: 7
            })
        );
    }

    #[test]
    fn bad_settings_are_named() {
        let with = |f: fn(&mut StoppingSchedule)| {
            let mut s = schedule();
            f(&mut s);
            Stopper::<CcaPlan>::new(&cca(), s).map(|_| ())
        };
        for (name, f) in [
            (
                "offset_s",
                (|s| s.offset_s = -0.1) as fn(&mut StoppingSchedule),
            ),
            ("min_window_s", |s| s.min_window_s = f64::NAN),
            ("step_s", |s| s.step_s = 0.0),
            ("step_s", |s| s.step_s = 0.001),
            ("max_window_s", |s| s.max_window_s = 0.4),
            ("max_window_s", |s| s.max_window_s = 1000.0),
        ] {
            assert!(
                matches!(with(f), Err(StoppingError::Setting { name: n, .. }) if n == name),
                "{name}: {:?}",
                with(f)
            );
        }
        // Windows too short for the references are the decoder's error, at the step that fails.
        assert!(matches!(
            with(|s| s.min_window_s = 0.01),
            Err(StoppingError::Plan {
                step: 0,
                source: SsvepError::WindowTooShort { .. },
                ..
            })
        ));

        let stopper = Stopper::<CcaPlan>::new(&cca(), schedule()).unwrap();
        let set = Set::new(1);
        let fit = |c: &StoppingCalibration| {
            stopper
                .fit(c, &set.targets(), &set.labels, &set.rest(), N_CHANNELS)
                .map(|_| ())
        };
        let ok = StoppingCalibration::new(0.9, 0.1);
        let cases = [
            (
                StoppingCalibration {
                    thresholds: vec![0.1, 1.5],
                    ..ok.clone()
                },
                StoppingError::Threshold {
                    index: 1,
                    value: 1.5,
                },
            ),
            (
                StoppingCalibration {
                    thresholds: vec![-0.2],
                    ..ok.clone()
                },
                StoppingError::Threshold {
                    index: 0,
                    value: -0.2,
                },
            ),
            (
                StoppingCalibration {
                    thresholds: vec![],
                    ..ok.clone()
                },
                StoppingError::NoThresholds,
            ),
            (
                StoppingCalibration::new(0.0, 0.1),
                StoppingError::Setting {
                    name: "target_accuracy",
                    value: 0.0,
                    expected: "in (0, 1]",
                },
            ),
            (
                StoppingCalibration::new(1.2, 0.1),
                StoppingError::Setting {
                    name: "target_accuracy",
                    value: 1.2,
                    expected: "in (0, 1]",
                },
            ),
            (
                StoppingCalibration::new(0.9, 1.0),
                StoppingError::Setting {
                    name: "max_false_selection_rate",
                    value: 1.0,
                    expected: "in [0, 1)",
                },
            ),
        ];
        for (calibration, want) in cases {
            assert_eq!(fit(&calibration), Err(want));
        }
        let nan = StoppingCalibration {
            thresholds: vec![f64::NAN],
            ..ok
        };
        assert!(matches!(
            fit(&nan),
            Err(StoppingError::Threshold { index: 0, .. })
        ));
    }

    #[test]
    fn bad_trials_are_named() {
        let stopper = Stopper::<CcaPlan>::new(&cca(), schedule()).unwrap();
        let c = StoppingCalibration::new(0.9, 0.1);
        let set = Set::new(1);
        let (targets, rest) = (set.targets(), set.rest());
        let labels = &set.labels;
        assert_eq!(
            stopper
                .fit(&c, &targets, labels, &[], N_CHANNELS)
                .map(|_| ()),
            Err(StoppingError::NoTrials { kind: "rest" })
        );
        assert_eq!(
            stopper.fit(&c, &[], &[], &rest, N_CHANNELS).map(|_| ()),
            Err(StoppingError::NoTrials { kind: "target" })
        );
        assert_eq!(
            stopper
                .fit(&c, &targets, &labels[1..], &rest, N_CHANNELS)
                .map(|_| ()),
            Err(StoppingError::Labels {
                n_trials: 18,
                n_labels: 17
            })
        );
        let mut bad_labels = labels.clone();
        bad_labels[4] = 3;
        assert_eq!(
            stopper
                .fit(&c, &targets, &bad_labels, &rest, N_CHANNELS)
                .map(|_| ()),
            Err(StoppingError::Label {
                trial: 4,
                label: 3,
                n_targets: 3
            })
        );
        // Trials shorter than offset + longest window (2.25 s = 576 samples).
        let short: Vec<Vec<f64>> = set
            .rest
            .iter()
            .map(|x| {
                x.chunks_exact(TRIAL_SAMPLES)
                    .flat_map(|c| &c[..500])
                    .copied()
                    .collect()
            })
            .collect();
        let short: Vec<&[f64]> = short.iter().map(Vec::as_slice).collect();
        assert_eq!(
            stopper
                .fit(&c, &targets, labels, &short, N_CHANNELS)
                .map(|_| ()),
            Err(StoppingError::TrialTooShort {
                kind: "rest",
                trial: 0,
                n_samples: 500,
                needed: 576
            })
        );
        let mut ragged = set.rest.clone();
        ragged[3].pop();
        let ragged: Vec<&[f64]> = ragged.iter().map(Vec::as_slice).collect();
        assert_eq!(
            stopper
                .fit(&c, &targets, labels, &ragged, N_CHANNELS)
                .map(|_| ()),
            Err(StoppingError::Shape {
                kind: "rest",
                trial: 3,
                n_values: 4 * TRIAL_SAMPLES - 1,
                n_channels: 4
            })
        );
        let mut nan = set.rest.clone();
        nan[2][TRIAL_SAMPLES + 300] = f64::NAN;
        let nan: Vec<&[f64]> = nan.iter().map(Vec::as_slice).collect();
        assert!(matches!(
            stopper.fit(&c, &targets, labels, &nan, N_CHANNELS),
            Err(StoppingError::NotFinite {
                kind: "rest",
                trial: 2,
                channel: 1,
                sample: 300,
                ..
            })
        ));
        // Before the offset a bad sample is never looked at.
        let mut early = set.rest.clone();
        early[2][TRIAL_SAMPLES + 10] = f64::INFINITY;
        let early: Vec<&[f64]> = early.iter().map(Vec::as_slice).collect();
        assert!(
            stopper
                .fit(&c, &targets, labels, &early, N_CHANNELS)
                .is_ok()
        );
        // Flat data is the decoder's error, with the trial and step.
        let mut flat = set.rest.clone();
        flat[1] = vec![1.0; 4 * TRIAL_SAMPLES];
        let flat: Vec<&[f64]> = flat.iter().map(Vec::as_slice).collect();
        assert_eq!(
            stopper
                .fit(&c, &targets, labels, &flat, N_CHANNELS)
                .map(|_| ()),
            Err(StoppingError::Score {
                kind: "rest",
                trial: 1,
                step: 0,
                source: SsvepError::NoSignal
            })
        );
        // Live: too little data for the first step.
        let (stopper, model) = fitted();
        assert!(matches!(
            stopper.decide(&model, &vec![0.5; 4 * 100], N_CHANNELS),
            Err(StoppingError::TrialTooShort {
                kind: "live",
                n_samples: 100,
                needed: 192,
                ..
            })
        ));
    }

    #[test]
    fn wolpaw_itr() {
        assert_eq!(wolpaw_bits(2, 1.0), 1.0);
        assert_eq!(wolpaw_bits(4, 0.25), 0.0);
        assert_eq!(wolpaw_bits(4, 0.1), 0.0);
        assert_eq!(wolpaw_bits(1, 1.0), 0.0);
        // log2 3 + 0.9 log2 0.9 + 0.1 log2 0.05
        assert!((wolpaw_bits(3, 0.9) - 1.015_967).abs() < 1e-6);
        assert_eq!(itr_bits_per_min(2, 1.0, 2.0), 30.0);
        assert_eq!(itr_bits_per_min(2, 1.0, 0.0), 0.0);
    }

    #[test]
    fn margin_is_relative_to_the_best_score() {
        let s = StepScore::from_scores(&[0.2, 0.5, 0.4]);
        assert_eq!(s.best, 1);
        assert!((s.margin - 0.2).abs() < 1e-12 && s.score == 0.5, "{s:?}");
        assert_eq!(StepScore::from_scores(&[0.3, 0.3]).margin, 0.0);
        assert_eq!(StepScore::from_scores(&[0.3]).margin, 1.0);
        assert_eq!(StepScore::from_scores(&[0.0, 0.0]).margin, 0.0);
    }
}
