//! The simulated participant's calibration without a page or real time: the schedules a
//! session's calibration plays ([`super::calibrate_missing`]: EMG, 4-class MI, the cursor's
//! 2-class MI), answered by the simulator (`[sim]`, as `eeg.source = "sim"` makes it) on its own
//! clock, and fitted by the same code. Stored as a participant's models, they let a session
//! (a test, a demo) skip minutes of calibration. Not SSVEP: its trials need the page's flicker.

use noir_decode::mi::MiMethod;
use noir_protocol::stimulus::MiCue;
use noir_stimulus::schedule::{self, MiCalibration, ScheduleError, Sequence};

use super::MiPlan;
use super::models::{self, CalibrationError, Models, Trial};
use super::participant;
use crate::acquisition::replay::{Source, SourceError};
use crate::acquisition::sim::{Intent, ScriptStep, SimConfig, Simulator};
use crate::config::Config;
use crate::live::EegWindow;
use crate::stimulus::TrialWindow;

/// Why the offline calibration gave no models.
#[derive(Debug, thiserror::Error)]
pub enum OfflineError {
    #[error("{what}: schedule: {source}")]
    Schedule {
        what: &'static str,
        source: ScheduleError,
    },
    #[error("{what}: the simulator failed: {source}")]
    Source {
        what: &'static str,
        source: SourceError,
    },
    #[error("{what}: {source}")]
    Fit {
        what: &'static str,
        source: CalibrationError,
    },
}

/// The participant reacts to a cue this long before its window opens (as the live
/// calibration's simulated participant does).
const LEAD_S: f64 = 0.3;

/// EMG, 4-class MI and 2-class MI models of the simulated participant `config` describes,
/// calibrated with `config`'s `[session]` schedules and `mi_method`.
pub fn calibrate(config: &Config) -> Result<Models, OfflineError> {
    let sim = crate::live::sim_config(config);
    let cfg = &config.session;
    let what = "EMG calibration";
    let trials = simulate(&sim, &schedule::emg_calibration())
        .map_err(|source| OfflineError::Source { what, source })?;
    let emg = models::fit_emg(&trials).map_err(|source| OfflineError::Fit { what, source })?;
    let method: MiMethod = cfg.mi_method.parse().map_err(|e| OfflineError::Fit {
        what: "MI calibration",
        source: CalibrationError::Mi(e),
    })?;
    let mi = |plan: MiPlan| -> Result<models::MiModel, OfflineError> {
        let what = plan.what;
        let mut calibration =
            MiCalibration::new(plan.classes.clone(), plan.n_blocks, plan.trials_per_class);
        calibration.cue_s = cfg.calibration_cue_s;
        calibration.record_s = cfg.calibration_record_s;
        let sequence = calibration
            .plan(config.sim.seed)
            .map_err(|source| OfflineError::Schedule { what, source })?;
        let trials =
            simulate(&sim, &sequence).map_err(|source| OfflineError::Source { what, source })?;
        models::fit_mi(&trials, &plan.classes, &config.eeg.mi_channels, method)
            .map_err(|source| OfflineError::Fit { what, source })
    };
    let four = mi(MiPlan::four_class(cfg))?;
    let two = mi(MiPlan::two_class(cfg))?;
    Ok(Models {
        mi: Some(four),
        mi2: Some(two),
        emg: Some(emg),
        ssvep: None,
    })
}

/// What a trial's label asks of the participant (`None`: a label nothing answers).
fn intent_of(label: &str) -> Option<Intent> {
    match label {
        "clench" => Some(participant::clenching(true).intent),
        "rest" => Some(Intent::default()),
        label => MiCue::ALL
            .into_iter()
            .find(|c| c.label() == label)
            .map(|cue| participant::imagining(cue).intent),
    }
}

/// `sequence` played to the simulator from time 0: each window's EEG (channel-major, as the
/// ring gives it), the participant doing what its label asks from just before it to its end.
fn simulate(sim: &SimConfig, sequence: &Sequence) -> Result<Vec<Trial>, SourceError> {
    let mut script = Vec::new();
    for w in &sequence.windows {
        if let Some(intent) = intent_of(&w.label) {
            let start_s = (w.start_offset_us as f64 * 1e-6 - LEAD_S).max(0.0);
            script.push(ScriptStep { start_s, intent });
            script.push(ScriptStep {
                start_s: w.end_offset_us as f64 * 1e-6,
                intent: Intent::default(),
            });
        }
    }
    let duration_s = sequence.total_us as f64 * 1e-6;
    let mut source = Simulator::new(sim.clone(), script, Some(duration_s), 0);
    let (fs, names) = (sim.sfreq_hz, sim.ch_names.clone());
    let n_ch = names.len();
    let mut frames: Vec<f32> = Vec::new();
    while let Some(chunk) = source.next_chunk()? {
        frames.extend(chunk.frames);
    }
    let n_frames = frames.len() / n_ch.max(1);
    let trials = sequence
        .windows
        .iter()
        .enumerate()
        .map(|(i, w)| {
            let first = (w.start_offset_us as f64 * 1e-6 * fs).round() as usize;
            let n = ((w.end_offset_us - w.start_offset_us) as f64 * 1e-6 * fs).round() as usize;
            let window = TrialWindow {
                label: w.label.clone(),
                cue_seq: i as u32,
                start_server_us: w.start_offset_us,
                end_server_us: w.end_offset_us,
                invalidated: None,
            };
            if first + n > n_frames {
                let reason = format!("ends after the simulation's {n_frames} frames");
                return (window, Err(reason));
            }
            let data = (0..n_ch)
                .flat_map(|c| (first..first + n).map(move |f| (f, c)))
                .map(|(f, c)| f64::from(frames[f * n_ch + c]))
                .collect();
            let eeg = EegWindow {
                start_us: w.start_offset_us,
                sfreq_hz: fs,
                ch_names: names.clone(),
                ch_units: source.info().ch_units.clone(),
                data,
            };
            (window, Ok(eeg))
        })
        .collect();
    Ok(trials)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn the_offline_calibration_separates_the_simulated_participants_classes() {
        let mut config = Config::embedded().unwrap();
        // Short schedules, as a test session's.
        let s = &mut config.session;
        s.calibration_blocks = 1;
        s.calibration_trials_per_class = 4;
        s.mi2_calibration_blocks = 1;
        s.mi2_calibration_trials_per_class = 4;
        let models = calibrate(&config).unwrap();
        let (mi, mi2, emg) = (models.mi.unwrap(), models.mi2.unwrap(), models.emg.unwrap());
        assert_eq!((mi.n_trials, mi2.n_trials), (16, 8));
        assert_eq!(mi.classes, MiCue::ALL);
        assert_eq!(mi2.classes, [MiCue::Left, MiCue::Right]);
        // A clench is unlike rest; the cued imagery is above chance (0.25 and 0.5).
        assert!(emg.margin > 1.0, "EMG margin {}", emg.margin);
        assert!(mi.cv_accuracy > 0.4, "4-class {}", mi.cv_accuracy);
        assert!(mi2.cv_accuracy > 0.6, "2-class {}", mi2.cv_accuracy);
    }
}
