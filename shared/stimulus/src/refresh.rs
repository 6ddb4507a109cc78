//! The display's refresh period from requestAnimationFrame timestamps, robust to dropped frames.
//!
//! The median interval is one refresh unless more than half the frames were dropped. Each
//! interval is then counted as a whole number of refreshes, and the period is the total time
//! over the total count, which uses the dropped frames' intervals too instead of letting them
//! bias a mean.

use noir_protocol::stimulus::RefreshReport;
use thiserror::Error;

/// Fewest intervals an estimate is made from (half a second at 60 Hz).
pub const MIN_INTERVALS: usize = 30;

/// Intervals longer than this many refreshes (a stall, a hidden page) are left out.
const MAX_REFRESHES_PER_INTERVAL: f64 = 4.0;

/// Why no estimate could be made.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum RefreshError {
    #[error("only {got} usable frame intervals; at least {MIN_INTERVALS} are needed")]
    TooFewFrames { got: usize },
    #[error(
        "frame timestamps are not increasing or not finite (interval {index}: {interval_us} µs)"
    )]
    BadTimestamps { index: usize, interval_us: f64 },
}

/// Estimate the refresh from frame timestamps in µs (any origin), oldest first.
pub fn estimate(timestamps_us: &[f64]) -> Result<RefreshReport, RefreshError> {
    let mut intervals_us = Vec::with_capacity(timestamps_us.len().saturating_sub(1));
    for (index, pair) in timestamps_us.windows(2).enumerate() {
        let interval_us = pair[1] - pair[0];
        if !interval_us.is_finite() || interval_us <= 0.0 {
            return Err(RefreshError::BadTimestamps { index, interval_us });
        }
        intervals_us.push(interval_us);
    }
    if intervals_us.len() < MIN_INTERVALS {
        return Err(RefreshError::TooFewFrames {
            got: intervals_us.len(),
        });
    }
    let median_us = median(&mut intervals_us.clone());
    let mut total_us = 0.0;
    let mut total_refreshes = 0.0;
    let mut n_intervals = 0u32;
    let mut n_dropped = 0u32;
    for &d in &intervals_us {
        let refreshes = (d / median_us).round().max(1.0);
        if refreshes > MAX_REFRESHES_PER_INTERVAL {
            continue;
        }
        if refreshes > 1.0 {
            n_dropped += 1;
        }
        total_us += d;
        total_refreshes += refreshes;
        n_intervals += 1;
    }
    let period_us = total_us / total_refreshes;
    let mut deviations: Vec<f64> = intervals_us
        .iter()
        .filter(|&&d| (d / median_us).round() <= 1.0)
        .map(|&d| (d - period_us).abs())
        .collect();
    let jitter_us = median(&mut deviations);
    Ok(RefreshReport {
        refresh_hz: 1e6 / period_us,
        period_us,
        n_intervals,
        n_dropped,
        jitter_us,
    })
}

/// Median of a non-empty slice (0 for an empty one); reorders it.
fn median(values: &mut [f64]) -> f64 {
    if values.is_empty() {
        return 0.0;
    }
    values.sort_by(f64::total_cmp);
    let mid = values.len() / 2;
    if values.len() % 2 == 1 {
        values[mid]
    } else {
        0.5 * (values[mid - 1] + values[mid])
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn frames(period_us: f64, n: usize, dropped: &[usize], jitter_us: f64) -> Vec<f64> {
        let mut t = Vec::new();
        let mut k = 0usize;
        while t.len() < n {
            if !dropped.contains(&k) {
                // Deterministic ± jitter, alternating.
                let j = if k.is_multiple_of(2) {
                    jitter_us
                } else {
                    -jitter_us
                };
                t.push(1000.0 + k as f64 * period_us + j);
            }
            k += 1;
        }
        t
    }

    #[test]
    fn exact_60_hz() {
        let r = estimate(&frames(1e6 / 60.0, 121, &[], 0.0)).unwrap();
        assert!((r.refresh_hz - 60.0).abs() < 1e-9, "{r:?}");
        assert_eq!((r.n_intervals, r.n_dropped), (120, 0));
    }

    #[test]
    fn dropped_frames_do_not_bias_the_period() {
        let dropped: Vec<usize> = (5..200).step_by(7).collect();
        let r = estimate(&frames(1e6 / 59.94, 200, &dropped, 300.0)).unwrap();
        // ±300 µs on the two end frames alone moves the estimate by ~0.01 Hz over 4 s.
        assert!((r.refresh_hz - 59.94).abs() < 0.02, "{r:?}");
        assert_eq!(r.n_dropped as usize, dropped.len());
        assert!((r.jitter_us - 600.0).abs() < 5.0, "{r:?}");
    }

    #[test]
    fn high_refresh_displays() {
        for hz in [75.0, 120.0, 144.0, 240.0] {
            let r = estimate(&frames(1e6 / hz, 100, &[10, 11, 50], 50.0)).unwrap();
            assert!((r.refresh_hz - hz).abs() < 0.05, "{hz}: {r:?}");
        }
    }

    #[test]
    fn refuses_short_or_unordered_input() {
        assert_eq!(
            estimate(&frames(16_667.0, 10, &[], 0.0)),
            Err(RefreshError::TooFewFrames { got: 9 })
        );
        let mut t = frames(16_667.0, 60, &[], 0.0);
        t.swap(20, 21);
        assert!(matches!(
            estimate(&t),
            Err(RefreshError::BadTimestamps { index: 20, .. })
        ));
    }
}
