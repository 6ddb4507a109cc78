//! Calibrated decoders of one participant: fitted from a calibration run's trial windows on
//! the live EEG, checked by 4-fold cross-validation (MI, SSVEP TRCA) or class margin (EMG), and
//! stored as JSON so a later session reuses them.

use std::path::{Path, PathBuf};

use noir_decode::emg::FittedClench;
use noir_decode::mi::{self, FittedMi, MiConfig, MiMethod};
use noir_decode::{FittedTrca, FoldError, TrcaConfig, TrcaError, channels, folds};
use noir_protocol::stimulus::MiCue;
use serde::{Deserialize, Serialize};

use crate::config::SsvepMethod;
use crate::live::ssvep::{FlickerEeg, Trca};
use crate::live::{EegStream, EegWindow};
use crate::stimulus::TrialWindow;

/// Folds of the MI cross-validation (the 4).
pub const CV_FOLDS: usize = 4;

/// An MI model with what it was fitted on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MiModel {
    /// The classes, in the model's class order.
    pub classes: Vec<MiCue>,
    /// Channel names the model reads, in order.
    pub channels: Vec<String>,
    pub model: FittedMi,
    /// 4-fold cross-validated accuracy on the calibration trials.
    pub cv_accuracy: f64,
    pub n_trials: usize,
    pub window_s: f64,
}

/// A TRCA model from the SSVEP calibration, with what it was fitted on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SsvepModel {
    /// `[session] freqs_hz` at calibration, in the model's class order.
    pub freqs_hz: Vec<f64>,
    /// What the page presented for each of them (a display's refresh rounds some), Hz.
    pub presented_hz: Vec<f64>,
    /// Channel names the model reads, in order.
    pub channels: Vec<String>,
    pub model: FittedTrca,
    /// 4-fold cross-validated accuracy of plain TRCA and of ensemble TRCA.
    pub cv_accuracy_trca: f64,
    pub cv_accuracy_etrca: f64,
    pub n_trials: usize,
    /// Length of each trial's window (after the visual latency), s.
    pub window_s: f64,
}

impl SsvepModel {
    /// The decoder `method` asks for (`None`: CCA, no model).
    pub fn decoder(&self, method: SsvepMethod) -> Option<Trca<'_>> {
        method.is_calibrated().then_some(Trca {
            model: &self.model,
            presented_hz: &self.presented_hz,
            channels: &self.channels,
            ensemble: method == SsvepMethod::Etrca,
        })
    }

    /// Cross-validated accuracy of `method` (`None` for CCA).
    pub fn cv_accuracy(&self, method: SsvepMethod) -> Option<f64> {
        match method {
            SsvepMethod::Cca => None,
            SsvepMethod::Trca => Some(self.cv_accuracy_trca),
            SsvepMethod::Etrca => Some(self.cv_accuracy_etrca),
        }
    }

    /// The accuracy the dashboard shows for `method`: its own, plain TRCA's for CCA (which
    /// does not use the model).
    pub fn shown_accuracy(&self, method: SsvepMethod) -> f64 {
        self.cv_accuracy(method).unwrap_or(self.cv_accuracy_trca)
    }

    /// Calibrated on these frequencies, in this order (else the classes mean other targets).
    pub fn fits(&self, freqs_hz: &[f64]) -> bool {
        self.freqs_hz == freqs_hz
    }
}

/// A clench detector with its calibration margin.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EmgModel {
    pub model: FittedClench,
    /// Smallest clench score over the largest rest score (above 1: separable).
    pub margin: f64,
}

/// Why a calibration gave no model.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    #[error("no EEG stream is open")]
    NoStream,
    #[error("the EEG has none of the channels {wanted:?}: {reason}")]
    Channels { wanted: Vec<String>, reason: String },
    #[error("trial {index} ({label}): the EEG does not cover it: {reason}")]
    Window {
        index: usize,
        label: String,
        reason: String,
    },
    #[error("trial {index}: label {label:?} is not one of the run's classes")]
    Label { index: usize, label: String },
    // The decoder's message is part of this one (not a source), so every display of the
    // error says it once.
    #[error("MI: {0}")]
    Mi(mi::MiError),
    #[error("EMG: {0}")]
    Emg(noir_decode::emg::EmgError),
    #[error("TRCA: {0}")]
    Trca(TrcaError),
    #[error("SSVEP cross-validation: {0}")]
    Folds(FoldError),
    #[error("SSVEP trial {index}: {reason}")]
    SsvepTrial { index: usize, reason: String },
    #[error("{path}: {reason}")]
    File { path: PathBuf, reason: String },
}

impl From<TrcaError> for CalibrationError {
    fn from(e: TrcaError) -> Self {
        Self::Trca(e)
    }
}

impl From<mi::MiError> for CalibrationError {
    fn from(e: mi::MiError) -> Self {
        Self::Mi(e)
    }
}

impl From<noir_decode::emg::EmgError> for CalibrationError {
    fn from(e: noir_decode::emg::EmgError) -> Self {
        Self::Emg(e)
    }
}

/// Channel-major samples of `picked` channels of a window.
pub fn pick_rows(window: &EegWindow, picked: &[usize]) -> Vec<f64> {
    let n = window.n_samples();
    picked
        .iter()
        .flat_map(|&c| window.data[c * n..(c + 1) * n].iter().copied())
        .collect()
}

/// Wait (up to `timeout`) until the ring holds EEG up to `end_us`: the simulator holds its
/// chunks back until the page's frame log has arrived.
pub async fn wait_for_eeg(eeg: &EegStream, end_us: i64, timeout: std::time::Duration) {
    let deadline = tokio::time::Instant::now() + timeout;
    while eeg.span_us().is_none_or(|(_, newest)| newest < end_us)
        && tokio::time::Instant::now() < deadline
    {
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
}

/// A calibration trial: its window as the run planned it, and the EEG of it (taken from the
/// ring while the run played: the ring holds only the last seconds).
pub type Trial = (TrialWindow, Result<EegWindow, String>);

fn trial_eeg(index: usize, trial: &Trial) -> Result<&EegWindow, CalibrationError> {
    trial.1.as_ref().map_err(|reason| CalibrationError::Window {
        index,
        label: trial.0.label.clone(),
        reason: reason.clone(),
    })
}

/// Fit the MI decoder on a completed MI calibration run's trials.
pub fn fit_mi(
    trials: &[Trial],
    classes: &[MiCue],
    mi_channels: &[String],
    method: MiMethod,
) -> Result<MiModel, CalibrationError> {
    let mut data = Vec::new();
    let mut labels = Vec::new();
    let mut window_s = 0.0;
    let mut layout: Option<(Vec<usize>, Vec<String>, f64)> = None;
    for (index, trial) in trials.iter().enumerate() {
        let w = &trial.0;
        if w.invalidated.is_some() {
            continue;
        }
        let label = classes
            .iter()
            .position(|c| c.label() == w.label)
            .ok_or_else(|| CalibrationError::Label {
                index,
                label: w.label.clone(),
            })?;
        let eeg = trial_eeg(index, trial)?;
        if layout.is_none() {
            let wanted: Vec<&str> = mi_channels.iter().map(String::as_str).collect();
            let picked = channels::pick_any(&eeg.ch_names, &wanted).map_err(|e| {
                CalibrationError::Channels {
                    wanted: mi_channels.to_vec(),
                    reason: e.to_string(),
                }
            })?;
            let names = picked.iter().map(|&c| eeg.ch_names[c].clone()).collect();
            layout = Some((picked, names, eeg.sfreq_hz));
        }
        let Some((picked, _, _)) = &layout else {
            continue;
        };
        window_s = (w.end_server_us - w.start_server_us) as f64 * 1e-6;
        data.push(pick_rows(eeg, picked));
        labels.push(label);
    }
    let Some((picked, names, sfreq_hz)) = layout else {
        return Err(CalibrationError::NoStream);
    };
    let config = MiConfig::new(method, sfreq_hz);
    let refs: Vec<&[f64]> = data.iter().map(Vec::as_slice).collect();
    let cv = mi::cross_validate(&config, &refs, &labels, picked.len(), CV_FOLDS)?;
    let model = FittedMi::fit(&config, &refs, &labels, picked.len())?;
    Ok(MiModel {
        classes: classes.to_vec(),
        channels: names,
        model,
        cv_accuracy: cv.accuracy,
        n_trials: data.len(),
        window_s,
    })
}

/// Fit TRCA on SSVEP calibration trials (`(class, EEG)`, class indexing `freqs_hz` and
/// `presented_hz`) and cross-validate plain and ensemble TRCA over 4 folds. Trials are cut to
/// the shortest (flickers end on a frame, so lengths differ by a sample or so).
pub fn fit_ssvep(
    trials: &[(usize, FlickerEeg)],
    freqs_hz: &[f64],
    presented_hz: &[f64],
    line_hz: Option<f64>,
) -> Result<SsvepModel, CalibrationError> {
    let Some((_, first)) = trials.first() else {
        return Err(CalibrationError::NoStream);
    };
    let n_samples = trials.iter().map(|(_, x)| x.n_samples).min().unwrap_or(0);
    let n_channels = first.channels.len();
    let mut data = Vec::with_capacity(trials.len());
    let mut labels = Vec::with_capacity(trials.len());
    for (index, (class, x)) in trials.iter().enumerate() {
        if x.channels != first.channels || x.sfreq_hz != first.sfreq_hz {
            return Err(CalibrationError::SsvepTrial {
                index,
                reason: format!(
                    "channels {:?} at {} Hz, the first trial's {:?} at {} Hz",
                    x.channels, x.sfreq_hz, first.channels, first.sfreq_hz
                ),
            });
        }
        if *class >= freqs_hz.len() || *class >= presented_hz.len() {
            return Err(CalibrationError::SsvepTrial {
                index,
                reason: format!("class {class} has no frequency ({freqs_hz:?} Hz)"),
            });
        }
        let cut: Vec<f64> = x
            .data
            .chunks(x.n_samples.max(1))
            .flat_map(|channel| channel[..n_samples].iter().copied())
            .collect();
        data.push(cut);
        labels.push(*class);
    }
    let config = TrcaConfig {
        sfreq_hz: first.sfreq_hz,
        line_hz,
        notch_q: crate::eval::ssvep::NOTCH_Q,
    };
    let refs: Vec<&[f64]> = data.iter().map(Vec::as_slice).collect();
    let fold_of = folds::assign(&labels, CV_FOLDS).map_err(CalibrationError::Folds)?;
    let mut accuracy = [0.0; 2];
    for (ensemble, acc) in [false, true].into_iter().zip(&mut accuracy) {
        let cv = folds::out_of_fold(
            &labels,
            &fold_of,
            CV_FOLDS,
            |_, train| {
                let trials: Vec<&[f64]> = train.iter().map(|&i| refs[i]).collect();
                let labels: Vec<usize> = train.iter().map(|&i| labels[i]).collect();
                FittedTrca::fit(config.clone(), &trials, &labels, n_channels, n_samples)
            },
            |model, trial| {
                let scores = model.scores(refs[trial], ensemble)?;
                Ok(crate::eval::argmax(&scores))
            },
        )?;
        *acc = cv.accuracy;
    }
    let model = FittedTrca::fit(config, &refs, &labels, n_channels, n_samples)?;
    Ok(SsvepModel {
        freqs_hz: freqs_hz.to_vec(),
        presented_hz: presented_hz.to_vec(),
        channels: first.channels.clone(),
        model,
        cv_accuracy_trca: accuracy[0],
        cv_accuracy_etrca: accuracy[1],
        n_trials: data.len(),
        window_s: n_samples as f64 / first.sfreq_hz,
    })
}

/// Fit the clench detector on a completed EMG calibration run's windows (every channel: jaw
/// EMG is broadband and reaches the whole cap, strongest at temporal and frontal sites).
pub fn fit_emg(trials: &[Trial]) -> Result<EmgModel, CalibrationError> {
    let mut rest = Vec::new();
    let mut clench = Vec::new();
    let mut n_channels = 0;
    for (index, trial) in trials.iter().enumerate() {
        let eeg = trial_eeg(index, trial)?;
        n_channels = eeg.n_channels();
        match trial.0.label.as_str() {
            "rest" => rest.push(eeg.data.as_slice()),
            "clench" => clench.push(eeg.data.as_slice()),
            other => {
                return Err(CalibrationError::Label {
                    index,
                    label: other.to_owned(),
                });
            }
        }
    }
    let model = FittedClench::fit(&rest, &clench, n_channels)?;
    Ok(EmgModel {
        margin: model.margin_ratio(),
        model,
    })
}

/// The stored models of one participant: `DIR/PARTICIPANT/mi.json` (4-class MI), `mi2.json`
/// (the cursor's 2-class MI), `emg.json` and `ssvep.json` (TRCA, when calibrated).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Models {
    pub mi: Option<MiModel>,
    /// Left vs right hand, for the cursor's 2-way steps (without it the cursor reads those two
    /// classes of `mi`).
    pub mi2: Option<MiModel>,
    pub emg: Option<EmgModel>,
    /// The what-stage's TRCA (only `[session] ssvep_method = "trca" | "etrca"` calibrates it).
    pub ssvep: Option<SsvepModel>,
}

const SSVEP_FILE: &str = "ssvep.json";
const MI_FILE: &str = "mi.json";
const MI2_FILE: &str = "mi2.json";
const EMG_FILE: &str = "emg.json";

fn participant_dir(dir: &Path, participant: &str) -> PathBuf {
    dir.join(participant)
}

impl Models {
    /// Whatever is stored for `participant` (a missing file is no model; a broken one an error).
    pub fn load(dir: &Path, participant: &str) -> Result<Models, CalibrationError> {
        let base = participant_dir(dir, participant);
        fn read<T: serde::de::DeserializeOwned>(
            path: PathBuf,
        ) -> Result<Option<T>, CalibrationError> {
            match std::fs::read_to_string(&path) {
                Ok(text) => {
                    serde_json::from_str(&text)
                        .map(Some)
                        .map_err(|e| CalibrationError::File {
                            reason: format!("line {}, column {}: {e}", e.line(), e.column()),
                            path,
                        })
                }
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
                Err(e) => Err(CalibrationError::File {
                    path,
                    reason: e.to_string(),
                }),
            }
        }
        let read_mi = |name: &str| -> Result<Option<MiModel>, CalibrationError> {
            let mi: Option<MiModel> = read(base.join(name))?;
            if let Some(m) = &mi {
                m.model.check_version()?;
            }
            Ok(mi)
        };
        let mi = read_mi(MI_FILE)?;
        let mi2 = read_mi(MI2_FILE)?;
        let emg: Option<EmgModel> = read(base.join(EMG_FILE))?;
        if let Some(m) = &emg {
            m.model.check_version()?;
        }
        let ssvep: Option<SsvepModel> = read(base.join(SSVEP_FILE))?;
        if let Some(m) = &ssvep {
            m.model.check_version()?;
        }
        Ok(Models {
            mi,
            mi2,
            emg,
            ssvep,
        })
    }

    /// Store the models there are (each written to a temporary file first, so a crash never
    /// leaves half).
    pub fn save(&self, dir: &Path, participant: &str) -> Result<(), CalibrationError> {
        let base = participant_dir(dir, participant);
        let fail = |path: &Path, e: &dyn std::fmt::Display| CalibrationError::File {
            path: path.to_owned(),
            reason: e.to_string(),
        };
        std::fs::create_dir_all(&base).map_err(|e| fail(&base, &e))?;
        let write = |name: &str, json: Result<String, serde_json::Error>| {
            let path = base.join(name);
            let tmp = base.join(format!("{name}.tmp"));
            let json = json.map_err(|e| fail(&path, &e))?;
            std::fs::write(&tmp, json).map_err(|e| fail(&tmp, &e))?;
            std::fs::rename(&tmp, &path).map_err(|e| fail(&path, &e))
        };
        for (name, mi) in [(MI_FILE, &self.mi), (MI2_FILE, &self.mi2)] {
            if let Some(mi) = mi {
                write(name, serde_json::to_string_pretty(mi))?;
            }
        }
        if let Some(emg) = &self.emg {
            write(EMG_FILE, serde_json::to_string_pretty(emg))?;
        }
        if let Some(ssvep) = &self.ssvep {
            write(SSVEP_FILE, serde_json::to_string_pretty(ssvep))?;
        }
        Ok(())
    }
}
