//! `noir export bids`: a session (XDF with EEG and markers) as BIDS-EEG, read back by our EDF
//! reader (every sample within one quantisation step, the annotations equal) and by mne-bids
//! (rate, channels, length, events, line frequency); the file names pass bids-validator.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)]

use std::path::{Path, PathBuf};
use std::process::Command;

use noir_server::recording::edf;
use noir_server::recording::xdf::{ChannelFormat, StreamSpec, XdfWriter, read_xdf};

const SFREQ_HZ: f64 = 250.0;
const N: usize = 775; // 3.1 s: the last EDF record is padded.
const T0_S: f64 = 100.0;
const LABELS: [&str; 4] = ["O1", "Oz", "O2", "Flat"];
/// Markers, seconds from the first EEG sample; the one at -1 s lies before the EEG.
const MARKERS: [(f64, &str); 4] = [
    (0.5, "trial 1: left"),
    (1.236, "right"),
    (-1.0, "before"),
    (2.9, "end"),
];

fn dir(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("bids")
        .join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn noir(args: &[&str]) -> (bool, String, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_noir"))
        .args(args)
        .output()
        .unwrap();
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// Sample `k` of channel `c`, volts.
fn volts(c: usize, k: usize) -> f32 {
    let t = k as f64 / SFREQ_HZ;
    let v = match c {
        3 => 7e-6, // flat
        _ => 20e-6 * (2.0 * std::f64::consts::PI * (8.0 + c as f64) * t).sin() + 1e-6 * c as f64,
    };
    v as f32
}

/// An XDF session: a 4-channel EEG stream in volts and a Markers stream.
fn session(path: &Path, with_eeg: bool) {
    let mut w = XdfWriter::create(path).unwrap();
    if with_eeg {
        let eeg = w
            .add_stream(&StreamSpec {
                name: "test-amp".into(),
                stream_type: "EEG".into(),
                channel_format: ChannelFormat::Float32,
                channel_count: LABELS.len(),
                nominal_srate_hz: SFREQ_HZ,
                channel_labels: LABELS.iter().map(|s| s.to_string()).collect(),
                channel_units: vec!["volts".into(); LABELS.len()],
                source_id: "test".into(),
                created_at_s: 0.0,
            })
            .unwrap();
        let samples: Vec<f32> = (0..N)
            .flat_map(|k| (0..LABELS.len()).map(move |c| volts(c, k)))
            .collect();
        let ts: Vec<f64> = (0..N).map(|k| T0_S + k as f64 / SFREQ_HZ).collect();
        w.push_f32(eeg, &samples, &ts).unwrap();
    }
    let m = w
        .add_stream(&StreamSpec::strings("noir-markers", "Markers", 0.0))
        .unwrap();
    for (t, text) in MARKERS {
        w.push_strings(m, &[text], &[T0_S + t]).unwrap();
    }
    w.finish().unwrap();
}

#[test]
fn a_session_exports_to_bids_that_our_reader_and_mne_bids_read_back() {
    let d = dir("roundtrip");
    let xdf = d.join("session.xdf");
    session(&xdf, true);
    let out = d.join("ds");
    let args = [
        "export",
        "bids",
        xdf.to_str().unwrap(),
        out.to_str().unwrap(),
        "--subject",
        "07",
        "--session",
        "02",
        "--task",
        "ssvep",
        "--run",
        "1",
        "--line-hz",
        "60",
    ];
    let (ok, stdout, stderr) = noir(&args);
    assert!(ok, "{stderr}");
    assert!(
        stdout.contains("4 channels, 1000 samples at 250 Hz (225 padded), 3 events (1 outside"),
        "{stdout}"
    );
    let eeg_dir = out.join("sub-07/ses-02/eeg");
    let stem = "sub-07_ses-02_task-ssvep_run-1";
    for f in [
        "dataset_description.json",
        "participants.tsv",
        "participants.json",
        "README",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let desc: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("dataset_description.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(desc["BIDSVersion"], "1.9.0");
    assert_eq!(desc["DatasetType"], "raw");
    assert_eq!(desc["GeneratedBy"][0]["Name"], "NOIR");
    let sidecar: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(eeg_dir.join(format!("{stem}_eeg.json"))).unwrap(),
    )
    .unwrap();
    assert_eq!(sidecar["SamplingFrequency"], 250.0);
    assert_eq!(sidecar["PowerLineFrequency"], 60.0);
    assert_eq!(sidecar["EEGChannelCount"], 4);
    assert_eq!(sidecar["RecordingDuration"], 4.0);
    assert_eq!(sidecar["TaskName"], "ssvep");

    // (1) Our EDF reader: every sample within one quantisation step, the annotations equal.
    let edf_path = eeg_dir.join(format!("{stem}_eeg.edf"));
    let rec = edf::read(&edf_path).unwrap();
    assert_eq!(rec.reserved, "EDF+C");
    assert_eq!((rec.n_records, rec.record_duration_s), (4, 1.0));
    assert!(rec.patient.starts_with("sub-07 X X X"), "{}", rec.patient);
    assert!(rec.recording.starts_with("Startdate "), "{}", rec.recording);
    let labels: Vec<&str> = rec.signals.iter().map(|s| s.label.as_str()).collect();
    assert_eq!(labels, ["O1", "Oz", "O2", "Flat", "EDF Annotations"]);
    for (c, s) in rec.signals[..4].iter().enumerate() {
        assert_eq!(s.physical_dimension, "uV");
        assert_eq!(s.samples.len(), 1000);
        let step = (s.physical_max - s.physical_min) / 65535.0;
        for k in 0..1000 {
            let want = f64::from(volts(c, k.min(N - 1))) * 1e6;
            assert!(
                (s.samples[k] - want).abs() <= step,
                "channel {c} sample {k}: {} vs {want} (step {step})",
                s.samples[k]
            );
        }
    }
    let want: Vec<(f64, &str)> = MARKERS.iter().copied().filter(|m| m.0 >= 0.0).collect();
    assert_eq!(rec.annotations.len(), want.len(), "{:?}", rec.annotations);
    for (a, (t, text)) in rec.annotations.iter().zip(&want) {
        assert!((a.onset_s - t).abs() < 1e-6, "{a:?}");
        assert_eq!(a.text, *text);
        assert_eq!(a.duration_s, Some(0.0));
    }
    let events = std::fs::read_to_string(eeg_dir.join(format!("{stem}_events.tsv"))).unwrap();
    assert_eq!(
        events,
        "onset\tduration\ttrial_type\tsample\n0.500000\t0\ttrial 1: left\t125\n1.236000\t0\tright\t309\n2.900000\t0\tend\t725\n"
    );
    let channels = std::fs::read_to_string(eeg_dir.join(format!("{stem}_channels.tsv"))).unwrap();
    assert!(channels.starts_with("name\ttype\tunits\tstatus\nO1\tEEG\tµV\tgood\n"));

    // Refuses to overwrite, unless told.
    let (ok, _, stderr) = noir(&args);
    assert!(
        !ok && stderr.contains("sub-07") && stderr.contains("--overwrite"),
        "{stderr}"
    );
    let mut again = args.to_vec();
    again.push("--overwrite");
    let (ok, _, stderr) = noir(&again);
    assert!(ok, "{stderr}");

    // (2) mne-bids.
    let python = Path::new(env!("CARGO_MANIFEST_DIR")).join("../build/venv/bin/python");
    if !python.is_file() {
        noir_testkit::skip(
            "bids",
            &format!("{} not found (run scripts/setup)", python.display()),
        );
        return;
    }
    let script = r#"
import json, sys
try:
    import mne, mne_bids
except ImportError as e:
    print(json.dumps({"skipped": str(e)})); sys.exit(0)
mne.set_log_level("ERROR")
p = mne_bids.BIDSPath(root=sys.argv[1], subject="07", session="02", task="ssvep", run="1",
                      datatype="eeg", suffix="eeg", extension=".edf")
raw = mne_bids.read_raw_bids(p)
a = raw.annotations
out = {"sfreq": raw.info["sfreq"], "ch_names": raw.ch_names, "n_times": int(raw.n_times),
       "line_freq": float(raw.info["line_freq"]), "onsets": [float(x) for x in a.onset],
       "descriptions": list(a.description), "ch_types": raw.get_channel_types(),
       "first": [float(x) for x in raw.get_data()[:, 0]]}
try:
    from bids_validator import BIDSValidator
    import os
    v = BIDSValidator()
    bad = []
    for d, _, files in os.walk(sys.argv[1]):
        for f in files:
            rel = "/" + os.path.relpath(os.path.join(d, f), sys.argv[1])
            if not v.is_bids(rel):
                bad.append(rel)
    out["invalid_names"] = bad
except ImportError:
    out["invalid_names"] = None
print(json.dumps(out))
"#;
    let o = Command::new(&python)
        .args(["-c", script, out.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let got: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    if let Some(why) = got.get("skipped") {
        noir_testkit::skip("bids", &format!("mne-bids not importable: {why}"));
        return;
    }
    assert_eq!(got["sfreq"], 250.0);
    assert_eq!(got["ch_names"], serde_json::json!(LABELS));
    assert_eq!(
        got["ch_types"],
        serde_json::json!(["eeg", "eeg", "eeg", "eeg"])
    );
    assert_eq!(got["n_times"], 1000);
    assert_eq!(got["line_freq"], 60.0);
    assert_eq!(
        got["descriptions"],
        serde_json::json!(want.iter().map(|m| m.1).collect::<Vec<_>>())
    );
    let onsets: Vec<f64> = serde_json::from_value(got["onsets"].clone()).unwrap();
    for (o, (t, _)) in onsets.iter().zip(&want) {
        assert!((o - t).abs() < 1e-6, "{onsets:?}");
    }
    // MNE scales µV to volts: the first samples match the XDF's within a quantisation step.
    let first: Vec<f64> = serde_json::from_value(got["first"].clone()).unwrap();
    for (c, v) in first.iter().enumerate() {
        assert!(
            (v - f64::from(volts(c, 0))).abs() < 1e-8,
            "channel {c}: {v}"
        );
    }
    match &got["invalid_names"] {
        serde_json::Value::Null => noir_testkit::skip("bids", "bids-validator not installed"),
        bad => assert_eq!(bad, &serde_json::json!([]), "names bids-validator rejects"),
    }
}

#[test]
fn a_simulator_recording_exports() {
    let d = dir("sim");
    let xdf = d.join("sim.xdf");
    let (ok, _, stderr) = noir(&[
        "record",
        "--source",
        "sim",
        "--seconds",
        "3",
        "--fast",
        "--out",
        xdf.to_str().unwrap(),
    ]);
    assert!(ok, "{stderr}");
    let out = d.join("ds");
    let (ok, stdout, stderr) = noir(&[
        "export",
        "bids",
        xdf.to_str().unwrap(),
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{stderr}");
    assert!(
        stdout.contains("750 samples at 250 Hz (0 padded)"),
        "{stdout}"
    );
    let rec = edf::read(&out.join("sub-01/eeg/sub-01_task-noir_eeg.edf")).unwrap();
    let recorded = read_xdf(&xdf).unwrap();
    let eeg = recorded
        .streams
        .iter()
        .find(|s| s.stream_type == "EEG")
        .unwrap();
    let labels: Vec<&str> = rec.signals.iter().map(|s| s.label.as_str()).collect();
    assert_eq!(labels.len(), eeg.channel_count + 1);
    assert_eq!(labels[..eeg.channel_count], eeg.channel_labels);
}

#[test]
fn bad_input_is_named() {
    let d = dir("bad");
    let out = d.join("ds");
    let missing = d.join("nope.xdf");
    let (ok, _, stderr) = noir(&[
        "export",
        "bids",
        missing.to_str().unwrap(),
        out.to_str().unwrap(),
    ]);
    assert!(!ok && stderr.contains("nope.xdf"), "{stderr}");

    let markers_only = d.join("markers.xdf");
    session(&markers_only, false);
    let (ok, _, stderr) = noir(&[
        "export",
        "bids",
        markers_only.to_str().unwrap(),
        out.to_str().unwrap(),
    ]);
    assert!(
        !ok && stderr.contains("markers.xdf") && stderr.contains("no EEG stream"),
        "{stderr}"
    );

    let good = d.join("good.xdf");
    session(&good, true);
    let (ok, _, stderr) = noir(&[
        "export",
        "bids",
        good.to_str().unwrap(),
        out.to_str().unwrap(),
        "--subject",
        "a-b",
    ]);
    assert!(!ok && stderr.contains("--subject \"a-b\""), "{stderr}");
}

/// A session whose channels state their own units (µV, mV) and one that states none.
fn mixed_units_session(path: &Path, units: [&str; 3]) {
    let mut w = XdfWriter::create(path).unwrap();
    let eeg = w
        .add_stream(&StreamSpec {
            name: "mixed-amp".into(),
            stream_type: "EEG".into(),
            channel_format: ChannelFormat::Float32,
            channel_count: 3,
            nominal_srate_hz: SFREQ_HZ,
            channel_labels: vec!["Cz".into(), "Pz".into(), "Oz".into()],
            channel_units: units.iter().map(|u| u.to_string()).collect(),
            source_id: "test".into(),
            created_at_s: 0.0,
        })
        .unwrap();
    // Every channel holds the same numbers, 0.25 .. 62.5 (exact in f32), in its own unit.
    let samples: Vec<f32> = (0..250).flat_map(|k| [0.25 * (k + 1) as f32; 3]).collect();
    let ts: Vec<f64> = (0..250).map(|k| k as f64 / SFREQ_HZ).collect();
    w.push_f32(eeg, &samples, &ts).unwrap();
    w.finish().unwrap();
}

#[test]
fn units_are_taken_per_channel_and_an_unstated_one_is_never_guessed() {
    let d = dir("units");
    let xdf = d.join("mixed.xdf");
    mixed_units_session(&xdf, ["microvolts", "mV", ""]);
    let out = d.join("ds");
    let export = |extra: &[&str]| {
        let mut args = vec![
            "export",
            "bids",
            xdf.to_str().unwrap(),
            out.to_str().unwrap(),
            "--overwrite",
        ];
        args.extend_from_slice(extra);
        noir(&args)
    };
    let (ok, _, stderr) = export(&[]);
    assert!(
        !ok && stderr.contains("mixed.xdf")
            && stderr.contains("channel 2 (\"Oz\") states no unit")
            && stderr.contains("--assume-unit"),
        "{stderr}"
    );
    assert!(!out.join("sub-01").exists(), "nothing written when refused");
    let (ok, _, stderr) = export(&["--assume-unit", "counts"]);
    assert!(
        !ok && stderr.contains("--assume-unit \"counts\""),
        "{stderr}"
    );

    let (ok, stdout, stderr) = export(&["--assume-unit", "uV"]);
    assert!(ok, "{stderr}");
    assert!(
        stdout.contains("assumed unit (--assume-unit) for channels that state none: Oz"),
        "{stdout}"
    );
    let rec = edf::read(&out.join("sub-01/eeg/sub-01_task-noir_eeg.edf")).unwrap();
    // µV as stated, mV x 1000, the assumed µV as they are.
    for (c, to_uv) in [(0, 1.0), (1, 1e3), (2, 1.0)] {
        let s = &rec.signals[c];
        assert_eq!(s.physical_dimension, "uV");
        let step = (s.physical_max - s.physical_min) / 65535.0;
        for k in 0..250 {
            let want = 0.25 * (k + 1) as f64 * to_uv;
            assert!(
                (s.samples[k] - want).abs() <= step,
                "{} sample {k}: {} vs {want}",
                s.label,
                s.samples[k]
            );
        }
    }

    // A unit that is not a voltage is refused by name, even with --assume-unit.
    let counts = d.join("counts.xdf");
    mixed_units_session(&counts, ["uV", "counts", "uV"]);
    let (ok, _, stderr) = noir(&[
        "export",
        "bids",
        counts.to_str().unwrap(),
        d.join("ds2").to_str().unwrap(),
        "--assume-unit",
        "uV",
    ]);
    assert!(
        !ok && stderr.contains("counts.xdf")
            && stderr.contains("channel 1 (\"Pz\") has unit \"counts\", not a voltage"),
        "{stderr}"
    );
}
