//! `noir demo`: a whole session without a human. The server runs with the simulated EEG
//! participant (`--participant sim`) or the replay participant, whose EEG is real recorded
//! trials answering the same scripted intent (`--participant replay`, `[replay]`); a
//! participant page (headless Chromium with `--headless`, or a browser the user
//! opens) shows the stimuli; the participant is calibrated (or its stored models are reused),
//! then solves the task by "brain signals" following the task's reference solution; the report
//! and the XDF recording go into the report folder.

use std::path::{Path, PathBuf};
use std::process::{Child, Command as Process, Stdio};
use std::sync::Arc;
use std::time::Duration;

use noir_protocol::{ControlCommand, LogLevel};

use super::driver::{Runner, SessionFailure, SessionLog};
use super::models::Models;
use super::participant::Script;
use super::{RunError, report};
use crate::config::{Config, LookAt};
use crate::tasks::tasks_check;

/// Who the participant is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DemoParticipant {
    /// The simulated EEG participant, following the reference solution.
    Sim,
    /// Recorded trials answering the script (`[replay]`).
    Replay,
    /// A person, on the EEG of `[eeg] source` (an LSL amplifier, say): no script; the session
    /// runs as the dashboard's Start session runs it, and the experimenter briefs the person
    /// and acknowledges the photosensitivity warning on the dashboard first.
    Person,
}

/// What `noir demo` was asked.
#[derive(Debug, Clone)]
pub struct DemoOptions {
    pub task: String,
    pub tasks_dir: PathBuf,
    pub participant: DemoParticipant,
    /// Open the participant page in headless Chromium.
    pub headless: bool,
    pub report_dir: PathBuf,
    /// Calibrate even when stored models exist.
    pub recalibrate: bool,
    /// The reject-and-retry path: the first "what" looks at this object by mistake.
    pub first_look_wrong: Option<String>,
    /// The interrupt path: clench this many seconds into executing step N (0-based).
    pub clench_during: Option<(usize, f64)>,
    /// Longest wait for a participant page.
    pub page_timeout: Duration,
}

/// How the demo ended.
#[derive(Debug)]
pub struct DemoOutcome {
    pub solved: bool,
    pub report_md: PathBuf,
    pub report_html: PathBuf,
    pub session_json: PathBuf,
    pub recording: Option<PathBuf>,
    pub failure: Option<String>,
}

/// Why the demo could not run.
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    #[error(transparent)]
    Task(#[from] tasks_check::TaskError),
    #[error(transparent)]
    Start(#[from] crate::StartError),
    #[error("the replay participant's trials ({key})")]
    ReplaySet {
        key: &'static str,
        #[source]
        source: Box<crate::recording::RecordingError>,
    },
    #[error("the replay participant ([replay])")]
    Replay(#[from] crate::acquisition::replay_participant::ReplayParticipantError),
    #[error(
        "the replay participant's SSVEP set {path} has {n} stimulus frequencies; the session flickers 2 to 4"
    )]
    ReplayFreqs { path: PathBuf, n: usize },
    #[error(
        "--participant person decides on the EEG of `eeg.source`, and it is {eeg_source:?}: set it to the amplifier (e.g. lsl:type=EEG)"
    )]
    PersonWithoutEeg { eeg_source: String },
    #[error("--participant person: {option} scripts the simulated participant; a person decides")]
    PersonScripted { option: &'static str },
    #[error("the session was refused (the log says why)")]
    Refused,
    #[error("the session ended before its loop ran: {0}")]
    EndedEarly(String),
    #[error("Chromium: {0}")]
    Browser(String),
    #[error("no participant page connected within {0:?}")]
    NoPage(Duration),
    #[error("calibration")]
    Calibration(#[from] RunError),
    #[error("the participant's models")]
    Models(#[from] super::models::CalibrationError),
    #[error("session")]
    Session(#[from] SessionFailure),
    #[error("{path}: {reason}")]
    Write { path: PathBuf, reason: String },
}

/// The headless participant page; killed with its process group when dropped.
#[derive(Debug)]
pub struct Browser {
    child: Child,
    profile: PathBuf,
}

impl Drop for Browser {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        let _ = std::fs::remove_dir_all(&self.profile);
    }
}

/// Chromium's arguments that work as root on these machines (../shared/TOOLCHAIN.md): headless,
/// no sandbox, nothing phoning home, and no throttling of a page that is not in front.
pub const CHROMIUM_ARGS: &[&str] = &[
    "--headless",
    "--no-sandbox",
    "--disable-gpu-sandbox",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--window-size=1280,720",
    "--disable-background-timer-throttling",
    "--disable-renderer-backgrounding",
    "--disable-backgrounding-occluded-windows",
];

/// Chromium as ../shared/TOOLCHAIN.md says works on these machines (software WebGL2).
pub fn open_headless(url: &str) -> Result<Browser, DemoError> {
    let chromium = ["/usr/bin/chromium", "chromium", "chromium-browser"]
        .into_iter()
        .find(|p| {
            Process::new(p)
                .arg("--version")
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .status()
                .is_ok_and(|s| s.success())
        })
        .ok_or_else(|| {
            DemoError::Browser("not found: run scripts/setup (installs Debian's chromium)".into())
        })?;
    // One profile per browser: Chromium hands a URL for a profile in use to the browser
    // already running it, and two demos may run in one process (the e2e tests do).
    static OPENED: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = OPENED.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let profile =
        std::env::temp_dir().join(format!("noir-demo-chromium-{}-{n}", std::process::id()));
    let child = Process::new(chromium)
        .args(CHROMIUM_ARGS)
        .args(["--enable-unsafe-swiftshader", "--remote-debugging-port=0"])
        .arg(format!("--user-data-dir={}", profile.display()))
        .arg(url)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .map_err(|e| DemoError::Browser(format!("cannot start {chromium}: {e}")))?;
    Ok(Browser { child, profile })
}

fn write(path: &Path, text: &str) -> Result<(), DemoError> {
    std::fs::write(path, text).map_err(|e| DemoError::Write {
        path: path.to_owned(),
        reason: e.to_string(),
    })
}

/// Write `report.md`, `report.html` and `session.json` into `dir`.
pub fn write_report(
    dir: &Path,
    log: &SessionLog,
) -> Result<(PathBuf, PathBuf, PathBuf), DemoError> {
    std::fs::create_dir_all(dir).map_err(|e| DemoError::Write {
        path: dir.to_owned(),
        reason: e.to_string(),
    })?;
    let m = report::metrics(log);
    let md = dir.join("report.md");
    let html = dir.join("report.html");
    let json = dir.join("session.json");
    write(&md, &report::markdown(log, &m))?;
    write(&html, &report::html(log, &m))?;
    let data = serde_json::json!({ "metrics": m, "log": log });
    write(
        &json,
        &serde_json::to_string_pretty(&data).unwrap_or_default(),
    )?;
    Ok((md, html, json))
}

/// The participants whose models the demo stores and reuses.
pub const SIM_PARTICIPANT: &str = "sim";
pub const REPLAY_PARTICIPANT: &str = "replay";

impl DemoParticipant {
    /// Whose models these are.
    pub fn name(self) -> &'static str {
        match self {
            Self::Sim => SIM_PARTICIPANT,
            Self::Replay => REPLAY_PARTICIPANT,
            Self::Person => "person",
        }
    }
}

/// The session settings the replay participant's SSVEP set asks for: its frequencies (so each
/// flicker has recorded responses), its channels for CCA and its mains frequency for the notch;
/// a sampled sine flicker, since 13, 17 or 21 Hz are no whole number of frames at 60 Hz.
fn use_replay_sets(config: &mut Config) -> Result<(), DemoError> {
    let read = |key: &'static str, path: &Path| {
        crate::recording::npz::read_trials(path).map_err(|e| DemoError::ReplaySet {
            key,
            source: Box::new(e),
        })
    };
    let mi = read("replay.mi_trials", &config.replay.mi_trials)?;
    let set = read("replay.ssvep_trials", &config.replay.ssvep_trials)?;
    if !(2..=4).contains(&set.freqs_hz.len()) {
        return Err(DemoError::ReplayFreqs {
            path: config.replay.ssvep_trials.clone(),
            n: set.freqs_hz.len(),
        });
    }
    // The checks the live source makes (a rest class, the SSVEP sites in the MI montage), now,
    // rather than as a source the acquisition thread keeps reopening.
    crate::acquisition::replay_participant::ReplayParticipant::check(&mi, &set)?;
    config.eeg.source = "replay".into();
    config.session.freqs_hz = set.freqs_hz.clone();
    config.session.flicker_mode = noir_protocol::stimulus::FlickerMode::Sine;
    config.eeg.ssvep_channels = set.ch_names.clone();
    if let Some(line_hz) = set.line_freq_hz() {
        config.eeg.line_hz = line_hz;
    }
    Ok(())
}

/// Run the demo; `on_ready` gets the participant and experimenter URLs once the server is up.
pub async fn run_demo(
    mut config: Config,
    opts: &DemoOptions,
    on_ready: impl FnOnce(&str, &str),
) -> Result<DemoOutcome, DemoError> {
    let task = tasks_check::load_task(&opts.tasks_dir, &opts.task)?;
    // The lab's robot first: a wrong `[robot.ros]` is found before anything starts.
    if opts.participant == DemoParticipant::Person {
        return run_person(config, opts, on_ready).await;
    }
    let robot = super::driver::connect_robot(&task, &config.robot).await?;
    config.eeg.source = "sim".into();
    if opts.participant == DemoParticipant::Replay {
        use_replay_sets(&mut config)?;
    }
    config.sim.look_at = LookAt::Nothing;
    config.stimulus.startup_scene = "none".into();
    config.recording.dir = opts.report_dir.clone();
    // Unattended: nobody may be watching.
    config.session.pause_without_experimenter = false;
    let handle = crate::start(&config).await?;
    on_ready(&handle.participant_url(), &handle.experimenter_url());
    let browser = if opts.headless {
        Some(open_headless(&handle.participant_url())?)
    } else {
        None
    };
    let result = session(&config, opts, task, robot, &handle).await;
    let outcome = finish(handle, opts, result).await;
    drop(browser);
    outcome
}

/// Closes the server (the recording's footers are written before the report says where it is)
/// and writes the report of the session's `result`.
async fn finish(
    handle: crate::ServerHandle,
    opts: &DemoOptions,
    result: Result<(SessionLog, Option<String>), DemoError>,
) -> Result<DemoOutcome, DemoError> {
    let recording = handle.live().recorder().path().map(Path::to_owned);
    let _ = handle.shutdown().await;
    let (log, failure) = result?;
    let (report_md, report_html, session_json) = write_report(&opts.report_dir, &log)?;
    Ok(DemoOutcome {
        solved: log.solved,
        report_md,
        report_html,
        session_json,
        recording,
        failure,
    })
}

/// A person's session: the configured EEG and robot, the dashboard's session path (its review
/// of a fresh calibration, pause, overrides, stop), the report written where `--report` says.
async fn run_person(
    mut config: Config,
    opts: &DemoOptions,
    on_ready: impl FnOnce(&str, &str),
) -> Result<DemoOutcome, DemoError> {
    let source = config.eeg.source.clone();
    if source == "sim" || source == "replay" {
        return Err(DemoError::PersonWithoutEeg { eeg_source: source });
    }
    if opts.first_look_wrong.is_some() {
        return Err(DemoError::PersonScripted {
            option: "--look-wrong-first",
        });
    }
    if opts.clench_during.is_some() {
        return Err(DemoError::PersonScripted {
            option: "--clench-during",
        });
    }
    config.session.tasks_dir.clone_from(&opts.tasks_dir);
    config.recording.dir = opts.report_dir.clone();
    config.stimulus.startup_scene = "none".into();
    let handle = crate::start(&config).await?;
    on_ready(&handle.participant_url(), &handle.experimenter_url());
    let hub = Arc::clone(handle.hub());
    hub.log(
        LogLevel::Info,
        format!(
            "demo: a person on {source}: brief them on flicker and photosensitivity, then acknowledge it on the dashboard; task {} starts then",
            opts.task
        ),
    );
    let result = async {
        while !handle.stimulus().photosensitivity_acknowledged() {
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        if !handle.sessions().start_session("demo", &opts.task) {
            return Err(DemoError::Refused);
        }
        let finished = handle.sessions().wait_finished().await;
        match finished {
            Some(super::manager::Finished {
                log: Some(log),
                why,
            }) => {
                let failure = (!log.solved).then_some(why);
                Ok((log, failure))
            }
            Some(super::manager::Finished { why, log: None }) => Err(DemoError::EndedEarly(why)),
            None => Err(DemoError::EndedEarly("no session ran".into())),
        }
    }
    .await;
    finish(handle, opts, result).await
}

/// Shuts the server down on SIGINT or SIGTERM; the task ends with the returned guard.
fn stop_on_signals(hub: Arc<crate::hub::Hub>) -> Option<AbortOnDrop> {
    use tokio::signal::unix::{SignalKind, signal};
    let (mut interrupt, mut terminate) = match (
        signal(SignalKind::interrupt()),
        signal(SignalKind::terminate()),
    ) {
        (Ok(i), Ok(t)) => (i, t),
        (Err(e), _) | (_, Err(e)) => {
            hub.log(
                LogLevel::Warn,
                format!("demo: cannot listen for SIGINT / SIGTERM: {e}"),
            );
            return None;
        }
    };
    Some(AbortOnDrop(tokio::spawn(async move {
        tokio::select! {
            _ = interrupt.recv() => {}
            _ = terminate.recv() => {}
        }
        hub.log(
            LogLevel::Warn,
            "demo: a stop signal: the session stops".into(),
        );
        hub.begin_shutdown();
    })))
}

/// A task aborted when this is dropped.
#[derive(Debug)]
struct AbortOnDrop(tokio::task::JoinHandle<()>);

impl Drop for AbortOnDrop {
    fn drop(&mut self) {
        self.0.abort();
    }
}

async fn session(
    config: &Config,
    opts: &DemoOptions,
    task: tasks_check::Task,
    robot: Option<noir_ros::RosBackend>,
    handle: &crate::ServerHandle,
) -> Result<(SessionLog, Option<String>), DemoError> {
    let hub = Arc::clone(handle.hub());
    let stimulus = Arc::clone(handle.stimulus());
    let live = Arc::clone(handle.live());
    // SIGINT / SIGTERM stop the loop (a running skill is halted first) and the report is
    // still written.
    let _signals = stop_on_signals(Arc::clone(&hub));
    let deadline = tokio::time::Instant::now() + opts.page_timeout;
    while hub.presenter().is_none() {
        if tokio::time::Instant::now() > deadline {
            return Err(DemoError::NoPage(opts.page_timeout));
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    // Let the page load its style and measure its refresh before anything is shown.
    tokio::time::sleep(Duration::from_secs(2)).await;
    hub.log(
        LogLevel::Info,
        format!(
            "demo: the {} participant needs no photosensitivity briefing",
            opts.participant.name()
        ),
    );
    stimulus.control("demo", ControlCommand::AcknowledgePhotosensitivity);
    super::announce(&hub, &task.name);
    let models_dir = &config.session.models_dir;
    let mut models = if opts.recalibrate {
        Models::default()
    } else {
        Models::load(models_dir, opts.participant.name())?
    };
    super::calibrate_missing(&mut models, &live, &stimulus, config, true).await?;
    models.save(models_dir, opts.participant.name())?;
    let mut script = Script::new(task.solution.clone());
    script.poses = task.poses.clone();
    script.first_look_wrong = opts.first_look_wrong.clone();
    script.clench_during = opts.clench_during;
    let journal = super::journal::path_for(&opts.report_dir, &task.name);
    // The dashboard's controls reach this loop as they reach one it started.
    let inputs = handle.sessions().attach("demo").ok_or(DemoError::Refused)?;
    let runner = Runner::new(
        hub,
        stimulus,
        live,
        config.session.clone(),
        config.eeg.clone(),
        task,
        models,
        Some(script),
    )?
    .with_robot(robot)?
    .with_journal(journal)?
    .with_habits(super::open_habits(config, opts.participant.name()))?
    .with_inputs(inputs);
    let (log, result) = runner.run().await;
    Ok((log, result.err().map(|e| e.to_string())))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fixture(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures")
            .join(name)
    }

    /// The whole error chain, as `noir` prints it.
    fn chain(e: &dyn std::error::Error) -> String {
        let mut text = e.to_string();
        let mut cause = e.source();
        while let Some(c) = cause {
            text = format!("{text}: {c}");
            cause = c.source();
        }
        text
    }

    #[test]
    fn replay_sets_that_cannot_answer_are_refused_before_the_server_starts() {
        let mut config = Config::embedded().unwrap();
        config.replay.mi_trials = "no/such/mi.npz".into();
        config.replay.ssvep_trials = fixture("kalunga_s01_k1_12trials.npz");
        let e = use_replay_sets(&mut config).unwrap_err();
        let text = chain(&e);
        assert!(
            text.contains("(replay.mi_trials)") && text.contains("no/such/mi.npz"),
            "{text}"
        );
        // Left and right fists only: nothing answers a participant imagining nothing.
        config.replay.mi_trials = fixture("physionet_S001_lr_16trials.npz");
        let e = use_replay_sets(&mut config).unwrap_err();
        let text = chain(&e);
        assert!(
            text.contains("physionet_S001_lr_16trials.npz: no `rest` class"),
            "{text}"
        );
        assert_eq!(config.eeg.source, "sim", "nothing changed");

        let npz = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/eeg/npz");
        let mi = npz.join("physionet_S001_4class.npz");
        if !mi.is_file() {
            noir_testkit::skip(
                "the accepted replay sets",
                &format!("{} is missing", mi.display()),
            );
            return;
        }
        config.replay.mi_trials = mi;
        use_replay_sets(&mut config).unwrap();
        assert_eq!(config.eeg.source, "replay");
        assert_eq!(
            config.session.freqs_hz,
            [13.0, 17.0, 21.0],
            "the set's rates"
        );
        assert_eq!(config.eeg.ssvep_channels.len(), 8);
        assert_eq!(config.eeg.line_hz, 50.0);
    }
}
