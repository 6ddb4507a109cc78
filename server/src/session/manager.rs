//! Sessions started from the dashboard inside `noir serve`: one at a time; calibration of what
//! the participant has no stored model for, then the loop, then the report in the recording
//! folder. The dashboard's SSVEP calibration runs here too, between sessions, and stores its
//! TRCA model with the participant's others. The experimenter's pause, resume, override and stop reach the running loop through
//! a channel ([`Input`]).

use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use noir_protocol::{ControlCommand, LogLevel};
use tokio::sync::mpsc;

use super::demo::write_report;
use super::driver::{ModelSummary, Runner};
use super::journal;
use super::models::Models;
use super::participant::Script;
use super::review;
use crate::config::Config;
use crate::hub::{Hub, SessionControl};
use crate::live::Live;
use crate::stimulus::Stimulus;
use crate::tasks::tasks_check;

/// What the experimenter tells a running loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Input {
    Pause,
    Resume,
    Override(usize),
    Stop,
}

/// The server's sessions.
#[derive(Debug)]
pub struct SessionManager {
    hub: Arc<Hub>,
    stimulus: Arc<Stimulus>,
    live: Arc<Live>,
    config: Config,
    running: Mutex<Option<mpsc::UnboundedSender<Input>>>,
    /// How the last session ended, and its log when its loop ran.
    finished: Mutex<Option<Finished>>,
}

/// How a session ended.
#[derive(Debug, Clone)]
pub struct Finished {
    pub why: String,
    pub log: Option<super::driver::SessionLog>,
}

impl SessionManager {
    pub fn new(hub: Arc<Hub>, stimulus: Arc<Stimulus>, live: Arc<Live>, config: Config) -> Self {
        Self {
            hub,
            stimulus,
            live,
            config,
            running: Mutex::new(None),
            finished: Mutex::new(None),
        }
    }

    /// Starts a session of `task` as the dashboard's Start session does (`who` is named in the
    /// log); whether it started (a refusal is logged with its reason).
    pub fn start_session(self: &Arc<Self>, who: &str, task: &str) -> bool {
        self.start(who, task);
        self.running().is_some()
    }

    /// Take the session slot for a loop started elsewhere (`noir demo`), so the dashboard's
    /// Stop, Pause, Resume and Override reach it: the receiver of those commands, or `None`
    /// when a session runs already. The slot is free again once the receiver is dropped.
    pub fn attach(&self, who: &str) -> Option<mpsc::UnboundedReceiver<Input>> {
        let mut running = self.running();
        if running.as_ref().is_some_and(|tx| !tx.is_closed()) {
            drop(running);
            self.refuse(who, "attach", "a session is running");
            return None;
        }
        let (tx, rx) = mpsc::unbounded_channel();
        *running = Some(tx);
        Some(rx)
    }

    /// Waits until no session runs, then how the last one ended.
    pub async fn wait_finished(&self) -> Option<Finished> {
        while self.running().as_ref().is_some_and(|tx| !tx.is_closed()) {
            tokio::time::sleep(std::time::Duration::from_millis(100)).await;
        }
        self.finished_slot().take()
    }

    fn finished_slot(&self) -> std::sync::MutexGuard<'_, Option<Finished>> {
        self.finished
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    fn running(&self) -> std::sync::MutexGuard<'_, Option<mpsc::UnboundedSender<Input>>> {
        self.running
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    fn refuse(&self, who: &str, what: &str, why: &str) {
        self.hub
            .log(LogLevel::Warn, format!("{who}: {what} refused: {why}"));
    }

    fn start(self: &Arc<Self>, who: &str, task_name: &str) {
        let mut running = self.running();
        if running.as_ref().is_some_and(|tx| !tx.is_closed()) {
            drop(running);
            return self.refuse(who, "start_session", "a session is running; stop it first");
        }
        if !self.stimulus.photosensitivity_acknowledged() {
            drop(running);
            return self.refuse(
                who,
                "start_session",
                "the photosensitivity warning has not been acknowledged",
            );
        }
        let task = match tasks_check::load_task(&self.config.session.tasks_dir, task_name) {
            Ok(t) => t,
            Err(e) => {
                drop(running);
                return self.refuse(who, "start_session", &e.to_string());
            }
        };
        let (tx, rx) = mpsc::unbounded_channel();
        *running = Some(tx);
        drop(running);
        self.finished_slot().take();
        super::announce(&self.hub, &task.name);
        self.hub.log(
            LogLevel::Info,
            format!("{who}: session of task {} starts", task.name),
        );
        let this = Arc::clone(self);
        tokio::spawn(async move { this.run(task, rx).await });
    }

    /// The session's SSVEP calibration on its own (between sessions): fitted, stored with the
    /// participant's models and shown on the dashboard.
    fn calibrate_ssvep(self: &Arc<Self>, who: &str) {
        const WHAT: &str = "calibrate_ssvep";
        let mut running = self.running();
        if running.as_ref().is_some_and(|tx| !tx.is_closed()) {
            drop(running);
            return self.refuse(
                who,
                WHAT,
                "a session or calibration is running; stop it first",
            );
        }
        if !self.stimulus.photosensitivity_acknowledged() {
            drop(running);
            return self.refuse(
                who,
                WHAT,
                "the photosensitivity warning has not been acknowledged",
            );
        }
        // Holds the slot, so no session starts meanwhile; a stop ends the calibration's run.
        let (tx, rx) = mpsc::unbounded_channel();
        *running = Some(tx);
        drop(running);
        self.hub
            .log(LogLevel::Info, format!("{who}: SSVEP calibration starts"));
        let this = Arc::clone(self);
        tokio::spawn(async move {
            // The slot stays taken while the receiver lives.
            let _held = rx;
            let outcome = this.run_ssvep_calibration().await;
            *this.running() = None;
            match outcome {
                Ok(text) => this.hub.log(LogLevel::Info, text),
                Err(e) => this
                    .hub
                    .log(LogLevel::Warn, format!("SSVEP calibration ended: {e}")),
            }
        });
    }

    async fn run_ssvep_calibration(&self) -> Result<String, String> {
        let cfg = &self.config.session;
        let participant = &cfg.participant;
        let simulated = self.live.sim_intent().is_some();
        let mut models = Models::load(&cfg.models_dir, participant).unwrap_or_else(|e| {
            self.hub.log(
                LogLevel::Warn,
                format!("SSVEP calibration: the stored models are not usable ({e}); only the SSVEP model is stored"),
            );
            Models::default()
        });
        let model =
            super::calibrate_ssvep(&self.live, &self.stimulus, cfg, &self.config.eeg, simulated)
                .await
                .map_err(|e| e.to_string())?;
        let accuracy = model.shown_accuracy(cfg.ssvep_method);
        models.ssvep = Some(model);
        models
            .save(&cfg.models_dir, participant)
            .map_err(|e| format!("the model is not stored: {e}"))?;
        Ok(format!(
            "SSVEP calibration stored for participant {participant}: {:.0}% cross-validated \
             ({}; a session uses it when ssvep_method is trca or etrca)",
            accuracy * 100.0,
            cfg.ssvep_method.name()
        ))
    }

    async fn run(self: Arc<Self>, task: tasks_check::Task, inputs: mpsc::UnboundedReceiver<Input>) {
        // A simulated or replay participant follows a live intent; a person decides.
        let simulated = self.live.sim_intent().is_some();
        // The lab's robot first: a wrong `[robot.ros]` ends the session before calibrating.
        let robot = match super::driver::connect_robot(&task, &self.config.robot).await {
            Ok(r) => r,
            Err(e) => return self.ended(&e.to_string()),
        };
        let participant = &self.config.session.participant;
        let cfg = &self.config.session;
        let warn = |text: String| self.hub.log(LogLevel::Warn, text);
        let mut models = match Models::load(&cfg.models_dir, participant) {
            Ok(m) => m,
            Err(e) => {
                warn(format!(
                    "session: stored models not usable ({e}); calibrating anew"
                ));
                Models::default()
            }
        };
        let mut inputs = inputs;
        let stored = review::Present::of(&models);
        loop {
            let calibrated = super::calibrate_missing(
                &mut models,
                &self.live,
                &self.stimulus,
                &self.config,
                simulated,
            )
            .await;
            if let Err(e) = calibrated {
                return self.ended(&e.to_string());
            }
            let fresh = stored.fresh(&models, cfg.ssvep_method);
            if fresh.is_empty() || !cfg.review_calibration {
                break;
            }
            let summary = ModelSummary::of(&models).with_ssvep(&models, cfg.ssvep_method);
            match review::review(&self.hub, &mut inputs, &task.name, &fresh, &summary).await {
                review::Verdict::Accepted => break,
                review::Verdict::Again => stored.discard_fresh(&mut models),
                review::Verdict::Stopped => {
                    return self.ended("stopped at the calibration review");
                }
            }
        }
        if let Err(e) = models.save(&cfg.models_dir, participant) {
            warn(format!("session: the models are not stored: {e}"));
        }
        // The simulated participant follows the task's reference solution; a person decides.
        let script = simulated.then(|| Script {
            poses: task.poses.clone(),
            ..Script::new(task.solution.clone())
        });
        let name = task.name.clone();
        let runner = match Runner::new(
            Arc::clone(&self.hub),
            Arc::clone(&self.stimulus),
            Arc::clone(&self.live),
            cfg.clone(),
            self.config.eeg.clone(),
            task,
            models,
            script,
        )
        .and_then(|r| r.with_robot(robot))
        .and_then(|r| r.with_journal(journal::path_for(&self.recording_dir(), &name)))
        .and_then(|r| r.with_habits(super::open_habits(&self.config, participant)))
        {
            Ok(r) => r.with_inputs(inputs),
            Err(e) => return self.ended(&e.to_string()),
        };
        let (log, result) = runner.run().await;
        let dir = self.report_dir(&name);
        match write_report(&dir, &log) {
            Ok((md, _, _)) => self
                .hub
                .log(LogLevel::Info, format!("session report: {}", md.display())),
            Err(e) => warn(format!("session report not written: {e}")),
        }
        let why = match result {
            Ok(()) => "the goal holds".to_owned(),
            Err(e) => e.to_string(),
        };
        *self.finished_slot() = Some(Finished {
            why: why.clone(),
            log: Some(log),
        });
        self.ended(&why);
    }

    /// Where reports and journals go: the recording folder (`recordings` when recording is
    /// off).
    fn recording_dir(&self) -> PathBuf {
        if self.config.recording.dir.as_os_str().is_empty() {
            PathBuf::from("recordings")
        } else {
            self.config.recording.dir.clone()
        }
    }

    fn report_dir(&self, task: &str) -> PathBuf {
        self.recording_dir()
            .join(format!("report-{task}-{}", self.hub.run_id()))
    }

    fn ended(&self, why: &str) {
        self.finished_slot().get_or_insert_with(|| Finished {
            why: why.to_owned(),
            log: None,
        });
        *self.running() = None;
        self.hub
            .log(LogLevel::Info, format!("session ended: {why}"));
    }

    fn send(&self, who: &str, what: &str, input: Input) {
        let sent = self
            .running()
            .as_ref()
            .is_some_and(|tx| tx.send(input).is_ok());
        if !sent {
            self.refuse(who, what, "no session is running");
        } else {
            self.hub
                .log(LogLevel::Info, format!("{who}: {what} sent to the session"));
        }
    }
}

/// The manager as the hub's receiver of session commands.
#[derive(Debug)]
pub struct Controls(pub Arc<SessionManager>);

impl SessionControl for Controls {
    fn control(&self, who: &str, command: &ControlCommand) -> bool {
        let m = &self.0;
        match command {
            ControlCommand::StartSession { task } => m.start(who, task),
            ControlCommand::CalibrateSsvep => m.calibrate_ssvep(who),
            ControlCommand::PauseSession => m.send(who, "pause_session", Input::Pause),
            ControlCommand::ResumeSession => m.send(who, "resume_session", Input::Resume),
            ControlCommand::Override { index } => m.send(who, "override", Input::Override(*index)),
            ControlCommand::Stop => {
                // Also the stimulus controller's: both stop.
                if let Some(tx) = m.running().as_ref() {
                    let _ = tx.send(Input::Stop);
                }
                return false;
            }
            _ => return false,
        }
        true
    }
}
