//! The simulated participant's eye on the participant page's frame log: the SSVEP comes from
//! the frames presented (a square wave's harmonics, a dropped frame, a hidden page), and with no
//! frames there is none. On a virtual clock, so deterministic and fast.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::{Arc, Mutex};

use noir_decode::{CcaConfig, CcaPlan, channels};
use noir_protocol::stimulus::{FlickerMode, FlickerTarget, FrameRecord};
use noir_server::acquisition::frames::{FrameFeed, Luminance, TargetRef};
use noir_server::acquisition::replay::Source;
use noir_server::acquisition::sim::{LiveIntent, SimConfig, Simulator};
use noir_stimulus::modulation;

const PERIOD_S: f64 = 1.0 / 60.0;

/// A page's square flicker of these targets at 60 Hz over `[0, seconds)`, frames from t = 0.
fn page_frames(freqs_hz: &[f64], seconds: f64, skip: impl Fn(u64) -> bool) -> Vec<FrameRecord> {
    (0..(seconds * 60.0) as u64)
        .filter(|&k| !skip(k))
        .map(|k| {
            let t_s = k as f64 * PERIOD_S;
            FrameRecord {
                index: k,
                t_present_server_us: (t_s * 1e6).round() as i64,
                n_missed_before: 0,
                intensities: freqs_hz
                    .iter()
                    .map(|&f| {
                        modulation::intensity(FlickerMode::Square, f, 0.0, t_s, PERIOD_S) as f32
                    })
                    .collect(),
            }
        })
        .collect()
}

/// `seconds` of the simulator looking at `target` through `feed`, channel-major.
fn record(feed: Arc<FrameFeed>, target: Option<TargetRef>, seconds: f64) -> (Vec<f64>, usize) {
    record_with(SimConfig::default(), feed, target, seconds)
}

fn record_with(
    config: SimConfig,
    feed: Arc<FrameFeed>,
    target: Option<TargetRef>,
    seconds: f64,
) -> (Vec<f64>, usize) {
    let intent = Arc::new(Mutex::new(LiveIntent {
        look_at_target: target,
        ..LiveIntent::default()
    }));
    let luminance: Arc<dyn Luminance> = feed;
    let mut sim = Simulator::new(config, Vec::new(), Some(seconds), 0)
        .with_luminance(luminance)
        .with_live_intent(intent);
    let n_ch = sim.info().n_channels;
    let mut frames = Vec::new();
    while let Some(chunk) = sim.next_chunk().unwrap() {
        frames.extend(chunk.frames);
    }
    let n = frames.len() / n_ch;
    let mut out = vec![0.0; frames.len()];
    for t in 0..n {
        for c in 0..n_ch {
            out[c * n + t] = f64::from(frames[t * n_ch + c]);
        }
    }
    (out, n)
}

/// CCA correlations with `freqs_hz` over occipital channels, samples `[from_s, from_s + 2 s)`.
fn rho(x: &[f64], n: usize, freqs_hz: &[f64], from_s: f64) -> Vec<f64> {
    rho_over(x, n, freqs_hz, from_s, 2.0)
}

fn rho_over(x: &[f64], n: usize, freqs_hz: &[f64], from_s: f64, window_s: f64) -> Vec<f64> {
    let config = SimConfig::default();
    let occipital = channels::pick_any(&config.ch_names, channels::OCCIPITAL).unwrap();
    let fs = config.sfreq_hz;
    let (from, len) = ((from_s * fs) as usize, (window_s * fs) as usize);
    let w: Vec<f64> = occipital
        .iter()
        .flat_map(|&c| x[c * n + from..c * n + from + len].to_vec())
        .collect();
    CcaPlan::new(
        CcaConfig {
            freqs_hz: freqs_hz.to_vec(),
            n_harmonics: 2,
            sfreq_hz: fs,
            line_hz: Some(50.0),
            notch_q: 30.0,
        },
        len,
    )
    .unwrap()
    .correlations(&w, occipital.len())
    .unwrap()
}

#[test]
fn no_frames_no_ssvep_drive() {
    // Looking at a target of a page that presented nothing is exactly looking at nothing.
    let (looking, _) = record(Arc::new(FrameFeed::new()), Some(TargetRef::Index(0)), 2.0);
    let (nothing, _) = record(Arc::new(FrameFeed::new()), None, 2.0);
    assert_eq!(looking, nothing);
    // And so are frames with nothing flickering on them (a blank or fixation screen).
    let feed = Arc::new(FrameFeed::new());
    feed.push(1, 1, &page_frames(&[], 2.0, |_| false), 0);
    let (blank, _) = record(feed, Some(TargetRef::Index(0)), 2.0);
    assert_eq!(blank, nothing);
}

#[test]
fn the_attended_target_of_the_presented_frames_drives_the_ssvep() {
    let freqs = [7.5, 10.0];
    for (target, want) in [(0usize, 0usize), (1, 1)] {
        let feed = Arc::new(FrameFeed::new());
        feed.push(1, 5, &page_frames(&freqs, 3.0, |_| false), 0);
        let (x, n) = record(feed, Some(TargetRef::Index(target)), 3.0);
        let r = rho(&x, n, &freqs, 0.5);
        assert!(r[want] > r[1 - want] + 0.2, "target {target}: {r:?}");
    }
}

#[test]
fn a_square_flicker_carries_its_harmonic_and_a_hidden_page_ends_the_response() {
    // 7.5 Hz square at 60 Hz (4 frames on, 4 off) has a 3rd harmonic at 22.5 Hz (a third of
    // the fundamental, then the cortical low-pass); a sinusoid would have none. Strong enough
    // to see with a 20 µV response: only the 22.5 Hz reference still finds it.
    let strong = SimConfig {
        ssvep_uv: 20.0,
        ..SimConfig::default()
    };
    let feed = Arc::new(FrameFeed::new());
    feed.push(1, 5, &page_frames(&[7.5], 6.0, |_| false), 0);
    let (h, n) = record_with(strong.clone(), feed, Some(TargetRef::Index(0)), 6.0);
    let harmonic = rho_over(&h, n, &[22.5, 17.0], 1.0, 5.0);
    let sine = Arc::new(FrameFeed::new());
    let sine_frames: Vec<FrameRecord> = page_frames(&[7.5], 6.0, |_| false)
        .into_iter()
        .map(|mut f| {
            let t_s = f.index as f64 * PERIOD_S;
            f.intensities =
                vec![modulation::intensity(FlickerMode::Sine, 7.5, 0.0, t_s, PERIOD_S) as f32];
            f
        })
        .collect();
    sine.push(1, 5, &sine_frames, 0);
    let (s, n) = record_with(strong.clone(), sine, Some(TargetRef::Index(0)), 6.0);
    let no_harmonic = rho_over(&s, n, &[22.5, 17.0], 1.0, 5.0);
    eprintln!("square {harmonic:?}, sine {no_harmonic:?}");
    assert!(
        harmonic[0] > no_harmonic[0] + 0.15,
        "square {harmonic:?}, sine {no_harmonic:?}"
    );
    // The page hidden after 2.5 s (no frames): the response is gone a latency later.
    let hidden = Arc::new(FrameFeed::new());
    hidden.push(1, 5, &page_frames(&[7.5], 5.0, |k| k >= 150), 0);
    let (y, n) = record_with(strong, hidden, Some(TargetRef::Index(0)), 5.0);
    let shown = rho(&y, n, &[7.5, 11.0], 0.5);
    let gone = rho(&y, n, &[7.5, 11.0], 3.0);
    eprintln!("shown {shown:?}, hidden {gone:?}");
    assert!(
        shown[0] > 0.6 && gone[0] < 0.35,
        "shown {shown:?}, hidden {gone:?}"
    );
    let feed = Arc::new(FrameFeed::new());
    feed.push(1, 5, &page_frames(&[7.5], 4.0, |_| false), 0);
    let (x, _) = record(feed, Some(TargetRef::Index(0)), 4.0);
    // Looking at the object (scene object 3) the only target is drawn on gives the same EEG.
    let by_object = Arc::new(FrameFeed::new());
    by_object.flicker_screen(
        5,
        &[FlickerTarget {
            object_index: 3,
            freq_hz: 7.5,
            phase_rad: 0.0,
        }],
    );
    by_object.push(1, 5, &page_frames(&[7.5], 4.0, |_| false), 0);
    let (z, _) = record(by_object, Some(TargetRef::Object(3)), 4.0);
    assert_eq!(z, x);
}
