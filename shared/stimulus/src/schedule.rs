//! Timed screen sequences from the paper's Appendix 5: MI calibration, EMG calibration, the
//! task-time MI screen and the "clench if incorrect" prompt. Offsets are µs from the sequence
//! start; the server adds its clock's start time and sends each step ahead, and the page shows
//! it on the first frame at or after that time.

use noir_protocol::stimulus::{CueOption, MiCue, Screen};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{RngCore, SeedableRng};
use serde::Serialize;
use thiserror::Error;

/// One screen and when it starts, µs after the sequence start.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    pub offset_us: i64,
    pub screen: Screen,
}

/// A span of EEG to record and its label (an MI class or an EMG state).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Window {
    pub label: String,
    /// Index of the step whose onset starts the trial (the cue), in [`Sequence::steps`].
    pub cue_step: usize,
    pub start_offset_us: i64,
    pub end_offset_us: i64,
}

/// A whole sequence: its screens, the windows to record, and its length.
#[derive(Debug, Clone, PartialEq)]
pub struct Sequence {
    pub steps: Vec<Step>,
    pub windows: Vec<Window>,
    pub total_us: i64,
}

impl Sequence {
    fn push(&mut self, at_us: i64, screen: Screen) -> usize {
        self.steps.push(Step {
            offset_us: at_us,
            screen,
        });
        self.steps.len() - 1
    }
}

/// Why a sequence cannot be planned.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum ScheduleError {
    #[error("{what} must be at least {min}, got {got}")]
    TooFew {
        what: &'static str,
        min: u32,
        got: u32,
    },
    #[error("class {cue:?} is listed twice")]
    DuplicateClass { cue: MiCue },
    #[error("{what} must be positive and finite, got {got_s} s")]
    BadDuration { what: &'static str, got_s: f64 },
    #[error("{n} options do not fit the {max} MI symbols")]
    TooManyOptions { n: usize, max: usize },
}

/// MI calibration timing (the paper's defaults).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MiCalibration {
    pub classes: Vec<MiCue>,
    pub n_blocks: u32,
    pub trials_per_class: u32,
    /// The '.' warning.
    pub ready_s: f64,
    /// The cue symbol is shown this long; the last `record_s` of it are recorded.
    pub cue_s: f64,
    pub record_s: f64,
    /// Uniformly random rest after each trial, in [rest_min_s, rest_max_s].
    pub rest_min_s: f64,
    pub rest_max_s: f64,
    /// "Block b of n" before each block.
    pub block_title_s: f64,
}

impl MiCalibration {
    /// The paper's 4 classes, 4 blocks of 5 trials per class.
    pub fn paper() -> Self {
        Self::new(MiCue::ALL.to_vec(), 4, 5)
    }

    pub fn new(classes: Vec<MiCue>, n_blocks: u32, trials_per_class: u32) -> Self {
        Self {
            classes,
            n_blocks,
            trials_per_class,
            ready_s: 1.0,
            cue_s: 5.5,
            record_s: 5.0,
            rest_min_s: 0.5,
            rest_max_s: 2.0,
            block_title_s: 2.0,
        }
    }

    /// The sequence, trial order shuffled per block and rests drawn from `seed`.
    pub fn plan(&self, seed: u64) -> Result<Sequence, ScheduleError> {
        self.validate()?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut seq = Sequence {
            steps: Vec::new(),
            windows: Vec::new(),
            total_us: 0,
        };
        let mut t_us = 0i64;
        for block in 0..self.n_blocks {
            seq.push(
                t_us,
                Screen::Text {
                    text: format!("Block {} of {}", block + 1, self.n_blocks),
                },
            );
            t_us += us(self.block_title_s);
            let mut order: Vec<MiCue> = self
                .classes
                .iter()
                .flat_map(|&c| std::iter::repeat_n(c, self.trials_per_class as usize))
                .collect();
            shuffle(&mut order, &mut rng);
            for cue in order {
                seq.push(t_us, Screen::Ready);
                t_us += us(self.ready_s);
                let cue_step = seq.push(t_us, Screen::Cue { cue });
                let cue_end_us = t_us + us(self.cue_s);
                seq.windows.push(Window {
                    label: cue.label().to_owned(),
                    cue_step,
                    start_offset_us: cue_end_us - us(self.record_s),
                    end_offset_us: cue_end_us,
                });
                t_us = cue_end_us;
                seq.push(t_us, Screen::Blank);
                let span_us = us(self.rest_max_s) - us(self.rest_min_s);
                t_us += us(self.rest_min_s) + uniform(&mut rng, span_us);
            }
        }
        seq.push(
            t_us,
            Screen::Text {
                text: "Calibration done".into(),
            },
        );
        seq.total_us = t_us;
        Ok(seq)
    }

    fn validate(&self) -> Result<(), ScheduleError> {
        for (what, min, got) in [
            ("classes", 2, self.classes.len() as u32),
            ("n_blocks", 1, self.n_blocks),
            ("trials_per_class", 1, self.trials_per_class),
        ] {
            if got < min {
                return Err(ScheduleError::TooFew { what, min, got });
            }
        }
        for (i, &cue) in self.classes.iter().enumerate() {
            if self.classes[..i].contains(&cue) {
                return Err(ScheduleError::DuplicateClass { cue });
            }
        }
        for (what, got_s) in [
            ("ready_s", self.ready_s),
            ("cue_s", self.cue_s),
            ("record_s", self.record_s),
            ("rest_min_s", self.rest_min_s),
            ("block_title_s", self.block_title_s),
        ] {
            if !(got_s.is_finite() && got_s > 0.0) {
                return Err(ScheduleError::BadDuration { what, got_s });
            }
        }
        if self.record_s > self.cue_s {
            return Err(ScheduleError::BadDuration {
                what: "record_s (longer than cue_s)",
                got_s: self.record_s,
            });
        }
        if !(self.rest_max_s.is_finite() && self.rest_max_s >= self.rest_min_s) {
            return Err(ScheduleError::BadDuration {
                what: "rest_max_s (below rest_min_s)",
                got_s: self.rest_max_s,
            });
        }
        Ok(())
    }
}

/// The EMG calibration: three "Rest" and three "Clench" 500 ms windows, alternating, each after
/// a written "Get ready".
pub fn emg_calibration() -> Sequence {
    let mut seq = Sequence {
        steps: Vec::new(),
        windows: Vec::new(),
        total_us: 0,
    };
    let mut t_us = 0;
    for i in 0..6 {
        let word = if i % 2 == 0 { "Rest" } else { "Clench" };
        seq.push(
            t_us,
            Screen::Text {
                text: "Get ready".into(),
            },
        );
        t_us += 1_500_000;
        let cue_step = seq.push(t_us, Screen::Text { text: word.into() });
        seq.windows.push(Window {
            label: word.to_lowercase(),
            cue_step,
            start_offset_us: t_us,
            end_offset_us: t_us + 500_000,
        });
        t_us += 500_000;
        seq.push(t_us, Screen::Blank);
        t_us += 1_500_000;
    }
    seq.total_us = t_us;
    seq
}

/// At a decision point: "Clench if incorrect" with a written countdown of `countdown_s`
/// seconds, then "Now" for the 500 ms window.
pub fn confirm_prompt(countdown_s: u32) -> Sequence {
    let mut seq = Sequence {
        steps: Vec::new(),
        windows: Vec::new(),
        total_us: 0,
    };
    seq.push(
        0,
        Screen::Countdown {
            text: "Clench if incorrect".into(),
            from_s: countdown_s,
        },
    );
    let t_us = i64::from(countdown_s) * 1_000_000;
    let cue_step = seq.push(t_us, Screen::Text { text: "Now".into() });
    seq.windows.push(Window {
        label: "confirm".into(),
        cue_step,
        start_offset_us: t_us,
        end_offset_us: t_us + 500_000,
    });
    seq.push(t_us + 500_000, Screen::Blank);
    seq.total_us = t_us + 500_000;
    seq
}

/// Task-time MI: the instruction for `instruction_s`, then the symbol-to-option mapping;
/// recording starts 2 s after the mapping appears and lasts `window_s`.
pub fn task_mi(
    instruction: &str,
    options: &[String],
    instruction_s: f64,
    window_s: f64,
) -> Result<Sequence, ScheduleError> {
    if options.len() > MiCue::ALL.len() {
        return Err(ScheduleError::TooManyOptions {
            n: options.len(),
            max: MiCue::ALL.len(),
        });
    }
    if options.len() < 2 {
        return Err(ScheduleError::TooFew {
            what: "options",
            min: 2,
            got: options.len() as u32,
        });
    }
    for (what, got_s) in [("instruction_s", instruction_s), ("window_s", window_s)] {
        if !(got_s.is_finite() && got_s > 0.0) {
            return Err(ScheduleError::BadDuration { what, got_s });
        }
    }
    let mut seq = Sequence {
        steps: Vec::new(),
        windows: Vec::new(),
        total_us: 0,
    };
    seq.push(
        0,
        Screen::Text {
            text: instruction.to_owned(),
        },
    );
    let t_us = us(instruction_s);
    let cue_step = seq.push(
        t_us,
        Screen::Options {
            instruction: instruction.to_owned(),
            options: options
                .iter()
                .zip(MiCue::ALL)
                .map(|(label, cue)| CueOption {
                    cue,
                    label: label.clone(),
                })
                .collect(),
        },
    );
    let start_us = t_us + 2_000_000;
    seq.windows.push(Window {
        label: "task_mi".into(),
        cue_step,
        start_offset_us: start_us,
        end_offset_us: start_us + us(window_s),
    });
    seq.total_us = start_us + us(window_s);
    seq.push(seq.total_us, Screen::Blank);
    Ok(seq)
}

fn us(s: f64) -> i64 {
    (s * 1e6).round() as i64
}

/// Uniform integer in [0, span_us]; the modulo bias is below 1e-13 for spans of seconds.
fn uniform(rng: &mut ChaCha8Rng, span_us: i64) -> i64 {
    if span_us <= 0 {
        return 0;
    }
    (rng.next_u64() % (span_us as u64 + 1)) as i64
}

/// Fisher-Yates, by hand: `rand`'s `SliceRandom` would pull the whole `rand` crate in for this.
fn shuffle<T>(items: &mut [T], rng: &mut ChaCha8Rng) {
    for i in (1..items.len()).rev() {
        let j = (rng.next_u64() % (i as u64 + 1)) as usize;
        items.swap(i, j);
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn paper_calibration_has_20_trials_per_class_in_4_blocks() {
        let seq = MiCalibration::paper().plan(7).unwrap();
        assert_eq!(seq.windows.len(), 80);
        for cue in MiCue::ALL {
            let n = seq
                .windows
                .iter()
                .filter(|w| w.label == cue.label())
                .count();
            assert_eq!(n, 20, "{cue:?}");
        }
        // Each block holds 5 of each class.
        for block in seq.windows.chunks(20) {
            for cue in MiCue::ALL {
                assert_eq!(block.iter().filter(|w| w.label == cue.label()).count(), 5);
            }
        }
    }

    #[test]
    fn trial_timing_follows_the_paper() {
        let seq = MiCalibration::paper().plan(3).unwrap();
        for w in &seq.windows {
            let cue = &seq.steps[w.cue_step];
            let ready = &seq.steps[w.cue_step - 1];
            let rest = &seq.steps[w.cue_step + 1];
            assert_eq!(ready.screen, Screen::Ready);
            assert_eq!(cue.offset_us - ready.offset_us, 1_000_000);
            assert_eq!(w.start_offset_us - cue.offset_us, 500_000);
            assert_eq!(w.end_offset_us - w.start_offset_us, 5_000_000);
            assert_eq!(rest.offset_us, w.end_offset_us);
            assert_eq!(rest.screen, Screen::Blank);
            let next = &seq.steps[w.cue_step + 2];
            let rest_us = next.offset_us - rest.offset_us;
            assert!((500_000..=2_000_000).contains(&rest_us), "{rest_us}");
        }
        assert!(
            seq.steps
                .windows(2)
                .all(|p| p[0].offset_us <= p[1].offset_us)
        );
    }

    #[test]
    fn seeded_and_varied() {
        let a = MiCalibration::paper().plan(1).unwrap();
        assert_eq!(a, MiCalibration::paper().plan(1).unwrap());
        let b = MiCalibration::paper().plan(2).unwrap();
        assert_ne!(a.windows, b.windows);
    }

    #[test]
    fn bad_plans_are_refused() {
        let mut c = MiCalibration::paper();
        c.classes = vec![MiCue::Left, MiCue::Left];
        assert_eq!(
            c.plan(0),
            Err(ScheduleError::DuplicateClass { cue: MiCue::Left })
        );
        let mut c = MiCalibration::paper();
        c.record_s = 6.0;
        assert!(c.plan(0).is_err());
        assert!(MiCalibration::new(vec![MiCue::Left], 1, 1).plan(0).is_err());
    }

    #[test]
    fn emg_and_confirm() {
        let emg = emg_calibration();
        let labels: Vec<_> = emg.windows.iter().map(|w| w.label.as_str()).collect();
        assert_eq!(
            labels,
            ["rest", "clench", "rest", "clench", "rest", "clench"]
        );
        assert!(
            emg.windows
                .iter()
                .all(|w| w.end_offset_us - w.start_offset_us == 500_000)
        );
        let c = confirm_prompt(3);
        assert_eq!(c.windows[0].start_offset_us, 3_000_000);
        let t = task_mi("Choose a skill", &["Pick".into(), "Push".into()], 2.0, 5.0).unwrap();
        assert_eq!(
            t.windows[0].start_offset_us - t.steps[1].offset_us,
            2_000_000
        );
        assert!(task_mi("x", &vec!["a".to_string(); 5], 1.0, 1.0).is_err());
    }
}
