//! The session loop inside the server: it feeds `noir_session::Session` with what the
//! participant's brain signals decide, and carries out its commands on the participant page
//! (flicker, MI options, confirmation countdown, cursor), the decoders (CCA on the flicker's
//! EEG, the calibrated MI and EMG models) and the simulated robot, until the task's BDDL goal
//! holds. Every record of the loop goes into the session's XDF (`noir-session`) and the
//! dashboard log.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use noir_decode::channels;
use noir_learn::RgbImage;
use noir_protocol::session::{DecisionView, GoalAtomView, PendingChoice, SessionStatus};
use noir_protocol::stimulus::{CursorAxis, CursorPosition, MiCue, Screen};
use noir_protocol::{ControlCommand, LogLevel};
use noir_robot::backend::{RobotBackend, SkillStatus};
use noir_robot::goals::{self, GoalReport};
use noir_robot::skills::{RobotKind, Workspace};
use noir_robot::tiago::TiagoConfig;
use noir_robot::{FrankaSim, TiagoSim, Twinned};
use noir_ros::{RosBackend, Transport};
use noir_session::{
    Command, Event, LoopConfig, ObjectChoice, ParamValue, Proposal, Record, RecordKind, Session,
    SkillCatalog, SkillOutcome, Stage, Suggested,
};
use noir_stimulus::schedule;
use serde::Serialize;

use super::catalog::{self, FrankaCatalog, TiagoCatalog};
use super::habits::{ChosenPosition, CursorStart, Habits, SceneFeatures};
use super::models::{Models, pick_rows, wait_for_eeg};
use super::participant::{self, Script, Want};
use crate::camera::View;
use crate::camera::robot_view::{SimCamera, TiagoCamera, franka_view, tiago_view};
use crate::config::{CursorMode, EegConfig, RobotBackendKind, RobotSection, SessionConfig};
use crate::hub::Hub;
use crate::live::Live;
use crate::live::ssvep::{self, FlickerWindow};
use crate::stimulus::SceneSource;
use crate::stimulus::{RunKind, RunOutcome, RunRecord, Stimulus};
use crate::tasks::tasks_check::{self, Task};

/// XDF stream of the loop's records.
pub const SESSION_STREAM: &str = "noir-session";
/// Who the loop's requests are logged as.
const WHO: &str = "session";
/// How long a decoder waits for the EEG to cover its window.
const EEG_WAIT: Duration = Duration::from_secs(5);
/// EEG older than this is a lost stream, µs.
const EEG_STALE_US: i64 = 2_000_000;
/// Failed decodes in a row before the session gives up.
const MAX_FAILURES: u32 = 6;
/// The robot's simulated time per real-time tick, s (a stop request waits at most this long).
const TICK_S: f64 = 0.02;
/// How often the EMG is looked at while a skill runs.
const MONITOR_POLL: Duration = Duration::from_millis(10);
/// Longest a skill may run, s.
const SKILL_TIMEOUT_S: f64 = 30.0;
/// Camera image aspect (640 × 480).
const ASPECT: f32 = 640.0 / 480.0;
/// The participant accepts a position this close to the one they want, m.
const ACCEPT_TOLERANCE_M: f64 = 0.03;

/// Why the session could not go on.
#[derive(Debug, thiserror::Error)]
pub enum SessionFailure {
    #[error("task {task}: {reason}")]
    Task { task: String, reason: String },
    #[error("{what} failed {MAX_FAILURES} times in a row; last: {reason}")]
    Repeated { what: &'static str, reason: String },
    #[error("no calibrated {0} model: run its calibration first")]
    NoModel(&'static str),
    #[error("the session was stopped")]
    Stopped,
}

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

#[derive(Debug)]
struct RoundScene {
    features: SceneFeatures,
    image: RgbImage,
    png: axum::body::Bytes,
}

/// The round being decided or run, as the driver follows it.
#[derive(Debug)]
struct Round {
    record: RoundRecord,
    /// The round's scene: its features, its image, and the PNG it came from (kept with the
    /// habit).
    scene: Option<RoundScene>,
    positions: Vec<ChosenPosition>,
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
        let method = |m: &super::models::MiModel| m.model.config.method.to_string();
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

/// The loop and everything it drives.
pub struct Runner {
    hub: Arc<Hub>,
    stimulus: Arc<Stimulus>,
    live: Arc<Live>,
    cfg: SessionConfig,
    eeg_cfg: EegConfig,
    task: Task,
    /// What runs the skills: `world` itself, or a ROS robot twinned with it.
    robot: Arc<Mutex<dyn RobotBackend + Send>>,
    /// The simulator (the Franka's physics or the kinematic Tiago): the world model the camera
    /// renders, the catalog reads and the journal restores.
    world: Arc<Mutex<dyn RobotBackend + Send>>,
    /// The ROS robot, when `[robot] backend = "ros"` (the same object as `robot`).
    ros: Option<Arc<Mutex<Twinned<RosBackend>>>>,
    camera: Box<dyn SceneSource>,
    /// Tiago's arm reach, m (what it can grasp without driving).
    reach_m: f64,
    view: View,
    models: Models,
    script: Option<Script>,
    session: Session,
    /// The scene's selectable objects: id and scene index (the loop offers a page at a time).
    offered: Vec<(String, u32)>,
    looked_wrong: bool,
    clenched_once: bool,
    failures: u32,
    log: SessionLog,
    /// What the dashboard shows.
    status: SessionStatus,
    /// The experimenter's commands, when a dashboard started the session.
    inputs: Option<tokio::sync::mpsc::UnboundedReceiver<super::manager::Input>>,
    paused_by_experimenter: bool,
    stop_requested: bool,
    override_pending: Option<usize>,
    /// The decision being made, as the dashboard lists it.
    choice: Choice,
    /// Where completed steps are journalled, and how many an earlier run had completed.
    journal: Option<std::path::PathBuf>,
    step_offset: usize,
    /// The participant's habits (`None`: learning is off, `log.learning.status` says why).
    habits: Option<Box<Habits>>,
    round: Option<Box<Round>>,
}

impl std::fmt::Debug for Runner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Runner")
            .field("task", &self.task.name)
            .field("stage", &self.session.stage())
            .finish_non_exhaustive()
    }
}

/// The loop's settings from `[session]`; `suggestions`: ask the learner first each round.
fn loop_config(cfg: &SessionConfig, suggestions: bool) -> LoopConfig {
    LoopConfig {
        max_alternatives: cfg.max_alternatives,
        // One object per flicker frequency; more are offered page by page.
        targets: cfg.freqs_hz.len(),
        suggestions,
    }
}

fn lock<T: ?Sized>(robot: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    // The simulator's state stays consistent between steps; a panic elsewhere must not stop
    // the robot from being read or halted.
    robot
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

fn describe(proposal: &Proposal) -> String {
    match proposal {
        Proposal::Object { object_id } => format!("object {}", short(object_id)),
        Proposal::Skill { skill } => format!("skill {skill}"),
        Proposal::Suggestion { object_id, skill } => {
            format!("suggested: {} the {}", skill_label(skill), short(object_id))
        }
        Proposal::Param { name, value } => match value {
            ParamValue::Position(p) => {
                format!("{name} ({:.2}, {:.2}, {:.2}) m", p[0], p[1], p[2])
            }
            ParamValue::Choice(i) => format!("{name} option {}", i + 1),
        },
    }
}

/// The options of the decision being made, as the dashboard lists them.
#[derive(Debug, Default)]
struct Choice {
    shown: Option<PendingChoice>,
    /// What each option is (object id, skill name, option label), in `shown`'s order: a
    /// proposal is found among them by value.
    values: Vec<String>,
}

impl Choice {
    /// Follow the loop's next `command`; whether what is shown changed.
    fn update(&mut self, command: &Command) -> bool {
        let (stage, labels, values): (&str, Vec<String>, Vec<String>) = match command {
            Command::DecodeObject { objects } => (
                "what",
                object_labels(objects),
                objects.iter().map(|o| o.object_id.clone()).collect(),
            ),
            Command::DecodeSkill { skills, .. } => (
                "how",
                skills.iter().map(|s| skill_label(s)).collect(),
                skills.clone(),
            ),
            Command::DecodeOption { labels, .. } => ("where", labels.clone(), labels.clone()),
            Command::Confirm { proposal } => {
                let proposed = match proposal {
                    Proposal::Object { object_id: v } | Proposal::Skill { skill: v } => {
                        self.values.iter().position(|x| x == v)
                    }
                    Proposal::Param {
                        value: ParamValue::Choice(i),
                        ..
                    } => Some(*i),
                    Proposal::Param { .. } | Proposal::Suggestion { .. } => None,
                };
                let before = self.shown.clone();
                match (&mut self.shown, proposed) {
                    (Some(shown), Some(i)) if i < shown.labels.len() => shown.proposed = Some(i),
                    // A cursor position: no discrete options to override with.
                    _ => self.shown = None,
                }
                return self.shown != before;
            }
            Command::InterruptRobot => return false,
            Command::ChoosePosition { .. }
            | Command::Suggest { .. }
            | Command::RunSkill { .. }
            | Command::CheckGoal
            | Command::Finished => {
                self.values.clear();
                return self.shown.take().is_some();
            }
        };
        self.values = values;
        self.shown = Some(PendingChoice {
            stage: stage.into(),
            labels,
            proposed: None,
        });
        true
    }
}

/// The objects' names for the experimenter: `sponge`, or the whole id where two share a name.
fn object_labels(objects: &[ObjectChoice]) -> Vec<String> {
    objects
        .iter()
        .map(|o| {
            let name = short(&o.object_id);
            let shared = objects
                .iter()
                .filter(|p| short(&p.object_id) == name)
                .count()
                > 1;
            if shared {
                o.object_id.clone()
            } else {
                name.to_owned()
            }
        })
        .collect()
}

/// `[robot.ros]` as `task` needs it: refused, naming the key, when the robot is not the task's
/// or lacks a pose the task names; a Tiago without named poses is sent the task's own (the
/// simulator's floor plan).
pub fn ros_config_for(
    task: &Task,
    ros: &noir_ros::RosConfig,
) -> Result<noir_ros::RosConfig, String> {
    let wanted = match task.robot {
        tasks_check::TaskRobot::Franka => RobotKind::Franka,
        tasks_check::TaskRobot::Tiago => RobotKind::Tiago,
    };
    if ros.robot != wanted {
        return Err(format!(
            "the task is for the {wanted:?}, and robot.ros.robot is {:?}",
            ros.robot
        ));
    }
    let mut ros = ros.clone();
    if wanted == RobotKind::Tiago && ros.named_poses.is_empty() {
        ros.named_poses = task
            .poses
            .iter()
            .map(|p| {
                let pose = noir_ros::NamedPose {
                    position_m: [p.x_m, p.y_m, 0.0],
                    yaw_rad: p.yaw_rad,
                };
                (p.id.clone(), pose)
            })
            .collect();
    }
    let missing: Vec<&str> = task
        .poses
        .iter()
        .map(|p| p.id.as_str())
        .filter(|id| !ros.named_poses.contains_key(*id))
        .collect();
    if !missing.is_empty() {
        return Err(format!(
            "robot.ros.named_poses lacks the task's poses {missing:?}"
        ));
    }
    Ok(ros)
}

/// The lab's robot for `task` when `[robot] backend = "ros"`, checked against the task and
/// connected (before any calibration, so a wrong setting is found at once); `None` for the
/// simulator.
pub async fn connect_robot(
    task: &Task,
    config: &RobotSection,
) -> Result<Option<RosBackend>, SessionFailure> {
    if config.backend == RobotBackendKind::Sim {
        return Ok(None);
    }
    let fail = |reason: String| SessionFailure::Task {
        task: task.name.clone(),
        reason,
    };
    let ros = ros_config_for(task, &config.ros).map_err(fail)?;
    RosBackend::connect(ros)
        .await
        .map(Some)
        .map_err(|e| fail(format!("robot.ros: {e}")))
}

/// `sponge.n.01_1` → `sponge`.
fn short(id: &str) -> &str {
    id.split('.').next().unwrap_or(id)
}

impl Runner {
    /// A loop for `task` on the simulated Franka, with the calibrated `models` and, for the
    /// simulated participant, its `script`.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        hub: Arc<Hub>,
        stimulus: Arc<Stimulus>,
        live: Arc<Live>,
        cfg: SessionConfig,
        eeg_cfg: EegConfig,
        task: Task,
        models: Models,
        script: Option<Script>,
    ) -> Result<Runner, SessionFailure> {
        let fail = |reason: String| SessionFailure::Task {
            task: task.name.clone(),
            reason,
        };
        let cam = crate::camera::Camera::new(640, 480).map_err(|e| fail(e.to_string()))?;
        let tiago = TiagoConfig {
            poses: task.poses.clone(),
            start: task.start,
            ..TiagoConfig::default()
        };
        let reach_m = tiago.reach_m;
        let (robot, camera): (Arc<Mutex<dyn RobotBackend + Send>>, Box<dyn SceneSource>) =
            match task.robot {
                tasks_check::TaskRobot::Franka => {
                    let sim = FrankaSim::new(&task.scene).map_err(|e| fail(e.to_string()))?;
                    let sim = Arc::new(Mutex::new(sim));
                    let camera = SimCamera::new(cam, Arc::clone(&sim), task.scene.table);
                    (sim, Box::new(camera))
                }
                tasks_check::TaskRobot::Tiago => {
                    let sim = TiagoSim::new(&task.scene, tiago).map_err(|e| fail(e.to_string()))?;
                    let view = tiago_view(&sim.objects(), &task.poses);
                    let sim = Arc::new(Mutex::new(sim));
                    let camera = TiagoCamera::new(cam, Arc::clone(&sim), view);
                    (sim, Box::new(camera))
                }
            };
        // Suggestions once `with_habits` gives it the learner.
        let session = Session::new(loop_config(&cfg, false)).map_err(|e| fail(e.to_string()))?;
        let summary = ModelSummary::of(&models).with_ssvep(&models, cfg.ssvep_method);
        let now = hub.now_us();
        let status = SessionStatus {
            mi_cv_accuracy: summary.mi_cv_accuracy,
            emg_margin: summary.emg_margin,
            mi2_cv_accuracy: summary.mi2_cv_accuracy,
            ssvep_cv_accuracy: models
                .ssvep
                .as_ref()
                .map(|m| m.shown_accuracy(cfg.ssvep_method)),
            ..super::new_status(&task.name, "idle", String::new(), now)
        };
        let eeg_source = live
            .eeg()
            .info()
            .map_or_else(|| live.eeg().spec().to_owned(), |i| i.name);
        let robot_desc = match task.robot {
            tasks_check::TaskRobot::Franka => "simulated Franka (rapier3d)",
            tasks_check::TaskRobot::Tiago => "simulated Tiago (kinematic)",
        };
        Ok(Runner {
            log: SessionLog {
                eeg_source,
                robot: robot_desc.into(),
                ..SessionLog::new(&task.name, now, summary)
            },
            hub,
            stimulus,
            live,
            cfg,
            eeg_cfg,
            task,
            world: Arc::clone(&robot),
            robot,
            ros: None,
            camera,
            reach_m,
            view: franka_view(),
            models,
            script,
            session,
            offered: Vec::new(),
            looked_wrong: false,
            clenched_once: false,
            failures: 0,
            status,
            inputs: None,
            paused_by_experimenter: false,
            stop_requested: false,
            override_pending: None,
            choice: Choice::default(),
            journal: None,
            step_offset: 0,
            habits: None,
            round: None,
        })
    }

    /// Run the skills on `robot` (from [`connect_robot`]; `None`: the simulator), the task's
    /// simulator becoming its twin.
    pub fn with_robot(mut self, robot: Option<RosBackend>) -> Result<Self, SessionFailure> {
        let Some(backend) = robot else {
            return Ok(self);
        };
        let ros = backend.config();
        let wire = match ros.transport {
            Transport::Ros1 => format!("ROS 1 at {}", ros.master_uri),
            Transport::Rosbridge => format!("rosbridge at {}", ros.rosbridge_url),
        };
        self.log.robot = format!(
            "{:?} over {wire} (namespace {}), the simulator as its twin",
            ros.robot, ros.namespace
        );
        let twinned =
            Twinned::new(backend, Arc::clone(&self.world)).map_err(|e| SessionFailure::Task {
                task: self.task.name.clone(),
                reason: e.to_string(),
            })?;
        let twinned = Arc::new(Mutex::new(twinned));
        self.info(format!("session: robot: {}", self.log.robot));
        self.robot = Arc::clone(&twinned) as Arc<Mutex<dyn RobotBackend + Send>>;
        self.ros = Some(twinned);
        Ok(self)
    }

    /// Learn the participant's habits and propose them (`Err`: learning is off, for the reason
    /// given, which the log and the report show).
    pub fn with_habits(mut self, habits: Result<Habits, String>) -> Result<Self, SessionFailure> {
        match habits {
            Ok(h) => {
                self.log.learning.status = format!(
                    "on: {} remembered choices, scenes compared by {}, {}",
                    h.memory().len(),
                    h.encoder_name(),
                    h.points_status()
                );
                self.session = Session::new(loop_config(&self.cfg, true)).map_err(|e| {
                    SessionFailure::Task {
                        task: self.task.name.clone(),
                        reason: e.to_string(),
                    }
                })?;
                self.habits = Some(Box::new(h));
            }
            Err(why) => {
                self.log.learning.status = format!("off: {why}");
                if self.cfg.learning.enabled {
                    self.hub
                        .log(LogLevel::Warn, format!("session learning is off: {why}"));
                }
            }
        }
        self.info(format!("session learning: {}", self.log.learning.status));
        Ok(self)
    }

    /// Take the experimenter's commands from `inputs`.
    pub fn with_inputs(
        mut self,
        inputs: tokio::sync::mpsc::UnboundedReceiver<super::manager::Input>,
    ) -> Self {
        self.inputs = Some(inputs);
        self
    }

    /// Journal every completed step into `path`, and first resume from it: the steps an earlier
    /// (killed) run completed are run again on the fresh scene, and the loop goes on from there.
    pub fn with_journal(mut self, path: std::path::PathBuf) -> Result<Self, SessionFailure> {
        let fail = |e: super::journal::JournalError| SessionFailure::Task {
            task: self.task.name.clone(),
            reason: e.to_string(),
        };
        let entries = super::journal::read(&path).map_err(fail)?;
        let restored = {
            // The twin only: a real robot is already where the earlier run left it.
            let mut sim = lock(&self.world);
            super::journal::replay(&path, &mut *sim, &entries).map_err(fail)?
        };
        if restored > 0 {
            self.info(format!(
                "session: task {} resumes after step {restored} from {}",
                self.task.name,
                path.display()
            ));
        }
        self.step_offset = restored;
        self.log.resumed_after_steps = restored;
        self.journal = Some(path);
        Ok(self)
    }

    fn journal(&self, entry: &super::journal::Entry) {
        if let Some(path) = &self.journal {
            if let Err(e) = super::journal::append(path, entry) {
                self.hub
                    .log(LogLevel::Warn, format!("session journal: {e}"));
            }
        }
    }

    /// The step of the task being worked on (completed steps, this run's and earlier ones).
    fn step(&self) -> usize {
        self.session.n_skills_run() as usize + self.step_offset
    }

    /// Read what the experimenter sent since the last look.
    fn poll_inputs(&mut self) {
        use super::manager::Input;
        let Some(rx) = self.inputs.as_mut() else {
            return;
        };
        while let Ok(input) = rx.try_recv() {
            match input {
                Input::Pause => self.paused_by_experimenter = true,
                Input::Resume => self.paused_by_experimenter = false,
                Input::Override(i) => self.override_pending = Some(i),
                Input::Stop => self.stop_requested = true,
            }
        }
    }

    fn now(&self) -> i64 {
        self.hub.now_us()
    }

    /// What can be done with each object now, by the task's robot.
    fn catalog(&self) -> Box<dyn SkillCatalog + Send> {
        let state = lock(&self.robot).state();
        match self.task.robot {
            tasks_check::TaskRobot::Franka => Box::new(FrankaCatalog::new(state)),
            tasks_check::TaskRobot::Tiago => Box::new(TiagoCatalog {
                state,
                poses: self.task.poses.clone(),
                reach_m: self.reach_m,
            }),
        }
    }

    fn want(&self) -> Option<Want> {
        let state = lock(&self.robot).state();
        self.script.as_ref()?.want(self.step(), &state)
    }

    fn set_intent(&self, intent: crate::acquisition::sim::LiveIntent) {
        if self.script.is_some() {
            self.live.set_sim_intent(intent);
        }
    }

    fn rest(&self) {
        self.set_intent(crate::acquisition::sim::LiveIntent::default());
    }

    fn info(&self, text: String) {
        self.hub.log(LogLevel::Info, text);
    }

    fn flush_records(&mut self) {
        let mut changed = false;
        for r in self.session.take_records() {
            if let Ok(json) = serde_json::to_string(&r) {
                self.live.recorder().marker(SESSION_STREAM, r.t_us, &json);
            }
            self.follow_round(&r);
            if r.what == RecordKind::StageEntered {
                self.status.stage = serde_json::to_value(r.stage)
                    .ok()
                    .and_then(|v| v.as_str().map(str::to_owned))
                    .unwrap_or_default();
                self.status.since_server_us = r.t_us;
                self.status.ends_server_us = None;
                self.status.detail.clear();
                changed = true;
            }
            self.log.records.push(r);
        }
        if changed {
            self.publish();
        }
    }

    /// Note in the round what the loop decided.
    fn follow_round(&mut self, r: &Record) {
        let Some(round) = self.round.as_mut() else {
            return;
        };
        let RecordKind::Confirmed { proposal, .. } = &r.what else {
            return;
        };
        let rec = &mut round.record;
        match proposal {
            Proposal::Object { object_id } => rec.object_id = Some(object_id.clone()),
            Proposal::Skill { skill } => {
                rec.skill = Some(skill.clone());
                rec.selected_us = Some(r.t_us);
            }
            Proposal::Suggestion { object_id, skill } => {
                rec.object_id = Some(object_id.clone());
                rec.skill = Some(skill.clone());
                rec.selected_us = Some(r.t_us);
                rec.accepted = true;
            }
            Proposal::Param {
                name,
                value: ParamValue::Position(p),
            } => round.positions.push(ChosenPosition {
                param: name.clone(),
                position_m: *p,
                image_frac: self.view.project(ASPECT, *p),
            }),
            Proposal::Param { .. } => {}
        }
    }

    /// A round begins (the learner asked, or the first flicker): its scene's features, when
    /// learning.
    fn begin_round(&mut self) {
        let start_us = self.now();
        let scene = self.habits.as_mut().and_then(|habits| {
            let png = self
                .stimulus
                .current_scene()
                .and_then(|info| self.stimulus.scene_png(info.scene_id))?;
            let encoded = RgbImage::decode_png(&png, std::path::Path::new("the current scene"))
                .map_err(|e| e.to_string())
                .and_then(|image| match habits.encode(&image) {
                    Ok(features) => Ok((features, image)),
                    Err(e) => Err(e.to_string()),
                });
            match encoded {
                Ok((features, image)) => Some(RoundScene {
                    features,
                    image,
                    png,
                }),
                Err(e) => {
                    self.hub.log(
                        LogLevel::Warn,
                        format!("session learning: the scene could not be encoded: {e}"),
                    );
                    None
                }
            }
        });
        self.round = Some(Box::new(Round {
            record: RoundRecord {
                start_us,
                selected_us: None,
                object_id: None,
                skill: None,
                suggested: None,
                accepted: false,
            },
            scene,
            positions: Vec::new(),
        }));
    }

    /// The learner's proposal for this round's scene.
    fn suggest(&mut self, objects: &[ObjectChoice]) -> Event {
        let offered: Vec<String> = objects.iter().map(|o| o.object_id.clone()).collect();
        let found = match (self.habits.as_deref(), self.round.as_deref()) {
            (
                Some(habits),
                Some(Round {
                    scene: Some(scene), ..
                }),
            ) => habits.suggest(&scene.features, &offered),
            _ => None,
        };
        let suggested = found.map(|(s, distance)| {
            self.info(format!(
                "session learning: suggests {} the {} (confidence {:.2}, scene distance {distance:.3})",
                s.skill,
                short(&s.object_id),
                s.confidence
            ));
            if let Some(round) = self.round.as_mut() {
                round.record.suggested = Some(s.clone());
            }
            s
        });
        Event::Suggestion { suggested }
    }

    /// The round's skill ended with `outcome` (as `log.skills` records it): the round is
    /// recorded, and remembered when the skill completed.
    fn end_round(&mut self, outcome: &SkillOutcome) {
        let Some(round) = self.round.take() else {
            return;
        };
        let rec = &round.record;
        if let (SkillOutcome::Completed, Some(habits), Some(scene), Some(o), Some(k)) = (
            outcome,
            self.habits.as_mut(),
            &round.scene,
            &rec.object_id,
            &rec.skill,
        ) {
            let t_us = self.hub.now_us();
            if let Err(e) = habits.remember(
                t_us,
                &self.task.name,
                o,
                k,
                round.positions.clone(),
                &scene.features,
                &scene.png,
            ) {
                self.hub.log(
                    LogLevel::Warn,
                    format!("session learning: not remembered: {e}"),
                );
            }
        }
        self.log.learning.rounds.push(round.record);
    }

    /// Where the cursor starts for `param`: where the participant put it last time they ran
    /// this round's skill on its object, found on this scene, else `start`.
    fn cursor_start(&self, param: &str, start: [f64; 3]) -> ([f64; 3], bool) {
        let learned = match (self.habits.as_deref(), self.round.as_deref()) {
            (
                Some(habits),
                Some(Round {
                    scene: Some(scene),
                    record:
                        RoundRecord {
                            object_id: Some(o),
                            skill: Some(k),
                            ..
                        },
                    ..
                }),
            ) => habits.cursor_start(
                &scene.features,
                Some(&scene.image),
                (o, k, param),
                |frac, z_m| self.view.unproject_at_height(ASPECT, frac, z_m),
            ),
            _ => None,
        };
        match learned {
            Some(found) if self.view.project(ASPECT, found.position_m()).is_some() => {
                let p = found.position_m();
                let how = match found {
                    CursorStart::Predicted { score, .. } => format!(
                        "where the participant put it last time, found on this scene (match {score:.2})"
                    ),
                    CursorStart::Remembered { .. } => {
                        "where the participant put it last time".to_owned()
                    }
                };
                self.info(format!(
                    "session where: the {param} cursor starts {how}: ({:.3}, {:.3}, {:.3}) m",
                    p[0], p[1], p[2]
                ));
                (p, true)
            }
            _ => (start, false),
        }
    }

    /// Send the dashboard what the session is doing now.
    fn publish(&self) {
        self.hub.set_session_status(self.status.clone());
    }

    /// Say what the current stage is doing and when its window ends.
    fn detail(&mut self, detail: String, ends_server_us: Option<i64>) {
        self.status.detail = detail;
        self.status.ends_server_us = ends_server_us;
        self.publish();
    }

    /// Show a decoder's output on the dashboard (the newest of each stage).
    fn show_decision(&mut self, measure: &str, labels: Vec<String>) {
        let Some(d) = self.log.decisions.last() else {
            return;
        };
        let view = DecisionView {
            stage: d.stage.into(),
            measure: measure.into(),
            labels,
            scores: d.scores.clone(),
            decoded: d.decoded,
            at_server_us: d.end_us,
        };
        self.status.decisions.retain(|v| v.stage != view.stage);
        self.status.decisions.insert(0, view);
        self.publish();
    }

    /// What the session cannot go on without, if something is missing now: the participant
    /// page, fresh EEG, (when configured) an experimenter dashboard.
    fn missing(&self) -> Option<String> {
        if self.paused_by_experimenter {
            return Some("the experimenter's resume".into());
        }
        if self.stop_requested {
            return None;
        }
        if self.hub.participant_ids().is_empty() {
            return Some("the participant page".into());
        }
        let fresh = self
            .live
            .eeg()
            .span_us()
            .is_some_and(|(_, newest)| self.now() - newest < EEG_STALE_US);
        if !fresh {
            return Some("the EEG stream".into());
        }
        if self.cfg.pause_without_experimenter && !self.hub.has_experimenter() {
            return Some("the experimenter dashboard".into());
        }
        None
    }

    /// Pause the loop until nothing is missing; the commands that restart its stage.
    async fn pause_until_healthy(&mut self) -> Result<Vec<Command>, SessionFailure> {
        let why = self.missing().unwrap_or_default();
        let catalog = self.catalog();
        let now = self.now();
        let _ = self.session.handle(now, Event::Pause, catalog.as_ref());
        self.flush_records();
        self.rest();
        self.hub.log(
            LogLevel::Warn,
            format!("session paused: {why} is gone; it resumes when it is back"),
        );
        self.detail(format!("Paused: waiting for {why}"), None);
        let mut shutdown = self.hub.subscribe_shutdown();
        while let Some(still) = {
            self.poll_inputs();
            self.missing()
        } {
            if *shutdown.borrow_and_update() || self.stop_requested {
                return Err(SessionFailure::Stopped);
            }
            if still != why {
                self.detail(format!("Paused: waiting for {still}"), None);
            }
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
        self.info("session resumed: everything is back".into());
        let catalog = self.catalog();
        let now = self.now();
        let commands = self.session.handle(now, Event::Resume, catalog.as_ref());
        self.flush_records();
        Ok(commands)
    }

    fn failed(&mut self, what: &'static str, reason: String) -> Result<(), SessionFailure> {
        if self.missing().is_some() {
            // Not the decoder's fault: the loop pauses before its next decision.
            self.hub
                .log(LogLevel::Warn, format!("session: {what} failed: {reason}"));
            return Ok(());
        }
        self.failures += 1;
        self.hub
            .log(LogLevel::Warn, format!("session: {what} failed: {reason}"));
        if self.failures >= MAX_FAILURES {
            return Err(SessionFailure::Repeated { what, reason });
        }
        Ok(())
    }

    /// Capture the camera, make it the participant's scene, and offer its objects that some
    /// skill applies to (the loop pages through them, one per flicker frequency at a time).
    fn refresh_scene(&mut self) -> Result<Vec<ObjectChoice>, SessionFailure> {
        let fail = |reason: String| SessionFailure::Task {
            task: self.task.name.clone(),
            reason,
        };
        let info = self
            .stimulus
            .add_scene(self.camera.as_ref())
            .map_err(|e| fail(e.to_string()))?;
        self.stimulus
            .set_current_scene(info.scene_id)
            .map_err(|e| fail(e.to_string()))?;
        let catalog = self.catalog();
        self.offered.clear();
        let mut objects = Vec::new();
        for (i, o) in info.objects.iter().enumerate() {
            if !catalog.skills_for(&o.object_id).is_empty() {
                self.offered.push((o.object_id.clone(), i as u32));
                objects.push(ObjectChoice {
                    object_id: o.object_id.clone(),
                    label: o.label.clone(),
                });
            }
        }
        Ok(objects)
    }

    /// Run the task until its goal holds (or the loop cannot go on).
    pub async fn run(mut self) -> (SessionLog, Result<(), SessionFailure>) {
        let result = self.run_inner().await;
        self.rest();
        self.flush_records();
        self.log.end_us = self.now();
        (self.log, result)
    }

    async fn run_inner(&mut self) -> Result<(), SessionFailure> {
        if self.models.emg.is_none() {
            return Err(SessionFailure::NoModel("EMG"));
        }
        if self.models.mi.is_none() {
            return Err(SessionFailure::NoModel("MI"));
        }
        self.log.start_us = self.now();
        self.info(format!("session: task {} begins", self.task.name));
        let objects = self.refresh_scene()?;
        let catalog = self.catalog();
        let mut queue: VecDeque<Command> = self
            .session
            .handle(self.now(), Event::Start { objects }, catalog.as_ref())
            .into();
        while let Some(command) = queue.pop_front() {
            self.flush_records();
            if matches!(self.session.stage(), Stage::Stopped) {
                return Err(SessionFailure::Stopped);
            }
            let deciding = !matches!(
                command,
                Command::RunSkill { .. } | Command::CheckGoal | Command::Finished
            );
            self.poll_inputs();
            if self.stop_requested {
                return Err(self.stop_now());
            }
            self.show_choice(&command);
            if deciding && self.missing().is_some() {
                // Paused: the stage starts again from scratch when everything is back.
                let restart = self.pause_until_healthy().await?;
                queue = restart.into();
                continue;
            }
            // A round starts with the learner's question, or with the first flicker.
            if matches!(
                command,
                Command::Suggest { .. } | Command::DecodeObject { .. }
            ) && self.round.is_none()
            {
                self.begin_round();
            }
            let event = match command {
                Command::Finished => {
                    self.log.solved = true;
                    self.journal(&super::journal::Entry::Done {
                        t_server_us: self.now(),
                    });
                    self.info(format!(
                        "session: task {} done after {} skills",
                        self.task.name,
                        self.session.n_skills_run()
                    ));
                    return Ok(());
                }
                Command::Suggest { objects } => self.suggest(&objects),
                Command::DecodeObject { objects } => self.decode_object(&objects).await?,
                Command::Confirm { proposal } => self.confirm(&proposal).await?,
                Command::DecodeSkill { object_id, skills } => {
                    self.decode_choice(
                        "how",
                        &format!("What to do with the {}?", short(&object_id)),
                        &skills,
                    )
                    .await?
                }
                Command::DecodeOption { param, labels } => {
                    self.decode_choice("where", &format!("Choose the {param}"), &labels)
                        .await?
                }
                Command::ChoosePosition { param, start } => {
                    self.choose_position(&param, start).await?
                }
                Command::RunSkill {
                    object_id,
                    skill,
                    params,
                } => {
                    let event = self.run_skill(&object_id, &skill, &params).await;
                    if let Event::SkillFinished { outcome } = &event {
                        self.end_round(outcome);
                    }
                    event
                }
                Command::InterruptRobot => continue,
                Command::CheckGoal => self.check_goal()?,
            };
            // The experimenter's decision replaces the decoder's (the session records it as
            // theirs). Outside the confirm stage it is their explicit accept: the loop goes on
            // without a confirmation window.
            self.poll_inputs();
            let confirming = self.session.stage() == Stage::Confirm;
            let event = match (deciding, self.override_pending.take()) {
                (true, Some(index)) => {
                    self.info(if confirming {
                        format!(
                            "session: the experimenter decided option {index} ({})",
                            if index == 0 { "accepted" } else { "rejected" }
                        )
                    } else {
                        format!(
                            "session: the experimenter decided option {index}, accepted by \
                             them (no confirmation window)"
                        )
                    });
                    Event::Override { index }
                }
                _ => event,
            };
            let catalog = self.catalog();
            let now = self.now();
            queue.extend(self.session.handle(now, event, catalog.as_ref()));
        }
        Err(SessionFailure::Task {
            task: self.task.name.clone(),
            reason: format!("the loop stopped in stage {:?}", self.session.stage()),
        })
    }

    /// The experimenter's stop, recorded by the loop.
    fn stop_now(&mut self) -> SessionFailure {
        let catalog = self.catalog();
        let now = self.now();
        let _ = self.session.handle(now, Event::Stop, catalog.as_ref());
        self.flush_records();
        SessionFailure::Stopped
    }

    /// Put the options of the decision `command` makes (or the proposal it confirms) on the
    /// dashboard, so an override's index names exactly one of them.
    fn show_choice(&mut self, command: &Command) {
        if self.choice.update(command) {
            self.status.choice = self.choice.shown.clone();
            self.publish();
        }
    }

    /// The first trial window of run `run_id`: (start, end) on the server clock.
    fn first_window(&self, run_id: u64) -> Option<(i64, i64)> {
        self.stimulus.with_log(|l| {
            l.run(run_id)
                .and_then(|r| r.windows.first())
                .map(|w| (w.start_server_us, w.end_server_us))
        })
    }

    async fn sleep_until(&self, t_us: i64) {
        let wait = u64::try_from(t_us - self.now()).unwrap_or(0);
        tokio::time::sleep(Duration::from_micros(wait)).await;
    }

    /// Scene indices of `objects` (the page offered), in their order.
    fn scene_indices(&self, objects: &[ObjectChoice]) -> Result<Vec<u32>, SessionFailure> {
        objects
            .iter()
            .map(|o| {
                self.offered
                    .iter()
                    .find(|(id, _)| *id == o.object_id)
                    .map(|&(_, i)| i)
                    .ok_or_else(|| SessionFailure::Task {
                        task: self.task.name.clone(),
                        reason: format!("{} is not in the scene", o.object_id),
                    })
            })
            .collect()
    }

    async fn decode_object(&mut self, objects: &[ObjectChoice]) -> Result<Event, SessionFailure> {
        let mut indices = self.scene_indices(objects)?;
        indices.truncate(self.cfg.freqs_hz.len());
        let n = indices.len();
        let freqs: Vec<f64> = self.cfg.freqs_hz[..n].to_vec();
        let (page, n_pages) = self.session.object_page();
        if n_pages > 1 {
            self.info(format!(
                "session what: page {} of {n_pages} of the {} objects: {}",
                page + 1,
                self.offered.len(),
                objects
                    .iter()
                    .map(|o| short(&o.object_id))
                    .collect::<Vec<_>>()
                    .join(", ")
            ));
        }
        let want = self.want();
        let intended = want
            .as_ref()
            .and_then(|w| objects.iter().position(|o| o.object_id == w.object_id));
        // The reject-and-retry path: look at the wrong object once.
        let wrong = self
            .script
            .as_ref()
            .and_then(|s| s.first_look_wrong.as_ref())
            .filter(|_| !self.looked_wrong)
            .and_then(|id| objects.iter().position(|o| o.object_id == *id))
            .filter(|&k| Some(k) != intended);
        let look_at = match wrong {
            Some(k) => {
                self.looked_wrong = true;
                self.info(format!(
                    "session what: the simulated participant looks at the {} by mistake",
                    short(&objects[k].object_id)
                ));
                Some(k)
            }
            None => intended,
        };
        if let Some(k) = look_at {
            if let Some(&scene_index) = indices.get(k) {
                self.set_intent(participant::looking_at(scene_index));
            }
        }
        let start_us = self.now();
        let plan: Vec<String> = objects
            .iter()
            .zip(&self.cfg.freqs_hz)
            .map(|(o, f)| format!("{} {f} Hz", short(&o.object_id)))
            .collect();
        // The flicker starts after a refresh measurement of about a second.
        let ends = start_us + ((self.cfg.ssvep_window_s + 1.2) * 1e6) as i64;
        self.detail(format!("Flicker: {}", plan.join(", ")), Some(ends));
        let flicker = self.stimulus.start_flicker(
            WHO,
            Some(indices),
            freqs,
            self.cfg.flicker_mode,
            self.cfg.ssvep_window_s,
        );
        let record = match flicker {
            Ok(run_id) => {
                self.watch_flicker(run_id).await;
                self.stimulus.wait_run(run_id).await
            }
            Err(why) => {
                self.failed("flicker", why)?;
                tokio::time::sleep(Duration::from_secs(1)).await;
                return Ok(Event::ObjectsRanked { ranked: Vec::new() });
            }
        };
        if self.override_pending.is_some() {
            self.rest();
            // The experimenter decided (and ended the flicker): nothing to decode.
            return Ok(Event::ObjectsRanked { ranked: Vec::new() });
        }
        let Some(window) = record
            .as_ref()
            .and_then(|r| super::shown_flicker(&self.stimulus, r))
        else {
            self.rest();
            self.failed(
                "flicker",
                format!("the flicker did not complete: {record:?}"),
            )?;
            return Ok(Event::ObjectsRanked { ranked: Vec::new() });
        };
        // The participant keeps looking until the EEG covers the flicker: a simulated one's
        // EEG is made as the page's frames arrive, after the flicker has ended on screen.
        wait_for_eeg(self.live.eeg(), window.end_us, EEG_WAIT).await;
        self.rest();
        let trca = self.models.ssvep.as_ref();
        match ssvep::decode_with(
            self.live.eeg(),
            &window,
            &self.eeg_cfg.ssvep_channels,
            self.eeg_cfg.line_hz,
            trca.and_then(|m| m.decoder(self.cfg.ssvep_method)),
        ) {
            Ok(d) => {
                self.failures = 0;
                // live::ssvep records every completed flicker's decision already.
                self.info(format!(
                    "session what: {} over {:.2} s ranks {} (rho {})",
                    d.decoder.to_uppercase(),
                    d.window_s,
                    d.ranked
                        .iter()
                        .map(|&i| short(&objects[i].object_id).to_owned())
                        .collect::<Vec<_>>()
                        .join(" > "),
                    d.rho
                        .iter()
                        .map(|r| format!("{r:.2}"))
                        .collect::<Vec<_>>()
                        .join(", ")
                ));
                self.log.decisions.push(DecisionRecord {
                    stage: "what",
                    start_us,
                    end_us: self.now(),
                    n_options: n,
                    decoded: d.ranked.first().copied().unwrap_or(0),
                    intended: look_at,
                    scores: d.rho.clone(),
                });
                let labels = objects
                    .iter()
                    .map(|o| short(&o.object_id).to_owned())
                    .collect();
                self.show_decision("correlation", labels);
                Ok(Event::ObjectsRanked { ranked: d.ranked })
            }
            Err(e) => {
                self.failed("SSVEP decoding", e.to_string())?;
                Ok(Event::ObjectsRanked { ranked: Vec::new() })
            }
        }
    }

    /// While flicker run `run_id` runs: end it early when the experimenter has decided, or
    /// (with `[session.dynamic_stopping]` on) once its EEG so far makes the decision confident.
    async fn watch_flicker(&mut self, run_id: u64) {
        let dynamic = self.cfg.dynamic_stopping.clone();
        let mut early: Option<ssvep::EarlyStop> = None;
        let mut planned = !dynamic.enabled;
        let mut step = 0;
        loop {
            let Some(run) = self.stimulus.with_log(|l| l.run(run_id).cloned()) else {
                return;
            };
            if run.outcome != RunOutcome::Running {
                return;
            }
            self.poll_inputs();
            let Some(flicker) = run.flicker else {
                // Its refresh is being measured.
                tokio::time::sleep(Duration::from_millis(50)).await;
                continue;
            };
            if self.override_pending.is_some() {
                // The decoder's answer would be replaced: the participant need not look on.
                self.end_flicker(run_id, "the experimenter decided");
                return;
            }
            if !planned {
                planned = true;
                let freqs_hz: Vec<f64> = flicker.planned.iter().map(|p| p.presented_hz).collect();
                let config = ssvep::EarlyStopConfig {
                    min_window_s: dynamic.min_window_s,
                    step_s: dynamic.step_s,
                    flicker_s: (flicker.end_server_us - flicker.onset_server_us) as f64 * 1e-6,
                    margin: dynamic.margin,
                    min_rho: dynamic.min_rho,
                };
                // The configured decoder, as the whole flicker is decided by.
                let trca = self.models.ssvep.as_ref();
                match ssvep::EarlyStop::new(
                    self.live.eeg(),
                    &freqs_hz,
                    &self.eeg_cfg.ssvep_channels,
                    self.eeg_cfg.line_hz,
                    &config,
                    trca.and_then(|m| m.decoder(self.cfg.ssvep_method)),
                ) {
                    Ok(e) => early = Some(e),
                    Err(e) => self.hub.log(
                        LogLevel::Warn,
                        format!("session what: no dynamic stopping for run {run_id}: {e}"),
                    ),
                }
            }
            // The last step ends with the flicker: the whole-flicker decision makes it.
            let due = early
                .as_ref()
                .filter(|e| step + 1 < e.n_steps())
                .and_then(|e| e.step_end_us(flicker.onset_server_us, step));
            let arrived = |t: i64| {
                self.live
                    .eeg()
                    .span_us()
                    .is_some_and(|(_, newest)| newest >= t)
            };
            match (early.as_ref(), due) {
                (Some(e), Some(t)) if arrived(t) => {
                    match e.decide_step(self.live.eeg(), flicker.onset_server_us, step) {
                        Ok(noir_decode::stopping::Decision::Target {
                            class,
                            window_s,
                            score,
                            margin,
                            ..
                        }) => {
                            self.end_flicker(
                                run_id,
                                &format!(
                                    "dynamic stopping ({}): target {class} after a \
                                     {window_s:.2} s window (rho {score:.2}, margin {margin:.2})",
                                    e.decoder().to_uppercase()
                                ),
                            );
                            return;
                        }
                        Ok(_) => step += 1,
                        Err(e) => {
                            self.hub.log(
                                LogLevel::Warn,
                                format!("session what: dynamic stopping of run {run_id}: {e}"),
                            );
                            early = None;
                        }
                    }
                }
                _ => tokio::time::sleep(Duration::from_millis(20)).await,
            }
        }
    }

    /// Wait for screen run `run_id` (a confirmation prompt, an MI screen) to end and give its
    /// record, unless the experimenter decides meanwhile: then the run is ended at once (their
    /// decision replaces what its window would tell) and `None` is returned.
    async fn wait_unless_decided(&mut self, run_id: u64) -> Option<Option<RunRecord>> {
        loop {
            self.poll_inputs();
            if self.override_pending.is_some() {
                if let Err(why) = self
                    .stimulus
                    .end_sequence(run_id, "the experimenter decided")
                {
                    // It ended by itself meanwhile.
                    tracing::debug!("session: screen run not ended early: {why}");
                }
                self.rest();
                return None;
            }
            match self.stimulus.with_log(|l| l.run(run_id).cloned()) {
                Some(r) if r.outcome == RunOutcome::Running => {
                    tokio::time::sleep(Duration::from_millis(20)).await;
                }
                other => return Some(other),
            }
        }
    }

    fn end_flicker(&self, run_id: u64, reason: &str) {
        if let Err(why) = self.stimulus.end_flicker_early(run_id, reason) {
            self.hub.log(
                LogLevel::Warn,
                format!("session what: flicker (run {run_id}) not ended early: {why}"),
            );
        }
    }

    /// The EEG of `[start_us, start_us + window_s)`, once the ring holds it.
    async fn eeg_window(
        &self,
        start_us: i64,
        window_s: f64,
    ) -> Result<crate::live::EegWindow, String> {
        let end_us = start_us + (window_s * 1e6) as i64;
        wait_for_eeg(self.live.eeg(), end_us, EEG_WAIT).await;
        self.live
            .eeg()
            .window(start_us, window_s)
            .map_err(|e| e.to_string())
    }

    /// EMG over `[start_us, start_us + window_s)`: (clenched, score).
    async fn clench_in(&self, start_us: i64, window_s: f64) -> Result<(bool, f64), String> {
        let Some(emg) = &self.models.emg else {
            return Err("no EMG model".into());
        };
        let window = self.eeg_window(start_us, window_s).await?;
        emg_ratio(emg, &window.data)
    }

    async fn confirm(&mut self, proposal: &Proposal) -> Result<Event, SessionFailure> {
        let text = describe(proposal);
        let mut seq = schedule::confirm_prompt(self.cfg.confirm_countdown_s);
        if let Some(first) = seq.steps.first_mut() {
            first.screen = Screen::Countdown {
                text: format!("{text}? Clench if incorrect"),
                from_s: self.cfg.confirm_countdown_s,
            };
        }
        let accept = self
            .want()
            .is_none_or(|w| Script::accepts(&w, proposal, ACCEPT_TOLERANCE_M));
        let start_us = self.now();
        let run_id = match self.stimulus.start_sequence(
            WHO,
            RunKind::Session {
                what: "confirm".into(),
            },
            &seq,
        ) {
            Ok(id) => id,
            Err(why) => {
                self.failed("confirmation", why)?;
                tokio::time::sleep(Duration::from_secs(1)).await;
                // Unconfirmed is never accepted.
                return Ok(Event::Confirmation { clenched: true });
            }
        };
        let window = self.first_window(run_id);
        let Some((w_start, w_end)) = window else {
            self.failed("confirmation", "the prompt has no EMG window".into())?;
            return Ok(Event::Confirmation { clenched: true });
        };
        self.status.proposal = Some(text.clone());
        self.detail(format!("{text}? Clench if incorrect"), Some(w_end));
        if self.script.is_some() && !accept {
            // A person clenches when "Now" appears.
            self.sleep_until(w_start - 100_000).await;
            self.set_intent(participant::clenching(true));
        }
        let Some(record) = self.wait_unless_decided(run_id).await else {
            // The experimenter's accept (or reject) is the answer: no window to judge.
            self.status.proposal = None;
            return Ok(Event::Confirmation { clenched: true });
        };
        self.rest();
        if !record.is_some_and(|r| matches!(r.outcome, RunOutcome::Completed { .. })) {
            self.failed("confirmation", "the prompt did not complete".into())?;
            return Ok(Event::Confirmation { clenched: true });
        }
        let window_s = (w_end - w_start) as f64 * 1e-6;
        match self.clench_in(w_start, window_s).await {
            Ok((clenched, score)) => {
                self.failures = 0;
                self.info(format!(
                    "session confirm: {text}: {} (EMG {score:.2}× its threshold)",
                    if clenched {
                        "rejected by clench"
                    } else {
                        "accepted"
                    }
                ));
                self.log.decisions.push(DecisionRecord {
                    stage: "confirm",
                    start_us,
                    end_us: self.now(),
                    n_options: 2,
                    decoded: usize::from(clenched),
                    intended: self.script.as_ref().map(|_| usize::from(!accept)),
                    scores: vec![score],
                });
                self.status.proposal = None;
                self.show_decision("emg_ratio", vec!["EMG / threshold".into()]);
                Ok(Event::Confirmation { clenched })
            }
            Err(why) => {
                self.failed("EMG decoding", why)?;
                Ok(Event::Confirmation { clenched: true })
            }
        }
    }

    /// 4-class MI probabilities of `[start_us, +window_s)`, as (cue, probability).
    async fn mi_in(&self, start_us: i64, window_s: f64) -> Result<Vec<(MiCue, f64)>, String> {
        let Some(mi) = &self.models.mi else {
            return Err("no MI model".into());
        };
        self.mi_of(mi, start_us, window_s).await
    }

    /// Class probabilities of model `mi` over `[start_us, +window_s)`, as (cue, probability).
    async fn mi_of(
        &self,
        mi: &super::models::MiModel,
        start_us: i64,
        window_s: f64,
    ) -> Result<Vec<(MiCue, f64)>, String> {
        let window = self.eeg_window(start_us, window_s).await?;
        let wanted: Vec<&str> = mi.channels.iter().map(String::as_str).collect();
        let picked = channels::pick(&window.ch_names, &wanted).map_err(|e| e.to_string())?;
        let trial = pick_rows(&window, &picked);
        let p = mi.model.predict_proba(&trial).map_err(|e| e.to_string())?;
        Ok(mi.classes.iter().copied().zip(p).collect())
    }

    /// Task-time MI over `labels` (option k is shown with MI symbol k).
    async fn decode_choice(
        &mut self,
        stage: &'static str,
        instruction: &str,
        labels: &[String],
    ) -> Result<Event, SessionFailure> {
        let ranked_event = |ranked: Vec<usize>| match stage {
            "how" => Event::SkillsRanked { ranked },
            _ => Event::OptionsRanked { ranked },
        };
        if labels.len() == 1 {
            // One option: nothing to decode, the confirmation decides.
            return Ok(ranked_event(vec![0]));
        }
        // Skills are shown by their names in the paper ("Pick"), not their wire names.
        let shown: Vec<String> = match stage {
            "how" => labels.iter().map(|l| skill_label(l)).collect(),
            _ => labels.to_vec(),
        };
        let seq = match schedule::task_mi(
            instruction,
            &shown,
            self.cfg.mi_instruction_s,
            self.cfg.mi_window_s,
        ) {
            Ok(s) => s,
            Err(e) => {
                return Err(SessionFailure::Task {
                    task: self.task.name.clone(),
                    reason: format!("{stage}: {e}"),
                });
            }
        };
        let want = self.want();
        let intended = want.as_ref().and_then(|w| match stage {
            "how" => labels.iter().position(|l| *l == w.skill),
            _ => self.current_choice_wanted(w, labels),
        });
        let start_us = self.now();
        let run_id =
            match self
                .stimulus
                .start_sequence(WHO, RunKind::Session { what: stage.into() }, &seq)
            {
                Ok(id) => id,
                Err(why) => {
                    self.failed("MI screen", why)?;
                    tokio::time::sleep(Duration::from_secs(1)).await;
                    return Ok(ranked_event(Vec::new()));
                }
            };
        let window = self.first_window(run_id);
        let Some((w_start, w_end)) = window else {
            self.failed("MI screen", "no MI window".into())?;
            return Ok(ranked_event(Vec::new()));
        };
        let with_symbols: Vec<String> = shown
            .iter()
            .zip(MiCue::ALL)
            .map(|(l, c)| format!("{} {l}", c.symbol()))
            .collect();
        self.detail(
            format!("{instruction}: {}", with_symbols.join(", ")),
            Some(w_end),
        );
        if let Some(k) = intended {
            // Imagery starts when the options appear (2 s before the window).
            self.sleep_until(w_start - 2_000_000).await;
            self.set_intent(participant::imagining(MiCue::ALL[k]));
        }
        let Some(record) = self.wait_unless_decided(run_id).await else {
            // The experimenter chose: nothing to decode.
            return Ok(ranked_event(Vec::new()));
        };
        self.rest();
        if !record.is_some_and(|r| matches!(r.outcome, RunOutcome::Completed { .. })) {
            self.failed("MI screen", "the MI screen did not complete".into())?;
            return Ok(ranked_event(Vec::new()));
        }
        match self.mi_in(w_start, (w_end - w_start) as f64 * 1e-6).await {
            Ok(probs) => {
                self.failures = 0;
                // Option k is MI symbol k; classes beyond the options do not count.
                let mut scored: Vec<(usize, f64)> = probs
                    .iter()
                    .filter_map(|(cue, p)| {
                        let k = MiCue::ALL.iter().position(|c| c == cue)?;
                        (k < labels.len()).then_some((k, *p))
                    })
                    .collect();
                scored.sort_by(|a, b| b.1.total_cmp(&a.1));
                let ranked: Vec<usize> = scored.iter().map(|(k, _)| *k).collect();
                self.info(format!(
                    "session {stage}: MI ranks {}",
                    scored
                        .iter()
                        .map(|(k, p)| format!("{} {p:.2}", labels[*k]))
                        .collect::<Vec<_>>()
                        .join(" > ")
                ));
                let mut scores = vec![0.0; labels.len()];
                for (k, p) in &scored {
                    scores[*k] = *p;
                }
                self.log.decisions.push(DecisionRecord {
                    stage,
                    start_us,
                    end_us: self.now(),
                    n_options: labels.len(),
                    decoded: ranked.first().copied().unwrap_or(0),
                    intended,
                    scores,
                });
                self.show_decision("probability", shown.clone());
                Ok(ranked_event(ranked))
            }
            Err(why) => {
                self.failed("MI decoding", why)?;
                Ok(ranked_event(Vec::new()))
            }
        }
    }

    /// The option the participant wants for the parameter being chosen (the one whose options
    /// are `labels`).
    fn current_choice_wanted(&self, want: &Want, labels: &[String]) -> Option<usize> {
        let name = noir_robot::skills::schema(
            catalog::skill_by_name(&want.skill)?,
            &Workspace::FRANKA,
            &[],
        )
        .params
        .into_iter()
        .find(|p| match &p.kind {
            noir_robot::skills::ParamKind::Choice { options } => {
                options.iter().map(|o| &o.label).eq(labels.iter())
            }
            _ => false,
        })?
        .name;
        want.values.iter().find_map(|(n, v)| match v {
            ParamValue::Choice(i) if *n == name => Some(*i),
            _ => None,
        })
    }

    fn z_fraction(z_m: f64) -> f64 {
        let ws = Workspace::FRANKA;
        ((z_m - ws.min_m[2]) / (ws.max_m[2] - ws.min_m[2])).clamp(0.0, 1.0)
    }

    fn z_of_fraction(f: f64) -> f64 {
        let ws = Workspace::FRANKA;
        ws.min_m[2] + f * (ws.max_m[2] - ws.min_m[2])
    }

    /// The cursor: x, then y, then z (`[session] cursor_mode = "axes"`), or the image plane at
    /// once and then z (`"planar"`), one MI step per window; a clench ends an axis (the plane).
    async fn choose_position(
        &mut self,
        param: &str,
        start: [f64; 3],
    ) -> Result<Event, SessionFailure> {
        let (start, learned_start) = self.cursor_start(param, start);
        let want = self.want().and_then(|w| {
            w.values.iter().find_map(|(n, v)| match v {
                ParamValue::Position(p) if n == param => Some(*p),
                _ => None,
            })
        });
        let Some(xy0) = self.view.project(ASPECT, start) else {
            return Err(SessionFailure::Task {
                task: self.task.name.clone(),
                reason: format!("the start point {start:?} is not in view"),
            });
        };
        // Image position is read at the start's height; z is then a height of its own.
        let target = want.and_then(|t| {
            let xy = self.view.project(ASPECT, [t[0], t[1], start[2]])?;
            Some(CursorPosition {
                x: xy[0],
                y: xy[1],
                z: Self::z_fraction(t[2]),
            })
        });
        let mut position = CursorPosition {
            x: xy0[0],
            y: xy0[1],
            z: Self::z_fraction(start[2]),
        };
        let first = [position.x, position.y, position.z];
        let mut n_steps = 0;
        let (axes, plane_steps): (&[CursorAxis], u32) = match self.cfg.cursor_mode {
            CursorMode::Axes => (&[CursorAxis::X, CursorAxis::Y, CursorAxis::Z], 1),
            // The plane covers two axes' way.
            CursorMode::Planar => (&[CursorAxis::Xy, CursorAxis::Z], 2),
        };
        for &axis in axes {
            self.stimulus
                .control(WHO, ControlCommand::ShowCursor { position, axis });
            let max_steps = match axis {
                CursorAxis::Xy => self.cfg.cursor_max_steps * plane_steps,
                _ => self.cfg.cursor_max_steps,
            };
            for _ in 0..max_steps {
                n_steps += 1;
                if self.cursor_step(axis, position, target).await? {
                    break;
                }
                // A cursor runs many windows: the emergency stop must not wait for them.
                self.poll_inputs();
                if self.stop_requested {
                    return Err(self.stop_now());
                }
                if let Some(c) = self.stimulus.cursor() {
                    position = c.position;
                }
            }
        }
        let Some(ground) =
            self.view
                .unproject_at_height(ASPECT, [position.x, position.y], start[2])
        else {
            self.failed("cursor", "the cursor points above the horizon".into())?;
            return Ok(Event::PositionChosen { position: start });
        };
        let chosen = [ground[0], ground[1], Self::z_of_fraction(position.z)];
        self.log.learning.cursors.push(CursorRecord {
            param: param.to_owned(),
            learned_start,
            start: first,
            end: [position.x, position.y, position.z],
            n_steps,
        });
        self.info(format!(
            "session where: {param} at ({:.3}, {:.3}, {:.3}) m",
            chosen[0], chosen[1], chosen[2]
        ));
        Ok(Event::PositionChosen { position: chosen })
    }

    /// One cursor window along `axis` (or in the plane): the simulated participant imagines
    /// toward `target` or clenches; a clench in the window's last half second ends the axis
    /// (`true`), otherwise MI moves the cursor: along an axis by the 2-class model (or the
    /// 4-class model's hands), left -, right +; in the plane by the 4-class model
    /// (`noir_stimulus::cursor::plane_step`).
    async fn cursor_step(
        &mut self,
        axis: CursorAxis,
        position: CursorPosition,
        target: Option<CursorPosition>,
    ) -> Result<bool, SessionFailure> {
        let step = self.cfg.cursor_step;
        let planar = axis == CursorAxis::Xy;
        let (stage, options): (&'static str, &[MiCue]) = if planar {
            ("plane", &MiCue::ALL)
        } else {
            ("cursor", &[MiCue::Left, MiCue::Right])
        };
        // Outer: whether the participant's wish is known; inner `None`: stop here.
        let intended: Option<Option<MiCue>> = target.map(|t| match axis {
            CursorAxis::Xy => {
                participant::plane_cue([position.x, position.y], [t.x, t.y], step * 0.5)
            }
            CursorAxis::X => participant::axis_cue(position.x, t.x, step * 0.5),
            CursorAxis::Y => participant::axis_cue(position.y, t.y, step * 0.5),
            CursorAxis::Z => participant::axis_cue(position.z, t.z, step * 0.5),
        });
        match intended {
            Some(None) => self.set_intent(participant::clenching(true)),
            Some(Some(cue)) => self.set_intent(participant::imagining(cue)),
            None => {}
        }
        let stop_index = options.len();
        let intended_index = intended.map(|i| {
            i.and_then(|c| options.iter().position(|o| *o == c))
                .unwrap_or(stop_index)
        });
        let t0 = self.now();
        let window_s = self.cfg.cursor_window_s;
        let classes = options
            .iter()
            .map(|&c| format!("{} {}", c.symbol(), cue_name(c)))
            .collect::<Vec<_>>()
            .join(", ");
        self.detail(
            format!(
                "Cursor along {axis:?} at ({:.2}, {:.2}, {:.2}): {classes}, clench to stop",
                position.x, position.y, position.z
            ),
            Some(t0 + (window_s * 1e6) as i64),
        );
        self.sleep_until(t0 + (window_s * 1e6) as i64).await;
        self.rest();
        // The last half second for the clench, the rest after the reaction for MI.
        let emg_start = t0 + ((window_s - 0.5) * 1e6) as i64;
        let (clenched, emg_score) = match self.clench_in(emg_start, 0.5).await {
            Ok(c) => c,
            Err(why) => {
                self.failed("cursor EMG", why)?;
                return Ok(false);
            }
        };
        let mut record = DecisionRecord {
            stage,
            start_us: t0,
            end_us: self.now(),
            n_options: options.len() + 1,
            decoded: stop_index,
            intended: intended_index,
            scores: vec![0.0; options.len() + 1],
        };
        record.scores[stop_index] = emg_score;
        if clenched {
            self.log.decisions.push(record);
            self.show_decision("probability", cursor_labels(options));
            return Ok(true);
        }
        // The axes' hands come from the 2-class model when it is calibrated.
        let model = match (planar, &self.models.mi2) {
            (false, Some(mi2)) => mi2,
            _ => match &self.models.mi {
                Some(mi) => mi,
                None => return Err(SessionFailure::NoModel("MI")),
            },
        };
        let probs = match self.mi_of(model, t0 + 300_000, window_s - 0.3).await {
            Ok(p) => p,
            Err(why) => {
                self.failed("cursor MI", why)?;
                return Ok(false);
            }
        };
        let p = |cue: MiCue| {
            probs
                .iter()
                .find(|(c, _)| *c == cue)
                .map_or(0.0, |(_, p)| *p)
        };
        for (k, &cue) in options.iter().enumerate() {
            record.scores[k] = p(cue);
        }
        // The most probable option (the first of equals).
        record.decoded = (1..options.len()).fold(0, |best, k| {
            if record.scores[k] > record.scores[best] {
                k
            } else {
                best
            }
        });
        let (dx, dy, dz) = if planar {
            let (dx, dy) = noir_stimulus::cursor::plane_step(&probs, step);
            (dx, dy, 0.0)
        } else {
            // A 2-way decision: a whole step (the cursor keeps only the axis's component).
            let d = if options[record.decoded] == MiCue::Right {
                step
            } else {
                -step
            };
            (d, d, d)
        };
        self.log.decisions.push(record);
        self.show_decision("probability", cursor_labels(options));
        self.stimulus
            .control(WHO, ControlCommand::MoveCursor { dx, dy, dz });
        Ok(false)
    }

    /// Run the skill in real time on the simulator; a clench while it runs stops it.
    async fn run_skill(
        &mut self,
        object_id: &str,
        skill: &str,
        params: &[(String, ParamValue)],
    ) -> Event {
        let start_us = self.now();
        let state = lock(&self.robot).state();
        let command = match catalog::to_command(
            skill,
            object_id,
            params,
            &Workspace::FRANKA,
            &self.task.poses,
            &state,
        ) {
            Ok(c) => c,
            Err(e) => {
                self.hub.log(
                    LogLevel::Warn,
                    format!("session execute: {skill} refused: {e}"),
                );
                self.log.skills.push(SkillRecord {
                    skill: skill.into(),
                    object_id: object_id.into(),
                    start_us,
                    end_us: start_us,
                    outcome: format!("refused: {e}"),
                    command: None,
                    interrupt: None,
                });
                return Event::SkillFinished {
                    outcome: SkillOutcome::Failed {
                        reason: e.to_string(),
                    },
                };
            }
        };
        if let Err(e) = lock(&self.robot).start_skill(&command) {
            self.hub.log(
                LogLevel::Warn,
                format!("session execute: {skill} refused: {e}"),
            );
            self.log.skills.push(SkillRecord {
                skill: skill.into(),
                object_id: object_id.into(),
                start_us,
                end_us: self.now(),
                outcome: format!("refused: {e}"),
                command: Some(command),
                interrupt: None,
            });
            return Event::SkillFinished {
                outcome: SkillOutcome::Failed {
                    reason: e.to_string(),
                },
            };
        }
        self.info(format!("session execute: {skill} on {}", short(object_id)));
        self.status
            .skills
            .push(format!("{skill} on {}: running", short(object_id)));
        self.detail(
            format!("{skill} on {}: clench to stop", short(object_id)),
            None,
        );
        let stop = Arc::new(AtomicBool::new(false));
        let stopped_at: Arc<Mutex<Option<i64>>> = Arc::new(Mutex::new(None));
        let stopped_robot = Arc::clone(&stopped_at);
        let robot = Arc::clone(&self.robot);
        let stop_robot = Arc::clone(&stop);
        let clock = self.hub.clock();
        let mut worker = tokio::task::spawn_blocking(move || {
            let started = std::time::Instant::now();
            let mut sim_s = 0.0;
            loop {
                if stop_robot.load(Ordering::Relaxed) {
                    let mut r = lock(&robot);
                    r.interrupt();
                    // The simulator acts on the request at its next step.
                    let mut status = r.advance(TICK_S);
                    for _ in 0..50 {
                        if !status.is_running() {
                            break;
                        }
                        status = r.advance(TICK_S);
                    }
                    *stopped_robot
                        .lock()
                        .unwrap_or_else(std::sync::PoisonError::into_inner) = Some(clock.now_us());
                    return status;
                }
                let status = lock(&robot).advance(TICK_S);
                sim_s += TICK_S;
                if !status.is_running() || sim_s > SKILL_TIMEOUT_S {
                    return status;
                }
                // Real time: the participant watches it move and may stop it.
                let ahead = Duration::from_secs_f64(sim_s).saturating_sub(started.elapsed());
                std::thread::sleep(ahead);
            }
        });
        let step = self.step();
        // The interrupt path happens once: the retried step runs to its end.
        let clench_at = self
            .script
            .as_ref()
            .and_then(|s| s.clench_during)
            .filter(|(k, _)| *k == step && !self.clenched_once)
            .map(|(_, after_s)| start_us + (after_s * 1e6) as i64);
        let window_s = self.cfg.execution_emg_window_s;
        let mut interrupted = false;
        let mut detection: Option<(i64, i64)> = None;
        // The newest EEG sample already judged: each new chunk is judged once, over the last
        // window_s of the stream, as soon as it arrives.
        let mut judged_to_us = self.now();
        let status = loop {
            tokio::select! {
                done = &mut worker => break done.ok(),
                () = tokio::time::sleep(MONITOR_POLL) => {
                    if clench_at.is_some_and(|t| self.now() >= t) && !interrupted {
                        self.set_intent(participant::clenching(true));
                    }
                    self.poll_inputs();
                    if !interrupted && self.stop_requested {
                        stop.store(true, Ordering::Relaxed);
                        interrupted = true;
                        self.hub.log(LogLevel::Warn, format!("session execute: stopped by the experimenter: {skill} halted"));
                        continue;
                    }
                    // A pause waits for the running skill; only a loss halts it.
                    if !interrupted && !self.paused_by_experimenter {
                        if let Some(why) = self.missing() {
                            // Nobody can stop it now: halt the robot.
                            stop.store(true, Ordering::Relaxed);
                            interrupted = true;
                            self.hub.log(
                                LogLevel::Warn,
                                format!("session execute: {why} is gone: {skill} halted"),
                            );
                            continue;
                        }
                    }
                    let newest_us = self.live.eeg().span_us().map_or(0, |(_, n)| n);
                    if interrupted || newest_us <= judged_to_us {
                        continue;
                    }
                    judged_to_us = newest_us;
                    let Ok(window) = self.live.eeg().latest(window_s) else { continue };
                    let Some(emg) = &self.models.emg else { break None };
                    if let Ok((true, score)) = emg_ratio(emg, &window.data) {
                        let detected_us = self.now();
                        stop.store(true, Ordering::Relaxed);
                        detection = Some((newest_us, detected_us));
                        interrupted = true;
                        self.clenched_once |= clench_at.is_some();
                        self.rest();
                        self.info(format!(
                            "session execute: clench (EMG {score:.1}× its threshold) stops {skill}"
                        ));
                        let catalog = self.catalog();
                        let commands = self.session.handle(
                            detected_us,
                            Event::ClenchDuringExecution,
                            catalog.as_ref(),
                        );
                        self.flush_records();
                        // The robot is stopped either way; a loop that did not expect the
                        // clench says so in the log.
                        if !commands.contains(&Command::InterruptRobot) {
                            self.hub.log(
                                LogLevel::Warn,
                                format!("session: the loop ignored a clench during {skill}"),
                            );
                        }
                    }
                }
            }
        };
        self.rest();
        let end_us = self.now();
        // A ROS robot's own word on why it stopped (aborted, no controller), and where the
        // twin no longer matches it.
        let robot_said = self.ros.as_ref().and_then(|t| {
            let mut t = lock(t);
            for d in t.take_divergences() {
                self.hub.log(
                    LogLevel::Warn,
                    format!("session execute: robot and twin differ: {}", d.what),
                );
            }
            t.robot().last_error().map(|e| e.to_string())
        });
        let (outcome, text) = match status {
            Some(SkillStatus::Done { .. }) => (SkillOutcome::Completed, "completed".to_owned()),
            Some(SkillStatus::Interrupted { .. }) => (
                SkillOutcome::Interrupted,
                match robot_said.filter(|_| !interrupted) {
                    Some(why) => format!("interrupted by the robot: {why}"),
                    None => "interrupted".to_owned(),
                },
            ),
            other => {
                let reason = format!("ended as {other:?}");
                (
                    SkillOutcome::Failed {
                        reason: reason.clone(),
                    },
                    reason,
                )
            }
        };
        let stopped_us = *stopped_at
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        let interrupt =
            detection
                .zip(stopped_us)
                .map(
                    |((window_end_us, detected_us), stopped_us)| InterruptTiming {
                        window_end_us,
                        detected_us,
                        stopped_us,
                    },
                );
        if let Some(t) = interrupt {
            self.info(format!(
                "session execute: the robot held still {:.0} ms after the clench window closed",
                (t.stopped_us - t.window_end_us) as f64 * 1e-3
            ));
        }
        self.info(format!("session execute: {skill} {text}"));
        if outcome == SkillOutcome::Completed {
            self.journal(&super::journal::Entry::Completed {
                step,
                object_id: object_id.to_owned(),
                command: command.clone(),
                t_server_us: end_us,
                server_run_id: self.hub.run_id().to_owned(),
            });
        }
        if let Some(last) = self.status.skills.last_mut() {
            *last = format!("{skill} on {}: {text}", short(object_id));
        }
        self.publish();
        self.log.skills.push(SkillRecord {
            skill: skill.into(),
            object_id: object_id.into(),
            start_us,
            end_us,
            outcome: text,
            command: Some(command),
            interrupt,
        });
        Event::SkillFinished { outcome }
    }

    fn check_goal(&mut self) -> Result<Event, SessionFailure> {
        let world = tasks_check::snapshot(&*lock(&self.robot), self.task.scene.table);
        let report: GoalReport =
            goals::evaluate(&self.task.problem, &world).map_err(|e| SessionFailure::Task {
                task: self.task.name.clone(),
                reason: e.to_string(),
            })?;
        self.log.goal_atoms = report.atoms.clone();
        self.status.goal_atoms = report
            .atoms
            .iter()
            .map(|(atom, holds)| GoalAtomView {
                atom: atom.clone(),
                holds: *holds,
            })
            .collect();
        self.publish();
        let holding: Vec<String> = report
            .atoms
            .iter()
            .map(|(a, h)| format!("{a} {}", if *h { "holds" } else { "does not hold" }))
            .collect();
        self.info(format!("session goal: {}", holding.join("; ")));
        if let Ok(json) = serde_json::to_string(&report.atoms) {
            self.live.recorder().marker(
                SESSION_STREAM,
                self.now(),
                &format!("{{\"goal_atoms\":{json}}}"),
            );
        }
        let objects = self.refresh_scene()?;
        Ok(Event::GoalChecked {
            satisfied: report.satisfied,
            objects,
        })
    }
}

/// A clench decision and the window's EMG score over the calibrated threshold (above 1: a
/// clench).
fn emg_ratio(emg: &super::models::EmgModel, data: &[f64]) -> Result<(bool, f64), String> {
    let (clenched, score) = emg.model.predict(data).map_err(|e| e.to_string())?;
    Ok((clenched, score / emg.model.threshold.max(f64::MIN_POSITIVE)))
}

/// A skill's display name from its schema (`picking` → "Picking").
fn skill_label(name: &str) -> String {
    catalog::skill_by_name(name).map_or_else(
        || name.to_owned(),
        |s| noir_robot::skills::schema(s, &Workspace::FRANKA, &[]).label,
    )
}

/// How the dashboard names an MI class ("left hand", "feet").
fn cue_name(cue: MiCue) -> String {
    cue.label().replace('_', " ")
}

/// What the cursor's decisions score: its MI classes and the EMG.
fn cursor_labels(options: &[MiCue]) -> Vec<String> {
    let mut labels: Vec<String> = options.iter().map(|&c| cue_name(c)).collect();
    labels.push("EMG / threshold".into());
    labels
}

/// The flicker a completed run showed.
pub(super) fn flicker_window(run: &RunRecord) -> Option<FlickerWindow> {
    let f = run.flicker.as_ref()?;
    matches!(run.outcome, RunOutcome::Completed { .. }).then(|| FlickerWindow {
        run_id: run.run_id,
        onset_us: f.onset_server_us,
        end_us: f.end_server_us,
        freqs_hz: f.planned.iter().map(|p| p.presented_hz).collect(),
    })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn objects(ids: &[&str]) -> Vec<ObjectChoice> {
        ids.iter()
            .map(|id| ObjectChoice {
                object_id: (*id).into(),
                label: short(id).into(),
            })
            .collect()
    }

    #[test]
    fn the_status_lists_the_options_of_the_decision_and_the_proposed_one() {
        let mut choice = Choice::default();
        let decode = Command::DecodeObject {
            objects: objects(&[
                "sponge.n.01_1",
                "stain.n.01_1",
                "bowl.n.01_1",
                "bowl.n.01_2",
            ]),
        };
        assert!(choice.update(&decode));
        let shown = choice.shown.clone().unwrap();
        assert_eq!(shown.stage, "what");
        // In index order; two bowls keep their whole ids apart.
        assert_eq!(
            shown.labels,
            ["sponge", "stain", "bowl.n.01_1", "bowl.n.01_2"]
        );
        assert_eq!(shown.proposed, None);
        // The proposal is found by its object, whichever rank it came from.
        let confirm = |object_id: &str| Command::Confirm {
            proposal: Proposal::Object {
                object_id: object_id.into(),
            },
        };
        assert!(choice.update(&confirm("stain.n.01_1")));
        assert_eq!(choice.shown.as_ref().unwrap().proposed, Some(1));
        assert!(!choice.update(&Command::InterruptRobot));

        // Skills by their shown names; the proposal by its wire name.
        let skills = Command::DecodeSkill {
            object_id: "stain.n.01_1".into(),
            skills: vec!["pushing".into(), "wiping".into()],
        };
        assert!(choice.update(&skills));
        let shown = choice.shown.clone().unwrap();
        assert_eq!(
            (shown.stage.as_str(), shown.labels.len(), shown.proposed),
            ("how", 2, None)
        );
        assert_eq!(shown.labels[1], skill_label("wiping"));
        assert_ne!(shown.labels[1], "wiping", "not the wire name");
        choice.update(&Command::Confirm {
            proposal: Proposal::Skill {
                skill: "wiping".into(),
            },
        });
        assert_eq!(choice.shown.as_ref().unwrap().proposed, Some(1));

        // A discrete parameter's options, then a cursor position: nothing to pick from.
        choice.update(&Command::DecodeOption {
            param: "orientation".into(),
            labels: vec!["top".into(), "side".into(), "front".into()],
        });
        choice.update(&Command::Confirm {
            proposal: Proposal::Param {
                name: "orientation".into(),
                value: ParamValue::Choice(2),
            },
        });
        let shown = choice.shown.clone().unwrap();
        assert_eq!(
            (
                shown.stage.as_str(),
                shown.labels[2].as_str(),
                shown.proposed
            ),
            ("where", "front", Some(2))
        );
        assert!(choice.update(&Command::ChoosePosition {
            param: "target".into(),
            start: [0.5, 0.0, 0.1],
        }));
        assert_eq!(choice.shown, None);
        assert!(!choice.update(&Command::Confirm {
            proposal: Proposal::Param {
                name: "target".into(),
                value: ParamValue::Position([0.5, 0.0, 0.1]),
            },
        }));
        // A running skill has no options.
        choice.update(&decode);
        assert!(choice.update(&Command::RunSkill {
            object_id: "sponge.n.01_1".into(),
            skill: "picking".into(),
            params: Vec::new(),
        }));
        assert_eq!(choice.shown, None);
    }
}
