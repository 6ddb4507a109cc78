//! Live EEG inside `noir serve`: the configured source (`sim`, `file:PATH`, `lsl:PROP=VALUE`)
//! runs on its own thread at 1× real time on the server clock, into one [`StreamRing`] that the
//! decoders read through [`EegStream`], and into the session recording.
//!
//! A source that fails (no LSL stream yet, a file that cannot be read, a stream that came back
//! with other channels) never stops the server: it is logged and opened again, every
//! [`RETRY_MAX`] at most. A replayed file that ends starts over. What the stream does (gaps,
//! timestamp jumps, rate drift, NaN, lost and back) becomes a warning on the dashboard (at most
//! one line per kind per second, the rest counted), an `"eeg"` event in the recording, and an
//! entry of [`EegStream::events_since`].

use std::collections::{HashMap, VecDeque};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, Weak};
use std::time::{Duration, Instant};

use noir_protocol::LogLevel;
use thiserror::Error;

use super::recorder::Recorder;
use crate::acquisition::clock::Clock;
use crate::acquisition::frames::{FrameFeed, Luminance};
use crate::acquisition::lsl::Lsl;
use crate::acquisition::lsl_source::LslSource;
use crate::acquisition::replay::{
    Chunk, Pace, Replay, Source, SourceError, SourceNote, StreamInfo,
};
use crate::acquisition::replay_participant::{ReplayParticipant, ReplaySettings};
use crate::acquisition::ring::{RingError, StreamEvent, StreamRing};
use crate::acquisition::sim::{LiveIntent, SimConfig, Simulator};
use crate::hub::Hub;

/// Seconds of EEG each stream's ring holds.
pub const RING_S: f64 = 30.0;
/// Stream events kept for [`EegStream::events_since`].
pub const EVENTS_KEPT: usize = 1_000;
/// Longest wait between attempts to open a failing source.
pub const RETRY_MAX: Duration = Duration::from_secs(10);
/// The same failure is logged again after this long (not at every retry).
const REPEAT_LOG: Duration = Duration::from_secs(60);
/// At most one dashboard line per kind of stream event in this long; the rest are counted.
const EVENT_LOG_EVERY: Duration = Duration::from_secs(1);
/// How long an LSL resolve may wait per attempt.
const LSL_RESOLVE_S: f64 = 2.0;
/// The simulator holds a chunk back at most this long past its last frame for the participant
/// page's frame log to arrive (pages send it every 250 ms); then what is missing counts as no
/// flicker.
pub const SIM_HOLD_US: i64 = 400_000;

/// Why a window cannot be had from the live stream.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum LiveError {
    #[error("EEG source {spec}: no stream is open (it is starting, or failing: see the log)")]
    NoStream { spec: String },
    #[error("EEG source {spec}: {source}")]
    Ring { spec: String, source: RingError },
}

/// Something the live stream did, placed on the server clock.
#[derive(Debug, Clone, PartialEq)]
pub enum LiveEvent {
    /// The ring noticed it (gap, timestamp jump, drift, NaN).
    Ring(StreamEvent),
    /// The source opened (again) with this stream.
    Opened {
        name: String,
    },
    /// The source's stream went away / came back (LSL).
    Lost,
    Back {
        away_s: f64,
    },
    /// The source failed and will be opened again.
    Failed {
        detail: String,
    },
}

/// One [`LiveEvent`] with its sequence number (from 1) and when it was noticed.
#[derive(Debug, Clone, PartialEq)]
pub struct TimedEvent {
    pub seq: u64,
    pub t_server_us: i64,
    pub event: LiveEvent,
}

/// A window of the live stream for a decoder.
#[derive(Debug, Clone, PartialEq)]
pub struct EegWindow {
    /// Server time of its first sample, µs.
    pub start_us: i64,
    pub sfreq_hz: f64,
    pub ch_names: Vec<String>,
    /// The unit of each channel's samples, as the source states it (`""`: none stated); a
    /// decoder with absolute thresholds must know it.
    pub ch_units: Vec<String>,
    /// Channel-major `(n_channels, n_samples)`, as the ring gives it.
    pub data: Vec<f64>,
}

impl EegWindow {
    pub fn n_channels(&self) -> usize {
        self.ch_names.len()
    }

    pub fn n_samples(&self) -> usize {
        self.data.len() / self.ch_names.len().max(1)
    }
}

#[derive(Debug)]
struct State {
    /// The open stream; its `ch_units` are the units of the ring's samples.
    info: Option<StreamInfo>,
    ring: Option<StreamRing>,
    events: VecDeque<TimedEvent>,
    last_seq: u64,
}

/// The live EEG stream of the configured source: its ring and what it did. Shared by the
/// acquisition thread (writer) and the decoders (readers); every call holds a lock briefly.
#[derive(Debug)]
pub struct EegStream {
    spec: String,
    state: Mutex<State>,
}

impl EegStream {
    pub(super) fn new(spec: &str) -> Self {
        Self {
            spec: spec.to_owned(),
            state: Mutex::new(State {
                info: None,
                ring: None,
                events: VecDeque::new(),
                last_seq: 0,
            }),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        // Plain data; a poisoned guard still holds a consistent ring (pushes are all-or-nothing
        // per frame).
        self.state
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// The configured source (`eeg.source`).
    pub fn spec(&self) -> &str {
        &self.spec
    }

    /// What the open stream carries, if one is open.
    pub fn info(&self) -> Option<StreamInfo> {
        self.lock().info.clone()
    }

    /// The newest `window_s` seconds (refused while shorter, or over a gap).
    pub fn latest(&self, window_s: f64) -> Result<EegWindow, LiveError> {
        let state = self.lock();
        let (Some(ring), Some(info)) = (&state.ring, &state.info) else {
            return Err(self.no_stream());
        };
        let (start_us, data) = ring.latest(window_s).map_err(|e| self.ring_error(e))?;
        Ok(EegWindow {
            start_us,
            sfreq_hz: info.sfreq_hz,
            ch_names: info.ch_names.clone(),
            ch_units: info.ch_units.clone(),
            data,
        })
    }

    /// `round(window_s * sfreq)` samples from the first at or after `start_us` (server clock).
    pub fn window(&self, start_us: i64, window_s: f64) -> Result<EegWindow, LiveError> {
        let state = self.lock();
        let (Some(ring), Some(info)) = (&state.ring, &state.info) else {
            return Err(self.no_stream());
        };
        let data = ring
            .window(start_us, window_s)
            .map_err(|e| self.ring_error(e))?;
        Ok(EegWindow {
            start_us,
            sfreq_hz: info.sfreq_hz,
            ch_names: info.ch_names.clone(),
            ch_units: info.ch_units.clone(),
            data,
        })
    }

    /// Server time of the oldest and newest samples held.
    pub fn span_us(&self) -> Option<(i64, i64)> {
        self.lock().ring.as_ref().and_then(StreamRing::span_us)
    }

    /// Read the ring in place.
    pub fn with_ring<R>(&self, f: impl FnOnce(&StreamRing) -> R) -> Option<R> {
        self.lock().ring.as_ref().map(f)
    }

    /// Events with a sequence number above `seq` (0: all kept), oldest first.
    pub fn events_since(&self, seq: u64) -> Vec<TimedEvent> {
        self.lock()
            .events
            .iter()
            .filter(|e| e.seq > seq)
            .cloned()
            .collect()
    }

    fn no_stream(&self) -> LiveError {
        LiveError::NoStream {
            spec: self.spec.clone(),
        }
    }

    fn ring_error(&self, source: RingError) -> LiveError {
        LiveError::Ring {
            spec: self.spec.clone(),
            source,
        }
    }

    fn note(&self, state: &mut State, t_server_us: i64, event: LiveEvent) {
        state.last_seq += 1;
        if state.events.len() == EVENTS_KEPT {
            state.events.pop_front();
        }
        state.events.push_back(TimedEvent {
            seq: state.last_seq,
            t_server_us,
            event,
        });
    }

    /// A stream of `info` that holds `frames` (frame-major) stamped `t_us`: for tests of the
    /// decoders that read the ring.
    #[cfg(test)]
    pub(crate) fn holding(info: &StreamInfo, frames: &[f32], t_us: &[i64]) -> Self {
        let stream = Self::new("test");
        stream.opened(info, 0);
        if let Some(ring) = stream.lock().ring.as_mut() {
            let _ = ring.push(frames, t_us);
        }
        stream
    }

    /// A source opened: a ring for its shape (the old one kept when the shape and the units
    /// are the same, so a reconnect is a gap in one ring rather than a new ring, and one ring
    /// never mixes units).
    fn opened(&self, info: &StreamInfo, t_server_us: i64) {
        let mut state = self.lock();
        let same = state.info.as_ref().is_some_and(|old| {
            old.n_channels == info.n_channels
                && old.sfreq_hz == info.sfreq_hz
                && old.ch_units == info.ch_units
        });
        if !same {
            state.ring = Some(StreamRing::new(info.n_channels, info.sfreq_hz, RING_S));
        }
        state.info = Some(info.clone());
        self.note(
            &mut state,
            t_server_us,
            LiveEvent::Opened {
                name: info.name.clone(),
            },
        );
    }
}

/// Everything the acquisition thread needs.
pub(super) struct Acquire {
    pub spec: String,
    pub stream: Arc<EegStream>,
    pub hub: Weak<Hub>,
    pub clock: Arc<dyn Clock>,
    pub recorder: Arc<Recorder>,
    pub feed: Arc<FrameFeed>,
    pub sim: SimConfig,
    pub replay: crate::config::ReplaySection,
    /// `[eeg]`: a lab's stream (LSL) must run at `sfreq_hz` and hold the SSVEP and MI sets.
    pub eeg: crate::config::EegConfig,
    pub intent: Arc<Mutex<LiveIntent>>,
    pub stop: Arc<AtomicBool>,
}

/// Rate-limits dashboard lines per kind of event.
#[derive(Debug, Default)]
struct EventLog {
    last: HashMap<&'static str, Instant>,
    suppressed: HashMap<&'static str, u64>,
}

impl EventLog {
    /// The line to log now for an event of `kind`, if any (with how many were held back).
    fn admit(&mut self, kind: &'static str, text: String) -> Option<String> {
        let now = Instant::now();
        if self
            .last
            .get(kind)
            .is_some_and(|t| now.duration_since(*t) < EVENT_LOG_EVERY)
        {
            *self.suppressed.entry(kind).or_default() += 1;
            return None;
        }
        self.last.insert(kind, now);
        match self.suppressed.remove(kind) {
            Some(n) if n > 0 => Some(format!(
                "{text} ({n} more {kind} events since the last line)"
            )),
            _ => Some(text),
        }
    }
}

impl Acquire {
    fn hub(&self) -> Option<Arc<Hub>> {
        self.hub.upgrade()
    }

    fn stopped(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
            || self.hub().is_none_or(|h| *h.subscribe_shutdown().borrow())
    }

    fn log(&self, level: LogLevel, text: String) {
        if let Some(hub) = self.hub() {
            hub.log(level, text);
        }
    }

    /// Sleep `d` in small steps; `false` if stopped meanwhile.
    fn sleep(&self, d: Duration) -> bool {
        let until = Instant::now() + d;
        while Instant::now() < until {
            if self.stopped() {
                return false;
            }
            std::thread::sleep((until - Instant::now()).min(Duration::from_millis(50)));
        }
        !self.stopped()
    }

    /// The thread's body: open, stream until it fails or ends, open again.
    pub fn run(self) {
        let mut retry = Duration::from_secs(1);
        let mut last_failure: Option<(String, Instant)> = None;
        let mut key = 0u64;
        let mut last_info: Option<StreamInfo> = None;
        while !self.stopped() {
            let mut source = match self.open() {
                Ok(opened) => opened,
                Err(detail) => {
                    let repeat = last_failure
                        .as_ref()
                        .is_some_and(|(d, at)| *d == detail && at.elapsed() < REPEAT_LOG);
                    if !repeat {
                        self.log(
                            LogLevel::Warn,
                            format!(
                                "EEG source {}: {detail}; trying again (every {} s at most)",
                                self.spec,
                                RETRY_MAX.as_secs()
                            ),
                        );
                        last_failure = Some((detail.clone(), Instant::now()));
                    }
                    if let Some(hub) = self.hub() {
                        let mut state = self.stream.lock();
                        self.stream
                            .note(&mut state, hub.now_us(), LiveEvent::Failed { detail });
                    }
                    if !self.sleep(retry) {
                        break;
                    }
                    retry = (retry * 2).min(RETRY_MAX);
                    continue;
                }
            };
            retry = Duration::from_secs(1);
            last_failure = None;
            let info = source.info().clone();
            self.stream.opened(&info, self.clock.now_us());
            let unstated: Vec<&str> = info
                .ch_names
                .iter()
                .zip(&info.ch_units)
                .filter(|(_, u)| u.is_empty())
                .map(|(n, _)| n.as_str())
                .collect();
            if !unstated.is_empty() {
                // Recorded as unstated; `noir export bids` then needs --assume-unit.
                self.log(
                    LogLevel::Warn,
                    format!(
                        "EEG source {}: no unit stated for channels {}; recorded without one",
                        self.spec,
                        unstated.join(", ")
                    ),
                );
            }
            // The same stream again (a replay starting over, a source reopened) continues its
            // recorded stream; another one gets its own.
            if last_info.as_ref() != Some(&info) {
                key += 1;
                self.recorder.eeg_opened(key, &info, &self.spec);
                last_info = Some(info.clone());
            }
            self.log(
                LogLevel::Info,
                format!(
                    "EEG source {}: {} ({} channels at {} Hz) streaming into the ring",
                    self.spec, info.name, info.n_channels, info.sfreq_hz
                ),
            );
            match self.stream_from(source.as_mut(), key) {
                Ok(()) => {
                    if self.stopped() {
                        break;
                    }
                    self.log(
                        LogLevel::Info,
                        format!("EEG source {}: reached its end; starting over", self.spec),
                    );
                }
                Err(detail) => {
                    self.log(
                        LogLevel::Warn,
                        format!("EEG source {}: {detail}; opening it again", self.spec),
                    );
                    if let Some(hub) = self.hub() {
                        let mut state = self.stream.lock();
                        self.stream
                            .note(&mut state, hub.now_us(), LiveEvent::Failed { detail });
                    }
                    if !self.sleep(retry) {
                        break;
                    }
                }
            }
        }
    }

    /// Open the configured source on the server clock (its info carries the channels' units).
    fn open(&self) -> Result<Box<dyn Source>, String> {
        let spec = self.spec.as_str();
        let t0_us = self.clock.now_us();
        if spec == "sim" {
            let luminance: Arc<dyn Luminance> = self.feed.clone();
            let sim = Simulator::new(self.sim.clone(), Vec::new(), None, t0_us)
                .with_luminance(luminance)
                .with_live_intent(Arc::clone(&self.intent));
            let paced = PacedSim {
                latency_us: (self.sim.latency_s * 1e6).round() as i64,
                sim,
                clock: Arc::clone(&self.clock),
                feed: Arc::clone(&self.feed),
                stop: Arc::clone(&self.stop),
            };
            return Ok(Box::new(paced));
        }
        if spec == "replay" {
            let participant = self.replay_participant(t0_us)?;
            let paced = PacedSim {
                latency_us: (self.sim.latency_s * 1e6).round() as i64,
                sim: participant,
                clock: Arc::clone(&self.clock),
                feed: Arc::clone(&self.feed),
                stop: Arc::clone(&self.stop),
            };
            return Ok(Box::new(paced));
        }
        if let Some(query) = spec.strip_prefix("lsl:") {
            let lsl = Lsl::load_default().map_err(|e| e.to_string())?;
            let source = LslSource::open_on(lsl, query, LSL_RESOLVE_S, Arc::clone(&self.clock))
                .map_err(|e| e.to_string())?;
            // A wrong amplifier rate or cap is refused here, before a sample reaches a
            // decoder (what `noir record --check` says, enforced while serving).
            crate::acquisition::check::stream_matches(source.info(), &self.eeg)
                .map_err(|e| format!("refused: {e} (set the amplifier, or [eeg] in the config)"))?;
            return Ok(Box::new(source));
        }
        if let Some(path) = spec.strip_prefix("file:") {
            return open_file(Path::new(path), t0_us);
        }
        Err("expected sim, replay, file:PATH or lsl:PROP=VALUE".into())
    }

    /// The replay participant of `[replay]`, following the live intent and the page's frames.
    fn replay_participant(&self, t0_us: i64) -> Result<ReplayParticipant, String> {
        let read = |key: &str, path: &Path| {
            crate::recording::npz::read_trials(path)
                .map_err(|e| format!("replay.{key} = {}: {e}", path.display()))
        };
        let mi = read("mi_trials", &self.replay.mi_trials)?;
        let ssvep = read("ssvep_trials", &self.replay.ssvep_trials)?;
        let settings = ReplaySettings {
            seed: self.replay.seed,
            emg_v: self.replay.emg_uv * 1e-6,
            latency_s: self.sim.latency_s,
            chunk_s: self.sim.chunk_s,
        };
        let luminance: Arc<dyn Luminance> = self.feed.clone();
        ReplayParticipant::new(mi, ssvep, &settings, Arc::clone(&self.intent), t0_us)
            .map(|p| p.with_luminance(luminance))
            .map_err(|e| e.to_string())
    }

    /// Chunks into the ring and the recording until the source ends (`Ok`) or fails.
    fn stream_from(&self, source: &mut dyn Source, key: u64) -> Result<(), String> {
        let mut events = EventLog::default();
        let name = source.info().name.clone();
        while !self.stopped() {
            let chunk = match source.next_chunk() {
                Ok(Some(chunk)) => chunk,
                Ok(None) => return Ok(()),
                Err(e) => return Err(e.to_string()),
            };
            self.take(chunk, key, &name, &mut events)?;
        }
        Ok(())
    }

    fn take(&self, chunk: Chunk, key: u64, name: &str, log: &mut EventLog) -> Result<(), String> {
        let now_us = self.clock.now_us();
        let Chunk {
            frames,
            t_us,
            markers,
            notes,
        } = chunk;
        for note in notes {
            self.on_note(&note, name, log);
        }
        for m in markers {
            let json = serde_json::json!({
                "dir": "eeg", "stream": name, "marker": m.text, "t_server_us": m.t_us,
            });
            self.recorder.event(m.t_us, json.to_string());
        }
        if t_us.is_empty() {
            return Ok(());
        }
        let ring_events = {
            let mut state = self.stream.lock();
            let pushed = match state.ring.as_mut() {
                Some(ring) => ring.push(&frames, &t_us),
                None => return Err("no ring for the open stream".into()),
            };
            let events = pushed.map_err(|e| format!("stream {name}: {e}"))?;
            for e in &events {
                self.stream
                    .note(&mut state, now_us, LiveEvent::Ring(e.clone()));
            }
            events
        };
        self.recorder.eeg(key, frames, t_us);
        self.on_ring_events(&ring_events, name, log);
        Ok(())
    }

    fn on_note(&self, note: &SourceNote, name: &str, log: &mut EventLog) {
        match *note {
            SourceNote::Lost { t_us } => {
                let mut state = self.stream.lock();
                self.stream.note(&mut state, t_us, LiveEvent::Lost);
                drop(state);
                self.recorder.event(
                    t_us,
                    serde_json::json!({"dir": "eeg", "stream": name, "event": "lost", "t_server_us": t_us})
                        .to_string(),
                );
                if let Some(line) = log.admit(
                    "lost",
                    format!("EEG stream {name} lost at t={t_us} µs; re-resolving it"),
                ) {
                    self.log(LogLevel::Warn, line);
                }
            }
            SourceNote::Back { t_us, away_s } => {
                let mut state = self.stream.lock();
                self.stream
                    .note(&mut state, t_us, LiveEvent::Back { away_s });
                drop(state);
                self.recorder.event(
                    t_us,
                    serde_json::json!({"dir": "eeg", "stream": name, "event": "back", "away_s": away_s, "t_server_us": t_us})
                        .to_string(),
                );
                self.log(
                    LogLevel::Warn,
                    format!("EEG stream {name} back after {away_s:.1} s away (a gap in the ring)"),
                );
            }
            SourceNote::Clock {
                at_server_us,
                source_minus_server_s,
                uncertainty_s,
                time_correction_s,
            } => {
                self.recorder
                    .clock_offset(at_server_us, source_minus_server_s);
                let json = serde_json::json!({
                    "source": "lsl", "stream": name, "t_server_us": at_server_us,
                    "lsl_minus_server_s": source_minus_server_s,
                    "uncertainty_s": uncertainty_s,
                    "lsl_time_correction_s": time_correction_s,
                });
                self.recorder.marker(
                    super::recorder::CLOCK_STREAM,
                    at_server_us,
                    &json.to_string(),
                );
            }
        }
    }

    fn on_ring_events(&self, events: &[StreamEvent], name: &str, log: &mut EventLog) {
        // A run of NaN frames is one event per frame: one record and one line per chunk.
        let non_finite: Vec<(i64, usize)> = events
            .iter()
            .filter_map(|e| match *e {
                StreamEvent::NonFinite { t_us, channel } => Some((t_us, channel)),
                _ => None,
            })
            .collect();
        if let Some(&(t_us, channel)) = non_finite.first() {
            let n = non_finite.len();
            self.recorder.event(
                t_us,
                serde_json::json!({"dir": "eeg", "stream": name, "event": "non_finite", "frames": n, "first_channel": channel, "t_server_us": t_us})
                    .to_string(),
            );
            if let Some(line) = log.admit(
                "non-finite",
                format!(
                    "EEG stream {name}: {n} frame(s) with NaN or infinite samples from t={t_us} µs \
                     (first on channel {channel}); marked as a gap"
                ),
            ) {
                self.log(LogLevel::Warn, line);
            }
        }
        for e in events {
            let (kind, t_us, json, text) = match *e {
                StreamEvent::NonFinite { .. } => continue,
                StreamEvent::Gap {
                    t_before_us,
                    t_after_us,
                    missing,
                } => (
                    "gap",
                    t_after_us,
                    serde_json::json!({"event": "gap", "t_before_us": t_before_us, "missing": missing}),
                    format!(
                        "EEG stream {name}: gap of about {missing} samples between t={t_before_us} \
                         and t={t_after_us} µs"
                    ),
                ),
                StreamEvent::TimestampJump {
                    t_before_us,
                    t_after_us,
                } => (
                    "jump",
                    t_after_us,
                    serde_json::json!({"event": "timestamp_jump", "t_before_us": t_before_us}),
                    format!(
                        "EEG stream {name}: timestamp jump from t={t_before_us} to t={t_after_us} \
                         µs (kept as stamped, treated as a gap)"
                    ),
                ),
                StreamEvent::RateDrift {
                    nominal_hz,
                    measured_hz,
                } => {
                    let t_us = self.stream.span_us().map_or(0, |s| s.1);
                    (
                        "drift",
                        t_us,
                        serde_json::json!({"event": "rate_drift", "nominal_hz": nominal_hz, "measured_hz": measured_hz}),
                        format!(
                            "EEG stream {name}: runs at {measured_hz:.3} Hz, not its nominal \
                             {nominal_hz} Hz"
                        ),
                    )
                }
            };
            let mut json = json;
            if let Some(obj) = json.as_object_mut() {
                obj.insert("dir".into(), "eeg".into());
                obj.insert("stream".into(), name.into());
                obj.insert("t_server_us".into(), t_us.into());
            }
            self.recorder.event(t_us, json.to_string());
            if let Some(line) = log.admit(kind, text) {
                self.log(LogLevel::Warn, line);
            }
        }
    }
}

/// A recording replayed at 1× real time from `t0_us` on the server clock.
fn open_file(path: &Path, t0_us: i64) -> Result<Box<dyn Source>, String> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or_default()
        .to_ascii_lowercase();
    let replay = match ext.as_str() {
        "edf" | "bdf" => {
            let rec = crate::recording::edf::read(path).map_err(|e| e.to_string())?;
            Replay::from_edf(&rec, 0.1, t0_us, Pace::RealTime)
        }
        "npz" => {
            let set = crate::recording::npz::read_trials(path).map_err(|e| e.to_string())?;
            Replay::from_trials(&set, 0.1, t0_us, Pace::RealTime)
        }
        _ => {
            return Err(format!(
                "cannot replay .{ext} files (EDF+ .edf, BDF+ .bdf and trial .npz can be)"
            ));
        }
    };
    replay
        .map(|r| Box::new(r) as Box<dyn Source>)
        .map_err(|e: SourceError| e.to_string())
}

/// The simulator at 1× real time: a chunk is released once its last sample is due on the server
/// clock and the participant page's frames its eye needs (one latency before) have arrived, or
/// [`SIM_HOLD_US`] later without them.
struct PacedSim<S> {
    sim: S,
    clock: Arc<dyn Clock>,
    feed: Arc<FrameFeed>,
    latency_us: i64,
    stop: Arc<AtomicBool>,
}

/// A participant source that says when its next chunk ends, so it can be paced.
trait Participant: Source {
    fn next_chunk_last_us(&self) -> Option<i64>;
}

impl Participant for Simulator {
    fn next_chunk_last_us(&self) -> Option<i64> {
        Simulator::next_chunk_last_us(self)
    }
}

impl Participant for ReplayParticipant {
    fn next_chunk_last_us(&self) -> Option<i64> {
        Some(ReplayParticipant::next_chunk_last_us(self))
    }
}

impl<S: Participant> Source for PacedSim<S> {
    fn info(&self) -> &StreamInfo {
        self.sim.info()
    }

    fn next_chunk(&mut self) -> Result<Option<Chunk>, SourceError> {
        let Some(last_us) = self.sim.next_chunk_last_us() else {
            return Ok(None);
        };
        loop {
            if self.stop.load(Ordering::Relaxed) {
                return Ok(Some(Chunk::default()));
            }
            let now_us = self.clock.now_us();
            let seen = self
                .feed
                .covered_until_us()
                .is_some_and(|t| t >= last_us - self.latency_us);
            if now_us >= last_us + SIM_HOLD_US || (now_us >= last_us && seen) {
                break;
            }
            let wait_us = if now_us < last_us {
                last_us - now_us
            } else {
                last_us + SIM_HOLD_US - now_us
            };
            std::thread::sleep(Duration::from_micros(wait_us.clamp(1, 20_000) as u64));
        }
        self.sim.next_chunk()
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn info(ch_units: &[&str]) -> StreamInfo {
        StreamInfo {
            name: "amp".into(),
            n_channels: 2,
            sfreq_hz: 100.0,
            ch_names: vec!["C3".into(), "C4".into()],
            ch_units: ch_units.iter().map(|u| u.to_string()).collect(),
        }
    }

    #[test]
    fn windows_carry_the_units_and_a_unit_change_renews_the_ring() {
        let t_us: Vec<i64> = (0..100).map(|k| k * 10_000).collect();
        let stream = EegStream::holding(&info(&["microvolts", ""]), &[1.0; 200], &t_us);
        let w = stream.latest(0.5).unwrap();
        assert_eq!(w.ch_units, ["microvolts", ""]);
        // Reopened in the same shape and units: the ring (and its samples) is kept.
        stream.opened(&info(&["microvolts", ""]), 1_000_000);
        assert!(stream.latest(0.5).is_ok());
        // Other units: a new, empty ring, so old and new samples never mix.
        stream.opened(&info(&["volts", "volts"]), 1_000_000);
        assert!(stream.latest(0.5).is_err());
        assert_eq!(stream.info().unwrap().ch_units, ["volts", "volts"]);
    }
}
