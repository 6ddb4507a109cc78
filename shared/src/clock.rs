//! Clock sync: the NTP four-timestamp exchange and an estimator every client runs.
//!
//! The server's monotonic clock is the one reference. A client sends `clock_ping` at t0 (its own
//! clock), the server stamps t1 on receipt and t2 on reply, the client reads the pong at t3. Then
//!
//! * offset (server minus client) = ((t1 - t0) + (t2 - t3)) / 2
//! * round trip = (t3 - t0) - (t2 - t1)
//!
//! and, whatever the path asymmetry, the true offset lies within rtt / 2 of that estimate. The
//! estimator keeps the last samples and uses the one whose bound is tightest *now*: its rtt / 2,
//! plus both clocks' read resolution, plus drift since it was taken at a worst-case rate.

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// One completed ping/pong exchange. All in µs; t0, t3 on the client clock, t1, t2 on the server's.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ClockSample {
    pub t0_client_tx_us: i64,
    pub t1_server_rx_us: i64,
    pub t2_server_tx_us: i64,
    pub t3_client_rx_us: i64,
}

impl ClockSample {
    /// Server minus client, µs (rounded toward negative infinity on odd sums).
    pub fn offset_us(&self) -> i64 {
        // In i128: stamps from a broken or hostile peer must not overflow.
        let sum = (i128::from(self.t1_server_rx_us) - i128::from(self.t0_client_tx_us))
            + (i128::from(self.t2_server_tx_us) - i128::from(self.t3_client_rx_us));
        saturate(sum.div_euclid(2))
    }

    /// Network round trip, µs, excluding the server's own processing time.
    pub fn rtt_us(&self) -> i64 {
        saturate(
            (i128::from(self.t3_client_rx_us) - i128::from(self.t0_client_tx_us))
                - (i128::from(self.t2_server_tx_us) - i128::from(self.t1_server_rx_us)),
        )
    }
}

/// `x` clamped into `i64`.
fn saturate(x: i128) -> i64 {
    i64::try_from(x).unwrap_or(if x < 0 { i64::MIN } else { i64::MAX })
}

/// What a client knows about its clock relative to the server's; sent in `clock_report`.
#[derive(Serialize, Deserialize, Debug, Clone, Copy, PartialEq, Eq)]
pub struct ClockEstimate {
    /// Add to a client time to get server time.
    pub offset_us: i64,
    /// Round trip of the sample the estimate comes from.
    pub rtt_us: i64,
    /// The true offset is within ± this of `offset_us`.
    pub uncertainty_us: i64,
    /// Valid samples received so far.
    pub n_samples: u32,
}

impl ClockEstimate {
    /// Map a time on the client's clock onto the server clock.
    /// Saturating: a client's report may hold any number.
    pub fn server_from_client_us(&self, t_client_us: i64) -> i64 {
        t_client_us.saturating_add(self.offset_us)
    }
}

/// A sample that cannot be the result of a real exchange.
#[derive(Debug, Error, Clone, PartialEq, Eq)]
pub enum ClockSampleError {
    #[error("server stamps go backwards (t1 {t1_us} µs > t2 {t2_us} µs)")]
    ServerStampsReversed { t1_us: i64, t2_us: i64 },
    #[error("round trip is negative ({rtt_us} µs): the pong came before the ping")]
    NegativeRoundTrip { rtt_us: i64 },
}

/// Settings of a [`ClockEstimator`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClockEstimatorConfig {
    /// How many recent samples to keep.
    pub window: usize,
    /// Resolution of the client's clock read (browser `performance.now()` is coarsened to 100 µs
    /// unless the page is cross-origin isolated, then 5 µs).
    pub client_resolution_us: i64,
    /// Resolution of the server clock read.
    pub server_resolution_us: i64,
    /// Worst-case relative drift between the two clocks, parts per million.
    pub max_drift_ppm: i64,
}

impl Default for ClockEstimatorConfig {
    fn default() -> Self {
        Self {
            window: 32,
            client_resolution_us: 100,
            server_resolution_us: 1,
            max_drift_ppm: 100,
        }
    }
}

/// Keeps recent samples and answers with the tightest-bounded offset.
#[derive(Debug, Clone)]
pub struct ClockEstimator {
    config: ClockEstimatorConfig,
    /// Ring of the last `config.window` samples.
    samples: Vec<ClockSample>,
    next: usize,
    n_samples: u32,
}

impl ClockEstimator {
    pub fn new(config: ClockEstimatorConfig) -> Self {
        let window = config.window.max(1);
        Self {
            config: ClockEstimatorConfig { window, ..config },
            samples: Vec::new(),
            next: 0,
            n_samples: 0,
        }
    }

    /// Record one exchange; impossible samples are refused and change nothing.
    pub fn add(&mut self, sample: ClockSample) -> Result<(), ClockSampleError> {
        if sample.t1_server_rx_us > sample.t2_server_tx_us {
            return Err(ClockSampleError::ServerStampsReversed {
                t1_us: sample.t1_server_rx_us,
                t2_us: sample.t2_server_tx_us,
            });
        }
        let rtt_us = sample.rtt_us();
        if rtt_us < 0 {
            return Err(ClockSampleError::NegativeRoundTrip { rtt_us });
        }
        if self.samples.len() < self.config.window {
            self.samples.push(sample);
        } else {
            self.samples[self.next] = sample;
        }
        self.next = (self.next + 1) % self.config.window;
        self.n_samples = self.n_samples.saturating_add(1);
        Ok(())
    }

    /// Forget every sample (e.g. after reconnecting to a restarted server).
    pub fn reset(&mut self) {
        self.samples.clear();
        self.next = 0;
        self.n_samples = 0;
    }

    /// Bound on the offset error of `sample` if used at client time `now_client_us`.
    fn bound_us(&self, sample: &ClockSample, now_client_us: i64) -> i64 {
        let age_us = now_client_us.saturating_sub(sample.t3_client_rx_us).max(0);
        // Half the round trip, rounded up; each clock read may be off by its resolution.
        (sample.rtt_us().saturating_add(1) / 2)
            .saturating_add(self.config.client_resolution_us)
            .saturating_add(self.config.server_resolution_us)
            .saturating_add(age_us.saturating_mul(self.config.max_drift_ppm) / 1_000_000)
    }

    /// The best estimate at client time `now_client_us`, or `None` before the first sample.
    pub fn estimate(&self, now_client_us: i64) -> Option<ClockEstimate> {
        let best = self
            .samples
            .iter()
            .min_by_key(|s| self.bound_us(s, now_client_us))?;
        Some(ClockEstimate {
            offset_us: best.offset_us(),
            rtt_us: best.rtt_us(),
            uncertainty_us: self.bound_us(best, now_client_us),
            n_samples: self.n_samples,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An exchange with a true offset, one-way delays and server processing time.
    fn exchange(t0: i64, offset: i64, up_us: i64, proc_us: i64, down_us: i64) -> ClockSample {
        let t1 = t0 + up_us + offset;
        let t2 = t1 + proc_us;
        let t3 = t2 - offset + down_us;
        ClockSample {
            t0_client_tx_us: t0,
            t1_server_rx_us: t1,
            t2_server_tx_us: t2,
            t3_client_rx_us: t3,
        }
    }

    #[test]
    fn symmetric_path_gives_exact_offset() {
        let s = exchange(1_000, 123_456, 300, 50, 300);
        assert_eq!(s.offset_us(), 123_456);
        assert_eq!(s.rtt_us(), 600);
    }

    #[test]
    fn true_offset_always_within_half_rtt() {
        // Worst asymmetry: the whole round trip on one leg.
        for (up, down) in [(0, 900), (900, 0), (450, 450), (1, 2)] {
            let s = exchange(10, -5_000, up, 40, down);
            let err = (s.offset_us() - -5_000).abs();
            assert!(err * 2 <= s.rtt_us() + 1, "err {err} rtt {}", s.rtt_us());
        }
    }

    #[test]
    fn estimator_prefers_the_tightest_sample_and_bounds_the_error() {
        let mut est = ClockEstimator::new(ClockEstimatorConfig::default());
        assert_eq!(est.estimate(0), None);
        let offset = 7_777_000;
        est.add(exchange(0, offset, 4_000, 10, 100)).unwrap(); // slow, asymmetric
        est.add(exchange(100_000, offset, 150, 10, 170)).unwrap(); // fast
        est.add(exchange(200_000, offset, 2_000, 10, 2_000))
            .unwrap();
        let e = est.estimate(210_000).unwrap();
        assert_eq!(e.rtt_us, 320);
        assert_eq!(e.n_samples, 3);
        assert!((e.offset_us - offset).abs() <= e.uncertainty_us);
        // rtt / 2 + client and server resolution + 100 ppm of the sample's 109.67 ms age.
        assert_eq!(e.uncertainty_us, 160 + 100 + 1 + 10);
        assert_eq!(e.server_from_client_us(5), 5 + e.offset_us);
    }

    #[test]
    fn old_samples_lose_to_fresh_ones_as_drift_accumulates() {
        let mut est = ClockEstimator::new(ClockEstimatorConfig::default());
        est.add(exchange(0, 0, 100, 0, 100)).unwrap(); // rtt 200
        est.add(exchange(100_000_000, 0, 500, 0, 500)).unwrap(); // rtt 1000, 100 s later
        // At 100 s, the old sample has drifted by 10 ms worth of bound: the fresh one wins.
        assert_eq!(est.estimate(100_001_000).unwrap().rtt_us, 1_000);
    }

    #[test]
    fn window_forgets_the_oldest() {
        let mut est = ClockEstimator::new(ClockEstimatorConfig {
            window: 2,
            ..Default::default()
        });
        est.add(exchange(0, 0, 10, 0, 10)).unwrap();
        est.add(exchange(1_000, 0, 500, 0, 500)).unwrap();
        est.add(exchange(2_000, 0, 400, 0, 400)).unwrap();
        let e = est.estimate(3_000).unwrap();
        assert_eq!(e.rtt_us, 800);
        assert_eq!(e.n_samples, 3);
        est.reset();
        assert_eq!(est.estimate(3_000), None);
    }

    #[test]
    fn impossible_samples_are_refused() {
        let mut est = ClockEstimator::new(ClockEstimatorConfig::default());
        let reversed = ClockSample {
            t0_client_tx_us: 0,
            t1_server_rx_us: 10,
            t2_server_tx_us: 5,
            t3_client_rx_us: 20,
        };
        assert!(matches!(
            est.add(reversed),
            Err(ClockSampleError::ServerStampsReversed { .. })
        ));
        let negative = ClockSample {
            t0_client_tx_us: 0,
            t1_server_rx_us: 0,
            t2_server_tx_us: 100,
            t3_client_rx_us: 50,
        };
        assert!(matches!(
            est.add(negative),
            Err(ClockSampleError::NegativeRoundTrip { rtt_us: -50 })
        ));
        assert_eq!(est.estimate(0), None);
    }
}
