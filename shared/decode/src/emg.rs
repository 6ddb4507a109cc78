//! Jaw-clench (EMG) detection, the NOIR paper's rule: each 500 ms window is scored by the median
//! over channels of each channel's variance; the threshold is the midpoint between the largest
//! rest score and the smallest clench score of the calibration windows.

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Version of [`FittedClench`]'s serialized form.
pub const CLENCH_MODEL_VERSION: u32 = 1;

/// Why a clench calibration or decision failed.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum EmgError {
    #[error("calibration needs at least one {class} window")]
    NoWindows { class: &'static str },
    #[error(
        "{class} window {index} holds {n_values} values, not a whole number of {n_channels}-channel samples (at least 2 each)"
    )]
    Shape {
        class: &'static str,
        index: usize,
        n_values: usize,
        n_channels: usize,
    },
    #[error(
        "{class} window {index}: channel {channel}, sample {sample} is {value}: every sample must be finite"
    )]
    NotFinite {
        class: &'static str,
        index: usize,
        channel: usize,
        sample: usize,
        value: f64,
    },
    #[error(
        "rest and clench overlap: the largest rest score {max_rest} is not below the smallest clench score {min_clench}; recalibrate with a firmer clench"
    )]
    Overlap { max_rest: f64, min_clench: f64 },
    #[error("clench model version {got} is not supported (this build reads v{want})")]
    Version { got: u32, want: u32 },
}

/// The score of one `(n_channels, n_samples)` channel-major window: the median over channels of
/// each channel's (population) variance.
pub fn window_score(window: &[f64], n_channels: usize) -> Result<f64, EmgError> {
    score("live", 0, window, n_channels)
}

fn score(
    class: &'static str,
    index: usize,
    window: &[f64],
    n_channels: usize,
) -> Result<f64, EmgError> {
    let shape = || EmgError::Shape {
        class,
        index,
        n_values: window.len(),
        n_channels,
    };
    if n_channels == 0 || !window.len().is_multiple_of(n_channels) {
        return Err(shape());
    }
    let n_samples = window.len() / n_channels;
    if n_samples < 2 {
        return Err(shape());
    }
    let mut variances = Vec::with_capacity(n_channels);
    for (channel, x) in window.chunks_exact(n_samples).enumerate() {
        if let Some((sample, &value)) = x.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(EmgError::NotFinite {
                class,
                index,
                channel,
                sample,
                value,
            });
        }
        let mean = x.iter().sum::<f64>() / n_samples as f64;
        variances.push(x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n_samples as f64);
    }
    variances.sort_by(f64::total_cmp);
    let mid = n_channels / 2;
    Ok(if n_channels % 2 == 1 {
        variances[mid]
    } else {
        0.5 * (variances[mid - 1] + variances[mid])
    })
}

/// A calibrated clench detector.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FittedClench {
    pub model_version: u32,
    pub n_channels: usize,
    /// Scores above this are a clench.
    pub threshold: f64,
    /// Largest rest and smallest clench score seen in calibration.
    pub max_rest: f64,
    pub min_clench: f64,
}

impl FittedClench {
    /// Calibrate from rest and clench windows (the paper uses 3 of each).
    pub fn fit(rest: &[&[f64]], clench: &[&[f64]], n_channels: usize) -> Result<Self, EmgError> {
        let scores = |class: &'static str, windows: &[&[f64]]| -> Result<Vec<f64>, EmgError> {
            if windows.is_empty() {
                return Err(EmgError::NoWindows { class });
            }
            windows
                .iter()
                .enumerate()
                .map(|(i, w)| score(class, i, w, n_channels))
                .collect()
        };
        let max_rest = scores("rest", rest)?.into_iter().fold(f64::MIN, f64::max);
        let min_clench = scores("clench", clench)?
            .into_iter()
            .fold(f64::MAX, f64::min);
        if max_rest >= min_clench {
            return Err(EmgError::Overlap {
                max_rest,
                min_clench,
            });
        }
        Ok(Self {
            model_version: CLENCH_MODEL_VERSION,
            n_channels,
            threshold: 0.5 * (max_rest + min_clench),
            max_rest,
            min_clench,
        })
    }

    /// How far apart the classes were: the smallest clench score over the largest rest score
    /// (2.0 = clenching doubled the score). Low values warn that decisions will be fragile.
    pub fn margin_ratio(&self) -> f64 {
        if self.max_rest > 0.0 {
            self.min_clench / self.max_rest
        } else {
            f64::INFINITY
        }
    }

    /// Refuse a deserialized model from another version.
    pub fn check_version(&self) -> Result<(), EmgError> {
        if self.model_version != CLENCH_MODEL_VERSION {
            return Err(EmgError::Version {
                got: self.model_version,
                want: CLENCH_MODEL_VERSION,
            });
        }
        Ok(())
    }

    /// Whether this window is a clench, and its score.
    pub fn predict(&self, window: &[f64]) -> Result<(bool, f64), EmgError> {
        let s = score("live", 0, window, self.n_channels)?;
        Ok((s > self.threshold, s))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `n_channels` channels of 128 samples with per-channel amplitudes.
    fn window(amplitudes: &[f64], phase: f64) -> Vec<f64> {
        amplitudes
            .iter()
            .flat_map(|a| (0..128).map(move |i| a * ((i as f64) * 0.9 + phase).sin() + 5.0))
            .collect()
    }

    #[test]
    fn hand_checked_score() {
        // Channel variances 1 (values ±1), 4 (±2) and 0: median 1.
        let w = [
            1.0, -1.0, 1.0, -1.0, 2.0, -2.0, 2.0, -2.0, 3.0, 3.0, 3.0, 3.0,
        ];
        assert_eq!(window_score(&w, 3).unwrap(), 1.0);
        // Even channel count: mean of the middle two (1 and 4).
        let w = [1.0, -1.0, 2.0, -2.0, 0.0, 0.0, 3.0, -3.0];
        assert_eq!(window_score(&w, 4).unwrap(), 2.5);
    }

    #[test]
    fn calibrates_the_midpoint_and_detects() {
        let rest: Vec<Vec<f64>> = (0..3)
            .map(|k| window(&[1.0, 1.2, 0.8, 5.0], k as f64))
            .collect();
        let clench: Vec<Vec<f64>> = (0..3)
            .map(|k| window(&[6.0, 7.0, 5.5, 9.0], k as f64))
            .collect();
        let rest: Vec<&[f64]> = rest.iter().map(Vec::as_slice).collect();
        let clench: Vec<&[f64]> = clench.iter().map(Vec::as_slice).collect();
        let m = FittedClench::fit(&rest, &clench, 4).unwrap();
        assert!((m.threshold - 0.5 * (m.max_rest + m.min_clench)).abs() < 1e-12);
        assert!(m.margin_ratio() > 10.0);
        assert!(m.predict(&window(&[6.5, 6.0, 7.0, 1.0], 0.3)).unwrap().0);
        assert!(
            !m.predict(&window(&[1.0, 0.9, 1.1, 30.0], 0.3)).unwrap().0,
            "one noisy channel is not a clench"
        );
        let json = serde_json::to_string(&m).unwrap();
        let back: FittedClench = serde_json::from_str(&json).unwrap();
        assert_eq!(back, m);
        back.check_version().unwrap();
        let future = FittedClench {
            model_version: 99,
            ..m
        };
        assert!(matches!(
            future.check_version(),
            Err(EmgError::Version { got: 99, .. })
        ));
    }

    #[test]
    fn bad_calibrations_are_refused() {
        let a = window(&[1.0, 1.0], 0.0);
        let b = window(&[1.1, 1.0], 0.0);
        assert!(matches!(
            FittedClench::fit(&[&a], &[&a], 2),
            Err(EmgError::Overlap { .. })
        ));
        assert!(matches!(
            FittedClench::fit(&[&b], &[&a], 2),
            Err(EmgError::Overlap { .. })
        ));
        assert!(matches!(
            FittedClench::fit(&[], &[&a], 2),
            Err(EmgError::NoWindows { class: "rest" })
        ));
        assert!(matches!(
            FittedClench::fit(&[&a], &[&a[..5]], 2),
            Err(EmgError::Shape {
                class: "clench",
                index: 0,
                ..
            })
        ));
        let mut bad = b.clone();
        bad[130] = f64::INFINITY;
        assert!(matches!(
            FittedClench::fit(&[&a], &[&bad], 2),
            Err(EmgError::NotFinite {
                class: "clench",
                channel: 1,
                sample: 2,
                ..
            })
        ));
    }
}
