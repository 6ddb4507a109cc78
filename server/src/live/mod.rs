//! The live session inside `noir serve`: EEG acquisition into a ring per stream
//! ([`eeg::EegStream`], for the decoders), the simulated participant's eye on the participant
//! page's real frames ([`FrameFeed`]), and the session's record ([`Recorder`]: one XDF file and
//! the LSL marker outlet).
//!
//! The protocol is observed through the hub's [`Observer`] hook: the connections and the
//! stimulus controller report what they send and receive, and this module decides what is
//! recorded and what the simulated eye sees. Nothing here can stop the server once it runs: a
//! failing source is retried, a failing disk is reported and the serving goes on.

pub mod eeg;
pub mod preview;
pub mod recorder;
pub mod ssvep;

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::SystemTime;

use noir_protocol::stimulus::{FrameRecord, Screen};
use noir_protocol::{ClientId, ClientMessage, LogLevel, Role, SceneInfo, ServerMessage};
use thiserror::Error;

/// The decoders' crate, re-exported so tests and tools decode the live stream exactly as the
/// server's decoders will.
pub use noir_decode;

pub use self::eeg::{EegStream, EegWindow, LiveError, LiveEvent, TimedEvent};
pub use self::recorder::Recorder;
use crate::acquisition::clock::{Clock, ClockMap};
use crate::acquisition::frames::{FrameFeed, TargetRef};
use crate::acquisition::lsl::{Lsl, MarkerOutlet};
use crate::acquisition::sim::{Imagery, Intent, LiveIntent, SimConfig};
use crate::config::{Config, Imagine, LookAt};
use crate::hub::{Hub, LogLine, Observer};
use crate::recording::xdf::{XdfError, XdfWriter, utc_basic};

/// The simulated participant's signal model as `[sim]` and `[eeg]` set it (the live source's,
/// and what `session::offline` calibrates on).
pub fn sim_config(config: &Config) -> SimConfig {
    SimConfig {
        seed: config.sim.seed,
        ssvep_uv: config.sim.ssvep_uv,
        line_hz: config.eeg.line_hz,
        ..SimConfig::default()
    }
}

/// Why the live session could not start (the server then does not start either).
#[derive(Debug, Error)]
pub enum SessionError {
    #[error("config key `recording.dir`: cannot create {}: {source}", path.display())]
    RecordingDir {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("config key `recording.dir`: {0}")]
    RecordingFile(#[from] XdfError),
    #[error("config key `sim.look_at`: {problem}")]
    LookAt { problem: String },
    #[error("cannot start the {what} thread: {source}")]
    Thread {
        what: &'static str,
        source: std::io::Error,
    },
}

/// The running session: acquisition, the simulated eye, the recording.
#[derive(Debug)]
pub struct Live {
    eeg: Arc<EegStream>,
    recorder: Arc<Recorder>,
    feed: Arc<FrameFeed>,
    /// What the simulated participant does (when `eeg.source = "sim"`).
    intent: Option<Arc<Mutex<LiveIntent>>>,
    stop: Arc<AtomicBool>,
    acquisition: Mutex<Option<std::thread::JoinHandle<()>>>,
}

/// The intent `[sim]` describes, with `look_at = "object:ID"` resolved in `scene`.
pub fn configured_intent(
    config: &Config,
    scene: Option<&SceneInfo>,
) -> Result<LiveIntent, SessionError> {
    let look_at_target = match &config.sim.look_at {
        LookAt::Nothing => None,
        LookAt::Target(k) => Some(TargetRef::Index(*k)),
        LookAt::Object(id) => {
            let Some(scene) = scene else {
                return Err(SessionError::LookAt {
                    problem: format!("object {id:?}: no scene is current at startup"),
                });
            };
            let Some(i) = scene.objects.iter().position(|o| o.object_id == *id) else {
                let ids: Vec<&str> = scene.objects.iter().map(|o| o.object_id.as_str()).collect();
                return Err(SessionError::LookAt {
                    problem: format!(
                        "object {id:?} is not in the startup scene (its objects: {})",
                        ids.join(", ")
                    ),
                });
            };
            Some(TargetRef::Object(u32::try_from(i).unwrap_or(u32::MAX)))
        }
    };
    Ok(LiveIntent {
        intent: Intent {
            look_at_hz: None,
            imagine: match config.sim.imagine {
                Imagine::None => None,
                Imagine::LeftHand => Some(Imagery::LeftHand),
                Imagine::RightHand => Some(Imagery::RightHand),
                Imagine::Feet => Some(Imagery::Feet),
            },
            clench: config.sim.clench,
        },
        look_at_target,
    })
}

/// The session file's name: `noir-YYYYMMDDTHHMMSSZ-RUNID.xdf`.
pub fn recording_name(started: SystemTime, run_id: &str) -> String {
    format!("noir-{}-{run_id}.xdf", utc_basic(started))
}

impl Live {
    /// Start acquisition, the recording (file and LSL outlet, as configured) and the observer
    /// on `hub`. `scene` is the scene current at startup (for `sim.look_at = "object:ID"`).
    pub fn start(
        config: &Config,
        hub: &Arc<Hub>,
        scene: Option<&SceneInfo>,
    ) -> Result<Arc<Self>, SessionError> {
        let intent = configured_intent(config, scene)?;
        let xdf = if config.recording.dir.as_os_str().is_empty() {
            None
        } else {
            let dir = &config.recording.dir;
            std::fs::create_dir_all(dir).map_err(|source| SessionError::RecordingDir {
                path: std::path::absolute(dir).unwrap_or_else(|_| dir.clone()),
                source,
            })?;
            let path = dir.join(recording_name(SystemTime::now(), hub.run_id()));
            Some(XdfWriter::create(&path)?)
        };
        let outlet = if config.lsl.marker_outlet {
            open_outlet(hub)
        } else {
            None
        };
        let recorder = Arc::new(Recorder::start(xdf, outlet, Arc::downgrade(hub)).map_err(
            |source| SessionError::Thread {
                what: "recorder",
                source,
            },
        )?);
        let feed = Arc::new(FrameFeed::new());
        let spec = config.eeg.source.clone();
        let eeg = Arc::new(EegStream::new(&spec));
        // Both simulated participants follow a live intent.
        let is_sim = spec == "sim" || spec == "replay";
        let intent = Arc::new(Mutex::new(intent));
        let stop = Arc::new(AtomicBool::new(false));
        let sim = sim_config(config);
        let clock: Arc<dyn Clock> = Arc::new(hub.clock());
        let acquire = eeg::Acquire {
            spec,
            stream: Arc::clone(&eeg),
            hub: Arc::downgrade(hub),
            clock,
            recorder: Arc::clone(&recorder),
            feed: Arc::clone(&feed),
            sim,
            replay: config.replay.clone(),
            eeg: config.eeg.clone(),
            intent: Arc::clone(&intent),
            stop: Arc::clone(&stop),
        };
        let thread = std::thread::Builder::new()
            .name("noir-eeg".into())
            .spawn(move || acquire.run())
            .map_err(|source| SessionError::Thread {
                what: "EEG acquisition",
                source,
            })?;
        let observer = SessionObserver {
            recorder: Arc::clone(&recorder),
            feed: Arc::clone(&feed),
            eeg: Arc::clone(&eeg),
            hub: Arc::downgrade(hub),
            ssvep_channels: config.eeg.ssvep_channels.clone(),
            line_hz: config.eeg.line_hz,
        };
        if !hub.set_observer(Arc::new(observer)) {
            tracing::warn!("the hub already had an observer; this session records nothing");
        }
        Ok(Arc::new(Self {
            eeg,
            recorder,
            feed,
            intent: is_sim.then_some(intent),
            stop,
            acquisition: Mutex::new(Some(thread)),
        }))
    }

    /// The live EEG stream of `eeg.source`.
    pub fn eeg(&self) -> &Arc<EegStream> {
        &self.eeg
    }

    /// The session's record: its file, and [`Recorder::marker`] for decoder outputs.
    pub fn recorder(&self) -> &Arc<Recorder> {
        &self.recorder
    }

    /// The participant page's presented frames, as the simulated eye sees them.
    pub fn frame_feed(&self) -> &Arc<FrameFeed> {
        &self.feed
    }

    /// What the simulated participant does now; `None` when the source is not the simulator.
    pub fn sim_intent(&self) -> Option<LiveIntent> {
        self.intent
            .as_ref()
            .map(|i| *i.lock().unwrap_or_else(std::sync::PoisonError::into_inner))
    }

    /// Change what the simulated participant does (from its next chunk, ~40 ms); `false` when
    /// the source is not the simulator.
    pub fn set_sim_intent(&self, intent: LiveIntent) -> bool {
        let Some(shared) = &self.intent else {
            return false;
        };
        *shared
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner) = intent;
        true
    }

    /// Stop acquisition and close the recording (footers written). Blocks up to a few seconds
    /// (an LSL resolve in progress); call it off the async threads.
    pub fn shutdown(&self) {
        self.stop.store(true, Ordering::Relaxed);
        let thread = self
            .acquisition
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .take();
        if let Some(thread) = thread {
            let _ = thread.join();
        }
        self.recorder.finish();
    }
}

/// The LSL marker outlet `noir-events`, or `None` (said once) without liblsl.
fn open_outlet(hub: &Arc<Hub>) -> Option<recorder::Outlet> {
    let lsl = match Lsl::load_default() {
        Ok(lsl) => lsl,
        Err(e) => {
            hub.log(
                LogLevel::Warn,
                format!(
                    "no LSL marker outlet: {e} (lsl.marker_outlet = false turns this off); serving \
                     without it"
                ),
            );
            return None;
        }
    };
    let source_id = format!("{}-{}", recorder::EVENTS_STREAM, hub.run_id());
    match MarkerOutlet::new(&lsl, recorder::EVENTS_STREAM, &source_id) {
        Ok(outlet) => {
            hub.log(
                LogLevel::Info,
                format!(
                    "LSL marker outlet {} (source_id {source_id}) publishes every protocol event",
                    recorder::EVENTS_STREAM
                ),
            );
            let server: Arc<dyn Clock> = Arc::new(hub.clock());
            let clock = ClockMap::new(Box::new(move || lsl.local_clock()), server);
            Some(recorder::Outlet { outlet, clock })
        }
        Err(e) => {
            hub.log(
                LogLevel::Warn,
                format!("no LSL marker outlet: {e}; serving without it"),
            );
            None
        }
    }
}

/// Turns observed protocol traffic into recorded events and the simulated eye's frames.
#[derive(Debug)]
struct SessionObserver {
    recorder: Arc<Recorder>,
    feed: Arc<FrameFeed>,
    /// For decoding each completed flicker ([`ssvep`]).
    eeg: Arc<EegStream>,
    hub: std::sync::Weak<Hub>,
    ssvep_channels: Vec<String>,
    line_hz: f64,
}

fn role_name(role: Role) -> &'static str {
    match role {
        Role::Participant => "participant",
        Role::Experimenter => "experimenter",
    }
}

impl Observer for SessionObserver {
    fn received(&self, client: Option<(ClientId, Role)>, t_server_us: i64, msg: &ClientMessage) {
        let (client_id, role) = match client {
            Some((id, role)) => (serde_json::Value::from(id), role_name(role).into()),
            None => (serde_json::Value::Null, serde_json::Value::Null),
        };
        let msg_json = match msg {
            // Clock exchanges are their own record (noir-clock); frames come from the stimulus.
            ClientMessage::ClockPing { .. } | ClientMessage::FrameLog { .. } => return,
            ClientMessage::Hello {
                role,
                token,
                client_name,
            } => {
                // Never write the experimenter token into a file.
                let hidden = ClientMessage::Hello {
                    role: *role,
                    token: token.as_ref().map(|_| "(hidden)".to_owned()),
                    client_name: client_name.clone(),
                };
                serde_json::to_value(&hidden)
            }
            ClientMessage::ClockReport { estimate } => {
                let report = serde_json::json!({
                    "client_id": client_id, "t_server_us": t_server_us,
                    "offset_us": estimate.offset_us, "rtt_us": estimate.rtt_us,
                    "uncertainty_us": estimate.uncertainty_us, "n_samples": estimate.n_samples,
                });
                self.recorder
                    .marker(recorder::CLOCK_STREAM, t_server_us, &report.to_string());
                serde_json::to_value(msg)
            }
            other => serde_json::to_value(other),
        };
        let Ok(msg_json) = msg_json else { return };
        let event = serde_json::json!({
            "dir": "rx", "client_id": client_id, "role": role, "t_server_us": t_server_us,
            "msg": msg_json,
        });
        self.recorder.event(t_server_us, event.to_string());
    }

    fn sent(
        &self,
        client: Option<(ClientId, Role)>,
        t_server_us: i64,
        msg: &ServerMessage,
        event_json: &str,
    ) {
        match msg {
            // Log lines are recorded once, when logged, not once per dashboard; the EEG
            // preview and the screen mirror are copies of what the recording has already;
            // the session's records are in noir-session.
            ServerMessage::ClockPong { .. }
            | ServerMessage::Log { .. }
            | ServerMessage::EegPreview { .. }
            | ServerMessage::ScreenMirror { .. }
            | ServerMessage::SessionStatus { .. } => return,
            ServerMessage::ShowScreen {
                seq,
                screen: Screen::Flicker { targets, .. },
                ..
            } => self.feed.flicker_screen(*seq, targets),
            _ => {}
        }
        let (client_id, role) = match client {
            Some((id, role)) => (id.to_string(), format!("\"{}\"", role_name(role))),
            None => ("null".to_owned(), "null".to_owned()),
        };
        // The text exactly as sent, embedded rather than re-encoded.
        self.recorder.event(
            t_server_us,
            format!("{{\"dir\":\"tx\",\"client_id\":{client_id},\"role\":{role},\"event\":{event_json}}}"),
        );
    }

    fn logged(&self, line: &LogLine) {
        let event = serde_json::json!({
            "dir": "log", "level": line.level, "t_server_us": line.t_logged_us, "text": line.text,
        });
        self.recorder.event(line.t_logged_us, event.to_string());
    }

    fn frames(
        &self,
        client_id: ClientId,
        screen_seq: u32,
        frames: &[FrameRecord],
        t_server_us: i64,
    ) {
        self.feed.push(client_id, screen_seq, frames, t_server_us);
        self.recorder.frames(client_id, frames);
    }

    fn run(&self, t_server_us: i64, run_json: &str) {
        self.recorder.event(
            t_server_us,
            format!("{{\"dir\":\"run\",\"t_server_us\":{t_server_us},\"run\":{run_json}}}"),
        );
        let run = serde_json::from_str::<serde_json::Value>(run_json).ok();
        if let Some(flicker) = run.as_ref().and_then(ssvep::completed_flicker) {
            ssvep::decode_in_background(
                Arc::clone(&self.eeg),
                Arc::clone(&self.recorder),
                self.hub.clone(),
                flicker,
                self.ssvep_channels.clone(),
                self.line_hz,
            );
        }
    }
}
