//! Recorded EEG on disk: the trial layout `noir eval` reads ([`npz`]), the EDF(+) reader
//! ([`edf`]), and converters from the public datasets' own files into that layout ([`convert`]).

pub mod bids;
pub mod convert;
pub mod edf;
pub mod edf_write;
pub mod npz;
pub mod units;
pub mod xdf;
pub mod xml;

use std::path::{Path, PathBuf};

use thiserror::Error;

pub use edf::{EdfError, EdfRecording};
pub use npz::{read_trials, write_trials};

/// Labelled trials of one recording, as in the `.npz` layout of `shared/data/eeg/npz`.
///
/// Invariants (checked by [`npz::read_trials`] and [`TrialSet::validate`]): `x` holds
/// `n_trials * n_channels * n_samples` finite values, `labels`, `blocks` are `n_trials` long,
/// every label is `< class_names.len()`, `ch_names` is `n_channels` long, `sfreq_hz > 0`.
#[derive(Debug, Clone, PartialEq)]
pub struct TrialSet {
    /// Where the trials were read from (used in error messages and reports).
    pub source: PathBuf,
    /// `(n_trials, n_channels, n_samples)`, C order: trial-major, then channel-major.
    pub x: Vec<f32>,
    pub n_trials: usize,
    pub n_channels: usize,
    pub n_samples: usize,
    /// Class index of every trial.
    pub labels: Vec<usize>,
    pub sfreq_hz: f64,
    /// Stimulus frequency of each class, Hz (SSVEP); empty for motor imagery.
    pub freqs_hz: Vec<f64>,
    pub ch_names: Vec<String>,
    pub class_names: Vec<String>,
    /// Occurrence index of each trial within its class.
    pub blocks: Vec<i64>,
    /// `"ssvep"`, `"mi"`, `"ssvep_rest"`, ...
    pub kind: String,
    /// The free-form `meta` JSON object (source, window, `line_freq`, units).
    pub meta: serde_json::Map<String, serde_json::Value>,
}

impl TrialSet {
    /// One trial, `(n_channels, n_samples)` channel-major.
    pub fn trial(&self, trial: usize) -> &[f32] {
        let len = self.n_channels * self.n_samples;
        &self.x[trial * len..(trial + 1) * len]
    }

    /// Samples `[start, start + len)` of the given channels of one trial, `(channels.len(), len)`
    /// channel-major, as f64. The caller keeps `start + len <= n_samples`.
    pub fn window(&self, trial: usize, channels: &[usize], start: usize, len: usize) -> Vec<f64> {
        let x = self.trial(trial);
        let mut out = Vec::with_capacity(channels.len() * len);
        for &c in channels {
            let row = &x[c * self.n_samples..(c + 1) * self.n_samples];
            out.extend(row[start..start + len].iter().map(|&v| f64::from(v)));
        }
        out
    }

    pub fn n_classes(&self) -> usize {
        self.class_names.len()
    }

    /// The unit of the samples from `meta.units` ([`units::normalise`]d: `V` reads as
    /// `volts`); `""` when the metadata states none. A free-text note (`"file units (amplitude
    /// scale unknown)"`) is kept as stated, which no consumer takes for a voltage.
    pub fn unit(&self) -> String {
        self.meta
            .get("units")
            .and_then(serde_json::Value::as_str)
            .map(units::normalise)
            .unwrap_or_default()
    }

    /// Mains frequency from `meta.line_freq`, if the recording states one.
    pub fn line_freq_hz(&self) -> Option<f64> {
        self.meta
            .get("line_freq")
            .and_then(serde_json::Value::as_f64)
    }

    /// Check the invariants listed on the type; errors name the field and where it is wrong.
    pub fn validate(&self) -> Result<(), RecordingError> {
        let bad = |field: &str, detail: String| RecordingError::Field {
            path: self.source.clone(),
            field: field.to_owned(),
            detail,
        };
        let n_values = self.n_trials * self.n_channels * self.n_samples;
        if self.x.len() != n_values {
            return Err(bad(
                "X",
                format!(
                    "holds {} values, not {} trials x {} channels x {} samples",
                    self.x.len(),
                    self.n_trials,
                    self.n_channels,
                    self.n_samples
                ),
            ));
        }
        if let Some((i, &value)) = self.x.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            let per_trial = self.n_channels * self.n_samples;
            return Err(RecordingError::NotFinite {
                path: self.source.clone(),
                trial: i / per_trial,
                channel: (i % per_trial) / self.n_samples,
                sample: i % self.n_samples,
                value,
            });
        }
        if self.labels.len() != self.n_trials {
            return Err(bad(
                "y",
                format!(
                    "has {} labels but X has {} trials",
                    self.labels.len(),
                    self.n_trials
                ),
            ));
        }
        if let Some((trial, &label)) = self
            .labels
            .iter()
            .enumerate()
            .find(|(_, l)| **l >= self.class_names.len())
        {
            return Err(bad(
                "y",
                format!(
                    "trial {trial} has class {label}, but there are {} class_names",
                    self.class_names.len()
                ),
            ));
        }
        if self.blocks.len() != self.n_trials {
            return Err(bad(
                "blocks",
                format!(
                    "has {} entries but X has {} trials",
                    self.blocks.len(),
                    self.n_trials
                ),
            ));
        }
        if self.ch_names.len() != self.n_channels {
            return Err(bad(
                "ch_names",
                format!(
                    "has {} names but X has {} channels",
                    self.ch_names.len(),
                    self.n_channels
                ),
            ));
        }
        if !(self.sfreq_hz.is_finite() && self.sfreq_hz > 0.0) {
            return Err(bad(
                "fs",
                format!("is {}; it must be a positive rate in Hz", self.sfreq_hz),
            ));
        }
        if let Some((i, f)) = self
            .freqs_hz
            .iter()
            .enumerate()
            .find(|(_, f)| !(f.is_finite() && **f > 0.0))
        {
            return Err(bad(
                "freqs",
                format!("entry {i} is {f}; frequencies are > 0 Hz"),
            ));
        }
        Ok(())
    }
}

/// Why recorded trials could not be read, written or converted. Every variant names the file.
#[derive(Debug, Error)]
pub enum RecordingError {
    #[error("{}: {cause}", path.display())]
    Io {
        path: PathBuf,
        cause: std::io::Error,
    },
    #[error("{}: not a readable .npz (zip) archive: {cause}", path.display())]
    Zip {
        path: PathBuf,
        cause: zip::result::ZipError,
    },
    #[error("{}: field `{field}` is missing (the archive holds: {present})", path.display())]
    MissingField {
        path: PathBuf,
        field: String,
        present: String,
    },
    #[error("{}: field `{field}` {detail}", path.display())]
    Field {
        path: PathBuf,
        field: String,
        detail: String,
    },
    #[error(
        "{}: field `X`: trial {trial}, channel {channel}, sample {sample} is {value}; every sample must be finite",
        path.display()
    )]
    NotFinite {
        path: PathBuf,
        trial: usize,
        channel: usize,
        sample: usize,
        value: f32,
    },
    #[error(transparent)]
    Edf(#[from] EdfError),
    #[error("{}: {detail}", path.display())]
    Layout { path: PathBuf, detail: String },
}

impl RecordingError {
    pub(crate) fn io(path: &Path, cause: std::io::Error) -> Self {
        Self::Io {
            path: path.to_owned(),
            cause,
        }
    }
}
