//! `noir serve` and Lab Streaming Layer, against pylsl in other processes: the EEG comes from a
//! pylsl outlet (`eeg.source = "lsl:name=..."`), mapped onto the server clock; every protocol
//! event goes out on the `noir-events` marker outlet, where a pylsl inlet (LabRecorder's way of
//! reading it) receives an experimenter's status text as JSON, stamped on LSL's clock; and the
//! session's XDF carries the LSL stream, the clock offsets on every stream and the inlet's time
//! correction.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)] // test code

mod common;

use std::time::{Duration, Instant};

use common::{Py, Serve, TOKEN, Ws, lsl_env, python_with, pyxdf_summary, tmp_dir};
use noir_protocol::{ControlCommand, Role};
use noir_server::recording::xdf::{XdfValues, read_xdf};
use serde_json::Value;

/// A 3-channel 200 Hz EEG outlet declaring microvolts: sample k is (k, k + 0.5, -k), pushed at
/// real time, except that channel 1 of samples 400..=402 is NaN (a broken electrode, briefly).
const EEG_OUTLET: &str = r#"
import math, sys, time
from pylsl import StreamInfo, StreamOutlet, local_clock
name = sys.argv[1]
info = StreamInfo(name, "EEG", 3, 200.0, "float32", name + "-src")
chans = info.desc().append_child("channels")
for label in ["C3", "Cz", "C4"]:
    ch = chans.append_child("channel")
    ch.append_child_value("label", label)
    ch.append_child_value("unit", "microvolts")
out = StreamOutlet(info, chunk_size=10)
print("ready", flush=True)
sent = 0
start = local_clock()
while sent < 200 * 60:
    due = int((local_clock() - start) * 200.0) + 1
    while sent < due:
        bad = 400 <= sent <= 402
        out.push_sample([sent, math.nan if bad else sent + 0.5, -sent])
        sent += 1
    time.sleep(0.005)
"#;

/// Resolves the server's marker outlet by source_id and prints every marker as JSON
/// (`ts`: its LSL stamp, `now`: local_clock when pulled) until one contains argv[2].
const MARKER_INLET: &str = r#"
import json, sys
from pylsl import StreamInlet, resolve_byprop, local_clock
found = resolve_byprop("source_id", sys.argv[1], timeout=15)
if not found:
    print(json.dumps({"error": "no outlet"}), flush=True)
    sys.exit(1)
info = found[0]
inlet = StreamInlet(info)
inlet.open_stream(timeout=10)
print(json.dumps({"ready": True, "name": info.name(), "type": info.type()}), flush=True)
while True:
    sample, ts = inlet.pull_sample(timeout=15)
    if sample is None:
        print(json.dumps({"error": "timeout"}), flush=True)
        break
    print(json.dumps({"marker": sample[0], "ts": ts, "now": local_clock()}), flush=True)
    if sys.argv[2] in sample[0]:
        break
"#;

#[tokio::test]
async fn lsl_eeg_in_and_events_out_of_a_running_server() {
    let t0 = Instant::now();
    let (Some(_liblsl), Some(py)) = (lsl_env("NOIR_LIBLSL"), lsl_env("NOIR_LSL_PYTHON")) else {
        noir_testkit::skip(
            "serve_lsl",
            "build/lsl.env names no liblsl or pylsl python (run scripts/setup)",
        );
        return;
    };
    let name = format!("noir-serve-lsl-{}", std::process::id());
    let mut eeg = Py::spawn(&py, EEG_OUTLET, &[&name]);
    assert_eq!(eeg.line(), "ready");

    let dir = tmp_dir("serve-lsl");
    let started = Instant::now();
    let rec = dir.join("rec");
    let mut serve = Serve::start(
        &dir,
        &format!(
            "[eeg]\nsource = \"lsl:name={name}\"\nssvep_channels = [\"Cz\"]\nmi_channels = [\"C3\", \"Cz\", \"C4\"]\n\n[recording]\ndir = {rec:?}\n\n[lsl]\nmarker_outlet = true\n"
        ),
    );
    let path = serve.recording.clone().unwrap();
    let run_id = path
        .file_stem()
        .unwrap()
        .to_str()
        .unwrap()
        .rsplit('-')
        .next()
        .unwrap()
        .to_owned();
    let needle = format!("lsl status {}", std::process::id());
    let mut inlet = Py::spawn(
        &py,
        MARKER_INLET,
        &[&format!("noir-events-{run_id}"), &needle],
    );
    let ready: Value = serde_json::from_str(&inlet.line()).unwrap();
    assert_eq!(ready["ready"], true, "{ready}: {}", serve.log_text());
    assert_eq!(
        (&ready["name"], &ready["type"]),
        (&"noir-events".into(), &"Markers".into())
    );

    let url = serve.ws_url();
    let mut exp = Ws::join(&url, Role::Experimenter, Some(TOKEN)).await;
    exp.control(ControlCommand::SetParticipantStatus {
        text: needle.clone(),
    })
    .await;
    let mut received = Vec::new();
    loop {
        let line = inlet.line();
        let v: Value = serde_json::from_str(&line)
            .unwrap_or_else(|e| panic!("inlet said {line:?} ({e}): {}", serve.log_text()));
        assert!(v.get("error").is_none(), "{v}");
        let done = v["marker"].as_str().unwrap().contains(&needle);
        received.push(v);
        if done {
            break;
        }
    }
    let last = received.last().unwrap();
    let marker: Value = serde_json::from_str(last["marker"].as_str().unwrap()).unwrap();
    assert_eq!(marker["dir"], "rx");
    assert_eq!(marker["role"], "experimenter");
    assert_eq!(marker["msg"]["type"], "control");
    assert_eq!(
        marker["msg"]["command"]["command"],
        "set_participant_status"
    );
    assert_eq!(marker["msg"]["command"]["text"], needle.as_str());
    // Stamped on LSL's clock: at or before it was pulled, within a second; every marker's LSL
    // stamp is its server time plus one offset (the mapping is the same for all).
    let (ts, now) = (last["ts"].as_f64().unwrap(), last["now"].as_f64().unwrap());
    assert!(ts <= now && now - ts < 1.0, "stamped {ts}, pulled {now}");
    let offsets: Vec<f64> = received
        .iter()
        .map(|v| {
            let m: Value = serde_json::from_str(v["marker"].as_str().unwrap()).unwrap();
            let t_us = m["t_server_us"]
                .as_i64()
                .or_else(|| m["event"]["t_server_us"].as_i64())
                .unwrap();
            v["ts"].as_f64().unwrap() - t_us as f64 / 1e6
        })
        .collect();
    let spread = offsets.iter().fold(f64::NEG_INFINITY, |a, &b| a.max(b))
        - offsets.iter().fold(f64::INFINITY, |a, &b| a.min(b));
    assert!(
        spread < 0.002,
        "LSL offsets of {} markers spread {spread} s",
        offsets.len()
    );
    eprintln!(
        "{} markers over LSL, LSL - server = {:.6} s (spread {:.1} µs)",
        received.len(),
        offsets[0],
        spread * 1e6
    );

    // Let the EEG run past its second clock measurement (one every 5 s), then stop cleanly.
    let run_for = Duration::from_millis(6_500);
    tokio::time::sleep(run_for.saturating_sub(started.elapsed())).await;
    let stopped_at_s = exp.ping(1).await as f64 / 1e6;
    drop(exp);
    serve.terminate();
    drop(eeg);

    let xdf = read_xdf(&path).unwrap();
    let stream = xdf.streams.iter().find(|s| s.stream_type == "EEG").unwrap();
    assert!(stream.name.starts_with(&name), "{}", stream.name);
    assert_eq!(stream.channel_labels, ["C3", "Cz", "C4"]);
    // The outlet's declared unit, carried through the live ring into the session's XDF.
    assert_eq!(stream.channel_units, ["microvolts"; 3]);
    assert_eq!(stream.nominal_srate_hz, 200.0);
    let XdfValues::F32(v) = &stream.values else {
        panic!("EEG is not float32")
    };
    let first = v[0];
    let mut n_nan = 0;
    for (k, frame) in v.chunks_exact(3).enumerate() {
        let want = first + k as f32;
        assert_eq!(
            (frame[0], frame[2]),
            (want, -want),
            "sample {k}: none lost or reordered"
        );
        if (400.0..=402.0).contains(&want) {
            assert!(frame[1].is_nan(), "NaN is data: recorded as sent");
            n_nan += 1;
        } else {
            assert_eq!(frame[1], want + 0.5);
        }
    }
    assert_eq!(n_nan, 3);
    // On the server clock: the last samples arrived just before the server stopped.
    let ts = &stream.timestamps_s;
    let last_s = *ts.last().unwrap();
    assert!(
        (stopped_at_s - 1.0..=stopped_at_s + 0.1).contains(&last_s),
        "last EEG sample at {last_s} s on the server clock, stopped at {stopped_at_s} s"
    );
    let rate = (ts.len() - 1) as f64 / (last_s - ts[0]);
    assert!(
        (rate - 200.0).abs() < 2.0,
        "{} samples at {rate} Hz",
        ts.len()
    );
    eprintln!(
        "{} LSL EEG samples at {rate:.2} Hz on the server clock, the last {:.0} ms from the last \
         ping before the stop",
        ts.len(),
        (stopped_at_s - last_s) * 1e3
    );
    // Clock offsets (LSL - server) on every stream, equal to the marker outlet's mapping.
    for s in &xdf.streams {
        assert!(
            !s.clock_offsets.is_empty(),
            "stream {} has no clock offsets",
            s.name
        );
        for &(_, offset) in &s.clock_offsets {
            assert!((offset - offsets[0]).abs() < 0.002, "{}: {offset}", s.name);
        }
        assert!(s.footer_xml.is_some(), "a clean stop writes footers");
    }
    // The NaN frames: a stream event in the file and a warning on the dashboard (logged).
    let events = xdf
        .streams
        .iter()
        .find(|s| s.name == "noir-events")
        .unwrap();
    let XdfValues::Strings(texts) = &events.values else {
        panic!("noir-events holds strings")
    };
    let events: Vec<Value> = texts
        .iter()
        .map(|t| serde_json::from_str(t).unwrap())
        .collect();
    // One event per chunk the NaN frames arrived in (usually one).
    let nan: Vec<&Value> = events
        .iter()
        .filter(|e| e["dir"] == "eeg" && e["event"] == "non_finite")
        .collect();
    let n_frames: u64 = nan.iter().map(|e| e["frames"].as_u64().unwrap()).sum();
    assert_eq!(n_frames, 3, "{nan:?}");
    assert!(nan.iter().all(|e| e["first_channel"] == 1), "{nan:?}");
    assert!(
        events.iter().any(|e| e["dir"] == "log"
            && e["level"] == "warn"
            && e["text"]
                .as_str()
                .is_some_and(|t| t.contains("NaN or infinite"))),
        "the dashboard warning"
    );
    let clock = xdf.streams.iter().find(|s| s.name == "noir-clock").unwrap();
    let XdfValues::Strings(reports) = &clock.values else {
        panic!("noir-clock is not a string stream")
    };
    let lsl: Vec<Value> = reports
        .iter()
        .map(|r| serde_json::from_str::<Value>(r).unwrap())
        .filter(|r| r["source"] == "lsl")
        .collect();
    assert!(lsl.len() >= 2, "LSL clock measured repeatedly: {lsl:?}");
    assert!(
        lsl.iter()
            .all(|r| r["uncertainty_s"].as_f64().unwrap() < 1e-3)
    );
    assert!(
        lsl.iter().any(|r| r["lsl_time_correction_s"].is_number()),
        "the inlet's time correction: {lsl:?}"
    );

    match python_with("pyxdf") {
        Err(why) => noir_testkit::skip("serve_lsl", &format!("the pyxdf half of this test: {why}")),
        Ok(python) => {
            // pyxdf's defaults apply the clock offsets: every stream moves onto LSL's clock by
            // the same amount, so the EEG still ends where the events do.
            let synced = pyxdf_summary(&python, &path, true);
            let raw = pyxdf_summary(&python, &path, false);
            let find = |all: &Value, n: &str| {
                all.as_array()
                    .unwrap()
                    .iter()
                    .find(|s| s["type"] == n || s["name"] == n)
                    .cloned()
                    .unwrap()
            };
            for n in ["EEG", "noir-events", "noir-clock"] {
                let (a, b) = (find(&raw, n), find(&synced, n));
                assert_eq!(b["n_clock_offsets"].as_u64().map(|c| c > 0), Some(true));
                let first = |s: &Value| s["timestamps"][0].as_f64().unwrap();
                let shift = first(&b) - first(&a);
                assert!(
                    (shift - offsets[0]).abs() < 0.02,
                    "{n}: pyxdf moved it by {shift} s, the offset is {} s",
                    offsets[0]
                );
            }
            assert_eq!(
                find(&raw, "EEG")["timestamps"].as_array().unwrap().len(),
                ts.len()
            );
        }
    }
    eprintln!("test took {:.1} s", t0.elapsed().as_secs_f64());
}

#[tokio::test]
async fn a_stream_at_another_rate_or_without_the_cap_is_refused_by_name() {
    let (Some(_liblsl), Some(py)) = (lsl_env("NOIR_LIBLSL"), lsl_env("NOIR_LSL_PYTHON")) else {
        noir_testkit::skip(
            "serve_lsl",
            "build/lsl.env names no liblsl or pylsl python (run scripts/setup)",
        );
        return;
    };
    let name = format!("noir-serve-lsl-refused-{}", std::process::id());
    let mut eeg = Py::spawn(&py, EEG_OUTLET, &[&name]);
    assert_eq!(eeg.line(), "ready");
    for (extra, said) in [
        // The default [eeg] sets want occipital sites the 3-channel stream lacks.
        (String::new(), "eeg.ssvep_channels".to_owned()),
        (
            "sfreq_hz = 500\nssvep_channels = [\"Cz\"]\nmi_channels = [\"C3\"]\n".to_owned(),
            "runs at 200 Hz but eeg.sfreq_hz is 500 Hz".to_owned(),
        ),
    ] {
        let dir = tmp_dir("serve-lsl-refused");
        let serve = Serve::start(
            &dir,
            &format!("[eeg]\nsource = \"lsl:name={name}\"\n{extra}\n[recording]\ndir = \"\"\n"),
        );
        let deadline = Instant::now() + Duration::from_secs(30);
        while !serve.log_text().contains(&said) {
            assert!(
                Instant::now() < deadline,
                "no refusal naming {said:?}: {}",
                serve.log_text()
            );
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        let log = serve.log_text();
        assert!(log.contains("refused:"), "{log}");
        assert!(!log.contains("streaming into the ring"), "{log}");
        drop(serve);
        let _ = std::fs::remove_dir_all(&dir);
    }
    drop(eeg);
}
