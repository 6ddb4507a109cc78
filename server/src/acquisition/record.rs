//! Recording a source to XDF: every frame and marker through the ring buffer's health checks
//! into the session file, flushed as it goes, with what the stream did summarised at the end.
//! This is `noir record`, and the path every session's EEG takes to disk.

use std::path::Path;

use thiserror::Error;

use super::replay::{Source, SourceError};
use super::ring::{RingError, StreamEvent, StreamRing};
use crate::recording::xdf::{ChannelFormat, StreamSpec, XdfError, XdfWriter};

#[derive(Debug, Error)]
pub enum RecordError {
    #[error(transparent)]
    Source(#[from] SourceError),
    #[error(transparent)]
    Xdf(#[from] XdfError),
    #[error("stream {stream}: {source}")]
    Ring { stream: String, source: RingError },
}

/// What was recorded.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordSummary {
    pub stream: String,
    pub n_channels: usize,
    pub nominal_hz: f64,
    pub samples: u64,
    /// From the first and last stamps of the recorded frames.
    pub measured_hz: Option<f64>,
    pub markers: u64,
    pub gaps: u64,
    pub missing_samples: u64,
    pub timestamp_jumps: u64,
    pub non_finite: u64,
    pub drift_reports: u64,
}

/// Records `source` for `seconds` of its data (or until it ends) into a new XDF file at `out`:
/// one EEG stream, one marker stream with the source's markers and the stream-health events.
pub fn record(
    source: &mut dyn Source,
    seconds: f64,
    out: &Path,
) -> Result<RecordSummary, RecordError> {
    let info = source.info().clone();
    let unstated: Vec<&str> = info
        .ch_names
        .iter()
        .zip(&info.ch_units)
        .filter(|(_, u)| u.is_empty())
        .map(|(n, _)| n.as_str())
        .collect();
    if !unstated.is_empty() {
        // Recorded as unstated, not guessed: `noir export bids` then asks for --assume-unit.
        tracing::warn!(
            stream = %info.name,
            channels = %unstated.join(", "),
            "the source states no unit for these channels; they are recorded without one"
        );
    }
    let mut xdf = XdfWriter::create(out)?;
    let eeg = xdf.add_stream(&StreamSpec {
        name: info.name.clone(),
        stream_type: "EEG".into(),
        channel_format: ChannelFormat::Float32,
        channel_count: info.n_channels,
        nominal_srate_hz: info.sfreq_hz,
        channel_labels: info.ch_names.clone(),
        channel_units: info.ch_units.clone(),
        source_id: info.name.clone(),
        created_at_s: 0.0,
    })?;
    let markers = xdf.add_stream(&StreamSpec::strings("noir-markers", "Markers", 0.0))?;
    let mut ring = StreamRing::new(info.n_channels, info.sfreq_hz, 30.0);
    let mut summary = RecordSummary {
        stream: info.name.clone(),
        n_channels: info.n_channels,
        nominal_hz: info.sfreq_hz,
        samples: 0,
        measured_hz: None,
        markers: 0,
        gaps: 0,
        missing_samples: 0,
        timestamp_jumps: 0,
        non_finite: 0,
        drift_reports: 0,
    };
    let want = (seconds * info.sfreq_hz).round() as u64;
    let (mut first_us, mut last_us) = (None, 0_i64);
    while summary.samples < want {
        let Some(mut chunk) = source.next_chunk()? else {
            break;
        };
        let room = (want - summary.samples) as usize;
        if chunk.t_us.len() > room {
            chunk.t_us.truncate(room);
            chunk.frames.truncate(room * info.n_channels);
        }
        let events = ring
            .push(&chunk.frames, &chunk.t_us)
            .map_err(|source| RecordError::Ring {
                stream: info.name.clone(),
                source,
            })?;
        let t_s: Vec<f64> = chunk.t_us.iter().map(|&t| t as f64 / 1e6).collect();
        xdf.push_f32(eeg, &chunk.frames, &t_s)?;
        let mut texts = Vec::new();
        let mut stamps = Vec::new();
        // A source's own events (an LSL stream lost, back) are kept whatever the frames.
        for m in chunk
            .markers
            .iter()
            .filter(|m| chunk.t_us.last().is_none_or(|&l| m.t_us <= l))
        {
            texts.push(m.text.clone());
            stamps.push(m.t_us as f64 / 1e6);
        }
        for e in &events {
            let (t_us, text) = match *e {
                StreamEvent::Gap {
                    t_after_us,
                    missing,
                    ..
                } => {
                    summary.gaps += 1;
                    summary.missing_samples += missing;
                    (t_after_us, format!("gap: {missing} samples missing"))
                }
                StreamEvent::TimestampJump {
                    t_before_us,
                    t_after_us,
                } => {
                    summary.timestamp_jumps += 1;
                    (t_after_us, format!("timestamp jump from {t_before_us} us"))
                }
                StreamEvent::NonFinite { t_us, channel } => {
                    summary.non_finite += 1;
                    (t_us, format!("non-finite sample on channel {channel}"))
                }
                StreamEvent::RateDrift { measured_hz, .. } => {
                    summary.drift_reports += 1;
                    (last_us, format!("rate drift: {measured_hz:.3} Hz measured"))
                }
            };
            texts.push(text);
            stamps.push(t_us as f64 / 1e6);
        }
        summary.markers += texts.len() as u64;
        if !texts.is_empty() {
            xdf.push_strings(markers, &texts, &stamps)?;
        }
        if let (Some(&a), Some(&b)) = (chunk.t_us.first(), chunk.t_us.last()) {
            first_us.get_or_insert(a);
            last_us = b;
        }
        summary.samples += chunk.t_us.len() as u64;
    }
    if let Some(first) = first_us
        && summary.samples > 1
        && last_us > first
    {
        summary.measured_hz = Some((summary.samples - 1) as f64 / ((last_us - first) as f64 / 1e6));
    }
    xdf.finish()?;
    Ok(summary)
}

/// Why a `--source` / `eeg.source` could not be opened.
#[derive(Debug, Error)]
pub enum OpenError {
    #[error("source {spec:?}: {problem}")]
    Spec { spec: String, problem: String },
    #[error(transparent)]
    Source(#[from] SourceError),
    #[error(transparent)]
    Edf(#[from] crate::recording::edf::EdfError),
    #[error(transparent)]
    Npz(#[from] crate::recording::RecordingError),
}

/// Opens `sim`, `file:PATH` (an EDF/EDF+ file, or an .npz of trials) or `lsl:PROP=VALUE` as a
/// source. Replays run at `pace`; the simulator runs on its own virtual clock for `seconds`.
pub fn open_source(
    spec: &str,
    pace: super::replay::Pace,
    seconds: f64,
) -> Result<Box<dyn Source>, OpenError> {
    use super::replay::Replay;
    if spec == "sim" {
        let script = vec![super::sim::ScriptStep {
            start_s: 0.0,
            intent: super::sim::Intent::default(),
        }];
        return Ok(Box::new(super::sim::Simulator::new(
            super::sim::SimConfig::default(),
            script,
            Some(seconds),
            0,
        )));
    }
    if let Some(query) = spec.strip_prefix("lsl:") {
        let lsl = super::lsl::Lsl::load_default().map_err(|e| OpenError::Spec {
            spec: spec.to_owned(),
            problem: e.to_string(),
        })?;
        return Ok(Box::new(super::lsl_source::LslSource::open(
            lsl, query, 5.0,
        )?));
    }
    if let Some(path) = spec.strip_prefix("file:") {
        let path = Path::new(path);
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .unwrap_or_default()
            .to_ascii_lowercase();
        return match ext.as_str() {
            "edf" | "bdf" => Ok(Box::new(Replay::from_edf(
                &crate::recording::edf::read(path)?,
                0.1,
                0,
                pace,
            )?)),
            "npz" => Ok(Box::new(Replay::from_trials(
                &crate::recording::npz::read_trials(path)?,
                0.1,
                0,
                pace,
            )?)),
            _ => Err(OpenError::Spec {
                spec: spec.to_owned(),
                problem: format!(
                    "cannot replay .{ext} files (EDF+ .edf, BDF+ .bdf and trial .npz can be)"
                ),
            }),
        };
    }
    Err(OpenError::Spec {
        spec: spec.to_owned(),
        problem: "expected sim, file:PATH or lsl:PROP=VALUE".into(),
    })
}
