//! The live SSVEP decoder: when a flicker run ends, CCA (the paper's decoder) over the EEG
//! recorded while it was on screen ranks its targets by canonical correlation (or, with a
//! participant's SSVEP calibration, TRCA by template correlation: [`decode_with`]). The result goes
//! into the session's recording (stream `noir-ssvep`) and onto the dashboard's log. While a
//! flicker runs, [`EarlyStop`] says whether its EEG so far already decides (dynamic stopping).
//!
//! The session loop (what / how / where) will call [`decode`] itself; until then every
//! completed flicker is decoded, so a lab sees from the first flicker whether the cap works.

use std::sync::{Arc, Weak};
use std::time::{Duration, Instant};

use noir_decode::FittedTrca;
use noir_decode::channels;
use noir_decode::ssvep::{CcaConfig, CcaPlan};
use noir_decode::stopping::{Decision, FittedStopping, Stopper, StoppingSchedule};
use noir_protocol::LogLevel;
use serde::Serialize;

use super::eeg::EegStream;
use super::recorder::Recorder;
use crate::hub::Hub;

/// Stream of the session's XDF that holds the decoder's outputs.
pub const SSVEP_STREAM: &str = "noir-ssvep";

/// The visual pathway's delay: the window starts this long after the flicker's first frame.
pub const LATENCY_S: f64 = 0.14;

/// Shortest window worth decoding, s.
const MIN_WINDOW_S: f64 = 1.0;

/// How long to wait for the ring to hold the flicker's end (the simulator holds chunks back
/// until the page's frame log has arrived).
const WAIT_FOR_DATA: Duration = Duration::from_secs(3);

/// A flicker to decode: when it was on screen and at which presented frequencies.
#[derive(Debug, Clone, PartialEq)]
pub struct FlickerWindow {
    pub run_id: u64,
    pub onset_us: i64,
    pub end_us: i64,
    /// Presented frequency of each target, in target order.
    pub freqs_hz: Vec<f64>,
}

/// The decoder's answer.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SsvepDecision {
    pub decoder: &'static str,
    pub run_id: u64,
    pub window_start_us: i64,
    pub window_s: f64,
    pub freqs_hz: Vec<f64>,
    /// Canonical (CCA) or template (TRCA) correlation per target, in target order.
    pub rho: Vec<f64>,
    /// Targets best first.
    pub ranked: Vec<usize>,
    pub channels: Vec<String>,
}

/// Why a flicker could not be decoded.
#[derive(Debug, thiserror::Error)]
pub enum SsvepError {
    #[error("no EEG stream")]
    NoStream,
    #[error(
        "the flicker lasted {window_s:.2} s; at least {MIN_WINDOW_S} s after the latency is needed"
    )]
    TooShort { window_s: f64 },
    #[error("the EEG has none of the SSVEP channels {wanted:?}: {reason}")]
    Channels { wanted: Vec<String>, reason: String },
    #[error("the EEG does not cover the flicker: {reason}")]
    Window { reason: String },
    #[error("CCA: {reason}")]
    Cca { reason: String },
    #[error("TRCA: {reason}")]
    Trca { reason: String },
}

/// Parse a completed flicker run from its recorded JSON (`StimulusLog` run), if it is one.
pub fn completed_flicker(run: &serde_json::Value) -> Option<FlickerWindow> {
    if run["kind"]["run"] != "flicker" || run["outcome"]["outcome"] != "completed" {
        return None;
    }
    let flicker = &run["flicker"];
    let freqs_hz = flicker["planned"]
        .as_array()?
        .iter()
        .map(|p| p["presented_hz"].as_f64())
        .collect::<Option<Vec<f64>>>()?;
    Some(FlickerWindow {
        run_id: run["run_id"].as_u64()?,
        onset_us: flicker["onset_server_us"].as_i64()?,
        end_us: flicker["end_server_us"].as_i64()?,
        freqs_hz,
    })
}

/// A flicker's EEG from one visual latency after its first frame to its end, on the picked
/// channels, channel-major.
#[derive(Debug, Clone, PartialEq)]
pub struct FlickerEeg {
    pub start_us: i64,
    pub window_s: f64,
    pub sfreq_hz: f64,
    /// Names of the picked channels, in `data`'s order.
    pub channels: Vec<String>,
    pub n_samples: usize,
    /// `(channels, n_samples)`, channel-major.
    pub data: Vec<f64>,
}

/// Which channels a window is read from.
#[derive(Debug, Clone, Copy)]
pub enum Channels<'a> {
    /// These sites, the occipital ones when none of them are there (CCA, calibration).
    AnyOf(&'a [String]),
    /// Exactly these, every one (a fitted model's).
    All(&'a [String]),
}

/// The EEG of `flicker` (see [`FlickerEeg`]).
pub fn flicker_eeg(
    eeg: &EegStream,
    flicker: &FlickerWindow,
    channels: Channels<'_>,
) -> Result<FlickerEeg, SsvepError> {
    let info = eeg.info().ok_or(SsvepError::NoStream)?;
    let start_us = flicker.onset_us + (LATENCY_S * 1e6) as i64;
    let window_s = (flicker.end_us - start_us) as f64 * 1e-6;
    if window_s < MIN_WINDOW_S {
        return Err(SsvepError::TooShort { window_s });
    }
    let (names, exact) = match channels {
        Channels::AnyOf(names) => (names, false),
        Channels::All(names) => (names, true),
    };
    let wanted: Vec<&str> = names.iter().map(String::as_str).collect();
    let picked = if exact {
        channels::pick(&info.ch_names, &wanted)
    } else {
        channels::pick_any(&info.ch_names, &wanted)
            .or_else(|_| channels::pick_any(&info.ch_names, channels::OCCIPITAL))
    }
    .map_err(|e| SsvepError::Channels {
        wanted: names.to_vec(),
        reason: e.to_string(),
    })?;
    let window = eeg
        .window(start_us, window_s)
        .map_err(|e| SsvepError::Window {
            reason: e.to_string(),
        })?;
    let n = window.data.len() / info.ch_names.len().max(1);
    let data: Vec<f64> = picked
        .iter()
        .flat_map(|&c| window.data[c * n..(c + 1) * n].iter().copied())
        .collect();
    Ok(FlickerEeg {
        start_us,
        window_s,
        sfreq_hz: info.sfreq_hz,
        channels: picked.iter().map(|&c| info.ch_names[c].clone()).collect(),
        n_samples: n,
        data,
    })
}

/// A participant's calibrated TRCA decoder (`session::models::SsvepModel::decoder`).
#[derive(Debug, Clone, Copy)]
pub struct Trca<'a> {
    pub model: &'a FittedTrca,
    /// Presented frequency of each of the model's classes, Hz.
    pub presented_hz: &'a [f64],
    /// The channels the model reads, in its order.
    pub channels: &'a [String],
    /// Ensemble TRCA (every class's filter) rather than each class's own.
    pub ensemble: bool,
}

/// A flicker frequency and a calibrated class are the same when this close, Hz (both are what
/// the page presented, so only rounding separates them).
const SAME_FREQ_HZ: f64 = 0.05;

impl Trca<'_> {
    pub fn name(&self) -> &'static str {
        if self.ensemble { "etrca" } else { "trca" }
    }

    /// Score of each of `freqs_hz`'s targets: the TRCA correlation of its frequency's class,
    /// over the first part of `eeg` as long as the calibration's windows (or all of it when
    /// shorter).
    pub fn scores(&self, eeg: &FlickerEeg, freqs_hz: &[f64]) -> Result<Vec<f64>, SsvepError> {
        let err = |reason: String| SsvepError::Trca { reason };
        let fitted_hz = self.model.config.sfreq_hz;
        if (fitted_hz - eeg.sfreq_hz).abs() > 1e-6 {
            return Err(err(format!(
                "the model was fitted at {fitted_hz} Hz, the EEG has {} Hz",
                eeg.sfreq_hz
            )));
        }
        let classes = freqs_hz
            .iter()
            .map(|f| {
                self.presented_hz
                    .iter()
                    .position(|p| (p - f).abs() <= SAME_FREQ_HZ)
                    .ok_or_else(|| {
                        err(format!(
                            "{f} Hz was not calibrated (the model knows {:?} Hz)",
                            self.presented_hz
                        ))
                    })
            })
            .collect::<Result<Vec<usize>, _>>()?;
        let n = eeg.n_samples.min(self.model.n_samples);
        let window: Vec<f64> = eeg
            .data
            .chunks(eeg.n_samples.max(1))
            .flat_map(|channel| channel[..n].iter().copied())
            .collect();
        let cut;
        let model = if n < self.model.n_samples {
            cut = self.model.truncated(n);
            &cut
        } else {
            self.model
        };
        let scores = model
            .scores(&window, self.ensemble)
            .map_err(|e| err(e.to_string()))?;
        Ok(classes.iter().map(|&c| scores[c]).collect())
    }
}

/// CCA over the flicker's EEG on the configured SSVEP channels (by site name; the occipital
/// sites when none of them are there).
pub fn decode(
    eeg: &EegStream,
    flicker: &FlickerWindow,
    ssvep_channels: &[String],
    line_hz: f64,
) -> Result<SsvepDecision, SsvepError> {
    decode_with(eeg, flicker, ssvep_channels, line_hz, None)
}

/// [`decode`] by `trca` when given (the participant's calibrated model, on its own channels),
/// by CCA otherwise.
pub fn decode_with(
    eeg: &EegStream,
    flicker: &FlickerWindow,
    ssvep_channels: &[String],
    line_hz: f64,
    trca: Option<Trca<'_>>,
) -> Result<SsvepDecision, SsvepError> {
    let (decoder, x, rho) = match trca {
        Some(t) => {
            let x = flicker_eeg(eeg, flicker, Channels::All(t.channels))?;
            let rho = t.scores(&x, &flicker.freqs_hz)?;
            (t.name(), x, rho)
        }
        None => {
            let x = flicker_eeg(eeg, flicker, Channels::AnyOf(ssvep_channels))?;
            let plan = CcaPlan::new(
                CcaConfig {
                    freqs_hz: flicker.freqs_hz.clone(),
                    n_harmonics: 2,
                    sfreq_hz: x.sfreq_hz,
                    line_hz: Some(line_hz),
                    notch_q: 30.0,
                },
                x.n_samples,
            )
            .map_err(|e| SsvepError::Cca {
                reason: e.to_string(),
            })?;
            let rho =
                plan.correlations(&x.data, x.channels.len())
                    .map_err(|e| SsvepError::Cca {
                        reason: e.to_string(),
                    })?;
            ("cca", x, rho)
        }
    };
    let mut ranked: Vec<usize> = (0..rho.len()).collect();
    ranked.sort_by(|&a, &b| rho[b].total_cmp(&rho[a]));
    Ok(SsvepDecision {
        decoder,
        run_id: flicker.run_id,
        window_start_us: x.start_us,
        window_s: x.window_s,
        freqs_hz: flicker.freqs_hz.clone(),
        rho,
        ranked,
        channels: x.channels,
    })
}

/// The CCA settings of a flicker's decoder at `freqs_hz` (presented).
fn cca_config(freqs_hz: &[f64], sfreq_hz: f64, line_hz: f64) -> CcaConfig {
    CcaConfig {
        freqs_hz: freqs_hz.to_vec(),
        n_harmonics: 2,
        sfreq_hz,
        line_hz: Some(line_hz),
        notch_q: 30.0,
    }
}

/// Dynamic stopping of a running flicker (`noir_decode::stopping` over CCA): windows from
/// [`LATENCY_S`] after onset, `min_window_s`, then `step_s` longer each, up to the flicker's
/// length; a step decides when the best target's margin over the runner-up reaches
/// `margin` and its correlation is above `min_rho` (a rule set by hand: the session has no
/// SSVEP calibration trials to fit one on).
#[derive(Debug)]
pub struct EarlyStop {
    stopper: Stopper<CcaPlan>,
    model: FittedStopping,
    /// Rows of the stream's channels the decoder reads.
    picked: Vec<usize>,
    sfreq_hz: f64,
}

/// How the stopping rule is set.
#[derive(Debug, Clone, PartialEq)]
pub struct EarlyStopConfig {
    pub min_window_s: f64,
    pub step_s: f64,
    /// The flicker's length, s: the last step's window ends there.
    pub flicker_s: f64,
    pub margin: f64,
    pub min_rho: f64,
}

impl EarlyStop {
    /// Plan the steps for a flicker at `freqs_hz` (presented) on the stream's SSVEP channels.
    pub fn new(
        eeg: &EegStream,
        freqs_hz: &[f64],
        ssvep_channels: &[String],
        line_hz: f64,
        config: &EarlyStopConfig,
    ) -> Result<Self, SsvepError> {
        let info = eeg.info().ok_or(SsvepError::NoStream)?;
        let picked = pick_ssvep(&info.ch_names, ssvep_channels)?;
        let max_window_s = config.flicker_s - LATENCY_S;
        if max_window_s < MIN_WINDOW_S {
            return Err(SsvepError::TooShort {
                window_s: max_window_s,
            });
        }
        let schedule = StoppingSchedule {
            offset_s: LATENCY_S,
            min_window_s: config.min_window_s.clamp(MIN_WINDOW_S, max_window_s),
            step_s: config.step_s,
            max_window_s,
        };
        let cca = |e: noir_decode::stopping::StoppingError| SsvepError::Cca {
            reason: e.to_string(),
        };
        let stopper =
            Stopper::<CcaPlan>::new(&cca_config(freqs_hz, info.sfreq_hz, line_hz), schedule)
                .map_err(cca)?;
        let model = stopper
            .fixed_rule(picked.len(), config.margin, config.min_rho)
            .map_err(cca)?;
        Ok(Self {
            stopper,
            model,
            picked,
            sfreq_hz: info.sfreq_hz,
        })
    }

    pub fn n_steps(&self) -> usize {
        self.stopper.n_steps()
    }

    /// Server time the EEG must reach before `step` can be decided, for a flicker from
    /// `onset_us`.
    pub fn step_end_us(&self, onset_us: i64, step: usize) -> Option<i64> {
        let n = self.stopper.samples_needed(step)?;
        Some(onset_us + (n as f64 / self.sfreq_hz * 1e6).ceil() as i64)
    }

    /// The rule at `step` on the EEG from `onset_us`.
    pub fn decide_step(
        &self,
        eeg: &EegStream,
        onset_us: i64,
        step: usize,
    ) -> Result<Decision, SsvepError> {
        let n = self
            .stopper
            .samples_needed(step)
            .ok_or_else(|| SsvepError::Cca {
                reason: format!("no step {step} of {}", self.n_steps()),
            })?;
        let window = eeg
            .window(onset_us, n as f64 / self.sfreq_hz)
            .map_err(|e| SsvepError::Window {
                reason: e.to_string(),
            })?;
        let got = window.n_samples();
        let data: Vec<f64> = self
            .picked
            .iter()
            .flat_map(|&c| window.data[c * got..(c + 1) * got].iter().copied())
            .collect();
        self.stopper
            .decide_step(&self.model, step, &data, self.picked.len())
            .map_err(|e| SsvepError::Cca {
                reason: e.to_string(),
            })
    }
}

/// The configured SSVEP channels by name (the occipital sites when none of them are there).
fn pick_ssvep(ch_names: &[String], ssvep_channels: &[String]) -> Result<Vec<usize>, SsvepError> {
    let wanted: Vec<&str> = ssvep_channels.iter().map(String::as_str).collect();
    channels::pick_any(ch_names, &wanted)
        .or_else(|_| channels::pick_any(ch_names, channels::OCCIPITAL))
        .map_err(|e| SsvepError::Channels {
            wanted: ssvep_channels.to_vec(),
            reason: e.to_string(),
        })
}

/// Decode `flicker` on a thread of its own once the ring holds it; record and log the result.
pub fn decode_in_background(
    eeg: Arc<EegStream>,
    recorder: Arc<Recorder>,
    hub: Weak<Hub>,
    flicker: FlickerWindow,
    ssvep_channels: Vec<String>,
    line_hz: f64,
) {
    let spawned = std::thread::Builder::new()
        .name("noir-ssvep".into())
        .spawn(move || {
            let deadline = Instant::now() + WAIT_FOR_DATA;
            while eeg
                .span_us()
                .is_none_or(|(_, newest)| newest < flicker.end_us)
                && Instant::now() < deadline
            {
                std::thread::sleep(Duration::from_millis(50));
            }
            let Some(hub) = hub.upgrade() else { return };
            match decode(&eeg, &flicker, &ssvep_channels, line_hz) {
                Ok(d) => {
                    if let Ok(json) = serde_json::to_string(&d) {
                        recorder.marker(SSVEP_STREAM, flicker.end_us, &json);
                    }
                    hub.log(LogLevel::Info, summary(&d));
                }
                Err(e) => hub.log(
                    LogLevel::Warn,
                    format!("SSVEP of flicker run {} not decoded: {e}", flicker.run_id),
                ),
            }
        });
    if let Err(e) = spawned {
        tracing::warn!("cannot start the SSVEP decoder thread: {e}");
    }
}

/// One dashboard line: the winner and the runner-up.
fn summary(d: &SsvepDecision) -> String {
    let part = |i: usize| format!("target {i} ({} Hz) rho {:.2}", d.freqs_hz[i], d.rho[i]);
    let mut text = format!(
        "SSVEP ({} over {:.1} s, run {}): ",
        d.decoder.to_uppercase(),
        d.window_s,
        d.run_id
    );
    if let Some(&best) = d.ranked.first() {
        text.push_str(&format!("{} first", part(best)));
    }
    if let Some(&next) = d.ranked.get(1) {
        text.push_str(&format!(", then {}", part(next)));
    }
    text
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn only_completed_flickers_are_decoded() {
        let run = serde_json::json!({
            "run_id": 3,
            "kind": {"run": "flicker"},
            "outcome": {"outcome": "completed", "at_server_us": 9},
            "flicker": {
                "planned": [{"presented_hz": 7.5}, {"presented_hz": 10.0}],
                "onset_server_us": 1_000_000, "end_server_us": 5_000_000
            }
        });
        let w = completed_flicker(&run).unwrap();
        assert_eq!(w.freqs_hz, [7.5, 10.0]);
        assert_eq!((w.run_id, w.onset_us, w.end_us), (3, 1_000_000, 5_000_000));
        let mut stopped = run.clone();
        stopped["outcome"]["outcome"] = "stopped".into();
        assert!(completed_flicker(&stopped).is_none());
        let mut calibration = run;
        calibration["kind"]["run"] = "mi_calibration".into();
        assert!(completed_flicker(&calibration).is_none());
    }
}
