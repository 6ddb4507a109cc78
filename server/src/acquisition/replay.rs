//! Recorded EEG played back as if it were live: the same chunks, server-clock stamps and markers
//! a live source gives, at 1x real time or as fast as possible on a virtual clock, so live and
//! replayed sessions go through one code path.

use std::time::{Duration, Instant};

use thiserror::Error;

use crate::recording::TrialSet;
use crate::recording::edf::EdfRecording;
use crate::recording::units;

/// What a stream carries.
#[derive(Debug, Clone, PartialEq)]
pub struct StreamInfo {
    pub name: String,
    pub n_channels: usize,
    pub sfreq_hz: f64,
    pub ch_names: Vec<String>,
    /// The unit of each channel as the source states it (`n_channels` long; voltages in the
    /// XDF spelling, [`crate::recording::units::normalise`]), `""` where it states none: never
    /// guessed, so an exporter can refuse what it cannot scale.
    pub ch_units: Vec<String>,
}

/// An event inside a stream (an EDF+ annotation, a trial onset), on the server clock.
#[derive(Debug, Clone, PartialEq)]
pub struct Marker {
    pub t_us: i64,
    pub text: String,
}

/// Frames (frame-major `n_frames * n_channels`) with one server-clock stamp each, and the
/// markers that fall within them.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Chunk {
    pub frames: Vec<f32>,
    pub t_us: Vec<i64>,
    pub markers: Vec<Marker>,
    /// What happened to the source itself since the last chunk (a live stream lost or back,
    /// its clock measured).
    pub notes: Vec<SourceNote>,
}

/// Something a live source says about itself rather than about the EEG.
#[derive(Debug, Clone, PartialEq)]
pub enum SourceNote {
    /// The stream went away at `t_us` (server clock); chunks stay empty until it is back.
    Lost { t_us: i64 },
    /// The stream is back at `t_us` after `away_s` seconds (re-resolved and reopened).
    Back { t_us: i64, away_s: f64 },
    /// The source's clock was measured against the server clock at `at_server_us`:
    /// `source_minus_server_s` is the source clock (LSL's `local_clock`) minus the server
    /// clock, within ± `uncertainty_s`; `time_correction_s`, when known, is what liblsl adds to
    /// the remote outlet's stamps to put them on this machine's LSL clock.
    Clock {
        at_server_us: i64,
        source_minus_server_s: f64,
        uncertainty_s: f64,
        time_correction_s: Option<f64>,
    },
}

/// A source of EEG chunks: a live amplifier or a recording.
pub trait Source: Send {
    fn info(&self) -> &StreamInfo;
    /// The next chunk, waiting for it if the source is paced; `None` at the end of a recording.
    fn next_chunk(&mut self) -> Result<Option<Chunk>, SourceError>;
}

#[derive(Debug, Error, Clone, PartialEq)]
pub enum SourceError {
    #[error(
        "{path}: signal {label:?} runs at {got_hz} Hz but the others at {want_hz} Hz; replay needs one rate"
    )]
    MixedRates {
        path: String,
        label: String,
        got_hz: f64,
        want_hz: f64,
    },
    #[error("{what} holds no EEG samples to replay")]
    Empty { what: String },
    #[error("{file}: no class answers {intent} (classes: {classes})")]
    NoClass {
        file: String,
        intent: String,
        classes: String,
    },
    #[error("live stream {stream}: {detail}")]
    Live { stream: String, detail: String },
    #[error("chunk length must be positive (got {chunk_s} s)")]
    ChunkLength { chunk_s: f64 },
}

/// How fast a replay runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pace {
    /// Each chunk is released when its last frame is due, as an amplifier would send it.
    RealTime,
    /// No waiting: stamps follow the recording's own clock from the start time (virtual time).
    AsFastAsPossible,
}

/// Plays a recording back in chunks.
#[derive(Debug)]
pub struct Replay {
    info: StreamInfo,
    /// Frame-major samples of the whole recording.
    frames: Vec<f32>,
    markers: Vec<Marker>,
    next_frame: usize,
    next_marker: usize,
    chunk_frames: usize,
    t0_us: i64,
    pace: Pace,
    started: Option<Instant>,
}

impl Replay {
    /// `frames` frame-major; marker stamps relative to the first frame, µs.
    pub(crate) fn new(
        info: StreamInfo,
        frames: Vec<f32>,
        mut markers: Vec<Marker>,
        chunk_s: f64,
        t0_us: i64,
        pace: Pace,
    ) -> Result<Self, SourceError> {
        if chunk_s.is_nan() || chunk_s <= 0.0 {
            return Err(SourceError::ChunkLength { chunk_s });
        }
        if frames.is_empty() {
            return Err(SourceError::Empty {
                what: info.name.clone(),
            });
        }
        for m in &mut markers {
            m.t_us += t0_us;
        }
        markers.sort_by_key(|m| m.t_us);
        Ok(Self {
            chunk_frames: ((chunk_s * info.sfreq_hz).round() as usize).max(1),
            info,
            frames,
            markers,
            next_frame: 0,
            next_marker: 0,
            t0_us,
            pace,
            started: None,
        })
    }

    /// Every EEG signal of an EDF(+) recording (all at one rate), its annotations as markers.
    pub fn from_edf(
        rec: &EdfRecording,
        chunk_s: f64,
        t0_us: i64,
        pace: Pace,
    ) -> Result<Self, SourceError> {
        let signals: Vec<_> = rec
            .signals
            .iter()
            .enumerate()
            .filter(|(_, s)| !s.is_annotation())
            .collect();
        let path = rec.path.display().to_string();
        let Some(&(first, _)) = signals.first() else {
            return Err(SourceError::Empty { what: path });
        };
        let sfreq_hz = rec.sfreq_hz(first);
        for &(i, s) in &signals {
            if rec.sfreq_hz(i) != sfreq_hz {
                return Err(SourceError::MixedRates {
                    path,
                    label: s.label.clone(),
                    got_hz: rec.sfreq_hz(i),
                    want_hz: sfreq_hz,
                });
            }
        }
        let n_frames = signals[0].1.samples.len();
        let n_channels = signals.len();
        let mut frames = vec![0.0; n_frames * n_channels];
        for (c, (_, s)) in signals.iter().enumerate() {
            for (t, &v) in s.samples.iter().enumerate() {
                frames[t * n_channels + c] = v as f32;
            }
        }
        let markers = rec
            .annotations
            .iter()
            .map(|a| Marker {
                t_us: (a.onset_s * 1e6).round() as i64,
                text: a.text.clone(),
            })
            .collect();
        let info = StreamInfo {
            name: path,
            n_channels,
            sfreq_hz,
            ch_names: signals.iter().map(|(_, s)| s.label.clone()).collect(),
            // The samples are in the file's physical units, each signal's own.
            ch_units: signals
                .iter()
                .map(|(_, s)| units::normalise(&s.physical_dimension))
                .collect(),
        };
        Self::new(info, frames, markers, chunk_s, t0_us, pace)
    }

    /// The trials of an .npz epoch file back to back, each onset marked `trial <class name>`.
    pub fn from_trials(
        set: &TrialSet,
        chunk_s: f64,
        t0_us: i64,
        pace: Pace,
    ) -> Result<Self, SourceError> {
        let (n_ch, n_s) = (set.n_channels, set.n_samples);
        let mut frames = vec![0.0; set.n_trials * n_s * n_ch];
        let mut markers = Vec::with_capacity(set.n_trials);
        for trial in 0..set.n_trials {
            let x = set.trial(trial);
            for c in 0..n_ch {
                for s in 0..n_s {
                    frames[(trial * n_s + s) * n_ch + c] = x[c * n_s + s];
                }
            }
            markers.push(Marker {
                t_us: ((trial * n_s) as f64 * 1e6 / set.sfreq_hz).round() as i64,
                text: format!("trial {}", set.class_names[set.labels[trial]]),
            });
        }
        let info = StreamInfo {
            name: set.source.display().to_string(),
            n_channels: n_ch,
            sfreq_hz: set.sfreq_hz,
            ch_names: set.ch_names.clone(),
            ch_units: units::uniform(&set.unit(), n_ch),
        };
        Self::new(info, frames, markers, chunk_s, t0_us, pace)
    }

    fn n_frames(&self) -> usize {
        self.frames.len() / self.info.n_channels
    }

    fn stamp(&self, frame: usize) -> i64 {
        self.t0_us + (frame as f64 * 1e6 / self.info.sfreq_hz).round() as i64
    }
}

impl Source for Replay {
    fn info(&self) -> &StreamInfo {
        &self.info
    }

    fn next_chunk(&mut self) -> Result<Option<Chunk>, SourceError> {
        let start = self.next_frame;
        if start >= self.n_frames() {
            return Ok(None);
        }
        let end = (start + self.chunk_frames).min(self.n_frames());
        if self.pace == Pace::RealTime {
            // An amplifier sends a chunk once its last frame has been sampled.
            let began = *self.started.get_or_insert_with(Instant::now);
            let due = Duration::from_secs_f64(end as f64 / self.info.sfreq_hz);
            if let Some(wait) = due.checked_sub(began.elapsed()) {
                std::thread::sleep(wait);
            }
        }
        let t_us: Vec<i64> = (start..end).map(|f| self.stamp(f)).collect();
        let end_us = if end < self.n_frames() {
            self.stamp(end)
        } else {
            i64::MAX
        };
        let mut markers = Vec::new();
        while let Some(m) = self
            .markers
            .get(self.next_marker)
            .filter(|m| m.t_us < end_us)
        {
            markers.push(m.clone());
            self.next_marker += 1;
        }
        let n_ch = self.info.n_channels;
        self.next_frame = end;
        Ok(Some(Chunk {
            frames: self.frames[start * n_ch..end * n_ch].to_vec(),
            t_us,
            markers,
            notes: Vec::new(),
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn two_trials() -> TrialSet {
        TrialSet {
            source: "mem.npz".into(),
            // 2 trials x 2 channels x 3 samples, value = trial*100 + channel*10 + sample.
            x: (0..2)
                .flat_map(|t| {
                    (0..2).flat_map(move |c| (0..3).map(move |s| (t * 100 + c * 10 + s) as f32))
                })
                .collect(),
            n_trials: 2,
            n_channels: 2,
            n_samples: 3,
            labels: vec![1, 0],
            sfreq_hz: 100.0,
            freqs_hz: vec![],
            ch_names: vec!["C3".into(), "C4".into()],
            class_names: vec!["left".into(), "right".into()],
            blocks: vec![0, 0],
            kind: "mi".into(),
            meta: serde_json::Map::new(),
        }
    }

    #[test]
    fn trial_units_come_from_the_npz_metadata_and_are_never_guessed() {
        let units = |meta: serde_json::Value| {
            let mut set = two_trials();
            set.meta = meta.as_object().cloned().unwrap_or_default();
            Replay::from_trials(&set, 0.04, 0, Pace::AsFastAsPossible)
                .map(|r| r.info().ch_units.clone())
                .unwrap_or_default()
        };
        assert_eq!(units(serde_json::json!({"units": "V"})), ["volts", "volts"]);
        assert_eq!(units(serde_json::json!({"units": "uV"})), ["microvolts"; 2]);
        // A note instead of a unit stays what it is (no consumer reads it as a voltage).
        let note = "file units (amplitude scale unknown, see PROVENANCE)";
        assert_eq!(units(serde_json::json!({ "units": note })), [note; 2]);
        assert_eq!(units(serde_json::json!({})), ["", ""]);
    }

    #[test]
    fn trials_play_back_to_back_with_onset_markers() {
        let mut replay =
            Replay::from_trials(&two_trials(), 0.04, 1_000, Pace::AsFastAsPossible).unwrap();
        let a = replay.next_chunk().unwrap().unwrap();
        assert_eq!(
            a.frames,
            vec![0.0, 10.0, 1.0, 11.0, 2.0, 12.0, 100.0, 110.0]
        );
        assert_eq!(a.t_us, vec![1_000, 11_000, 21_000, 31_000]);
        assert_eq!(
            a.markers,
            vec![
                Marker {
                    t_us: 1_000,
                    text: "trial right".into()
                },
                Marker {
                    t_us: 31_000,
                    text: "trial left".into()
                }
            ]
        );
        let b = replay.next_chunk().unwrap().unwrap();
        assert_eq!(b.t_us, vec![41_000, 51_000]);
        assert!(b.markers.is_empty());
        assert_eq!(replay.next_chunk(), Ok(None));
    }

    #[test]
    fn bad_replays_are_named() {
        assert_eq!(
            Replay::from_trials(&two_trials(), 0.0, 0, Pace::RealTime).unwrap_err(),
            SourceError::ChunkLength { chunk_s: 0.0 }
        );
        let mut empty = two_trials();
        empty.n_trials = 0;
        empty.x.clear();
        assert!(matches!(
            Replay::from_trials(&empty, 0.1, 0, Pace::RealTime),
            Err(SourceError::Empty { .. })
        ));
    }
}
