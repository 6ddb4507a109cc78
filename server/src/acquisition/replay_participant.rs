//! The replay participant: a live source whose EEG is real recorded trials chosen by what the
//! participant intends right now, so a whole session runs on real brain signals without a
//! person (`eeg.source = "replay"`, `noir demo --participant replay`).
//!
//! Two labelled sets answer it ([`crate::recording::TrialSet`], `.npz`):
//! - a motor-imagery set with a `rest` class (PhysioNet EEGMMIDB by default) gives the stream
//!   its channels and rate. Imagining a movement plays that class's trials back to back,
//!   imagining nothing plays `rest`;
//! - an SSVEP set (Kalunga's 13 / 17 / 21 Hz by default) is resampled to that rate and
//!   scaled to the MI set's amplitude on the same sites. While the target the participant
//!   looks at flickers on the participant page (read from the page's own frame log, so only
//!   what was really presented), its occipital channels are replaced by a trial of the class
//!   of that flicker's frequency, started at the flicker's first presented frame as the
//!   recording's trial started at stimulus onset. The session's frequencies must be the set's.
//! - a clench adds broadband EMG bursts (synthetic: these sets hold none), strongest at
//!   temporal and frontal sites, like the simulator's.
//!
//! Trials of a class are handed out in file order ([`RecordedResponses`]) and start over when
//! used up; each handout is a marker in the recording (`replay: ...`, with `reused` once a
//! class starts over), so a reader can tell which task-time windows saw trials the
//! calibration had seen. Consecutive trials are joined by a short raised-cosine cross-fade, so
//! no step edge adds broadband power.

use std::f64::consts::PI;
use std::sync::{Arc, Mutex};

use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use rustfft::FftPlanner;
use rustfft::num_complex::Complex;

use super::frames::Luminance;
use super::recorded::RecordedResponses;
use super::replay::{Chunk, Marker, Source, SourceError, StreamInfo};
use super::sim::{Intent, LiveIntent, emg_weight, gauss};
use crate::recording::TrialSet;

/// Cross-fade between consecutive trials, s.
const FADE_S: f64 = 0.1;

/// Why a replay participant cannot be built from its sets.
#[derive(Debug, thiserror::Error)]
pub enum ReplayParticipantError {
    #[error("{file}: no `rest` class (classes: {classes}); it answers an idle participant")]
    NoRest { file: String, classes: String },
    #[error("{file}: a {kind} set is needed here, this one is {got:?}")]
    Kind {
        file: String,
        kind: &'static str,
        got: String,
    },
    #[error(
        "{file}: SSVEP channel {channel} is not in the MI set ({mi_file}), which gives the stream its channels"
    )]
    Channel {
        file: String,
        channel: String,
        mi_file: String,
    },
    #[error("{file}: {problem}")]
    Data { file: String, problem: String },
}

/// Resample every channel of `x` (`n_channels` rows of `n_in` samples) to `n_out` samples by
/// the FFT method (scipy's `resample`, MNE's default): the spectrum truncated or zero-padded,
/// half the Nyquist bin kept on each side. Band-limited and exact for periodic signals; a
/// recorded trial's ends are not periodic, which is why trials are cross-faded where they meet.
pub fn resample_fft(x: &[f32], n_channels: usize, n_in: usize, n_out: usize) -> Vec<f32> {
    let mut planner = FftPlanner::<f64>::new();
    let forward = planner.plan_fft_forward(n_in);
    let inverse = planner.plan_fft_inverse(n_out);
    let n_keep = n_in.min(n_out);
    let mut out = Vec::with_capacity(n_channels * n_out);
    for row in x.chunks_exact(n_in).take(n_channels) {
        let mut spec: Vec<Complex<f64>> = row
            .iter()
            .map(|&v| Complex::new(f64::from(v), 0.0))
            .collect();
        forward.process(&mut spec);
        let mut y = vec![Complex::new(0.0, 0.0); n_out];
        // Positive frequencies below the shorter length's Nyquist, then the negative ones.
        let half = n_keep / 2;
        y[..half].copy_from_slice(&spec[..half]);
        for k in 1..half {
            y[n_out - k] = spec[n_in - k];
        }
        if n_keep.is_multiple_of(2) && half > 0 {
            // The Nyquist bin of the shorter length: split between +f and -f.
            let nyq = if n_in < n_out {
                spec[half]
            } else {
                spec[half] + spec[n_in - half]
            };
            y[half] = nyq * 0.5;
            y[n_out - half] = nyq * 0.5;
        } else if half > 0 || n_keep == 1 {
            y[half] = spec[half];
            if half > 0 {
                y[n_out - half] = spec[n_in - half];
            }
        }
        inverse.process(&mut y);
        let scale = 1.0 / n_in as f64;
        out.extend(y.iter().map(|c| (c.re * scale) as f32));
    }
    out
}

/// One recorded trial being played.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Play {
    class: usize,
    trial: usize,
    /// Sample of the trial played next.
    pos: usize,
}

/// Trials of one set played back to back, class by class, each faded in over the last.
#[derive(Debug)]
struct Tape {
    responses: RecordedResponses,
    /// Trials at the stream's rate: `(n_trials, n_channels, n_samples)`.
    x: Vec<f32>,
    n_channels: usize,
    n_samples: usize,
    now: Option<Play>,
    /// What fades out while `now` fades in, and the fade's samples left.
    old: Option<Play>,
    fade_left: usize,
    n_fade: usize,
    /// An overlay (the SSVEP channels) fades in from and out to nothing; the base tape starts
    /// at full weight.
    overlay: bool,
}

impl Tape {
    fn new(
        responses: RecordedResponses,
        x: Vec<f32>,
        n_samples: usize,
        n_fade: usize,
        overlay: bool,
    ) -> Self {
        let n_channels = responses.set().n_channels;
        Self {
            responses,
            x,
            n_channels,
            n_samples,
            now: None,
            old: None,
            fade_left: 0,
            // A trial hands over this long before its end, so keep it well inside a trial.
            n_fade: n_fade.min(n_samples / 4),
            overlay,
        }
    }

    fn add(&self, play: Play, weight: f64, out: &mut [f64]) {
        let row = |ch: usize| (play.trial * self.n_channels + ch) * self.n_samples + play.pos;
        for (ch, o) in out.iter_mut().enumerate() {
            *o += weight * f64::from(self.x[row(ch)]);
        }
    }

    /// Play the next trial of `class` from sample `pos`; the marker text says which.
    fn start(&mut self, class: usize, pos: usize) -> Result<String, SourceError> {
        let (trial, reused) = self.responses.respond_class(class)?;
        self.old = self.now;
        self.fade_left = if self.old.is_some() || self.overlay {
            self.n_fade
        } else {
            0
        };
        self.now = Some(Play {
            class,
            trial,
            pos: pos.min(self.n_samples.saturating_sub(self.n_fade + 1)),
        });
        let set = self.responses.set();
        Ok(format!(
            "trial {trial} ({}) of {}{}",
            set.class_names[class],
            set.source.display(),
            if reused { ", reused" } else { "" }
        ))
    }

    /// Stop playing (fading out what plays).
    fn stop(&mut self) {
        self.old = self.now.take();
        self.fade_left = self.n_fade;
    }

    /// The current sample of every channel into `out`, and the weight the tape has in it
    /// (below 1 while fading in from nothing or out to nothing); then advance. Near a
    /// trial's end the next trial of its class takes over (the marker text says which).
    fn sample(&mut self, out: &mut [f64]) -> Result<(f64, Option<String>), SourceError> {
        out.fill(0.0);
        // Raised cosine from 1 (fade start) down to 0.
        let w_old = if self.fade_left > 0 {
            0.5 - 0.5 * (PI * self.fade_left as f64 / self.n_fade as f64).cos()
        } else {
            0.0
        };
        self.fade_left = self.fade_left.saturating_sub(1);
        let mut weight = 0.0;
        if let Some(old) = self.old.take()
            && w_old > 0.0
        {
            self.add(old, w_old, out);
            weight += w_old;
            self.old = (old.pos + 1 < self.n_samples).then_some(Play {
                pos: old.pos + 1,
                ..old
            });
        }
        let mut marker = None;
        if let Some(play) = self.now {
            self.add(play, 1.0 - w_old, out);
            weight += 1.0 - w_old;
            let next = Play {
                pos: play.pos + 1,
                ..play
            };
            self.now = Some(next);
            if next.pos + self.n_fade >= self.n_samples {
                // The class goes on: its next trial fades in over this one's last samples.
                marker = Some(self.start(play.class, 0)?);
            }
        }
        Ok((weight, marker))
    }

    fn class_now(&self) -> Option<usize> {
        self.now.map(|p| p.class)
    }
}

/// What the SSVEP tape is answering: the flicker (by onset) and its class.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Looking {
    onset_us: i64,
    freq_hz: f64,
    class: Option<usize>,
}

/// A participant answered by recorded trials (see the module docs).
#[derive(Debug)]
pub struct ReplayParticipant {
    info: StreamInfo,
    mi: Tape,
    ssvep: Tape,
    /// Stream channel of each SSVEP-set channel.
    ssvep_at: Vec<usize>,
    /// Per stream channel, the EMG weight, its last white value.
    emg_weight: Vec<f64>,
    emg_prev: Vec<f64>,
    emg_v: f64,
    rng: ChaCha8Rng,
    luminance: Option<Arc<dyn Luminance>>,
    intent: Arc<Mutex<LiveIntent>>,
    /// The visual latency: a flicker is noticed this long after a frame shows it.
    latency_us: i64,
    chunk_s: f64,
    t0_us: i64,
    frame: u64,
    looking: Option<Looking>,
    imagining: Option<Intent>,
    /// Scratch rows, one value per channel of each set.
    mi_row: Vec<f64>,
    ssvep_row: Vec<f64>,
}

/// Settings of a replay participant besides its two sets.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplaySettings {
    pub seed: u64,
    /// Peak EMG amplitude of a clench at temporal sites, V.
    pub emg_v: f64,
    pub latency_s: f64,
    pub chunk_s: f64,
}

impl ReplayParticipant {
    /// Whether the two sets can answer a participant (kinds, trials, a `rest` class, every
    /// SSVEP site in the MI montage): the `rest` class and the stream channel of each SSVEP
    /// channel. [`ReplayParticipant::new`] checks this first; callers can check before loading
    /// anything else.
    pub fn check(
        mi: &TrialSet,
        ssvep: &TrialSet,
    ) -> Result<(usize, Vec<usize>), ReplayParticipantError> {
        let file = |s: &TrialSet| s.source.display().to_string();
        for (set, kind) in [(mi, "mi"), (ssvep, "ssvep")] {
            if !set.kind.starts_with(kind) {
                return Err(ReplayParticipantError::Kind {
                    file: file(set),
                    kind,
                    got: set.kind.clone(),
                });
            }
            if set.n_trials == 0 || set.n_samples == 0 {
                return Err(ReplayParticipantError::Data {
                    file: file(set),
                    problem: "no trials".into(),
                });
            }
        }
        let Some(rest) = mi
            .class_names
            .iter()
            .position(|n| n.eq_ignore_ascii_case("rest"))
        else {
            return Err(ReplayParticipantError::NoRest {
                file: file(mi),
                classes: mi.class_names.join(", "),
            });
        };
        let upper = |s: &str| s.trim().trim_matches('.').to_ascii_uppercase();
        let mut ssvep_at = Vec::with_capacity(ssvep.n_channels);
        for name in &ssvep.ch_names {
            let at = mi.ch_names.iter().position(|m| upper(m) == upper(name));
            ssvep_at.push(at.ok_or_else(|| ReplayParticipantError::Channel {
                file: file(ssvep),
                channel: name.clone(),
                mi_file: file(mi),
            })?);
        }
        Ok((rest, ssvep_at))
    }

    /// Build from an MI set (with `rest`) and an SSVEP set, streaming from `t0_us` on the
    /// server clock and following `intent` at every chunk.
    pub fn new(
        mi: TrialSet,
        ssvep: TrialSet,
        settings: &ReplaySettings,
        intent: Arc<Mutex<LiveIntent>>,
        t0_us: i64,
    ) -> Result<Self, ReplayParticipantError> {
        let (rest, ssvep_at) = Self::check(&mi, &ssvep)?;
        let file = |s: &TrialSet| s.source.display().to_string();
        let fs = mi.sfreq_hz;
        let n_out = (ssvep.n_samples as f64 * fs / ssvep.sfreq_hz).round() as usize;
        let mut x_ssvep = Vec::with_capacity(ssvep.n_trials * ssvep.n_channels * n_out);
        for t in 0..ssvep.n_trials {
            x_ssvep.extend(resample_fft(
                ssvep.trial(t),
                ssvep.n_channels,
                ssvep.n_samples,
                n_out,
            ));
        }
        // The SSVEP set's amplitude scale may be unknown (Kalunga's is): match its RMS to the
        // MI set's resting EEG on the same sites, so switching between them is seamless.
        let rms = |values: &mut dyn Iterator<Item = f64>| {
            let (mut sum, mut n) = (0.0, 0usize);
            for v in values {
                sum += v * v;
                n += 1;
            }
            (sum / n.max(1) as f64).sqrt()
        };
        let rest_rms = rms(&mut (0..mi.n_trials)
            .filter(|&t| mi.labels[t] == rest)
            .flat_map(|t| {
                let x = mi.trial(t);
                let n_s = mi.n_samples;
                ssvep_at
                    .iter()
                    .flat_map(move |&c| x[c * n_s..(c + 1) * n_s].iter().map(|&v| f64::from(v)))
            }));
        let ssvep_rms = rms(&mut x_ssvep.iter().map(|&v| f64::from(v)));
        if !(rest_rms.is_finite() && ssvep_rms.is_finite() && ssvep_rms > 0.0) {
            return Err(ReplayParticipantError::Data {
                file: file(&ssvep),
                problem: format!("no usable amplitude (RMS {ssvep_rms}, rest RMS {rest_rms})"),
            });
        }
        let gain = (rest_rms / ssvep_rms) as f32;
        x_ssvep.iter_mut().for_each(|v| *v *= gain);
        let n_fade = (FADE_S * fs).round() as usize;
        let info = StreamInfo {
            name: format!(
                "replay participant ({} + {})",
                mi.source.display(),
                ssvep.source.display()
            ),
            n_channels: mi.n_channels,
            sfreq_hz: fs,
            ch_names: mi.ch_names.clone(),
            // The SSVEP trials are scaled to the MI set's amplitude, so they share its unit.
            ch_units: crate::recording::units::uniform(&mi.unit(), mi.n_channels),
        };
        let emg_weight: Vec<f64> = mi.ch_names.iter().map(|n| emg_weight(n)).collect();
        let x_mi = mi.x.clone();
        let n_mi = mi.n_samples;
        let n_ch = mi.n_channels;
        let n_ssvep_ch = ssvep.n_channels;
        Ok(Self {
            emg_prev: vec![0.0; n_ch],
            emg_weight,
            emg_v: settings.emg_v,
            rng: ChaCha8Rng::seed_from_u64(settings.seed),
            luminance: None,
            intent,
            latency_us: (settings.latency_s * 1e6).round() as i64,
            chunk_s: settings.chunk_s,
            t0_us,
            frame: 0,
            looking: None,
            imagining: None,
            mi_row: vec![0.0; n_ch],
            ssvep_row: vec![0.0; n_ssvep_ch],
            mi: Tape::new(RecordedResponses::new(mi), x_mi, n_mi, n_fade, false),
            ssvep: Tape::new(RecordedResponses::new(ssvep), x_ssvep, n_out, n_fade, true),
            ssvep_at,
            info,
        })
    }

    /// Read what the participant page presents from `luminance` (its frame feed).
    pub fn with_luminance(mut self, luminance: Arc<dyn Luminance>) -> Self {
        self.luminance = Some(luminance);
        self
    }

    /// The stimulus frequencies the SSVEP set answers, Hz.
    pub fn freqs_hz(&self) -> &[f64] {
        &self.ssvep.responses.set().freqs_hz
    }

    fn stamp(&self, frame: u64) -> i64 {
        self.t0_us + (frame as f64 * 1e6 / self.info.sfreq_hz).round() as i64
    }

    fn frames_per_chunk(&self) -> u64 {
        ((self.chunk_s * self.info.sfreq_hz).round() as u64).max(1)
    }

    /// Server-clock time of the last sample of the next chunk (the stream never ends).
    pub fn next_chunk_last_us(&self) -> i64 {
        self.stamp(self.frame + self.frames_per_chunk() - 1)
    }

    /// The flicker looked at, as of `t_us` on the page (one latency ago for the eye), and
    /// the SSVEP class answering its frequency (`None` when the set has none).
    fn flicker_seen(&self, live: &LiveIntent, t_us: i64) -> Option<Looking> {
        let (Some(target), Some(luminance)) = (live.look_at_target, &self.luminance) else {
            return None;
        };
        let on = luminance.flicker(target, t_us - self.latency_us)?;
        let class = self
            .ssvep
            .responses
            .class_for(&Intent {
                look_at_hz: Some(on.freq_hz),
                ..Intent::default()
            })
            .ok();
        Some(Looking {
            onset_us: on.onset_us,
            freq_hz: on.freq_hz,
            class,
        })
    }

    /// Follow the intent read for this chunk: change trials where it changed.
    fn follow(
        &mut self,
        live: &LiveIntent,
        t_us: i64,
        markers: &mut Vec<Marker>,
    ) -> Result<(), SourceError> {
        let imagine = Intent {
            imagine: live.intent.imagine,
            ..Intent::default()
        };
        if self.imagining != Some(imagine) || self.mi.class_now().is_none() {
            let class = self.mi.responses.class_for(&imagine)?;
            let text = self.mi.start(class, 0)?;
            markers.push(Marker {
                t_us,
                text: format!("replay: {imagine:?} answered by {text}"),
            });
            self.imagining = Some(imagine);
        }
        let seen = self.flicker_seen(live, t_us);
        if seen != self.looking {
            match seen {
                Some(Looking {
                    onset_us,
                    freq_hz,
                    class: Some(class),
                }) => {
                    // Into the trial as far as the flicker has been on screen.
                    let pos = ((t_us - onset_us).max(0) as f64 * self.info.sfreq_hz / 1e6).round()
                        as usize;
                    let text = self.ssvep.start(class, pos)?;
                    markers.push(Marker {
                        t_us,
                        text: format!(
                            "replay: a {freq_hz} Hz flicker since {onset_us} us answered by {text}"
                        ),
                    });
                }
                Some(Looking { freq_hz, .. }) => {
                    // Not an error of the stream: the EEG goes on, without a response.
                    self.ssvep.stop();
                    markers.push(Marker {
                        t_us,
                        text: format!(
                            "replay: no recorded class answers a {freq_hz} Hz flicker ({} has {:?} Hz): no SSVEP",
                            self.ssvep.responses.set().source.display(),
                            self.freqs_hz()
                        ),
                    });
                }
                None => self.ssvep.stop(),
            }
            self.looking = seen;
        }
        Ok(())
    }
}

impl Source for ReplayParticipant {
    fn info(&self) -> &StreamInfo {
        &self.info
    }

    fn next_chunk(&mut self) -> Result<Option<Chunk>, SourceError> {
        let live = *self
            .intent
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        let n = self.frames_per_chunk();
        let mut markers = Vec::new();
        self.follow(&live, self.stamp(self.frame), &mut markers)?;
        let n_ch = self.info.n_channels;
        let mut frames = Vec::with_capacity(n as usize * n_ch);
        let mut t_us = Vec::with_capacity(n as usize);
        let mut mi_row = std::mem::take(&mut self.mi_row);
        let mut ssvep_row = std::mem::take(&mut self.ssvep_row);
        for _ in 0..n {
            let t = self.stamp(self.frame);
            t_us.push(t);
            let (_, m) = self.mi.sample(&mut mi_row)?;
            let (w, s) = self.ssvep.sample(&mut ssvep_row)?;
            for (k, &at) in self.ssvep_at.iter().enumerate() {
                mi_row[at] = (1.0 - w) * mi_row[at] + ssvep_row[k];
            }
            markers.extend([m, s].into_iter().flatten().map(|text| Marker {
                t_us: t,
                text: format!("replay: next {text}"),
            }));
            let clench = live.intent.clench;
            for ((v, w), prev) in mi_row
                .iter()
                .zip(&self.emg_weight)
                .zip(self.emg_prev.iter_mut())
            {
                let white = if clench { gauss(&mut self.rng) } else { 0.0 };
                // High-passed white noise (first difference): broadband muscle activity.
                let emg = self.emg_v * w * (white - *prev) / 2.0_f64.sqrt();
                *prev = white;
                frames.push((v + emg) as f32);
            }
            self.frame += 1;
        }
        self.mi_row = mi_row;
        self.ssvep_row = ssvep_row;
        Ok(Some(Chunk {
            frames,
            t_us,
            markers,
            ..Chunk::default()
        }))
    }
}

#[cfg(test)]
mod tests {
    use std::f64::consts::TAU;

    use super::*;
    use crate::acquisition::frames::{FrameFeed, TargetRef};
    use crate::acquisition::sim::Imagery;
    use noir_protocol::stimulus::{FlickerTarget, FrameRecord};

    const FS: f64 = 100.0;

    #[allow(clippy::too_many_arguments)] // test data builder
    fn set(
        kind: &str,
        channels: &[&str],
        classes: &[&str],
        freqs_hz: &[f64],
        sfreq_hz: f64,
        n_samples: usize,
        per_class: usize,
        value: impl Fn(usize, usize, usize) -> f32,
    ) -> TrialSet {
        let n_trials = classes.len() * per_class;
        let labels: Vec<usize> = (0..n_trials).map(|t| t / per_class).collect();
        let mut x = Vec::new();
        for t in 0..n_trials {
            for c in 0..channels.len() {
                x.extend((0..n_samples).map(|k| value(t, c, k)));
            }
        }
        TrialSet {
            source: format!("{kind}.npz").into(),
            x,
            n_trials,
            n_channels: channels.len(),
            n_samples,
            blocks: (0..n_trials).map(|t| (t % per_class) as i64).collect(),
            labels,
            sfreq_hz,
            freqs_hz: freqs_hz.to_vec(),
            ch_names: channels.iter().map(|c| (*c).to_owned()).collect(),
            class_names: classes.iter().map(|c| (*c).to_owned()).collect(),
            kind: kind.to_owned(),
            meta: serde_json::Map::new(),
        }
    }

    const MI_CHANNELS: [&str; 5] = ["C3", "C4", "T7", "O1", "Oz"];

    /// 2 s MI trials at 100 Hz whose value is `trial + 0.01 * channel` (so a sample says where
    /// it came from); rest trials are 4 and 5.
    fn mi_set(classes: &[&str]) -> TrialSet {
        set("mi", &MI_CHANNELS, classes, &[], FS, 200, 2, |t, c, _| {
            t as f32 + 0.01 * c as f32
        })
    }

    /// 2 s SSVEP trials at 200 Hz: the class's tone, on Oz and O1.
    fn ssvep_set() -> TrialSet {
        set(
            "ssvep",
            &["Oz", "O1"],
            &["13Hz", "17Hz"],
            &[13.0, 17.0],
            200.0,
            400,
            2,
            |t, _, k| {
                let f = if t < 2 { 13.0 } else { 17.0 };
                (TAU * f * k as f64 / 200.0).sin() as f32
            },
        )
    }

    fn participant(mi: TrialSet) -> (ReplayParticipant, Arc<Mutex<LiveIntent>>, Arc<FrameFeed>) {
        let intent = Arc::new(Mutex::new(LiveIntent::default()));
        let settings = ReplaySettings {
            seed: 3,
            emg_v: 1.0,
            latency_s: 0.0,
            chunk_s: 0.1,
        };
        let feed = Arc::new(FrameFeed::new());
        let luminance: Arc<dyn Luminance> = feed.clone();
        let p = ReplayParticipant::new(mi, ssvep_set(), &settings, Arc::clone(&intent), 0)
            .unwrap()
            .with_luminance(luminance);
        (p, intent, feed)
    }

    /// `n` chunks: per sample the channel values, and the markers.
    fn run(p: &mut ReplayParticipant, n: usize) -> (Vec<Vec<f32>>, Vec<String>) {
        let (mut samples, mut markers) = (Vec::new(), Vec::new());
        for _ in 0..n {
            let chunk = p.next_chunk().unwrap().unwrap();
            samples.extend(chunk.frames.chunks(MI_CHANNELS.len()).map(<[f32]>::to_vec));
            markers.extend(chunk.markers.into_iter().map(|m| m.text));
        }
        (samples, markers)
    }

    fn set_intent(shared: &Mutex<LiveIntent>, live: LiveIntent) {
        *shared.lock().unwrap() = live;
    }

    #[test]
    fn idle_imagery_and_handover_play_the_recorded_trials_of_their_class() {
        let (mut p, intent, _) = participant(mi_set(&["left_fist", "right_fist", "rest"]));
        assert_eq!(p.info().sfreq_hz, FS);
        assert_eq!(p.info().ch_names, MI_CHANNELS);
        let (idle, markers) = run(&mut p, 2);
        assert!(markers[0].contains("trial 4 (rest)"), "{markers:?}");
        // The base tape starts at full weight: rest trial 4 from the first sample.
        for row in &idle {
            for (c, v) in row.iter().enumerate() {
                assert!((v - (4.0 + 0.01 * c as f32)).abs() < 1e-6, "{row:?}");
            }
        }
        set_intent(
            &intent,
            LiveIntent {
                intent: Intent {
                    imagine: Some(Imagery::LeftHand),
                    ..Intent::default()
                },
                look_at_target: None,
            },
        );
        let (left, markers) = run(&mut p, 21);
        assert!(markers[0].contains("trial 0 (left_fist)"), "{markers:?}");
        // Cross-faded over 0.1 s (10 samples), monotonically, then trial 0 itself.
        assert!(left[..10].windows(2).all(|w| w[1][0] <= w[0][0]));
        assert!((left[10][0] - 0.0).abs() < 1e-6 && (left[10][4] - 0.04).abs() < 1e-6);
        // 2 s trials hand over to the class's next trial 0.1 s before their end.
        assert!(
            markers
                .iter()
                .any(|m| m.contains("next trial 1 (left_fist)")),
            "{markers:?}"
        );
        assert!(
            (left[205][0] - 1.0).abs() < 1e-6,
            "trial 1 after the handover"
        );
        // Used up, a class starts over, and says so.
        let (_, markers) = run(&mut p, 20);
        assert!(
            markers
                .iter()
                .any(|m| m.contains("trial 0 (left_fist)") && m.contains("reused"))
        );
    }

    fn show_flicker(feed: &FrameFeed, seq: u32, onset_us: i64, freqs_hz: &[f64]) {
        let targets: Vec<FlickerTarget> = freqs_hz
            .iter()
            .enumerate()
            .map(|(i, &freq_hz)| FlickerTarget {
                object_index: i as u32,
                freq_hz,
                phase_rad: 0.0,
            })
            .collect();
        feed.flicker_screen(seq, &targets);
        let frames: Vec<FrameRecord> = (0..180)
            .map(|k| FrameRecord {
                index: k,
                t_present_server_us: onset_us + k as i64 * 16_667,
                n_missed_before: 0,
                intensities: vec![0.5; freqs_hz.len()],
            })
            .collect();
        feed.push(1, seq, &frames, onset_us);
    }

    #[test]
    fn a_flicker_looked_at_replaces_the_occipital_channels_from_its_onset() {
        let (mut p, intent, feed) = participant(mi_set(&["left_fist", "right_fist", "rest"]));
        run(&mut p, 5); // 0.5 s idle
        // Object 1 flickers at 17 Hz from 0.3 s on; the participant looks at it from 0.5 s.
        show_flicker(&feed, 7, 300_000, &[13.0, 17.0]);
        set_intent(
            &intent,
            LiveIntent {
                intent: Intent::default(),
                look_at_target: Some(TargetRef::Object(1)),
            },
        );
        let (rows, markers) = run(&mut p, 10);
        assert!(
            markers[0].contains("17 Hz flicker since 300000 us") && markers[0].contains("(17Hz)"),
            "{markers:?}"
        );
        // After the fade, Oz (channel 4) is the 17 Hz trial 0.2 s in (the flicker's age), at
        // the MI set's resting amplitude; C3 stays the rest trial.
        let tone: Vec<f64> = (10..100)
            .map(|k| (TAU * 17.0 * ((50 + k) as f64 / FS - 0.3)).sin())
            .collect();
        let oz: Vec<f64> = rows[10..].iter().map(|r| f64::from(r[4])).collect();
        let dot: f64 = tone.iter().zip(&oz).map(|(a, b)| a * b).sum();
        let norm = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
        assert!(
            dot / (norm(&tone) * norm(&oz)) > 0.999,
            "Oz follows the 17 Hz trial"
        );
        let rms = norm(&oz) / (oz.len() as f64).sqrt();
        // Both rest trials (4 and 5) on O1 and Oz.
        let rest_rms = ([4.03f64, 4.04, 5.03, 5.04]
            .iter()
            .map(|v| v * v)
            .sum::<f64>()
            / 4.0)
            .sqrt();
        assert!(
            (rms / rest_rms - 1.0).abs() < 0.05,
            "scaled: {rms} vs {rest_rms}"
        );
        assert!(
            rows.iter().all(|r| (r[0] - 4.0).abs() < 1e-6),
            "C3 untouched"
        );
        // Looking away (or the flicker ending) fades back to the resting occipital EEG.
        set_intent(&intent, LiveIntent::default());
        let (rows, _) = run(&mut p, 2);
        assert!((rows[15][4] - 4.04).abs() < 1e-6);
    }

    #[test]
    fn a_frequency_without_recorded_responses_is_marked_not_answered() {
        let (mut p, intent, feed) = participant(mi_set(&["left_fist", "right_fist", "rest"]));
        show_flicker(&feed, 3, 0, &[10.0]);
        set_intent(
            &intent,
            LiveIntent {
                intent: Intent::default(),
                look_at_target: Some(TargetRef::Index(0)),
            },
        );
        let (rows, markers) = run(&mut p, 3);
        assert!(
            markers
                .iter()
                .any(|m| m.contains("no recorded class answers a 10 Hz flicker")),
            "{markers:?}"
        );
        assert!(rows.iter().all(|r| (r[4] - 4.04).abs() < 1e-6), "no SSVEP");
    }

    #[test]
    fn a_clench_adds_emg_strongest_at_temporal_sites() {
        let (mut p, intent, _) = participant(mi_set(&["left_fist", "right_fist", "rest"]));
        let (calm, _) = run(&mut p, 2);
        assert!(calm.iter().all(|r| (r[2] - 4.02).abs() < 1e-6));
        set_intent(
            &intent,
            LiveIntent {
                intent: Intent {
                    clench: true,
                    ..Intent::default()
                },
                look_at_target: None,
            },
        );
        let (rows, _) = run(&mut p, 10);
        let var = |c: usize, base: f32| {
            rows.iter()
                .map(|r| f64::from(r[c] - base).powi(2))
                .sum::<f64>()
                / rows.len() as f64
        };
        let (t7, c3) = (var(2, 4.02), var(0, 4.0));
        assert!(t7 > 0.5 && t7 > 10.0 * c3, "T7 {t7}, C3 {c3}");
    }

    #[test]
    fn sets_that_cannot_answer_are_refused_naming_the_file() {
        let intent = Arc::new(Mutex::new(LiveIntent::default()));
        let settings = ReplaySettings {
            seed: 1,
            emg_v: 1.0,
            latency_s: 0.0,
            chunk_s: 0.1,
        };
        let err = ReplayParticipant::new(
            mi_set(&["left_fist", "right_fist"]),
            ssvep_set(),
            &settings,
            Arc::clone(&intent),
            0,
        )
        .unwrap_err();
        assert!(err.to_string().contains("mi.npz: no `rest` class"), "{err}");
        let no_oz = set(
            "mi",
            &["C3", "O1"],
            &["rest"],
            &[],
            FS,
            100,
            1,
            |_, _, _| 1.0,
        );
        let err = ReplayParticipant::new(no_oz, ssvep_set(), &settings, intent, 0).unwrap_err();
        assert!(
            err.to_string()
                .contains("SSVEP channel Oz is not in the MI set"),
            "{err}"
        );
    }

    /// The slow reference: the band-limited interpolation of a periodic sequence, evaluated
    /// from its DFT term by term.
    fn resample_reference(x: &[f64], n_out: usize) -> Vec<f64> {
        let n = x.len();
        let keep = n.min(n_out);
        (0..n_out)
            .map(|j| {
                let t = j as f64 * n as f64 / n_out as f64;
                let mut sum = 0.0;
                for k in 0..n {
                    let freq = if k <= n / 2 {
                        k as f64
                    } else {
                        k as f64 - n as f64
                    };
                    if freq.abs() * 2.0 > keep as f64 {
                        continue;
                    }
                    // DFT coefficient k.
                    let (mut re, mut im) = (0.0, 0.0);
                    for (m, &v) in x.iter().enumerate() {
                        let a = -TAU * k as f64 * m as f64 / n as f64;
                        re += v * a.cos();
                        im += v * a.sin();
                    }
                    let weight = if freq.abs() * 2.0 == keep as f64 {
                        0.5
                    } else {
                        1.0
                    };
                    let a = TAU * freq * t / n as f64;
                    sum += weight * (re * a.cos() - im * a.sin());
                }
                sum / n as f64
            })
            .collect()
    }

    #[test]
    fn fft_resampling_matches_the_band_limited_reference() {
        // A 13 Hz SSVEP-like tone plus a harmonic, 1 s at 256 Hz, to 160 Hz and back up.
        let x: Vec<f64> = (0..256)
            .map(|i| {
                let t = i as f64 / 256.0;
                (TAU * 13.0 * t).sin() + 0.3 * (TAU * 26.0 * t + 0.4).cos()
            })
            .collect();
        let xf: Vec<f32> = x.iter().map(|&v| v as f32).collect();
        for n_out in [160, 400] {
            let got = resample_fft(&xf, 1, 256, n_out);
            let want = resample_reference(&x, n_out);
            for (j, (g, w)) in got.iter().zip(&want).enumerate() {
                assert!(
                    (f64::from(*g) - w).abs() < 1e-5,
                    "n_out {n_out}, sample {j}"
                );
            }
            // In band, so the tone itself: exact at the new rate.
            for (j, g) in got.iter().enumerate() {
                let t = j as f64 / n_out as f64;
                let tone = (TAU * 13.0 * t).sin() + 0.3 * (TAU * 26.0 * t + 0.4).cos();
                assert!((f64::from(*g) - tone).abs() < 1e-5);
            }
        }
        // Two channels are resampled independently.
        let two: Vec<f32> = xf
            .iter()
            .chain(xf.iter().map(|v| -v).collect::<Vec<_>>().iter())
            .copied()
            .collect();
        let got = resample_fft(&two, 2, 256, 160);
        for j in 0..160 {
            assert!((got[j] + got[160 + j]).abs() < 1e-5);
        }
    }
}
