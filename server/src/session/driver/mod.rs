//! The session loop inside the server: it feeds `noir_session::Session` with what the
//! participant's brain signals decide, and carries out its commands on the participant page
//! (flicker, MI options, confirmation countdown, cursor), the decoders (CCA on the flicker's
//! EEG, the calibrated MI and EMG models) and the simulated robot, until the task's BDDL goal
//! holds. Every record of the loop goes into the session's XDF (`noir-session`) and the
//! dashboard log.
//!
//! One file per stage (`what`, `how`, `cursor`, `confirm`, `suggest`, `execute`), each an
//! `impl Runner` block acting through the `context::SessionContext`; a skill runs only inside
//! `skill::RunningSkill`, watched by `monitor::ClenchMonitor`. ARCHITECTURE.md has the map.

mod choice;
mod confirm;
mod context;
mod cursor;
mod execute;
mod how;
mod log;
mod monitor;
mod rig;
mod skill;
mod suggest;
mod what;

pub use self::log::{
    CursorRecord, DecisionRecord, InterruptTiming, LearningLog, ModelSummary, RoundRecord,
    SessionLog, SkillRecord,
};
pub use self::rig::{connect_robot, ros_config_for};

use self::choice::{Choice, describe};
use self::context::SessionContext;
use self::suggest::Round;

use std::collections::VecDeque;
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
    #[error("the robot may still be moving: {reason}")]
    RobotNotStopped { reason: String },
}

/// The loop and everything it drives.
pub struct Runner {
    /// The services every stage acts through (hub, stimulus, live EEG, status, log, journal).
    ctx: SessionContext,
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
    /// The experimenter's commands, when a dashboard started the session.
    inputs: Option<tokio::sync::mpsc::UnboundedReceiver<super::manager::Input>>,
    paused_by_experimenter: bool,
    stop_requested: bool,
    override_pending: Option<usize>,
    /// The decision being made, as the dashboard lists it.
    choice: Choice,
    /// How many steps an earlier run had completed (the journal's).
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
            ctx: SessionContext {
                log: SessionLog {
                    eeg_source,
                    robot: robot_desc.into(),
                    ..SessionLog::new(&task.name, now, summary)
                },
                hub,
                stimulus,
                live,
                status,
                journal: None,
            },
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
            inputs: None,
            paused_by_experimenter: false,
            stop_requested: false,
            override_pending: None,
            choice: Choice::default(),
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
            Transport::Ros2 => match ros.ros2.domain() {
                Ok(d) => format!("ROS 2 (DDS domain {d}, action {})", backend.topics().action),
                Err(e) => format!("ROS 2 ({e})"),
            },
        };
        self.ctx.log.robot = format!(
            "{:?} over {wire} (namespace {}), the simulator as its twin",
            ros.robot, ros.namespace
        );
        let twinned =
            Twinned::new(backend, Arc::clone(&self.world)).map_err(|e| SessionFailure::Task {
                task: self.task.name.clone(),
                reason: e.to_string(),
            })?;
        let twinned = Arc::new(Mutex::new(twinned));
        self.ctx
            .info(format!("session: robot: {}", self.ctx.log.robot));
        self.robot = Arc::clone(&twinned) as Arc<Mutex<dyn RobotBackend + Send>>;
        self.ros = Some(twinned);
        Ok(self)
    }

    /// Learn the participant's habits and propose them (`Err`: learning is off, for the reason
    /// given, which the log and the report show).
    pub fn with_habits(mut self, habits: Result<Habits, String>) -> Result<Self, SessionFailure> {
        match habits {
            Ok(h) => {
                self.ctx.log.learning.status = format!(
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
                self.ctx.log.learning.status = format!("off: {why}");
                if self.cfg.learning.enabled {
                    self.ctx
                        .hub
                        .log(LogLevel::Warn, format!("session learning is off: {why}"));
                }
            }
        }
        self.ctx.info(format!(
            "session learning: {}",
            self.ctx.log.learning.status
        ));
        Ok(self)
    }

    /// Take the experimenter's commands from `inputs`.
    pub fn with_inputs(
        mut self,
        inputs: tokio::sync::mpsc::UnboundedReceiver<crate::session::manager::Input>,
    ) -> Self {
        self.inputs = Some(inputs);
        self
    }

    /// Journal every completed step into `path`, and first resume from it: the steps an earlier
    /// (killed) run completed are run again on the fresh scene, and the loop goes on from there.
    pub fn with_journal(mut self, path: std::path::PathBuf) -> Result<Self, SessionFailure> {
        let fail = |e: crate::session::journal::JournalError| SessionFailure::Task {
            task: self.task.name.clone(),
            reason: e.to_string(),
        };
        let entries = crate::session::journal::read(&path).map_err(fail)?;
        let restored = {
            // The twin only: a real robot is already where the earlier run left it.
            let mut sim = lock(&self.world);
            crate::session::journal::replay(&path, &mut *sim, &entries).map_err(fail)?
        };
        if restored > 0 {
            self.ctx.info(format!(
                "session: task {} resumes after step {restored} from {}",
                self.task.name,
                path.display()
            ));
        }
        self.step_offset = restored;
        self.ctx.log.resumed_after_steps = restored;
        self.ctx.journal = Some(path);
        Ok(self)
    }

    /// The step of the task being worked on (completed steps, this run's and earlier ones).
    fn step(&self) -> usize {
        self.session.n_skills_run() as usize + self.step_offset
    }

    /// Read what the experimenter sent since the last look.
    fn poll_inputs(&mut self) {
        use crate::session::manager::Input;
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
            self.ctx.live.set_sim_intent(intent);
        }
    }

    fn rest(&self) {
        self.set_intent(crate::acquisition::sim::LiveIntent::default());
    }

    fn flush_records(&mut self) {
        let mut changed = false;
        for r in self.session.take_records() {
            if let Ok(json) = serde_json::to_string(&r) {
                self.ctx
                    .live
                    .recorder()
                    .marker(SESSION_STREAM, r.t_us, &json);
            }
            self.follow_round(&r);
            if r.what == RecordKind::StageEntered {
                self.ctx.status.stage = serde_json::to_value(r.stage)
                    .ok()
                    .and_then(|v| v.as_str().map(str::to_owned))
                    .unwrap_or_default();
                self.ctx.status.since_server_us = r.t_us;
                self.ctx.status.ends_server_us = None;
                self.ctx.status.detail.clear();
                changed = true;
            }
            self.ctx.log.records.push(r);
        }
        if changed {
            self.ctx.publish();
        }
    }

    /// What the session cannot go on without, if something is missing now: the experimenter's
    /// resume after a pause, or what [`Runner::lost`] names.
    fn missing(&self) -> Option<String> {
        if self.paused_by_experimenter {
            return Some("the experimenter's resume".into());
        }
        if self.stop_requested {
            return None;
        }
        self.lost()
    }

    /// What the person's control of the robot needs and lacks now, pause or not: the
    /// participant page that presents the stimuli, fresh EEG, (when configured) an experimenter
    /// dashboard.
    fn lost(&self) -> Option<String> {
        if self.ctx.hub.presenter().is_none() {
            return Some("the participant page".into());
        }
        let fresh = self
            .ctx
            .live
            .eeg()
            .span_us()
            .is_some_and(|(_, newest)| self.ctx.now() - newest < EEG_STALE_US);
        if !fresh {
            return Some("the EEG stream".into());
        }
        if self.cfg.pause_without_experimenter && !self.ctx.hub.has_experimenter() {
            return Some("the experimenter dashboard".into());
        }
        None
    }

    /// Pause the loop until nothing is missing; the commands that restart its stage.
    async fn pause_until_healthy(&mut self) -> Result<Vec<Command>, SessionFailure> {
        let why = self.missing().unwrap_or_default();
        let catalog = self.catalog();
        let now = self.ctx.now();
        let _ = self.session.handle(now, Event::Pause, catalog.as_ref());
        self.flush_records();
        self.rest();
        self.ctx.hub.log(
            LogLevel::Warn,
            format!("session paused: {why} is gone; it resumes when it is back"),
        );
        self.ctx.detail(format!("Paused: waiting for {why}"), None);
        let mut shutdown = self.ctx.hub.subscribe_shutdown();
        while let Some(still) = {
            self.poll_inputs();
            self.missing()
        } {
            if *shutdown.borrow_and_update() || self.stop_requested {
                return Err(SessionFailure::Stopped);
            }
            if still != why {
                self.ctx
                    .detail(format!("Paused: waiting for {still}"), None);
            }
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
        self.ctx.info("session resumed: everything is back".into());
        let catalog = self.catalog();
        let now = self.ctx.now();
        let commands = self.session.handle(now, Event::Resume, catalog.as_ref());
        self.flush_records();
        Ok(commands)
    }

    fn failed(&mut self, what: &'static str, reason: String) -> Result<(), SessionFailure> {
        if self.missing().is_some() {
            // Not the decoder's fault: the loop pauses before its next decision.
            self.ctx
                .hub
                .log(LogLevel::Warn, format!("session: {what} failed: {reason}"));
            return Ok(());
        }
        self.failures += 1;
        self.ctx
            .hub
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
            .ctx
            .stimulus
            .add_scene(self.camera.as_ref())
            .map_err(|e| fail(e.to_string()))?;
        self.ctx
            .stimulus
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
        self.ctx.log.end_us = self.ctx.now();
        // Named by the stream itself once it has opened: a session on stored models starts
        // before the source has said what it is (the replay participant names its sets).
        if let Some(info) = self.ctx.live.eeg().info() {
            self.ctx.log.eeg_source = info.name;
        }
        (self.ctx.log, result)
    }

    async fn run_inner(&mut self) -> Result<(), SessionFailure> {
        if self.models.emg.is_none() {
            return Err(SessionFailure::NoModel("EMG"));
        }
        if self.models.mi.is_none() {
            return Err(SessionFailure::NoModel("MI"));
        }
        self.ctx.log.start_us = self.ctx.now();
        self.ctx
            .info(format!("session: task {} begins", self.task.name));
        let objects = self.refresh_scene()?;
        let catalog = self.catalog();
        let mut queue: VecDeque<Command> = self
            .session
            .handle(self.ctx.now(), Event::Start { objects }, catalog.as_ref())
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
            if self.stop_requested || *self.ctx.hub.subscribe_shutdown().borrow() {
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
                    self.ctx.log.solved = true;
                    self.ctx.journal(&crate::session::journal::Entry::Done {
                        t_server_us: self.ctx.now(),
                    });
                    self.ctx.info(format!(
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
                    let event = self.run_skill(&object_id, &skill, &params).await?;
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
                    self.ctx.info(if confirming {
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
            let now = self.ctx.now();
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
        let now = self.ctx.now();
        let _ = self.session.handle(now, Event::Stop, catalog.as_ref());
        self.flush_records();
        SessionFailure::Stopped
    }

    /// Put the options of the decision `command` makes (or the proposal it confirms) on the
    /// dashboard, so an override's index names exactly one of them.
    fn show_choice(&mut self, command: &Command) {
        if self.choice.update(command) {
            self.ctx.status.choice = self.choice.shown.clone();
            self.ctx.publish();
        }
    }

    /// The first trial window of run `run_id`: (start, end) on the server clock.
    fn first_window(&self, run_id: u64) -> Option<(i64, i64)> {
        self.ctx.stimulus.with_log(|l| {
            l.run(run_id)
                .and_then(|r| r.windows.first())
                .map(|w| (w.start_server_us, w.end_server_us))
        })
    }

    async fn sleep_until(&self, t_us: i64) {
        let wait = u64::try_from(t_us - self.ctx.now()).unwrap_or(0);
        tokio::time::sleep(Duration::from_micros(wait)).await;
    }

    /// The EEG of `[start_us, start_us + window_s)`, once the ring holds it.
    async fn eeg_window(
        &self,
        start_us: i64,
        window_s: f64,
    ) -> Result<crate::live::EegWindow, String> {
        let end_us = start_us + (window_s * 1e6) as i64;
        wait_for_eeg(self.ctx.live.eeg(), end_us, EEG_WAIT).await;
        self.ctx
            .live
            .eeg()
            .window(start_us, window_s)
            .map_err(|e| e.to_string())
    }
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
