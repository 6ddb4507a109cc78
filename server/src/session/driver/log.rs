//! What a session did, as the report reads it: its decisions, skills, rounds and the models
//! it decoded with.

use super::*;

/// One decision of the loop, for the metrics.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DecisionRecord {
    /// `what`, `how`, `where`, `confirm`, `cursor`.
    pub stage: &'static str,
    pub start_us: i64,
    pub end_us: i64,
    pub n_options: usize,
    /// The decoder's choice (index into the options; for `confirm` 1 = clench).
    pub decoded: usize,
    /// What the participant meant, when known (the simulated participant's script).
    pub intended: Option<usize>,
    /// Decoder scores (correlations, probabilities, EMG score over its threshold).
    pub scores: Vec<f64>,
}

/// A skill execution.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SkillRecord {
    pub skill: String,
    pub object_id: String,
    pub start_us: i64,
    pub end_us: i64,
    pub outcome: String,
    pub command: Option<noir_robot::SkillCommand>,
    /// When a clench stopped it: the newest EEG sample of the window that showed it, the
    /// detection, the robot holding still.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub interrupt: Option<InterruptTiming>,
}

/// How fast a clench stopped the robot (server µs).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct InterruptTiming {
    pub window_end_us: i64,
    pub detected_us: i64,
    pub stopped_us: i64,
}

/// How the session went.
#[derive(Debug, Clone, Serialize)]
pub struct SessionLog {
    pub task: String,
    pub start_us: i64,
    pub end_us: i64,
    pub solved: bool,
    pub records: Vec<Record>,
    pub decisions: Vec<DecisionRecord>,
    pub skills: Vec<SkillRecord>,
    /// The goal's ground atoms after the last check.
    pub goal_atoms: Vec<(String, bool)>,
    /// Steps an earlier (killed) run had completed, restored from the journal.
    pub resumed_after_steps: usize,
    pub models: ModelSummary,
    /// The EEG the decisions were made on: the open stream's name (for the replay participant
    /// it names the recorded sets), else `eeg.source`.
    pub eeg_source: String,
    /// What ran the skills: the simulator, or a ROS robot with the simulator as its twin.
    pub robot: String,
    /// What the robot's learning proposed and how each round was decided.
    pub learning: LearningLog,
}

/// The session's learning: whether it ran, and every round (one object-and-skill decision and
/// the skill it started) and cursor run, for the report's with / without learning measures.
#[derive(Debug, Clone, Default, Serialize)]
pub struct LearningLog {
    /// "off: ..." or what compared the scenes and how much was remembered at the start.
    pub status: String,
    pub rounds: Vec<RoundRecord>,
    pub cursors: Vec<CursorRecord>,
}

/// One round: from its start (the learner asked, or the first flicker) until the skill was
/// chosen and then run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RoundRecord {
    pub start_us: i64,
    /// When the object and skill were both confirmed (`None`: the round never got there).
    pub selected_us: Option<i64>,
    pub object_id: Option<String>,
    pub skill: Option<String>,
    /// What the learner proposed, and whether it was accepted.
    pub suggested: Option<Suggested>,
    pub accepted: bool,
}

/// One cursor run for a position parameter.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CursorRecord {
    pub param: String,
    /// The cursor started where the participant put it last time (learned), not at the
    /// skill's default.
    pub learned_start: bool,
    /// Image fractions (x, y) and height fraction (z), at the start and where it settled.
    pub start: [f64; 3],
    pub end: [f64; 3],
    pub n_steps: usize,
}

impl CursorRecord {
    /// How far the cursor was moved: the image-plane distance plus the height's, in fractions
    /// of the image and of the workspace height.
    pub fn distance(&self) -> f64 {
        let dx = self.end[0] - self.start[0];
        let dy = self.end[1] - self.start[1];
        (dx * dx + dy * dy).sqrt() + (self.end[2] - self.start[2]).abs()
    }
}

impl SessionLog {
    /// A session of `task` starting at `start_us`, with nothing done yet.
    pub fn new(task: &str, start_us: i64, models: ModelSummary) -> Self {
        SessionLog {
            task: task.to_owned(),
            start_us,
            end_us: start_us,
            solved: false,
            records: Vec::new(),
            decisions: Vec::new(),
            skills: Vec::new(),
            goal_atoms: Vec::new(),
            resumed_after_steps: 0,
            models,
            eeg_source: String::new(),
            robot: String::new(),
            learning: LearningLog::default(),
        }
    }
}

/// The calibrations the session used.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ModelSummary {
    pub mi_cv_accuracy: Option<f64>,
    pub mi_trials: Option<usize>,
    pub mi_method: Option<String>,
    /// The cursor's 2-class (left vs right hand) MI model.
    pub mi2_cv_accuracy: Option<f64>,
    pub mi2_trials: Option<usize>,
    pub mi2_method: Option<String>,
    pub emg_margin: Option<f64>,
    /// The what-stage's TRCA, when `[session] ssvep_method` used one.
    pub ssvep_method: Option<String>,
    pub ssvep_cv_accuracy: Option<f64>,
    pub ssvep_trials: Option<usize>,
}

impl ModelSummary {
    /// What `models` were fitted on and how well they cross-validated.
    pub fn of(models: &Models) -> Self {
        let method = |m: &crate::session::models::MiModel| m.model.config.method.to_string();
        ModelSummary {
            mi_cv_accuracy: models.mi.as_ref().map(|m| m.cv_accuracy),
            mi_trials: models.mi.as_ref().map(|m| m.n_trials),
            mi_method: models.mi.as_ref().map(method),
            mi2_cv_accuracy: models.mi2.as_ref().map(|m| m.cv_accuracy),
            mi2_trials: models.mi2.as_ref().map(|m| m.n_trials),
            mi2_method: models.mi2.as_ref().map(method),
            emg_margin: models.emg.as_ref().map(|m| m.margin),
            ..ModelSummary::default()
        }
    }

    /// With the SSVEP model `method` decodes by (none for CCA).
    pub fn with_ssvep(mut self, models: &Models, method: crate::config::SsvepMethod) -> Self {
        if let Some(m) = models.ssvep.as_ref().filter(|_| method.is_calibrated()) {
            self.ssvep_method = Some(method.name().to_owned());
            self.ssvep_cv_accuracy = m.cv_accuracy(method);
            self.ssvep_trials = Some(m.n_trials);
        }
        self
    }
}
