//! The participant page's stimuli, server side: scenes, the photosensitivity gate, flicker
//! after a fresh refresh measurement, timed calibration sequences, the cursor, and the pages'
//! reports of what they showed, all recorded in a [`StimulusLog`].
//!
//! The server decides *what* is shown and *when* on its clock; the page shows each
//! `show_screen` on the first frame at or after its `at_server_us` and says when it did. A
//! sequence is sent a step at a time, [`SEND_AHEAD_US`] before each step is due, so the page
//! has it in hand and switches on the exact frame. One run (a sequence or a flicker) goes at a
//! time; `stop` (or Escape on the page) ends it at once.
//!
//! Locking: one mutex over the stimulus state, taken before the hub's own (never the other
//! way round) and never held across an await. Screens are queued to the participants while it
//! is held, so a stop can never be overtaken by a step of the run it stopped.

pub mod log;
pub mod scene;

use std::collections::{BTreeMap, HashMap};
use std::fmt::Display;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use axum::body::Bytes;
use noir_protocol::stimulus::{
    CursorAxis, CursorPosition, FlickerMode, FlickerTarget, FrameRecord, RefreshReport,
    SceneObject, Screen, StimulusStyle,
};
use noir_protocol::{ClientId, ControlCommand, LogLevel, SceneInfo, ServerMessage};
/// The pure planning crate, re-exported so tests and tools plan exactly as the server does.
pub use noir_stimulus;
use noir_stimulus::cursor::Cursor;
use noir_stimulus::plan::{self, PlannedFrequency};
use noir_stimulus::schedule::{self, MiCalibration, Sequence};
use tokio::sync::{mpsc, watch};

pub use self::log::{EarlyEnd, RunKind, RunOutcome, RunRecord, StimulusLog, TrialWindow};
use self::log::{
    FlickerRecord, Invalidation, RefreshRecord, SceneLoad, ScreenSent, ScreenShownRecord,
    StepRecord,
};
pub use self::scene::{SceneError, SceneSource, SceneStore, Tabletop};
use crate::config::StimulusConfig;
use crate::hub::Hub;

/// A sequence starts this long after it is asked for, so its first step can be sent ahead.
pub const SEQUENCE_LEAD_US: i64 = 500_000;
/// Each step is sent this long before it is due.
pub const SEND_AHEAD_US: i64 = 300_000;
/// A flicker's onset is this long after its plan is made.
pub const FLICKER_LEAD_US: i64 = 150_000;
/// A flicker ended early ends this long after it is asked to: time for its blank screen to
/// reach the pages, which show it at its time.
pub const EARLY_END_LEAD_US: i64 = 100_000;
/// How long the page measures its refresh before a flicker.
pub const MEASURE_REFRESH_MS: u32 = 1000;
/// How long to wait for every participant's `refresh_measured`.
pub const REFRESH_TIMEOUT: Duration = Duration::from_secs(3);
/// Longest flicker one `start_flicker` may ask for.
pub const MAX_FLICKER_S: f64 = 60.0;
/// Refresh period assumed for a page that has not measured one yet (60 Hz).
pub const DEFAULT_PERIOD_US: f64 = 16_667.0;
/// A screen shown later than this many refresh periods after its plan is warned about.
pub const LATE_PERIODS: f64 = 1.5;
/// Refresh rates a page may plausibly report; others are refused as measurement errors.
const USABLE_REFRESH_HZ: std::ops::RangeInclusive<f64> = 20.0..=1000.0;

/// A `show_screen` the server sent, kept to match the page's `screen_shown` with.
#[derive(Debug, Clone, Copy)]
struct Planned {
    kind: &'static str,
    at_server_us: Option<i64>,
}

/// The run in progress. Dropping `cancel` wakes its task, which then ends.
#[derive(Debug)]
struct Running {
    run_id: u64,
    name: &'static str,
    _cancel: watch::Sender<bool>,
    /// A flicker's task waits on this for an early end (the new end, server µs).
    end_early: Option<watch::Sender<Option<i64>>>,
}

#[derive(Debug)]
struct Inner {
    scenes: SceneStore,
    current_scene: Option<u64>,
    acknowledged: bool,
    cursor: Option<Cursor>,
    running: Option<Running>,
    last_seq: u32,
    last_run_id: u64,
    planned: BTreeMap<u32, Planned>,
    /// `measure_refresh` seq → the flicker task waiting for its answers.
    refresh_waits: HashMap<u32, mpsc::Sender<(ClientId, RefreshReport)>>,
    log: StimulusLog,
}

impl Inner {
    fn take_seq(&mut self) -> u32 {
        self.last_seq = self.last_seq.wrapping_add(1);
        self.last_seq
    }

    fn current_scene_info(&self) -> Option<&SceneInfo> {
        self.current_scene.and_then(|id| self.scenes.info(id))
    }

    fn is_current(&self, run_id: u64) -> bool {
        self.running.as_ref().is_some_and(|r| r.run_id == run_id)
    }

    /// A flicker screen's scene objects by id, for the dashboard to name its targets.
    fn flicker_object_ids(&self, screen: &Screen) -> Vec<String> {
        let Screen::Flicker { scene_id, .. } = screen else {
            return Vec::new();
        };
        self.scenes.info(*scene_id).map_or_else(Vec::new, |s| {
            s.objects.iter().map(|o| o.object_id.clone()).collect()
        })
    }

    /// Note a screen about to be sent, so its `screen_shown` can be matched.
    fn plan_screen(&mut self, seq: u32, screen: &Screen, at_server_us: Option<i64>) {
        self.planned.insert(
            seq,
            Planned {
                kind: screen.kind(),
                at_server_us,
            },
        );
        while self.planned.len() > log::MAX_RECORDS {
            self.planned.pop_first();
        }
    }
}

/// The server's stimulus controller. One per server, shared by every connection.
#[derive(Debug)]
pub struct Stimulus {
    hub: Arc<Hub>,
    style: StimulusStyle,
    contrast: f64,
    inner: Mutex<Inner>,
}

/// What a flicker task needs once the refresh measurement is asked for.
#[derive(Debug)]
struct FlickerJob {
    run_id: u64,
    who: String,
    measure_seq: u32,
    n_expected: usize,
    replies: mpsc::Receiver<(ClientId, RefreshReport)>,
    cancel: watch::Receiver<bool>,
    end_early: watch::Receiver<Option<i64>>,
    freqs_hz: Vec<f64>,
    /// The scene object each frequency goes to.
    object_indices: Vec<u32>,
    mode: FlickerMode,
    duration_s: f64,
}

/// Why a wait inside a run ended early.
enum Interrupted {
    Cancelled,
    Shutdown,
}

impl Stimulus {
    pub fn new(hub: Arc<Hub>, config: &StimulusConfig) -> Arc<Self> {
        Arc::new(Self {
            hub,
            style: config.style(),
            contrast: config.contrast,
            inner: Mutex::new(Inner {
                scenes: SceneStore::default(),
                current_scene: None,
                acknowledged: false,
                cursor: None,
                running: None,
                last_seq: 0,
                last_run_id: 0,
                planned: BTreeMap::new(),
                refresh_waits: HashMap::new(),
                log: StimulusLog::default(),
            }),
        })
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        // A panic under this lock leaves at worst a stale run or record, never a torn map
        // that matters more than the session going on: recover the guard.
        self.inner
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    pub fn hub(&self) -> &Arc<Hub> {
        &self.hub
    }

    /// The page colours every participant gets in `set_style`.
    pub fn style(&self) -> StimulusStyle {
        self.style
    }

    /// Capture a scene from `source` and store it (not yet current).
    pub fn add_scene(&self, source: &dyn SceneSource) -> Result<SceneInfo, SceneError> {
        let raw = source.capture()?;
        let mut inner = self.lock();
        let keep = inner.current_scene;
        inner.scenes.insert(&raw, keep)
    }

    /// Make a stored scene current and tell every participant to load it.
    pub fn set_current_scene(&self, scene_id: u64) -> Result<(), SceneError> {
        let mut inner = self.lock();
        let Some(info) = inner.scenes.info(scene_id).cloned() else {
            return Err(SceneError::Unknown { scene_id });
        };
        inner.current_scene = Some(scene_id);
        let n_objects = info.objects.len();
        let n = self
            .hub
            .send_to_participants(&ServerMessage::LoadScene { scene: info });
        drop(inner);
        self.hub.log(
            LogLevel::Info,
            format!(
                "scene {scene_id} ({n_objects} objects) is current; sent to {n} participant(s)"
            ),
        );
        Ok(())
    }

    /// The current scene, if any.
    pub fn current_scene(&self) -> Option<SceneInfo> {
        self.lock().current_scene_info().cloned()
    }

    /// A stored scene's PNG, for `GET /scenes/{id}.png`.
    pub fn scene_png(&self, scene_id: u64) -> Option<Bytes> {
        self.lock().scenes.png(scene_id)
    }

    pub fn photosensitivity_acknowledged(&self) -> bool {
        self.lock().acknowledged
    }

    /// The name of the run in progress ("MI calibration", "flicker"), if any.
    pub fn running(&self) -> Option<&'static str> {
        self.lock().running.as_ref().map(|r| r.name)
    }

    /// A copy of the stimulus log.
    /// What a dashboard that joins now needs for its mirror: the screen on the participant's
    /// page now and any sent ahead for later, oldest first.
    pub fn mirror_backlog(&self) -> Vec<ServerMessage> {
        let inner = self.lock();
        let now_us = self.hub.now_us();
        let url = inner.current_scene_info().map(|s| s.image_url.clone());
        let mut out = Vec::new();
        for sent in inner.log.screens.iter().rev() {
            let due = sent.at_server_us.is_none_or(|t| t <= now_us);
            out.push(ServerMessage::ScreenMirror {
                seq: sent.seq,
                screen: sent.screen.clone(),
                at_server_us: sent.at_server_us,
                scene_image_url: url.clone(),
                scene_object_ids: inner.flicker_object_ids(&sent.screen),
            });
            if due {
                break;
            }
        }
        out.reverse();
        out
    }

    pub fn log_snapshot(&self) -> StimulusLog {
        self.lock().log.clone()
    }

    /// Read the stimulus log in place (no copy).
    pub fn with_log<R>(&self, f: impl FnOnce(&StimulusLog) -> R) -> R {
        f(&self.lock().log)
    }

    /// What a participant that just joined is sent, in order: the colours, the current scene,
    /// and what to show now (the photosensitivity warning until it is acknowledged).
    pub fn on_participant_joined(&self) -> Vec<ServerMessage> {
        let mut inner = self.lock();
        let mut out = vec![ServerMessage::SetStyle { style: self.style }];
        if let Some(info) = inner.current_scene_info() {
            out.push(ServerMessage::LoadScene {
                scene: info.clone(),
            });
        }
        let screen = if !inner.acknowledged {
            Some(Screen::PhotosensitivityWarning)
        } else if inner.running.is_some() {
            // The run's next step comes within a second; a blank now would only flash.
            None
        } else if let (Some(cursor), Some(scene_id)) = (inner.cursor, inner.current_scene) {
            Some(Screen::Cursor {
                scene_id,
                position: cursor.position,
                axis: cursor.axis,
            })
        } else {
            Some(Screen::Fixation)
        };
        if let Some(screen) = screen {
            let seq = inner.take_seq();
            inner.plan_screen(seq, &screen, None);
            inner.log.screens.push(ScreenSent {
                seq,
                screen: screen.clone(),
                at_server_us: None,
                sent_server_us: self.hub.now_us(),
                n_participants: 1,
                run_id: None,
            });
            out.push(ServerMessage::ShowScreen {
                seq,
                screen,
                at_server_us: None,
            });
        }
        out
    }

    /// Queue a screen for every participant and record it. Call with the lock held.
    fn broadcast_screen(
        &self,
        inner: &mut Inner,
        screen: Screen,
        at_server_us: Option<i64>,
        run_id: Option<u64>,
        seq: Option<u32>,
    ) -> (u32, usize) {
        let seq = seq.unwrap_or_else(|| inner.take_seq());
        inner.plan_screen(seq, &screen, at_server_us);
        let msg = ServerMessage::ShowScreen {
            seq,
            screen: screen.clone(),
            at_server_us,
        };
        let n_participants = self.hub.send_to_participants(&msg);
        self.hub
            .send_to_experimenters(&ServerMessage::ScreenMirror {
                seq,
                screen: screen.clone(),
                at_server_us,
                scene_image_url: inner.current_scene_info().map(|s| s.image_url.clone()),
                scene_object_ids: inner.flicker_object_ids(&screen),
            });
        inner.log.screens.push(ScreenSent {
            seq,
            screen,
            at_server_us,
            sent_server_us: self.hub.now_us(),
            n_participants,
            run_id,
        });
        (seq, n_participants)
    }

    /// Show the observer (the session recording) run `run_id`'s record as it now stands.
    fn observe_run(&self, inner: &Inner, run_id: u64) {
        let Some(observer) = self.hub.observer() else {
            return;
        };
        if let Some(json) = inner
            .log
            .run(run_id)
            .and_then(|r| serde_json::to_string(r).ok())
        {
            observer.run(self.hub.now_us(), &json);
        }
    }

    fn refuse(&self, who: &str, what: &str, why: impl Display) {
        self.hub
            .log(LogLevel::Warn, format!("{who}: {what} refused: {why}"));
    }

    /// An experimenter's command. `who` names them in the log lines.
    pub fn control(self: &Arc<Self>, who: &str, command: ControlCommand) {
        match command {
            ControlCommand::SetParticipantStatus { text } => {
                let (seq, n_sent) = self.hub.set_participant_status(&text);
                self.hub.log(
                    LogLevel::Info,
                    format!("{who}: status #{seq} {text:?} sent to {n_sent} participant(s)"),
                );
            }
            ControlCommand::AcknowledgePhotosensitivity => self.acknowledge(who),
            ControlCommand::StartFlicker {
                freqs_hz,
                mode,
                duration_s,
            } => {
                // A refusal is already on the dashboard.
                let _ = self.start_flicker(who, None, freqs_hz, mode, duration_s);
            }
            ControlCommand::RunMiCalibration {
                classes,
                n_blocks,
                trials_per_class,
                seed,
            } => {
                let kind = RunKind::MiCalibration {
                    classes: classes.clone(),
                    n_blocks,
                    trials_per_class,
                    seed,
                };
                match MiCalibration::new(classes, n_blocks, trials_per_class).plan(seed) {
                    Ok(sequence) => {
                        let _ = self.start_sequence(who, kind, &sequence);
                    }
                    Err(e) => self.refuse(who, "run_mi_calibration", e),
                }
            }
            ControlCommand::RunEmgCalibration => {
                let _ =
                    self.start_sequence(who, RunKind::EmgCalibration, &schedule::emg_calibration());
            }
            ControlCommand::ShowCursor { position, axis } => self.show_cursor(who, position, axis),
            ControlCommand::MoveCursor { dx, dy, dz } => self.move_cursor(who, dx, dy, dz),
            ControlCommand::Stop => self.stop(&format!("stopped by {who}")),
            // The session manager takes these before they reach the stimulus controller.
            ControlCommand::StartSession { .. }
            | ControlCommand::CalibrateSsvep
            | ControlCommand::PauseSession
            | ControlCommand::ResumeSession
            | ControlCommand::Override { .. } => {
                self.refuse(who, "session control", "no session runs on this server");
            }
        }
    }

    fn acknowledge(&self, who: &str) {
        let mut inner = self.lock();
        if inner.acknowledged {
            drop(inner);
            self.hub.log(
                LogLevel::Info,
                format!("{who}: photosensitivity was already acknowledged"),
            );
            return;
        }
        inner.acknowledged = true;
        let n = if inner.running.is_none() {
            // The resting screen: the fixation cross.
            self.broadcast_screen(&mut inner, Screen::Fixation, None, None, None)
                .1
        } else {
            0
        };
        drop(inner);
        self.hub.log(
            LogLevel::Info,
            format!(
                "{who}: photosensitivity acknowledged; flicker allowed from now on ({n} page(s) cleared)"
            ),
        );
    }

    /// Whether anything may change the participants' screen now; the reason when not.
    fn check_can_show(&self, inner: &Inner) -> Result<(), String> {
        if !inner.acknowledged {
            return Err(
                "the photosensitivity warning has not been acknowledged: tell the \
                        participant about flicker, then send acknowledge_photosensitivity"
                    .into(),
            );
        }
        if let Some(r) = &inner.running {
            return Err(format!(
                "{} (run {}) is running; stop it first",
                r.name, r.run_id
            ));
        }
        Ok(())
    }

    fn new_run(&self, inner: &mut Inner, who: &str, kind: RunKind) -> (u64, watch::Receiver<bool>) {
        inner.last_run_id += 1;
        let run_id = inner.last_run_id;
        let (cancel_tx, cancel_rx) = watch::channel(false);
        inner.running = Some(Running {
            run_id,
            name: kind.name(),
            _cancel: cancel_tx,
            end_early: None,
        });
        // A run replaces the cursor.
        inner.cursor = None;
        inner.log.runs.push(RunRecord {
            run_id,
            kind,
            requested_by: who.to_owned(),
            requested_server_us: self.hub.now_us(),
            start_server_us: None,
            steps: Vec::new(),
            windows: Vec::new(),
            flicker: None,
            outcome: RunOutcome::Running,
        });
        self.observe_run(inner, run_id);
        (run_id, cancel_rx)
    }

    /// Start a timed sequence of screens as run `kind` (sent ahead, shown at their planned
    /// times); the run's id, or why it was refused (also on the dashboard).
    pub fn start_sequence(
        self: &Arc<Self>,
        who: &str,
        kind: RunKind,
        sequence: &Sequence,
    ) -> Result<u64, String> {
        let what = match kind {
            RunKind::MiCalibration { .. } => "run_mi_calibration",
            RunKind::EmgCalibration => "run_emg_calibration",
            _ => "session sequence",
        };
        let mut inner = self.lock();
        if let Err(why) = self.check_can_show(&inner) {
            drop(inner);
            self.refuse(who, what, &why);
            return Err(why);
        }
        if self.hub.presenter().is_none() {
            drop(inner);
            let why = "no participant page is connected".to_owned();
            self.refuse(who, what, &why);
            return Err(why);
        }
        let name = kind.name();
        let (run_id, cancel) = self.new_run(&mut inner, who, kind);
        let start_us = self.hub.now_us() + SEQUENCE_LEAD_US;
        let mut steps = Vec::with_capacity(sequence.steps.len());
        let mut records = Vec::with_capacity(sequence.steps.len());
        let mut seqs = Vec::with_capacity(sequence.steps.len());
        for step in &sequence.steps {
            let seq = inner.take_seq();
            let at_us = start_us + step.offset_us;
            seqs.push(seq);
            records.push(StepRecord {
                seq,
                offset_us: step.offset_us,
                at_server_us: at_us,
                kind: step.screen.kind(),
            });
            steps.push((seq, at_us, step.screen.clone()));
        }
        let windows: Vec<TrialWindow> = sequence
            .windows
            .iter()
            .map(|w| TrialWindow {
                label: w.label.clone(),
                cue_seq: seqs.get(w.cue_step).copied().unwrap_or_default(),
                start_server_us: start_us + w.start_offset_us,
                end_server_us: start_us + w.end_offset_us,
                invalidated: None,
            })
            .collect();
        let n_windows = windows.len();
        if let Some(run) = inner.log.run_mut(run_id) {
            run.start_server_us = Some(start_us);
            run.steps = records;
            run.windows = windows;
        }
        self.observe_run(&inner, run_id);
        drop(inner);
        let end_us = start_us + sequence.total_us;
        self.hub.log(
            LogLevel::Info,
            format!(
                "{who}: {name} (run {run_id}) starts at t={start_us} µs: {} screens, {n_windows} \
                 trial windows, {:.1} s",
                steps.len(),
                sequence.total_us as f64 / 1e6
            ),
        );
        let this = Arc::clone(self);
        tokio::spawn(async move { this.run_sequence(run_id, steps, end_us, cancel).await });
        Ok(run_id)
    }

    /// Wait until run `run_id` has ended (completed, stopped or refused) and return its record;
    /// `None` when no such run is logged.
    pub async fn wait_run(&self, run_id: u64) -> Option<RunRecord> {
        loop {
            let record = self.with_log(|l| l.run(run_id).cloned())?;
            if record.outcome != RunOutcome::Running {
                return Some(record);
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    }

    async fn run_sequence(
        self: Arc<Self>,
        run_id: u64,
        steps: Vec<(u32, i64, Screen)>,
        end_us: i64,
        mut cancel: watch::Receiver<bool>,
    ) {
        for (seq, at_us, screen) in steps {
            if let Err(why) = self.wait_until(at_us - SEND_AHEAD_US, &mut cancel).await {
                return self.interrupted(run_id, &why);
            }
            if !self.send_run_screen(run_id, seq, screen, at_us) {
                return;
            }
        }
        if let Err(why) = self.wait_until(end_us, &mut cancel).await {
            return self.interrupted(run_id, &why);
        }
        self.finish_run(run_id);
    }

    /// Sleep until `t_us` on the server clock, unless the run is cancelled or the server stops.
    async fn wait_until(
        &self,
        t_us: i64,
        cancel: &mut watch::Receiver<bool>,
    ) -> Result<(), Interrupted> {
        let mut shutdown = self.hub.subscribe_shutdown();
        let wait_us = u64::try_from(t_us - self.hub.now_us()).unwrap_or(0);
        tokio::select! {
            biased;
            // Resolves when the run's sender is dropped (stop), never on a value.
            _ = cancel.wait_for(|c| *c) => Err(Interrupted::Cancelled),
            _ = shutdown.wait_for(|s| *s) => Err(Interrupted::Shutdown),
            () = tokio::time::sleep(Duration::from_micros(wait_us)) => Ok(()),
        }
    }

    fn interrupted(&self, run_id: u64, why: &Interrupted) {
        // A cancelled run was already recorded as stopped by whoever stopped it.
        if let Interrupted::Shutdown = why {
            self.end_run(
                run_id,
                RunOutcome::Stopped {
                    reason: "server shutting down".into(),
                    at_server_us: self.hub.now_us(),
                },
            );
        }
    }

    /// Send one step of run `run_id`, unless the run was stopped meanwhile.
    fn send_run_screen(&self, run_id: u64, seq: u32, screen: Screen, at_us: i64) -> bool {
        let mut inner = self.lock();
        if !inner.is_current(run_id) {
            return false;
        }
        self.broadcast_screen(&mut inner, screen, Some(at_us), Some(run_id), Some(seq));
        true
    }

    /// Mark `run_id` ended with `outcome` if it is still the one running.
    fn end_run(&self, run_id: u64, outcome: RunOutcome) -> bool {
        let mut inner = self.lock();
        if !inner.is_current(run_id) {
            return false;
        }
        inner.running = None;
        if let Some(run) = inner.log.run_mut(run_id) {
            run.outcome = outcome;
        }
        self.observe_run(&inner, run_id);
        true
    }

    fn finish_run(&self, run_id: u64) {
        let at_server_us = self.hub.now_us();
        let name = self.with_log(|l| l.run(run_id).map(|r| r.kind.name()));
        if self.end_run(run_id, RunOutcome::Completed { at_server_us }) {
            self.hub.log(
                LogLevel::Info,
                format!("{} (run {run_id}) done", name.unwrap_or("run")),
            );
        }
    }

    /// End sequence run `run_id` now, before its planned end (the experimenter decided what
    /// its window was to ask): it is recorded as stopped for `reason`, the pages show a blank
    /// screen, and [`Stimulus::wait_run`] returns. Why not: it is not the running sequence (a
    /// flicker ends by [`Stimulus::end_flicker_early`]).
    pub fn end_sequence(&self, run_id: u64, reason: &str) -> Result<(), String> {
        let mut inner = self.lock();
        let Some(running) = inner.running.as_ref().filter(|r| r.run_id == run_id) else {
            return Err(format!("run {run_id} is not running"));
        };
        if running.end_early.is_some() {
            return Err(format!("run {run_id} is a flicker"));
        }
        let name = running.name;
        // Dropping its cancel sender ends the run's task before its next screen.
        let was = inner.running.take();
        let now_us = self.hub.now_us();
        if let Some(run) = inner.log.run_mut(run_id) {
            run.outcome = RunOutcome::Stopped {
                reason: reason.to_owned(),
                at_server_us: now_us,
            };
        }
        self.observe_run(&inner, run_id);
        self.broadcast_screen(&mut inner, Screen::Blank, None, None, None);
        drop(inner);
        drop(was);
        self.hub.log(
            LogLevel::Info,
            format!("{name} (run {run_id}) ended early: {reason}"),
        );
        Ok(())
    }

    /// Stop whatever runs, clear the cursor, and show every participant the stopped screen.
    pub fn stop(&self, reason: &str) {
        let mut inner = self.lock();
        let was = inner.running.take();
        let now_us = self.hub.now_us();
        if let Some(r) = &was {
            if let Some(run) = inner.log.run_mut(r.run_id) {
                run.outcome = RunOutcome::Stopped {
                    reason: reason.to_owned(),
                    at_server_us: now_us,
                };
            }
            self.observe_run(&inner, r.run_id);
        }
        inner.cursor = None;
        let screen = Screen::Stopped {
            reason: reason.to_owned(),
        };
        let (_, n) = self.broadcast_screen(&mut inner, screen, None, None, None);
        drop(inner);
        // Dropping the run's cancel sender (in `was`) wakes its task, which ends.
        let what = match &was {
            Some(r) => format!("{} (run {}) stopped", r.name, r.run_id),
            None => "nothing was running".to_owned(),
        };
        drop(was);
        self.hub.log(
            LogLevel::Warn,
            format!("stop ({reason}): {what}; {n} participant page(s) show the stopped screen"),
        );
    }

    /// Flicker the current scene's objects `object_indices` (the first ones when `None`) at
    /// `freqs_hz` once the pages' refresh is measured; the run's id, or why it was refused
    /// (also on the dashboard). A display that cannot show the plan refuses the run later.
    pub fn start_flicker(
        self: &Arc<Self>,
        who: &str,
        object_indices: Option<Vec<u32>>,
        freqs_hz: Vec<f64>,
        mode: FlickerMode,
        duration_s: f64,
    ) -> Result<u64, String> {
        let what = "start_flicker";
        let mut inner = self.lock();
        let checked = self.check_can_show(&inner).and_then(|()| {
            // Only the presenting page answers the probe (a second page's answer is refused).
            let participants: Vec<ClientId> = self.hub.presenter().into_iter().collect();
            if participants.is_empty() {
                return Err("no participant page is connected".to_owned());
            }
            let Some(scene) = inner.current_scene_info() else {
                return Err("no scene is current".to_owned());
            };
            if freqs_hz.is_empty() {
                return Err("no frequencies given".to_owned());
            }
            if freqs_hz.len() > scene.objects.len() {
                return Err(format!(
                    "{} frequencies but scene {} has only {} objects",
                    freqs_hz.len(),
                    scene.scene_id,
                    scene.objects.len()
                ));
            }
            if let Some(indices) = &object_indices {
                if indices.len() != freqs_hz.len() {
                    return Err(format!(
                        "{} objects for {} frequencies",
                        indices.len(),
                        freqs_hz.len()
                    ));
                }
                for (k, &i) in indices.iter().enumerate() {
                    if i as usize >= scene.objects.len() || indices[..k].contains(&i) {
                        return Err(format!(
                            "object index {i} is repeated or not in scene {} ({} objects)",
                            scene.scene_id,
                            scene.objects.len()
                        ));
                    }
                }
            }
            if !(duration_s.is_finite() && duration_s > 0.0) {
                return Err(format!(
                    "duration_s must be positive and finite, got {duration_s}"
                ));
            }
            if duration_s > MAX_FLICKER_S {
                return Err(format!(
                    "duration_s {duration_s} s is over the {MAX_FLICKER_S} s limit"
                ));
            }
            Ok(participants.len())
        });
        let n_participants = match checked {
            Ok(n) => n,
            Err(why) => {
                drop(inner);
                self.refuse(who, what, &why);
                return Err(why);
            }
        };
        let object_indices =
            object_indices.unwrap_or_else(|| (0..freqs_hz.len()).map(|i| i as u32).collect());
        let kind = RunKind::Flicker {
            freqs_hz: freqs_hz.clone(),
            mode,
            duration_s,
        };
        let (run_id, cancel) = self.new_run(&mut inner, who, kind);
        let (end_early_tx, end_early) = watch::channel(None);
        if let Some(running) = inner.running.as_mut() {
            running.end_early = Some(end_early_tx);
        }
        let measure_seq = inner.take_seq();
        // Room for every participant's answer; extra answers (a page measuring twice) are
        // dropped by try_send.
        let (reply_tx, replies) = mpsc::channel(n_participants);
        inner.refresh_waits.insert(measure_seq, reply_tx);
        let n_expected = self
            .hub
            .send_to_participants(&ServerMessage::MeasureRefresh {
                seq: measure_seq,
                duration_ms: MEASURE_REFRESH_MS,
            });
        if n_expected == 0 {
            inner.refresh_waits.remove(&measure_seq);
            drop(inner);
            let why = "measure_refresh reached no participant".to_owned();
            self.refuse_run(run_id, who, why.clone());
            return Err(why);
        }
        drop(inner);
        self.hub.log(
            LogLevel::Info,
            format!(
                "{who}: flicker (run {run_id}): measuring the refresh of {n_expected} \
                 participant page(s) (measure_refresh #{measure_seq})"
            ),
        );
        let job = FlickerJob {
            run_id,
            who: who.to_owned(),
            measure_seq,
            n_expected,
            replies,
            cancel,
            end_early,
            freqs_hz,
            object_indices,
            mode,
            duration_s,
        };
        let this = Arc::clone(self);
        tokio::spawn(async move { this.run_flicker(job).await });
        Ok(run_id)
    }

    /// End a flicker that cannot be shown, saying why.
    fn refuse_run(&self, run_id: u64, who: &str, reason: String) {
        let ended = self.end_run(
            run_id,
            RunOutcome::Refused {
                reason: reason.clone(),
            },
        );
        if ended {
            self.refuse(who, "start_flicker", reason);
        }
    }

    async fn run_flicker(self: Arc<Self>, job: FlickerJob) {
        let FlickerJob {
            run_id,
            who,
            measure_seq,
            n_expected,
            mut replies,
            mut cancel,
            mut end_early,
            freqs_hz,
            object_indices,
            mode,
            duration_s,
        } = job;
        let deadline = tokio::time::Instant::now() + REFRESH_TIMEOUT;
        let mut shutdown = self.hub.subscribe_shutdown();
        let mut got: Vec<(ClientId, RefreshReport)> = Vec::with_capacity(n_expected);
        let mut interrupted = None;
        while got.len() < n_expected {
            tokio::select! {
                biased;
                _ = cancel.wait_for(|c| *c) => { interrupted = Some(Interrupted::Cancelled); break; }
                _ = shutdown.wait_for(|s| *s) => { interrupted = Some(Interrupted::Shutdown); break; }
                reply = replies.recv() => match reply {
                    Some((client_id, report)) => {
                        if !got.iter().any(|(id, _)| *id == client_id) {
                            got.push((client_id, report));
                        }
                    }
                    None => break,
                },
                () = tokio::time::sleep_until(deadline) => break,
            }
        }
        self.lock().refresh_waits.remove(&measure_seq);
        if let Some(why) = interrupted {
            return self.interrupted(run_id, &why);
        }
        if got.len() < n_expected {
            let missing = n_expected - got.len();
            return self.refuse_run(
                run_id,
                &who,
                format!(
                    "{missing} of {n_expected} participant page(s) did not answer measure_refresh \
                     #{measure_seq} within {} s",
                    REFRESH_TIMEOUT.as_secs()
                ),
            );
        }
        let mut accepted: Option<Vec<PlannedFrequency>> = None;
        let mut refresh_hz = Vec::with_capacity(got.len());
        for (client_id, report) in &got {
            let hz = report.refresh_hz;
            if !USABLE_REFRESH_HZ.contains(&hz) {
                return self.refuse_run(
                    run_id,
                    &who,
                    format!("client {client_id} measured an unusable refresh rate of {hz} Hz"),
                );
            }
            match plan::plan(&freqs_hz, mode, hz) {
                Ok(p) => {
                    accepted.get_or_insert(p);
                }
                Err(e) => {
                    return self.refuse_run(
                        run_id,
                        &who,
                        format!("client {client_id} refreshes at {hz:.2} Hz: {e}"),
                    );
                }
            }
            refresh_hz.push((*client_id, hz));
        }
        let Some(planned) = accepted else {
            return self.refuse_run(run_id, &who, "no refresh measurement".to_owned());
        };
        let Some((end_us, blank_seq)) = self.begin_flicker(
            run_id,
            &who,
            mode,
            planned,
            &object_indices,
            refresh_hz,
            duration_s,
        ) else {
            return;
        };
        let end_us = tokio::select! {
            biased;
            Ok(_) = end_early.wait_for(Option::is_some) => end_us,
            waited = self.wait_until(end_us - SEND_AHEAD_US, &mut cancel) => match waited {
                Ok(()) => end_us,
                Err(why) => return self.interrupted(run_id, &why),
            },
        };
        // The record says when it ends: an early end moved it there.
        let end_us = self
            .with_log(|l| {
                l.run(run_id)
                    .and_then(|r| r.flicker.as_ref())
                    .map(|f| f.end_server_us)
            })
            .unwrap_or(end_us);
        if !self.send_run_screen(run_id, blank_seq, Screen::Blank, end_us) {
            return;
        }
        if let Err(why) = self.wait_until(end_us, &mut cancel).await {
            return self.interrupted(run_id, &why);
        }
        self.finish_run(run_id);
    }

    /// Send the flicker screen of an accepted plan and record it. Returns when it ends and the
    /// seq its closing blank screen will have; `None` if the run was stopped meanwhile.
    #[allow(clippy::too_many_arguments)] // the parts of one accepted plan, each used once
    fn begin_flicker(
        &self,
        run_id: u64,
        who: &str,
        mode: FlickerMode,
        planned: Vec<PlannedFrequency>,
        object_indices: &[u32],
        refresh_hz: Vec<(ClientId, f64)>,
        duration_s: f64,
    ) -> Option<(i64, u32)> {
        let mut inner = self.lock();
        if !inner.is_current(run_id) {
            return None;
        }
        let scene = inner
            .current_scene_info()
            .map(|s| (s.scene_id, s.objects.clone()));
        let fits = |o: &Vec<SceneObject>| object_indices.iter().all(|&i| (i as usize) < o.len());
        let Some((scene_id, objects)) = scene.filter(|(_, o)| fits(o)) else {
            drop(inner);
            self.refuse_run(
                run_id,
                who,
                "the current scene changed while the refresh was measured".into(),
            );
            return None;
        };
        let targets: Vec<FlickerTarget> = planned
            .iter()
            .enumerate()
            .map(|(i, p)| FlickerTarget {
                object_index: object_indices.get(i).copied().unwrap_or(u32::MAX),
                freq_hz: p.presented_hz,
                phase_rad: 0.0,
            })
            .collect();
        let onset_us = self.hub.now_us() + FLICKER_LEAD_US;
        let end_us = onset_us + (duration_s * 1e6).round() as i64;
        let screen = Screen::Flicker {
            scene_id,
            mode,
            targets: targets.clone(),
            contrast: self.contrast,
        };
        let (seq, n) =
            self.broadcast_screen(&mut inner, screen, Some(onset_us), Some(run_id), None);
        let blank_seq = inner.take_seq();
        let summary: Vec<String> = planned
            .iter()
            .zip(
                object_indices
                    .iter()
                    .filter_map(|&i| objects.get(i as usize)),
            )
            .map(|(p, o)| {
                let frames = p
                    .frames_per_cycle
                    .map(|f| format!(", {f} frames"))
                    .unwrap_or_default();
                format!(
                    "{} {} Hz → {:.3} Hz{frames}",
                    o.object_id, p.requested_hz, p.presented_hz
                )
            })
            .collect();
        let refresh_text: Vec<String> = refresh_hz
            .iter()
            .map(|(id, hz)| format!("client {id} {hz:.2} Hz"))
            .collect();
        if let Some(run) = inner.log.run_mut(run_id) {
            run.start_server_us = Some(onset_us);
            run.steps = vec![
                StepRecord {
                    seq,
                    offset_us: 0,
                    at_server_us: onset_us,
                    kind: "flicker",
                },
                StepRecord {
                    seq: blank_seq,
                    offset_us: end_us - onset_us,
                    at_server_us: end_us,
                    kind: "blank",
                },
            ];
            run.flicker = Some(FlickerRecord {
                scene_id,
                mode,
                refresh_hz,
                planned,
                targets,
                contrast: self.contrast,
                seq,
                onset_server_us: onset_us,
                end_server_us: end_us,
                ended_early: None,
            });
        }
        self.observe_run(&inner, run_id);
        drop(inner);
        self.hub.log(
            LogLevel::Info,
            format!(
                "{who}: flicker (run {run_id}) on scene {scene_id}, {mode:?} at {}: {}; screen \
                 #{seq} to {n} page(s) from t={onset_us} µs for {duration_s} s",
                refresh_text.join(", "),
                summary.join("; ")
            ),
        );
        Some((end_us, blank_seq))
    }

    /// End flicker run `run_id` before its planned end (dynamic stopping decided): its blank
    /// screen is shown [`EARLY_END_LEAD_US`] from now, the run record says so (the flicker's
    /// `end_server_us` and `ended_early`), and [`Stimulus::wait_run`] returns then. The end it
    /// will have, or why not: no such flicker is on screen (not running, another kind of run,
    /// its refresh still being measured). A flicker whose blank is already on its way keeps its
    /// end.
    pub fn end_flicker_early(&self, run_id: u64, reason: &str) -> Result<i64, String> {
        let mut inner = self.lock();
        if !inner.is_current(run_id) {
            return Err(format!("run {run_id} is not running"));
        }
        let asked_us = self.hub.now_us();
        let Some(run) = inner.log.run_mut(run_id) else {
            return Err(format!("run {run_id} is not in the log"));
        };
        let Some(flicker) = run.flicker.as_mut() else {
            return Err(format!(
                "run {run_id} shows no flicker yet (a {} run, or its refresh is being measured)",
                run.kind.name()
            ));
        };
        let planned_us = flicker.end_server_us;
        if flicker.ended_early.is_some()
            || asked_us + EARLY_END_LEAD_US >= planned_us - SEND_AHEAD_US
        {
            // Ended early already, or its blank is (about to be) sent: it ends as it is.
            return Ok(planned_us);
        }
        let end_us = (asked_us + EARLY_END_LEAD_US).max(flicker.onset_server_us);
        let onset_us = flicker.onset_server_us;
        flicker.end_server_us = end_us;
        flicker.ended_early = Some(EarlyEnd {
            asked_server_us: asked_us,
            planned_end_server_us: planned_us,
            reason: reason.to_owned(),
        });
        if let Some(blank) = run.steps.iter_mut().find(|s| s.kind == "blank") {
            blank.at_server_us = end_us;
            blank.offset_us = end_us - onset_us;
        }
        if let Some(tx) = inner.running.as_ref().and_then(|r| r.end_early.as_ref()) {
            // The task holds the receiver until the run ends, and the run is current.
            let _ = tx.send(Some(end_us));
        }
        self.observe_run(&inner, run_id);
        drop(inner);
        self.hub.log(
            LogLevel::Info,
            format!(
                "flicker (run {run_id}) ends early at t={end_us} µs, {:.2} s after its onset \
                 ({:.2} s planned): {reason}",
                (end_us - onset_us) as f64 * 1e-6,
                (planned_us - onset_us) as f64 * 1e-6
            ),
        );
        Ok(end_us)
    }

    fn show_cursor(&self, who: &str, position: CursorPosition, axis: CursorAxis) {
        let mut inner = self.lock();
        let checked = self.check_can_show(&inner).and_then(|()| {
            inner
                .current_scene
                .ok_or_else(|| "no scene is current".to_owned())
        });
        let scene_id = match checked {
            Ok(id) => id,
            Err(why) => {
                drop(inner);
                return self.refuse(who, "show_cursor", why);
            }
        };
        let cursor = Cursor::new(position, axis);
        inner.cursor = Some(cursor);
        let screen = Screen::Cursor {
            scene_id,
            position: cursor.position,
            axis: cursor.axis,
        };
        let (seq, n) = self.broadcast_screen(&mut inner, screen, None, None, None);
        drop(inner);
        let p = cursor.position;
        self.hub.log(
            LogLevel::Info,
            format!(
                "{who}: cursor on scene {scene_id} at ({:.3}, {:.3}, {:.3}) along {axis:?}; \
                 screen #{seq} to {n} page(s)",
                p.x, p.y, p.z
            ),
        );
    }

    fn move_cursor(&self, who: &str, dx: f64, dy: f64, dz: f64) {
        let mut inner = self.lock();
        let checked = match (inner.cursor, inner.current_scene) {
            (None, _) => Err("no cursor is shown (send show_cursor first)"),
            (Some(_), None) => Err("no scene is current"),
            (Some(cursor), Some(scene_id)) => Ok((cursor, scene_id)),
        };
        let (mut cursor, scene_id) = match checked {
            Ok(c) => c,
            Err(why) => {
                drop(inner);
                return self.refuse(who, "move_cursor", why);
            }
        };
        cursor.step(dx, dy, dz);
        inner.cursor = Some(cursor);
        let screen = Screen::Cursor {
            scene_id,
            position: cursor.position,
            axis: cursor.axis,
        };
        self.broadcast_screen(&mut inner, screen, None, None, None);
        drop(inner);
        // Moves come several times a second: the server log only, not the dashboard.
        tracing::debug!(?cursor, "cursor moved");
    }

    /// The current cursor, if one is shown.
    pub fn cursor(&self) -> Option<Cursor> {
        self.lock().cursor
    }

    /// A page's `refresh_measured`: shown on its dashboard row, and handed to a waiting flicker.
    pub fn on_refresh_measured(
        &self,
        who: &str,
        client_id: ClientId,
        seq: Option<u32>,
        report: RefreshReport,
    ) {
        let usable = USABLE_REFRESH_HZ.contains(&report.refresh_hz);
        let mut inner = self.lock();
        inner.log.refresh.push(RefreshRecord {
            client_id,
            seq,
            report: report.clone(),
            received_server_us: self.hub.now_us(),
        });
        if let Some(wait) = seq.and_then(|s| inner.refresh_waits.get(&s)) {
            // Full only when this page answered twice; the first answer counts.
            let _ = wait.try_send((client_id, report.clone()));
        }
        drop(inner);
        if usable {
            self.hub.log(
                LogLevel::Info,
                format!(
                    "{who}: refresh {:.2} Hz (period {:.1} µs, jitter {:.0} µs, {} of {} \
                     intervals dropped)",
                    report.refresh_hz,
                    report.period_us,
                    report.jitter_us,
                    report.n_dropped,
                    report.n_intervals
                ),
            );
            self.hub.set_refresh(client_id, report);
        } else {
            self.hub.log(
                LogLevel::Warn,
                format!(
                    "{who}: reported an unusable refresh rate of {} Hz (expected {}..={} Hz); \
                     ignored",
                    report.refresh_hz,
                    USABLE_REFRESH_HZ.start(),
                    USABLE_REFRESH_HZ.end()
                ),
            );
        }
    }

    /// A page's `screen_shown`: matched with the plan, recorded, warned about when late.
    pub fn on_screen_shown(
        &self,
        who: &str,
        client_id: ClientId,
        seq: u32,
        frame_index: u64,
        t_shown_server_us: i64,
    ) {
        let mut inner = self.lock();
        let planned = inner.planned.get(&seq).copied();
        let lateness_us = planned
            .and_then(|p| p.at_server_us)
            .map(|at| t_shown_server_us.saturating_sub(at));
        inner.log.shown.push(ScreenShownRecord {
            client_id,
            seq,
            kind: planned.map(|p| p.kind),
            planned_server_us: planned.and_then(|p| p.at_server_us),
            shown_server_us: t_shown_server_us,
            frame_index,
            lateness_us,
        });
        drop(inner);
        let Some(planned) = planned else {
            return self.hub.log(
                LogLevel::Warn,
                format!(
                    "{who}: screen_shown for #{seq}, which the server did not send (or forgot)"
                ),
            );
        };
        let Some(lateness_us) = lateness_us else {
            return;
        };
        let period_us = self
            .hub
            .refresh_of(client_id)
            .map(|r| r.period_us)
            .filter(|p| p.is_finite() && *p > 0.0)
            .unwrap_or(DEFAULT_PERIOD_US);
        let limit_us = LATE_PERIODS * period_us;
        let lateness = lateness_us as f64;
        if lateness.abs() > limit_us {
            let when = if lateness > 0.0 { "after" } else { "before" };
            self.hub.log(
                LogLevel::Warn,
                format!(
                    "{who}: screen #{seq} ({}) shown {:.1} ms {when} its planned time (frame \
                     {frame_index}; allowed {:.1} ms, {LATE_PERIODS} refresh periods)",
                    planned.kind,
                    lateness.abs() / 1000.0,
                    limit_us / 1000.0
                ),
            );
        }
    }

    /// A page's batch of presented frames: kept (bounded) and counted per screen.
    pub fn on_frame_log(&self, client_id: ClientId, screen_seq: u32, frames: Vec<FrameRecord>) {
        if let Some(observer) = self.hub.observer() {
            observer.frames(client_id, screen_seq, &frames, self.hub.now_us());
        }
        self.lock().log.add_frames(client_id, screen_seq, frames);
    }

    /// A page's `scene_loaded`: a failure is warned about.
    pub fn on_scene_loaded(
        &self,
        who: &str,
        client_id: ClientId,
        scene_id: u64,
        error: Option<String>,
    ) {
        self.lock().log.scene_loads.push(SceneLoad {
            client_id,
            scene_id,
            error: error.clone(),
            received_server_us: self.hub.now_us(),
        });
        match error {
            Some(e) => self.hub.log(
                LogLevel::Warn,
                format!("{who}: could not load scene {scene_id}: {e}"),
            ),
            None => self
                .hub
                .log(LogLevel::Info, format!("{who}: scene {scene_id} loaded")),
        }
    }

    /// A page voided a trial: warned about, and the trial window covering it marked.
    pub fn on_trial_invalidated(
        &self,
        who: &str,
        client_id: ClientId,
        screen_seq: u32,
        reason: &str,
        t_server_us: i64,
    ) {
        let mut inner = self.lock();
        let kind = inner.planned.get(&screen_seq).map_or("unknown", |p| p.kind);
        inner.log.invalidated.push(Invalidation {
            client_id,
            screen_seq,
            reason: reason.to_owned(),
            t_server_us,
        });
        let mut voided = Vec::new();
        for run in inner.log.runs.iter_mut().rev().take(4) {
            for w in &mut run.windows {
                let during = (w.start_server_us..=w.end_server_us).contains(&t_server_us);
                if w.cue_seq == screen_seq || during {
                    w.invalidated = Some(reason.to_owned());
                    voided.push(format!("{} (cue #{})", w.label, w.cue_seq));
                }
            }
        }
        drop(inner);
        let voided = if voided.is_empty() {
            String::new()
        } else {
            format!("; trial window {} void", voided.join(", "))
        };
        self.hub.log(
            LogLevel::Warn,
            format!(
                "{who}: trial on screen #{screen_seq} ({kind}) invalidated at t={t_server_us} µs: \
                 {reason}{voided}"
            ),
        );
    }
}
