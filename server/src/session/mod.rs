//! The session a lab runs: calibration (EMG, 4-class MI, the cursor's 2-class MI, SSVEP for
//! TRCA when configured) with its accuracy, then the what / how /
//! where / confirm loop ([`driver::Runner`]) on the simulated robot until the task's BDDL goal
//! holds, then the metrics report ([`report`]). `noir demo` ([`demo`]) runs all of it with a
//! simulated participant who follows the task's reference solution.

pub mod catalog;
pub mod demo;
pub mod driver;
pub mod habits;
pub mod journal;
pub mod manager;
pub mod models;
pub mod offline;
pub mod participant;
pub mod report;
pub mod review;
pub mod stand_in;

use std::sync::Arc;
use std::time::Duration;

use noir_decode::mi::MiMethod;
use noir_protocol::LogLevel;
use noir_protocol::stimulus::MiCue;
use noir_stimulus::schedule::{self, MiCalibration};

use noir_protocol::stimulus::Screen;

use self::models::{CalibrationError, EmgModel, MiModel, SsvepModel, wait_for_eeg};
use crate::acquisition::sim::LiveIntent;
use crate::config::{EegConfig, SessionConfig};
use crate::live::Live;
use crate::live::ssvep::{self, Channels};
use crate::stimulus::{RunKind, RunOutcome, Stimulus};

/// Why a calibration run gave no model.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("the {what} run was refused: {reason}")]
    Refused { what: &'static str, reason: String },
    #[error("the {what} run did not complete: {outcome}")]
    Incomplete { what: &'static str, outcome: String },
    #[error(transparent)]
    Fit(#[from] CalibrationError),
}

/// Calibrate what `models` lacks, EMG first, then 4-class MI, then the cursor's 2-class MI, then
/// SSVEP when `[session] ssvep_method` is TRCA (a stored model of other frequencies is
/// recalibrated); `simulated`: the simulated participant follows the cues.
pub async fn calibrate_missing(
    models: &mut models::Models,
    live: &Live,
    stimulus: &Arc<Stimulus>,
    config: &crate::config::Config,
    simulated: bool,
) -> Result<(), RunError> {
    if models.emg.is_none() {
        models.emg = Some(calibrate_emg(live, stimulus, simulated).await?);
    }
    let (cfg, eeg, seed) = (&config.session, &config.eeg, config.sim.seed);
    if models.mi.is_none() {
        let plan = MiPlan::four_class(cfg);
        models.mi = Some(calibrate_mi(live, stimulus, &plan, cfg, eeg, simulated, seed).await?);
    }
    if models.mi2.is_none() {
        let plan = MiPlan::two_class(cfg);
        models.mi2 = Some(calibrate_mi(live, stimulus, &plan, cfg, eeg, simulated, seed).await?);
    }
    let stale = models
        .ssvep
        .as_ref()
        .is_some_and(|m| !m.fits(&cfg.freqs_hz));
    if cfg.ssvep_method.is_calibrated() && (models.ssvep.is_none() || stale) {
        models.ssvep = Some(calibrate_ssvep(live, stimulus, cfg, eeg, simulated).await?);
    }
    Ok(())
}

/// The participant's habits for the session's learning, compared by `[learn.encoder]`
/// (`Err`: why learning is off: not enabled, or the encoder cannot run).
pub fn open_habits(
    config: &crate::config::Config,
    participant: &str,
) -> Result<habits::Habits, String> {
    let learning = &config.session.learning;
    if !learning.enabled {
        return Err("[session.learning] enabled = false".into());
    }
    let encoder =
        noir_learn::OnnxEncoder::open(&config.learn.encoder).map_err(|e| e.to_string())?;
    let habits = habits::Habits::open(
        &config.session.models_dir,
        participant,
        Box::new(encoder),
        learning.clone(),
    )
    .map_err(|e| e.to_string())?;
    // Without the feature maps the cursor starts at the remembered point as it was.
    let points = &config.learn.points;
    Ok(match noir_learn::OnnxFeatureMaps::open(points) {
        Ok(maps) => habits.with_points(habits::PointMaps {
            maps,
            window_cells: points.window_cells,
            refine: points.refine,
        }),
        Err(e) => habits.without_points(e.to_string()),
    })
}

/// Tell the dashboard a calibration runs (the session's task stays as it was announced).
fn show_calibration(hub: &crate::hub::Hub, detail: String, ends_server_us: Option<i64>) {
    let last = hub.session_status();
    let task = last.as_ref().map(|s| s.task.clone()).unwrap_or_default();
    hub.set_session_status(noir_protocol::session::SessionStatus {
        ends_server_us,
        mi_cv_accuracy: last.as_ref().and_then(|s| s.mi_cv_accuracy),
        emg_margin: last.as_ref().and_then(|s| s.emg_margin),
        mi2_cv_accuracy: last.as_ref().and_then(|s| s.mi2_cv_accuracy),
        ssvep_cv_accuracy: last.as_ref().and_then(|s| s.ssvep_cv_accuracy),
        ..new_status(&task, "calibration", detail, hub.now_us())
    });
}

/// Put a finished calibration's accuracy (or margin) on the dashboard, the rest as it was.
fn show_result(
    hub: &crate::hub::Hub,
    set: impl FnOnce(&mut noir_protocol::session::SessionStatus),
) {
    if let Some(mut status) = hub.session_status() {
        set(&mut status);
        hub.set_session_status(status);
    }
}

/// A status with nothing decided yet.
pub fn new_status(
    task: &str,
    stage: &str,
    detail: String,
    since_server_us: i64,
) -> noir_protocol::session::SessionStatus {
    noir_protocol::session::SessionStatus {
        task: task.to_owned(),
        stage: stage.to_owned(),
        detail,
        since_server_us,
        ends_server_us: None,
        proposal: None,
        skills: Vec::new(),
        goal_atoms: Vec::new(),
        decisions: Vec::new(),
        choice: None,
        mi_cv_accuracy: None,
        emg_margin: None,
        mi2_cv_accuracy: None,
        ssvep_cv_accuracy: None,
    }
}

/// Announce a session of `task` on the dashboard before its calibration.
pub fn announce(hub: &crate::hub::Hub, task: &str) {
    hub.set_session_status(new_status(task, "idle", "starting".into(), hub.now_us()));
}

/// While run `run_id` plays, make the simulated participant do what each trial window asks
/// (imagine the cued class, clench on "Clench"), from just before the window to its end.
async fn follow_windows(live: &Live, stimulus: &Stimulus, run_id: u64) {
    let windows = stimulus
        .with_log(|l| l.run(run_id).map(|r| r.windows.clone()))
        .unwrap_or_default();
    let hub = stimulus.hub();
    for w in windows {
        let intent = match w.label.as_str() {
            "clench" => participant::clenching(true),
            "rest" => LiveIntent::default(),
            label => match MiCue::ALL.into_iter().find(|c| c.label() == label) {
                Some(cue) => participant::imagining(cue),
                None => continue,
            },
        };
        // A person reacts to the cue; the window opens after their reaction.
        let lead_us = 300_000;
        let wait = u64::try_from(w.start_server_us - lead_us - hub.now_us()).unwrap_or(0);
        tokio::time::sleep(Duration::from_micros(wait)).await;
        live.set_sim_intent(intent);
        let wait = u64::try_from(w.end_server_us - hub.now_us()).unwrap_or(0);
        tokio::time::sleep(Duration::from_micros(wait)).await;
        live.set_sim_intent(LiveIntent::default());
    }
}

/// Take each trial window's EEG from the ring as soon as the window has passed.
async fn collect_windows(live: &Live, stimulus: &Stimulus, run_id: u64) -> Vec<models::Trial> {
    let windows = stimulus
        .with_log(|l| l.run(run_id).map(|r| r.windows.clone()))
        .unwrap_or_default();
    let hub = stimulus.hub();
    let mut trials = Vec::with_capacity(windows.len());
    for w in windows {
        let wait = u64::try_from(w.end_server_us - hub.now_us()).unwrap_or(0);
        tokio::time::sleep(Duration::from_micros(wait)).await;
        wait_for_eeg(live.eeg(), w.end_server_us, Duration::from_secs(5)).await;
        let window_s = (w.end_server_us - w.start_server_us) as f64 * 1e-6;
        let eeg = live
            .eeg()
            .window(w.start_server_us, window_s)
            .map_err(|e| e.to_string());
        trials.push((w, eeg));
    }
    trials
}

async fn play(
    live: &Live,
    stimulus: &Arc<Stimulus>,
    what: &'static str,
    kind: RunKind,
    sequence: &schedule::Sequence,
    simulated: bool,
) -> Result<Vec<models::Trial>, RunError> {
    let run_id = stimulus
        .start_sequence("calibration", kind, sequence)
        .map_err(|reason| RunError::Refused { what, reason })?;
    let ends = stimulus
        .with_log(|l| l.run(run_id).and_then(|r| r.start_server_us))
        .map(|t| t + sequence.total_us);
    show_calibration(stimulus.hub(), format!("{what}: follow the cues"), ends);
    let follow = async {
        if simulated {
            follow_windows(live, stimulus, run_id).await;
        }
    };
    let played = async { tokio::join!(follow, collect_windows(live, stimulus, run_id)) };
    // A stopped run ends the calibration at once, not after its last planned window.
    let stopped = async {
        loop {
            match stimulus.wait_run(run_id).await {
                Some(r) if !matches!(r.outcome, RunOutcome::Completed { .. }) => return r,
                // Completed: the windows are being taken; let them finish.
                _ => std::future::pending::<()>().await,
            }
        }
    };
    let mut trials = tokio::select! {
        ((), trials) = played => trials,
        record = stopped => {
            live.set_sim_intent(LiveIntent::default());
            return Err(RunError::Incomplete { what, outcome: format!("{:?}", record.outcome) });
        }
    };
    let record = stimulus
        .wait_run(run_id)
        .await
        .ok_or_else(|| RunError::Incomplete {
            what,
            outcome: "vanished from the log".into(),
        })?;
    if !matches!(record.outcome, RunOutcome::Completed { .. }) {
        return Err(RunError::Incomplete {
            what,
            outcome: format!("{:?}", record.outcome),
        });
    }
    // Windows the page voided (a hidden page) since they were taken.
    for (w, _) in &mut trials {
        if let Some(r) = record
            .windows
            .iter()
            .find(|r| r.start_server_us == w.start_server_us)
        {
            w.invalidated.clone_from(&r.invalidated);
        }
    }
    Ok(trials)
}

/// The EMG calibration (3 rest + 3 clench windows) and its fitted detector; the margin goes on
/// the dashboard.
pub async fn calibrate_emg(
    live: &Live,
    stimulus: &Arc<Stimulus>,
    simulated: bool,
) -> Result<EmgModel, RunError> {
    let trials = play(
        live,
        stimulus,
        "EMG calibration",
        RunKind::EmgCalibration,
        &schedule::emg_calibration(),
        simulated,
    )
    .await?;
    let model = models::fit_emg(&trials)?;
    show_calibration(
        stimulus.hub(),
        format!("EMG calibration: clench/rest margin {:.2}", model.margin),
        None,
    );
    show_result(stimulus.hub(), |s| s.emg_margin = Some(model.margin));
    stimulus.hub().log(
        LogLevel::Info,
        format!(
            "EMG calibration: clench/rest margin {:.2} (threshold {:.3e})",
            model.margin, model.model.threshold
        ),
    );
    Ok(model)
}

/// An MI calibration's classes and schedule size.
#[derive(Debug, Clone, PartialEq)]
pub struct MiPlan {
    /// "MI calibration", "MI 2-class calibration": how the dashboard and the log name it.
    pub what: &'static str,
    pub classes: Vec<MiCue>,
    pub n_blocks: u32,
    pub trials_per_class: u32,
}

impl MiPlan {
    /// The 4-class calibration (`[session] calibration_blocks`, `calibration_trials_per_class`).
    pub fn four_class(cfg: &SessionConfig) -> Self {
        Self {
            what: "MI calibration",
            classes: MiCue::ALL.to_vec(),
            n_blocks: cfg.calibration_blocks,
            trials_per_class: cfg.calibration_trials_per_class,
        }
    }

    /// The cursor's left vs right hand calibration (`[session] mi2_calibration_*`).
    pub fn two_class(cfg: &SessionConfig) -> Self {
        Self {
            what: "MI 2-class calibration",
            classes: vec![MiCue::Left, MiCue::Right],
            n_blocks: cfg.mi2_calibration_blocks,
            trials_per_class: cfg.mi2_calibration_trials_per_class,
        }
    }
}

/// An MI calibration run (`plan`'s classes and blocks, `[session]` cue lengths) and its decoder
/// fitted with `[session] mi_method`, with its 4-fold cross-validated accuracy on the dashboard.
pub async fn calibrate_mi(
    live: &Live,
    stimulus: &Arc<Stimulus>,
    plan: &MiPlan,
    cfg: &SessionConfig,
    eeg: &EegConfig,
    simulated: bool,
    seed: u64,
) -> Result<MiModel, RunError> {
    let what = plan.what;
    let mut schedule =
        MiCalibration::new(plan.classes.clone(), plan.n_blocks, plan.trials_per_class);
    schedule.cue_s = cfg.calibration_cue_s;
    schedule.record_s = cfg.calibration_record_s;
    let sequence = schedule.plan(seed).map_err(|e| RunError::Refused {
        what,
        reason: e.to_string(),
    })?;
    let kind = RunKind::MiCalibration {
        classes: plan.classes.clone(),
        n_blocks: plan.n_blocks,
        trials_per_class: plan.trials_per_class,
        seed,
    };
    let trials = play(live, stimulus, what, kind, &sequence, simulated).await?;
    let method: MiMethod = cfg.mi_method.parse().map_err(CalibrationError::Mi)?;
    let model = models::fit_mi(&trials, &plan.classes, &eeg.mi_channels, method)?;
    show_calibration(
        stimulus.hub(),
        format!(
            "{what}: {}-fold cross-validated accuracy {:.0}%",
            models::CV_FOLDS,
            model.cv_accuracy * 100.0
        ),
        None,
    );
    let two_class = plan.classes.len() == 2;
    show_result(stimulus.hub(), |s| {
        let shown = if two_class {
            &mut s.mi2_cv_accuracy
        } else {
            &mut s.mi_cv_accuracy
        };
        *shown = Some(model.cv_accuracy);
    });
    stimulus.hub().log(
        LogLevel::Info,
        format!(
            "{what}: {} trials, {}-fold cross-validated accuracy {:.0}% ({method})",
            model.n_trials,
            models::CV_FOLDS,
            model.cv_accuracy * 100.0
        ),
    );
    Ok(model)
}

/// The flicker a completed run showed, from its first frame as the page showed it: the page's
/// phase starts there, so a late first frame shifts the whole flicker (CCA does not mind; TRCA's
/// templates are phase-locked). The planned onset when no page has reported the screen.
pub(crate) fn shown_flicker(
    stimulus: &Stimulus,
    run: &crate::stimulus::RunRecord,
) -> Option<ssvep::FlickerWindow> {
    let mut window = driver::flicker_window(run)?;
    let seq = run.flicker.as_ref()?.seq;
    let shown = stimulus.with_log(|l| {
        l.shown
            .iter()
            .filter(|s| s.seq == seq)
            .map(|s| s.shown_server_us)
            .min()
    });
    if let Some(t_us) = shown.filter(|&t| t > window.onset_us && t < window.end_us) {
        window.onset_us = t_us;
    }
    Some(window)
}

/// How long "Look at the ..." shows before each calibration flicker, s.
const SSVEP_CUE_S: f64 = 1.5;

/// Tries of a calibration flicker the display refuses (a refresh measured while the page
/// stalled) before the calibration gives up.
const FLICKER_TRIES: u32 = 3;

/// One calibration flicker of every target; a refused one is tried again (a second later), a
/// stopped one ends the calibration.
async fn flicker_trial(
    stimulus: &Arc<Stimulus>,
    cfg: &SessionConfig,
    indices: &[u32],
    window_s: f64,
) -> Result<ssvep::FlickerWindow, RunError> {
    let what = "SSVEP calibration";
    let mut tries = 0;
    loop {
        tries += 1;
        let started = stimulus.start_flicker(
            "calibration",
            Some(indices.to_vec()),
            cfg.freqs_hz.clone(),
            cfg.flicker_mode,
            window_s,
        );
        let why = match started {
            Ok(run_id) => {
                let record = stimulus.wait_run(run_id).await;
                if let Some(window) = record.as_ref().and_then(|r| shown_flicker(stimulus, r)) {
                    return Ok(window);
                }
                match record.map(|r| r.outcome) {
                    Some(RunOutcome::Refused { reason }) => reason,
                    outcome => {
                        return Err(RunError::Incomplete {
                            what,
                            outcome: outcome
                                .map_or("vanished from the log".into(), |o| format!("{o:?}")),
                        });
                    }
                }
            }
            Err(reason) => reason,
        };
        if tries >= FLICKER_TRIES {
            return Err(RunError::Refused { what, reason: why });
        }
        stimulus.hub().log(
            LogLevel::Warn,
            format!(
                "{what}: flicker refused ({why}); trying again (try {tries} of {FLICKER_TRIES})"
            ),
        );
        tokio::time::sleep(Duration::from_secs(1)).await;
    }
}

/// The SSVEP calibration: `[session] ssvep_calibration_trials_per_freq` blocks of one flicker
/// per frequency (the cued target rotating), each after "Look at the OBJECT", on the tabletop
/// scene's first objects at `freqs_hz` (the what-stage's order, so each frequency keeps its
/// phase); TRCA fitted on each flicker's window from one visual latency after its first frame,
/// with its 4-fold cross-validated accuracy on the dashboard. The scene current before is made
/// current again.
pub async fn calibrate_ssvep(
    live: &Live,
    stimulus: &Arc<Stimulus>,
    cfg: &SessionConfig,
    eeg: &EegConfig,
    simulated: bool,
) -> Result<SsvepModel, RunError> {
    let what = "SSVEP calibration";
    let refused = |reason: String| RunError::Refused { what, reason };
    let previous = stimulus.current_scene().map(|s| s.scene_id);
    let scene = stimulus
        .add_scene(&crate::stimulus::Tabletop)
        .map_err(|e| refused(e.to_string()))?;
    stimulus
        .set_current_scene(scene.scene_id)
        .map_err(|e| refused(e.to_string()))?;
    let result = ssvep_trials(live, stimulus, cfg, eeg, simulated, &scene).await;
    live.set_sim_intent(LiveIntent::default());
    if let Some(id) = previous {
        // The scene may have been evicted meanwhile; the session sets its own anyway.
        let _ = stimulus.set_current_scene(id);
    }
    let (trials, presented_hz) = result?;
    let model = models::fit_ssvep(&trials, &cfg.freqs_hz, &presented_hz, Some(eeg.line_hz))?;
    let method = cfg.ssvep_method;
    let accuracy = model.shown_accuracy(method);
    show_calibration(
        stimulus.hub(),
        format!(
            "{what}: {}-fold cross-validated accuracy {:.0}% ({})",
            models::CV_FOLDS,
            accuracy * 100.0,
            method.name()
        ),
        None,
    );
    show_result(stimulus.hub(), |s| s.ssvep_cv_accuracy = Some(accuracy));
    stimulus.hub().log(
        LogLevel::Info,
        format!(
            "{what}: {} trials of {:.1} s, {}-fold cross-validated accuracy: TRCA {:.0}%, \
             ensemble TRCA {:.0}% ({} is used)",
            model.n_trials,
            model.window_s,
            models::CV_FOLDS,
            model.cv_accuracy_trca * 100.0,
            model.cv_accuracy_etrca * 100.0,
            method.name()
        ),
    );
    Ok(model)
}

/// Play the SSVEP calibration's trials: each flicker's EEG with its class, and the presented
/// frequency of each class.
async fn ssvep_trials(
    live: &Live,
    stimulus: &Arc<Stimulus>,
    cfg: &SessionConfig,
    eeg: &EegConfig,
    simulated: bool,
    scene: &noir_protocol::SceneInfo,
) -> Result<(Vec<(usize, ssvep::FlickerEeg)>, Vec<f64>), RunError> {
    let what = "SSVEP calibration";
    let n = cfg.freqs_hz.len();
    if scene.objects.len() < n {
        return Err(RunError::Refused {
            what,
            reason: format!(
                "{n} frequencies but the calibration scene has {} objects",
                scene.objects.len()
            ),
        });
    }
    let window_s = cfg.ssvep_calibration_window_s.unwrap_or(cfg.ssvep_window_s);
    let n_trials = cfg.ssvep_calibration_trials_per_freq as usize * n;
    let hub = stimulus.hub();
    let indices: Vec<u32> = (0..n as u32).collect();
    let mut presented_hz = cfg.freqs_hz.clone();
    let mut trials = Vec::with_capacity(n_trials);
    for i in 0..n_trials {
        // Block b cues target (j + b) mod n j-th: every target once per block, in turn first.
        let class = (i % n + i / n) % n;
        let label = &scene.objects[class].label;
        // Cue, refresh measurement (about a second), flicker.
        let ends = hub.now_us() + ((SSVEP_CUE_S + 1.2 + window_s) * 1e6) as i64;
        show_calibration(
            hub,
            format!("{what}: trial {} of {n_trials}, look at the {label}", i + 1),
            Some(ends),
        );
        let cue = schedule::Sequence {
            steps: vec![schedule::Step {
                offset_us: 0,
                screen: Screen::Text {
                    text: format!("Look at the {label}"),
                },
            }],
            windows: Vec::new(),
            total_us: (SSVEP_CUE_S * 1e6) as i64,
        };
        let kind = RunKind::Session {
            what: "SSVEP calibration cue".into(),
        };
        let cue_run = stimulus
            .start_sequence("calibration", kind, &cue)
            .map_err(|reason| RunError::Refused { what, reason })?;
        let record = stimulus.wait_run(cue_run).await;
        if let Some(r) = record.filter(|r| !matches!(r.outcome, RunOutcome::Completed { .. })) {
            return Err(RunError::Incomplete {
                what,
                outcome: format!("{:?}", r.outcome),
            });
        }
        if simulated {
            live.set_sim_intent(participant::looking_at(indices[class]));
        }
        let window = flicker_trial(stimulus, cfg, &indices, window_s).await?;
        presented_hz.clone_from(&window.freqs_hz);
        // The simulator makes the flicker's last samples only once the page's frame log is in,
        // with the intent it has then: the participant looks until the EEG covers the flicker.
        wait_for_eeg(live.eeg(), window.end_us, Duration::from_secs(5)).await;
        live.set_sim_intent(LiveIntent::default());
        let x = ssvep::flicker_eeg(live.eeg(), &window, Channels::AnyOf(&eeg.ssvep_channels))
            .map_err(|e| CalibrationError::SsvepTrial {
                index: i,
                reason: e.to_string(),
            })?;
        trials.push((class, x));
    }
    Ok((trials, presented_hz))
}

#[cfg(test)]
mod tests;
