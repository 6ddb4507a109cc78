//! Every `noir serve` run records its session to one XDF file: the real binary serves a
//! websocket participant (frame logs, a clock report) and experimenter (a status text, a
//! flicker) for a few seconds, is killed with SIGKILL, and its file loads in pyxdf (and our own
//! reader): every stream, the EEG up to its last second, the flicker's show_screen and plan
//! among the events, every frame the page sent.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)] // test code

mod common;

use std::time::{Duration, Instant};

use common::{Serve, TOKEN, Ws, play_flicker, python_with, pyxdf_summary, tmp_dir};
use noir_protocol::clock::ClockEstimate;
use noir_protocol::stimulus::FlickerMode;
use noir_protocol::{ClientMessage, ControlCommand, Role, ServerMessage};
use noir_server::recording::xdf::{XdfValues, read_xdf};
use serde_json::Value;

const FLICKER_S: f64 = 2.0;

#[tokio::test]
async fn a_killed_server_leaves_its_session_readable_to_the_last_second() {
    let t0 = Instant::now();
    let dir = tmp_dir("serve-xdf");
    let rec = dir.join("rec");
    let mut serve = Serve::start(
        &dir,
        &format!("[recording]\ndir = {rec:?}\n\n[lsl]\nmarker_outlet = false\n"),
    );
    let path = serve
        .recording
        .clone()
        .expect("a recording path is printed");
    let name = path.file_name().unwrap().to_str().unwrap().to_owned();
    // noir-YYYYMMDDTHHMMSSZ-RUNID.xdf
    let stamp = name
        .strip_prefix("noir-")
        .and_then(|n| n.strip_suffix(".xdf"))
        .unwrap();
    let (date_time, run_id) = stamp.split_once('-').unwrap();
    assert!(
        date_time.len() == 16 && date_time.as_bytes()[8] == b'T' && date_time.ends_with('Z'),
        "{name}"
    );
    assert_eq!(run_id.len(), 16, "{name}");
    assert!(
        path.starts_with(&rec) && path.is_file(),
        "{}",
        path.display()
    );

    let url = serve.ws_url();
    let mut exp = Ws::join(&url, Role::Experimenter, Some(TOKEN)).await;
    let mut page = Ws::join(&url, Role::Participant, None).await;
    let status = format!("xdf status {}", std::process::id());
    exp.control(ControlCommand::SetParticipantStatus {
        text: status.clone(),
    })
    .await;
    exp.control(ControlCommand::AcknowledgePhotosensitivity)
        .await;
    page.send(ClientMessage::ClockReport {
        estimate: ClockEstimate {
            offset_us: 12_345,
            rtt_us: 400,
            uncertainty_us: 210,
            n_samples: 8,
        },
    })
    .await;
    exp.control(ControlCommand::StartFlicker {
        freqs_hz: vec![7.5, 10.0],
        mode: FlickerMode::Square,
        duration_s: FLICKER_S,
    })
    .await;
    let (flicker_seq, frames) = play_flicker(&mut page, FLICKER_S).await;
    exp.recv_until(
        |m| matches!(m, ServerMessage::Log { text, .. } if text.contains("(run 1) done")),
    )
    .await;
    // Long enough for everything above to be written (the writer flushes every second).
    tokio::time::sleep(Duration::from_millis(2_200)).await;
    let killed_at_s = page.ping(1).await as f64 / 1e6;
    serve.kill9();
    eprintln!(
        "served {killed_at_s:.2} s of session, killed at {:.1} s of test",
        t0.elapsed().as_secs_f64()
    );

    // Our own reader: every stream; no footers (killed).
    let xdf = read_xdf(&path).unwrap();
    let names: Vec<&str> = xdf.streams.iter().map(|s| s.name.as_str()).collect();
    let frames_name = format!("noir-frames client {}", page.client_id);
    for want in [
        "noir-sim seed 1",
        "noir-events",
        "noir-clock",
        frames_name.as_str(),
    ] {
        assert!(names.contains(&want), "no stream {want:?} in {names:?}");
    }
    assert!(xdf.streams.iter().all(|s| s.footer_xml.is_none()));
    let eeg = xdf.streams.iter().find(|s| s.stream_type == "EEG").unwrap();
    assert_eq!(eeg.channel_count, 25);
    assert_eq!(eeg.nominal_srate_hz, 250.0);
    let check_eeg = |timestamps: &[f64], what: &str| {
        let (first, last) = (timestamps[0], *timestamps.last().unwrap());
        // The simulator starts with the server; samples are every 4 ms with none missing...
        assert!(
            (0.0..1.0).contains(&first),
            "{what}: first EEG sample at {first} s"
        );
        let expected = ((last - first) * 250.0).round() as usize + 1;
        assert_eq!(
            timestamps.len(),
            expected,
            "{what}: samples over [{first}, {last}] s"
        );
        eprintln!(
            "{what}: {} EEG samples over [{first:.3}, {last:.3}] s, the last {:.0} ms before the \
             kill",
            timestamps.len(),
            (killed_at_s - last) * 1e3
        );
        // ...up to the last second before the kill (1 s of flushing, 0.4 s the simulator waits
        // for the frame log, 0.1 s chunks).
        assert!(
            last > killed_at_s - 2.0 && last <= killed_at_s,
            "{what}: last EEG sample at {last} s, killed at {killed_at_s} s"
        );
    };
    check_eeg(&eeg.timestamps_s, "our reader");
    let events = xdf
        .streams
        .iter()
        .find(|s| s.name == "noir-events")
        .unwrap();
    let XdfValues::Strings(texts) = &events.values else {
        panic!("noir-events is not a string stream")
    };
    let parsed: Vec<Value> = texts
        .iter()
        .map(|t| serde_json::from_str(t).unwrap())
        .collect();
    check_events(&parsed, &events.timestamps_s, flicker_seq, &status);
    let frames_stream = xdf.streams.iter().find(|s| s.name == frames_name).unwrap();
    let XdfValues::F64(values) = &frames_stream.values else {
        panic!("noir-frames is not double64")
    };
    assert_eq!(frames_stream.timestamps_s.len(), frames.len());
    for (k, f) in frames.iter().enumerate() {
        let row = &values[k * 18..(k + 1) * 18];
        assert_eq!(row[0], f.index as f64);
        assert_eq!(row[1], f64::from(f.n_missed_before));
        assert_eq!(
            (row[2], row[3]),
            (f64::from(f.intensities[0]), f64::from(f.intensities[1]))
        );
        assert!(row[4..].iter().all(|v| v.is_nan()), "padding is NaN");
        assert_eq!(
            frames_stream.timestamps_s[k],
            f.t_present_server_us as f64 / 1e6
        );
    }
    let clock = xdf.streams.iter().find(|s| s.name == "noir-clock").unwrap();
    let XdfValues::Strings(reports) = &clock.values else {
        panic!("noir-clock is not a string stream")
    };
    let report: Value = serde_json::from_str(&reports[0]).unwrap();
    assert_eq!(
        (
            &report["client_id"],
            &report["offset_us"],
            &report["uncertainty_us"]
        ),
        (&page.client_id.into(), &12_345.into(), &210.into())
    );

    // pyxdf, the reference reader, loads the killed file too.
    match python_with("pyxdf") {
        Err(why) => noir_testkit::skip("serve_xdf", &format!("the pyxdf half of this test: {why}")),
        Ok(python) => {
            let streams = pyxdf_summary(&python, &path, false);
            let streams = streams.as_array().unwrap();
            let by_name = |n: &str| {
                streams
                    .iter()
                    .find(|s| s["name"] == n)
                    .unwrap_or_else(|| panic!("pyxdf has no stream {n:?}"))
            };
            let eeg = by_name("noir-sim seed 1");
            assert_eq!(eeg["labels"].as_array().unwrap().len(), 25);
            assert_eq!(eeg["labels"][22], "O1");
            let ts: Vec<f64> = eeg["timestamps"]
                .as_array()
                .unwrap()
                .iter()
                .map(|t| t.as_f64().unwrap())
                .collect();
            check_eeg(&ts, "pyxdf");
            let events = by_name("noir-events");
            let texts: Vec<Value> = events["values"]
                .as_array()
                .unwrap()
                .iter()
                .map(|t| serde_json::from_str(t.as_str().unwrap()).unwrap())
                .collect();
            let stamps: Vec<f64> = events["timestamps"]
                .as_array()
                .unwrap()
                .iter()
                .map(|t| t.as_f64().unwrap())
                .collect();
            check_events(&texts, &stamps, flicker_seq, &status);
            let fr = by_name(&frames_name);
            let rows = fr["values"].as_array().unwrap();
            assert_eq!(rows.len(), frames.len());
            assert_eq!(rows[7][1], 1.0, "the frame after a missed refresh");
            assert_eq!(rows[0][0].as_f64(), Some(frames[0].index as f64));
            assert!(rows[0][4].is_null(), "NaN padding");
            assert_eq!(by_name("noir-clock")["values"].as_array().unwrap().len(), 1);
        }
    }
    eprintln!("test took {:.1} s", t0.elapsed().as_secs_f64());
}

/// The events include the status text as received, the flicker's show_screen as sent to the
/// page, the flicker's plan, and the log; no clock exchange; each stamped with its own time.
fn check_events(events: &[Value], stamps: &[f64], flicker_seq: u32, status: &str) {
    assert_eq!(events.len(), stamps.len());
    for (e, &t) in events.iter().zip(stamps) {
        let t_us = e["t_server_us"]
            .as_i64()
            .or_else(|| e["event"]["t_server_us"].as_i64())
            .unwrap_or_else(|| panic!("no server time in {e}"));
        assert_eq!(t, t_us as f64 / 1e6, "{e}");
        assert_ne!(e["event"]["type"], "clock_pong", "{e}");
        assert_ne!(e["msg"]["type"], "clock_ping", "{e}");
        assert_ne!(e["msg"]["type"], "frame_log", "{e}");
    }
    let status_rx = events.iter().any(|e| {
        e["dir"] == "rx"
            && e["role"] == "experimenter"
            && e["msg"]["type"] == "control"
            && e.to_string().contains(status)
    });
    assert!(status_rx, "the status control is among the events");
    let status_tx = events.iter().any(|e| {
        e["dir"] == "tx" && e["event"]["type"] == "show_status" && e["event"]["text"] == status
    });
    assert!(status_tx, "the status sent to the page is among the events");
    let flicker = events.iter().find(|e| {
        e["dir"] == "tx"
            && e["role"] == "participant"
            && e["event"]["type"] == "show_screen"
            && e["event"]["seq"] == flicker_seq
    });
    let flicker = flicker.expect("the flicker's show_screen");
    assert_eq!(flicker["event"]["screen"]["screen"], "flicker", "{flicker}");
    let planned = events.iter().any(|e| {
        e["dir"] == "run"
            && e["run"]["flicker"]["seq"] == flicker_seq
            && e["run"]["outcome"]["outcome"] == "completed"
    });
    assert!(planned, "the flicker run's record, completed");
    assert!(
        events.iter().any(|e| e["dir"] == "log"
            && e["text"]
                .as_str()
                .is_some_and(|t| t.contains("(run 1) done"))),
        "log lines"
    );
    let hello = events
        .iter()
        .find(|e| {
            e["dir"] == "rx"
                && e["msg"]["type"] == "hello"
                && e["role"].is_null()
                && e["msg"]["role"] == "experimenter"
        })
        .expect("the experimenter's hello");
    assert_eq!(
        hello["msg"]["token"], "(hidden)",
        "the token never reaches the file"
    );
    assert!(!events.iter().any(|e| e.to_string().contains(TOKEN)));
}
