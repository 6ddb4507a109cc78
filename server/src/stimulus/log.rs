//! The stimulus log: every screen the server sent, when each page showed it, the sequences and
//! flickers that ran (with their trial windows and frequency plans), refresh measurements and
//! the pages' frame logs. In memory and bounded; a later issue writes it into the session's XDF.

use std::collections::{BTreeMap, VecDeque};

use noir_protocol::ClientId;
use noir_protocol::stimulus::{
    FlickerMode, FlickerTarget, FrameRecord, MiCue, RefreshReport, Screen,
};
use noir_stimulus::plan::PlannedFrequency;
use serde::Serialize;

/// Frames kept per participant: 10 minutes at 60 Hz.
pub const FRAMES_PER_CLIENT: usize = 36_000;
/// Participants whose frames are kept (a reloading page is a new client each time).
pub const MAX_FRAME_CLIENTS: usize = 16;
/// Records kept per kind (screens, shown reports, refresh measurements, ...).
pub const MAX_RECORDS: usize = 20_000;
/// Runs (sequences and flickers) kept.
pub const MAX_RUNS: usize = 1_000;

/// A FIFO that keeps the newest `cap` items and counts what it dropped.
#[derive(Debug, Clone, Serialize)]
pub struct Bounded<T> {
    items: VecDeque<T>,
    cap: usize,
    n_dropped: u64,
}

impl<T> Bounded<T> {
    pub fn new(cap: usize) -> Self {
        Self {
            items: VecDeque::new(),
            cap,
            n_dropped: 0,
        }
    }

    pub fn push(&mut self, item: T) {
        if self.items.len() >= self.cap {
            self.items.pop_front();
            self.n_dropped += 1;
        }
        self.items.push_back(item);
    }

    pub fn iter(&self) -> impl DoubleEndedIterator<Item = &T> {
        self.items.iter()
    }

    pub fn iter_mut(&mut self) -> impl DoubleEndedIterator<Item = &mut T> {
        self.items.iter_mut()
    }

    pub fn len(&self) -> usize {
        self.items.len()
    }

    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    /// Items dropped because the log was full.
    pub fn n_dropped(&self) -> u64 {
        self.n_dropped
    }
}

/// One `show_screen` the server sent to the participants.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ScreenSent {
    pub seq: u32,
    pub screen: Screen,
    /// When the page is to show it; `None`: at once.
    pub at_server_us: Option<i64>,
    pub sent_server_us: i64,
    /// Participants it was queued for.
    pub n_participants: usize,
    /// The run it belongs to, if any.
    pub run_id: Option<u64>,
}

/// A page's report that a screen became visible, matched with its plan.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ScreenShownRecord {
    pub client_id: ClientId,
    pub seq: u32,
    /// The screen's kind; `None` when the seq is not one the server sent (or it was dropped).
    pub kind: Option<&'static str>,
    pub planned_server_us: Option<i64>,
    pub shown_server_us: i64,
    pub frame_index: u64,
    /// shown − planned, µs; `None` for a screen shown "at once".
    pub lateness_us: Option<i64>,
}

/// A refresh measurement a page reported.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RefreshRecord {
    pub client_id: ClientId,
    /// The `measure_refresh` it answers; `None` when the page measured unasked.
    pub seq: Option<u32>,
    pub report: RefreshReport,
    pub received_server_us: i64,
}

/// One frame of a page's frame log, with the screen it belonged to.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LoggedFrame {
    pub screen_seq: u32,
    pub frame: FrameRecord,
}

/// Frames a page presented while one screen was up.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct FrameCounts {
    pub n_frames: u64,
    /// Refreshes missed before those frames, summed.
    pub n_missed: u64,
}

/// A trial the page voided.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Invalidation {
    pub client_id: ClientId,
    pub screen_seq: u32,
    pub reason: String,
    pub t_server_us: i64,
}

/// A page's answer to `load_scene`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SceneLoad {
    pub client_id: ClientId,
    pub scene_id: u64,
    pub error: Option<String>,
    pub received_server_us: i64,
}

/// What a run is.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "run", rename_all = "snake_case")]
pub enum RunKind {
    MiCalibration {
        classes: Vec<MiCue>,
        n_blocks: u32,
        trials_per_class: u32,
        seed: u64,
    },
    EmgCalibration,
    /// Screens of the session loop (a task-time MI decision, a confirmation, a cursor step).
    Session {
        what: String,
    },
    Flicker {
        freqs_hz: Vec<f64>,
        mode: FlickerMode,
        duration_s: f64,
    },
}

impl RunKind {
    pub fn name(&self) -> &'static str {
        match self {
            RunKind::MiCalibration { .. } => "MI calibration",
            RunKind::EmgCalibration => "EMG calibration",
            RunKind::Session { .. } => "session screens",
            RunKind::Flicker { .. } => "flicker",
        }
    }
}

/// One planned step of a sequence, on the server clock.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StepRecord {
    pub seq: u32,
    /// µs after the sequence start, as planned.
    pub offset_us: i64,
    pub at_server_us: i64,
    pub kind: &'static str,
}

/// A span of EEG to record for a trial, on the server clock.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrialWindow {
    /// An MI class label ("left_hand") or an EMG state ("rest", "clench").
    pub label: String,
    /// The `show_screen` seq of the cue that starts the trial.
    pub cue_seq: u32,
    pub start_server_us: i64,
    pub end_server_us: i64,
    /// Set when a page reported the trial void (`trial_invalidated` on the cue's screen).
    pub invalidated: Option<String>,
}

/// An accepted flicker: what was asked, what the display shows, and when.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FlickerRecord {
    pub scene_id: u64,
    pub mode: FlickerMode,
    /// Each participant's measured refresh the plan was checked against.
    pub refresh_hz: Vec<(ClientId, f64)>,
    /// Requested and presented frequency per target, in target order.
    pub planned: Vec<PlannedFrequency>,
    pub targets: Vec<FlickerTarget>,
    pub contrast: f64,
    /// The flicker screen's seq and its onset t0.
    pub seq: u32,
    pub onset_server_us: i64,
    /// When the flicker ends (its blank screen's time): the planned end, or the early one.
    pub end_server_us: i64,
    /// Set when the flicker was ended before its planned end (`Stimulus::end_flicker_early`).
    pub ended_early: Option<EarlyEnd>,
}

/// A flicker ended before its planned end, e.g. by dynamic stopping.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EarlyEnd {
    /// When the early end was asked for.
    pub asked_server_us: i64,
    /// The end the flicker was planned with.
    pub planned_end_server_us: i64,
    pub reason: String,
}

/// How a run ended.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "outcome", rename_all = "snake_case")]
pub enum RunOutcome {
    Running,
    Completed {
        at_server_us: i64,
    },
    Stopped {
        reason: String,
        at_server_us: i64,
    },
    /// A flicker the display (or a missing refresh measurement) could not show.
    Refused {
        reason: String,
    },
}

/// One sequence or flicker.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunRecord {
    pub run_id: u64,
    pub kind: RunKind,
    /// Who asked ("client 2 (experimenter)").
    pub requested_by: String,
    pub requested_server_us: i64,
    /// Sequences: the start their step offsets count from.
    pub start_server_us: Option<i64>,
    pub steps: Vec<StepRecord>,
    pub windows: Vec<TrialWindow>,
    pub flicker: Option<FlickerRecord>,
    pub outcome: RunOutcome,
}

/// Everything the participant pages were shown and reported, in memory.
#[derive(Debug, Clone, Serialize)]
pub struct StimulusLog {
    pub screens: Bounded<ScreenSent>,
    pub shown: Bounded<ScreenShownRecord>,
    pub runs: Bounded<RunRecord>,
    pub refresh: Bounded<RefreshRecord>,
    /// Per participant, the newest [`FRAMES_PER_CLIENT`] frames.
    pub frames: BTreeMap<ClientId, Bounded<LoggedFrame>>,
    /// Per screen seq, per participant: frames presented and refreshes missed.
    pub frame_counts: BTreeMap<u32, BTreeMap<ClientId, FrameCounts>>,
    pub invalidated: Bounded<Invalidation>,
    pub scene_loads: Bounded<SceneLoad>,
}

impl Default for StimulusLog {
    fn default() -> Self {
        Self {
            screens: Bounded::new(MAX_RECORDS),
            shown: Bounded::new(MAX_RECORDS),
            runs: Bounded::new(MAX_RUNS),
            refresh: Bounded::new(MAX_RECORDS),
            frames: BTreeMap::new(),
            frame_counts: BTreeMap::new(),
            invalidated: Bounded::new(MAX_RECORDS),
            scene_loads: Bounded::new(MAX_RECORDS),
        }
    }
}

impl StimulusLog {
    /// The run with this id, if still kept.
    pub fn run(&self, run_id: u64) -> Option<&RunRecord> {
        self.runs.iter().rev().find(|r| r.run_id == run_id)
    }

    pub(crate) fn run_mut(&mut self, run_id: u64) -> Option<&mut RunRecord> {
        self.runs.iter_mut().rev().find(|r| r.run_id == run_id)
    }

    /// The screen sent with this seq, if still kept.
    pub fn screen(&self, seq: u32) -> Option<&ScreenSent> {
        self.screens.iter().rev().find(|s| s.seq == seq)
    }

    /// Keep a batch of frames, counting them for their screen.
    pub(crate) fn add_frames(
        &mut self,
        client_id: ClientId,
        screen_seq: u32,
        frames: Vec<FrameRecord>,
    ) {
        let counts = self
            .frame_counts
            .entry(screen_seq)
            .or_default()
            .entry(client_id)
            .or_default();
        for f in &frames {
            counts.n_frames += 1;
            counts.n_missed += u64::from(f.n_missed_before);
        }
        while self.frame_counts.len() > MAX_RECORDS {
            self.frame_counts.pop_first();
        }
        if !self.frames.contains_key(&client_id) && self.frames.len() >= MAX_FRAME_CLIENTS {
            // Client ids only grow: the smallest is the oldest page.
            self.frames.pop_first();
        }
        let ring = self
            .frames
            .entry(client_id)
            .or_insert_with(|| Bounded::new(FRAMES_PER_CLIENT));
        for frame in frames {
            ring.push(LoggedFrame { screen_seq, frame });
        }
    }

    /// Frames and missed refreshes of one screen, summed over participants.
    pub fn counts_for(&self, screen_seq: u32) -> FrameCounts {
        self.frame_counts
            .get(&screen_seq)
            .map(|per_client| {
                per_client
                    .values()
                    .fold(FrameCounts::default(), |a, c| FrameCounts {
                        n_frames: a.n_frames + c.n_frames,
                        n_missed: a.n_missed + c.n_missed,
                    })
            })
            .unwrap_or_default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(index: u64, missed: u32) -> FrameRecord {
        FrameRecord {
            index,
            t_present_server_us: index as i64 * 16_667,
            n_missed_before: missed,
            intensities: vec![],
        }
    }

    #[test]
    fn bounded_keeps_the_newest() {
        let mut b = Bounded::new(3);
        for i in 0..5 {
            b.push(i);
        }
        assert_eq!(b.iter().copied().collect::<Vec<_>>(), [2, 3, 4]);
        assert_eq!(b.n_dropped(), 2);
    }

    #[test]
    fn frames_are_counted_per_screen_and_bounded_per_client() {
        let mut log = StimulusLog::default();
        log.add_frames(1, 7, vec![frame(0, 0), frame(1, 2), frame(2, 0)]);
        log.add_frames(2, 7, vec![frame(0, 1)]);
        assert_eq!(
            log.counts_for(7),
            FrameCounts {
                n_frames: 4,
                n_missed: 3
            }
        );
        assert_eq!(log.counts_for(8), FrameCounts::default());
        let many: Vec<_> = (0..FRAMES_PER_CLIENT as u64 + 10)
            .map(|i| frame(i, 0))
            .collect();
        log.add_frames(1, 9, many);
        assert_eq!(log.frames[&1].len(), FRAMES_PER_CLIENT);
        for id in 10..10 + MAX_FRAME_CLIENTS as u64 {
            log.add_frames(id, 9, vec![frame(0, 0)]);
        }
        assert_eq!(log.frames.len(), MAX_FRAME_CLIENTS);
        assert!(!log.frames.contains_key(&1), "the oldest client went");
    }
}
