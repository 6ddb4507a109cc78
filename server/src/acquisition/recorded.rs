//! A participant answered by real EEG: a scripted intent ("look at the 13 Hz object", "imagine
//! the right hand") is answered with the next unused recorded trial of the matching class from
//! a labelled recording, played back like live data, so end-to-end tests run on real EEG.

use super::replay::{Marker, Pace, Replay, SourceError, StreamInfo};
use super::sim::{Imagery, Intent};
use crate::recording::TrialSet;

/// The class names a labelled set may use for each imagined movement.
fn imagery_names(imagery: Imagery) -> &'static [&'static str] {
    match imagery {
        Imagery::LeftHand => &["left_fist", "left_hand", "left"],
        Imagery::RightHand => &["right_fist", "right_hand", "right"],
        Imagery::Feet => &["feet", "both_feet", "foot"],
    }
}

/// Recorded trials handed out class by class, in file order.
#[derive(Debug)]
pub struct RecordedResponses {
    set: TrialSet,
    /// Per class, the trial indices in file order, and how many were handed out.
    by_class: Vec<Vec<usize>>,
    used: Vec<usize>,
}

impl RecordedResponses {
    pub fn new(set: TrialSet) -> Self {
        let mut by_class = vec![Vec::new(); set.class_names.len()];
        for (i, &c) in set.labels.iter().enumerate() {
            by_class[c].push(i);
        }
        let used = vec![0; by_class.len()];
        Self {
            set,
            by_class,
            used,
        }
    }

    /// The labelled set the trials come from.
    pub fn set(&self) -> &TrialSet {
        &self.set
    }

    /// The class of the set that answers `intent`: the stimulus frequency looked at (within
    /// 0.05 Hz), else the imagined movement by class name, else a `rest` class.
    pub fn class_for(&self, intent: &Intent) -> Result<usize, SourceError> {
        let names = &self.set.class_names;
        let found = if let Some(f) = intent.look_at_hz {
            self.set.freqs_hz.iter().position(|&g| (g - f).abs() < 0.05)
        } else if let Some(m) = intent.imagine {
            names
                .iter()
                .position(|n| imagery_names(m).contains(&n.to_ascii_lowercase().as_str()))
        } else {
            names.iter().position(|n| n.eq_ignore_ascii_case("rest"))
        };
        found.ok_or_else(|| SourceError::NoClass {
            file: self.set.source.display().to_string(),
            intent: format!("{intent:?}"),
            classes: names.join(", "),
        })
    }

    /// The next unused trial of the class answering `intent`; once a class is used up its trials
    /// are handed out again from the first (the marker says so).
    pub fn respond(&mut self, intent: &Intent) -> Result<(usize, bool), SourceError> {
        let class = self.class_for(intent)?;
        self.respond_class(class)
    }

    /// The next unused trial of `class` (index into the set's classes), and whether the class
    /// had been used up and starts over.
    pub fn respond_class(&mut self, class: usize) -> Result<(usize, bool), SourceError> {
        let name = self.set.class_names.get(class).map_or("?", String::as_str);
        let trials = match self.by_class.get(class) {
            Some(t) if !t.is_empty() => t,
            _ => {
                return Err(SourceError::Empty {
                    what: format!("class {class} ({name}) of {}", self.set.source.display()),
                });
            }
        };
        let k = self.used[class];
        self.used[class] += 1;
        Ok((trials[k % trials.len()], k >= trials.len()))
    }

    /// A replay of one recorded trial per intent, back to back, each onset marked with the
    /// intent, the trial and its class.
    pub fn replay(
        &mut self,
        intents: &[Intent],
        chunk_s: f64,
        t0_us: i64,
        pace: Pace,
    ) -> Result<Replay, SourceError> {
        let (n_ch, n_s) = (self.set.n_channels, self.set.n_samples);
        let mut frames = Vec::with_capacity(intents.len() * n_s * n_ch);
        let mut markers = Vec::with_capacity(intents.len());
        for (k, intent) in intents.iter().enumerate() {
            let (trial, reused) = self.respond(intent)?;
            let x = self.set.trial(trial);
            for s in 0..n_s {
                frames.extend((0..n_ch).map(|c| x[c * n_s + s]));
            }
            markers.push(Marker {
                t_us: ((k * n_s) as f64 * 1e6 / self.set.sfreq_hz).round() as i64,
                text: format!(
                    "intent {intent:?}: trial {trial} ({}){}",
                    self.set.class_names[self.set.labels[trial]],
                    if reused { ", reused" } else { "" }
                ),
            });
        }
        let info = StreamInfo {
            name: format!("recorded responses from {}", self.set.source.display()),
            n_channels: n_ch,
            sfreq_hz: self.set.sfreq_hz,
            ch_names: self.set.ch_names.clone(),
            ch_units: crate::recording::units::uniform(&self.set.unit(), n_ch),
        };
        Replay::new(info, frames, markers, chunk_s, t0_us, pace)
    }
}
