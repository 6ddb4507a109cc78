//! The clench monitor: while a skill runs, each new chunk of EEG is judged once for a clench
//! over the newest window. A clench is only ever read from a live signal, and a signal that
//! gives no valid judgement for longer than [`EMG_VALID_WITHIN_US`] (a NaN channel, a dead or
//! flat channel, a gap, a stalled stream) is itself a reason to halt the robot: the participant
//! could not stop it.

use crate::live::EegWindow;
use crate::live::eeg::EegStream;
use crate::session::models::EmgModel;

/// Longest the robot may move without a valid EMG judgement, µs.
pub(super) const EMG_VALID_WITHIN_US: i64 = 1_000_000;
/// A window with fewer than this share of the samples its length asks for has a gap.
const MIN_SAMPLE_SHARE: f64 = 0.9;

/// What the newest EEG says.
#[derive(Debug, Clone, PartialEq)]
pub(super) enum Judgement {
    /// Nothing new arrived since the last look.
    NothingNew,
    /// A clench: the window's score over the threshold, and the newest sample judged, µs.
    Clench { score: f64, window_end_us: i64 },
    /// No clench (the score over the threshold).
    Rest { score: f64 },
    /// The window could not be judged, and why.
    Invalid(String),
}

/// Judges the EMG of a running skill (one per run).
#[derive(Debug)]
pub(super) struct ClenchMonitor {
    emg: EmgModel,
    window_s: f64,
    /// The newest sample already judged, server clock, µs.
    judged_to_us: i64,
    /// When the last valid judgement was made (the run's start counts as one).
    last_valid_us: i64,
    /// Why the last window was invalid, if it was.
    last_invalid: Option<String>,
}

impl ClenchMonitor {
    /// A monitor over windows of `window_s` from `now_us` on.
    pub(super) fn new(emg: EmgModel, window_s: f64, now_us: i64) -> Self {
        Self {
            emg,
            window_s,
            judged_to_us: now_us,
            last_valid_us: now_us,
            last_invalid: None,
        }
    }

    /// Judge what `eeg` received since the last look, at `now_us`.
    pub(super) fn judge(&mut self, eeg: &EegStream, now_us: i64) -> Judgement {
        let newest_us = eeg.span_us().map_or(i64::MIN, |(_, n)| n);
        if newest_us <= self.judged_to_us {
            return Judgement::NothingNew;
        }
        self.judged_to_us = newest_us;
        let judged = eeg
            .latest(self.window_s)
            .map_err(|e| e.to_string())
            .and_then(|w| self.score(&w));
        match judged {
            Ok(score) => {
                self.last_valid_us = now_us;
                self.last_invalid = None;
                if score > 1.0 {
                    Judgement::Clench {
                        score,
                        window_end_us: newest_us,
                    }
                } else {
                    Judgement::Rest { score }
                }
            }
            Err(why) => {
                self.last_invalid = Some(why.clone());
                Judgement::Invalid(why)
            }
        }
    }

    /// Why the robot must halt at `now_us` for want of a valid judgement, if it must.
    pub(super) fn starved(&self, now_us: i64) -> Option<String> {
        let since_us = now_us.saturating_sub(self.last_valid_us);
        (since_us > EMG_VALID_WITHIN_US).then(|| {
            let why = self.last_invalid.as_deref().unwrap_or("no new EEG arrived");
            format!(
                "no valid EMG judgement for {:.0} ms ({why})",
                since_us as f64 * 1e-3
            )
        })
    }

    /// The window's EMG score over the calibrated threshold, if it is a live signal of the
    /// calibration's montage.
    fn score(&self, w: &EegWindow) -> Result<f64, String> {
        live_signal(w, self.emg.model.n_channels, self.window_s)?;
        let (_, score) = self.emg.model.predict(&w.data).map_err(|e| e.to_string())?;
        let ratio = score / self.emg.model.threshold.max(f64::MIN_POSITIVE);
        if ratio.is_finite() {
            Ok(ratio)
        } else {
            Err(format!("the EMG score is {ratio}"))
        }
    }
}

/// Whether window `w` is a live signal: `n_channels` channels (the calibration's), every sample
/// finite, no flat channel (an electrode off, a dead amplifier), and no gap (at least
/// [`MIN_SAMPLE_SHARE`] of the samples `window_s` asks for).
pub(super) fn live_signal(w: &EegWindow, n_channels: usize, window_s: f64) -> Result<(), String> {
    if w.n_channels() != n_channels {
        return Err(format!(
            "the EEG has {} channels, the EMG was calibrated on {n_channels}",
            w.n_channels()
        ));
    }
    let n_samples = w.n_samples();
    let wanted = window_s * w.sfreq_hz;
    let enough = (n_samples as f64) >= MIN_SAMPLE_SHARE * wanted;
    if !wanted.is_finite() || !enough || n_samples < 2 {
        return Err(format!(
            "a gap: {n_samples} samples where {wanted:.0} were due"
        ));
    }
    for (k, x) in w.data.chunks_exact(n_samples).enumerate() {
        let name = w.ch_names.get(k).map_or("?", String::as_str);
        if let Some(v) = x.iter().find(|v| !v.is_finite()) {
            return Err(format!("channel {name} reads {v}"));
        }
        let first = x[0];
        if x.iter().all(|&v| v == first) {
            return Err(format!("channel {name} is flat"));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn window(data: Vec<f64>, n_channels: usize, sfreq_hz: f64) -> EegWindow {
        EegWindow {
            start_us: 0,
            sfreq_hz,
            ch_names: (0..n_channels).map(|k| format!("C{k}")).collect(),
            ch_units: vec!["volts".into(); n_channels],
            data,
        }
    }

    fn noise(n: usize, k: usize) -> impl Iterator<Item = f64> {
        (0..n).map(move |i| ((i * 7 + k * 13) % 11) as f64 - 5.0)
    }

    #[test]
    fn a_live_window_passes_and_each_fault_is_named() {
        let good: Vec<f64> = noise(125, 0).chain(noise(125, 1)).collect();
        assert_eq!(live_signal(&window(good.clone(), 2, 250.0), 2, 0.5), Ok(()));
        // Another montage.
        let err = live_signal(&window(good.clone(), 2, 250.0), 3, 0.5).unwrap_err();
        assert!(err.contains("calibrated on 3"), "{err}");
        // A NaN sample.
        let mut nan = good.clone();
        nan[130] = f64::NAN;
        let err = live_signal(&window(nan, 2, 250.0), 2, 0.5).unwrap_err();
        assert!(err.contains("channel C1 reads NaN"), "{err}");
        // An electrode off.
        let mut flat = good.clone();
        flat[..125].fill(3.0);
        let err = live_signal(&window(flat, 2, 250.0), 2, 0.5).unwrap_err();
        assert!(err.contains("channel C0 is flat"), "{err}");
        // Half the samples missing.
        let short: Vec<f64> = noise(60, 0).chain(noise(60, 1)).collect();
        let err = live_signal(&window(short, 2, 250.0), 2, 0.5).unwrap_err();
        assert!(err.contains("a gap: 60 samples where 125"), "{err}");
    }

    /// Two channels at 250 Hz, `n` frames from `t0_us`, amplitude `a` (a NaN on channel 1 when
    /// `nan`).
    fn frames(n: usize, t0_us: i64, a: f32, nan: bool) -> (Vec<f32>, Vec<i64>) {
        let mut data = Vec::new();
        let mut t_us = Vec::new();
        for i in 0..n {
            let x = a * (((i * 7) % 11) as f32 - 5.0);
            data.push(x);
            data.push(if nan { f32::NAN } else { -x });
            t_us.push(t0_us + (i as i64) * 4_000);
        }
        (data, t_us)
    }

    fn emg_model() -> EmgModel {
        EmgModel {
            model: noir_decode::emg::FittedClench {
                model_version: 1,
                n_channels: 2,
                threshold: 100.0,
                max_rest: 50.0,
                min_clench: 150.0,
            },
            margin: 3.0,
        }
    }

    fn stream(data: &[f32], t_us: &[i64]) -> EegStream {
        let info = crate::acquisition::replay::StreamInfo {
            name: "test".into(),
            n_channels: 2,
            sfreq_hz: 250.0,
            ch_names: vec!["C3".into(), "C4".into()],
            ch_units: vec!["volts".into(); 2],
        };
        EegStream::holding(&info, data, t_us)
    }

    #[test]
    fn a_clench_is_read_from_a_live_window() {
        // Variance of the pattern ×1: 10; ×10: 1000 (over the threshold of 100).
        let (data, t_us) = frames(250, 0, 10.0, false);
        let eeg = stream(&data, &t_us);
        let mut m = ClenchMonitor::new(emg_model(), 0.5, 0);
        match m.judge(&eeg, 1_000_000) {
            Judgement::Clench {
                score,
                window_end_us,
            } => {
                assert!(score > 1.0);
                assert_eq!(window_end_us, 249 * 4_000);
            }
            other => panic!("{other:?}"),
        }
        // Nothing new: nothing judged twice.
        assert_eq!(m.judge(&eeg, 1_010_000), Judgement::NothingNew);
    }

    #[test]
    fn a_nan_channel_halts_the_robot_after_one_second_on_a_virtual_clock() {
        let (data, t_us) = frames(250, 0, 1.0, true);
        let eeg = stream(&data, &t_us);
        let mut m = ClenchMonitor::new(emg_model(), 0.5, 0);
        let Judgement::Invalid(why) = m.judge(&eeg, 996_000) else {
            panic!("a NaN window was judged");
        };
        // The ring keeps a NaN frame out as a gap (`live_signal` names a NaN that gets in).
        assert!(why.contains("gap"), "{why}");
        assert_eq!(m.starved(EMG_VALID_WITHIN_US), None);
        let halt = m.starved(EMG_VALID_WITHIN_US + 1).unwrap();
        assert!(
            halt.contains("no valid EMG judgement") && halt.contains(&why),
            "{halt}"
        );
    }

    #[test]
    fn a_stalled_stream_halts_the_robot_after_one_second_on_a_virtual_clock() {
        let (data, t_us) = frames(250, 0, 1.0, false);
        let eeg = stream(&data, &t_us);
        let mut m = ClenchMonitor::new(emg_model(), 0.5, 0);
        assert!(matches!(m.judge(&eeg, 1_000_000), Judgement::Rest { .. }));
        // No sample arrives after that: the last valid judgement ages.
        for now_us in [1_500_000, 2_000_000] {
            assert_eq!(m.judge(&eeg, now_us), Judgement::NothingNew);
            assert_eq!(m.starved(now_us), None);
        }
        let halt = m.starved(2_000_001).unwrap();
        assert!(halt.contains("no new EEG arrived"), "{halt}");
    }
}
