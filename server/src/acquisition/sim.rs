//! A simulated participant: synthetic EEG driven by a scripted intent ("look at the 7.5 Hz mug,
//! imagine the right hand, do not clench"), deterministic for a seed, for the embedded default
//! and for tests. It is a [`Source`] like an amplifier or a replay.
//!
//! Per channel, in microvolts:
//! - 1/f background (white noise through Paul Kellet's pink filter), part shared across channels
//!   as volume conduction spreads it;
//! - posterior alpha (10 Hz) and sensorimotor mu (11 Hz) and beta (21 Hz) rhythms, each a
//!   noise-driven resonance (AR(2), a few Hz wide) as real rhythms are, not a pure tone;
//!   imagining a movement desynchronises mu/beta over the contralateral hand area (C3 for the
//!   right hand, C4 for the left) or the vertex (Cz, feet);
//! - mains interference;
//! - SSVEP over occipital sites: the attended stimulus's luminance *as a display renders it*,
//!   delayed by the visual latency (~140 ms) and smoothed by the cortex's low-pass response,
//!   so it carries the harmonics and the frame quantisation a real display produces. Looking at
//!   a flicker *target* ([`LiveIntent::look_at_target`]) reads that luminance from the participant
//!   page's own frame log ([`super::frames::Luminance`]): what was really presented, frame by
//!   frame, dropped frames included; with no frames (nothing flickering, the page hidden) there
//!   is no drive. Looking at a frequency ([`Intent::look_at_hz`]) renders an idealised display
//!   instead (frame by frame at `refresh_hz`, sinusoidally sampled);
//! - broadband EMG bursts while the jaw is clenched, strongest at temporal and frontal sites.
//!
//! Samples are in volts, as the recordings in `shared/data/eeg` are.

use std::f64::consts::TAU;
use std::sync::{Arc, Mutex};

use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{RngCore, SeedableRng};

use super::frames::{Luminance, TargetRef};
use super::replay::{Chunk, Source, SourceError, StreamInfo};

/// Imagined movement.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Imagery {
    LeftHand,
    RightHand,
    Feet,
}

/// What the participant does from `start_s` on (until the next step).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Intent {
    /// Flicker frequency of the object looked at, on an idealised display, Hz; `None`: looking
    /// at nothing flickering.
    pub look_at_hz: Option<f64>,
    pub imagine: Option<Imagery>,
    pub clench: bool,
}

/// What the participant does in a live session ([`Simulator::with_live_intent`]): an
/// [`Intent`], and the flicker target looked at as the participant page presents it (read
/// through [`Simulator::with_luminance`]), which takes precedence over `intent.look_at_hz`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LiveIntent {
    pub intent: Intent,
    pub look_at_target: Option<TargetRef>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScriptStep {
    pub start_s: f64,
    pub intent: Intent,
}

/// Signal model settings; `SimConfig::default()` is a 25-channel 10-10 cap at 250 Hz holding
/// the embedded config's channel sets.
#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    pub sfreq_hz: f64,
    pub ch_names: Vec<String>,
    pub seed: u64,
    /// Amplitudes, µV.
    pub background_uv: f64,
    pub alpha_uv: f64,
    pub mu_uv: f64,
    pub ssvep_uv: f64,
    pub line_uv: f64,
    pub emg_uv: f64,
    pub line_hz: f64,
    /// Fraction of mu/beta power lost over the imagined limb's area.
    pub erd: f64,
    pub latency_s: f64,
    pub refresh_hz: f64,
    /// Length of each pushed chunk, s (40 ms, like an amplifier's LSL chunks: a clench is
    /// seen at most this late).
    pub chunk_s: f64,
}

impl Default for SimConfig {
    fn default() -> Self {
        // The embedded config's SSVEP and MI sets, plus frontal and temporal sites for EMG.
        let names = [
            "Fz", "F7", "F8", "FC3", "FCz", "FC4", "T7", "C3", "C1", "Cz", "C2", "C4", "T8", "CP3",
            "CPz", "CP4", "Pz", "PO7", "PO3", "POz", "PO4", "PO8", "O1", "Oz", "O2",
        ];
        Self {
            sfreq_hz: 250.0,
            ch_names: names.iter().map(|s| (*s).to_owned()).collect(),
            seed: 1,
            background_uv: 10.0,
            alpha_uv: 6.0,
            mu_uv: 6.0,
            ssvep_uv: 4.0,
            line_uv: 3.0,
            emg_uv: 50.0,
            line_hz: 50.0,
            erd: 0.6,
            latency_s: 0.14,
            refresh_hz: 60.0,
            chunk_s: 0.04,
        }
    }
}

/// How strongly each source reaches a channel, from its 10-10 site.
#[derive(Debug, Clone, Copy)]
struct Weights {
    alpha: f64,
    ssvep: f64,
    emg: f64,
    /// mu/beta generators: left hand area (C4), right hand area (C3), feet (Cz).
    motor: [f64; 3],
}

/// Standard normal deviate from `rng` (Box-Muller, two uniforms per value, so the sequence is
/// simple to reproduce); the replay participant's EMG is drawn the same way.
pub(super) fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    let u = |r: &mut ChaCha8Rng| ((r.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
    let (a, b) = (u(rng), u(rng));
    (-2.0 * a.ln()).sqrt() * (TAU * b).cos()
}

/// How strongly a clench's EMG reaches the 10-10 site `name` (1 at temporal and lateral
/// frontal sites).
pub(super) fn emg_weight(name: &str) -> f64 {
    weights(name).emg
}

fn weights(name: &str) -> Weights {
    let site = name.trim().trim_matches('.').to_ascii_uppercase();
    let occipital = site.starts_with('O') || site.starts_with("PO") || site == "IZ";
    let parietal = site.starts_with('P') && !site.starts_with("PO");
    let motor = |centre: &str, near: &[&str]| {
        if site == centre {
            1.0
        } else if near.contains(&site.as_str()) {
            0.5
        } else {
            0.05
        }
    };
    Weights {
        alpha: if occipital {
            1.0
        } else if parietal {
            0.6
        } else {
            0.2
        },
        ssvep: if occipital {
            1.0
        } else if parietal {
            0.3
        } else {
            0.0
        },
        emg: if site.starts_with('T')
            || site.starts_with("F7")
            || site.starts_with("F8")
            || site.starts_with("FP")
        {
            1.0
        } else {
            0.25
        },
        motor: [
            motor("C4", &["FC4", "CP4", "C2", "C6"]),
            motor("C3", &["FC3", "CP3", "C1", "C5"]),
            motor("CZ", &["FCZ", "CPZ", "C1", "C2"]),
        ],
    }
}

/// A narrowband rhythm: white noise through a two-pole resonance at `freq_hz`, `bandwidth_hz`
/// wide, scaled to unit variance.
#[derive(Debug, Clone)]
struct Resonator {
    a1: f64,
    a2: f64,
    gain: f64,
    y1: f64,
    y2: f64,
}

impl Resonator {
    fn new(freq_hz: f64, bandwidth_hz: f64, sfreq_hz: f64) -> Self {
        let r = (-std::f64::consts::PI * bandwidth_hz / sfreq_hz).exp();
        let cos_w = (TAU * freq_hz / sfreq_hz).cos();
        let (a1, a2) = (2.0 * r * cos_w, -r * r);
        // Stationary variance of y = a1 y' + a2 y'' + e for unit-variance e.
        let var = (1.0 - a2) / ((1.0 + a2) * ((1.0 - a2).powi(2) - a1 * a1));
        Self {
            a1,
            a2,
            gain: 1.0 / var.sqrt(),
            y1: 0.0,
            y2: 0.0,
        }
    }

    fn step(&mut self, e: f64) -> f64 {
        let y = self.a1 * self.y1 + self.a2 * self.y2 + e;
        self.y2 = self.y1;
        self.y1 = y;
        y * self.gain
    }
}

/// Per-channel state of the noise and rhythm generators.
#[derive(Debug, Clone, Default)]
struct ChannelState {
    pink: [f64; 7],
    emg_prev: f64,
}

/// The simulated participant.
#[derive(Debug)]
pub struct Simulator {
    config: SimConfig,
    info: StreamInfo,
    script: Vec<ScriptStep>,
    rng: ChaCha8Rng,
    weights: Vec<Weights>,
    channels: Vec<ChannelState>,
    shared_pink: [f64; 7],
    /// Posterior alpha, then mu and beta of each motor area (left hand, right hand, feet).
    alpha: Resonator,
    mu: [Resonator; 3],
    beta: [Resonator; 3],
    /// Cortical low-pass state of the SSVEP drive.
    ssvep_lp: f64,
    frame: u64,
    t0_us: i64,
    /// Frames to produce in all (`None`: endless).
    n_frames: Option<u64>,
    /// Where `look_at_target` reads the presented luminance from.
    luminance: Option<Arc<dyn Luminance>>,
    /// When set, the intent comes from here (changed at run time) instead of the script.
    live_intent: Option<Arc<Mutex<LiveIntent>>>,
    /// `live_intent`, read once per chunk.
    chunk_intent: Option<LiveIntent>,
}

impl Simulator {
    /// A participant following `script` (sorted by start) for `duration_s` (None: forever),
    /// stamping frame 0 at `t0_us` on a virtual clock.
    pub fn new(
        config: SimConfig,
        mut script: Vec<ScriptStep>,
        duration_s: Option<f64>,
        t0_us: i64,
    ) -> Self {
        script.sort_by(|a, b| a.start_s.total_cmp(&b.start_s));
        let info = StreamInfo {
            name: format!("noir-sim seed {}", config.seed),
            n_channels: config.ch_names.len(),
            sfreq_hz: config.sfreq_hz,
            ch_names: config.ch_names.clone(),
            ch_units: crate::recording::units::uniform("volts", config.ch_names.len()),
        };
        let weights = config.ch_names.iter().map(|n| weights(n)).collect();
        let fs = config.sfreq_hz;
        let mu = || Resonator::new(11.0, 2.0, fs);
        let beta = || Resonator::new(21.0, 4.0, fs);
        Self {
            alpha: Resonator::new(10.0, 2.0, fs),
            mu: [mu(), mu(), mu()],
            beta: [beta(), beta(), beta()],
            rng: ChaCha8Rng::seed_from_u64(config.seed),
            channels: vec![ChannelState::default(); config.ch_names.len()],
            n_frames: duration_s.map(|d| (d * config.sfreq_hz).round() as u64),
            config,
            info,
            script,
            weights,
            shared_pink: [0.0; 7],
            ssvep_lp: 0.0,
            frame: 0,
            t0_us,
            luminance: None,
            live_intent: None,
            chunk_intent: None,
        }
    }

    /// Read the luminance of `look_at_target` targets from `luminance` (the frame feed of the
    /// participant page) at each sample's server time `t0_us + frame / sfreq_hz`.
    pub fn with_luminance(mut self, luminance: Arc<dyn Luminance>) -> Self {
        self.luminance = Some(luminance);
        self
    }

    /// Follow `intent` (read at every chunk) instead of the script, so a session or a test can
    /// change what the participant does while the stream runs.
    pub fn with_live_intent(mut self, intent: Arc<Mutex<LiveIntent>>) -> Self {
        self.live_intent = Some(intent);
        self
    }

    /// Server-clock time of the last frame of the next chunk, `None` when the simulation is
    /// over: a paced caller waits until then (and for the frames its eye needs) before asking.
    pub fn next_chunk_last_us(&self) -> Option<i64> {
        let n = self.frames_in_next_chunk();
        (n > 0).then(|| self.stamp(self.frame + n - 1))
    }

    fn frames_in_next_chunk(&self) -> u64 {
        let per_chunk = ((self.config.chunk_s * self.config.sfreq_hz).round() as u64).max(1);
        let remaining = self
            .n_frames
            .map_or(per_chunk, |n| n.saturating_sub(self.frame));
        per_chunk.min(remaining)
    }

    fn stamp(&self, frame: u64) -> i64 {
        self.t0_us + (frame as f64 * 1e6 / self.config.sfreq_hz).round() as i64
    }

    /// The simulation settings.
    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    fn intent_at(&self, t_s: f64) -> Intent {
        if let Some(live) = self.chunk_intent {
            return live.intent;
        }
        self.script
            .iter()
            .take_while(|s| s.start_s <= t_s)
            .last()
            .map(|s| s.intent)
            .unwrap_or_default()
    }

    /// A standard normal deviate from the seeded stream.
    fn gauss(&mut self) -> f64 {
        gauss(&mut self.rng)
    }

    /// Luminance (0..1) of a stimulus flickering at `freq_hz`, as the display shows it at `t_s`:
    /// constant over each refresh frame, sinusoidally sampled per frame.
    fn rendered_luminance(&self, freq_hz: f64, t_s: f64) -> f64 {
        let k = (t_s * self.config.refresh_hz).floor();
        0.5 + 0.5 * (TAU * freq_hz * k / self.config.refresh_hz).sin()
    }

    fn sample_frame(&mut self, out: &mut Vec<f32>) {
        let fs = self.config.sfreq_hz;
        let t_s = self.frame as f64 / fs;
        let intent = self.intent_at(t_s);
        let seen = self.intent_at(t_s - self.config.latency_s);
        // SSVEP drive: what the eye saw one latency ago, through a ~25 Hz first-order low-pass.
        let target = self.chunk_intent.and_then(|live| live.look_at_target);
        let drive = match (target, &self.luminance) {
            (Some(target), Some(luminance)) => {
                let seen_us = self.stamp(self.frame) - (self.config.latency_s * 1e6).round() as i64;
                luminance
                    .intensity(target, seen_us)
                    .map(|v| f64::from(v) - 0.5)
            }
            (Some(_), None) => None,
            (None, _) => seen
                .look_at_hz
                .map(|f| self.rendered_luminance(f, t_s - self.config.latency_s) - 0.5),
        };
        // Attention follows what the eye has on screen (the frame log), or, on the idealised
        // display, the intent itself.
        let looking = match target {
            Some(_) => drive.is_some(),
            None => intent.look_at_hz.is_some(),
        };
        let drive = drive.unwrap_or(0.0);
        let alpha_lp = 1.0 - (-TAU * 25.0 / fs).exp();
        self.ssvep_lp += alpha_lp * (drive - self.ssvep_lp);
        let erd = |which: Imagery| {
            if intent.imagine == Some(which) {
                1.0 - self.config.erd
            } else {
                1.0
            }
        };
        let motor_gain = [
            erd(Imagery::LeftHand),
            erd(Imagery::RightHand),
            erd(Imagery::Feet),
        ];
        let white = self.gauss();
        let shared = pink(&mut self.shared_pink, white);
        let e = self.gauss();
        // Attending a flickering object blocks part of the posterior alpha, as visual attention does.
        let attention = if looking { 0.5 } else { 1.0 };
        let alpha = attention * self.config.alpha_uv * self.alpha.step(e);
        let mut mu = [0.0; 3];
        for g in 0..3 {
            let (e_mu, e_beta) = (self.gauss(), self.gauss());
            let rhythm = self.mu[g].step(e_mu) + 0.5 * self.beta[g].step(e_beta);
            mu[g] = self.config.mu_uv * motor_gain[g] * rhythm;
        }
        let c = &self.config;
        let (bg, ssvep_uv, line_uv, line_hz, emg_uv) =
            (c.background_uv, c.ssvep_uv, c.line_uv, c.line_hz, c.emg_uv);
        let ssvep = self.ssvep_lp * 2.0 * ssvep_uv;
        for ch in 0..self.channels.len() {
            let own = self.gauss();
            let emg_white = if intent.clench { self.gauss() } else { 0.0 };
            let w = self.weights[ch];
            let state = &mut self.channels[ch];
            let background = bg * (0.8 * pink(&mut state.pink, own) + 0.6 * shared);
            // High-passed white noise (first difference): broadband muscle activity.
            let emg = emg_uv * w.emg * (emg_white - state.emg_prev) / 2.0_f64.sqrt();
            state.emg_prev = emg_white;
            let motor: f64 = (0..3).map(|g| w.motor[g] * mu[g]).sum();
            let line = line_uv * (TAU * line_hz * t_s + ch as f64 * 0.1).sin();
            let uv = background + w.alpha * alpha + motor + w.ssvep * ssvep + line + emg;
            out.push((uv * 1e-6) as f32);
        }
        self.frame += 1;
    }
}

/// Paul Kellet's economy pink-noise filter (a standard -3 dB/octave approximation), scaled to
/// about unit variance.
fn pink(b: &mut [f64; 7], white: f64) -> f64 {
    b[0] = 0.99886 * b[0] + white * 0.0555179;
    b[1] = 0.99332 * b[1] + white * 0.0750759;
    b[2] = 0.96900 * b[2] + white * 0.1538520;
    b[3] = 0.86650 * b[3] + white * 0.3104856;
    b[4] = 0.55000 * b[4] + white * 0.5329522;
    b[5] = -0.7616 * b[5] - white * 0.0168980;
    let out = b[0] + b[1] + b[2] + b[3] + b[4] + b[5] + b[6] + white * 0.5362;
    b[6] = white * 0.115926;
    out * 0.3
}

impl Source for Simulator {
    fn info(&self) -> &StreamInfo {
        &self.info
    }

    fn next_chunk(&mut self) -> Result<Option<Chunk>, SourceError> {
        let n = self.frames_in_next_chunk();
        if n == 0 {
            return Ok(None);
        }
        self.chunk_intent = self.live_intent.as_ref().map(|shared| {
            *shared
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner)
        });
        let mut frames = Vec::with_capacity(n as usize * self.info.n_channels);
        let mut t_us = Vec::with_capacity(n as usize);
        for _ in 0..n {
            t_us.push(self.stamp(self.frame));
            self.sample_frame(&mut frames);
        }
        Ok(Some(Chunk {
            frames,
            t_us,
            ..Chunk::default()
        }))
    }
}
