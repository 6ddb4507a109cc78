//! The photodiode test pattern: `?pattern=flicker&freqs=...&mode=square|sine&seconds=N`. Starts
//! at once (an experimenter's tool, no participant warning), a 2×2 grid of full quadrants (one
//! frequency fills the window), and at the end a report from the page's own frame log: refresh,
//! frames, dropped frames, and each target's spectral peak. The log and the report are left on
//! `window.noirPatternLog` / `window.noirPatternReport` (JSON text) for probes to compare with.

use std::cell::RefCell;

use noir_protocol::stimulus::{FlickerTarget, Screen};
use serde::Serialize;

use crate::browser;
use crate::present::{PATTERN_SCENE_ID, Presenter};
use crate::route::PatternSpec;

/// Frames logged at most (10 min at 60 Hz); the pattern stops logging beyond.
const MAX_FRAMES: usize = 36_000;

/// One drawn frame of the pattern.
#[derive(Debug, Clone, Copy)]
struct PatternFrame {
    t_raf_us: i64,
    t_present_us: i64,
    /// Refreshes since the pattern's first frame (the presenter's flicker clock).
    refresh_index: u64,
    /// The refresh period the presenter counted refreshes and square cycles with.
    period_us: f64,
    intensities: [f32; 4],
}

#[derive(Debug, Serialize)]
struct PatternLog<'a> {
    /// The rAF timestamps (ms, the page clock) of the drawn frames.
    t_raf_ms: Vec<f64>,
    /// The estimated presentation times (ms, the page clock) the intensities were computed for.
    t_present_ms: Vec<f64>,
    /// Refreshes since the first frame: a dropped frame skips an index.
    refresh_index: Vec<u64>,
    /// The refresh period (µs) the presenter used on each frame (the page's measurement).
    period_us: Vec<f64>,
    /// Per frame, the intensity of each target.
    intensities: Vec<&'a [f32]>,
}

#[derive(Debug, Serialize)]
struct PatternReport {
    mode: &'static str,
    freqs_hz: Vec<f64>,
    seconds: f64,
    n_frames: usize,
    n_dropped: u32,
    refresh_hz: Option<f64>,
    /// Each target's spectral peak in its own logged intensity sequence.
    peaks_hz: Vec<Option<f64>>,
}

/// A running test pattern.
#[derive(Debug)]
pub struct PatternRun {
    spec: PatternSpec,
    t0_present_us: Option<i64>,
    frames: Vec<PatternFrame>,
    done: bool,
}

impl PatternRun {
    /// Start: the flicker screen is queued at once.
    pub fn new(spec: PatternSpec, presenter: &RefCell<Presenter>) -> Self {
        let targets = spec
            .freqs_hz
            .iter()
            .enumerate()
            .map(|(i, &freq_hz)| FlickerTarget {
                object_index: i as u32,
                freq_hz,
                phase_rad: 0.0,
            })
            .collect();
        presenter.borrow_mut().schedule(
            None,
            Screen::Flicker {
                scene_id: PATTERN_SCENE_ID,
                mode: spec.mode,
                targets,
                contrast: 1.0,
            },
            None,
        );
        let capacity = ((spec.seconds * 250.0) as usize).min(MAX_FRAMES);
        Self {
            spec,
            t0_present_us: None,
            frames: Vec::with_capacity(capacity),
            done: false,
        }
    }

    pub fn grid(&self) -> (u32, u32) {
        self.spec.grid()
    }

    /// Before the presenter decides the frame presented at `t_present_us`: end on time.
    pub fn before_frame(&mut self, presenter: &mut Presenter, t_present_us: i64) {
        let Some(t0) = self.t0_present_us else {
            return;
        };
        if self.done || ((t_present_us - t0) as f64) < self.spec.seconds * 1e6 {
            return;
        }
        self.done = true;
        let report = self.report();
        presenter.schedule(
            None,
            Screen::Text {
                text: report_text(&report),
            },
            None,
        );
        self.publish(&report);
    }

    /// After a frame was drawn with these intensities, `refresh_index` refreshes of `period_us`
    /// into the flicker.
    pub fn after_frame(
        &mut self,
        t_raf_us: i64,
        t_present_us: i64,
        (refresh_index, period_us): (u64, f64),
        intensities: &[f32],
    ) {
        if self.done || intensities.is_empty() || self.frames.len() >= MAX_FRAMES {
            return;
        }
        self.t0_present_us.get_or_insert(t_present_us);
        let mut levels = [0f32; 4];
        for (slot, &l) in levels.iter_mut().zip(intensities) {
            *slot = l;
        }
        self.frames.push(PatternFrame {
            t_raf_us,
            t_present_us,
            refresh_index,
            period_us,
            intensities: levels,
        });
    }

    /// Escape: end now, with a report of what ran.
    pub fn stop(&mut self) {
        if !self.done {
            self.done = true;
            let report = self.report();
            self.publish(&report);
        }
    }

    fn report(&self) -> PatternReport {
        let stamps: Vec<f64> = self.frames.iter().map(|f| f.t_raf_us as f64).collect();
        let refresh = noir_stimulus::refresh::estimate(&stamps).ok();
        let t0 = self.t0_present_us.unwrap_or(0);
        let times_s: Vec<f64> = self
            .frames
            .iter()
            .map(|f| (f.t_present_us - t0) as f64 * 1e-6)
            .collect();
        let nyquist_hz = refresh.as_ref().map_or(30.0, |r| r.refresh_hz / 2.0);
        let peaks_hz = (0..self.spec.freqs_hz.len())
            .map(|i| {
                let x: Vec<f64> = self
                    .frames
                    .iter()
                    .map(|f| f64::from(f.intensities[i]))
                    .collect();
                noir_stimulus::spectrum::peak_hz(&times_s, &x, 0.5, nyquist_hz.min(40.0), 0.005)
            })
            .collect();
        PatternReport {
            mode: super::mode_name(self.spec.mode),
            freqs_hz: self.spec.freqs_hz.clone(),
            seconds: self.spec.seconds,
            n_frames: self.frames.len(),
            n_dropped: refresh.as_ref().map_or(0, |r| r.n_dropped),
            refresh_hz: refresh.map(|r| r.refresh_hz),
            peaks_hz,
        }
    }

    fn publish(&self, report: &PatternReport) {
        let n = self.spec.freqs_hz.len();
        let log = PatternLog {
            t_raf_ms: self
                .frames
                .iter()
                .map(|f| f.t_raf_us as f64 / 1e3)
                .collect(),
            t_present_ms: self
                .frames
                .iter()
                .map(|f| f.t_present_us as f64 / 1e3)
                .collect(),
            refresh_index: self.frames.iter().map(|f| f.refresh_index).collect(),
            period_us: self.frames.iter().map(|f| f.period_us).collect(),
            intensities: self.frames.iter().map(|f| &f.intensities[..n]).collect(),
        };
        match (serde_json::to_string(&log), serde_json::to_string(report)) {
            (Ok(log), Ok(report)) => {
                browser::set_window_value("noirPatternLog", &log);
                browser::set_window_value("noirPatternReport", &report);
                browser::log(&format!("test pattern done: {report}"));
            }
            (Err(e), _) | (_, Err(e)) => browser::error(&format!("pattern report: {e}")),
        }
        browser::set_body_data("patternDone", "1");
    }
}

fn report_text(r: &PatternReport) -> String {
    let mut lines = vec![format!(
        "Test pattern ({}) done: {} frames, {} dropped, refresh {}",
        r.mode,
        r.n_frames,
        r.n_dropped,
        r.refresh_hz
            .map_or_else(|| "unknown".to_owned(), |hz| format!("{hz:.2} Hz"))
    )];
    for (f, peak) in r.freqs_hz.iter().zip(&r.peaks_hz) {
        lines.push(match peak {
            Some(p) => format!("{f} Hz target: peak at {p:.3} Hz"),
            None => format!("{f} Hz target: no peak"),
        });
    }
    lines.join("\n")
}
