//! What the experimenter dashboard shows of the running session: the loop's stage with its
//! countdown, the proposal, the decoders' scores, the skills, the BDDL goal atoms, and a live
//! preview of the EEG.

use serde::{Deserialize, Serialize};

/// One decoder output, as bars: a label and a score per option.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq)]
pub struct DecisionView {
    /// `what`, `how`, `where`, `cursor`, `confirm`.
    pub stage: String,
    /// What the scores are: `correlation` (SSVEP CCA), `probability` (MI), `emg_ratio` (EMG
    /// over its threshold: above 1 is a clench).
    pub measure: String,
    pub labels: Vec<String>,
    pub scores: Vec<f64>,
    /// Index of the decoder's choice.
    pub decoded: usize,
    pub at_server_us: i64,
}

/// A ground goal atom and whether it holds now.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq)]
pub struct GoalAtomView {
    pub atom: String,
    pub holds: bool,
}

/// The options of the decision being made, in the index order `ControlCommand::Override`
/// picks from, so an override names exactly one of them.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq)]
pub struct PendingChoice {
    /// `what` (the scene's objects), `how` (skills), `where` (a discrete parameter's options).
    pub stage: String,
    /// What each option is called on screen, in index order.
    pub labels: Vec<String>,
    /// The option proposed now, waiting for confirmation (then `Override` 0 accepts it and 1
    /// rejects it).
    pub proposed: Option<usize>,
}

/// The session as the experimenter sees it; sent on every change.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq)]
pub struct SessionStatus {
    pub task: String,
    /// The loop's stage (`idle`, `what`, `how`, `where`, `confirm`, `execute`, `check_goal`,
    /// `done`, `paused`, `stopped`, or `calibration`).
    pub stage: String,
    /// What happens in it, in words ("Flicker: sponge 6 Hz, stain 7.5 Hz").
    pub detail: String,
    pub since_server_us: i64,
    /// When the current window ends (the countdown), if it has one.
    pub ends_server_us: Option<i64>,
    /// The proposal waiting for confirmation.
    pub proposal: Option<String>,
    /// Skills run so far with their outcomes, then the running one.
    pub skills: Vec<String>,
    pub goal_atoms: Vec<GoalAtomView>,
    /// The latest output of each decoder, newest first.
    pub decisions: Vec<DecisionView>,
    /// The decision being made, when it has discrete options (none while a skill runs or a
    /// position is chosen with the cursor).
    #[serde(default)]
    pub choice: Option<PendingChoice>,
    /// Calibrations in use: MI cross-validated accuracy, EMG margin.
    pub mi_cv_accuracy: Option<f64>,
    pub emg_margin: Option<f64>,
    /// The cursor's 2-class (left vs right hand) MI, cross-validated accuracy.
    #[serde(default)]
    pub mi2_cv_accuracy: Option<f64>,
    /// The SSVEP calibration's cross-validated accuracy: of `[session] ssvep_method`'s TRCA
    /// (plain TRCA's while the method is CCA, which does not use the model).
    #[serde(default)]
    pub ssvep_cv_accuracy: Option<f64>,
}

/// New EEG samples of a few channels for the dashboard's scrolling traces (decimated), µV.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq)]
pub struct EegPreview {
    /// Server time of the first sample.
    pub t_first_server_us: i64,
    /// Rate of the preview (after decimation), Hz.
    pub sfreq_hz: f64,
    pub ch_names: Vec<String>,
    /// Channel-major `(n_channels, n_samples)`, µV.
    pub samples_uv: Vec<Vec<f32>>,
}
