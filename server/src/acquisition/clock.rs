//! The server clock as acquisition sees it, and another clock (LSL's) mapped onto it.
//!
//! Sources stamp every frame on the server clock. A source with its own clock (liblsl's
//! `local_clock`) is mapped with repeated offset measurements: the other clock is read between
//! two server-clock reads, so the true offset lies within half that bracket of the midpoint, the
//! way a page's clock exchange bounds its offset by rtt / 2. Of the recent measurements the one
//! whose bound is tightest *now* wins (its bracket plus [`DRIFT_PPM`] of drift since it was
//! taken), exactly as the pages choose theirs.

use std::collections::VecDeque;
use std::sync::Arc;

/// The server's one clock, µs since server start (see `crate::hub::ServerClock`).
pub trait Clock: Send + Sync {
    fn now_us(&self) -> i64;
}

impl Clock for crate::hub::ServerClock {
    fn now_us(&self) -> i64 {
        crate::hub::ServerClock::now_us(self)
    }
}

/// Drift allowed between the two clocks when judging an older measurement, parts per million.
pub const DRIFT_PPM: f64 = 100.0;
/// Reads of the other clock per measurement; the tightest bracket of them is kept.
const READS_PER_MEASUREMENT: usize = 8;
/// Measurements kept to choose from.
const KEPT: usize = 32;
/// Resolution of each clock read, µs (both are nanosecond monotonic clocks; 1 µs is generous).
const READ_RESOLUTION_US: f64 = 1.0;

/// One measurement of `other - server`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OffsetSample {
    /// When it was taken, server clock, µs.
    pub at_server_us: i64,
    /// Other clock minus server clock, µs.
    pub offset_us: f64,
    /// The true offset is within ± this of `offset_us` when it was taken.
    pub uncertainty_us: f64,
}

impl OffsetSample {
    /// The bound on this measurement's error at `now_us`: its bracket plus the drift since.
    pub fn bound_us(&self, now_us: i64) -> f64 {
        let age_us = (now_us - self.at_server_us).max(0) as f64;
        self.uncertainty_us + age_us * DRIFT_PPM * 1e-6
    }
}

/// The measurement from three reads: server, other, server.
pub fn bracket(server_before_us: i64, other_us: f64, server_after_us: i64) -> OffsetSample {
    let mid_us = (server_before_us as f64 + server_after_us as f64) / 2.0;
    OffsetSample {
        at_server_us: server_after_us,
        offset_us: other_us - mid_us,
        uncertainty_us: (server_after_us - server_before_us).max(0) as f64 / 2.0
            + READ_RESOLUTION_US,
    }
}

/// The sample with the smallest bound at `now_us`.
pub fn tightest<'a>(
    samples: impl IntoIterator<Item = &'a OffsetSample>,
    now_us: i64,
) -> Option<OffsetSample> {
    samples
        .into_iter()
        .min_by(|a, b| a.bound_us(now_us).total_cmp(&b.bound_us(now_us)))
        .copied()
}

/// Another clock (seconds) mapped onto the server clock (µs).
pub struct ClockMap {
    other_s: Box<dyn Fn() -> f64 + Send + Sync>,
    server: Arc<dyn Clock>,
    samples: VecDeque<OffsetSample>,
}

impl std::fmt::Debug for ClockMap {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ClockMap")
            .field("best", &self.best())
            .finish_non_exhaustive()
    }
}

impl ClockMap {
    /// Maps `other_s` (a monotonic clock in seconds) onto `server`, measuring once now.
    pub fn new(other_s: Box<dyn Fn() -> f64 + Send + Sync>, server: Arc<dyn Clock>) -> Self {
        let mut map = Self {
            other_s,
            server,
            samples: VecDeque::with_capacity(KEPT),
        };
        map.measure();
        map
    }

    /// Take a measurement (a few bracketed reads, the tightest kept) and return it.
    pub fn measure(&mut self) -> OffsetSample {
        let mut best: Option<OffsetSample> = None;
        for _ in 0..READS_PER_MEASUREMENT {
            let before = self.server.now_us();
            let other_us = (self.other_s)() * 1e6;
            let after = self.server.now_us();
            let s = bracket(before, other_us, after);
            if best.is_none_or(|b| s.uncertainty_us < b.uncertainty_us) {
                best = Some(s);
            }
        }
        // READS_PER_MEASUREMENT > 0, so `best` is set; the fallback only satisfies the types.
        let sample = best.unwrap_or(OffsetSample {
            at_server_us: self.server.now_us(),
            offset_us: 0.0,
            uncertainty_us: f64::INFINITY,
        });
        if self.samples.len() == KEPT {
            self.samples.pop_front();
        }
        self.samples.push_back(sample);
        sample
    }

    /// The measurement trusted now (tightest bound).
    pub fn best(&self) -> OffsetSample {
        let now_us = self.server.now_us();
        tightest(&self.samples, now_us).unwrap_or(OffsetSample {
            at_server_us: now_us,
            offset_us: 0.0,
            uncertainty_us: f64::INFINITY,
        })
    }

    /// Server-clock µs of `t_other_s` on the other clock.
    pub fn to_server_us(&self, t_other_s: f64) -> i64 {
        (t_other_s * 1e6 - self.best().offset_us).round() as i64
    }

    /// Other-clock seconds of `t_server_us`.
    pub fn to_other_s(&self, t_server_us: i64) -> f64 {
        (t_server_us as f64 + self.best().offset_us) / 1e6
    }

    /// The server clock this map reads.
    pub fn server(&self) -> &Arc<dyn Clock> {
        &self.server
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug)]
    struct Fixed(std::sync::atomic::AtomicI64);
    impl Clock for Fixed {
        fn now_us(&self) -> i64 {
            // Each read advances 3 µs, so brackets are never empty.
            self.0.fetch_add(3, std::sync::atomic::Ordering::SeqCst)
        }
    }

    #[test]
    fn a_bracket_bounds_the_offset_by_half_its_width() {
        let s = bracket(1_000, 5_000_000.0, 1_010);
        assert_eq!(s.offset_us, 5_000_000.0 - 1_005.0);
        assert_eq!(s.uncertainty_us, 5.0 + READ_RESOLUTION_US);
        assert_eq!(s.at_server_us, 1_010);
    }

    #[test]
    fn the_tightest_bound_now_wins_and_old_ones_age() {
        let sample = |at_server_us, uncertainty_us| OffsetSample {
            at_server_us,
            offset_us: 0.0,
            uncertainty_us,
        };
        // Taken 10 s before the others: 1 ms of drift allowance (100 ppm) on top of its 2 µs.
        let old_tight = sample(0, 2.0);
        let fresh_500 = sample(10_000_000, 500.0);
        let fresh_2000 = sample(10_000_000, 2_000.0);
        let now_us = 10_000_000;
        assert_eq!(old_tight.bound_us(now_us), 1_002.0);
        assert_eq!(tightest([&old_tight, &fresh_500], now_us), Some(fresh_500));
        assert_eq!(tightest([&old_tight, &fresh_2000], now_us), Some(old_tight));
        assert_eq!(tightest(std::iter::empty(), now_us), None);
    }

    #[test]
    fn a_clock_map_round_trips_between_the_clocks() {
        let server: Arc<dyn Clock> = Arc::new(Fixed(std::sync::atomic::AtomicI64::new(10_000)));
        // The other clock reads the server's time plus 42.5 s (reading does not advance it).
        let srv = Arc::clone(&server);
        let map = ClockMap::new(
            Box::new(move || (srv.now_us() as f64) / 1e6 + 42.5),
            Arc::clone(&server),
        );
        let best = map.best();
        assert!(
            (best.offset_us - 42.5e6).abs() <= best.uncertainty_us,
            "{best:?}"
        );
        let t_us = map.to_server_us(100.0);
        assert!((t_us as f64 - (100.0 - 42.5) * 1e6).abs() <= best.uncertainty_us + 1.0);
        assert!((map.to_other_s(t_us) - 100.0).abs() < 1e-5);
    }
}
