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

use noir_decode::channels;
use noir_decode::ssvep::{CcaConfig, CcaPlan};
use noir_decode::stopping::{Decision, FittedStopping, Stopper, StoppingError, StoppingSchedule};
use noir_decode::{FittedTrca, TrcaWindow, TrcaWindowConfig};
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

    /// The model's class of each of `freqs_hz`'s targets, for EEG at `sfreq_hz`.
    fn classes_of(&self, freqs_hz: &[f64], sfreq_hz: f64) -> Result<Vec<usize>, SsvepError> {
        let err = |reason: String| SsvepError::Trca { reason };
        let fitted_hz = self.model.config.sfreq_hz;
        if (fitted_hz - sfreq_hz).abs() > 1e-6 {
            return Err(err(format!(
                "the model was fitted at {fitted_hz} Hz, the EEG has {sfreq_hz} Hz"
            )));
        }
        freqs_hz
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
            .collect()
    }

    /// Score of each of `freqs_hz`'s targets: the TRCA correlation of its frequency's class,
    /// over the first part of `eeg` as long as the calibration's windows (or all of it when
    /// shorter).
    pub fn scores(&self, eeg: &FlickerEeg, freqs_hz: &[f64]) -> Result<Vec<f64>, SsvepError> {
        let err = |reason: String| SsvepError::Trca { reason };
        let classes = self.classes_of(freqs_hz, eeg.sfreq_hz)?;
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

/// Dynamic stopping of a running flicker (`noir_decode::stopping` over the decoder the whole
/// flicker is decided by: CCA, or the participant's calibrated TRCA): windows from
/// [`LATENCY_S`] after onset, `min_window_s`, then `step_s` longer each, up to the flicker's
/// length; a step decides when the best target's margin over the runner-up reaches `margin`
/// and its score (correlation) is above `min_rho` (a rule set by hand: the session has no rest
/// trials to fit one on).
#[derive(Debug)]
pub struct EarlyStop {
    steps: Steps,
    /// `cca`, `trca` or `etrca`.
    decoder: &'static str,
    model: FittedStopping,
    /// Rows of the stream's channels the decoder reads.
    picked: Vec<usize>,
    sfreq_hz: f64,
}

/// The stopping steps of one decoder.
#[derive(Debug)]
enum Steps {
    Cca(Stopper<CcaPlan>),
    Trca(Stopper<TrcaWindow>),
}

impl Steps {
    fn n_steps(&self) -> usize {
        match self {
            Steps::Cca(s) => s.n_steps(),
            Steps::Trca(s) => s.n_steps(),
        }
    }

    fn samples_needed(&self, step: usize) -> Option<usize> {
        match self {
            Steps::Cca(s) => s.samples_needed(step),
            Steps::Trca(s) => s.samples_needed(step),
        }
    }

    fn fixed_rule(
        &self,
        n_channels: usize,
        margin: f64,
        min_score: f64,
    ) -> Result<FittedStopping, StoppingError> {
        match self {
            Steps::Cca(s) => s.fixed_rule(n_channels, margin, min_score),
            Steps::Trca(s) => s.fixed_rule(n_channels, margin, min_score),
        }
    }

    fn decide_step(
        &self,
        model: &FittedStopping,
        step: usize,
        trial: &[f64],
        n_channels: usize,
    ) -> Result<Decision, StoppingError> {
        match self {
            Steps::Cca(s) => s.decide_step(model, step, trial, n_channels),
            Steps::Trca(s) => s.decide_step(model, step, trial, n_channels),
        }
    }

    /// The decoder's error, as [`decode_with`] names it.
    fn error(&self, reason: String) -> SsvepError {
        match self {
            Steps::Cca(_) => SsvepError::Cca { reason },
            Steps::Trca(_) => SsvepError::Trca { reason },
        }
    }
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
    /// Plan the steps for a flicker at `freqs_hz` (presented): by `trca` on its channels when
    /// given (as [`decode_with`] decides the whole flicker), else by CCA on the stream's SSVEP
    /// channels.
    pub fn new(
        eeg: &EegStream,
        freqs_hz: &[f64],
        ssvep_channels: &[String],
        line_hz: f64,
        config: &EarlyStopConfig,
        trca: Option<Trca<'_>>,
    ) -> Result<Self, SsvepError> {
        let info = eeg.info().ok_or(SsvepError::NoStream)?;
        let picked = match trca {
            Some(t) => {
                let wanted: Vec<&str> = t.channels.iter().map(String::as_str).collect();
                channels::pick(&info.ch_names, &wanted).map_err(|e| SsvepError::Channels {
                    wanted: t.channels.to_vec(),
                    reason: e.to_string(),
                })?
            }
            None => pick_ssvep(&info.ch_names, ssvep_channels)?,
        };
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
        let steps = match trca {
            Some(t) => {
                let window = TrcaWindowConfig {
                    model: t.model.clone(),
                    classes: t.classes_of(freqs_hz, info.sfreq_hz)?,
                    ensemble: t.ensemble,
                };
                Stopper::<TrcaWindow>::new(&window, schedule)
                    .map(Steps::Trca)
                    .map_err(|e| SsvepError::Trca {
                        reason: e.to_string(),
                    })?
            }
            None => {
                Stopper::<CcaPlan>::new(&cca_config(freqs_hz, info.sfreq_hz, line_hz), schedule)
                    .map(Steps::Cca)
                    .map_err(|e| SsvepError::Cca {
                        reason: e.to_string(),
                    })?
            }
        };
        let model = steps
            .fixed_rule(picked.len(), config.margin, config.min_rho)
            .map_err(|e| steps.error(e.to_string()))?;
        Ok(Self {
            steps,
            decoder: trca.map_or("cca", |t| t.name()),
            model,
            picked,
            sfreq_hz: info.sfreq_hz,
        })
    }

    /// The decoder the steps are scored by: `cca`, `trca` or `etrca`.
    pub fn decoder(&self) -> &'static str {
        self.decoder
    }

    pub fn n_steps(&self) -> usize {
        self.steps.n_steps()
    }

    /// Server time the EEG must reach before `step` can be decided, for a flicker from
    /// `onset_us`.
    pub fn step_end_us(&self, onset_us: i64, step: usize) -> Option<i64> {
        let n = self.steps.samples_needed(step)?;
        Some(onset_us + (n as f64 / self.sfreq_hz * 1e6).ceil() as i64)
    }

    /// The rule at `step` on the EEG from `onset_us`.
    pub fn decide_step(
        &self,
        eeg: &EegStream,
        onset_us: i64,
        step: usize,
    ) -> Result<Decision, SsvepError> {
        let n = self.steps.samples_needed(step).ok_or_else(|| {
            self.steps
                .error(format!("no step {step} of {}", self.n_steps()))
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
        self.steps
            .decide_step(&self.model, step, &data, self.picked.len())
            .map_err(|e| self.steps.error(e.to_string()))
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

    /// The simulated participant's EEG (seed `seed`) looking at a flicker at each `(start_s,
    /// Hz)` of `looks` for `look_s`, over `duration_s`: (stream info, frames, stamps from 0).
    fn simulated(
        seed: u64,
        looks: &[(f64, f64)],
        look_s: f64,
        duration_s: f64,
    ) -> (crate::acquisition::replay::StreamInfo, Vec<f32>, Vec<i64>) {
        use crate::acquisition::replay::Source;
        use crate::acquisition::sim::{Intent, ScriptStep, SimConfig, Simulator};
        let mut script = Vec::new();
        for &(start_s, hz) in looks {
            script.push(ScriptStep {
                start_s,
                intent: Intent {
                    look_at_hz: Some(hz),
                    ..Intent::default()
                },
            });
            script.push(ScriptStep {
                start_s: start_s + look_s,
                intent: Intent::default(),
            });
        }
        let config = SimConfig {
            seed,
            ..SimConfig::default()
        };
        let mut sim = Simulator::new(config, script, Some(duration_s), 0);
        let info = sim.info().clone();
        let (mut frames, mut t_us) = (Vec::new(), Vec::new());
        while let Some(chunk) = sim.next_chunk().unwrap() {
            frames.extend(chunk.frames);
            t_us.extend(chunk.t_us);
        }
        (info, frames, t_us)
    }

    #[test]
    fn dynamic_stopping_decides_by_the_calibrated_trca_when_it_is_configured() {
        let cfg = crate::Config::embedded().unwrap();
        let (line_hz, ssvep_channels) = (cfg.eeg.line_hz, &cfg.eeg.ssvep_channels);
        // Calibration: 3 s of each frequency every 4 s (phase-locked onsets), 5 per class.
        let freqs = [6.0, 7.5, 10.0, 12.0];
        let classes: Vec<usize> = (0..20).map(|i| (i % 4 + i / 4) % 4).collect();
        let looks: Vec<(f64, f64)> = classes
            .iter()
            .enumerate()
            .map(|(i, &c)| (i as f64 * 4.0, freqs[c]))
            .collect();
        let (info, frames, t_us) = simulated(7, &looks, 3.0, 80.0);
        let n_ch = info.n_channels;
        let per_trial = (4.0 * info.sfreq_hz) as usize;
        let trials: Vec<(usize, FlickerEeg)> = classes
            .iter()
            .enumerate()
            .map(|(i, &c)| {
                // One trial at a time: the ring holds only the last seconds.
                let first = i * per_trial;
                let eeg = EegStream::holding(
                    &info,
                    &frames[first * n_ch..(first + per_trial) * n_ch],
                    &t_us[first..first + per_trial],
                );
                let onset_us = i as i64 * 4_000_000;
                let flicker = FlickerWindow {
                    run_id: 0,
                    onset_us,
                    end_us: onset_us + 3_000_000,
                    freqs_hz: freqs.to_vec(),
                };
                (
                    c,
                    flicker_eeg(&eeg, &flicker, Channels::AnyOf(ssvep_channels)).unwrap(),
                )
            })
            .collect();
        let model =
            crate::session::models::fit_ssvep(&trials, &freqs, &freqs, Some(line_hz)).unwrap();
        let trca = model.decoder(crate::config::SsvepMethod::Trca);

        // A flicker of 10 Hz and 6 Hz targets; the participant looks at the 10 Hz one.
        let (info, frames, t_us) = simulated(11, &[(0.0, 10.0)], 3.0, 4.0);
        let live = EegStream::holding(&info, &frames, &t_us);
        let shown = [10.0, 6.0];
        // Margin 0 and no floor: the first step (1 s) decides, with the decoder's scores.
        let config = EarlyStopConfig {
            min_window_s: 1.0,
            step_s: 0.5,
            flicker_s: 3.0,
            margin: 0.0,
            min_rho: 0.0,
        };
        let first_window = FlickerWindow {
            run_id: 1,
            onset_us: 0,
            end_us: (LATENCY_S * 1e6) as i64 + 1_000_000,
            freqs_hz: shown.to_vec(),
        };
        let best = |rho: &[f64]| rho.iter().copied().fold(f64::MIN, f64::max);
        let target = |stop: &EarlyStop| match stop.decide_step(&live, 0, 0).unwrap() {
            Decision::Target {
                class,
                score,
                window_s,
                ..
            } => (class, score, window_s),
            other => panic!("{other:?}"),
        };
        let by_trca =
            EarlyStop::new(&live, &shown, ssvep_channels, line_hz, &config, trca).unwrap();
        assert_eq!(by_trca.decoder(), "trca");
        let (class, score, window_s) = target(&by_trca);
        assert!((window_s - 1.0).abs() < 1e-9, "{window_s}");
        let whole = decode_with(&live, &first_window, ssvep_channels, line_hz, trca).unwrap();
        assert_eq!(whole.decoder, "trca");
        assert_eq!(class, whole.ranked[0]);
        assert!(
            (score - best(&whole.rho)).abs() < 1e-9,
            "early TRCA {score}, TRCA over the same window {:?}",
            whole.rho
        );
        // Without the model (or with ssvep_method = "cca") it is CCA's correlation.
        let by_cca = EarlyStop::new(&live, &shown, ssvep_channels, line_hz, &config, None).unwrap();
        assert_eq!(by_cca.decoder(), "cca");
        let (_, cca_score, _) = target(&by_cca);
        let cca = decode_with(&live, &first_window, ssvep_channels, line_hz, None).unwrap();
        assert!(
            (cca_score - best(&cca.rho)).abs() < 1e-9,
            "{cca_score} {:?}",
            cca.rho
        );
        assert!(
            (cca_score - score).abs() > 1e-3,
            "CCA {cca_score} and TRCA {score} should differ"
        );
    }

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
