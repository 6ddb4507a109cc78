//! `[eeg] source` inside the real server: a recording replayed at 1× real time on the server
//! clock into the ring, with its trial markers in the session file; a source that cannot open
//! does not stop the server, which says so on the dashboard and keeps trying.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)] // test code

use std::time::{Duration, Instant};

use noir_e2e::{TEST_TOKEN, TestServer, WsClient, http_get, init_test_logging, workspace_root};
use noir_protocol::{LogLevel, Role, ServerMessage};
use noir_server::live::{LiveError, LiveEvent};
use noir_server::recording::xdf::{XdfValues, read_xdf};

#[tokio::test]
async fn a_replayed_file_streams_at_real_time_on_the_server_clock() {
    init_test_logging();
    let npz = workspace_root().join("server/tests/fixtures/physionet_S001_lr_16trials.npz");
    let rec = std::env::temp_dir().join(format!("noir-e2e-live-file-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&rec);
    let server = TestServer::start_with(|c| {
        c.eeg.source = format!("file:{}", npz.display());
        c.recording.dir = rec.clone();
    })
    .await
    .unwrap();
    let live = std::sync::Arc::clone(server.handle().live());
    let hub = std::sync::Arc::clone(server.handle().hub());
    let started_us = hub.now_us();
    // Until 1.9 s are held (a liveness bound: how long that took is the machine's speed).
    let t0 = Instant::now();
    let (oldest_us, newest_us) = loop {
        tokio::time::sleep(Duration::from_millis(50)).await;
        if let Some((oldest, newest)) = live.eeg().span_us()
            && newest - oldest >= 1_900_000
        {
            break (oldest, newest);
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "not 1.9 s of EEG in 30 s: {:?}",
            live.eeg().span_us()
        );
    };
    let now_us = hub.now_us();
    let info = live.eeg().info().unwrap();
    assert_eq!((info.n_channels, info.sfreq_hz), (8, 160.0));
    // Stamped on the server clock from when it opened, released at real time: never ahead of
    // the clock, never more than the time since the start, nothing before the start. How far
    // behind the newest sample is (a chunk, 0.1 s, when idle) is printed (issue 17).
    eprintln!(
        "replay: first sample {} µs after the start, {:.3} s held, newest {} µs behind now, \
         1.9 s held after {:?}",
        oldest_us - started_us,
        (newest_us - oldest_us) as f64 / 1e6,
        now_us - newest_us,
        t0.elapsed()
    );
    assert!(
        oldest_us >= started_us - 100_000,
        "first sample at {oldest_us} µs, server started {started_us} µs"
    );
    assert!(
        newest_us <= now_us,
        "newest {newest_us} µs ahead of now {now_us} µs"
    );
    assert!(
        newest_us - oldest_us <= now_us - started_us + 100_000,
        "more held than real time released: {oldest_us}..{newest_us} by {now_us}"
    );
    let w = live.eeg().latest(1.0).unwrap();
    assert_eq!((w.n_channels(), w.n_samples()), (8, 160));
    assert!(w.data.iter().all(|v| v.is_finite()));
    assert_eq!(live.eeg().events_since(0).len(), 1, "opened, nothing else");
    let path = live.recorder().path().unwrap().to_owned();
    server.shutdown().await.unwrap();

    // The session file has the replayed EEG and the trial onsets, as eeg markers.
    let xdf = read_xdf(&path).unwrap();
    let eeg = xdf.streams.iter().find(|s| s.stream_type == "EEG").unwrap();
    assert!(eeg.timestamps_s.len() >= 300, "{}", eeg.timestamps_s.len());
    assert!(eeg.footer_xml.is_some(), "shut down cleanly");
    let events = xdf
        .streams
        .iter()
        .find(|s| s.name == "noir-events")
        .unwrap();
    let XdfValues::Strings(texts) = &events.values else {
        panic!("noir-events holds strings")
    };
    let trials = texts
        .iter()
        .filter(|t| t.contains(r#""dir":"eeg""#) && t.contains("trial "))
        .count();
    assert!(trials >= 1, "the first trial's onset marker");
    let _ = std::fs::remove_dir_all(&rec);
}

#[tokio::test]
async fn a_source_that_cannot_open_leaves_the_server_serving() {
    init_test_logging();
    let t0 = Instant::now();
    let server = TestServer::start_with(|c| c.eeg.source = "file:/nonexistent/eeg.edf".into())
        .await
        .unwrap();
    let (mut exp, _) = WsClient::join(&server.ws_url(), Role::Experimenter, Some(TEST_TOKEN))
        .await
        .unwrap();
    let warn = exp
        .recv_until(|m| {
            matches!(m, ServerMessage::Log { level: LogLevel::Warn, text, .. }
                if text.contains("EEG source file:/nonexistent/eeg.edf") && text.contains("trying again"))
        })
        .await
        .unwrap();
    eprintln!("{warn:?}");
    // Pages and the API still answer; decoders are told there is no stream.
    let status = http_get(server.addr(), "/api/status").await.unwrap();
    assert_eq!(status.status, 200);
    let page = http_get(server.addr(), "/participant").await.unwrap();
    assert_eq!(page.status, 200);
    let live = server.handle().live();
    assert!(matches!(
        live.eeg().latest(1.0),
        Err(LiveError::NoStream { .. })
    ));
    // It keeps trying (1 s, then 2 s between attempts), logging the same failure only once.
    tokio::time::sleep(Duration::from_millis(3_300)).await;
    let failures = live
        .eeg()
        .events_since(0)
        .iter()
        .filter(|e| matches!(e.event, LiveEvent::Failed { .. }))
        .count();
    assert!(failures >= 2, "{failures} attempts");
    let again = exp.recv_for(Duration::from_millis(100)).await.unwrap();
    assert!(
        !again.iter().any(
            |e| matches!(&e.msg, ServerMessage::Log { text, .. } if text.contains("trying again"))
        ),
        "the same failure is not repeated on the dashboard"
    );
    drop(exp);
    server.shutdown().await.unwrap();
    eprintln!("{:.1} s", t0.elapsed().as_secs_f64());
}
