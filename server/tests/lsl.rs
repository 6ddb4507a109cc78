//! The liblsl binding against real liblsl 1.18 (from `scripts/setup`'s pylsl wheel): a Rust
//! outlet to a Rust inlet, pylsl outlets to Rust inlets and a Rust marker outlet to a pylsl inlet,
//! and a stream whose source is killed. Skipped, saying so, when liblsl is not installed.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)] // test code

use std::time::{Duration, Instant};

use noir_server::acquisition::lsl::{ChannelFormat, FloatOutlet, Inlet, LslError, MarkerOutlet};

mod lsl_support;
use lsl_support::*;

#[test]
fn library_loads_and_reports_its_version() {
    let Some(lsl) = lsl() else { return };
    assert_eq!(lsl.library_version() / 100, 1);
    assert!(lsl.library_version() >= 114, "{}", lsl.library_version());
    let (a, b) = (lsl.local_clock(), lsl.local_clock());
    assert!(a > 0.0 && b >= a);
    eprintln!(
        "liblsl {} at {}: {}",
        lsl.library_version(),
        lsl.path().display(),
        lsl.library_info()
    );
}

#[test]
fn resolving_an_absent_stream_returns_nothing() {
    let Some(lsl) = lsl() else { return };
    let found = lsl.resolve("name", &unique("absent"), 0.3).unwrap();
    assert!(found.is_empty(), "{found:?}");
}

/// (a) 8 channels, 250 Hz, 2 s of ramps from a Rust outlet in this process.
#[test]
fn rust_outlet_to_rust_inlet_roundtrip() {
    let Some(lsl) = lsl() else { return };
    const N_CH: usize = 8;
    const SFREQ: f64 = 250.0;
    const N: usize = 500;
    const CHUNK: usize = 25;
    let name = unique("roundtrip");
    let labels: Vec<String> = (0..N_CH).map(|c| format!("E{}", c + 1)).collect();
    let label_refs: Vec<&str> = labels.iter().map(String::as_str).collect();
    let mut outlet = FloatOutlet::new(&lsl, &name, "EEG", &label_refs, SFREQ, &name).unwrap();
    let value = |i: usize, c: usize| i as f32 + 1000.0 * c as f32;

    let pusher_lsl = lsl.clone();
    let pusher = std::thread::spawn(move || {
        assert!(outlet.wait_for_consumers(OPEN_TIMEOUT_S + RESOLVE_TIMEOUT_S));
        let t0 = pusher_lsl.local_clock();
        let mut pushed_t = Vec::new();
        for k in 0..N / CHUNK {
            let chunk: Vec<f32> = (k * CHUNK..(k + 1) * CHUNK)
                .flat_map(|i| (0..N_CH).map(move |c| value(i, c)))
                .collect();
            let t_last = t0 + ((k + 1) * CHUNK - 1) as f64 / SFREQ;
            outlet.push_chunk(&chunk, t_last).unwrap();
            pushed_t.extend((k * CHUNK..(k + 1) * CHUNK).map(|i| t0 + i as f64 / SFREQ));
            std::thread::sleep(Duration::from_secs_f64(CHUNK as f64 / SFREQ));
        }
        // Keep the outlet until the reader is done.
        std::thread::sleep(Duration::from_secs(1));
        pushed_t
    });

    let info = resolve_one(&lsl, &name);
    assert_eq!(info.n_channels(), N_CH);
    assert_eq!(info.nominal_srate_hz(), SFREQ);
    assert_eq!(info.channel_format(), ChannelFormat::Float32);
    assert_eq!(info.source_id(), name);
    assert!(!info.uid().is_empty());
    let mut inlet = Inlet::open(&lsl, &info, 10.0, OPEN_TIMEOUT_S).unwrap();
    assert_eq!(inlet.info().channel_labels(), labels.as_slice());
    let offset = inlet.time_correction(5.0).unwrap();
    assert!(
        offset.abs() < 0.01,
        "time correction {offset} s on one machine"
    );
    // Before the pusher finishes: the correction needs the outlet alive.
    let offset = inlet.time_correction(5.0).unwrap();
    assert!(
        offset.abs() < 0.01,
        "time correction {offset} s on one machine"
    );
    let (x, t) = pull_n(&mut inlet, N, 10.0);
    let pushed_t = pusher.join().unwrap();

    assert_eq!(t.len(), N, "samples received");
    assert_eq!(x.len(), N * N_CH);
    for i in 0..N {
        for c in 0..N_CH {
            assert_eq!(x[i * N_CH + c], value(i, c), "sample {i} channel {c}");
        }
    }
    assert!(
        t.windows(2).all(|w| w[1] > w[0]),
        "timestamps not increasing"
    );
    // Same machine: clock sync is ~0 and dejittering regular stamps keeps them.
    let worst = t
        .iter()
        .zip(&pushed_t)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(worst < 0.02, "timestamps off by up to {worst} s");
}

/// A 4-channel float32 stream from pylsl with labels in its desc, pushed at about real time.
const PY_OUTLET: &str = r#"
import sys, time, pylsl
name, n, rate = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
info = pylsl.StreamInfo(name, 'EEG', 4, rate, 'float32', name + '-src')
chs = info.desc().append_child('channels')
for label in ['Fz', 'Cz', 'Pz', 'Oz']:
    ch = chs.append_child('channel')
    ch.append_child_value('label', label)
    ch.append_child_value('unit', 'microvolts')
out = pylsl.StreamOutlet(info)
print('ready', flush=True)
if not out.wait_for_consumers(30):
    sys.exit(3)
chunk = 10
i = 0
while n == 0 or i < n:
    m = chunk if n == 0 else min(chunk, n - i)
    out.push_chunk([[float(i + k) + c / 4.0 for c in range(4)] for k in range(m)])
    i += m
    time.sleep(m / rate)
print('pushed', i, flush=True)
sys.stdin.read()
"#;

/// (b) pylsl's outlet read by the Rust inlet: metadata and every value.
#[test]
fn pylsl_outlet_to_rust_inlet() {
    let Some((lsl, python)) = lsl_and_python() else {
        return;
    };
    const N: usize = 400;
    let name = unique("pyout");
    let mut py = Py::spawn(&python, PY_OUTLET, &[&name, &N.to_string(), "500"]);
    assert_eq!(py.line(), "ready");

    let info = resolve_one(&lsl, &name);
    assert_eq!(info.stream_type(), "EEG");
    assert_eq!(info.n_channels(), 4);
    assert_eq!(info.nominal_srate_hz(), 500.0);
    assert_eq!(info.channel_format(), ChannelFormat::Float32);
    assert_eq!(info.source_id(), format!("{name}-src"));
    let mut inlet = Inlet::open(&lsl, &info, 10.0, OPEN_TIMEOUT_S).unwrap();
    assert_eq!(inlet.info().channel_labels(), ["Fz", "Cz", "Pz", "Oz"]);

    let (x, t) = pull_n(&mut inlet, N, 10.0);
    assert_eq!(t.len(), N, "samples received");
    for i in 0..N {
        for c in 0..4 {
            assert_eq!(
                x[i * 4 + c],
                i as f32 + c as f32 / 4.0,
                "sample {i} channel {c}"
            );
        }
    }
    assert!(
        t.windows(2).all(|w| w[1] > w[0]),
        "timestamps not increasing"
    );
    assert_eq!(py.line(), format!("pushed {N}"));
}

/// Prints one JSON line once connected, then one with every marker received as [text, stamp].
const PY_MARKER_INLET: &str = r#"
import sys, time, json, pylsl
name, n = sys.argv[1], int(sys.argv[2])
found = pylsl.resolve_byprop('name', name, 1, 10.0)
if not found:
    print(json.dumps({'error': 'not found'}), flush=True)
    sys.exit(2)
info = found[0]
inlet = pylsl.StreamInlet(info)
inlet.open_stream(10.0)
print(json.dumps({'type': info.type(), 'format': info.channel_format(),
                  'channels': info.channel_count(), 'rate': info.nominal_srate()}), flush=True)
got = []
end = time.time() + 10.0
while len(got) < n and time.time() < end:
    sample, stamp = inlet.pull_sample(timeout=0.5)
    if sample is not None:
        got.append([sample[0], stamp])
print(json.dumps(got), flush=True)
"#;

/// (c) markers from Rust, received by pylsl with their text and timestamps.
#[test]
fn rust_marker_outlet_to_pylsl_inlet() {
    let Some((lsl, python)) = lsl_and_python() else {
        return;
    };
    let name = unique("markers");
    let mut outlet = MarkerOutlet::new(&lsl, &name, &name).unwrap();
    let markers = ["trial 1 start", "target=mug", "ünïcødé ✓", "", "end"];
    let mut py = Py::spawn(
        &python,
        PY_MARKER_INLET,
        &[&name, &markers.len().to_string()],
    );
    let meta: serde_json::Value = serde_json::from_str(&py.line()).unwrap();
    assert_eq!(
        meta,
        serde_json::json!({"type": "Markers", "format": 3, "channels": 1, "rate": 0.0})
    );
    assert!(outlet.wait_for_consumers(10.0));
    assert!(outlet.have_consumers());
    let t0 = lsl.local_clock();
    for (k, m) in markers.iter().enumerate() {
        outlet.push(m, t0 + k as f64 * 0.01).unwrap();
    }
    let got: Vec<(String, f64)> = serde_json::from_str(&py.line()).unwrap();
    assert_eq!(got.len(), markers.len(), "{got:?}");
    for (k, ((text, stamp), want)) in got.iter().zip(markers).enumerate() {
        assert_eq!(text, want);
        let t_want = t0 + k as f64 * 0.01;
        assert!(
            (stamp - t_want).abs() < 1e-6,
            "marker {k}: {stamp} vs {t_want}"
        );
    }
    assert!(matches!(
        outlet.push("a\0b", t0),
        Err(LslError::Argument { .. })
    ));
}

/// (d) the source process is killed: the inlet says Lost, it does not hang or panic.
#[test]
fn killed_source_reports_lost() {
    let Some((lsl, python)) = lsl_and_python() else {
        return;
    };
    let name = unique("lost");
    let mut py = Py::spawn(&python, PY_OUTLET, &[&name, "0", "200"]);
    assert_eq!(py.line(), "ready");
    let info = resolve_one(&lsl, &name);
    let mut inlet = Inlet::open(&lsl, &info, 10.0, OPEN_TIMEOUT_S).unwrap();
    let (_, t) = pull_n(&mut inlet, 20, 10.0);
    assert_eq!(t.len(), 20, "samples before the kill");

    py.child.kill().unwrap();
    py.child.wait().unwrap();
    let (mut x, mut t) = (Vec::new(), Vec::new());
    let end = Instant::now() + Duration::from_secs(10);
    let outcome = loop {
        match inlet.pull_chunk(&mut x, &mut t, 100, 0.2) {
            Err(e) => break Some(e),
            Ok(_) if Instant::now() > end => break None,
            Ok(_) => {}
        }
    };
    match outcome {
        Some(LslError::Lost { stream }) => assert_eq!(stream, name),
        other => panic!("expected Lost after the kill, got {other:?}"),
    }
    // And it stays lost.
    assert!(matches!(
        inlet.pull_chunk(&mut x, &mut t, 100, 0.0),
        Err(LslError::Lost { .. })
    ));
}

#[test]
fn a_stream_beyond_the_bounds_is_refused_before_its_inlet_opens() {
    use noir_server::acquisition::lsl_source::{LslSource, MAX_CHANNELS, MAX_SFREQ_HZ};
    let Some(lsl) = lsl() else { return };
    // Too many channels.
    let wide = unique("wide");
    let labels: Vec<String> = (0..MAX_CHANNELS + 1).map(|c| format!("E{c}")).collect();
    let label_refs: Vec<&str> = labels.iter().map(String::as_str).collect();
    let _wide = FloatOutlet::new(&lsl, &wide, "EEG", &label_refs, 250.0, &wide).unwrap();
    let err = LslSource::open(lsl.clone(), &format!("name={wide}"), RESOLVE_TIMEOUT_S)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains(&format!("advertises {} channels", MAX_CHANNELS + 1)),
        "{err}"
    );
    // Too fast.
    let fast = unique("fast");
    let _fast =
        FloatOutlet::new(&lsl, &fast, "EEG", &["C3", "C4"], 2.0 * MAX_SFREQ_HZ, &fast).unwrap();
    let err = LslSource::open(lsl, &format!("name={fast}"), RESOLVE_TIMEOUT_S)
        .unwrap_err()
        .to_string();
    assert!(err.contains("Hz (at most"), "{err}");
}
