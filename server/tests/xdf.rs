//! The XDF writer: files read back by pyxdf (the reference reader, from `build/lsl-venv`, which
//! `scripts/setup` makes, or the reference `build/venv`) and by our own reader, including a file whose writer was killed
//! with SIGKILL mid-recording, and bad input.

#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::print_stderr,
    clippy::print_stdout
)] // test code

use std::io::{BufRead, BufReader};
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use noir_server::recording::xdf::{
    ChannelFormat, StreamSpec, WriterOptions, XdfError, XdfValues, XdfWriter, read_xdf,
};
use serde_json::Value;

fn tmp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("noir-xdf-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A python that imports pyxdf: `build/lsl-venv` (scripts/setup always installs pyxdf there, so
/// CI runs these checks) or the reference `build/venv`; otherwise why not.
fn pyxdf_python() -> Result<PathBuf, String> {
    let build = Path::new(env!("CARGO_MANIFEST_DIR")).join("../build");
    let mut why = Vec::new();
    for venv in ["lsl-venv", "venv"] {
        let python = build.join(venv).join("bin/python");
        if !python.exists() {
            why.push(format!("{} not found", python.display()));
            continue;
        }
        let ok = Command::new(&python)
            .args(["-c", "import pyxdf"])
            .output()
            .is_ok_and(|o| o.status.success());
        if ok {
            return Ok(python);
        }
        why.push(format!("{} has no pyxdf", python.display()));
    }
    Err(format!("{} (run scripts/setup)", why.join("; ")))
}

/// Loads a file with pyxdf (no clock sync, no dejitter: the values as stored) and prints every
/// stream exactly: timestamps and numeric values as their IEEE bit patterns. With `synced`, the
/// first and last timestamp of each stream from pyxdf's default load (clock sync + dejitter).
const SUMMARY_PY: &str = r#"
import json, sys
import numpy as np
import pyxdf

def info(s, key):
    v = s["info"].get(key)
    return v[0] if v else None

def summary(path):
    streams, header = pyxdf.load_xdf(path, synchronize_clocks=False, dejitter_timestamps=False)
    out = {"file_version": header["info"]["version"][0], "streams": []}
    synced = {s["info"]["stream_id"]: s for s in pyxdf.load_xdf(path)[0]}
    for s in streams:
        desc = s["info"]["desc"][0]
        chans = desc["channels"][0]["channel"] if isinstance(desc, dict) and "channels" in desc else []
        ts = np.ascontiguousarray(s["time_stamps"], dtype=np.float64)
        series = s["time_series"]
        if isinstance(series, list):
            values = [v for row in series for v in row]
        else:
            arr = np.ascontiguousarray(series)
            bits = np.uint32 if arr.dtype == np.float32 else np.uint64
            values = arr.view(bits).ravel().tolist()
            assert arr.shape == (len(ts), int(info(s, "channel_count"))), arr.shape
        footer = s.get("footer", {}).get("info")
        sy = synced[s["info"]["stream_id"]]["time_stamps"]
        out["streams"].append({
            "id": s["info"]["stream_id"],
            "name": info(s, "name"),
            "type": info(s, "type"),
            "channel_count": int(info(s, "channel_count")),
            "nominal_srate": float(info(s, "nominal_srate")),
            "channel_format": info(s, "channel_format"),
            "source_id": info(s, "source_id"),
            "labels": [c["label"][0] for c in chans if "label" in c],
            "units": [c["unit"][0] for c in chans if "unit" in c],
            "n_samples": len(ts),
            "timestamps": ts.view(np.uint64).tolist(),
            "values": values,
            "clock_times": s["clock_times"],
            "clock_values": s["clock_values"],
            "footer": None if footer is None else {k: v[0] for k, v in footer.items() if k != "clock_offsets"},
            "synced_first_last": [float(sy[0]), float(sy[-1])] if len(sy) else [],
        })
    return out

print(json.dumps(summary(sys.argv[1])))
"#;

fn pyxdf_summary(python: &Path, path: &Path) -> Value {
    let out = Command::new(python)
        .args(["-c", SUMMARY_PY])
        .arg(path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "pyxdf failed on {}: {}",
        path.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn f64_bits(ts: &[f64]) -> Value {
    ts.iter().map(|t| t.to_bits()).collect()
}

/// What one stream should read back as.
struct Expected {
    name: &'static str,
    stream_type: &'static str,
    channel_count: usize,
    srate_hz: f64,
    format: &'static str,
    labels: Vec<String>,
    unit: &'static str,
    timestamps: Vec<f64>,
    /// Bit patterns (numeric) or strings.
    values: Value,
    clock_offsets: Vec<(f64, f64)>,
}

fn check_stream(got: &Value, want: &Expected) {
    let name = want.name;
    assert_eq!(got["name"], name);
    assert_eq!(got["type"], want.stream_type, "{name}");
    assert_eq!(got["channel_count"], want.channel_count, "{name}");
    assert_eq!(got["nominal_srate"], want.srate_hz, "{name}");
    assert_eq!(got["channel_format"], want.format, "{name}");
    assert_eq!(got["labels"], serde_json::json!(want.labels), "{name}");
    let units: Vec<&str> = if want.unit.is_empty() {
        vec![]
    } else {
        vec![want.unit; want.channel_count]
    };
    assert_eq!(got["units"], serde_json::json!(units), "{name}");
    assert_eq!(got["n_samples"], want.timestamps.len(), "{name}");
    assert_eq!(got["timestamps"], f64_bits(&want.timestamps), "{name}");
    assert_eq!(got["values"], want.values, "{name}");
    let times: Vec<f64> = want.clock_offsets.iter().map(|o| o.0).collect();
    let values: Vec<f64> = want.clock_offsets.iter().map(|o| o.1).collect();
    assert_eq!(got["clock_times"], serde_json::json!(times), "{name}");
    assert_eq!(got["clock_values"], serde_json::json!(values), "{name}");
}

#[test]
fn pyxdf_reads_every_stream_exactly() {
    let dir = tmp_dir("full");
    let path = dir.join("session.xdf");
    let options = WriterOptions {
        chunk_interval: Duration::from_secs(3600),
        max_chunk_bytes: 10_000, // many chunks, split by size
        boundary_interval: Duration::ZERO,
        sync_interval: Some(Duration::ZERO),
    };
    let mut w = XdfWriter::create_with(&path, options).unwrap();

    // 8 channels float32 at 250 Hz, jittered timestamps (written explicitly), special values.
    let labels_a: Vec<String> = ["Fp1", "Fp2", "C3", "Cz", "C4", "O1", "Oz", "O2"]
        .map(String::from)
        .to_vec();
    let eeg_a = w
        .add_stream(&StreamSpec {
            name: "EEG <amp & co>".to_owned(),
            stream_type: "EEG".to_owned(),
            channel_format: ChannelFormat::Float32,
            channel_count: 8,
            nominal_srate_hz: 250.0,
            channel_labels: labels_a.clone(),
            channel_units: vec!["microvolts".to_owned(); 8],
            source_id: "sim-eeg-1".to_owned(),
            created_at_s: 999.5,
        })
        .unwrap();
    let n_a = 2500;
    let ts_a: Vec<f64> = (0..n_a)
        .map(|i| 1000.0 + i as f64 / 250.0 + ((i * 7919) % 13) as f64 * 1e-6)
        .collect();
    let mut x_a: Vec<f32> = (0..n_a * 8)
        .map(|k| ((k as f32) * 0.37).sin() * 50.0)
        .collect();
    x_a[3] = f32::NAN;
    x_a[17] = f32::INFINITY;
    x_a[18] = f32::NEG_INFINITY;
    x_a[19] = -0.0;
    x_a[20] = f32::from_bits(1); // subnormal
    x_a[21] = f32::from_bits(0x7fc0_1234); // NaN with a payload
    // 3 channels float64 at 1000 Hz, timestamps exactly last + 1/srate (written omitted).
    let eeg_b = w
        .add_stream(&StreamSpec {
            name: "AUX".to_owned(),
            stream_type: "EEG".to_owned(),
            channel_format: ChannelFormat::Double64,
            channel_count: 3,
            nominal_srate_hz: 1000.0,
            channel_labels: vec!["EMG1".into(), "EMG2".into(), "TRIG".into()],
            channel_units: Vec::new(),
            source_id: String::new(),
            created_at_s: 0.0,
        })
        .unwrap();
    let n_b = 10_000;
    let mut ts_b = vec![2000.125_f64];
    for _ in 1..n_b {
        let last = *ts_b.last().unwrap();
        ts_b.push(last + 1.0 / 1000.0);
    }
    let mut x_b: Vec<f64> = (0..n_b * 3)
        .map(|k| (k as f64 * 1e-3).cos() * 1e-6)
        .collect();
    x_b[5] = f64::NAN;
    let markers = w
        .add_stream(&StreamSpec::strings("noir-markers", "Markers", 999.0))
        .unwrap();
    let marker_texts: Vec<String> = vec![
        "trial_start".into(),
        String::new(),
        "ünïcödé ✓ <&>\"'".into(),
        "x".repeat(300), // a 4-byte length
        r#"{"type":"decision","what":"mug","p":0.93}"#.into(),
    ];
    let marker_ts = vec![1000.5, 1001.0, 1001.0, 1003.25, 1009.0];
    let frames = w
        .add_stream(&StreamSpec::strings("noir-frames", "FrameLog", 999.0))
        .unwrap();
    let frame_texts: Vec<String> = (0..40)
        .map(|i| {
            format!(
                r#"{{"frame":{i},"t_present_us":{}}}"#,
                1_000_000 + i * 16_667
            )
        })
        .collect();
    let mut frame_ts: Vec<f64> = (0..40).map(|i| 1000.0 + f64::from(i) / 60.0).collect();
    frame_ts[20] = frame_ts[19] - 0.001; // one step backwards: written as given, counted
    let empty = w
        .add_stream(&StreamSpec {
            name: "decoder-probabilities".to_owned(),
            stream_type: "Decoder".to_owned(),
            channel_format: ChannelFormat::Double64,
            channel_count: 4,
            nominal_srate_hz: 0.0,
            channel_labels: vec![],
            channel_units: Vec::new(),
            source_id: String::new(),
            created_at_s: 0.0,
        })
        .unwrap();

    // Interleave pushes of varying size; the double stream also takes one f32 block (widened).
    let offsets_a = vec![(1000.5, -0.25), (1005.0, -0.25), (1009.5, -0.25)];
    let offsets_b = vec![(2001.0, 0.125)];
    let (mut ia, mut ib, mut im, mut jf) = (0, 0, 0, 0);
    let mut step = 0;
    while ia < n_a || ib < n_b {
        let ka = (1 + step % 37).min(n_a - ia);
        w.push_f32(eeg_a, &x_a[ia * 8..(ia + ka) * 8], &ts_a[ia..ia + ka])
            .unwrap();
        ia += ka;
        let kb = (3 + step % 101).min(n_b - ib);
        if step == 5 {
            let widened: Vec<f32> = (0..kb * 3).map(|k| k as f32 * 0.5).collect();
            for (k, v) in widened.iter().enumerate() {
                x_b[ib * 3 + k] = f64::from(*v);
            }
            w.push_f32(eeg_b, &widened, &ts_b[ib..ib + kb]).unwrap();
        } else {
            w.push_f64(eeg_b, &x_b[ib * 3..(ib + kb) * 3], &ts_b[ib..ib + kb])
                .unwrap();
        }
        ib += kb;
        if step % 40 == 0 && im < marker_texts.len() {
            w.push_strings(markers, &marker_texts[im..=im], &marker_ts[im..=im])
                .unwrap();
            im += 1;
        }
        if step % 3 == 0 && jf < frame_texts.len() {
            let k = 3.min(frame_texts.len() - jf);
            w.push_strings(frames, &frame_texts[jf..jf + k], &frame_ts[jf..jf + k])
                .unwrap();
            jf += k;
        }
        if step % 50 == 0
            && let Some(&(t, v)) = offsets_a.get(step / 50)
        {
            w.clock_offset(eeg_a, t, v).unwrap();
        }
        if step == 7 {
            w.clock_offset(eeg_b, offsets_b[0].0, offsets_b[0].1)
                .unwrap();
            w.flush().unwrap();
        }
        step += 1;
    }
    assert_eq!(
        (im, jf),
        (marker_texts.len(), frame_texts.len()),
        "push loop too short"
    );
    assert_eq!(w.stats(frames).unwrap().timestamps_backwards, 1);
    let stats = w.finish().unwrap();
    assert_eq!(stats.len(), 5);
    assert_eq!(stats[0].sample_count, n_a as u64);
    assert_eq!(stats[0].written_count, n_a as u64);
    assert_eq!(stats[1].sample_count, n_b as u64);
    assert_eq!(stats[4].sample_count, 0);
    assert_eq!(stats[4].first_timestamp_s, None);
    let expected_srate = (n_a - 1) as f64 / (ts_a[n_a - 1] - ts_a[0]);
    assert_eq!(stats[0].measured_srate_hz, Some(expected_srate));

    let expected = [
        Expected {
            name: "EEG <amp & co>",
            stream_type: "EEG",
            channel_count: 8,
            srate_hz: 250.0,
            format: "float32",
            labels: labels_a.clone(),
            unit: "microvolts",
            timestamps: ts_a.clone(),
            values: x_a.iter().map(|v| v.to_bits()).collect(),
            clock_offsets: offsets_a.clone(),
        },
        Expected {
            name: "AUX",
            stream_type: "EEG",
            channel_count: 3,
            srate_hz: 1000.0,
            format: "double64",
            labels: vec!["EMG1".into(), "EMG2".into(), "TRIG".into()],
            unit: "",
            timestamps: ts_b.clone(),
            values: x_b.iter().map(|v| v.to_bits()).collect(),
            clock_offsets: offsets_b.clone(),
        },
        Expected {
            name: "noir-markers",
            stream_type: "Markers",
            channel_count: 1,
            srate_hz: 0.0,
            format: "string",
            labels: vec![],
            unit: "",
            timestamps: marker_ts.clone(),
            values: serde_json::json!(marker_texts),
            clock_offsets: vec![],
        },
        Expected {
            name: "noir-frames",
            stream_type: "FrameLog",
            channel_count: 1,
            srate_hz: 0.0,
            format: "string",
            labels: vec![],
            unit: "",
            timestamps: frame_ts.clone(),
            values: serde_json::json!(frame_texts),
            clock_offsets: vec![],
        },
        Expected {
            name: "decoder-probabilities",
            stream_type: "Decoder",
            channel_count: 4,
            srate_hz: 0.0,
            format: "double64",
            labels: vec![],
            unit: "",
            timestamps: vec![],
            values: serde_json::json!([]),
            clock_offsets: vec![],
        },
    ];

    // Our own reader, always.
    let file = read_xdf(&path).unwrap();
    assert_eq!(file.truncated_at, None);
    assert!(file.file_header_xml.contains("<version>1.0</version>"));
    assert_eq!(file.streams.len(), 5);
    for (s, want) in file.streams.iter().zip(&expected) {
        assert_eq!(s.name, want.name);
        assert_eq!(s.stream_type, want.stream_type);
        assert_eq!(s.channel_count, want.channel_count);
        assert_eq!(s.nominal_srate_hz, want.srate_hz);
        assert_eq!(s.channel_format.xdf_name(), want.format);
        assert_eq!(s.channel_labels, want.labels);
        assert_eq!(
            f64_bits(&s.timestamps_s),
            f64_bits(&want.timestamps),
            "{}",
            s.name
        );
        let values = match &s.values {
            XdfValues::F32(v) => v.iter().map(|x| x.to_bits()).collect(),
            XdfValues::F64(v) => v.iter().map(|x| x.to_bits()).collect(),
            XdfValues::Strings(v) => serde_json::json!(v),
            other => panic!("{}: unexpected integer values {other:?}", s.name),
        };
        assert_eq!(values, want.values, "{}", s.name);
        assert_eq!(s.clock_offsets, want.clock_offsets);
        assert!(s.footer_xml.is_some());
    }
    // The 1000 Hz stream's timestamps were omitted where deducible: far smaller than explicit.
    let size = std::fs::metadata(&path).unwrap().len();
    let explicit = (n_a * (9 + 32) + n_b * (9 + 24)) as u64;
    assert!(size < explicit - (n_b as u64 * 8) / 2, "{size} bytes");

    let python = match pyxdf_python() {
        Ok(p) => p,
        Err(why) => {
            noir_testkit::skip("xdf", &format!("pyxdf read-back: {why}"));
            return;
        }
    };
    let got = pyxdf_summary(&python, &path);
    assert_eq!(got["file_version"], "1.0");
    let streams = got["streams"].as_array().unwrap();
    assert_eq!(streams.len(), expected.len());
    for (g, want) in streams.iter().zip(&expected) {
        check_stream(g, want);
    }
    assert_eq!(streams[0]["source_id"], "sim-eeg-1");
    assert_eq!(streams[0]["id"], eeg_a.get());
    assert_eq!(streams[4]["id"], empty.get());
    // Footers as LabRecorder writes them.
    let footer = &streams[0]["footer"];
    assert_eq!(footer["sample_count"], n_a.to_string());
    assert_eq!(footer["first_timestamp"], ts_a[0].to_string());
    assert_eq!(footer["last_timestamp"], ts_a[n_a - 1].to_string());
    assert_eq!(footer["measured_srate"], expected_srate.to_string());
    assert_eq!(streams[3]["footer"]["timestamps_backwards"], "1");
    assert_eq!(streams[4]["footer"]["sample_count"], "0");
    // pyxdf's default load applies the clock offsets: the 250 Hz stream moves by -0.25 s.
    let synced = streams[0]["synced_first_last"].as_array().unwrap();
    let first = synced[0].as_f64().unwrap();
    let last = synced[1].as_f64().unwrap();
    assert!((first - (ts_a[0] - 0.25)).abs() < 1e-3, "{first}");
    assert!((last - (ts_a[n_a - 1] - 0.25)).abs() < 1e-3, "{last}");
}

/// Env var that turns [`kill_child_writer`] into the child of [`a_killed_writer_leaves_a_readable_file`].
const CHILD_ENV: &str = "NOIR_XDF_KILL_CHILD";

/// The writer the kill test kills: records until killed (at most 30 s), printing
/// `flushed <eeg samples> <marker samples>` after each write that reached the OS.
#[test]
#[ignore = "helper: run as a child process by a_killed_writer_leaves_a_readable_file"]
fn kill_child_writer() {
    let Ok(path) = std::env::var(CHILD_ENV) else {
        eprintln!("skipped: kill_child_writer only runs as the kill test's child");
        return;
    };
    let options = WriterOptions {
        chunk_interval: Duration::from_millis(100),
        max_chunk_bytes: 1 << 20,
        boundary_interval: Duration::from_millis(300),
        sync_interval: Some(Duration::from_millis(500)),
    };
    let mut w = XdfWriter::create_with(&path, options).unwrap();
    let eeg = w
        .add_stream(&StreamSpec {
            name: "EEG".to_owned(),
            stream_type: "EEG".to_owned(),
            channel_format: ChannelFormat::Float32,
            channel_count: 8,
            nominal_srate_hz: 250.0,
            channel_labels: vec![],
            channel_units: vec!["microvolts".to_owned(); 8],
            source_id: String::new(),
            created_at_s: 0.0,
        })
        .unwrap();
    let markers = w
        .add_stream(&StreamSpec::strings("noir-markers", "Markers", 0.0))
        .unwrap();
    let start = Instant::now();
    let (mut i, mut m, mut reported) = (0usize, 0usize, (0, 0));
    while start.elapsed() < Duration::from_secs(30) {
        let x: Vec<f32> = (i * 8..(i + 5) * 8).map(|k| k as f32).collect();
        let ts: Vec<f64> = (i..i + 5).map(|k| k as f64 / 250.0).collect();
        w.push_f32(eeg, &x, &ts).unwrap();
        i += 5;
        if i % 25 == 0 {
            w.push_strings(markers, &[format!("marker {m}")], &[m as f64 * 0.1])
                .unwrap();
            w.clock_offset(eeg, i as f64 / 250.0, -0.001 * m as f64)
                .unwrap();
            m += 1;
        }
        let now = (
            w.stats(eeg).unwrap().written_count,
            w.stats(markers).unwrap().written_count,
        );
        if now != reported {
            println!("flushed {} {}", now.0, now.1);
            reported = now;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn a_killed_writer_leaves_a_readable_file() {
    let dir = tmp_dir("kill");
    let path = dir.join("killed.xdf");
    /// Kills the child if an assertion fails before the test kills it itself.
    struct KillOnDrop(std::process::Child);
    impl Drop for KillOnDrop {
        fn drop(&mut self) {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
    let mut child = KillOnDrop(
        Command::new(std::env::current_exe().unwrap())
            .args([
                "--ignored",
                "--exact",
                "kill_child_writer",
                "--nocapture",
                "--test-threads=1",
            ])
            .env(CHILD_ENV, &path)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let stdout = child.0.stdout.take().unwrap();
    let (tx, rx) = mpsc::channel();
    let reader = std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines() {
            let Ok(line) = line else { break };
            if let Some(rest) = line.strip_prefix("flushed ") {
                let n: Vec<u64> = rest.split(' ').map(|v| v.parse().unwrap()).collect();
                if tx.send((n[0], n[1])).is_err() {
                    break;
                }
            }
        }
    });
    let first = rx.recv_timeout(Duration::from_secs(20)).unwrap();
    let t_first = Instant::now();
    let mut last = first;
    // Killed after 1.5 s of writing and once 250 EEG samples are flushed, however long the
    // writer takes for them on a loaded machine (a liveness bound; well under 1.5 s idle).
    while t_first.elapsed() < Duration::from_millis(1500) || last.0 < 250 {
        assert!(
            t_first.elapsed() < Duration::from_secs(30),
            "only {} samples flushed in 30 s",
            last.0
        );
        if let Ok(n) = rx.recv_timeout(Duration::from_millis(10)) {
            last = n;
        }
    }
    eprintln!(
        "{} EEG samples flushed {:?} after the first",
        last.0,
        t_first.elapsed()
    );
    child.0.kill().unwrap(); // SIGKILL
    let status = child.0.wait().unwrap();
    assert_eq!(status.signal(), Some(9), "{status:?}");
    // Every line in the pipe was printed after its write returned.
    reader.join().unwrap();
    while let Ok(n) = rx.try_recv() {
        last = n;
    }
    let (flushed_eeg, flushed_markers) = last;
    assert!(flushed_eeg >= 250, "only {flushed_eeg} samples flushed");
    eprintln!(
        "kill -9 after {flushed_eeg} EEG and {flushed_markers} marker samples were flushed; file {} bytes",
        std::fs::metadata(&path).unwrap().len()
    );

    let check_eeg = |ts_bits: &[u64], values: &[u64]| {
        for (k, &t) in ts_bits.iter().enumerate() {
            assert_eq!(t, (k as f64 / 250.0).to_bits(), "timestamp {k}");
        }
        for (k, &v) in values.iter().enumerate() {
            assert_eq!(v, u64::from((k as f32).to_bits()), "value {k}");
        }
    };

    let file = read_xdf(&path).unwrap();
    assert_eq!(file.streams.len(), 2);
    let eeg = &file.streams[0];
    assert!(eeg.timestamps_s.len() as u64 >= flushed_eeg);
    assert!(eeg.footer_xml.is_none());
    let XdfValues::F32(values) = &eeg.values else {
        panic!("float32 stream read as {:?}", eeg.values)
    };
    let ts_bits: Vec<u64> = eeg.timestamps_s.iter().map(|t| t.to_bits()).collect();
    let value_bits: Vec<u64> = values.iter().map(|v| u64::from(v.to_bits())).collect();
    check_eeg(&ts_bits, &value_bits);
    assert!(file.streams[1].timestamps_s.len() as u64 >= flushed_markers);
    assert!(!eeg.clock_offsets.is_empty());

    let python = match pyxdf_python() {
        Ok(p) => p,
        Err(why) => {
            noir_testkit::skip("xdf", &format!("pyxdf read-back after kill -9: {why}"));
            return;
        }
    };
    let got = pyxdf_summary(&python, &path);
    let streams = got["streams"].as_array().unwrap();
    assert_eq!(streams.len(), 2);
    let n = streams[0]["n_samples"].as_u64().unwrap();
    assert!(
        n >= flushed_eeg,
        "pyxdf read {n} EEG samples, {flushed_eeg} were flushed"
    );
    assert_eq!(
        n,
        eeg.timestamps_s.len() as u64,
        "pyxdf and our reader differ"
    );
    assert_eq!(streams[0]["footer"], Value::Null);
    let bits = |v: &Value| -> Vec<u64> {
        v.as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_u64().unwrap())
            .collect()
    };
    check_eeg(
        &bits(&streams[0]["timestamps"]),
        &bits(&streams[0]["values"]),
    );
    let n_markers = streams[1]["n_samples"].as_u64().unwrap();
    assert!(n_markers >= flushed_markers);
    assert_eq!(streams[1]["values"][0], "marker 0");
    eprintln!("pyxdf read {n} EEG samples and {n_markers} markers from the killed file");
}

fn eeg_spec(name: &str) -> StreamSpec {
    StreamSpec {
        name: name.to_owned(),
        stream_type: "EEG".to_owned(),
        channel_format: ChannelFormat::Float32,
        channel_count: 2,
        nominal_srate_hz: 100.0,
        channel_labels: vec!["C3".into(), "C4".into()],
        channel_units: Vec::new(),
        source_id: String::new(),
        created_at_s: 0.0,
    }
}

#[test]
fn bad_input_is_refused_by_name_and_writes_nothing() {
    let dir = tmp_dir("bad");
    let path = dir.join("bad.xdf");
    let mut w = XdfWriter::create(&path).unwrap();
    let eeg = w.add_stream(&eeg_spec("amp")).unwrap();
    let markers = w
        .add_stream(&StreamSpec::strings("marks", "Markers", 0.0))
        .unwrap();

    let err = |e: XdfError| e.to_string();
    let e = err(w.push_f32(eeg, &[1.0, 2.0, 3.0], &[0.0, 0.01]).unwrap_err());
    assert!(
        e.contains("\"amp\"")
            && e.contains("3 values for 2 timestamps")
            && e.contains("2 channels"),
        "{e}"
    );
    let e = err(w
        .push_f32(eeg, &[1.0, 2.0, 3.0, 4.0], &[0.0, f64::NAN])
        .unwrap_err());
    assert!(
        e.contains("\"amp\"") && e.contains("timestamp 1") && e.contains("NaN"),
        "{e}"
    );
    let e = err(w.push_f64(eeg, &[1.0, 2.0], &[0.0]).unwrap_err());
    assert!(e.contains("float32 values; double64 were pushed"), "{e}");
    let e = err(w.push_f32(markers, &[1.0], &[0.0]).unwrap_err());
    assert!(
        e.contains("\"marks\"") && e.contains("string values"),
        "{e}"
    );
    let e = err(w.push_strings(eeg, &["a", "b"], &[0.0]).unwrap_err());
    assert!(e.contains("\"amp\""), "{e}");
    let e = err(w.clock_offset(eeg, f64::INFINITY, 0.0).unwrap_err());
    assert!(e.contains("\"amp\"") && e.contains("not finite"), "{e}");

    // A stream id from another writer.
    let other_path = dir.join("other.xdf");
    let mut other = XdfWriter::create(&other_path).unwrap();
    other.add_stream(&eeg_spec("a")).unwrap();
    other.add_stream(&eeg_spec("b")).unwrap();
    let foreign = other.add_stream(&eeg_spec("c")).unwrap();
    let e = err(w.push_f32(foreign, &[1.0, 2.0], &[0.0]).unwrap_err());
    assert!(e.contains("stream id 3"), "{e}");

    // Specs.
    let cases: [(StreamSpec, &str); 6] = [
        (
            StreamSpec {
                channel_count: 0,
                ..eeg_spec("zero")
            },
            "`channel_count` is 0",
        ),
        (
            StreamSpec {
                nominal_srate_hz: f64::NAN,
                ..eeg_spec("nan-rate")
            },
            "`nominal_srate_hz` is NaN",
        ),
        (
            StreamSpec {
                nominal_srate_hz: -250.0,
                ..eeg_spec("negative")
            },
            "`nominal_srate_hz` is -250",
        ),
        (
            StreamSpec {
                channel_labels: vec!["C3".into()],
                ..eeg_spec("labels")
            },
            "`channel_labels` has 1 labels for 2 channels",
        ),
        (
            StreamSpec {
                channel_labels: vec!["C3".into(), "C\u{0}4".into()],
                ..eeg_spec("nul")
            },
            "`channel_labels` has character 1 = U+0000",
        ),
        (eeg_spec("bell\u{7}"), "`name` has character 4 = U+0007"),
    ];
    for (spec, want) in cases {
        let e = err(w.add_stream(&spec).unwrap_err());
        assert!(e.contains(want), "{e} lacks {want}");
    }

    // An existing file is never overwritten.
    let e = err(XdfWriter::create(&other_path).unwrap_err());
    assert!(
        e.contains("other.xdf") && e.contains("never overwritten"),
        "{e}"
    );

    // After all that, good data still goes in, and only it is in the file.
    w.push_f32(eeg, &[1.0, 2.0, 3.0, 4.0], &[0.0, 0.01])
        .unwrap();
    w.push_strings(markers, &["ok"], &[0.005]).unwrap();
    let stats = w.finish().unwrap();
    assert_eq!(stats.len(), 2, "refused specs added no stream");
    let file = read_xdf(&path).unwrap();
    assert_eq!(file.streams.len(), 2);
    assert_eq!(
        file.streams[0].values,
        XdfValues::F32(vec![1.0, 2.0, 3.0, 4.0])
    );
    assert_eq!(file.streams[0].timestamps_s, vec![0.0, 0.01]);
    assert_eq!(
        file.streams[1].values,
        XdfValues::Strings(vec!["ok".into()])
    );
    assert!(file.streams[0].clock_offsets.is_empty());
    drop(other);
}

/// Our reader on every prefix of a file (as a kill could leave it, and worse): never a panic,
/// and every prefix that ends between chunks, or inside the last one, reads as a clean prefix.
#[test]
fn every_truncation_reads_or_errors_without_panic() {
    let dir = tmp_dir("trunc");
    let path = dir.join("full.xdf");
    let mut w = XdfWriter::create_with(
        &path,
        WriterOptions {
            chunk_interval: Duration::ZERO,
            ..WriterOptions::default()
        },
    )
    .unwrap();
    let eeg = w.add_stream(&eeg_spec("amp")).unwrap();
    let markers = w
        .add_stream(&StreamSpec::strings("marks", "Markers", 0.0))
        .unwrap();
    for i in 0..6 {
        let t = f64::from(i) * 0.02;
        w.push_f32(eeg, &[1.0, 2.0, 3.0, 4.0], &[t, t + 0.01])
            .unwrap();
        w.push_strings(markers, &[format!("m{i}")], &[t]).unwrap();
        w.clock_offset(eeg, t, 0.5).unwrap();
    }
    w.finish().unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.join("cut.xdf");
    let mut n_truncated = 0;
    for len in 0..bytes.len() {
        std::fs::write(&cut, &bytes[..len]).unwrap();
        match read_xdf(&cut) {
            Ok(file) => {
                n_truncated += usize::from(file.truncated_at.is_some());
                for s in &file.streams {
                    let n = s.values.len() / s.channel_count;
                    assert_eq!(n, s.timestamps_s.len(), "prefix of {len} bytes");
                }
            }
            Err(e) => assert!(len < 4, "prefix of {len} bytes: {e}"),
        }
    }
    assert!(n_truncated > bytes.len() / 2);
}

/// One chunk by hand, from the XDF 1.0 specification: `[varlen length][u16 tag][content]`, the
/// length always in the 4-byte form (readers take 1, 4 or 8).
fn spec_chunk(out: &mut Vec<u8>, tag: u16, content: &[u8]) {
    out.push(4);
    out.extend_from_slice(&u32::try_from(content.len() + 2).unwrap().to_le_bytes());
    out.extend_from_slice(&tag.to_le_bytes());
    out.extend_from_slice(content);
}

/// The same file pyxdf reads: per integer format a 2-channel 100 Hz stream with each type's
/// extremes, in two Samples chunks (the first timestamp of each explicit, the rest omitted
/// where they are the previous plus 1/100 s, one explicit jump), written by hand, not by our
/// writer.
#[test]
fn integer_streams_read_as_pyxdf_reads_them() {
    let dir = tmp_dir("ints");
    let path = dir.join("ints.xdf");
    let formats: [(&str, usize, [i64; 2]); 4] = [
        ("int8", 1, [i64::from(i8::MIN), i64::from(i8::MAX)]),
        ("int16", 2, [i64::from(i16::MIN), i64::from(i16::MAX)]),
        ("int32", 4, [i64::from(i32::MIN), i64::from(i32::MAX)]),
        ("int64", 8, [i64::MIN, i64::MAX]),
    ];
    let n_per_chunk = 5;
    // Sample k: channel 0 counts -2, -1, 0, ... (k = 0 and 1 are the type's min and max),
    // channel 1 is -(channel 0), clamped; timestamps from 10 s at 100 Hz, a 1 s jump at k = 7.
    let sample = |k: usize, [lo, hi]: [i64; 2]| -> [i64; 2] {
        let c0 = match k {
            0 => lo,
            1 => hi,
            _ => k as i64 - 4,
        };
        [c0, c0.checked_neg().unwrap_or(hi).clamp(lo, hi)]
    };
    let stamp = |k: usize| 10.0 + k as f64 / 100.0 + if k >= 7 { 1.0 } else { 0.0 };
    let mut bytes = b"XDF:".to_vec();
    spec_chunk(
        &mut bytes,
        1,
        b"<?xml version=\"1.0\"?><info><version>1.0</version></info>",
    );
    for (i, &(format, width, range)) in formats.iter().enumerate() {
        let id = u32::try_from(i + 1).unwrap();
        let header = format!(
            "<?xml version=\"1.0\"?><info><name>amp-{format}</name><type>EEG</type>\
             <channel_count>2</channel_count><nominal_srate>100</nominal_srate>\
             <channel_format>{format}</channel_format><created_at>0</created_at><desc>\
             <channels><channel><label>C3</label><unit>microvolts</unit></channel>\
             <channel><label>C4</label><unit>microvolts</unit></channel></channels></desc></info>"
        );
        let mut content = id.to_le_bytes().to_vec();
        content.extend_from_slice(header.as_bytes());
        spec_chunk(&mut bytes, 2, &content);
        for chunk in 0..2 {
            let mut content = id.to_le_bytes().to_vec();
            content.push(1);
            content.push(u8::try_from(n_per_chunk).unwrap());
            for k in chunk * n_per_chunk..(chunk + 1) * n_per_chunk {
                if k == chunk * n_per_chunk || k == 7 {
                    content.push(8);
                    content.extend_from_slice(&stamp(k).to_le_bytes());
                } else {
                    content.push(0);
                }
                for v in sample(k, range) {
                    content.extend_from_slice(&v.to_le_bytes()[..width]);
                }
            }
            spec_chunk(&mut bytes, 3, &content);
        }
    }
    std::fs::write(&path, &bytes).unwrap();

    let file = read_xdf(&path).unwrap();
    assert_eq!(file.streams.len(), 4);
    let n = 2 * n_per_chunk;
    let mut ours = Vec::new();
    for (s, &(format, _, range)) in file.streams.iter().zip(&formats) {
        assert_eq!(s.channel_format.xdf_name(), format);
        assert_eq!(s.channel_labels, ["C3", "C4"]);
        assert_eq!(s.channel_units, ["microvolts", "microvolts"]);
        let values: Vec<i64> = match &s.values {
            XdfValues::I8(v) => v.iter().map(|&x| i64::from(x)).collect(),
            XdfValues::I16(v) => v.iter().map(|&x| i64::from(x)).collect(),
            XdfValues::I32(v) => v.iter().map(|&x| i64::from(x)).collect(),
            XdfValues::I64(v) => v.clone(),
            other => panic!("{format}: read as {other:?}"),
        };
        let want: Vec<i64> = (0..n).flat_map(|k| sample(k, range)).collect();
        assert_eq!(values, want, "{format}");
        for (k, &t) in s.timestamps_s.iter().enumerate() {
            assert!((t - stamp(k)).abs() < 1e-9, "{format} sample {k}: {t}");
        }
        assert_eq!(s.timestamps_s.len(), n);
        ours.push(serde_json::json!({
            "name": s.name, "format": format, "values": values, "timestamps": f64_bits(&s.timestamps_s),
        }));
    }

    let python = match pyxdf_python() {
        Ok(p) => p,
        Err(why) => {
            noir_testkit::skip("xdf", &format!("pyxdf read-back of integer streams: {why}"));
            return;
        }
    };
    // pyxdf: the numpy dtype it chose and the values as Python ints (exact for int64).
    let script = r#"
import json, sys
import numpy as np
import pyxdf
streams, _ = pyxdf.load_xdf(sys.argv[1], synchronize_clocks=False, dejitter_timestamps=False)
out = []
for s in sorted(streams, key=lambda s: s["info"]["stream_id"]):
    arr = s["time_series"]
    out.append({"name": s["info"]["name"][0], "dtype": str(arr.dtype), "shape": list(arr.shape),
                "values": [int(v) for v in arr.ravel()],
                "timestamps": np.ascontiguousarray(s["time_stamps"], dtype=np.float64).view(np.uint64).tolist()})
print(json.dumps(out))
"#;
    let o = Command::new(&python)
        .args(["-c", script])
        .arg(&path)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "pyxdf: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let theirs: Value = serde_json::from_slice(&o.stdout).unwrap();
    let theirs = theirs.as_array().unwrap();
    assert_eq!(theirs.len(), ours.len());
    for (t, o) in theirs.iter().zip(&ours) {
        assert_eq!(t["name"], o["name"]);
        assert_eq!(
            t["dtype"], o["format"],
            "pyxdf's dtype is the declared format"
        );
        assert_eq!(t["shape"], serde_json::json!([n, 2]));
        assert_eq!(t["values"], o["values"], "{}", o["name"]);
        assert_eq!(t["timestamps"], o["timestamps"], "{}", o["name"]);
    }
}
