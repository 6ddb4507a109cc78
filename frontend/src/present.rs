//! What the participant page shows on each frame, decided frame by frame (pure: tested
//! natively). The page calls [`Presenter::frame`] once per animation frame with the frame's
//! estimated presentation time; the presenter switches to scheduled screens on the first frame
//! presented at or after their time (within half a refresh), keeps the flicker phase locked to
//! its first frame, and computes every target's intensity. Nothing here allocates per frame.

use noir_protocol::stimulus::{CursorPosition, FlickerMode, Screen};
use noir_stimulus::modulation;

use crate::render::scene::MAX_TARGETS;

/// Scene id of the photodiode test pattern (not a server scene).
pub const PATTERN_SCENE_ID: u64 = u64::MAX;

/// Most screens waiting for their time; the server sends a few hundred ms ahead, so this is
/// plenty. Beyond it the oldest waiting screen is dropped and reported.
const MAX_QUEUED: usize = 64;

/// A screen waiting for its time.
#[derive(Debug, Clone, PartialEq)]
struct Queued {
    seq: Option<u32>,
    screen: Screen,
    at_server_us: Option<i64>,
}

/// The running flicker's clock: t0 and the refresh count since.
#[derive(Debug, Clone, PartialEq)]
struct FlickerClock {
    mode: FlickerMode,
    n_targets: usize,
    freqs_hz: [f64; MAX_TARGETS],
    phases_rad: [f64; MAX_TARGETS],
    t0_client_us: i64,
    last_client_us: i64,
    /// Refreshes since t0: each interval counts as its rounded number of periods, so a dropped
    /// frame advances it by two and the phase of later frames is kept.
    k: u64,
}

/// What changed on this frame.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FrameChange {
    /// Screens that became visible on this frame, by seq (several when they came due at once;
    /// only the last is on screen).
    pub shown: Vec<u32>,
    /// The visible screen changed (the DOM text layer must follow).
    pub screen_changed: bool,
    /// A countdown's number changed (the DOM text must follow).
    pub countdown_changed: bool,
    /// Screens dropped because too many were waiting.
    pub dropped: Vec<u32>,
}

/// The page's stimulus state.
#[derive(Debug, Clone)]
pub struct Presenter {
    screen: Screen,
    seq: Option<u32>,
    onset_client_us: Option<i64>,
    queue: Vec<Queued>,
    flicker: Option<FlickerClock>,
    intensities: [f32; MAX_TARGETS],
    countdown_left: Option<u32>,
    change: FrameChange,
}

impl Default for Presenter {
    fn default() -> Self {
        Self::new(Screen::Fixation)
    }
}

impl Presenter {
    pub fn new(screen: Screen) -> Self {
        Self {
            screen,
            seq: None,
            onset_client_us: None,
            queue: Vec::with_capacity(MAX_QUEUED),
            flicker: None,
            intensities: [0.0; MAX_TARGETS],
            countdown_left: None,
            change: FrameChange {
                shown: Vec::with_capacity(8),
                dropped: Vec::with_capacity(8),
                ..FrameChange::default()
            },
        }
    }

    /// Queue `screen` for the first frame at or after `at_server_us` (at once when `None`).
    pub fn schedule(&mut self, seq: Option<u32>, screen: Screen, at_server_us: Option<i64>) {
        if self.queue.len() >= MAX_QUEUED {
            let old = self.queue.remove(0);
            if let Some(seq) = old.seq {
                self.change.dropped.push(seq);
            }
        }
        // Keep the queue ordered by time, immediate screens first, arrival order among equals.
        let key = |q: &Queued| q.at_server_us.unwrap_or(i64::MIN);
        let at = at_server_us.unwrap_or(i64::MIN);
        let pos = self.queue.partition_point(|q| key(q) <= at);
        self.queue.insert(
            pos,
            Queued {
                seq,
                screen,
                at_server_us,
            },
        );
    }

    /// Stop now: drop everything waiting, show `Stopped`.
    pub fn stop(&mut self, reason: &str) {
        self.queue.clear();
        self.set_screen(
            None,
            Screen::Stopped {
                reason: reason.to_owned(),
            },
            None,
        );
    }

    pub fn screen(&self) -> &Screen {
        &self.screen
    }

    /// Seq of the visible screen, when the server sent it.
    pub fn seq(&self) -> Option<u32> {
        self.seq
    }

    /// This frame's target intensities (empty unless flickering).
    pub fn intensities(&self) -> &[f32] {
        match &self.flicker {
            Some(f) => &self.intensities[..f.n_targets],
            None => &[],
        }
    }

    /// Refreshes since the running flicker's first frame, as its intensities were computed for
    /// (`None` unless flickering): lets a frame log be checked against the wave frame by frame.
    pub fn flicker_refresh(&self) -> Option<u64> {
        self.flicker.as_ref().map(|f| f.k)
    }

    /// The number a countdown shows now.
    pub fn countdown_left(&self) -> Option<u32> {
        self.countdown_left
    }

    /// The cursor to draw, if the screen has one.
    pub fn cursor(&self) -> Option<CursorPosition> {
        match &self.screen {
            Screen::Cursor { position, .. } => Some(*position),
            _ => None,
        }
    }

    /// Advance to the frame presented at `t_present_client_us` (server time
    /// `t_present_server_us` when the clock is known) on a display with refresh period
    /// `period_us`. Returns what changed; the slice inside is reused next frame.
    pub fn frame(
        &mut self,
        t_present_client_us: i64,
        t_present_server_us: Option<i64>,
        period_us: f64,
    ) -> &FrameChange {
        self.change.shown.clear();
        self.change.screen_changed = false;
        self.change.countdown_changed = false;
        let half_us = (period_us / 2.0) as i64;
        // Every screen due by this frame; the last one stays up.
        let n_due = self
            .queue
            .iter()
            .take_while(|q| match (q.at_server_us, t_present_server_us) {
                (None, _) => true,
                (Some(at), Some(now)) => now >= at - half_us,
                // Without a clock, timed screens wait.
                (Some(_), None) => false,
            })
            .count();
        if n_due > 0 {
            for q in self.queue.drain(..n_due) {
                if let Some(seq) = q.seq {
                    self.change.shown.push(seq);
                }
                self.seq = q.seq;
                self.screen = q.screen;
            }
            self.onset_client_us = Some(t_present_client_us);
            self.change.screen_changed = true;
            self.start_screen(t_present_client_us);
        }
        self.advance_flicker(t_present_client_us, period_us);
        if let (Screen::Countdown { from_s, .. }, Some(onset)) =
            (&self.screen, self.onset_client_us)
        {
            let elapsed_s = ((t_present_client_us - onset).max(0) / 1_000_000) as u32;
            let left = from_s.saturating_sub(elapsed_s).max(1);
            if self.countdown_left != Some(left) {
                self.countdown_left = Some(left);
                self.change.countdown_changed = true;
            }
        }
        &self.change
    }

    /// Screens dropped since the last call (too many waiting).
    pub fn take_dropped(&mut self) -> Vec<u32> {
        std::mem::take(&mut self.change.dropped)
    }

    fn set_screen(&mut self, seq: Option<u32>, screen: Screen, onset: Option<i64>) {
        self.seq = seq;
        self.screen = screen;
        self.onset_client_us = onset;
        self.flicker = None;
        self.countdown_left = None;
        self.change.screen_changed = true;
    }

    fn start_screen(&mut self, t0_client_us: i64) {
        self.countdown_left = None;
        self.flicker = match &self.screen {
            Screen::Flicker { mode, targets, .. } => {
                let mut clock = FlickerClock {
                    mode: *mode,
                    n_targets: targets.len().min(MAX_TARGETS),
                    freqs_hz: [0.0; MAX_TARGETS],
                    phases_rad: [0.0; MAX_TARGETS],
                    t0_client_us,
                    last_client_us: t0_client_us,
                    k: 0,
                };
                // Target k of the screen drives label k: index by object_index.
                for t in targets {
                    let i = t.object_index as usize;
                    if i < MAX_TARGETS {
                        clock.freqs_hz[i] = t.freq_hz;
                        clock.phases_rad[i] = t.phase_rad;
                        clock.n_targets = clock.n_targets.max(i + 1);
                    }
                }
                Some(clock)
            }
            _ => None,
        };
    }

    fn advance_flicker(&mut self, t_client_us: i64, period_us: f64) {
        let Some(clock) = self.flicker.as_mut() else {
            return;
        };
        if t_client_us > clock.last_client_us && period_us > 0.0 {
            let refreshes = ((t_client_us - clock.last_client_us) as f64 / period_us).round();
            clock.k += refreshes.max(1.0) as u64;
            clock.last_client_us = t_client_us;
        }
        let period_s = period_us * 1e-6;
        let t_since_s = match clock.mode {
            FlickerMode::Square => clock.k as f64 * period_s,
            FlickerMode::Sine => (t_client_us - clock.t0_client_us) as f64 * 1e-6,
        };
        for i in 0..clock.n_targets {
            let l = if clock.freqs_hz[i] > 0.0 {
                modulation::intensity(
                    clock.mode,
                    clock.freqs_hz[i],
                    clock.phases_rad[i],
                    t_since_s,
                    period_s,
                )
            } else {
                0.0
            };
            self.intensities[i] = l as f32;
        }
    }
}

#[cfg(test)]
mod tests {
    use noir_protocol::stimulus::{FlickerTarget, MiCue};

    use super::*;

    const P: f64 = 1e6 / 60.0;

    fn t(k: i64) -> i64 {
        (k as f64 * P).round() as i64
    }

    fn flicker(mode: FlickerMode, freqs: &[f64]) -> Screen {
        Screen::Flicker {
            scene_id: 1,
            mode,
            targets: freqs
                .iter()
                .enumerate()
                .map(|(i, &f)| FlickerTarget {
                    object_index: i as u32,
                    freq_hz: f,
                    phase_rad: 0.0,
                })
                .collect(),
            contrast: 1.0,
        }
    }

    #[test]
    fn a_timed_screen_appears_on_the_frame_nearest_its_time() {
        let mut p = Presenter::default();
        p.schedule(
            Some(5),
            Screen::Cue { cue: MiCue::Left },
            Some(t(10) + 3_000),
        );
        for k in 0..10 {
            let c = p.frame(t(k), Some(t(k)), P).clone();
            assert!(c.shown.is_empty(), "frame {k}");
        }
        // The server time decides: with the server clock 1 s behind, frame 10 is too early.
        let mut p2 = p.clone();
        assert!(p2.frame(t(10), Some(t(10) - 1_000_000), P).shown.is_empty());
        // Frame 10 is 3 ms before the planned time, within half a frame.
        let c = p.frame(t(10), Some(t(10)), P);
        assert_eq!(c.shown, [5]);
        assert!(c.screen_changed);
        assert_eq!(p.screen(), &Screen::Cue { cue: MiCue::Left });
        assert!(!p.frame(t(11), Some(t(11)), P).screen_changed);
    }

    #[test]
    fn timed_screens_wait_for_a_clock_and_queue_in_time_order() {
        let mut p = Presenter::default();
        p.schedule(Some(2), Screen::Blank, Some(2_000_000));
        p.schedule(Some(1), Screen::Ready, Some(1_000_000));
        p.schedule(Some(3), Screen::Fixation, None);
        assert_eq!(
            p.frame(0, None, P).shown,
            [3],
            "immediate first, even without a clock"
        );
        assert!(p.frame(t(1), None, P).shown.is_empty());
        // Both due at once: both reported, the later one shown.
        assert_eq!(p.frame(t(2), Some(2_100_000), P).shown, [1, 2]);
        assert_eq!(p.screen(), &Screen::Blank);
    }

    #[test]
    fn square_flicker_is_phase_locked_to_its_first_frame_and_survives_drops() {
        let mut p = Presenter::default();
        p.schedule(Some(1), flicker(FlickerMode::Square, &[10.0, 7.5]), None);
        let mut seen = Vec::new();
        // Frame 4 is dropped (not presented): frames 0-3, 5-11.
        for k in (0..12).filter(|&k| k != 4) {
            p.frame(t(k) + 7_000, None, P);
            seen.push((k, p.intensities().to_vec()));
        }
        let ten: Vec<_> = seen.iter().map(|(k, l)| (*k, l[0] as u8)).collect();
        assert_eq!(
            ten,
            [
                (0, 1),
                (1, 1),
                (2, 1),
                (3, 0),
                (5, 0),
                (6, 1),
                (7, 1),
                (8, 1),
                (9, 0),
                (10, 0),
                (11, 0)
            ]
        );
        // 7.5 Hz is 4 on, 4 off: frame 5 off, frame 9 (9 mod 8 = 1) on.
        assert_eq!((seen[4].1[1], seen[8].1[1]), (0.0, 1.0));
        // The dropped frame is counted: the last frame is refresh 11 of the flicker.
        assert_eq!(p.flicker_refresh(), Some(11));
    }

    #[test]
    fn sine_follows_time_and_stop_clears() {
        let mut p = Presenter::default();
        p.schedule(None, flicker(FlickerMode::Sine, &[6.0]), None);
        p.frame(1_000_000, None, P);
        assert!((p.intensities()[0] - 0.5).abs() < 1e-6);
        p.frame(1_000_000 + 41_667, None, P); // a quarter cycle of 6 Hz
        assert!((p.intensities()[0] - 1.0).abs() < 1e-4);
        p.schedule(Some(9), Screen::Blank, Some(9_000_000));
        p.stop("Escape pressed");
        assert!(p.intensities().is_empty());
        assert!(matches!(p.screen(), Screen::Stopped { .. }));
        assert!(p.frame(2_000_000, Some(10_000_000), P).shown.is_empty());
    }

    #[test]
    fn countdown_counts_whole_seconds() {
        let mut p = Presenter::default();
        p.schedule(
            None,
            Screen::Countdown {
                text: "Clench if incorrect".into(),
                from_s: 3,
            },
            None,
        );
        p.frame(0, None, P);
        assert_eq!(p.countdown_left(), Some(3));
        assert!(!p.frame(999_000, None, P).countdown_changed);
        assert!(p.frame(1_000_000, None, P).countdown_changed);
        assert_eq!(p.countdown_left(), Some(2));
        p.frame(5_000_000, None, P);
        assert_eq!(p.countdown_left(), Some(1));
    }
}
