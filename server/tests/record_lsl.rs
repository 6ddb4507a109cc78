//! `noir record --source lsl:name=...` against a pylsl outlet in another process: the stream is
//! resolved by name, recorded to XDF with its labels, rate and every value pushed.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use noir_server::recording::xdf::{XdfValues, read_xdf};

fn lsl_python() -> Option<PathBuf> {
    let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("../build/lsl.env");
    let text = std::fs::read_to_string(&file).ok();
    let py = text
        .as_deref()
        .and_then(|t| t.lines().find_map(|l| l.strip_prefix("NOIR_LSL_PYTHON=")))
        .map(|p| PathBuf::from(p.trim()))
        .filter(|p| p.is_file());
    if py.is_none() {
        noir_testkit::skip(
            "record_lsl",
            &format!("no pylsl python in {} (run scripts/setup)", file.display()),
        );
    }
    py
}

const OUTLET: &str = r#"
import sys, time
from pylsl import StreamInfo, StreamOutlet, local_clock
name = sys.argv[1]
info = StreamInfo(name, "EEG", 3, 200.0, "float32", name + "-src")
chans = info.desc().append_child("channels")
for label in ["C3", "Cz", "C4"]:
    chans.append_child("channel").append_child_value("label", label)
out = StreamOutlet(info, chunk_size=10)
print("ready", flush=True)
sent = 0
start = local_clock()
while sent < 1200:
    due = int((local_clock() - start) * 200.0) + 1
    while sent < min(due, 1200):
        # Stamped on the device's sample clock, as an amplifier's driver does: push-time
        # stamps would move with this script's scheduling and read as gaps on a busy machine.
        out.push_sample([sent, sent + 0.5, -sent], start + sent / 200.0)
        sent += 1
    time.sleep(0.005)
time.sleep(3)
"#;

#[test]
fn an_lsl_stream_records_to_xdf() {
    let Some(py) = lsl_python() else { return };
    let name = format!("noir-record-{}", std::process::id());
    let mut child = Command::new(&py)
        .args(["-c", OUTLET, &name])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    assert_eq!(line.trim(), "ready");
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("record_lsl");
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join(format!("{name}.xdf"));
    let o = Command::new(env!("CARGO_BIN_EXE_noir"))
        .args([
            "record",
            "--source",
            &format!("lsl:name={name}"),
            "--seconds",
            "2",
            "--out",
            out.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let _ = child.kill();
    let _ = child.wait();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        stdout.contains("400 samples of 3 channels") && stdout.contains("0 gaps"),
        "{stdout}"
    );
    let xdf = read_xdf(&out).unwrap();
    let eeg = xdf.streams.iter().find(|s| s.stream_type == "EEG").unwrap();
    assert_eq!(eeg.channel_labels, ["C3", "Cz", "C4"]);
    assert_eq!(eeg.nominal_srate_hz, 200.0);
    let XdfValues::F32(v) = &eeg.values else {
        panic!("not float32")
    };
    // Consecutive pushed samples: channel 0 counts up by one, the others follow it.
    let first = v[0];
    for (k, frame) in v.chunks_exact(3).enumerate() {
        assert_eq!(
            frame,
            [
                first + k as f32,
                first + k as f32 + 0.5,
                -(first + k as f32)
            ]
        );
    }
    let ts = &eeg.timestamps_s;
    assert!(ts.windows(2).all(|w| w[1] > w[0]), "timestamps increase");
}

/// A pylsl outlet declaring `argv[2]` as every channel's unit (none when empty): 3 channels at
/// 250 Hz whose values, in that unit, are exact in float32 and distinct over a recording, so
/// EDF quantisation errors average out (sample i: 0.25 i, 100 + 0.125 (i mod 1000),
/// -150 - 0.0625 i), stamped on the sample clock.
const UNIT_OUTLET: &str = r#"
import sys, time
from pylsl import StreamInfo, StreamOutlet, local_clock
name, unit = sys.argv[1], sys.argv[2]
info = StreamInfo(name, "EEG", 3, 250.0, "float32", name + "-src")
chans = info.desc().append_child("channels")
for label in ["C3", "Cz", "C4"]:
    ch = chans.append_child("channel")
    ch.append_child_value("label", label)
    if unit:
        ch.append_child_value("unit", unit)
    ch.append_child_value("type", "EEG")
# A cap's fiducials carry labels too; they are not channels.
fid = info.desc().append_child("fiducials").append_child("fiducial")
fid.append_child_value("label", "Nasion")
out = StreamOutlet(info, chunk_size=10)
print("ready", flush=True)
sent, n = 0, 3000
start = local_clock()
while sent < n:
    due = int((local_clock() - start) * 250.0) + 1
    while sent < min(due, n):
        out.push_sample([0.25 * sent, 100.0 + 0.125 * (sent % 1000), -150.0 - 0.0625 * sent],
                        start + sent / 250.0)
        sent += 1
    time.sleep(0.005)
time.sleep(3)
"#;

/// What [`UNIT_OUTLET`] pushed as sample `i`, channel `c`, in its unit.
fn pushed(i: u32, c: usize) -> f64 {
    let i = f64::from(i);
    match c {
        0 => 0.25 * i,
        1 => 100.0 + 0.125 * (i % 1000.0),
        _ => -150.0 - 0.0625 * i,
    }
}

/// mne-bids' read of the exported dataset: data in volts (channel-major) and the units MNE took
/// from channels.tsv.
const MNE_READ: &str = r#"
import json, sys
import mne, mne_bids
mne.set_log_level("ERROR")
p = mne_bids.BIDSPath(root=sys.argv[1], subject="01", task="noir", datatype="eeg",
                      suffix="eeg", extension=".edf")
raw = mne_bids.read_raw_bids(p)
print(json.dumps({"ch_names": raw.ch_names, "data": raw.get_data().tolist(),
                  "orig_units": raw._orig_units}))
"#;

/// ResolveScope = machine: this test's discovery traffic stays on this machine.
fn machine_scope_cfg(dir: &Path) -> PathBuf {
    let cfg = dir.join("lsl_api.cfg");
    std::fs::write(&cfg, "[multicast]\nResolveScope = machine\n").unwrap();
    cfg
}

/// `noir record` of a UNIT_OUTLET declaring `unit`, 4 s: the XDF, and the first pushed index.
fn record_unit_outlet(py: &Path, dir: &Path, tag: &str, unit: &str) -> (PathBuf, u32) {
    let cfg = machine_scope_cfg(dir);
    let name = format!("noir-units-{tag}-{}", std::process::id());
    let mut child = Command::new(py)
        .args(["-c", UNIT_OUTLET, &name, unit])
        .env("LSLAPICFG", &cfg)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    assert_eq!(line.trim(), "ready");
    let out = dir.join(format!("{tag}.xdf"));
    let _ = std::fs::remove_file(&out);
    let o = Command::new(env!("CARGO_BIN_EXE_noir"))
        .args([
            "record",
            "--source",
            &format!("lsl:name={name}"),
            "--seconds",
            "4",
            "--out",
            out.to_str().unwrap(),
        ])
        .env("LSLAPICFG", &cfg)
        .output()
        .unwrap();
    let _ = child.kill();
    let _ = child.wait();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("1000 samples of 3 channels"), "{stdout}");
    let xdf = read_xdf(&out).unwrap();
    let eeg = xdf.streams.iter().find(|s| s.stream_type == "EEG").unwrap();
    assert_eq!(
        eeg.channel_labels,
        ["C3", "Cz", "C4"],
        "no fiducial among them"
    );
    let XdfValues::F32(v) = &eeg.values else {
        panic!("not float32")
    };
    // Channel 0 counts samples: the recording is the pushed values from index i0 on, exactly.
    let i0 = (f64::from(v[0]) / 0.25).round() as u32;
    for (k, frame) in v.chunks_exact(3).enumerate() {
        for (c, &x) in frame.iter().enumerate() {
            assert_eq!(
                f64::from(x),
                pushed(i0 + k as u32, c),
                "sample {k} channel {c}"
            );
        }
    }
    (out, i0)
}

/// Exports `xdf` to BIDS and reads it with mne-bids: every sample within one EDF quantisation
/// step of the pushed value (in volts), and the least-squares gain of each channel against the
/// pushed values within 1e-6 of 1 (a unit taken wrongly is off by 1e3 or 1e6). `None` when
/// the reference venv is missing (skipped).
fn export_and_check_with_mne(
    xdf: &Path,
    i0: u32,
    volts_per_unit: f64,
    extra: &[&str],
) -> Option<Vec<f64>> {
    let ds = xdf.with_extension("bids");
    let _ = std::fs::remove_dir_all(&ds);
    let mut args = vec![
        "export",
        "bids",
        xdf.to_str().unwrap(),
        ds.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let o = Command::new(env!("CARGO_BIN_EXE_noir"))
        .args(&args)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let eeg_dir = ds.join("sub-01/eeg");
    let channels = std::fs::read_to_string(eeg_dir.join("sub-01_task-noir_channels.tsv")).unwrap();
    assert!(channels.contains("C3\tEEG\tµV\tgood"), "{channels}");
    let edf = noir_server::recording::edf::read(&eeg_dir.join("sub-01_task-noir_eeg.edf")).unwrap();

    let python = Path::new(env!("CARGO_MANIFEST_DIR")).join("../build/venv/bin/python");
    if !python.is_file() {
        noir_testkit::skip(
            "record_lsl units",
            &format!("{} not found (run scripts/setup)", python.display()),
        );
        return None;
    }
    let o = Command::new(&python)
        .args(["-c", MNE_READ, ds.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let got: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(got["ch_names"], serde_json::json!(["C3", "Cz", "C4"]));
    for c in ["C3", "Cz", "C4"] {
        assert_eq!(got["orig_units"][c], "µV", "{}", got["orig_units"]);
    }
    let data: Vec<Vec<f64>> = serde_json::from_value(got["data"].clone()).unwrap();
    let mut gain_errors = Vec::new();
    for (c, row) in data.iter().enumerate() {
        let s = &edf.signals[c];
        let step_v = (s.physical_max - s.physical_min) / 65535.0 * 1e-6;
        let (mut xy, mut yy, mut worst) = (0.0, 0.0, 0.0_f64);
        // The last EDF record is padded past the 1000 recorded samples.
        for (k, &x) in row.iter().take(1000).enumerate() {
            let want = pushed(i0 + k as u32, c) * volts_per_unit;
            worst = worst.max((x - want).abs());
            xy += x * want;
            yy += want * want;
        }
        assert!(
            worst <= step_v,
            "channel {c}: off by {worst} V (step {step_v} V)"
        );
        let gain_error = xy / yy - 1.0;
        eprintln!(
            "channel {c}: MNE / pushed gain - 1 = {gain_error:.3e}, worst sample {worst:.3e} V (EDF step {step_v:.3e} V)"
        );
        assert!(
            gain_error.abs() < 1e-6,
            "channel {c}: gain - 1 = {gain_error}"
        );
        gain_errors.push(gain_error);
    }
    Some(gain_errors)
}

#[test]
fn a_microvolt_lsl_stream_keeps_its_amplitude_through_record_bids_and_mne() {
    let Some(py) = lsl_python() else { return };
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("record_lsl_units");
    std::fs::create_dir_all(&dir).unwrap();

    // Declared microvolts: recorded as such, exported at 1 µV per unit.
    let (xdf, i0) = record_unit_outlet(&py, &dir, "microvolts", "microvolts");
    let eeg = read_xdf(&xdf).unwrap();
    let eeg = eeg.streams.iter().find(|s| s.stream_type == "EEG").unwrap();
    assert_eq!(eeg.channel_units, ["microvolts"; 3]);
    export_and_check_with_mne(&xdf, i0, 1e-6, &[]);

    // Declared millivolts: a thousand times the microvolts, not the same numbers.
    let (xdf, i0) = record_unit_outlet(&py, &dir, "millivolts", "mV");
    export_and_check_with_mne(&xdf, i0, 1e-3, &[]);

    // No unit declared: recorded without one, export refused by channel, unless assumed.
    let (xdf, i0) = record_unit_outlet(&py, &dir, "unstated", "");
    let eeg = read_xdf(&xdf).unwrap();
    let eeg = eeg.streams.iter().find(|s| s.stream_type == "EEG").unwrap();
    assert_eq!(eeg.channel_units, ["", "", ""]);
    let o = Command::new(env!("CARGO_BIN_EXE_noir"))
        .args([
            "export",
            "bids",
            xdf.to_str().unwrap(),
            dir.join("refused.bids").to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success()
            && stderr.contains("unstated.xdf")
            && stderr.contains("channel 0 (\"C3\") states no unit"),
        "{stderr}"
    );
    export_and_check_with_mne(&xdf, i0, 1e-6, &["--assume-unit", "uV"]);
}
