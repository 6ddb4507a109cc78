//! `noir record`: a source (the simulator, a replayed real EDF+ file) recorded to XDF, read back
//! with our reader (and pyxdf in tests/xdf.rs): every sample and marker, the summary right.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)]

use std::path::{Path, PathBuf};
use std::process::Command;

use noir_server::recording::xdf::{XdfValues, read_xdf};

fn out(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("record");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    let _ = std::fs::remove_file(&path);
    path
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

#[test]
fn the_simulator_records_to_xdf() {
    let path = out("sim.xdf");
    let (ok, stdout, stderr) = noir(&[
        "record",
        "--source",
        "sim",
        "--seconds",
        "2",
        "--out",
        path.to_str().unwrap(),
    ]);
    assert!(ok, "{stderr}");
    assert!(
        stdout.contains("500 samples of 25 channels") && stdout.contains("0 gaps"),
        "{stdout}"
    );
    let xdf = read_xdf(&path).unwrap();
    let eeg = xdf.streams.iter().find(|s| s.stream_type == "EEG").unwrap();
    assert_eq!((eeg.channel_count, eeg.timestamps_s.len()), (25, 500));
    assert_eq!(eeg.channel_labels[22], "O1");
    // The simulator's samples are volts, and its stream says so.
    assert_eq!(eeg.channel_units, vec!["volts"; 25]);
    // The simulator holds the embedded config's channel sets; a rate the config excludes is refused.
    let checked = out("sim_checked.xdf");
    let (ok, _, stderr) = noir(&[
        "record",
        "--source",
        "sim",
        "--seconds",
        "1",
        "--check",
        "--out",
        checked.to_str().unwrap(),
    ]);
    assert!(ok, "{stderr}");
    let o = Command::new(env!("CARGO_BIN_EXE_noir"))
        .args([
            "record",
            "--source",
            "sim",
            "--seconds",
            "1",
            "--check",
            "--out",
            out("sim_bad.xdf").to_str().unwrap(),
        ])
        .env("NOIR_EEG__SFREQ_HZ", "500")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && stderr.contains("eeg.sfreq_hz is 500 Hz"),
        "{stderr}"
    );
    // Refuses to overwrite.
    let (ok, _, stderr) = noir(&[
        "record",
        "--source",
        "sim",
        "--seconds",
        "1",
        "--out",
        path.to_str().unwrap(),
    ]);
    assert!(!ok && stderr.contains(path.to_str().unwrap()), "{stderr}");
}

#[test]
fn a_real_edf_file_replays_into_xdf_with_its_annotations() {
    let edf = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data/eeg/mi_physionet_eegbci/S001/S001R04.edf");
    if !edf.is_file() {
        noir_testkit::skip("record", &format!("{} not found", edf.display()));
        return;
    }
    let path = out("physionet.xdf");
    let source = format!("file:{}", edf.display());
    let (ok, stdout, stderr) = noir(&[
        "record",
        "--source",
        &source,
        "--seconds",
        "30",
        "--fast",
        "--out",
        path.to_str().unwrap(),
    ]);
    assert!(ok, "{stderr}");
    assert!(stdout.contains("4800 samples of 64 channels"), "{stdout}");
    let xdf = read_xdf(&path).unwrap();
    let eeg = xdf.streams.iter().find(|s| s.stream_type == "EEG").unwrap();
    let markers = xdf
        .streams
        .iter()
        .find(|s| s.stream_type == "Markers")
        .unwrap();
    assert_eq!(eeg.timestamps_s.len(), 4800);
    let rec = noir_server::recording::edf::read(&edf).unwrap();
    // The EDF's physical dimension (uV for PhysioNet) is each channel's unit in the XDF.
    assert!(
        rec.signals[..64]
            .iter()
            .all(|s| s.physical_dimension == "uV")
    );
    assert_eq!(eeg.channel_units, vec!["microvolts"; 64]);
    if let XdfValues::F32(v) = &eeg.values {
        assert_eq!(v[100 * 64 + 5], rec.signals[5].samples[100] as f32);
    } else {
        panic!("EEG stream is not float32");
    }
    // Annotations in the first 30 s (onsets 0, 4.2, ..., 29.1).
    let want = rec.annotations.iter().filter(|a| a.onset_s < 30.0).count();
    assert_eq!(markers.timestamps_s.len(), want);

    let (ok, _, stderr) = noir(&[
        "record",
        "--source",
        "file:/nope.bdf",
        "--seconds",
        "1",
        "--out",
        out("x.xdf").to_str().unwrap(),
    ]);
    assert!(!ok && stderr.contains(".bdf"), "{stderr}");
}
