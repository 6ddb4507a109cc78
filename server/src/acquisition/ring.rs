//! One ring buffer per EEG stream: bounded memory, a server-clock timestamp on every frame,
//! windows and epochs cut by timestamp, and the stream's health watched as it arrives (missing
//! samples, timestamp jumps, sample-rate drift, non-finite values). A window that overlaps a
//! gap is refused, so no decision is ever made on data that is not there.

use std::collections::VecDeque;

use thiserror::Error;

/// Something noteworthy about the incoming stream, placed on the server clock.
#[derive(Debug, Clone, PartialEq)]
pub enum StreamEvent {
    /// Frames are missing between `t_before_us` and `t_after_us` (estimated count).
    Gap {
        t_before_us: i64,
        t_after_us: i64,
        missing: u64,
    },
    /// A timestamp went backwards or leapt ahead by more than `JUMP_S`; the frame was kept at
    /// its stated time and the interval is treated as a gap.
    TimestampJump { t_before_us: i64, t_after_us: i64 },
    /// The measured rate over the last `DRIFT_WINDOW_S` differs from the nominal rate by more
    /// than `DRIFT_TOLERANCE`.
    RateDrift { nominal_hz: f64, measured_hz: f64 },
    /// A frame held a NaN or infinite sample; the frame is stored and marked as a gap.
    NonFinite { t_us: i64, channel: usize },
}

/// Why a push or a window was refused.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum RingError {
    #[error("{n_values} values is not a whole number of {n_channels}-channel frames")]
    Shape { n_values: usize, n_channels: usize },
    #[error("{n_frames} frames but {n_timestamps} timestamps")]
    Timestamps {
        n_frames: usize,
        n_timestamps: usize,
    },
    #[error("window [{start_us}, {end_us}) µs is not complete yet (data up to {newest_us} µs)")]
    NotYet {
        start_us: i64,
        end_us: i64,
        newest_us: i64,
    },
    #[error("window starting at {start_us} µs is older than the buffer (oldest {oldest_us} µs)")]
    Evicted { start_us: i64, oldest_us: i64 },
    #[error("window [{start_us}, {end_us}) µs overlaps a gap [{gap_start_us}, {gap_end_us}) µs")]
    ContainsGap {
        start_us: i64,
        end_us: i64,
        gap_start_us: i64,
        gap_end_us: i64,
    },
    #[error("window length must be positive (got {window_s} s)")]
    Length { window_s: f64 },
}

/// A period longer than this many nominal periods counts as missing samples.
const GAP_PERIODS: f64 = 1.5;
/// A step of more than this, or any step backwards, is a timestamp jump.
const JUMP_S: f64 = 1.0;
/// Rate drift is judged over this much data.
const DRIFT_WINDOW_S: f64 = 10.0;
/// Relative rate error that counts as drift (0.5 %: far beyond crystal tolerances).
const DRIFT_TOLERANCE: f64 = 5e-3;

/// The ring buffer of one stream.
#[derive(Debug)]
pub struct StreamRing {
    n_channels: usize,
    sfreq_hz: f64,
    capacity: usize,
    /// Frame-major samples, `capacity * n_channels`, written circularly.
    data: Vec<f32>,
    t_us: Vec<i64>,
    /// Frames ever written; the newest frame is at `(written - 1) % capacity`.
    written: u64,
    /// Intervals `[start, end)` in µs known to lack data, oldest first.
    gaps: VecDeque<(i64, i64)>,
    drift_reported: bool,
}

impl StreamRing {
    /// A ring holding the last `capacity_s` seconds of `n_channels` at `sfreq_hz`.
    pub fn new(n_channels: usize, sfreq_hz: f64, capacity_s: f64) -> Self {
        let capacity = ((capacity_s * sfreq_hz).ceil() as usize).max(1);
        Self {
            n_channels,
            sfreq_hz,
            capacity,
            data: vec![0.0; capacity * n_channels],
            t_us: vec![0; capacity],
            written: 0,
            gaps: VecDeque::new(),
            drift_reported: false,
        }
    }

    pub fn n_channels(&self) -> usize {
        self.n_channels
    }

    pub fn sfreq_hz(&self) -> f64 {
        self.sfreq_hz
    }

    /// Frames currently held.
    pub fn len(&self) -> usize {
        self.written.min(self.capacity as u64) as usize
    }

    pub fn is_empty(&self) -> bool {
        self.written == 0
    }

    fn slot(&self, frame: u64) -> usize {
        (frame % self.capacity as u64) as usize
    }

    fn period_us(&self) -> f64 {
        1e6 / self.sfreq_hz
    }

    /// Server-clock time of the oldest and newest frames held.
    pub fn span_us(&self) -> Option<(i64, i64)> {
        if self.written == 0 {
            return None;
        }
        let oldest = self.written - self.len() as u64;
        Some((
            self.t_us[self.slot(oldest)],
            self.t_us[self.slot(self.written - 1)],
        ))
    }

    /// Appends frames (frame-major `n_frames * n_channels`) with their server-clock times;
    /// returns what it noticed about the stream. Nothing is dropped: a bad frame is stored and
    /// its interval marked as a gap.
    pub fn push(&mut self, frames: &[f32], t_us: &[i64]) -> Result<Vec<StreamEvent>, RingError> {
        if !frames.len().is_multiple_of(self.n_channels) {
            return Err(RingError::Shape {
                n_values: frames.len(),
                n_channels: self.n_channels,
            });
        }
        let n_frames = frames.len() / self.n_channels;
        if n_frames != t_us.len() {
            return Err(RingError::Timestamps {
                n_frames,
                n_timestamps: t_us.len(),
            });
        }
        let mut events = Vec::new();
        let period = self.period_us();
        for (frame, &t) in frames.chunks_exact(self.n_channels).zip(t_us) {
            if self.written > 0 {
                let prev = self.t_us[self.slot(self.written - 1)];
                let dt = (t - prev) as f64;
                if dt <= 0.0 || dt > JUMP_S * 1e6 {
                    events.push(StreamEvent::TimestampJump {
                        t_before_us: prev,
                        t_after_us: t,
                    });
                    self.mark_gap(prev.min(t), prev.max(t));
                } else if dt > GAP_PERIODS * period {
                    let missing = ((dt / period).round() as u64).saturating_sub(1).max(1);
                    events.push(StreamEvent::Gap {
                        t_before_us: prev,
                        t_after_us: t,
                        missing,
                    });
                    self.mark_gap(prev + 1, t);
                }
            }
            if let Some(channel) = frame.iter().position(|v| !v.is_finite()) {
                events.push(StreamEvent::NonFinite { t_us: t, channel });
                self.mark_gap(t, t + period.ceil() as i64);
            }
            let slot = self.slot(self.written);
            self.data[slot * self.n_channels..(slot + 1) * self.n_channels].copy_from_slice(frame);
            self.t_us[slot] = t;
            self.written += 1;
        }
        if let Some(event) = self.check_drift() {
            events.push(event);
        }
        self.forget_old_gaps();
        Ok(events)
    }

    fn mark_gap(&mut self, start_us: i64, end_us: i64) {
        // Merge with the newest gap when they touch, so a long outage is one interval.
        if let Some(last) = self.gaps.back_mut()
            && start_us <= last.1
        {
            last.1 = last.1.max(end_us);
            return;
        }
        self.gaps.push_back((start_us, end_us));
    }

    fn forget_old_gaps(&mut self) {
        if let Some((oldest, _)) = self.span_us() {
            while self.gaps.front().is_some_and(|g| g.1 < oldest) {
                self.gaps.pop_front();
            }
        }
    }

    /// Rate over the newest `DRIFT_WINDOW_S` of contiguous data, reported once per excursion.
    fn check_drift(&mut self) -> Option<StreamEvent> {
        let n = ((DRIFT_WINDOW_S * self.sfreq_hz) as u64).min(self.len() as u64);
        if n < (2.0 * self.sfreq_hz) as u64 {
            return None;
        }
        let newest = self.t_us[self.slot(self.written - 1)];
        let oldest = self.t_us[self.slot(self.written - n)];
        if self.gaps.iter().any(|g| g.1 > oldest && g.0 < newest) {
            return None;
        }
        let measured_hz = (n - 1) as f64 / ((newest - oldest) as f64 / 1e6);
        let off = (measured_hz / self.sfreq_hz - 1.0).abs() > DRIFT_TOLERANCE;
        if off && !self.drift_reported {
            self.drift_reported = true;
            return Some(StreamEvent::RateDrift {
                nominal_hz: self.sfreq_hz,
                measured_hz,
            });
        }
        if !off {
            self.drift_reported = false;
        }
        None
    }

    /// The `round(window_s * sfreq)` frames from the first one at or after `start_us`, as
    /// channel-major `(n_channels, n_samples)` f64 for the decoders. Refused while incomplete,
    /// once evicted, or when the window overlaps a gap.
    pub fn window(&self, start_us: i64, window_s: f64) -> Result<Vec<f64>, RingError> {
        if window_s.is_nan() || window_s <= 0.0 {
            return Err(RingError::Length { window_s });
        }
        let n_samples = (window_s * self.sfreq_hz).round() as usize;
        let end_us = start_us + (window_s * 1e6).round() as i64;
        let Some((oldest_us, newest_us)) = self.span_us() else {
            return Err(RingError::NotYet {
                start_us,
                end_us,
                newest_us: i64::MIN,
            });
        };
        if start_us < oldest_us {
            return Err(RingError::Evicted {
                start_us,
                oldest_us,
            });
        }
        if let Some(&(gap_start_us, gap_end_us)) =
            self.gaps.iter().find(|g| g.0 < end_us && g.1 > start_us)
        {
            return Err(RingError::ContainsGap {
                start_us,
                end_us,
                gap_start_us,
                gap_end_us,
            });
        }
        // First held frame at or after start_us (timestamps are increasing outside gaps).
        let held = self.len() as u64;
        let first_frame = self.written - held;
        let (mut lo, mut hi) = (first_frame, self.written);
        while lo < hi {
            let mid = lo + (hi - lo) / 2;
            if self.t_us[self.slot(mid)] < start_us {
                lo = mid + 1;
            } else {
                hi = mid;
            }
        }
        if lo + n_samples as u64 > self.written {
            return Err(RingError::NotYet {
                start_us,
                end_us,
                newest_us,
            });
        }
        let mut out = vec![0.0; self.n_channels * n_samples];
        for s in 0..n_samples {
            let slot = self.slot(lo + s as u64);
            for c in 0..self.n_channels {
                out[c * n_samples + s] = f64::from(self.data[slot * self.n_channels + c]);
            }
        }
        Ok(out)
    }

    /// The newest `round(window_s * sfreq)` frames: their first frame's server time and the
    /// window as [`StreamRing::window`] gives it. Refused while the ring holds fewer frames, or
    /// when those frames overlap a gap.
    pub fn latest(&self, window_s: f64) -> Result<(i64, Vec<f64>), RingError> {
        if window_s.is_nan() || window_s <= 0.0 {
            return Err(RingError::Length { window_s });
        }
        let n_samples = ((window_s * self.sfreq_hz).round() as u64).max(1);
        let newest_us = self.span_us().map_or(i64::MIN, |s| s.1);
        if n_samples > self.len() as u64 {
            let period_us = self.period_us();
            return Err(RingError::NotYet {
                start_us: newest_us.saturating_sub((n_samples as f64 * period_us).round() as i64),
                end_us: newest_us,
                newest_us,
            });
        }
        let start_us = self.t_us[self.slot(self.written - n_samples)];
        Ok((start_us, self.window(start_us, window_s)?))
    }

    /// The epoch `[t_event + offset_s, + window_s)` around an event (e.g. a stimulus onset).
    pub fn epoch(
        &self,
        t_event_us: i64,
        offset_s: f64,
        window_s: f64,
    ) -> Result<Vec<f64>, RingError> {
        self.window(t_event_us + (offset_s * 1e6).round() as i64, window_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `n` frames of 2 channels at 100 Hz from `t0_us`; channel c of frame i is `i * 10 + c`.
    fn frames(first: usize, n: usize) -> (Vec<f32>, Vec<i64>) {
        let data = (first..first + n)
            .flat_map(|i| [(i * 10) as f32, (i * 10 + 1) as f32])
            .collect();
        let t = (first..first + n).map(|i| i as i64 * 10_000).collect();
        (data, t)
    }

    #[test]
    fn windows_are_cut_by_timestamp_channel_major() {
        let mut ring = StreamRing::new(2, 100.0, 5.0);
        let (x, t) = frames(0, 300);
        assert_eq!(ring.push(&x, &t), Ok(vec![]));
        let w = ring.window(1_000_000, 0.05).unwrap();
        assert_eq!(
            w,
            vec![
                1000.0, 1010.0, 1020.0, 1030.0, 1040.0, 1001.0, 1011.0, 1021.0, 1031.0, 1041.0
            ]
        );
        // A start between samples takes the next one; an epoch is relative to its event.
        assert_eq!(ring.window(1_000_001, 0.01).unwrap(), vec![1010.0, 1011.0]);
        assert_eq!(
            ring.epoch(500_000, 0.5, 0.01).unwrap(),
            vec![1000.0, 1001.0]
        );
        assert!(matches!(
            ring.window(2_950_000, 0.1),
            Err(RingError::NotYet { .. })
        ));
    }

    #[test]
    fn the_latest_window_is_the_newest_frames() {
        let mut ring = StreamRing::new(2, 100.0, 5.0);
        assert!(matches!(ring.latest(0.1), Err(RingError::NotYet { .. })));
        let (x, t) = frames(0, 300);
        ring.push(&x, &t).unwrap();
        let (start_us, w) = ring.latest(0.03).unwrap();
        assert_eq!(start_us, 2_970_000);
        assert_eq!(w, vec![2970.0, 2980.0, 2990.0, 2971.0, 2981.0, 2991.0]);
        assert!(matches!(ring.latest(3.5), Err(RingError::NotYet { .. })));
        // A gap among the newest frames withholds the window.
        let (x, t) = frames(305, 10);
        ring.push(&x, &t).unwrap();
        assert!(matches!(
            ring.latest(0.2),
            Err(RingError::ContainsGap { .. })
        ));
        assert!(ring.latest(0.05).is_ok());
    }

    #[test]
    fn memory_is_bounded_and_old_windows_are_evicted() {
        let mut ring = StreamRing::new(2, 100.0, 1.0);
        for block in 0..10 {
            let (x, t) = frames(block * 50, 50);
            ring.push(&x, &t).unwrap();
        }
        assert_eq!(ring.len(), 100);
        assert_eq!(ring.span_us(), Some((4_000_000, 4_990_000)));
        assert!(matches!(
            ring.window(3_000_000, 0.1),
            Err(RingError::Evicted { .. })
        ));
        assert_eq!(
            ring.window(4_900_000, 0.02).unwrap(),
            vec![4900.0, 4910.0, 4901.0, 4911.0]
        );
    }

    #[test]
    fn missing_samples_are_reported_and_windows_over_them_refused() {
        let mut ring = StreamRing::new(2, 100.0, 10.0);
        let (x, t) = frames(0, 100);
        ring.push(&x, &t).unwrap();
        // Frames 100..=104 never arrive.
        let (x, t) = frames(105, 100);
        let events = ring.push(&x, &t).unwrap();
        assert_eq!(
            events,
            vec![StreamEvent::Gap {
                t_before_us: 990_000,
                t_after_us: 1_050_000,
                missing: 5
            }]
        );
        assert!(matches!(
            ring.window(950_000, 0.2),
            Err(RingError::ContainsGap { .. })
        ));
        assert!(ring.window(1_050_000, 0.5).is_ok());
        assert!(ring.window(400_000, 0.5).is_ok());
    }

    #[test]
    fn jumps_nan_and_drift_are_flagged_never_shifted() {
        let mut ring = StreamRing::new(2, 100.0, 30.0);
        let (x, t) = frames(0, 100);
        ring.push(&x, &t).unwrap();
        // Backwards by 0.5 s.
        let events = ring.push(&[1.0, 2.0], &[490_000]).unwrap();
        assert_eq!(
            events,
            vec![StreamEvent::TimestampJump {
                t_before_us: 990_000,
                t_after_us: 490_000
            }]
        );
        assert_eq!(
            ring.span_us().map(|s| s.1),
            Some(490_000),
            "stored at its stated time"
        );

        let mut ring = StreamRing::new(2, 100.0, 30.0);
        let (mut x, t) = frames(0, 50);
        x[21] = f32::NAN;
        let events = ring.push(&x, &t).unwrap();
        assert_eq!(
            events,
            vec![StreamEvent::NonFinite {
                t_us: 100_000,
                channel: 1
            }]
        );
        assert!(matches!(
            ring.window(50_000, 0.1),
            Err(RingError::ContainsGap { .. })
        ));

        // A device really running at 101 Hz while announcing 100 Hz.
        let mut ring = StreamRing::new(1, 100.0, 30.0);
        let x = vec![0.0; 1500];
        let t: Vec<i64> = (0..1500).map(|i| (i as f64 * 1e6 / 101.0) as i64).collect();
        let events = ring.push(&x, &t).unwrap();
        assert!(
            matches!(events.as_slice(), [StreamEvent::RateDrift { measured_hz, .. }] if (measured_hz - 101.0).abs() < 0.05),
            "{events:?}"
        );
    }

    #[test]
    fn bad_pushes_are_refused_without_storing_anything() {
        let mut ring = StreamRing::new(3, 100.0, 1.0);
        assert_eq!(
            ring.push(&[1.0; 4], &[0]),
            Err(RingError::Shape {
                n_values: 4,
                n_channels: 3
            })
        );
        assert_eq!(
            ring.push(&[1.0; 6], &[0]),
            Err(RingError::Timestamps {
                n_frames: 2,
                n_timestamps: 1
            })
        );
        assert!(ring.is_empty());
        assert_eq!(
            ring.window(0, 0.0),
            Err(RingError::Length { window_s: 0.0 })
        );
    }
}
