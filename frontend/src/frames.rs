//! Frame-interval statistics: which frames came late, per report period.
//!
//! Every `requestAnimationFrame` timestamp (client clock, µs) is pushed into a [`FrameTracker`].
//! The refresh interval is the median of the last [`REFRESH_WINDOW`] frame intervals, so a burst of
//! dropped frames in one period cannot redefine "normal". A frame is late when the interval since
//! its predecessor exceeds [`LATE_FACTOR`] refresh intervals.

use std::collections::VecDeque;

use noir_protocol::FrameStats;
use noir_protocol::clock::ClockEstimate;

/// A frame interval above this many refresh intervals means at least one refresh was missed.
pub const LATE_FACTOR: f64 = 1.5;

/// How many recent intervals define the refresh interval (4 s at 60 Hz).
pub const REFRESH_WINDOW: usize = 240;

/// Median of `values` (mean of the two middle ones for an even count, rounded toward negative
/// infinity), or `None` when empty. Reorders `values`.
pub fn median(values: &mut [i64]) -> Option<i64> {
    if values.is_empty() {
        return None;
    }
    values.sort_unstable();
    let mid = values.len() / 2;
    if values.len() % 2 == 1 {
        Some(values[mid])
    } else {
        Some((values[mid - 1] + values[mid]).div_euclid(2))
    }
}

/// Whether a frame interval means a missed refresh: `interval > LATE_FACTOR × refresh`.
pub fn is_late(interval_us: i64, refresh_interval_us: i64) -> bool {
    // 1.5 exactly, in integers: 2 × interval > 3 × refresh.
    interval_us.saturating_mul(2) > refresh_interval_us.saturating_mul(3)
}

/// Statistics of one report period on the client clock; [`FramePeriod::to_wire`] stamps it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FramePeriod {
    /// Index of the period's first frame; frames count from 0 at page load.
    pub first_frame: u64,
    pub n_frames: u32,
    pub n_late: u32,
    pub t_first_client_us: i64,
    pub t_last_client_us: i64,
    /// Median and largest interval ending in this period (0 when there is none yet).
    pub median_interval_us: i64,
    pub max_interval_us: i64,
}

impl FramePeriod {
    /// The wire form, with both ends mapped onto the server clock.
    pub fn to_wire(&self, estimate: &ClockEstimate) -> FrameStats {
        FrameStats {
            first_frame: self.first_frame,
            n_frames: self.n_frames,
            n_late: self.n_late,
            t_first_server_us: estimate.server_from_client_us(self.t_first_client_us),
            t_last_server_us: estimate.server_from_client_us(self.t_last_client_us),
            median_interval_us: self.median_interval_us,
            max_interval_us: self.max_interval_us,
        }
    }
}

/// Collects frame timestamps and cuts them into report periods.
#[derive(Debug, Clone, Default)]
pub struct FrameTracker {
    /// Frames pushed since page load.
    n_frames_total: u64,
    t_last_us: Option<i64>,
    /// The open period: first frame index and time, and the intervals ending in it.
    period_first: Option<(u64, i64)>,
    period_n_frames: u32,
    period_intervals_us: Vec<i64>,
    /// The last [`REFRESH_WINDOW`] intervals, oldest first.
    recent_intervals_us: VecDeque<i64>,
}

impl FrameTracker {
    pub fn new() -> Self {
        Self::default()
    }

    /// Record a presented frame at `t_client_us`; returns its index.
    pub fn push(&mut self, t_client_us: i64) -> u64 {
        let index = self.n_frames_total;
        if let Some(t_prev) = self.t_last_us {
            let interval_us = t_client_us - t_prev;
            self.period_intervals_us.push(interval_us);
            if self.recent_intervals_us.len() == REFRESH_WINDOW {
                self.recent_intervals_us.pop_front();
            }
            self.recent_intervals_us.push_back(interval_us);
        }
        if self.period_first.is_none() {
            self.period_first = Some((index, t_client_us));
        }
        self.period_n_frames = self.period_n_frames.saturating_add(1);
        self.t_last_us = Some(t_client_us);
        self.n_frames_total += 1;
        index
    }

    /// Frames pushed since page load.
    pub fn n_frames_total(&self) -> u64 {
        self.n_frames_total
    }

    /// The median of recent frame intervals (the display's refresh interval), µs.
    pub fn refresh_interval_us(&self) -> Option<i64> {
        let mut recent: Vec<i64> = self.recent_intervals_us.iter().copied().collect();
        median(&mut recent)
    }

    /// Close the open period and return its statistics; `None` when no frame came since the last.
    pub fn take_period(&mut self) -> Option<FramePeriod> {
        let (first_frame, t_first_client_us) = self.period_first.take()?;
        let t_last_client_us = self.t_last_us.unwrap_or(t_first_client_us);
        let mut intervals = std::mem::take(&mut self.period_intervals_us);
        let max_interval_us = intervals.iter().copied().max().unwrap_or(0);
        let n_late = match self.refresh_interval_us() {
            Some(refresh_us) => intervals
                .iter()
                .filter(|&&i| is_late(i, refresh_us))
                .count(),
            None => 0,
        };
        let median_interval_us = median(&mut intervals).unwrap_or(0);
        let n_frames = std::mem::take(&mut self.period_n_frames);
        Some(FramePeriod {
            first_frame,
            n_frames,
            n_late: u32::try_from(n_late).unwrap_or(u32::MAX),
            t_first_client_us,
            t_last_client_us,
            median_interval_us,
            max_interval_us,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_of_odd_even_and_empty() {
        assert_eq!(median(&mut []), None);
        assert_eq!(median(&mut [5]), Some(5));
        assert_eq!(median(&mut [9, 1, 5]), Some(5));
        assert_eq!(median(&mut [4, 1, 3, 2]), Some(2));
        assert_eq!(median(&mut [-3, -2]), Some(-3));
    }

    #[test]
    fn late_means_more_than_one_and_a_half_refreshes() {
        assert!(!is_late(16_667, 16_667));
        assert!(!is_late(25_000, 16_667)); // 1.49994 refreshes
        assert!(is_late(25_001, 16_667));
        assert!(!is_late(24, 16));
        assert!(is_late(25, 16));
    }

    /// Frames at 60 Hz (16 667 µs) starting at `t0`, with the listed frame numbers skipped.
    fn frames_60hz(t0: i64, n: i64, dropped: &[i64]) -> Vec<i64> {
        (0..n)
            .filter(|k| !dropped.contains(k))
            .map(|k| t0 + k * 16_667)
            .collect()
    }

    #[test]
    fn periods_count_late_frames_against_the_refresh_interval() {
        let mut tracker = FrameTracker::new();
        assert_eq!(tracker.take_period(), None);
        // One second at 60 Hz where frames 10 and 30, 31 were dropped.
        for t in frames_60hz(1_000_000, 60, &[10, 30, 31]) {
            tracker.push(t);
        }
        let p = tracker.take_period().unwrap();
        assert_eq!(p.first_frame, 0);
        assert_eq!(p.n_frames, 57);
        assert_eq!(p.n_late, 2);
        assert_eq!(p.t_first_client_us, 1_000_000);
        assert_eq!(p.t_last_client_us, 1_000_000 + 59 * 16_667);
        assert_eq!(p.median_interval_us, 16_667);
        assert_eq!(p.max_interval_us, 3 * 16_667);
        assert_eq!(tracker.refresh_interval_us(), Some(16_667));
        assert_eq!(tracker.take_period(), None);

        // The next period starts with the interval that crosses the boundary.
        tracker.push(1_000_000 + 61 * 16_667);
        let p = tracker.take_period().unwrap();
        assert_eq!((p.first_frame, p.n_frames, p.n_late), (57, 1, 1));
        assert_eq!(p.max_interval_us, 2 * 16_667);
        assert_eq!(tracker.n_frames_total(), 58);
    }

    #[test]
    fn first_frame_alone_has_no_interval() {
        let mut tracker = FrameTracker::new();
        assert_eq!(tracker.push(500), 0);
        let p = tracker.take_period().unwrap();
        assert_eq!(
            (
                p.n_frames,
                p.n_late,
                p.median_interval_us,
                p.max_interval_us
            ),
            (1, 0, 0, 0)
        );
        assert_eq!(tracker.refresh_interval_us(), None);
    }

    #[test]
    fn a_bad_period_does_not_redefine_the_refresh_interval() {
        let mut tracker = FrameTracker::new();
        for t in frames_60hz(0, 200, &[]) {
            tracker.push(t);
        }
        tracker.take_period();
        // Now 20 frames at 30 Hz: every one of them is late against the 60 Hz history.
        let t0 = 199 * 16_667;
        for k in 1..=20 {
            tracker.push(t0 + k * 33_334);
        }
        let p = tracker.take_period().unwrap();
        assert_eq!(p.n_late, 20);
        assert_eq!(p.median_interval_us, 33_334);
    }

    #[test]
    fn wire_form_is_in_server_time() {
        let mut tracker = FrameTracker::new();
        tracker.push(100);
        tracker.push(16_767);
        let estimate = ClockEstimate {
            offset_us: 1_000,
            rtt_us: 300,
            uncertainty_us: 250,
            n_samples: 3,
        };
        let stats = tracker.take_period().unwrap().to_wire(&estimate);
        assert_eq!(
            (stats.t_first_server_us, stats.t_last_server_us),
            (1_100, 17_767)
        );
        assert_eq!((stats.n_frames, stats.median_interval_us), (2, 16_667));
    }
}
