//! The session's record: one XDF file per `noir serve` run, and the same events on an LSL
//! marker outlet, written by one thread so no live path ever waits for a disk or a network.
//!
//! Streams of the file (all stamped on the server clock, seconds):
//! - each EEG stream, as its source delivers it (labels, nominal rate);
//! - `noir-events` (string markers): every protocol message the server sent or received except
//!   clock ping/pong and frame logs, each as compact JSON (`{"dir":"tx",...}` for a message sent,
//!   with the exact text sent in `event`; `"rx"` for one received, with `msg`; `"log"` for a
//!   dashboard log line, recorded once however many dashboards show it; `"run"` for a stimulus
//!   run's record each time it is requested, planned or ends; `"eeg"` for what the EEG stream did:
//!   gaps, jumps, drift, NaN, lost and back);
//! - `noir-frames client N` per participant page (double64, irregular): per presented frame the
//!   frame index, the refreshes missed before it and the intensity of up to [`FRAME_TARGETS`]
//!   targets (NaN-padded), stamped with its presentation time;
//! - `noir-clock` (string markers): each page's clock report, and the LSL clock's offset when
//!   the EEG comes from LSL;
//! - anything added later with [`Recorder::marker`] (decoder outputs), one string stream per
//!   name.
//!
//! When the EEG source is LSL, every stream also gets XDF ClockOffset chunks: the LSL clock
//! minus the server clock, measured every few seconds. The timestamps stay on the server clock
//! (what our own reader and `noir export bids` read); pyxdf's default clock synchronisation
//! then puts the whole file on LSL's clock, where a LabRecorder recording of the same session
//! lives.
//!
//! Records reach the thread through a bounded queue of [`QUEUE_DEPTH`]; when it is full a record
//! is dropped (never waited for), counted, and the thread warns on the dashboard. The EEG has
//! its own share of that queue ([`Admission`]): markers, events and frames (what clients can
//! cause) may hold at most [`OTHER_DEPTH`] places, so they can never push EEG out, and the
//! EEG is bounded in bytes ([`MAX_EEG_QUEUE_BYTES`]); lost EEG is an error on the dashboard. The XDF writer
//! writes a chunk per stream every second in one `write`, so a killed server leaves a file
//! readable up to its last second (see `recording::xdf`).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::{Mutex, Weak};
use std::time::{Duration, Instant};

use noir_protocol::stimulus::FrameRecord;
use noir_protocol::{ClientId, LogLevel};

use crate::acquisition::clock::ClockMap;
use crate::acquisition::lsl::MarkerOutlet;
use crate::acquisition::replay::StreamInfo;
use crate::hub::Hub;
use crate::recording::xdf::{ChannelFormat, StreamId, StreamSpec, XdfError, XdfWriter};

/// The marker stream (and LSL outlet) of every protocol event.
pub const EVENTS_STREAM: &str = "noir-events";
/// The marker stream of clock reports.
pub const CLOCK_STREAM: &str = "noir-clock";
/// Per-page frame streams are named `noir-frames client N`.
pub const FRAMES_STREAM: &str = "noir-frames";
/// Target intensities recorded per frame; more targets are cut, fewer are NaN-padded.
pub const FRAME_TARGETS: usize = 16;
/// Records waiting for the writer thread; beyond this a record is dropped and counted.
pub const QUEUE_DEPTH: usize = 16_384;
/// How often the thread wakes when idle, to report drops and measure the outlet's clock.
const TICK: Duration = Duration::from_millis(250);
/// Streams that got nothing pushed (which would flush them) are flushed this often.
const FLUSH_EVERY: Duration = Duration::from_secs(1);
/// Refused records (a bad value, never an I/O error) logged before going quiet.
const MAX_REFUSALS_LOGGED: u64 = 20;
/// The outlet's LSL clock is re-measured this often.
const OUTLET_CLOCK_EVERY: Duration = Duration::from_secs(5);

/// One thing to write down.
#[derive(Debug)]
enum Record {
    Marker {
        stream: String,
        t_us: i64,
        json: String,
    },
    Frames {
        client_id: ClientId,
        frames: Vec<FrameRecord>,
    },
    EegOpened {
        key: u64,
        info: StreamInfo,
        source_id: String,
    },
    Eeg {
        key: u64,
        frames: Vec<f32>,
        t_us: Vec<i64>,
    },
    ClockOffset {
        at_server_us: i64,
        source_minus_server_s: f64,
    },
    Finish,
}

/// Places of the queue that markers, events and frames may hold (the rest is the EEG's).
pub const OTHER_DEPTH: usize = QUEUE_DEPTH / 2;
/// Most EEG bytes queued for the writer (about 15 minutes of 64 channels at 500 Hz in f32).
pub const MAX_EEG_QUEUE_BYTES: usize = 64 << 20;

/// What is queued for the writer, by kind: the admission rule of [`Recorder`].
#[derive(Debug, Default)]
pub struct Admission {
    other: AtomicUsize,
    eeg_records: AtomicUsize,
    eeg_bytes: AtomicUsize,
}

impl Admission {
    /// Whether `record` may be queued now; if so it is counted until [`Admission::done`].
    fn admit(&self, record: &Record) -> bool {
        match record.eeg_bytes() {
            None => {
                let taken = self.other.fetch_add(1, Ordering::SeqCst);
                if taken >= OTHER_DEPTH {
                    self.other.fetch_sub(1, Ordering::SeqCst);
                    return false;
                }
                true
            }
            Some(bytes) => {
                let queued = self.eeg_bytes.fetch_add(bytes, Ordering::SeqCst);
                let records = self.eeg_records.fetch_add(1, Ordering::SeqCst);
                if queued.saturating_add(bytes) > MAX_EEG_QUEUE_BYTES
                    || records >= QUEUE_DEPTH - OTHER_DEPTH
                {
                    self.done(record);
                    return false;
                }
                true
            }
        }
    }

    /// `record` left the queue (written, or never queued after all).
    fn done(&self, record: &Record) {
        let sub = |n: &AtomicUsize, k: usize| {
            let _ = n.fetch_update(Ordering::SeqCst, Ordering::SeqCst, |v| {
                Some(v.saturating_sub(k))
            });
        };
        match record.eeg_bytes() {
            None => sub(&self.other, 1),
            Some(bytes) => {
                sub(&self.eeg_bytes, bytes);
                sub(&self.eeg_records, 1);
            }
        }
    }
}

impl Record {
    /// The bytes an EEG record holds, `None` for every other record.
    fn eeg_bytes(&self) -> Option<usize> {
        match self {
            Record::Eeg { frames, t_us, .. } => {
                Some(frames.len() * size_of::<f32>() + t_us.len() * size_of::<i64>())
            }
            Record::EegOpened { .. } | Record::ClockOffset { .. } => Some(0),
            Record::Marker { .. } | Record::Frames { .. } | Record::Finish => None,
        }
    }
}

/// Where the session goes: the XDF file, the LSL outlet, both or neither.
#[derive(Debug)]
pub struct Recorder {
    tx: Option<SyncSender<Record>>,
    path: Option<PathBuf>,
    outlet: bool,
    dropped: std::sync::Arc<AtomicU64>,
    /// EEG records dropped (an error: the recording lacks samples).
    eeg_dropped: std::sync::Arc<AtomicU64>,
    admission: std::sync::Arc<Admission>,
    thread: Mutex<Option<std::thread::JoinHandle<()>>>,
}

/// The LSL outlet with the clock that stamps it.
#[derive(Debug)]
pub struct Outlet {
    pub outlet: MarkerOutlet,
    /// LSL's `local_clock` mapped onto the server clock.
    pub clock: ClockMap,
}

impl Recorder {
    /// Records nothing (no file, no outlet); every call is a no-op.
    pub fn disabled() -> Self {
        Self {
            tx: None,
            path: None,
            outlet: false,
            dropped: std::sync::Arc::default(),
            eeg_dropped: std::sync::Arc::default(),
            admission: std::sync::Arc::default(),
            thread: Mutex::new(None),
        }
    }

    /// Start the writer thread over `xdf` (already created) and `outlet`. Warnings go to the
    /// hub's log while it lives.
    pub fn start(
        xdf: Option<XdfWriter>,
        outlet: Option<Outlet>,
        hub: Weak<Hub>,
    ) -> std::io::Result<Self> {
        if xdf.is_none() && outlet.is_none() {
            return Ok(Self::disabled());
        }
        let (tx, rx) = std::sync::mpsc::sync_channel(QUEUE_DEPTH);
        let dropped = std::sync::Arc::new(AtomicU64::new(0));
        let eeg_dropped = std::sync::Arc::new(AtomicU64::new(0));
        let admission = std::sync::Arc::new(Admission::default());
        let path = xdf.as_ref().map(|x| x.path().to_owned());
        let has_outlet = outlet.is_some();
        let mut writer = Writer {
            xdf: xdf.map(XdfFile::new),
            outlet,
            outlet_measured: Instant::now(),
            last_tick: Instant::now(),
            last_flush: Instant::now(),
            refused: 0,
            hub,
            dropped: std::sync::Arc::clone(&dropped),
            dropped_reported: 0,
            eeg_dropped: std::sync::Arc::clone(&eeg_dropped),
            eeg_dropped_reported: 0,
            admission: std::sync::Arc::clone(&admission),
            outlet_failed: false,
        };
        let thread = std::thread::Builder::new()
            .name("noir-recorder".into())
            .spawn(move || writer.run(&rx))?;
        Ok(Self {
            tx: Some(tx),
            path,
            outlet: has_outlet,
            dropped,
            eeg_dropped,
            admission,
            thread: Mutex::new(Some(thread)),
        })
    }

    /// The session's XDF file, if one is written.
    pub fn path(&self) -> Option<&Path> {
        self.path.as_deref()
    }

    /// Whether events also go out on the LSL marker outlet.
    pub fn has_outlet(&self) -> bool {
        self.outlet
    }

    /// Records dropped because the writer's queue (or their share of it) was full.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// EEG records among [`Recorder::dropped`].
    pub fn eeg_dropped(&self) -> u64 {
        self.eeg_dropped.load(Ordering::Relaxed)
    }

    fn put(&self, record: Record) {
        let Some(tx) = &self.tx else { return };
        let eeg = record.eeg_bytes().is_some();
        let lost = || {
            self.dropped.fetch_add(1, Ordering::Relaxed);
            if eeg {
                self.eeg_dropped.fetch_add(1, Ordering::Relaxed);
            }
        };
        if !self.admission.admit(&record) {
            return lost();
        }
        match tx.try_send(record) {
            Ok(()) => {}
            // Full: dropped and counted (the thread warns). Disconnected: finished, nothing to do.
            Err(TrySendError::Full(r)) => {
                self.admission.done(&r);
                lost();
            }
            Err(TrySendError::Disconnected(r)) => self.admission.done(&r),
        }
    }

    /// Add `json` (one JSON value, compact) at `t_server_us` to the string stream named
    /// `stream`, created on first use (type `Markers`). This is how decoders record their
    /// outputs: e.g. `marker("noir-ssvep", t, r#"{"target":2,"rho":0.41}"#)`. The name
    /// [`EVENTS_STREAM`] is the protocol's own stream, which also goes out on the LSL outlet.
    pub fn marker(&self, stream: &str, t_server_us: i64, json: &str) {
        self.put(Record::Marker {
            stream: stream.to_owned(),
            t_us: t_server_us,
            json: json.to_owned(),
        });
    }

    /// One protocol event on `noir-events` (and the LSL outlet).
    pub fn event(&self, t_server_us: i64, json: String) {
        self.put(Record::Marker {
            stream: EVENTS_STREAM.to_owned(),
            t_us: t_server_us,
            json,
        });
    }

    /// A participant page's frames, on its `noir-frames` stream.
    pub fn frames(&self, client_id: ClientId, frames: &[FrameRecord]) {
        if self.path.is_some() {
            self.put(Record::Frames {
                client_id,
                frames: frames.to_vec(),
            });
        }
    }

    /// A (new) EEG stream `key` opened with `info`; its samples follow with [`Recorder::eeg`].
    /// Its channels' units (`info.ch_units`) go into the stream header.
    pub fn eeg_opened(&self, key: u64, info: &StreamInfo, source_id: &str) {
        self.put(Record::EegOpened {
            key,
            info: info.clone(),
            source_id: source_id.to_owned(),
        });
    }

    /// Frames of EEG stream `key` (frame-major), stamped on the server clock.
    pub fn eeg(&self, key: u64, frames: Vec<f32>, t_us: Vec<i64>) {
        if self.path.is_some() {
            self.put(Record::Eeg { key, frames, t_us });
        }
    }

    /// The EEG source's clock (LSL) measured: written as ClockOffset chunks on every stream.
    pub fn clock_offset(&self, at_server_us: i64, source_minus_server_s: f64) {
        if self.path.is_some() {
            self.put(Record::ClockOffset {
                at_server_us,
                source_minus_server_s,
            });
        }
    }

    /// Write what is queued, the stream footers, and close the file; waits for the thread.
    pub fn finish(&self) {
        let Some(tx) = &self.tx else { return };
        // Blocking here is fine: shutdown, not a live path. Fails only if the thread is gone.
        let _ = tx.send(Record::Finish);
        let thread = self
            .thread
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .take();
        if let Some(thread) = thread {
            let _ = thread.join();
        }
    }
}

/// The file and its streams by role.
#[derive(Debug)]
struct XdfFile {
    writer: XdfWriter,
    markers: HashMap<String, StreamId>,
    frames: HashMap<ClientId, StreamId>,
    eeg: HashMap<u64, StreamId>,
    /// The newest LSL clock offset `(collection_time_s, offset_s)`, for streams added later.
    offset: Option<(f64, f64)>,
}

impl XdfFile {
    fn new(writer: XdfWriter) -> Self {
        Self {
            writer,
            markers: HashMap::new(),
            frames: HashMap::new(),
            eeg: HashMap::new(),
            offset: None,
        }
    }

    fn add(&mut self, spec: &StreamSpec) -> Result<StreamId, XdfError> {
        let id = self.writer.add_stream(spec)?;
        if let Some((t, offset)) = self.offset {
            self.writer.clock_offset(id, t, offset)?;
        }
        Ok(id)
    }

    fn marker_stream(&mut self, name: &str) -> Result<StreamId, XdfError> {
        if let Some(&id) = self.markers.get(name) {
            return Ok(id);
        }
        let mut spec = StreamSpec::strings(name, "Markers", 0.0);
        spec.source_id = name.to_owned();
        let id = self.add(&spec)?;
        self.markers.insert(name.to_owned(), id);
        Ok(id)
    }

    fn frames_stream(&mut self, client_id: ClientId) -> Result<StreamId, XdfError> {
        if let Some(&id) = self.frames.get(&client_id) {
            return Ok(id);
        }
        let mut labels = vec!["frame_index".to_owned(), "n_missed_before".to_owned()];
        labels.extend((0..FRAME_TARGETS).map(|k| format!("target_{k}")));
        let name = format!("{FRAMES_STREAM} client {client_id}");
        let id = self.add(&StreamSpec {
            source_id: name.clone(),
            name,
            stream_type: "noir-frames".into(),
            channel_format: ChannelFormat::Double64,
            channel_count: labels.len(),
            nominal_srate_hz: 0.0,
            channel_labels: labels,
            channel_units: Vec::new(),
            created_at_s: 0.0,
        })?;
        self.frames.insert(client_id, id);
        Ok(id)
    }

    fn write(&mut self, record: Record) -> Result<(), XdfError> {
        match record {
            Record::Marker { stream, t_us, json } => {
                let id = self.marker_stream(&stream)?;
                self.writer.push_strings(id, &[json], &[t_us as f64 / 1e6])
            }
            Record::Frames { client_id, frames } => {
                let id = self.frames_stream(client_id)?;
                let width = 2 + FRAME_TARGETS;
                let mut values = Vec::with_capacity(frames.len() * width);
                let mut stamps = Vec::with_capacity(frames.len());
                for f in &frames {
                    values.push(f.index as f64);
                    values.push(f64::from(f.n_missed_before));
                    for k in 0..FRAME_TARGETS {
                        values.push(f.intensities.get(k).map_or(f64::NAN, |&v| f64::from(v)));
                    }
                    stamps.push(f.t_present_server_us as f64 / 1e6);
                }
                self.writer.push_f64(id, &values, &stamps)
            }
            Record::EegOpened {
                key,
                info,
                source_id,
            } => {
                let id = self.add(&StreamSpec {
                    name: info.name.clone(),
                    stream_type: "EEG".into(),
                    channel_format: ChannelFormat::Float32,
                    channel_count: info.n_channels,
                    nominal_srate_hz: info.sfreq_hz,
                    channel_labels: info.ch_names.clone(),
                    channel_units: info.ch_units.clone(),
                    source_id,
                    created_at_s: 0.0,
                })?;
                self.eeg.insert(key, id);
                Ok(())
            }
            Record::Eeg { key, frames, t_us } => {
                // Its header record was dropped (queue full, counted): nothing to add it to.
                let Some(&id) = self.eeg.get(&key) else {
                    return Ok(());
                };
                let stamps: Vec<f64> = t_us.iter().map(|&t| t as f64 / 1e6).collect();
                self.writer.push_f32(id, &frames, &stamps)
            }
            Record::ClockOffset {
                at_server_us,
                source_minus_server_s,
            } => {
                let t = at_server_us as f64 / 1e6;
                self.offset = Some((t, source_minus_server_s));
                let ids: Vec<StreamId> = self
                    .markers
                    .values()
                    .chain(self.frames.values())
                    .chain(self.eeg.values())
                    .copied()
                    .collect();
                for id in ids {
                    self.writer.clock_offset(id, t, source_minus_server_s)?;
                }
                Ok(())
            }
            Record::Finish => Ok(()),
        }
    }
}

/// The thread's state.
struct Writer {
    xdf: Option<XdfFile>,
    outlet: Option<Outlet>,
    outlet_measured: Instant,
    outlet_failed: bool,
    last_tick: Instant,
    last_flush: Instant,
    refused: u64,
    hub: Weak<Hub>,
    dropped: std::sync::Arc<AtomicU64>,
    dropped_reported: u64,
    eeg_dropped: std::sync::Arc<AtomicU64>,
    eeg_dropped_reported: u64,
    admission: std::sync::Arc<Admission>,
}

impl Writer {
    fn log(&self, level: LogLevel, text: String) {
        match self.hub.upgrade() {
            Some(hub) => hub.log(level, text),
            None => tracing::warn!("{text}"),
        }
    }

    fn run(&mut self, rx: &Receiver<Record>) {
        loop {
            match rx.recv_timeout(TICK) {
                Ok(Record::Finish) | Err(RecvTimeoutError::Disconnected) => break,
                Ok(record) => {
                    self.admission.done(&record);
                    self.handle(record);
                }
                Err(RecvTimeoutError::Timeout) => {}
            }
            if self.last_tick.elapsed() >= TICK {
                self.last_tick = Instant::now();
                self.tick();
            }
        }
        // Whatever was queued before Finish.
        while let Ok(record) = rx.try_recv() {
            self.handle(record);
        }
        if let Some(file) = self.xdf.take() {
            let path = file.writer.path().to_owned();
            match file.writer.finish() {
                Ok(stats) => {
                    let n: u64 = stats.iter().map(|s| s.sample_count).sum();
                    tracing::info!(
                        "session recording {} closed: {} streams, {n} samples",
                        path.display(),
                        stats.len()
                    );
                }
                Err(e) => self.log(LogLevel::Error, format!("session recording: {e}")),
            }
        }
    }

    fn handle(&mut self, record: Record) {
        if let (Some(out), Record::Marker { stream, t_us, json }) = (&mut self.outlet, &record)
            && stream == EVENTS_STREAM
        {
            let t_lsl_s = out.clock.to_other_s(*t_us);
            if let Err(e) = out.outlet.push(json, t_lsl_s)
                && !self.outlet_failed
            {
                self.outlet_failed = true;
                self.log(
                    LogLevel::Warn,
                    format!("LSL marker outlet {EVENTS_STREAM}: {e} (further failures not logged)"),
                );
            }
        }
        let Some(file) = &mut self.xdf else { return };
        match file.write(record) {
            Ok(()) => {}
            // The writer refuses everything after a failed write: say so once, stop writing.
            Err(e @ (XdfError::Io { .. } | XdfError::Failed { .. })) => {
                let path = file.writer.path().display().to_string();
                self.xdf = None;
                self.log(
                    LogLevel::Error,
                    format!(
                        "session recording {path} stopped: {e}; the file holds what was written \
                         before"
                    ),
                );
            }
            // One record the writer refused (nothing of it written); the file goes on.
            Err(e) => {
                self.refused += 1;
                if self.refused <= MAX_REFUSALS_LOGGED {
                    self.log(
                        LogLevel::Warn,
                        format!("session recording: a record was refused: {e}"),
                    );
                }
            }
        }
    }

    fn tick(&mut self) {
        if let (Some(file), true) = (&mut self.xdf, self.last_flush.elapsed() >= FLUSH_EVERY) {
            // XdfWriter flushes on pushes once a second; a stream nobody pushed to since (the
            // last frames before a page closed, a lone marker) is flushed here.
            self.last_flush = Instant::now();
            if let Err(e) = file.writer.flush() {
                let path = file.writer.path().display().to_string();
                self.xdf = None;
                self.log(
                    LogLevel::Error,
                    format!("session recording {path} stopped: {e}"),
                );
            }
        }
        if let Some(out) = &mut self.outlet
            && self.outlet_measured.elapsed() >= OUTLET_CLOCK_EVERY
        {
            out.clock.measure();
            self.outlet_measured = Instant::now();
        }
        let eeg_dropped = self.eeg_dropped.load(Ordering::Relaxed);
        if eeg_dropped > self.eeg_dropped_reported {
            let n = eeg_dropped - self.eeg_dropped_reported;
            self.eeg_dropped_reported = eeg_dropped;
            self.log(
                LogLevel::Error,
                format!(
                    "session recording fell behind: {n} EEG chunks are missing from it (more than \
                     {} MiB queued)",
                    MAX_EEG_QUEUE_BYTES >> 20
                ),
            );
        }
        let dropped = self.dropped.load(Ordering::Relaxed);
        if dropped > self.dropped_reported {
            let n = dropped - self.dropped_reported;
            self.dropped_reported = dropped;
            self.log(
                LogLevel::Warn,
                format!("session recording fell behind: {n} records dropped (queue of {QUEUE_DEPTH} full)"),
            );
        }
    }
}

#[cfg(test)]
mod admission_tests {
    use super::*;

    fn marker() -> Record {
        Record::Marker {
            stream: "noir-events".into(),
            t_us: 0,
            json: "{}".into(),
        }
    }

    fn eeg(n_frames: usize) -> Record {
        Record::Eeg {
            key: 1,
            frames: vec![0.0; n_frames * 8],
            t_us: vec![0; n_frames],
        }
    }

    #[test]
    fn markers_can_never_take_the_eegs_places() {
        let a = Admission::default();
        let n_markers = (0..QUEUE_DEPTH).filter(|_| a.admit(&marker())).count();
        assert_eq!(n_markers, OTHER_DEPTH);
        // The queue's other half is still the EEG's.
        let n_eeg = (0..QUEUE_DEPTH).filter(|_| a.admit(&eeg(10))).count();
        assert_eq!(n_eeg, QUEUE_DEPTH - OTHER_DEPTH);
        // A written marker frees its place for the next.
        a.done(&marker());
        assert!(a.admit(&marker()));
        assert!(!a.admit(&marker()));
    }

    #[test]
    fn the_eeg_is_bounded_in_bytes() {
        let a = Admission::default();
        // 8 channels of f32 and one i64 stamp per frame: 40 bytes a frame; one frame short
        // of the bound.
        let big = eeg(MAX_EEG_QUEUE_BYTES / 40 - 1);
        assert!(a.admit(&big));
        assert!(a.admit(&eeg(1)));
        assert!(!a.admit(&eeg(1)), "over the byte bound");
        a.done(&big);
        assert!(a.admit(&eeg(1)));
    }
}
