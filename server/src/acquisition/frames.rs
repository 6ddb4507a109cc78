//! What the participant page actually presented, frame by frame, for the simulated participant's
//! eye: the page's frame log (every frame's presentation time on the server clock and the
//! intensity of every flicker target) kept in a short bounded history.
//!
//! The stimulus controller feeds it as frame logs arrive ([`FrameFeed::push`]) and as flicker
//! screens go out ([`FrameFeed::flicker_screen`], which says which scene object each target
//! is); the simulator asks it for the intensity a target had at a server time
//! ([`Luminance::intensity`]). Only one page is followed: the first that sends frames, until it
//! has sent none for [`FOLLOW_TIMEOUT_US`] (closed, reloaded), when the next page that sends
//! is followed instead.

use std::collections::{BTreeMap, VecDeque};
use std::sync::Mutex;

use noir_protocol::ClientId;
use noir_protocol::stimulus::{FlickerTarget, FrameRecord};

/// Frames kept: 34 s at 60 Hz, 8.5 s at 240 Hz; far more than the visual latency needs.
pub const FEED_FRAMES: usize = 2_048;
/// A frame presented longer ago than this before the asked time is not "on screen" any more
/// (the page stopped presenting: hidden, closed, or its frame log is late).
pub const STALE_US: i64 = 100_000;
/// A followed page silent this long is dropped for the next one that sends frames.
pub const FOLLOW_TIMEOUT_US: i64 = 1_000_000;
/// Flicker screens whose target → object mapping is kept.
const FLICKERS_KEPT: usize = 64;

/// Which flicker target the simulated participant looks at.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TargetRef {
    /// Target `k` of whatever flicker is on screen (target order of the flicker screen).
    Index(usize),
    /// The target drawn on this scene object (its index in the scene's object list), while it
    /// flickers.
    Object(u32),
}

/// The luminance a page presented, as the simulated eye reads it.
pub trait Luminance: Send + Sync + std::fmt::Debug {
    /// Intensity in [0, 1] of `target` on the frame presented last at or before `t_us`
    /// (server clock); `None` when nothing was on screen for it then: no frame within
    /// [`STALE_US`], nothing flickering on that frame, or no such target.
    fn intensity(&self, target: TargetRef, t_us: i64) -> Option<f32>;
    /// The flicker `target` belongs to on the frame presented last at or before `t_us`: its
    /// frequency and when that flicker's first frame was presented. `None` when `target` was
    /// not flickering then (as for [`Luminance::intensity`]) or its frequency is not known.
    fn flicker(&self, target: TargetRef, t_us: i64) -> Option<FlickerOnScreen>;
    /// Presentation time of the newest frame received from the followed page, if any.
    fn covered_until_us(&self) -> Option<i64>;
}

/// A flicker as the page presented it: what a participant replayed from recorded trials
/// needs to start the matching trial at the flicker's onset.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlickerOnScreen {
    pub freq_hz: f64,
    /// Presentation time of the flicker screen's first frame, server clock.
    pub onset_us: i64,
}

#[derive(Debug)]
struct Frame {
    t_us: i64,
    screen_seq: u32,
    intensities: Vec<f32>,
}

#[derive(Debug, Default)]
struct Inner {
    /// The page followed, and when (server clock) it last sent frames.
    follow: Option<(ClientId, i64)>,
    frames: VecDeque<Frame>,
    /// Flicker screen seq → the scene object index and frequency of each target, in target
    /// order.
    flickers: BTreeMap<u32, Vec<(u32, f64)>>,
}

/// The bounded history of presented frames of the followed participant page.
#[derive(Debug, Default)]
pub struct FrameFeed {
    inner: Mutex<Inner>,
}

impl FrameFeed {
    pub fn new() -> Self {
        Self::default()
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        // Only plain data is mutated under the lock; a poisoned guard holds a usable history.
        self.inner
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// A flicker screen went out as `seq` with these targets.
    pub fn flicker_screen(&self, seq: u32, targets: &[FlickerTarget]) {
        let mut inner = self.lock();
        inner.flickers.insert(
            seq,
            targets
                .iter()
                .map(|t| (t.object_index, t.freq_hz))
                .collect(),
        );
        while inner.flickers.len() > FLICKERS_KEPT {
            inner.flickers.pop_first();
        }
    }

    /// A page's frame log for screen `screen_seq`, received at `now_us`. Frames of a page that
    /// is not followed are ignored, as are frames not newer than the newest kept (a page's log
    /// arrives in order; anything else is a duplicate).
    pub fn push(&self, client_id: ClientId, screen_seq: u32, frames: &[FrameRecord], now_us: i64) {
        let mut inner = self.lock();
        match inner.follow {
            Some((followed, last_us))
                if followed != client_id && now_us - last_us < FOLLOW_TIMEOUT_US =>
            {
                return;
            }
            _ => inner.follow = Some((client_id, now_us)),
        }
        for f in frames {
            if inner
                .frames
                .back()
                .is_some_and(|last| f.t_present_server_us <= last.t_us)
            {
                continue;
            }
            if inner.frames.len() == FEED_FRAMES {
                inner.frames.pop_front();
            }
            inner.frames.push_back(Frame {
                t_us: f.t_present_server_us,
                screen_seq,
                intensities: f.intensities.clone(),
            });
        }
    }

    /// Frames held.
    pub fn len(&self) -> usize {
        self.lock().frames.len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

impl Inner {
    /// The frame presented last at or before `t_us`, and its index, unless it is stale.
    fn frame_at(&self, t_us: i64) -> Option<(usize, &Frame)> {
        let after = self.frames.partition_point(|f| f.t_us <= t_us);
        let k = after.checked_sub(1)?;
        let frame = self.frames.get(k)?;
        (t_us - frame.t_us <= STALE_US).then_some((k, frame))
    }

    /// Which of `frame`'s targets `target` is.
    fn target_index(&self, frame: &Frame, target: TargetRef) -> Option<usize> {
        match target {
            TargetRef::Index(k) => Some(k),
            TargetRef::Object(object) => self
                .flickers
                .get(&frame.screen_seq)?
                .iter()
                .position(|&(o, _)| o == object),
        }
    }
}

impl Luminance for FrameFeed {
    fn intensity(&self, target: TargetRef, t_us: i64) -> Option<f32> {
        let inner = self.lock();
        let (_, frame) = inner.frame_at(t_us)?;
        let k = inner.target_index(frame, target)?;
        frame.intensities.get(k).copied()
    }

    fn flicker(&self, target: TargetRef, t_us: i64) -> Option<FlickerOnScreen> {
        let inner = self.lock();
        let (at, frame) = inner.frame_at(t_us)?;
        let k = inner.target_index(frame, target)?;
        frame.intensities.get(k)?;
        let &(_, freq_hz) = inner.flickers.get(&frame.screen_seq)?.get(k)?;
        // The flicker's first frame: back through the frames of the same screen.
        let first = inner
            .frames
            .range(..=at)
            .rev()
            .take_while(|f| f.screen_seq == frame.screen_seq)
            .last()?;
        Some(FlickerOnScreen {
            freq_hz,
            onset_us: first.t_us,
        })
    }

    fn covered_until_us(&self) -> Option<i64> {
        self.lock().frames.back().map(|f| f.t_us)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frames(
        first_us: i64,
        n: usize,
        intensities: impl Fn(usize) -> Vec<f32>,
    ) -> Vec<FrameRecord> {
        (0..n)
            .map(|k| FrameRecord {
                index: k as u64,
                t_present_server_us: first_us + k as i64 * 16_667,
                n_missed_before: 0,
                intensities: intensities(k),
            })
            .collect()
    }

    #[test]
    fn the_frame_on_screen_at_a_time_gives_each_targets_intensity() {
        let feed = FrameFeed::new();
        assert_eq!(feed.intensity(TargetRef::Index(0), 0), None);
        feed.push(
            1,
            7,
            &frames(1_000_000, 6, |k| vec![(k % 2) as f32, 0.25]),
            1_100_000,
        );
        // Frame 2 is presented at 1_033_334 µs and stays up until frame 3.
        assert_eq!(feed.intensity(TargetRef::Index(0), 1_033_334), Some(0.0));
        assert_eq!(feed.intensity(TargetRef::Index(0), 1_049_000), Some(0.0));
        assert_eq!(feed.intensity(TargetRef::Index(0), 1_050_001), Some(1.0));
        assert_eq!(feed.intensity(TargetRef::Index(1), 1_050_001), Some(0.25));
        assert_eq!(
            feed.intensity(TargetRef::Index(2), 1_050_001),
            None,
            "no third target"
        );
        assert_eq!(
            feed.intensity(TargetRef::Index(0), 999_999),
            None,
            "before any frame"
        );
        // Past the last frame by more than STALE_US: the page stopped presenting.
        let last = 1_000_000 + 5 * 16_667;
        assert_eq!(
            feed.intensity(TargetRef::Index(0), last + STALE_US),
            Some(1.0)
        );
        assert_eq!(
            feed.intensity(TargetRef::Index(0), last + STALE_US + 1),
            None
        );
        assert_eq!(feed.covered_until_us(), Some(last));
    }

    #[test]
    fn nothing_flickering_is_no_intensity_and_objects_map_through_the_screen() {
        let feed = FrameFeed::new();
        let targets = [3u32, 1].map(|object_index| FlickerTarget {
            object_index,
            freq_hz: 10.0,
            phase_rad: 0.0,
        });
        feed.flicker_screen(9, &targets);
        feed.push(1, 8, &frames(0, 3, |_| vec![]), 50_000);
        feed.push(1, 9, &frames(50_001, 3, |_| vec![0.1, 0.9]), 100_000);
        assert_eq!(
            feed.intensity(TargetRef::Index(0), 20_000),
            None,
            "blank screen"
        );
        assert_eq!(feed.intensity(TargetRef::Object(1), 60_000), Some(0.9));
        assert_eq!(feed.intensity(TargetRef::Object(3), 60_000), Some(0.1));
        assert_eq!(
            feed.intensity(TargetRef::Object(0), 60_000),
            None,
            "not flickering"
        );
        let on = FlickerOnScreen {
            freq_hz: 10.0,
            onset_us: 50_001,
        };
        assert_eq!(feed.flicker(TargetRef::Object(1), 90_000), Some(on));
        assert_eq!(feed.flicker(TargetRef::Index(0), 50_001), Some(on));
        assert_eq!(feed.flicker(TargetRef::Object(0), 90_000), None);
        assert_eq!(feed.flicker(TargetRef::Object(1), 20_000), None, "blank");
    }

    #[test]
    fn one_page_is_followed_until_it_goes_quiet_and_memory_is_bounded() {
        let feed = FrameFeed::new();
        feed.push(1, 1, &frames(0, 10, |_| vec![1.0]), 200_000);
        feed.push(2, 1, &frames(0, 20, |_| vec![0.0]), 300_000);
        assert_eq!(feed.len(), 10, "page 2 ignored while page 1 sends");
        feed.push(2, 1, &frames(2_000_000, 5, |_| vec![0.0]), 1_300_000);
        assert_eq!(feed.len(), 15, "page 1 silent for 1.1 s: page 2 followed");
        assert_eq!(feed.intensity(TargetRef::Index(0), 2_000_000), Some(0.0));
        // Duplicates and older frames are dropped; the history never exceeds FEED_FRAMES.
        feed.push(2, 1, &frames(2_000_000, 5, |_| vec![0.0]), 1_400_000);
        assert_eq!(feed.len(), 15);
        feed.push(
            2,
            1,
            &frames(3_000_000, FEED_FRAMES + 10, |_| vec![0.0]),
            1_500_000,
        );
        assert_eq!(feed.len(), FEED_FRAMES);
    }
}
