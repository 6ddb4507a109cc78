//! The participant page's protocol, server side, over real sockets against the real server. The
//! participant is a websocket client playing the page: it answers `measure_refresh` with the
//! refresh rate a test chooses and reports what it "showed".

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)] // test code

use std::time::Duration;

use noir_e2e::{TEST_TOKEN, TestServer, WsClient, http_get, init_test_logging};
use noir_protocol::stimulus::{
    CursorAxis, CursorPosition, FlickerMode, FrameRecord, MiCue, RefreshReport, Screen,
    StimulusStyle,
};
use noir_protocol::{
    ClientId, ClientMessage, ControlCommand, LogLevel, Role, SceneInfo, ServerEvent, ServerMessage,
};
use noir_server::stimulus::log::RunOutcome;
use noir_server::stimulus::noir_stimulus::schedule::MiCalibration;

const NOIR_HZ: [f64; 4] = [6.0, 7.5, 8.57, 10.0];

fn refresh(refresh_hz: f64) -> RefreshReport {
    RefreshReport {
        refresh_hz,
        period_us: 1e6 / refresh_hz,
        n_intervals: refresh_hz as u32 - 1,
        n_dropped: 0,
        jitter_us: 60.0,
    }
}

/// The experimenter and one participant, joined; the participant's join messages read.
struct Session {
    server: TestServer,
    exp: WsClient,
    p: WsClient,
    p_id: ClientId,
    scene: Option<SceneInfo>,
    first_screen: Screen,
}

impl Session {
    async fn start(server: TestServer, acknowledge: bool) -> Session {
        let url = server.ws_url();
        let (mut exp, _) = WsClient::join(&url, Role::Experimenter, Some(TEST_TOKEN))
            .await
            .unwrap();
        if acknowledge {
            control(&mut exp, ControlCommand::AcknowledgePhotosensitivity).await;
            expect_log(&mut exp, LogLevel::Info, "photosensitivity acknowledged").await;
        }
        let (mut p, welcome) = WsClient::join(&url, Role::Participant, None).await.unwrap();
        let ServerMessage::Welcome { client_id, .. } = welcome.msg else {
            unreachable!()
        };
        // In order: the colours, the scene (when one is current), the screen to show now.
        let style = p.recv().await.unwrap();
        assert_eq!(
            style.msg,
            ServerMessage::SetStyle {
                style: StimulusStyle::default()
            }
        );
        let mut next = p.recv().await.unwrap();
        let scene = match next.msg {
            ServerMessage::LoadScene { scene } => {
                next = p.recv().await.unwrap();
                Some(scene)
            }
            _ => None,
        };
        let ServerMessage::ShowScreen {
            screen,
            at_server_us: None,
            ..
        } = next.msg
        else {
            panic!("expected the first screen, got {next:?}");
        };
        Session {
            server,
            exp,
            p,
            p_id: client_id,
            scene,
            first_screen: screen,
        }
    }

    async fn control(&mut self, command: ControlCommand) {
        control(&mut self.exp, command).await;
    }

    async fn expect_log(&mut self, level: LogLevel, needle: &str) -> String {
        expect_log(&mut self.exp, level, needle).await
    }

    /// Play the page: wait for `measure_refresh` and answer it.
    async fn answer_refresh(&mut self, refresh_hz: f64) -> u32 {
        let ev = self
            .p
            .recv_until(|m| matches!(m, ServerMessage::MeasureRefresh { .. }))
            .await
            .unwrap();
        let ServerMessage::MeasureRefresh { seq, duration_ms } = ev.msg else {
            unreachable!()
        };
        assert_eq!(duration_ms, 1000);
        self.p
            .send(ClientMessage::RefreshMeasured {
                seq: Some(seq),
                report: refresh(refresh_hz),
            })
            .await
            .unwrap();
        seq
    }

    /// The next `show_screen` (skipping anything else), with the server time it arrived.
    async fn next_screen(
        &mut self,
        timeout: Duration,
    ) -> (ServerEvent, u32, Screen, Option<i64>, i64) {
        let ev = self
            .p
            .recv_until_within(timeout, |m| matches!(m, ServerMessage::ShowScreen { .. }))
            .await
            .unwrap();
        let arrived_us = self.server.handle().hub().now_us();
        let ServerMessage::ShowScreen {
            seq,
            screen,
            at_server_us,
        } = ev.msg.clone()
        else {
            unreachable!()
        };
        (ev, seq, screen, at_server_us, arrived_us)
    }

    async fn shutdown(self) {
        // Hang up first, so the server does not wait out its close handshake with us.
        drop((self.exp, self.p));
        self.server.shutdown().await.unwrap();
    }
}

async fn control(exp: &mut WsClient, command: ControlCommand) {
    exp.control(command).await.unwrap();
}

/// The next dashboard log line of `level` containing `needle`.
async fn expect_log(exp: &mut WsClient, level: LogLevel, needle: &str) -> String {
    exp.expect_log(level, needle).await
}

/// Every dashboard log line up to and including the first containing `needle`.
async fn lines_until(exp: &mut WsClient, needle: &str) -> Vec<String> {
    let mut lines = Vec::new();
    loop {
        let ev = exp.recv().await.unwrap();
        if let ServerMessage::Log { text, .. } = ev.msg {
            let done = text.contains(needle);
            lines.push(text);
            if done {
                return lines;
            }
        }
    }
}

fn flicker(freqs_hz: &[f64], mode: FlickerMode, duration_s: f64) -> ControlCommand {
    ControlCommand::StartFlicker {
        freqs_hz: freqs_hz.to_vec(),
        mode,
        duration_s,
    }
}

fn no_screens(events: &[ServerEvent]) -> bool {
    !events.iter().any(|e| {
        matches!(
            e.msg,
            ServerMessage::ShowScreen { .. } | ServerMessage::MeasureRefresh { .. }
        )
    })
}

#[tokio::test]
async fn warning_on_join_and_no_flicker_before_the_ack() {
    init_test_logging();
    let mut s = Session::start(TestServer::start().await.unwrap(), false).await;
    assert_eq!(s.first_screen, Screen::PhotosensitivityWarning);
    assert_eq!(s.scene.as_ref().map(|sc| sc.scene_id), Some(1));

    s.control(flicker(&NOIR_HZ, FlickerMode::Square, 2.0)).await;
    let line = s.expect_log(LogLevel::Warn, "start_flicker refused").await;
    assert!(line.contains("photosensitivity"), "{line}");
    // Nothing reached the page: no refresh measurement, no screen.
    assert!(no_screens(
        &s.p.recv_for(Duration::from_millis(300)).await.unwrap()
    ));
    // Nor does anything else change the screen before the ack.
    s.control(ControlCommand::RunEmgCalibration).await;
    s.expect_log(LogLevel::Warn, "run_emg_calibration refused")
        .await;

    s.control(ControlCommand::AcknowledgePhotosensitivity).await;
    let (_, _, screen, at, _) = s.next_screen(Duration::from_secs(2)).await;
    assert_eq!((screen, at), (Screen::Fixation, None));
    assert!(s.server.handle().stimulus().photosensitivity_acknowledged());
    s.shutdown().await;
}

#[tokio::test]
async fn bad_flicker_requests_are_refused_with_the_reason() {
    init_test_logging();
    let server = TestServer::start().await.unwrap();
    let (mut exp, _) = WsClient::join(&server.ws_url(), Role::Experimenter, Some(TEST_TOKEN))
        .await
        .unwrap();
    control(&mut exp, ControlCommand::AcknowledgePhotosensitivity).await;
    control(&mut exp, flicker(&NOIR_HZ, FlickerMode::Square, 2.0)).await;
    expect_log(&mut exp, LogLevel::Warn, "no participant page is connected").await;

    let mut s = Session::start(server, false).await;
    // Acknowledged before this page joined: it starts at rest, not with the warning.
    assert_eq!(s.first_screen, Screen::Fixation);
    s.control(flicker(
        &[6.0, 7.5, 8.57, 10.0, 12.0],
        FlickerMode::Sine,
        2.0,
    ))
    .await;
    s.expect_log(
        LogLevel::Warn,
        "5 frequencies but scene 1 has only 4 objects",
    )
    .await;
    s.control(flicker(&NOIR_HZ, FlickerMode::Sine, 61.0)).await;
    s.expect_log(LogLevel::Warn, "over the 60 s limit").await;
    s.control(flicker(&NOIR_HZ, FlickerMode::Sine, -1.0)).await;
    s.expect_log(LogLevel::Warn, "must be positive and finite, got -1")
        .await;
    s.control(flicker(&[], FlickerMode::Sine, 1.0)).await;
    s.expect_log(LogLevel::Warn, "no frequencies").await;
    assert!(no_screens(
        &s.p.recv_for(Duration::from_millis(200)).await.unwrap()
    ));

    // A page that never answers the measurement: refused after the timeout, no flicker.
    s.control(flicker(&NOIR_HZ, FlickerMode::Sine, 2.0)).await;
    let ev =
        s.p.recv_until(|m| matches!(m, ServerMessage::MeasureRefresh { .. }))
            .await
            .unwrap();
    let line = s
        .expect_log(LogLevel::Warn, "did not answer measure_refresh")
        .await;
    assert!(line.contains("within 3 s"), "{line}");
    let waited_us = s.server.handle().hub().now_us() - ev.t_server_us;
    eprintln!("refused {waited_us} µs after measure_refresh was sent");
    // Never before the 3 s timeout; the upper bound is liveness (twice the timeout), as a
    // loaded machine delivers the log line late.
    assert!((2_900_000..6_000_000).contains(&waited_us), "{waited_us}");
    assert!(no_screens(
        &s.p.recv_for(Duration::from_millis(200)).await.unwrap()
    ));
    // The refused run is in the log, and the next request may run.
    let runs = s.server.handle().stimulus().log_snapshot().runs;
    let last = runs.iter().last().unwrap();
    assert!(
        matches!(last.outcome, RunOutcome::Refused { .. }),
        "{last:?}"
    );
    assert_eq!(s.server.handle().stimulus().running(), None);
    s.shutdown().await;
}

#[tokio::test]
async fn square_at_144_hz_is_refused_and_sine_is_shown() {
    init_test_logging();
    let mut s = Session::start(TestServer::start().await.unwrap(), true).await;
    s.control(flicker(&NOIR_HZ, FlickerMode::Square, 1.0)).await;
    s.answer_refresh(144.0).await;
    let line = s.expect_log(LogLevel::Warn, "start_flicker refused").await;
    assert!(line.contains("8.57 Hz"), "{line}");
    assert!(line.contains("144.00 Hz"), "{line}");
    // 6 Hz is 24 whole frames at 144 Hz; only the other three are named.
    assert!(!line.contains(" 6 Hz"), "{line}");
    assert!(no_screens(
        &s.p.recv_for(Duration::from_millis(300)).await.unwrap()
    ));

    s.control(flicker(&NOIR_HZ, FlickerMode::Sine, 0.5)).await;
    s.answer_refresh(144.0).await;
    let (ev, seq, screen, at, _) = s.next_screen(Duration::from_secs(3)).await;
    let Screen::Flicker { mode, targets, .. } = screen else {
        panic!("expected a flicker, got {screen:?}");
    };
    assert_eq!(mode, FlickerMode::Sine);
    let hz: Vec<f64> = targets.iter().map(|t| t.freq_hz).collect();
    assert_eq!(hz, NOIR_HZ, "sine shows what was asked");
    let onset = at.unwrap();
    assert!(onset > ev.t_server_us);
    // Half a second later, the blank that ends it, planned for the end.
    let (_, _, screen, end, _) = s.next_screen(Duration::from_secs(2)).await;
    assert_eq!(screen, Screen::Blank);
    assert_eq!(end.unwrap() - onset, 500_000);
    let log = s.server.handle().stimulus().log_snapshot();
    let runs: Vec<_> = log.runs.iter().collect();
    assert!(matches!(runs[0].outcome, RunOutcome::Refused { .. }));
    let record = runs[1].flicker.as_ref().unwrap();
    assert_eq!(record.seq, seq);
    assert_eq!(record.refresh_hz, vec![(s.p_id, 144.0)]);
    s.shutdown().await;
}

#[tokio::test]
async fn square_at_60_hz_shows_whole_frame_frequencies_and_reports_are_recorded() {
    init_test_logging();
    let mut s = Session::start(TestServer::start().await.unwrap(), true).await;
    s.control(flicker(&NOIR_HZ, FlickerMode::Square, 1.0)).await;
    let measure_seq = s.answer_refresh(60.0).await;
    let (ev, seq, screen, at, arrived_us) = s.next_screen(Duration::from_secs(3)).await;
    assert!(seq != measure_seq);
    let Screen::Flicker {
        scene_id,
        mode,
        targets,
        contrast,
    } = screen
    else {
        panic!("expected a flicker, got {screen:?}");
    };
    assert_eq!((scene_id, mode, contrast), (1, FlickerMode::Square, 0.8));
    let want = [6.0, 7.5, 60.0 / 7.0, 10.0];
    for (i, (t, w)) in targets.iter().zip(want).enumerate() {
        assert_eq!(t.object_index as usize, i);
        assert!((t.freq_hz - w).abs() < 1e-9, "target {i}: {} Hz", t.freq_hz);
        assert_eq!(t.phase_rad, 0.0);
    }
    assert_eq!(targets.len(), 4);
    // Sent ahead: planned FLICKER_LEAD_US after the server's clock read and sent before its
    // onset (how far ahead it still is on arrival is the machine's speed: printed).
    let onset = at.unwrap();
    let lead_us = onset - ev.t_server_us;
    eprintln!(
        "flicker onset {lead_us} µs after sending, {} µs after arrival",
        onset - arrived_us
    );
    assert!(
        lead_us > 0 && lead_us <= noir_server::stimulus::FLICKER_LEAD_US,
        "{lead_us}"
    );

    // The page reports: the flicker shown 30 ms late (more than 1.5 periods of 16.7 ms), its
    // frames (one after a missed refresh), a lost scene load, a voided trial.
    s.p.send(ClientMessage::ScreenShown {
        seq,
        frame_index: 100,
        t_shown_server_us: onset + 30_000,
    })
    .await
    .unwrap();
    let line = s
        .expect_log(LogLevel::Warn, &format!("screen #{seq} (flicker)"))
        .await;
    assert!(line.contains("30.0 ms after"), "{line}");
    let frames: Vec<FrameRecord> = (0..3)
        .map(|k| FrameRecord {
            index: 100 + k,
            t_present_server_us: onset + 30_000 + k as i64 * 16_667,
            n_missed_before: u32::from(k == 2),
            intensities: vec![1.0, 1.0, 1.0, 1.0],
        })
        .collect();
    s.p.send(ClientMessage::FrameLog {
        screen_seq: seq,
        frames,
    })
    .await
    .unwrap();
    s.p.send(ClientMessage::SceneLoaded {
        scene_id: 1,
        error: Some("decode failed: bad PNG".into()),
    })
    .await
    .unwrap();
    let line = s.expect_log(LogLevel::Warn, "could not load scene 1").await;
    assert!(line.contains("bad PNG"), "{line}");
    s.p.send(ClientMessage::TrialInvalidated {
        screen_seq: seq,
        reason: "page hidden".into(),
        t_server_us: onset + 200_000,
    })
    .await
    .unwrap();
    let line = s.expect_log(LogLevel::Warn, "invalidated").await;
    assert!(
        line.contains("page hidden") && line.contains("(flicker)"),
        "{line}"
    );

    // The closing blank, planned for the end; shown on time: no warning.
    let (_, blank_seq, screen, end, _) = s.next_screen(Duration::from_secs(2)).await;
    assert_eq!(screen, Screen::Blank);
    assert_eq!(end.unwrap() - onset, 1_000_000);
    s.p.send(ClientMessage::ScreenShown {
        seq: blank_seq,
        frame_index: 160,
        t_shown_server_us: end.unwrap() + 4_000,
    })
    .await
    .unwrap();
    let lines = lines_until(&mut s.exp, "flicker (run 1) done").await;
    // The on-time blank raised no warning (the late flicker did, above).
    assert!(
        !lines.iter().any(|l| l.contains("planned time")),
        "{lines:?}"
    );

    let stimulus = s.server.handle().stimulus();
    let log = stimulus.log_snapshot();
    let run = log.run(1).unwrap();
    assert!(
        matches!(run.outcome, RunOutcome::Completed { .. }),
        "{run:?}"
    );
    let record = run.flicker.as_ref().unwrap();
    let presented: Vec<f64> = record.planned.iter().map(|p| p.presented_hz).collect();
    let requested: Vec<f64> = record.planned.iter().map(|p| p.requested_hz).collect();
    assert_eq!(requested, NOIR_HZ);
    assert!(
        presented
            .iter()
            .zip(want)
            .all(|(p, w)| (p - w).abs() < 1e-9)
    );
    assert_eq!(record.onset_server_us, onset);
    assert_eq!(record.refresh_hz, vec![(s.p_id, 60.0)]);
    let shown: Vec<_> = log.shown.iter().collect();
    assert_eq!(shown.len(), 2);
    assert_eq!(
        (shown[0].kind, shown[0].lateness_us),
        (Some("flicker"), Some(30_000))
    );
    assert_eq!(
        (shown[1].kind, shown[1].lateness_us),
        (Some("blank"), Some(4_000))
    );
    let counts = log.counts_for(seq);
    assert_eq!((counts.n_frames, counts.n_missed), (3, 1));
    assert_eq!(log.frames[&s.p_id].len(), 3);
    assert_eq!(log.scene_loads.len(), 1);
    assert_eq!(log.invalidated.len(), 1);
    assert_eq!(log.refresh.iter().last().unwrap().seq, Some(measure_seq));
    // The measurement is on the page's dashboard row.
    let row = s
        .server
        .handle()
        .hub()
        .snapshot()
        .into_iter()
        .find(|r| r.client_id == s.p_id)
        .unwrap();
    assert_eq!(row.refresh.map(|r| r.refresh_hz), Some(60.0));
    s.shutdown().await;
}

#[tokio::test]
async fn calibration_mi_steps_arrive_ahead_on_the_planned_offsets() {
    init_test_logging();
    let mut s = Session::start(TestServer::start().await.unwrap(), true).await;
    let classes = vec![MiCue::Left, MiCue::Right];
    // Seed 102 draws the shortest rests of the first 500 seeds: the run takes 30.8 s.
    let plan = MiCalibration::new(classes.clone(), 1, 2).plan(102).unwrap();
    s.control(ControlCommand::RunMiCalibration {
        classes,
        n_blocks: 1,
        trials_per_class: 2,
        seed: 102,
    })
    .await;
    let mut got = Vec::new();
    while got.len() < plan.steps.len() {
        // The longest gap between steps is the 5.5 s cue.
        let (ev, seq, screen, at, arrived_us) = s.next_screen(Duration::from_secs(8)).await;
        let at = at.expect("every step is timed");
        assert!(
            arrived_us < at,
            "step {} ({screen:?}) arrived at {arrived_us}, after its time {at}",
            got.len()
        );
        assert!(ev.t_server_us < at);
        // The page shows it on time.
        s.p.send(ClientMessage::ScreenShown {
            seq,
            frame_index: got.len() as u64,
            t_shown_server_us: at + 3_000,
        })
        .await
        .unwrap();
        got.push((seq, screen, at));
    }
    let at0 = got[0].2;
    for (i, ((_, screen, at), step)) in got.iter().zip(&plan.steps).enumerate() {
        assert_eq!(screen, &step.screen, "step {i}");
        assert_eq!(
            at - at0,
            step.offset_us - plan.steps[0].offset_us,
            "step {i}"
        );
    }
    // The run ends at the sequence's end; its trial windows are on the server clock.
    let end_us = at0 + plan.total_us;
    s.expect_log(LogLevel::Info, "MI calibration (run 1) done")
        .await;
    assert!(s.server.handle().hub().now_us() >= end_us);
    let log = s.server.handle().stimulus().log_snapshot();
    let run = log.run(1).unwrap();
    assert!(
        matches!(run.outcome, RunOutcome::Completed { .. }),
        "{run:?}"
    );
    assert_eq!(run.windows.len(), 4);
    let mut labels: Vec<&str> = run.windows.iter().map(|w| w.label.as_str()).collect();
    labels.sort_unstable();
    assert_eq!(
        labels,
        ["left_hand", "left_hand", "right_hand", "right_hand"]
    );
    for (w, planned) in run.windows.iter().zip(&plan.windows) {
        let (cue_seq, cue_screen, cue_at) = got
            .iter()
            .find(|(seq, _, _)| *seq == w.cue_seq)
            .expect("the window's cue was sent");
        assert!(matches!(cue_screen, Screen::Cue { cue } if cue.label() == w.label));
        assert_eq!(*cue_seq, w.cue_seq);
        assert_eq!(w.start_server_us - cue_at, 500_000);
        assert_eq!(w.end_server_us - w.start_server_us, 5_000_000);
        assert_eq!(w.start_server_us - at0, planned.start_offset_us);
        assert_eq!(w.invalidated, None);
    }
    // Every screen_shown was matched, on time.
    assert_eq!(log.shown.len(), plan.steps.len());
    assert!(
        log.shown
            .iter()
            .all(|r| r.lateness_us == Some(3_000) && r.kind.is_some())
    );
    s.shutdown().await;
}

#[tokio::test]
async fn escape_on_the_page_and_stop_end_a_run() {
    init_test_logging();
    let mut s = Session::start(TestServer::start().await.unwrap(), true).await;
    let p_name = format!("client {} (participant)", s.p_id);
    s.control(ControlCommand::RunMiCalibration {
        classes: vec![MiCue::Left, MiCue::Rest],
        n_blocks: 1,
        trials_per_class: 1,
        seed: 3,
    })
    .await;
    let (_, _, screen, _, _) = s.next_screen(Duration::from_secs(2)).await;
    assert_eq!(
        screen,
        Screen::Text {
            text: "Block 1 of 1".into()
        }
    );
    // One run at a time.
    s.control(ControlCommand::RunEmgCalibration).await;
    let line = s
        .expect_log(LogLevel::Warn, "run_emg_calibration refused")
        .await;
    assert!(line.contains("MI calibration (run 1) is running"), "{line}");

    s.p.send(ClientMessage::KeyPressed {
        key: "Escape".into(),
        t_server_us: s.server.handle().hub().now_us(),
    })
    .await
    .unwrap();
    let (_, _, screen, at, _) = s.next_screen(Duration::from_secs(2)).await;
    let Screen::Stopped { reason } = screen else {
        panic!("expected the stopped screen, got {screen:?}");
    };
    assert!(
        reason.contains(&p_name) && reason.contains("Escape"),
        "{reason}"
    );
    assert_eq!(at, None, "a stop shows at once");
    let line = s.expect_log(LogLevel::Warn, "stop (").await;
    assert!(line.contains("MI calibration (run 1) stopped"), "{line}");
    // The Ready step was due to be sent 2.2 s after the start: it never comes.
    let later = s.p.recv_for(Duration::from_millis(2_500)).await.unwrap();
    assert!(no_screens(&later), "{later:?}");
    let log = s.server.handle().stimulus().log_snapshot();
    assert!(
        matches!(&log.run(1).unwrap().outcome, RunOutcome::Stopped { reason, .. } if reason.contains("Escape"))
    );

    // A new run may start, and the experimenter's stop ends it too.
    s.control(ControlCommand::RunEmgCalibration).await;
    let (_, _, screen, _, _) = s.next_screen(Duration::from_secs(2)).await;
    assert_eq!(
        screen,
        Screen::Text {
            text: "Get ready".into()
        }
    );
    s.control(ControlCommand::Stop).await;
    let (_, _, screen, _, _) = s.next_screen(Duration::from_secs(2)).await;
    assert!(
        matches!(&screen, Screen::Stopped { reason } if reason.contains("experimenter")),
        "{screen:?}"
    );
    let later = s.p.recv_for(Duration::from_millis(1_800)).await.unwrap();
    assert!(no_screens(&later), "{later:?}");
    assert_eq!(s.server.handle().stimulus().running(), None);
    s.shutdown().await;
}

#[tokio::test]
async fn cursor_is_shown_moved_and_clamped() {
    init_test_logging();
    let mut s = Session::start(TestServer::start().await.unwrap(), true).await;
    s.control(ControlCommand::MoveCursor {
        dx: 0.1,
        dy: 0.0,
        dz: 0.0,
    })
    .await;
    s.expect_log(LogLevel::Warn, "no cursor is shown").await;
    s.control(ControlCommand::ShowCursor {
        position: CursorPosition {
            x: 0.9,
            y: 1.4,
            z: 0.0,
        },
        axis: CursorAxis::X,
    })
    .await;
    let (_, _, screen, at, _) = s.next_screen(Duration::from_secs(2)).await;
    assert!(at.is_none(), "a cursor shows at once");
    let pos = |x, y, z| CursorPosition { x, y, z };
    assert_eq!(
        screen,
        Screen::Cursor {
            scene_id: 1,
            position: pos(0.9, 1.0, 0.0),
            axis: CursorAxis::X
        }
    );
    // Along x only, and not past the edge.
    s.control(ControlCommand::MoveCursor {
        dx: 0.5,
        dy: -0.5,
        dz: 0.3,
    })
    .await;
    let (_, _, screen, _, _) = s.next_screen(Duration::from_secs(2)).await;
    assert_eq!(
        screen,
        Screen::Cursor {
            scene_id: 1,
            position: pos(1.0, 1.0, 0.0),
            axis: CursorAxis::X
        }
    );
    s.control(ControlCommand::MoveCursor {
        dx: -0.25,
        dy: 0.0,
        dz: 0.0,
    })
    .await;
    let (_, _, screen, _, _) = s.next_screen(Duration::from_secs(2)).await;
    assert!(matches!(screen, Screen::Cursor { position, .. } if (position.x - 0.75).abs() < 1e-12));
    // A page that reloads gets the cursor back.
    let (mut again, _) = WsClient::join(&s.server.ws_url(), Role::Participant, None)
        .await
        .unwrap();
    let ev = again
        .recv_until(|m| matches!(m, ServerMessage::ShowScreen { .. }))
        .await
        .unwrap();
    assert!(matches!(
        ev.msg,
        ServerMessage::ShowScreen {
            screen: Screen::Cursor { .. },
            ..
        }
    ));
    s.shutdown().await;
}

#[tokio::test]
async fn without_a_scene_nothing_needing_one_runs() {
    init_test_logging();
    let server = TestServer::start_with(|c| c.stimulus.startup_scene = "none".into())
        .await
        .unwrap();
    let mut s = Session::start(server, true).await;
    assert!(s.scene.is_none(), "no load_scene without a current scene");
    assert!(s.server.handle().stimulus().current_scene().is_none());
    s.control(ControlCommand::ShowCursor {
        position: CursorPosition {
            x: 0.5,
            y: 0.5,
            z: 0.5,
        },
        axis: CursorAxis::Xy,
    })
    .await;
    let line = s.expect_log(LogLevel::Warn, "show_cursor refused").await;
    assert!(line.contains("no scene is current"), "{line}");
    s.control(flicker(&NOIR_HZ, FlickerMode::Sine, 1.0)).await;
    let line = s.expect_log(LogLevel::Warn, "start_flicker refused").await;
    assert!(line.contains("no scene is current"), "{line}");
    assert!(no_screens(
        &s.p.recv_for(Duration::from_millis(200)).await.unwrap()
    ));
    let r = http_get(s.server.addr(), "/scenes/1.png").await.unwrap();
    assert_eq!(r.status, 404);
    s.shutdown().await;
}

#[tokio::test]
async fn the_scene_image_and_masks_match() {
    init_test_logging();
    let s = Session::start(TestServer::start().await.unwrap(), false).await;
    let scene = s.scene.clone().unwrap();
    assert_eq!(scene.image_url, "/scenes/1.png");
    assert_eq!((scene.width_px, scene.height_px), (640, 480));
    assert_eq!(scene.objects.len(), 4);
    scene.validate().unwrap();

    let r = http_get(s.server.addr(), &scene.image_url).await.unwrap();
    assert_eq!(r.status, 200);
    assert_eq!(r.header("content-type"), Some("image/png"));
    assert_eq!(
        r.header("cross-origin-embedder-policy"),
        Some("require-corp")
    );
    assert_eq!(r.header("cross-origin-opener-policy"), Some("same-origin"));
    let mut decoder = png::Decoder::new(std::io::Cursor::new(r.body));
    decoder.set_transformations(png::Transformations::normalize_to_color8());
    let mut reader = decoder.read_info().unwrap();
    let mut rgb = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut rgb).unwrap();
    assert_eq!((info.width, info.height), (640, 480));
    assert_eq!(info.color_type, png::ColorType::Rgb);

    // Masks: each nonzero, no two overlapping, and each on pixels unlike the table's.
    let n = 640 * 480;
    let mut labels = vec![0u8; n];
    for (k, o) in scene.objects.iter().enumerate() {
        assert!(o.mask.area_px() > 0, "{}", o.object_id);
        let mut own = vec![0u8; n];
        o.mask.paint(&mut own, 1).unwrap();
        for (l, &mine) in labels.iter_mut().zip(&own) {
            if mine == 1 {
                assert_eq!(*l, 0, "{} overlaps object {}", o.object_id, *l);
                *l = k as u8 + 1;
            }
        }
    }
    let mean = |label: u8| {
        let (mut sum, mut count) = ([0.0f64; 3], 0.0);
        for (i, _) in labels.iter().enumerate().filter(|(_, l)| **l == label) {
            for (c, total) in sum.iter_mut().enumerate() {
                *total += f64::from(rgb[i * 3 + c]);
            }
            count += 1.0;
        }
        sum.map(|v| v / count)
    };
    let table = mean(0);
    for (k, o) in scene.objects.iter().enumerate() {
        let m = mean(k as u8 + 1);
        let d = (0..3)
            .map(|c| (m[c] - table[c]).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(
            d > 60.0,
            "{} looks like the table: {m:?} vs {table:?}",
            o.object_id
        );
    }

    for missing in ["/scenes/2.png", "/scenes/kettle.png"] {
        let r = http_get(s.server.addr(), missing).await.unwrap();
        assert_eq!(r.status, 404, "{missing}");
        let body = String::from_utf8(r.body).unwrap();
        assert!(body.contains("no scene"), "{body}");
    }
    s.shutdown().await;
}

#[test]
fn a_bad_colour_in_the_config_names_the_key() {
    let e = noir_server::Config::load(
        None,
        [("NOIR_STIMULUS__BACKGROUND".to_owned(), "#00ff0".to_owned())],
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("`stimulus.background`") && e.contains("#00ff0"),
        "{e}"
    );
}

#[tokio::test]
async fn a_flicker_ended_early_shows_its_blank_then_and_says_so() {
    init_test_logging();
    let mut s = Session::start(TestServer::start().await.unwrap(), true).await;
    let stimulus = std::sync::Arc::clone(s.server.handle().stimulus());
    let run_id = stimulus
        .start_flicker(
            "e2e",
            Some(vec![2, 0]),
            vec![6.0, 10.0],
            FlickerMode::Square,
            8.0,
        )
        .unwrap();
    // While its refresh is measured there is no flicker to end.
    let line = stimulus.end_flicker_early(run_id, "too soon").unwrap_err();
    assert!(line.contains("shows no flicker yet"), "{line}");
    s.answer_refresh(60.0).await;
    let (_, _, screen, onset, _) = s.next_screen(Duration::from_secs(3)).await;
    assert!(matches!(screen, Screen::Flicker { .. }), "{screen:?}");
    let onset = onset.unwrap();
    tokio::time::sleep(Duration::from_millis(1_200)).await;

    let asked = s.server.handle().hub().now_us();
    let end = stimulus
        .end_flicker_early(run_id, "dynamic stopping: target 1")
        .unwrap();
    assert!(
        (asked..=asked + 150_000).contains(&end),
        "ends at {end}, asked at {asked}"
    );
    // Asking again keeps that end.
    assert_eq!(stimulus.end_flicker_early(run_id, "again"), Ok(end));
    let (_, _, screen, at, _) = s.next_screen(Duration::from_secs(1)).await;
    assert_eq!((screen, at), (Screen::Blank, Some(end)));
    let line = s.expect_log(LogLevel::Info, "ends early").await;
    assert!(line.contains("dynamic stopping: target 1"), "{line}");
    // wait_run returns at the early end, not the planned one 8 s after onset.
    let record = tokio::time::timeout(Duration::from_secs(2), stimulus.wait_run(run_id))
        .await
        .expect("wait_run still waits")
        .unwrap();
    let done_at = s.server.handle().hub().now_us();
    assert!(
        done_at < onset + 3_000_000,
        "done {} µs after onset",
        done_at - onset
    );
    assert!(
        matches!(record.outcome, RunOutcome::Completed { at_server_us } if at_server_us >= end)
    );
    let flicker = record.flicker.unwrap();
    assert_eq!(flicker.end_server_us, end);
    let early = flicker.ended_early.unwrap();
    assert_eq!(early.planned_end_server_us, onset + 8_000_000);
    assert!((asked..end).contains(&early.asked_server_us), "{early:?}");
    assert_eq!(early.reason, "dynamic stopping: target 1");
    let blank = record.steps.iter().find(|st| st.kind == "blank").unwrap();
    assert_eq!((blank.at_server_us, blank.offset_us), (end, end - onset));
    // Nothing more is shown, and the ended run cannot be ended again.
    let later = s.p.recv_for(Duration::from_millis(500)).await.unwrap();
    assert!(no_screens(&later), "{later:?}");
    let line = stimulus.end_flicker_early(run_id, "late").unwrap_err();
    assert!(line.contains("is not running"), "{line}");
    s.shutdown().await;
}
