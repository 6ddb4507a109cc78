//! The dashboard's session panels as plain data: the stage countdown, decoder bars, what the
//! participant's screen shows (the mirror), and the EEG traces' buffer and layout. The page only
//! turns these into DOM and canvas calls.

use std::collections::VecDeque;

use noir_protocol::session::{DecisionView, EegPreview, SessionStatus};
use noir_protocol::stimulus::{CursorPosition, Screen};

use super::UNKNOWN;

/// Seconds left until `ends_server_us` at `now_server_us`: `"3.4 s"`, never negative; empty when
/// the stage has no countdown, [`UNKNOWN`] before the page knows the server clock.
pub fn countdown(ends_server_us: Option<i64>, now_server_us: Option<i64>) -> String {
    match (ends_server_us, now_server_us) {
        (None, _) => String::new(),
        (Some(_), None) => UNKNOWN.to_owned(),
        (Some(end), Some(now)) => super::seconds_1dp((end - now).max(0)),
    }
}

/// Milliseconds left (for `data-left-ms`), clamped at 0.
pub fn countdown_left_ms(ends_server_us: Option<i64>, now_server_us: Option<i64>) -> Option<i64> {
    Some((ends_server_us? - now_server_us?).max(0) / 1_000)
}

/// One option's bar.
#[derive(Debug, Clone, PartialEq)]
pub struct Bar {
    pub label: String,
    pub score: f64,
    /// The score as text, in the measure's unit.
    pub value: String,
    /// Bar length as a fraction of the panel's width, in [0, 1].
    pub fraction: f64,
    /// The decoder's choice.
    pub decoded: bool,
}

/// One decision's bars, titled, with the threshold line where the measure has one.
#[derive(Debug, Clone, PartialEq)]
pub struct BarGroup {
    /// `"what · SSVEP correlation"`.
    pub title: String,
    pub stage: String,
    pub measure: String,
    pub bars: Vec<Bar>,
    /// Where the threshold line sits, as a fraction of the width (EMG: ratio 1.0).
    pub threshold_fraction: Option<f64>,
}

/// The EMG rule's threshold, in units of `emg_ratio`: above it is a clench.
pub const EMG_THRESHOLD_RATIO: f64 = 1.0;

/// Bars of one decoder output. Correlations and probabilities are drawn on a fixed 0..1 scale
/// so that bars of successive decisions compare; an EMG ratio on 0..max(2, 1.1 × largest) so the
/// threshold line (1.0) is always inside.
pub fn decision_bars(d: &DecisionView) -> BarGroup {
    let largest = d
        .scores
        .iter()
        .copied()
        .filter(|s| s.is_finite())
        .fold(0.0_f64, f64::max);
    let (name, full, threshold) = match d.measure.as_str() {
        "correlation" => ("SSVEP correlation", 1.0, None),
        "probability" => ("MI probability", 1.0, None),
        "emg_ratio" => (
            "EMG / threshold",
            (largest * 1.1).max(2.0 * EMG_THRESHOLD_RATIO),
            Some(EMG_THRESHOLD_RATIO),
        ),
        _ => (d.measure.as_str(), largest.max(f64::MIN_POSITIVE), None),
    };
    let bars = d
        .labels
        .iter()
        .enumerate()
        .map(|(i, label)| {
            let score = d.scores.get(i).copied().unwrap_or(f64::NAN);
            Bar {
                label: label.clone(),
                score,
                value: score_text(&d.measure, score),
                fraction: if score.is_finite() {
                    (score / full).clamp(0.0, 1.0)
                } else {
                    0.0
                },
                decoded: i == d.decoded,
            }
        })
        .collect();
    BarGroup {
        title: format!("{} · {name}", d.stage),
        stage: d.stage.clone(),
        measure: d.measure.clone(),
        bars,
        threshold_fraction: threshold.map(|t| t / full),
    }
}

/// A score in its measure's unit: `"0.44"`, `"81 %"`, `"2.20 ×"`.
pub fn score_text(measure: &str, score: f64) -> String {
    if !score.is_finite() {
        return UNKNOWN.to_owned();
    }
    match measure {
        "probability" => format!("{:.0} %", score * 100.0),
        "emg_ratio" => format!("{score:.2} ×"),
        _ => format!("{score:.2}"),
    }
}

/// `Some(0.81)` → `"81 %"`.
pub fn percent(fraction: Option<f64>) -> String {
    fraction.map_or_else(|| UNKNOWN.to_owned(), |f| format!("{:.0} %", f * 100.0))
}

/// `Some(2.2)` → `"2.20 ×"`.
pub fn ratio(value: Option<f64>) -> String {
    value.map_or_else(|| UNKNOWN.to_owned(), |v| format!("{v:.2} ×"))
}

/// One `screen_mirror`: a screen sent to the participants, with the scene image behind it.
#[derive(Debug, Clone, PartialEq)]
pub struct Mirror {
    pub seq: u32,
    pub screen: Screen,
    pub at_server_us: Option<i64>,
    pub scene_image_url: Option<String>,
    /// A flicker's scene objects by id, in scene order (`FlickerTarget::object_index`).
    pub scene_object_ids: Vec<String>,
}

/// Mirrored screens waiting for their time, at most this many (as the participant page).
const MAX_MIRROR_QUEUED: usize = 64;

/// The mirror's screens in time, as the participant page shows them: an untimed screen at once,
/// a timed one from its `at_server_us` (the server sends them ahead), in time order.
#[derive(Debug, Clone, Default)]
pub struct MirrorQueue {
    shown: Option<Mirror>,
    pending: VecDeque<Mirror>,
}

impl MirrorQueue {
    /// Queue a mirrored screen; then [`MirrorQueue::advance`].
    pub fn push(&mut self, mirror: Mirror) {
        if self.pending.len() >= MAX_MIRROR_QUEUED {
            self.pending.pop_front();
        }
        let at = mirror.at_server_us.unwrap_or(i64::MIN);
        let pos = self
            .pending
            .partition_point(|m| m.at_server_us.unwrap_or(i64::MIN) <= at);
        self.pending.insert(pos, mirror);
    }

    /// Show what is due at `now_server_us` (untimed screens only, without a clock). Returns
    /// whether the shown screen changed.
    pub fn advance(&mut self, now_server_us: Option<i64>) -> bool {
        let mut changed = false;
        while let Some(next) = self.pending.front() {
            let due = match (next.at_server_us, now_server_us) {
                (None, _) => true,
                (Some(at), Some(now)) => now >= at,
                (Some(_), None) => false,
            };
            if !due {
                break;
            }
            self.shown = self.pending.pop_front();
            changed = true;
        }
        changed
    }

    pub fn shown(&self) -> Option<&Mirror> {
        self.shown.as_ref()
    }
}

/// What the experimenter can decide instead of the decoder now.
#[derive(Debug, Clone, PartialEq)]
pub enum OverrideChoice {
    /// Nothing to decide (no session, or no decision with discrete options).
    None,
    /// A proposal waits for confirmation: `Override { index: 0 }` accepts, 1 rejects. The
    /// decision's options are listed with the proposed one marked.
    Confirm {
        proposal: String,
        labels: Vec<String>,
        proposed: Option<usize>,
    },
    /// Options of a decision, `Override { index }` picks the `index`-th.
    Options { stage: String, labels: Vec<String> },
}

/// The options an override picks from: the server's list of the decision being made
/// (`SessionStatus::choice`), in its index order; while a proposal waits, accept / reject.
pub fn override_choice(status: &SessionStatus) -> OverrideChoice {
    let choice = status.choice.as_ref();
    if let Some(proposal) = &status.proposal {
        return OverrideChoice::Confirm {
            proposal: proposal.clone(),
            labels: choice.map(|c| c.labels.clone()).unwrap_or_default(),
            proposed: choice.and_then(|c| c.proposed),
        };
    }
    choice
        .filter(|c| !c.labels.is_empty())
        .map_or(OverrideChoice::None, |c| OverrideChoice::Options {
            stage: c.stage.clone(),
            labels: c.labels.clone(),
        })
}

/// What the participant's screen shows, for the dashboard's small mirror of it.
#[derive(Debug, Clone, PartialEq)]
pub struct MirrorView {
    /// The screen's wire tag (`data-screen`).
    pub kind: &'static str,
    /// Words or symbols over the picture, lines separated by `\n`; empty for scene screens.
    pub text: String,
    /// Whether the participant sees the scene (the camera view) rather than a plain background.
    pub shows_scene: bool,
    /// A flicker's targets by the scene object they are: `"sponge.n.01_1 · 6.00 Hz"` (`"object
    /// 3 · 6.00 Hz"` when the scene's objects are not known).
    pub targets: Vec<String>,
    pub cursor: Option<CursorPosition>,
}

/// The mirror of `screen`, shown from `at_server_us` (when timed), at `now_server_us`; a
/// flicker's targets named by `scene_object_ids` (its scene's objects, in scene order).
pub fn mirror_view(
    screen: &Screen,
    at_server_us: Option<i64>,
    scene_object_ids: &[String],
    now_server_us: Option<i64>,
) -> MirrorView {
    let mut view = MirrorView {
        kind: screen.kind(),
        text: String::new(),
        shows_scene: false,
        targets: Vec::new(),
        cursor: None,
    };
    match screen {
        Screen::Blank | Screen::Fixation => {
            if matches!(screen, Screen::Fixation) {
                view.text = "+".into();
            }
        }
        Screen::Ready => view.text = ".".into(),
        Screen::Cue { cue } => view.text = format!("{}  ({})", cue.symbol(), cue.label()),
        Screen::Text { text } => view.text = text.clone(),
        Screen::Options {
            instruction,
            options,
        } => {
            let mut lines = vec![instruction.clone()];
            lines.extend(
                options
                    .iter()
                    .map(|o| format!("{}  {}", o.cue.symbol(), o.label)),
            );
            view.text = lines.join("\n");
        }
        Screen::Countdown { text, from_s } => {
            // As the page counts: whole seconds since the onset, never below 1.
            let left = match (at_server_us, now_server_us) {
                (Some(at), Some(now)) => {
                    let elapsed_s =
                        u32::try_from((now - at).max(0) / 1_000_000).unwrap_or(u32::MAX);
                    from_s.saturating_sub(elapsed_s).max(1)
                }
                _ => *from_s,
            };
            view.text = format!("{text}\n{left}");
        }
        Screen::Flicker { mode, targets, .. } => {
            view.shows_scene = true;
            view.text = format!("flicker ({})", flicker_mode_name(*mode));
            view.targets = targets
                .iter()
                .map(|t| {
                    let object = scene_object_ids
                        .get(t.object_index as usize)
                        .cloned()
                        .unwrap_or_else(|| format!("object {}", t.object_index));
                    format!("{object} · {:.2} Hz", t.freq_hz)
                })
                .collect();
        }
        Screen::Cursor { position, axis, .. } => {
            view.shows_scene = true;
            view.cursor = Some(*position);
            view.text = format!(
                "cursor along {} · x {:.2} y {:.2} z {:.2}",
                cursor_axis_name(*axis),
                position.x,
                position.y,
                position.z
            );
        }
        Screen::PhotosensitivityWarning => view.text = "Photosensitivity warning".into(),
        Screen::Stopped { reason } => view.text = format!("Stopped\n{reason}"),
    }
    view
}

fn flicker_mode_name(mode: noir_protocol::stimulus::FlickerMode) -> &'static str {
    match mode {
        noir_protocol::stimulus::FlickerMode::Square => "square",
        noir_protocol::stimulus::FlickerMode::Sine => "sine",
    }
}

fn cursor_axis_name(axis: noir_protocol::stimulus::CursorAxis) -> &'static str {
    use noir_protocol::stimulus::CursorAxis;
    match axis {
        CursorAxis::X => "x",
        CursorAxis::Y => "y",
        CursorAxis::Z => "z",
        CursorAxis::Xy => "x-y",
    }
}

/// How much EEG the traces show, µs.
pub const TRACE_WINDOW_US: i64 = 5_000_000;
/// Kept beyond the window so the left edge never runs dry while scrolling, µs.
const TRACE_MARGIN_US: i64 = 1_000_000;
/// Samples further apart than this many periods are drawn with a break between them.
const GAP_PERIODS: f64 = 1.5;

/// The last [`TRACE_WINDOW_US`] of the preview channels, on the server clock.
#[derive(Debug, Clone, Default)]
pub struct Traces {
    ch_names: Vec<String>,
    sfreq_hz: f64,
    /// Per channel, oldest first: (server time µs, µV).
    samples: Vec<VecDeque<(i64, f32)>>,
    /// When the next sample is due if none is missing.
    next_t_us: Option<i64>,
    n_received: u64,
    n_gaps: u64,
}

/// Where the traces' right edge is: the server clock less the preview's usual delay, so the
/// newest samples sit at the edge yet the picture scrolls smoothly between messages; a stream
/// that stops (delay beyond [`MAX_SCROLL_LAG_US`]) scrolls off to the left.
#[derive(Debug, Clone, Default)]
pub struct ScrollClock {
    lag_us: Option<f64>,
}

/// Longest preview delay the traces absorb, µs.
pub const MAX_SCROLL_LAG_US: i64 = 1_000_000;

impl ScrollClock {
    /// The right edge's time for a frame at `now_server_us`, the newest sample being at
    /// `last_sample_us`. The delay is smoothed over about 50 frames.
    pub fn end_us(&mut self, now_server_us: i64, last_sample_us: Option<i64>) -> i64 {
        let Some(last) = last_sample_us else {
            return now_server_us;
        };
        let lag = (now_server_us - last).clamp(0, MAX_SCROLL_LAG_US) as f64;
        let smoothed = match self.lag_us {
            Some(previous) => previous + 0.02 * (lag - previous),
            None => lag,
        };
        self.lag_us = Some(smoothed);
        now_server_us - smoothed.round() as i64
    }
}

/// One channel laid out in a band of the canvas.
#[derive(Debug, Clone, PartialEq)]
pub struct TraceLayout {
    /// Unbroken runs of (x, y) canvas pixels; a gap in the data starts a new run.
    pub runs: Vec<Vec<(f64, f64)>>,
    /// The µV span the band's height shows (for the label).
    pub span_uv: f64,
}

impl Traces {
    /// Take one preview message. A change of channels or a jump back in time (a new server
    /// run) starts over; a later-than-expected start counts as a gap.
    pub fn push(&mut self, preview: &EegPreview) {
        let n_ch = preview.samples_uv.len();
        let backwards = self
            .last_t_us()
            .is_some_and(|last| preview.t_first_server_us <= last);
        if preview.ch_names != self.ch_names
            || preview.sfreq_hz != self.sfreq_hz
            || backwards
            || self.samples.len() != n_ch
        {
            self.ch_names = preview.ch_names.clone();
            self.sfreq_hz = preview.sfreq_hz;
            self.samples = vec![VecDeque::new(); n_ch];
            self.next_t_us = None;
        }
        if !(preview.sfreq_hz.is_finite() && preview.sfreq_hz > 0.0) {
            return;
        }
        let period_us = 1e6 / preview.sfreq_hz;
        if let Some(next) = self.next_t_us
            && (preview.t_first_server_us - next) as f64 > (GAP_PERIODS - 1.0) * period_us
        {
            self.n_gaps += 1;
        }
        let mut n_samples = 0;
        for (channel, values) in self.samples.iter_mut().zip(&preview.samples_uv) {
            n_samples = n_samples.max(values.len());
            for (k, &v) in values.iter().enumerate() {
                let t = preview.t_first_server_us + (k as f64 * period_us).round() as i64;
                channel.push_back((t, v));
            }
        }
        self.n_received += n_samples as u64;
        self.next_t_us =
            Some(preview.t_first_server_us + (n_samples as f64 * period_us).round() as i64);
        if let Some(last) = self.last_t_us() {
            let oldest = last - TRACE_WINDOW_US - TRACE_MARGIN_US;
            for channel in &mut self.samples {
                while channel.front().is_some_and(|&(t, _)| t < oldest) {
                    channel.pop_front();
                }
            }
        }
    }

    /// `"6 channels at 125 Hz · 0 gaps · newest 0.1 s ago"`, the traces' health in words.
    pub fn summary(&self, now_server_us: Option<i64>) -> String {
        if self.ch_names.is_empty() {
            return "no EEG preview yet".to_owned();
        }
        let mut text = format!(
            "{} channels at {:.0} Hz · {} gaps",
            self.ch_names.len(),
            self.sfreq_hz,
            self.n_gaps
        );
        if let (Some(now), Some(last)) = (now_server_us, self.last_t_us()) {
            text.push_str(&format!(" · newest {}", super::ago(now, last)));
        }
        text
    }

    pub fn ch_names(&self) -> &[String] {
        &self.ch_names
    }

    /// Samples per channel received since page load.
    pub fn n_received(&self) -> u64 {
        self.n_received
    }

    /// Previews that started later than the previous one's end.
    pub fn n_gaps(&self) -> u64 {
        self.n_gaps
    }

    /// Time of the newest sample.
    pub fn last_t_us(&self) -> Option<i64> {
        self.samples
            .iter()
            .filter_map(|c| c.back().map(|&(t, _)| t))
            .max()
    }

    /// Channel `ch` over `[t_end_us - window_us, t_end_us]` in a band `height` px tall from `top`
    /// and `width` px wide, scaled to its own 1st..99th percentile so an artefact in one channel
    /// neither flattens the others nor (mostly) itself.
    pub fn layout(
        &self,
        ch: usize,
        t_end_us: i64,
        window_us: i64,
        width: f64,
        top: f64,
        height: f64,
    ) -> TraceLayout {
        let empty = TraceLayout {
            runs: Vec::new(),
            span_uv: 0.0,
        };
        let Some(channel) = self.samples.get(ch) else {
            return empty;
        };
        let t_start = t_end_us - window_us.max(1);
        let visible: Vec<(i64, f32)> = channel
            .iter()
            .copied()
            .filter(|&(t, _)| t >= t_start && t <= t_end_us)
            .collect();
        let mut finite: Vec<f32> = visible
            .iter()
            .map(|&(_, v)| v)
            .filter(|v| v.is_finite())
            .collect();
        if finite.is_empty() {
            return empty;
        }
        finite.sort_by(f32::total_cmp);
        let quantile = |q: f64| finite[((finite.len() - 1) as f64 * q).round() as usize];
        let (lo, hi) = (f64::from(quantile(0.01)), f64::from(quantile(0.99)));
        // A flat channel still shows as a line in the middle.
        let (lo, span) = if hi - lo > 1e-6 {
            (lo, hi - lo)
        } else {
            (lo - 0.5, 1.0)
        };
        let max_dt_us = GAP_PERIODS * 1e6 / self.sfreq_hz.max(f64::MIN_POSITIVE);
        let mut runs: Vec<Vec<(f64, f64)>> = Vec::new();
        let mut previous_t: Option<i64> = None;
        for &(t, v) in &visible {
            if !v.is_finite() {
                previous_t = None;
                continue;
            }
            let x = (t - t_start) as f64 / window_us.max(1) as f64 * width;
            let y = top + (1.0 - (f64::from(v) - lo) / span).clamp(0.0, 1.0) * height;
            match (runs.last_mut(), previous_t) {
                (Some(run), Some(p)) if ((t - p) as f64) <= max_dt_us => run.push((x, y)),
                _ => runs.push(vec![(x, y)]),
            }
            previous_t = Some(t);
        }
        TraceLayout {
            runs,
            span_uv: span,
        }
    }
}

#[cfg(test)]
mod tests {
    use noir_protocol::session::PendingChoice;
    use noir_protocol::stimulus::{CueOption, CursorAxis, FlickerMode, FlickerTarget, MiCue};

    use super::*;

    fn view(screen: &Screen, at: Option<i64>, now: Option<i64>) -> MirrorView {
        mirror_view(screen, at, &[], now)
    }

    fn decision(measure: &str, scores: &[f64], decoded: usize) -> DecisionView {
        DecisionView {
            stage: "what".into(),
            measure: measure.into(),
            labels: (0..scores.len()).map(|i| format!("option {i}")).collect(),
            scores: scores.to_vec(),
            decoded,
            at_server_us: 0,
        }
    }

    #[test]
    fn countdowns_never_go_negative_and_say_when_the_clock_is_unknown() {
        assert_eq!(countdown(Some(43_500_000), Some(40_000_000)), "3.5 s");
        assert_eq!(countdown(Some(1), Some(2_000_000)), "0.0 s");
        assert_eq!(countdown(Some(1), None), UNKNOWN);
        assert_eq!(countdown(None, Some(5)), "");
        assert_eq!(
            countdown_left_ms(Some(43_500_000), Some(40_000_000)),
            Some(3_500)
        );
        assert_eq!(countdown_left_ms(Some(0), Some(10)), Some(0));
        assert_eq!(countdown_left_ms(None, Some(10)), None);
    }

    #[test]
    fn bars_scale_by_measure_and_mark_the_decoded_option() {
        let g = decision_bars(&decision("correlation", &[0.44, 0.21], 0));
        assert_eq!(g.title, "what · SSVEP correlation");
        assert_eq!(g.bars[0].fraction, 0.44);
        assert!(g.bars[0].decoded && !g.bars[1].decoded);
        assert_eq!(g.bars[1].value, "0.21");
        assert_eq!(g.threshold_fraction, None);

        let g = decision_bars(&decision("probability", &[0.81, 0.19], 1));
        assert_eq!(
            g.bars.iter().map(|b| b.value.as_str()).collect::<Vec<_>>(),
            ["81 %", "19 %"]
        );
        assert!(g.bars[1].decoded);

        // EMG: the threshold line at ratio 1 stays inside, also for a big clench.
        let g = decision_bars(&decision("emg_ratio", &[0.5], 0));
        assert_eq!(g.threshold_fraction, Some(0.5));
        assert_eq!(g.bars[0].fraction, 0.25);
        assert_eq!(g.bars[0].value, "0.50 ×");
        let g = decision_bars(&decision("emg_ratio", &[10.0], 0));
        let t = g.threshold_fraction.unwrap();
        assert!((t - 1.0 / 11.0).abs() < 1e-12, "{t}");
        assert!(g.bars[0].fraction < 1.0 && g.bars[0].fraction > t);
    }

    #[test]
    fn bars_survive_missing_and_bad_scores() {
        let mut d = decision("correlation", &[f64::NAN, -0.2, 3.0], 7);
        d.labels.push("no score".into());
        let g = decision_bars(&d);
        assert_eq!(
            g.bars.iter().map(|b| b.fraction).collect::<Vec<_>>(),
            [0.0, 0.0, 1.0, 0.0]
        );
        assert_eq!(g.bars[3].value, UNKNOWN);
        assert!(g.bars.iter().all(|b| !b.decoded));
        assert_eq!(percent(Some(0.814)), "81 %");
        assert_eq!(ratio(Some(2.2)), "2.20 ×");
        assert_eq!(ratio(None), UNKNOWN);
    }

    #[test]
    fn the_mirror_says_what_the_participant_sees() {
        let v = view(
            &Screen::Options {
                instruction: "Imagine".into(),
                options: vec![
                    CueOption {
                        cue: MiCue::Left,
                        label: "Pick".into(),
                    },
                    CueOption {
                        cue: MiCue::Legs,
                        label: "Push".into(),
                    },
                ],
            },
            None,
            None,
        );
        assert_eq!(
            (v.kind, v.text.as_str()),
            ("options", "Imagine\n<-  Pick\nv  Push")
        );
        assert!(!v.shows_scene);

        let countdown = Screen::Countdown {
            text: "Get ready".into(),
            from_s: 3,
        };
        let at = Some(10_000_000);
        assert_eq!(view(&countdown, at, Some(9_000_000)).text, "Get ready\n3");
        assert_eq!(view(&countdown, at, Some(11_200_000)).text, "Get ready\n2");
        assert_eq!(view(&countdown, at, Some(99_000_000)).text, "Get ready\n1");
        assert_eq!(view(&countdown, None, None).text, "Get ready\n3");

        let v = view(
            &Screen::Flicker {
                scene_id: 1,
                mode: FlickerMode::Square,
                targets: vec![FlickerTarget {
                    object_index: 2,
                    freq_hz: 7.5,
                    phase_rad: 0.0,
                }],
                contrast: 1.0,
            },
            None,
            None,
        );
        assert!(v.shows_scene);
        assert_eq!(v.text, "flicker (square)");
        assert_eq!(v.targets, ["object 2 · 7.50 Hz"]);
        // With its scene's objects, each target is named by the object it flickers.
        let flicker = Screen::Flicker {
            scene_id: 1,
            mode: FlickerMode::Sine,
            targets: [(2, 6.0), (0, 7.5), (9, 10.0)]
                .into_iter()
                .map(|(object_index, freq_hz)| FlickerTarget {
                    object_index,
                    freq_hz,
                    phase_rad: 0.0,
                })
                .collect(),
            contrast: 1.0,
        };
        let ids: Vec<String> = ["table.n.02_1", "sponge.n.01_1", "stain.n.01_1"]
            .map(String::from)
            .to_vec();
        assert_eq!(
            mirror_view(&flicker, None, &ids, None).targets,
            [
                "stain.n.01_1 · 6.00 Hz",
                "table.n.02_1 · 7.50 Hz",
                // An index the scene does not have stays a number.
                "object 9 · 10.00 Hz"
            ]
        );

        let position = CursorPosition {
            x: 0.25,
            y: 0.5,
            z: 0.1,
        };
        let v = view(
            &Screen::Cursor {
                scene_id: 1,
                position,
                axis: CursorAxis::Y,
            },
            None,
            None,
        );
        assert_eq!(v.cursor, Some(position));
        assert_eq!(v.text, "cursor along y · x 0.25 y 0.50 z 0.10");
        assert_eq!(view(&Screen::Fixation, None, None).text, "+");
        assert_eq!(
            view(&Screen::Cue { cue: MiCue::Right }, None, None).text,
            "->  (right_hand)"
        );
    }

    #[test]
    fn overrides_are_the_servers_options_or_accept_and_reject() {
        let mut status = SessionStatus {
            task: "WipeSpill".into(),
            stage: "confirm".into(),
            detail: String::new(),
            since_server_us: 0,
            ends_server_us: None,
            proposal: Some("skill Pick".into()),
            skills: Vec::new(),
            goal_atoms: Vec::new(),
            decisions: vec![decision("correlation", &[0.4, 0.2], 0)],
            choice: Some(PendingChoice {
                stage: "how".into(),
                labels: vec!["Wipe".into(), "Pick".into()],
                proposed: Some(1),
            }),
            mi_cv_accuracy: None,
            emg_margin: None,
            mi2_cv_accuracy: None,
            ssvep_cv_accuracy: None,
        };
        assert_eq!(
            override_choice(&status),
            OverrideChoice::Confirm {
                proposal: "skill Pick".into(),
                labels: vec!["Wipe".into(), "Pick".into()],
                proposed: Some(1),
            }
        );
        status.proposal = None;
        status.stage = "how".into();
        assert_eq!(
            override_choice(&status),
            OverrideChoice::Options {
                stage: "how".into(),
                labels: vec!["Wipe".into(), "Pick".into()]
            }
        );
        // Without the server's list nothing is guessed from the decoder bars.
        status.choice = None;
        assert_eq!(override_choice(&status), OverrideChoice::None);
    }

    #[test]
    fn the_right_edge_follows_the_preview_delay_and_lets_a_stall_scroll_away() {
        let mut clock = ScrollClock::default();
        assert_eq!(clock.end_us(1_000, None), 1_000);
        // Messages every 50 ms, 500 ms late; frames every 16 ms.
        let mut edge = Vec::new();
        for frame in 0..600_i64 {
            let now = 10_000_000 + frame * 16_000;
            let last = (now - 500_000) / 50_000 * 50_000;
            edge.push((now, clock.end_us(now, Some(last))));
        }
        let (now, end) = *edge.last().unwrap();
        assert!((now - end - 525_000).abs() < 10_000, "lag {}", now - end);
        // Monotonic: it never jumps back.
        assert!(edge.windows(2).all(|w| w[1].1 > w[0].1));
        // A stall: the delay stops growing at the cap, so the edge keeps moving with the clock.
        let mut stalled = ScrollClock::default();
        assert_eq!(stalled.end_us(5_000_000, Some(0)), 4_000_000);
        assert_eq!(stalled.end_us(6_000_000, Some(0)), 5_000_000);
    }

    fn mirrored(seq: u32, text: &str, at: Option<i64>) -> Mirror {
        Mirror {
            seq,
            screen: Screen::Text { text: text.into() },
            at_server_us: at,
            scene_image_url: None,
            scene_object_ids: Vec::new(),
        }
    }

    #[test]
    fn the_mirror_shows_timed_screens_at_their_time_in_order() {
        let mut q = MirrorQueue::default();
        assert!(!q.advance(Some(0)));
        q.push(mirrored(1, "Get ready", None));
        q.push(mirrored(3, "Clench", Some(2_000)));
        q.push(mirrored(2, "Rest", Some(1_000)));
        // Without a clock only the untimed one shows.
        assert!(q.advance(None));
        assert_eq!(q.shown().map(|m| m.seq), Some(1));
        assert!(!q.advance(Some(999)));
        assert!(q.advance(Some(1_000)));
        assert_eq!(q.shown().map(|m| m.seq), Some(2));
        // Late: everything due at once, the last one stays.
        assert!(q.advance(Some(5_000)));
        assert_eq!(q.shown().map(|m| m.seq), Some(3));
        assert!(!q.advance(Some(6_000)));
        // An untimed screen goes before any waiting timed one.
        q.push(mirrored(4, "later", Some(10_000)));
        q.push(mirrored(5, "now", None));
        assert!(q.advance(Some(7_000)));
        assert_eq!(q.shown().map(|m| m.seq), Some(5));
        // Bounded.
        for k in 0..100 {
            q.push(mirrored(10 + k, "x", Some(20_000 + i64::from(k))));
        }
        assert!(q.pending.len() <= MAX_MIRROR_QUEUED);
    }

    fn preview(t_first: i64, values: &[&[f32]]) -> EegPreview {
        EegPreview {
            t_first_server_us: t_first,
            sfreq_hz: 125.0,
            ch_names: (0..values.len()).map(|i| format!("C{i}")).collect(),
            samples_uv: values.iter().map(|v| v.to_vec()).collect(),
        }
    }

    #[test]
    fn traces_keep_the_window_count_samples_and_break_at_gaps() {
        let mut traces = Traces::default();
        // 8 s of a ramp on channel 0, a constant on channel 1, in 50 ms messages.
        let mut t = 0;
        for m in 0..160 {
            let ramp: Vec<f32> = (0..6).map(|k| (m * 6 + k) as f32).collect();
            traces.push(&preview(t, &[&ramp, &[5.0; 6]]));
            t += 48_000;
        }
        assert_eq!(traces.n_received(), 960);
        assert_eq!(traces.n_gaps(), 0);
        assert_eq!(traces.ch_names(), ["C0", "C1"]);
        assert_eq!(
            traces.summary(Some(159 * 48_000 + 140_000)),
            "2 channels at 125 Hz · 0 gaps · newest 0.1 s ago"
        );
        assert_eq!(Traces::default().summary(None), "no EEG preview yet");
        let last = traces.last_t_us().unwrap();
        assert_eq!(last, 159 * 48_000 + 40_000);
        // Only the window (plus margin) is kept.
        assert!(traces.samples[0].len() <= 6 * 125 + 2);

        let l = traces.layout(0, last, TRACE_WINDOW_US, 500.0, 100.0, 50.0);
        assert_eq!(l.runs.len(), 1);
        let run = &l.runs[0];
        assert!(run.len() >= 620 && run.len() <= 626, "{}", run.len());
        // Scrolls left to right, newest at the right edge, rising ramp going up the band.
        assert!((run.last().unwrap().0 - 500.0).abs() < 1e-9);
        assert!(run.first().unwrap().0 >= 0.0);
        assert!(run.windows(2).all(|w| w[1].0 > w[0].0));
        assert!(run.iter().all(|&(_, y)| (100.0..=150.0).contains(&y)));
        assert!(run.first().unwrap().1 > run.last().unwrap().1);
        // The constant channel: a line in the middle of its band.
        let flat = traces.layout(1, last, TRACE_WINDOW_US, 500.0, 0.0, 50.0);
        assert!(flat.runs[0].iter().all(|&(_, y)| (y - 25.0).abs() < 1e-9));

        // A missing half second, and a NaN: three runs; the gap is counted.
        traces.push(&preview(
            last + 500_000,
            &[&[1.0, f32::NAN, 2.0], &[5.0; 3]],
        ));
        assert_eq!(traces.n_gaps(), 1);
        let l = traces.layout(0, last + 600_000, TRACE_WINDOW_US, 500.0, 0.0, 50.0);
        assert_eq!(l.runs.len(), 3);
        assert_eq!(l.runs[1].len(), 1);

        // A new server run (time goes back) or another montage starts over.
        traces.push(&preview(0, &[&[1.0]]));
        assert_eq!(traces.ch_names(), ["C0"]);
        assert_eq!(traces.last_t_us(), Some(0));
        assert!(
            traces
                .layout(5, 0, TRACE_WINDOW_US, 1.0, 0.0, 1.0)
                .runs
                .is_empty()
        );
    }

    #[test]
    fn an_artefact_does_not_flatten_the_trace() {
        let mut traces = Traces::default();
        let mut values: Vec<f32> = (0..600)
            .map(|k| if k % 2 == 0 { -10.0 } else { 10.0 })
            .collect();
        values[300] = 5_000.0;
        traces.push(&preview(0, &[&values]));
        let l = traces.layout(0, 600 * 8_000, TRACE_WINDOW_US, 100.0, 0.0, 100.0);
        assert!((l.span_uv - 20.0).abs() < 1e-6, "{}", l.span_uv);
        let ys: Vec<f64> = l.runs[0].iter().map(|&(_, y)| y).collect();
        assert!(ys.contains(&0.0) && ys.contains(&100.0));
    }
}
