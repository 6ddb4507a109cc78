//! XDF 1.0 writer (and a reader for our own files and other writers' numeric and string
//! streams, integers included): one file per session, every stream of it (EEG with each
//! channel's unit, protocol markers, the participant page's frame log, decoder outputs) with its
//! clock offsets. Header XML is read with [`super::xml`], by path.
//!
//! Hand-written on purpose: the only Rust XDF crate on crates.io (`xdf` 0.1) reads and does not
//! write, and the format is small. After the magic `XDF:` the file is a sequence of chunks, each
//! `[varlen length][u16 tag][content]`, where the length counts the tag and the content and a
//! varlen integer is one byte giving its width (1, 4 or 8) followed by that many little-endian
//! bytes. Tags: 1 FileHeader (XML), 2 StreamHeader (u32 stream id + XML), 3 Samples (u32 id,
//! varlen sample count, then per sample a timestamp byte, 0 or 8, the optional f64 timestamp
//! and the values: little-endian numbers, or per channel a varlen length and UTF-8 bytes),
//! 4 ClockOffset (u32 id, f64 collection time, f64 offset), 5 Boundary (a fixed 16-byte UUID
//! readers scan for after corruption), 6 StreamFooter (u32 id + XML). The layout here follows
//! what pyxdf 1.17 parses (`pyxdf/pyxdf.py`), and `server/tests/xdf.rs` loads our files with it.
//!
//! **Durability.** Samples are buffered per stream and written as one Samples chunk per stream
//! every [`WriterOptions::chunk_interval`] (checked on every push and on [`XdfWriter::flush`]),
//! or sooner when a stream's buffer passes [`WriterOptions::max_chunk_bytes`]. Everything due
//! is written with a single `write` call, so a process killed with SIGKILL leaves every chunk
//! of earlier writes complete. Linux can cut a `write` short only at a page boundary, so at most
//! the last chunk is torn: pyxdf skips a torn Samples chunk (the usual case, they are most of
//! the bytes) but raises on a torn StreamHeader or ClockOffset; [`read_xdf`] stops cleanly at
//! any torn chunk and says where ([`XdfFile::truncated_at`]). A
//! Boundary chunk follows every [`WriterOptions::boundary_interval`], and `fdatasync` runs every
//! [`WriterOptions::sync_interval`] (that part is for power loss; a kill loses nothing the OS
//! already has). Stream headers are written at once by [`XdfWriter::add_stream`]. A clean
//! [`XdfWriter::finish`] adds a StreamFooter per stream (first and last timestamp,
//! sample_count, measured_srate, clock_offsets, as LabRecorder writes them).
//!
//! **Timestamps** are seconds on the stream's own clock (for our own streams, the server clock).
//! Each is written explicitly except where it is exactly the previous one plus `1 / srate`
//! (what readers deduce for an omitted one); the first sample of every chunk always carries its
//! own, so a skipped chunk never shifts the next. A non-finite timestamp is refused (the whole
//! push is, nothing of it is written). A timestamp earlier than the stream's previous one is
//! *written as given and counted* ([`StreamStats::timestamps_backwards`], also in the footer as
//! `timestamps_backwards`): a recorder must not drop or reorder data, and replay decides what a
//! jump means. NaN and infinite *samples* are data and are written bit for bit.

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use thiserror::Error;

use super::xml::Element;

/// The four bytes every XDF file starts with.
pub const MAGIC: &[u8; 4] = b"XDF:";
/// Content of a Boundary chunk, fixed by the XDF 1.0 specification.
pub const BOUNDARY_UUID: [u8; 16] = [
    0x43, 0xA5, 0x46, 0xDC, 0xCB, 0xF5, 0x41, 0x0F, 0xB3, 0x0E, 0xD5, 0x46, 0x73, 0x83, 0xCB, 0xE4,
];
/// Written into each StreamFooter's `writer` field.
const WRITER_NAME: &str = "noir";

const TAG_FILE_HEADER: u16 = 1;
const TAG_STREAM_HEADER: u16 = 2;
const TAG_SAMPLES: u16 = 3;
const TAG_CLOCK_OFFSET: u16 = 4;
const TAG_BOUNDARY: u16 = 5;
const TAG_STREAM_FOOTER: u16 = 6;

/// How the values of a stream are stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ChannelFormat {
    /// Little-endian IEEE 754 single precision (`float32`).
    Float32,
    /// Little-endian IEEE 754 double precision (`double64`).
    Double64,
    /// UTF-8 strings, one per channel per sample (`string`): markers, JSON events.
    String,
    /// Little-endian two's-complement integers (`int8` ... `int64`), as amplifiers that send
    /// raw counts declare; read (as pyxdf reads them), not written by [`XdfWriter`].
    Int8,
    Int16,
    Int32,
    Int64,
}

impl ChannelFormat {
    /// The `channel_format` value in the stream header.
    pub fn xdf_name(self) -> &'static str {
        match self {
            Self::Float32 => "float32",
            Self::Double64 => "double64",
            Self::String => "string",
            Self::Int8 => "int8",
            Self::Int16 => "int16",
            Self::Int32 => "int32",
            Self::Int64 => "int64",
        }
    }

    fn from_xdf_name(name: &str) -> Option<Self> {
        match name {
            "float32" => Some(Self::Float32),
            "double64" => Some(Self::Double64),
            "string" => Some(Self::String),
            "int8" => Some(Self::Int8),
            "int16" => Some(Self::Int16),
            "int32" => Some(Self::Int32),
            "int64" => Some(Self::Int64),
            _ => None,
        }
    }
}

/// What a stream is; becomes its StreamHeader XML.
#[derive(Debug, Clone, PartialEq)]
pub struct StreamSpec {
    /// e.g. `"EEG"`, `"noir-markers"`.
    pub name: String,
    /// The XDF `type`: `"EEG"`, `"Markers"`, ...
    pub stream_type: String,
    pub channel_format: ChannelFormat,
    /// `>= 1`.
    pub channel_count: usize,
    /// Nominal rate in Hz, `0` for an irregular stream (markers, frame log). Finite, `>= 0`.
    pub nominal_srate_hz: f64,
    /// Empty, or one label per channel (written to `desc/channels/channel/label`).
    pub channel_labels: Vec<String>,
    /// Empty, or the unit of each channel (`desc/channels/channel/unit`), e.g. `"microvolts"`;
    /// a `""` entry writes no `<unit>` for that channel (the source states none).
    pub channel_units: Vec<String>,
    /// Where the stream comes from (the LSL source id, or ours); empty for none.
    pub source_id: String,
    /// When the stream was created, seconds on the stream's clock (`created_at`).
    pub created_at_s: f64,
}

impl StreamSpec {
    /// An irregular single-channel string stream (markers, JSON events).
    pub fn strings(name: &str, stream_type: &str, created_at_s: f64) -> Self {
        Self {
            name: name.to_owned(),
            stream_type: stream_type.to_owned(),
            channel_format: ChannelFormat::String,
            channel_count: 1,
            nominal_srate_hz: 0.0,
            channel_labels: Vec::new(),
            channel_units: Vec::new(),
            source_id: String::new(),
            created_at_s,
        }
    }
}

/// Handle of a stream in one [`XdfWriter`]; its number is the XDF stream id.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct StreamId(u32);

impl StreamId {
    /// The XDF stream id (1, 2, ... in order of [`XdfWriter::add_stream`]).
    pub fn get(self) -> u32 {
        self.0
    }
}

/// When the writer writes, flushes and syncs.
#[derive(Debug, Clone, PartialEq)]
pub struct WriterOptions {
    /// Pending samples are written at least this often (on the first push or flush after it).
    pub chunk_interval: Duration,
    /// A stream whose pending samples reach this many bytes is written at once.
    pub max_chunk_bytes: usize,
    /// A Boundary chunk is written with the first write after this much time since the last.
    pub boundary_interval: Duration,
    /// `fdatasync` after a write when this much time has passed since the last; `None`: only
    /// at [`XdfWriter::finish`].
    pub sync_interval: Option<Duration>,
}

impl Default for WriterOptions {
    fn default() -> Self {
        Self {
            chunk_interval: Duration::from_secs(1),
            max_chunk_bytes: 1 << 20,
            boundary_interval: Duration::from_secs(10),
            sync_interval: Some(Duration::from_secs(10)),
        }
    }
}

/// What was written for one stream.
#[derive(Debug, Clone, PartialEq)]
pub struct StreamStats {
    pub id: StreamId,
    pub name: String,
    /// Samples pushed (written or pending).
    pub sample_count: u64,
    /// Samples already handed to the OS (they survive a kill of this process).
    pub written_count: u64,
    pub first_timestamp_s: Option<f64>,
    pub last_timestamp_s: Option<f64>,
    /// `(sample_count - 1) / (last - first)` for a regular stream, when defined and positive.
    pub measured_srate_hz: Option<f64>,
    /// How many timestamps were earlier than the one before them (written as given).
    pub timestamps_backwards: u64,
    /// `(collection_time_s, offset_s)` pairs, in order.
    pub clock_offsets: Vec<(f64, f64)>,
}

/// Why an XDF file could not be written or read. Every variant names the file or the stream.
#[derive(Debug, Error)]
pub enum XdfError {
    #[error("{}: cannot {action}: {cause}", path.display())]
    Io {
        path: PathBuf,
        action: &'static str,
        cause: std::io::Error,
    },
    #[error("{}: an earlier write failed; the file holds what was written before it", path.display())]
    Failed { path: PathBuf },
    #[error("stream {stream:?}: `{field}` {detail}")]
    Spec {
        stream: String,
        field: &'static str,
        detail: String,
    },
    #[error("stream id {id} was not added to this writer")]
    UnknownStream { id: u32 },
    #[error("stream {stream:?} holds {format} values; {pushed} were pushed")]
    Format {
        stream: String,
        format: &'static str,
        pushed: &'static str,
    },
    #[error(
        "stream {stream:?}: {values} values for {timestamps} timestamps, but it has {channel_count} channels (values = timestamps x channels)"
    )]
    SampleCount {
        stream: String,
        values: usize,
        timestamps: usize,
        channel_count: usize,
    },
    #[error(
        "stream {stream:?}: timestamp {index} of the push is {value}; timestamps must be finite"
    )]
    Timestamp {
        stream: String,
        index: usize,
        value: f64,
    },
    #[error("stream {stream:?}: clock offset ({collection_time_s}, {offset_s}) is not finite")]
    ClockOffset {
        stream: String,
        collection_time_s: f64,
        offset_s: f64,
    },
    #[error("{}: byte {offset}: {detail}", path.display())]
    Read {
        path: PathBuf,
        offset: u64,
        detail: String,
    },
}

/// One stream's state inside the writer.
#[derive(Debug)]
struct Stream {
    id: StreamId,
    name: String,
    format: ChannelFormat,
    channel_count: usize,
    /// `1 / nominal_srate`, the step readers add for an omitted timestamp; 0 when irregular.
    tdiff_s: f64,
    /// Encoded samples not yet in a chunk.
    pending: Vec<u8>,
    pending_count: u64,
    /// Timestamp of the last sample pushed.
    last_ts: Option<f64>,
    first_ts: Option<f64>,
    sample_count: u64,
    written_count: u64,
    backwards: u64,
    clock_offsets: Vec<(f64, f64)>,
}

impl Stream {
    fn stats(&self) -> StreamStats {
        let measured_srate_hz = match (self.first_ts, self.last_ts) {
            // Irregular streams have no rate to measure (pyxdf's effective_srate is 0 too).
            (Some(first), Some(last))
                if self.tdiff_s > 0.0 && self.sample_count > 1 && last > first =>
            {
                Some((self.sample_count - 1) as f64 / (last - first))
            }
            _ => None,
        };
        StreamStats {
            id: self.id,
            name: self.name.clone(),
            sample_count: self.sample_count,
            written_count: self.written_count,
            first_timestamp_s: self.first_ts,
            last_timestamp_s: self.last_ts,
            measured_srate_hz,
            timestamps_backwards: self.backwards,
            clock_offsets: self.clock_offsets.clone(),
        }
    }

    /// Check a push of `n_values` values at `timestamps` before anything of it is encoded.
    fn check_push(&self, n_values: usize, timestamps_s: &[f64]) -> Result<(), XdfError> {
        if n_values != timestamps_s.len() * self.channel_count {
            return Err(XdfError::SampleCount {
                stream: self.name.clone(),
                values: n_values,
                timestamps: timestamps_s.len(),
                channel_count: self.channel_count,
            });
        }
        if let Some((index, &value)) = timestamps_s
            .iter()
            .enumerate()
            .find(|(_, t)| !t.is_finite())
        {
            return Err(XdfError::Timestamp {
                stream: self.name.clone(),
                index,
                value,
            });
        }
        Ok(())
    }

    /// Encode one sample's timestamp: omitted when readers deduce exactly this value.
    fn put_timestamp(&mut self, t: f64) {
        let deduced = match self.last_ts {
            Some(last) if self.pending_count > 0 && self.tdiff_s > 0.0 => Some(last + self.tdiff_s),
            _ => None,
        };
        if deduced.is_some_and(|d| d.to_bits() == t.to_bits()) {
            self.pending.push(0);
        } else {
            self.pending.push(8);
            self.pending.extend_from_slice(&t.to_le_bytes());
        }
        if self.last_ts.is_some_and(|last| t < last) {
            self.backwards += 1;
        }
        self.first_ts.get_or_insert(t);
        self.last_ts = Some(t);
        self.pending_count += 1;
        self.sample_count += 1;
    }

    /// Append the pending samples as one Samples chunk to `out`; returns how many.
    fn take_chunk(&mut self, out: &mut Vec<u8>) -> u64 {
        if self.pending_count == 0 {
            return 0;
        }
        let mut head = Vec::with_capacity(16);
        head.extend_from_slice(&self.id.0.to_le_bytes());
        put_varlen(&mut head, self.pending_count);
        put_chunk_start(out, TAG_SAMPLES, head.len() + self.pending.len());
        out.extend_from_slice(&head);
        out.append(&mut self.pending);
        std::mem::take(&mut self.pending_count)
    }
}

/// Writes one XDF file. Dropping it without [`XdfWriter::finish`] writes what is pending (no
/// footers), as a crash that unwinds would.
#[derive(Debug)]
pub struct XdfWriter {
    path: PathBuf,
    file: File,
    options: WriterOptions,
    streams: Vec<Stream>,
    /// ClockOffset chunks not yet written.
    batch: Vec<u8>,
    last_write: Instant,
    last_boundary: Instant,
    last_sync: Instant,
    failed: bool,
}

impl XdfWriter {
    /// Create a new file (never overwrites one) and write the magic and the FileHeader.
    pub fn create(path: impl AsRef<Path>) -> Result<Self, XdfError> {
        Self::create_with(path, WriterOptions::default())
    }

    /// [`XdfWriter::create`] with explicit flush cadence.
    pub fn create_with(path: impl AsRef<Path>, options: WriterOptions) -> Result<Self, XdfError> {
        let path = path.as_ref().to_owned();
        let file = OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&path)
            .map_err(|cause| XdfError::Io {
                path: path.clone(),
                action: "create the file (an existing recording is never overwritten)",
                cause,
            })?;
        let now = Instant::now();
        let mut writer = Self {
            path,
            file,
            options,
            streams: Vec::new(),
            batch: Vec::new(),
            last_write: now,
            last_boundary: now,
            last_sync: now,
            failed: false,
        };
        let xml = format!(
            "<?xml version=\"1.0\"?><info><version>1.0</version><datetime>{}</datetime><writer>{WRITER_NAME}</writer></info>",
            utc_datetime(SystemTime::now())
        );
        let mut out = MAGIC.to_vec();
        put_chunk_start(&mut out, TAG_FILE_HEADER, xml.len());
        out.extend_from_slice(xml.as_bytes());
        writer.write_out(&out)?;
        Ok(writer)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Add a stream and write its StreamHeader now. Errors name the stream and the field.
    pub fn add_stream(&mut self, spec: &StreamSpec) -> Result<StreamId, XdfError> {
        self.check_ok()?;
        let xml = stream_header_xml(spec)?;
        let raw_id = u32::try_from(self.streams.len() + 1).map_err(|_| XdfError::Spec {
            stream: spec.name.clone(),
            field: "id",
            detail: "exceeds the u32 stream ids XDF has".to_owned(),
        })?;
        let id = StreamId(raw_id);
        let mut out = Vec::with_capacity(xml.len() + 16);
        put_chunk_start(&mut out, TAG_STREAM_HEADER, 4 + xml.len());
        out.extend_from_slice(&raw_id.to_le_bytes());
        out.extend_from_slice(xml.as_bytes());
        self.write_out(&out)?;
        let tdiff_s = if spec.nominal_srate_hz > 0.0 {
            1.0 / spec.nominal_srate_hz
        } else {
            0.0
        };
        self.streams.push(Stream {
            id,
            name: spec.name.clone(),
            format: spec.channel_format,
            channel_count: spec.channel_count,
            tdiff_s,
            pending: Vec::new(),
            pending_count: 0,
            last_ts: None,
            first_ts: None,
            sample_count: 0,
            written_count: 0,
            backwards: 0,
            clock_offsets: Vec::new(),
        });
        Ok(id)
    }

    /// Push `timestamps_s.len()` samples of a numeric stream; `samples` is
    /// `(n_samples, channel_count)` sample-major. Float32 streams store them as they are,
    /// Double64 streams widen them (exactly).
    pub fn push_f32(
        &mut self,
        id: StreamId,
        samples: &[f32],
        timestamps_s: &[f64],
    ) -> Result<(), XdfError> {
        self.check_ok()?;
        let stream = self.stream_mut(id)?;
        let format = stream.format;
        if format == ChannelFormat::String {
            return Err(wrong_format(stream, "float32"));
        }
        stream.check_push(samples.len(), timestamps_s)?;
        for (frame, &t) in samples.chunks_exact(stream.channel_count).zip(timestamps_s) {
            stream.put_timestamp(t);
            for &v in frame {
                match format {
                    ChannelFormat::Float32 => stream.pending.extend_from_slice(&v.to_le_bytes()),
                    _ => stream
                        .pending
                        .extend_from_slice(&f64::from(v).to_le_bytes()),
                }
            }
        }
        self.after_push(id)
    }

    /// Push samples of a Double64 stream, `(n_samples, channel_count)` sample-major. A Float32
    /// stream refuses them (narrowing would change the data).
    pub fn push_f64(
        &mut self,
        id: StreamId,
        samples: &[f64],
        timestamps_s: &[f64],
    ) -> Result<(), XdfError> {
        self.check_ok()?;
        let stream = self.stream_mut(id)?;
        if stream.format != ChannelFormat::Double64 {
            return Err(wrong_format(stream, "double64"));
        }
        stream.check_push(samples.len(), timestamps_s)?;
        for (frame, &t) in samples.chunks_exact(stream.channel_count).zip(timestamps_s) {
            stream.put_timestamp(t);
            for &v in frame {
                stream.pending.extend_from_slice(&v.to_le_bytes());
            }
        }
        self.after_push(id)
    }

    /// Push samples of a string stream, `(n_samples, channel_count)` sample-major (one string
    /// per sample for the usual single-channel marker stream).
    pub fn push_strings<S: AsRef<str>>(
        &mut self,
        id: StreamId,
        samples: &[S],
        timestamps_s: &[f64],
    ) -> Result<(), XdfError> {
        self.check_ok()?;
        let stream = self.stream_mut(id)?;
        if stream.format != ChannelFormat::String {
            return Err(wrong_format(stream, "string"));
        }
        stream.check_push(samples.len(), timestamps_s)?;
        for (frame, &t) in samples.chunks_exact(stream.channel_count).zip(timestamps_s) {
            stream.put_timestamp(t);
            for s in frame {
                let bytes = s.as_ref().as_bytes();
                put_varlen(&mut stream.pending, bytes.len() as u64);
                stream.pending.extend_from_slice(bytes);
            }
        }
        self.after_push(id)
    }

    /// Record a clock offset measurement: at `collection_time_s` on the stream's clock, adding
    /// `offset_s` maps the stream's timestamps onto the recording's clock (the server clock).
    pub fn clock_offset(
        &mut self,
        id: StreamId,
        collection_time_s: f64,
        offset_s: f64,
    ) -> Result<(), XdfError> {
        self.check_ok()?;
        let stream = self.stream_mut(id)?;
        if !(collection_time_s.is_finite() && offset_s.is_finite()) {
            return Err(XdfError::ClockOffset {
                stream: stream.name.clone(),
                collection_time_s,
                offset_s,
            });
        }
        stream.clock_offsets.push((collection_time_s, offset_s));
        let raw_id = stream.id.0;
        put_chunk_start(&mut self.batch, TAG_CLOCK_OFFSET, 4 + 16);
        self.batch.extend_from_slice(&raw_id.to_le_bytes());
        self.batch
            .extend_from_slice(&collection_time_s.to_le_bytes());
        self.batch.extend_from_slice(&offset_s.to_le_bytes());
        if self.last_write.elapsed() >= self.options.chunk_interval {
            self.flush()?;
        }
        Ok(())
    }

    /// What has been written for a stream so far.
    pub fn stats(&self, id: StreamId) -> Result<StreamStats, XdfError> {
        self.stream(id).map(Stream::stats)
    }

    /// Write every pending sample and clock offset now (plus a Boundary chunk when one is due),
    /// in one `write` call, then `fdatasync` when one is due.
    pub fn flush(&mut self) -> Result<(), XdfError> {
        self.check_ok()?;
        let mut out = std::mem::take(&mut self.batch);
        let mut taken = Vec::with_capacity(self.streams.len());
        for stream in &mut self.streams {
            taken.push(stream.take_chunk(&mut out));
        }
        let now = Instant::now();
        self.last_write = now;
        if out.is_empty() {
            return Ok(());
        }
        if now.duration_since(self.last_boundary) >= self.options.boundary_interval {
            put_chunk_start(&mut out, TAG_BOUNDARY, BOUNDARY_UUID.len());
            out.extend_from_slice(&BOUNDARY_UUID);
            self.last_boundary = now;
        }
        self.write_out(&out)?;
        for (stream, n) in self.streams.iter_mut().zip(taken) {
            stream.written_count += n;
        }
        if let Some(every) = self.options.sync_interval
            && now.duration_since(self.last_sync) >= every
        {
            self.sync()?;
            self.last_sync = now;
        }
        Ok(())
    }

    /// Write what is pending, a StreamFooter for every stream and a Boundary, and sync the
    /// file to disk. Returns every stream's [`StreamStats`], in order of addition.
    pub fn finish(mut self) -> Result<Vec<StreamStats>, XdfError> {
        self.flush()?;
        let stats: Vec<StreamStats> = self.streams.iter().map(Stream::stats).collect();
        let mut out = Vec::new();
        for s in &stats {
            let xml = stream_footer_xml(s);
            put_chunk_start(&mut out, TAG_STREAM_FOOTER, 4 + xml.len());
            out.extend_from_slice(&s.id.0.to_le_bytes());
            out.extend_from_slice(xml.as_bytes());
        }
        put_chunk_start(&mut out, TAG_BOUNDARY, BOUNDARY_UUID.len());
        out.extend_from_slice(&BOUNDARY_UUID);
        self.write_out(&out)?;
        self.file.sync_all().map_err(|cause| {
            self.failed = true;
            XdfError::Io {
                path: self.path.clone(),
                action: "sync the file",
                cause,
            }
        })?;
        Ok(stats)
    }

    fn after_push(&mut self, id: StreamId) -> Result<(), XdfError> {
        let big = self
            .stream(id)
            .is_ok_and(|s| s.pending.len() >= self.options.max_chunk_bytes);
        if big || self.last_write.elapsed() >= self.options.chunk_interval {
            self.flush()?;
        }
        Ok(())
    }

    fn check_ok(&self) -> Result<(), XdfError> {
        if self.failed {
            return Err(XdfError::Failed {
                path: self.path.clone(),
            });
        }
        Ok(())
    }

    fn stream(&self, id: StreamId) -> Result<&Stream, XdfError> {
        self.streams
            .get((id.0 as usize).wrapping_sub(1))
            .filter(|s| s.id == id)
            .ok_or(XdfError::UnknownStream { id: id.0 })
    }

    fn stream_mut(&mut self, id: StreamId) -> Result<&mut Stream, XdfError> {
        self.streams
            .get_mut((id.0 as usize).wrapping_sub(1))
            .filter(|s| s.id == id)
            .ok_or(XdfError::UnknownStream { id: id.0 })
    }

    /// One `write_all` (normally one syscall); after a failure the writer refuses everything,
    /// since the file may end in a torn chunk that a retry would bury.
    fn write_out(&mut self, bytes: &[u8]) -> Result<(), XdfError> {
        self.file.write_all(bytes).map_err(|cause| {
            self.failed = true;
            XdfError::Io {
                path: self.path.clone(),
                action: "write",
                cause,
            }
        })
    }

    fn sync(&mut self) -> Result<(), XdfError> {
        self.file.sync_data().map_err(|cause| {
            self.failed = true;
            XdfError::Io {
                path: self.path.clone(),
                action: "sync the file",
                cause,
            }
        })
    }
}

impl Drop for XdfWriter {
    fn drop(&mut self) {
        // Best effort: a writer dropped on an error path still leaves its samples on disk.
        if !self.failed {
            let _ = self.flush();
        }
    }
}

fn wrong_format(stream: &Stream, pushed: &'static str) -> XdfError {
    XdfError::Format {
        stream: stream.name.clone(),
        format: stream.format.xdf_name(),
        pushed,
    }
}

/// XDF varlen integer: a width byte (1, 4 or 8), then the value little-endian.
fn put_varlen(out: &mut Vec<u8>, n: u64) {
    if let Ok(n) = u8::try_from(n) {
        out.extend_from_slice(&[1, n]);
    } else if let Ok(n) = u32::try_from(n) {
        out.push(4);
        out.extend_from_slice(&n.to_le_bytes());
    } else {
        out.push(8);
        out.extend_from_slice(&n.to_le_bytes());
    }
}

/// A chunk's length (tag + content) and tag; the caller appends `content_len` bytes.
fn put_chunk_start(out: &mut Vec<u8>, tag: u16, content_len: usize) {
    put_varlen(out, 2 + content_len as u64);
    out.extend_from_slice(&tag.to_le_bytes());
}

/// Escape text for an XML element, refusing characters XML 1.0 cannot hold at all.
fn xml_text(stream: &str, field: &'static str, text: &str) -> Result<String, XdfError> {
    let mut out = String::with_capacity(text.len());
    for (i, c) in text.chars().enumerate() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&apos;"),
            '\t' | '\n' | '\r' => out.push(c),
            c if (c as u32) < 0x20 || c == '\u{FFFE}' || c == '\u{FFFF}' => {
                return Err(XdfError::Spec {
                    stream: stream.to_owned(),
                    field,
                    detail: format!(
                        "has character {i} = U+{:04X}, which XML 1.0 cannot hold",
                        c as u32
                    ),
                });
            }
            c => out.push(c),
        }
    }
    Ok(out)
}

fn stream_header_xml(spec: &StreamSpec) -> Result<String, XdfError> {
    let name = &spec.name;
    let bad = |field: &'static str, detail: String| XdfError::Spec {
        stream: name.clone(),
        field,
        detail,
    };
    if !matches!(
        spec.channel_format,
        ChannelFormat::Float32 | ChannelFormat::Double64 | ChannelFormat::String
    ) {
        return Err(bad(
            "channel_format",
            format!(
                "is {}; the writer writes float32, double64 and string streams (integer ones are only read)",
                spec.channel_format.xdf_name()
            ),
        ));
    }
    if spec.channel_count == 0 || u32::try_from(spec.channel_count).is_err() {
        return Err(bad(
            "channel_count",
            format!("is {}; it must be 1 ..= 2^32 - 1", spec.channel_count),
        ));
    }
    if !(spec.nominal_srate_hz.is_finite() && spec.nominal_srate_hz >= 0.0) {
        return Err(bad(
            "nominal_srate_hz",
            format!(
                "is {}; it must be a finite rate >= 0 (0: irregular)",
                spec.nominal_srate_hz
            ),
        ));
    }
    if !spec.created_at_s.is_finite() {
        return Err(bad(
            "created_at_s",
            format!("is {}; it must be finite", spec.created_at_s),
        ));
    }
    if !spec.channel_labels.is_empty() && spec.channel_labels.len() != spec.channel_count {
        return Err(bad(
            "channel_labels",
            format!(
                "has {} labels for {} channels (give none or one per channel)",
                spec.channel_labels.len(),
                spec.channel_count
            ),
        ));
    }
    if !spec.channel_units.is_empty() && spec.channel_units.len() != spec.channel_count {
        return Err(bad(
            "channel_units",
            format!(
                "has {} units for {} channels (give none or one per channel)",
                spec.channel_units.len(),
                spec.channel_count
            ),
        ));
    }
    let stream_type = xml_text(name, "stream_type", &spec.stream_type)?;
    let mut xml = format!(
        "<?xml version=\"1.0\"?><info><name>{}</name><type>{stream_type}</type><channel_count>{}</channel_count><nominal_srate>{}</nominal_srate><channel_format>{}</channel_format><created_at>{}</created_at>",
        xml_text(name, "name", name)?,
        spec.channel_count,
        spec.nominal_srate_hz,
        spec.channel_format.xdf_name(),
        spec.created_at_s,
    );
    if !spec.source_id.is_empty() {
        let source_id = xml_text(name, "source_id", &spec.source_id)?;
        xml.push_str(&format!("<source_id>{source_id}</source_id>"));
    }
    xml.push_str("<desc>");
    if !spec.channel_labels.is_empty() || spec.channel_units.iter().any(|u| !u.is_empty()) {
        xml.push_str("<channels>");
        for c in 0..spec.channel_count {
            xml.push_str("<channel>");
            if let Some(label) = spec.channel_labels.get(c) {
                let label = xml_text(name, "channel_labels", label)?;
                xml.push_str(&format!("<label>{label}</label>"));
            }
            if let Some(unit) = spec.channel_units.get(c).filter(|u| !u.is_empty()) {
                let unit = xml_text(name, "channel_units", unit)?;
                xml.push_str(&format!("<unit>{unit}</unit>"));
            }
            xml.push_str(&format!("<type>{stream_type}</type></channel>"));
        }
        xml.push_str("</channels>");
    }
    xml.push_str("</desc></info>");
    Ok(xml)
}

fn stream_footer_xml(s: &StreamStats) -> String {
    let mut xml = format!("<?xml version=\"1.0\"?><info><writer>{WRITER_NAME}</writer>");
    if let (Some(first), Some(last)) = (s.first_timestamp_s, s.last_timestamp_s) {
        xml.push_str(&format!(
            "<first_timestamp>{first}</first_timestamp><last_timestamp>{last}</last_timestamp>"
        ));
    }
    xml.push_str(&format!("<sample_count>{}</sample_count>", s.sample_count));
    if let Some(rate) = s.measured_srate_hz {
        xml.push_str(&format!("<measured_srate>{rate}</measured_srate>"));
    }
    xml.push_str(&format!(
        "<timestamps_backwards>{}</timestamps_backwards><clock_offsets>",
        s.timestamps_backwards
    ));
    for (time, value) in &s.clock_offsets {
        xml.push_str(&format!(
            "<offset><time>{time}</time><value>{value}</value></offset>"
        ));
    }
    xml.push_str("</clock_offsets></info>");
    xml
}

/// `YYYYMMDDTHHMMSSZ` (ISO 8601 basic format, UTC): for file names, which cannot hold `:`
/// everywhere.
pub fn utc_basic(t: SystemTime) -> String {
    utc_datetime(t).replace(['-', ':'], "")
}

/// `YYYY-MM-DDTHH:MM:SSZ` for the file header (UTC, no dependency for one timestamp).
fn utc_datetime(t: SystemTime) -> String {
    let secs = t
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_secs() as i64);
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    // Howard Hinnant's civil-from-days.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

/// Values of one stream as read back, `(n_samples, channel_count)` sample-major, in the
/// stream's own format (integers as stored: no scaling).
#[derive(Debug, Clone, PartialEq)]
pub enum XdfValues {
    F32(Vec<f32>),
    F64(Vec<f64>),
    Strings(Vec<String>),
    I8(Vec<i8>),
    I16(Vec<i16>),
    I32(Vec<i32>),
    I64(Vec<i64>),
}

impl XdfValues {
    /// How many values (samples x channels).
    pub fn len(&self) -> usize {
        match self {
            Self::F32(v) => v.len(),
            Self::F64(v) => v.len(),
            Self::Strings(v) => v.len(),
            Self::I8(v) => v.len(),
            Self::I16(v) => v.len(),
            Self::I32(v) => v.len(),
            Self::I64(v) => v.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Value `k` as f64 (exact except for int64 beyond 2^53); `None` for strings or past the end.
    pub fn f64_at(&self, k: usize) -> Option<f64> {
        match self {
            Self::F32(v) => v.get(k).map(|&x| f64::from(x)),
            Self::F64(v) => v.get(k).copied(),
            Self::Strings(_) => None,
            Self::I8(v) => v.get(k).map(|&x| f64::from(x)),
            Self::I16(v) => v.get(k).map(|&x| f64::from(x)),
            Self::I32(v) => v.get(k).map(|&x| f64::from(x)),
            Self::I64(v) => v.get(k).map(|&x| x as f64),
        }
    }
}

/// One stream of a file read by [`read_xdf`].
#[derive(Debug, Clone, PartialEq)]
pub struct XdfStream {
    pub id: u32,
    pub name: String,
    pub stream_type: String,
    pub channel_format: ChannelFormat,
    pub channel_count: usize,
    pub nominal_srate_hz: f64,
    /// `desc/channels/channel/label`, one per `<channel>` element in order (empty when the
    /// header has no `desc/channels`; `""` for a channel without one).
    pub channel_labels: Vec<String>,
    /// `desc/channels/channel/unit`, like `channel_labels` (`""`: the channel states none).
    pub channel_units: Vec<String>,
    /// The StreamHeader XML as written.
    pub header_xml: String,
    pub timestamps_s: Vec<f64>,
    pub values: XdfValues,
    /// `(collection_time_s, offset_s)` pairs from the ClockOffset chunks, in file order.
    pub clock_offsets: Vec<(f64, f64)>,
    /// The StreamFooter XML; `None` when the writer never finished (killed, crashed).
    pub footer_xml: Option<String>,
}

/// A file read by [`read_xdf`].
#[derive(Debug, Clone, PartialEq)]
pub struct XdfFile {
    pub file_header_xml: String,
    pub streams: Vec<XdfStream>,
    /// Byte offset of a final chunk cut short (the writer was killed while writing it); the
    /// samples before it are all there.
    pub truncated_at: Option<u64>,
}

/// Read an XDF file with float32, double64, string or int8 / int16 / int32 / int64 streams (the
/// formats of the specification and of pyxdf), tolerating a torn last chunk. Other damage, and
/// other channel formats, are errors naming the byte offset.
pub fn read_xdf(path: impl AsRef<Path>) -> Result<XdfFile, XdfError> {
    let path = path.as_ref();
    let data = std::fs::read(path).map_err(|cause| XdfError::Io {
        path: path.to_owned(),
        action: "read",
        cause,
    })?;
    let bad = |offset: usize, detail: String| XdfError::Read {
        path: path.to_owned(),
        offset: offset as u64,
        detail,
    };
    if !data.starts_with(MAGIC) {
        return Err(bad(
            0,
            "does not start with the XDF magic \"XDF:\"".to_owned(),
        ));
    }
    let mut file = XdfFile {
        file_header_xml: String::new(),
        streams: Vec::new(),
        truncated_at: None,
    };
    // Per stream (same index as file.streams): the last timestamp, for omitted ones.
    let mut last_ts: Vec<f64> = Vec::new();
    let mut pos = MAGIC.len();
    while pos < data.len() {
        let start = pos;
        let mut cur = Cursor { data: &data, pos };
        if !matches!(data[pos], 1 | 4 | 8) {
            let width = data[pos];
            return Err(bad(
                start,
                format!("chunk length has width byte {width}, not 1, 4 or 8"),
            ));
        }
        let Some(len) = cur.varlen() else {
            file.truncated_at = Some(start as u64);
            break;
        };
        let len = usize::try_from(len).unwrap_or(usize::MAX);
        let Some(end) = cur.pos.checked_add(len).filter(|&e| e <= data.len()) else {
            file.truncated_at = Some(start as u64);
            break;
        };
        if len < 2 {
            return Err(bad(start, format!("chunk length {len} is below 2")));
        }
        let mut chunk = Cursor {
            data: &data[..end],
            pos: cur.pos,
        };
        pos = end;
        let tag = chunk.u16().unwrap_or(0);
        if tag == TAG_FILE_HEADER {
            file.file_header_xml = String::from_utf8_lossy(chunk.rest()).into_owned();
            continue;
        }
        if tag == TAG_BOUNDARY {
            continue;
        }
        let Some(id) = chunk.u32() else {
            return Err(bad(start, format!("chunk (tag {tag}) has no stream id")));
        };
        let index = file.streams.iter().position(|s| s.id == id);
        match (tag, index) {
            (TAG_STREAM_HEADER, None) => {
                let xml = String::from_utf8_lossy(chunk.rest()).into_owned();
                let stream = parse_stream_header(id, xml).map_err(|d| bad(start, d))?;
                file.streams.push(stream);
                last_ts.push(0.0);
            }
            (TAG_STREAM_HEADER, Some(_)) => {
                return Err(bad(start, format!("stream {id} has a second header")));
            }
            (TAG_SAMPLES, Some(i)) => {
                read_samples(&mut chunk, &mut file.streams[i], &mut last_ts[i]).ok_or_else(
                    || bad(start, format!("Samples chunk of stream {id} is malformed")),
                )?;
            }
            (TAG_CLOCK_OFFSET, Some(i)) => {
                let (Some(t), Some(v)) = (chunk.f64(), chunk.f64()) else {
                    return Err(bad(
                        start,
                        format!("ClockOffset chunk of stream {id} is short"),
                    ));
                };
                file.streams[i].clock_offsets.push((t, v));
            }
            (TAG_STREAM_FOOTER, Some(i)) => {
                file.streams[i].footer_xml =
                    Some(String::from_utf8_lossy(chunk.rest()).into_owned());
            }
            (TAG_SAMPLES | TAG_CLOCK_OFFSET | TAG_STREAM_FOOTER, None) => {
                return Err(bad(
                    start,
                    format!("chunk (tag {tag}) of stream {id} precedes its header"),
                ));
            }
            _ => {} // unknown tags are skipped, as the specification asks
        }
    }
    Ok(file)
}

fn parse_stream_header(id: u32, xml: String) -> Result<XdfStream, String> {
    let root = Element::parse(&xml).map_err(|e| format!("stream {id}: header: {e}"))?;
    let field = |name: &str| root.text_at(&[name]).unwrap_or_default();
    let format_name = field("channel_format");
    let channel_format = ChannelFormat::from_xdf_name(format_name).ok_or_else(|| {
        format!(
            "stream {id}: channel_format {format_name:?} is not float32, double64, string, int8, int16, int32 or int64"
        )
    })?;
    let channel_count = field("channel_count")
        .parse::<usize>()
        .ok()
        .filter(|&n| n > 0)
        .ok_or_else(|| {
            format!(
                "stream {id}: channel_count {:?} is not a count >= 1",
                field("channel_count")
            )
        })?;
    let nominal_srate_hz = field("nominal_srate")
        .parse::<f64>()
        .ok()
        .filter(|r| r.is_finite() && *r >= 0.0)
        .ok_or_else(|| {
            format!(
                "stream {id}: nominal_srate {:?} is not a rate >= 0",
                field("nominal_srate")
            )
        })?;
    // Only `desc/channels/channel` describes channels (fiducials, a cap's own labels do not).
    let channels: Vec<&Element> = root
        .at(&["desc", "channels"])
        .map(|c| c.children_named("channel").collect())
        .unwrap_or_default();
    let of_channels = |name: &str| -> Vec<String> {
        channels
            .iter()
            .map(|c| c.text_at(&[name]).unwrap_or_default().to_owned())
            .collect()
    };
    let channel_labels = of_channels("label");
    let channel_units = of_channels("unit");
    let (name, stream_type) = (field("name").to_owned(), field("type").to_owned());
    Ok(XdfStream {
        id,
        name,
        stream_type,
        channel_format,
        channel_count,
        nominal_srate_hz,
        channel_labels,
        channel_units,
        header_xml: xml,
        timestamps_s: Vec::new(),
        values: match channel_format {
            ChannelFormat::Float32 => XdfValues::F32(Vec::new()),
            ChannelFormat::Double64 => XdfValues::F64(Vec::new()),
            ChannelFormat::String => XdfValues::Strings(Vec::new()),
            ChannelFormat::Int8 => XdfValues::I8(Vec::new()),
            ChannelFormat::Int16 => XdfValues::I16(Vec::new()),
            ChannelFormat::Int32 => XdfValues::I32(Vec::new()),
            ChannelFormat::Int64 => XdfValues::I64(Vec::new()),
        },
        clock_offsets: Vec::new(),
        footer_xml: None,
    })
}

/// Decode one Samples chunk into `stream`; `None` when it is malformed.
fn read_samples(chunk: &mut Cursor<'_>, stream: &mut XdfStream, last_ts: &mut f64) -> Option<()> {
    let n = usize::try_from(chunk.varlen()?).ok()?;
    let tdiff = if stream.nominal_srate_hz > 0.0 {
        1.0 / stream.nominal_srate_hz
    } else {
        0.0
    };
    for _ in 0..n {
        let t = match chunk.u8()? {
            0 => *last_ts + tdiff,
            8 => chunk.f64()?,
            _ => return None,
        };
        *last_ts = t;
        stream.timestamps_s.push(t);
        for _ in 0..stream.channel_count {
            match &mut stream.values {
                XdfValues::F32(v) => v.push(f32::from_le_bytes(chunk.take(4)?.try_into().ok()?)),
                XdfValues::F64(v) => v.push(chunk.f64()?),
                XdfValues::Strings(v) => {
                    let len = usize::try_from(chunk.varlen()?).ok()?;
                    v.push(String::from_utf8_lossy(chunk.take(len)?).into_owned());
                }
                XdfValues::I8(v) => v.push(i8::from_le_bytes(chunk.take(1)?.try_into().ok()?)),
                XdfValues::I16(v) => v.push(i16::from_le_bytes(chunk.take(2)?.try_into().ok()?)),
                XdfValues::I32(v) => v.push(i32::from_le_bytes(chunk.take(4)?.try_into().ok()?)),
                XdfValues::I64(v) => v.push(i64::from_le_bytes(chunk.take(8)?.try_into().ok()?)),
            }
        }
    }
    Some(())
}

/// Little-endian reads that say `None` at the end of the data instead of panicking.
struct Cursor<'a> {
    data: &'a [u8],
    pos: usize,
}

impl<'a> Cursor<'a> {
    fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.data.len())?;
        let bytes = &self.data[self.pos..end];
        self.pos = end;
        Some(bytes)
    }

    fn rest(&mut self) -> &'a [u8] {
        let bytes = &self.data[self.pos..];
        self.pos = self.data.len();
        bytes
    }

    fn u8(&mut self) -> Option<u8> {
        self.take(1).map(|b| b[0])
    }

    fn u16(&mut self) -> Option<u16> {
        Some(u16::from_le_bytes(self.take(2)?.try_into().ok()?))
    }

    fn u32(&mut self) -> Option<u32> {
        Some(u32::from_le_bytes(self.take(4)?.try_into().ok()?))
    }

    fn f64(&mut self) -> Option<f64> {
        Some(f64::from_le_bytes(self.take(8)?.try_into().ok()?))
    }

    fn varlen(&mut self) -> Option<u64> {
        match self.u8()? {
            1 => self.u8().map(u64::from),
            4 => self.u32().map(u64::from),
            8 => Some(u64::from_le_bytes(self.take(8)?.try_into().ok()?)),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn varlen_widths() {
        let mut out = Vec::new();
        put_varlen(&mut out, 255);
        put_varlen(&mut out, 256);
        put_varlen(&mut out, 1 << 32);
        assert_eq!(
            out,
            [
                1, 255, 4, 0, 1, 0, 0, 8, 0, 0, 0, 0, 1, 0, 0, 0 //
            ]
        );
    }

    #[test]
    fn datetime_is_utc_civil() {
        let t = UNIX_EPOCH + Duration::from_secs(951_782_400 + 3661); // 2000-02-29 01:01:01
        assert_eq!(utc_datetime(t), "2000-02-29T01:01:01Z");
        assert_eq!(utc_datetime(UNIX_EPOCH), "1970-01-01T00:00:00Z");
    }

    /// A LabRecorder-style header: the cap's fiducials have labels too, and only the
    /// channels' count (the old text search took Nasion, LPA and RPA as channels 3 to 5).
    #[test]
    fn fiducial_labels_are_not_channels() {
        let xml = "<?xml version=\"1.0\"?><info><name>amp &amp; cap</name><type>EEG</type>\
            <channel_count>2</channel_count><nominal_srate>500</nominal_srate>\
            <channel_format>float32</channel_format><desc>\
            <channels><channel><label>Cz</label><unit>microvolts</unit><type>EEG</type></channel>\
            <channel><label> Pz </label><type>EEG</type></channel></channels>\
            <cap><name>easycap</name><labelscheme>10-20</labelscheme></cap>\
            <fiducials><fiducial><label>Nasion</label><location><X>0</X></location></fiducial>\
            <fiducial><label>LPA</label></fiducial><fiducial><label>RPA</label></fiducial>\
            </fiducials></desc></info>";
        let s = parse_stream_header(7, xml.to_owned()).unwrap();
        assert_eq!(s.name, "amp & cap");
        assert_eq!(s.channel_labels, ["Cz", "Pz"]);
        assert_eq!(s.channel_units, ["microvolts", ""]);
        assert_eq!((s.channel_count, s.nominal_srate_hz), (2, 500.0));
        // Fiducials alone: no channel labels at all.
        let only_fiducials = xml.replace(
            &xml[xml.find("<channels>").unwrap()..xml.find("<cap>").unwrap()],
            "",
        );
        let s = parse_stream_header(7, only_fiducials).unwrap();
        assert!(s.channel_labels.is_empty(), "{:?}", s.channel_labels);
    }

    #[test]
    fn a_malformed_header_is_refused() {
        let err = parse_stream_header(3, "<info><name>x</info>".into()).unwrap_err();
        assert!(err.contains("stream 3: header: malformed XML"), "{err}");
    }

    #[test]
    fn a_written_header_reads_back() {
        let spec = StreamSpec {
            name: "a<b>&\"c\"".into(),
            stream_type: "EEG".into(),
            channel_format: ChannelFormat::Float32,
            channel_count: 2,
            nominal_srate_hz: 250.0,
            channel_labels: vec!["O1".into(), "x&y".into()],
            channel_units: vec!["microvolts".into(); 2],
            source_id: "src".into(),
            created_at_s: 0.0,
        };
        let s = parse_stream_header(1, stream_header_xml(&spec).unwrap()).unwrap();
        assert_eq!(s.name, spec.name);
        assert_eq!(s.channel_labels, spec.channel_labels);
        assert_eq!(s.channel_units, ["microvolts", "microvolts"]);
    }

    #[test]
    fn xml_escapes_and_refuses_control_characters() {
        assert_eq!(
            xml_text("s", "name", "a<b&'c'").unwrap(),
            "a&lt;b&amp;&apos;c&apos;"
        );
        let err = xml_text("s", "name", "a\u{1}").unwrap_err().to_string();
        assert!(err.contains("U+0001") && err.contains("`name`"), "{err}");
    }
}
