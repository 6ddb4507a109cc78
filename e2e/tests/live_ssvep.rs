//! The simulated participant inside the real server sees the flicker *as the page presented
//! it*: a websocket client plays the participant page through a 2-target square flicker (7.5
//! and 10 Hz at 60 Hz) and sends its honest frame log; the simulator looks at one target; the
//! EEG the server's ring holds over the flicker, decoded with NOIR's CCA, ranks that target's
//! frequency first. Then it looks at the other target, and the ranking follows.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)] // test code

use std::time::{Duration, Instant};

use noir_e2e::{TEST_TOKEN, TestServer, WsClient, init_test_logging, play_flicker};
use noir_protocol::stimulus::FlickerMode;
use noir_protocol::{ClientMessage, ControlCommand, LogLevel, Role, ServerMessage};
use noir_server::acquisition::frames::TargetRef;
use noir_server::acquisition::sim::LiveIntent;
use noir_server::config::LookAt;
use noir_server::live::noir_decode::{CcaConfig, CcaPlan, channels};

const FREQS_HZ: [f64; 2] = [7.5, 10.0];
const FLICKER_S: f64 = 4.0;
/// The window decoded: from half a second after onset (past the visual latency and the onset
/// response) for 3 s, inside the 4 s flicker.
const OFFSET_S: f64 = 0.5;
const WINDOW_S: f64 = 3.0;

async fn control(exp: &mut WsClient, command: ControlCommand) {
    exp.send(ClientMessage::Control { command }).await.unwrap();
}

#[tokio::test]
async fn the_simulated_eeg_follows_the_flicker_the_page_presented() {
    init_test_logging();
    // The default SNR (4 µV): the test asserts what a real session would get.
    let server = TestServer::start_with(|c| c.sim.look_at = LookAt::Target(1))
        .await
        .unwrap();
    let live = std::sync::Arc::clone(server.handle().live());
    assert_eq!(
        live.sim_intent().and_then(|i| i.look_at_target),
        Some(TargetRef::Index(1)),
        "the config's look_at"
    );
    let url = server.ws_url();
    let (mut exp, _) = WsClient::join(&url, Role::Experimenter, Some(TEST_TOKEN))
        .await
        .unwrap();
    control(&mut exp, ControlCommand::AcknowledgePhotosensitivity).await;
    exp.recv_until(
        |m| matches!(m, ServerMessage::Log { text, .. } if text.contains("acknowledged")),
    )
    .await
    .unwrap();
    let (mut page, _) = WsClient::join(&url, Role::Participant, None).await.unwrap();

    let info = live.eeg().info().expect("the simulator opens at once");
    let occipital = channels::pick_any(&info.ch_names, channels::OCCIPITAL).unwrap();
    let n_samples = (WINDOW_S * info.sfreq_hz).round() as usize;
    let plan = CcaPlan::new(
        CcaConfig {
            freqs_hz: FREQS_HZ.to_vec(),
            n_harmonics: 2,
            sfreq_hz: info.sfreq_hz,
            line_hz: Some(50.0),
            notch_q: 30.0,
        },
        n_samples,
    )
    .unwrap();

    let decode = |start_us: i64| {
        let window = live.eeg().window(start_us, WINDOW_S).unwrap();
        let n = window.n_samples();
        assert_eq!(n, n_samples);
        let picked: Vec<f64> = occipital
            .iter()
            .flat_map(|&c| window.data[c * n..(c + 1) * n].iter().copied())
            .collect();
        plan.correlations(&picked, occipital.len()).unwrap()
    };
    // Before any flicker the page presents nothing flickering: no SSVEP drive, whatever the
    // simulator is told to look at.
    let rest_start_us = loop {
        match live.eeg().span_us() {
            Some((oldest, _)) => break oldest,
            None => tokio::time::sleep(Duration::from_millis(50)).await,
        }
    };
    while live
        .eeg()
        .span_us()
        .is_none_or(|(_, newest)| newest < rest_start_us + (WINDOW_S * 1e6) as i64)
    {
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let rest = decode(rest_start_us);
    eprintln!(
        "at rest (nothing flickering): CCA rho 7.5 Hz {:.3}, 10 Hz {:.3}",
        rest[0], rest[1]
    );

    for (target, want) in [(1usize, 1usize), (0, 0)] {
        live.set_sim_intent(LiveIntent {
            look_at_target: Some(TargetRef::Index(target)),
            ..LiveIntent::default()
        });
        let t0 = Instant::now();
        control(
            &mut exp,
            ControlCommand::StartFlicker {
                freqs_hz: FREQS_HZ.to_vec(),
                mode: FlickerMode::Square,
                duration_s: FLICKER_S,
            },
        )
        .await;
        let played = play_flicker(&mut page, 60.0, FLICKER_S).await.unwrap();
        assert_eq!(played.targets.len(), 2);
        assert!((played.targets[1].freq_hz - 10.0).abs() < 1e-9);
        let start_us = played.onset_us + (OFFSET_S * 1e6) as i64;
        let end_us = start_us + (WINDOW_S * 1e6) as i64;
        // The ring fills at real time (plus the simulator's wait for the frame log); a liveness
        // bound, as a loaded machine delays the frame log.
        let deadline = Instant::now() + Duration::from_secs(30);
        while live
            .eeg()
            .span_us()
            .is_none_or(|(_, newest)| newest < end_us)
        {
            assert!(
                Instant::now() < deadline,
                "the ring never reached t={end_us} µs"
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        let rho = decode(start_us);
        eprintln!(
            "looking at target {target} ({} Hz): CCA rho 7.5 Hz {:.3}, 10 Hz {:.3}; {} frames \
             sent; {:.1} s",
            FREQS_HZ[target],
            rho[0],
            rho[1],
            played.frames.len(),
            t0.elapsed().as_secs_f64()
        );
        let other = 1 - want;
        assert!(
            rho[want] > rho[other],
            "looking at {} Hz, CCA gave {rho:?}",
            FREQS_HZ[target]
        );
        // Far above what the same frequency gets at rest: the drive is the presented flicker.
        assert!(
            rho[want] > rest[want] + 0.15,
            "looking at {} Hz: rho {:.3} during the flicker, {:.3} at rest",
            FREQS_HZ[target],
            rho[want],
            rest[want]
        );
        exp.recv_until_within(Duration::from_secs(3), |m| {
            matches!(m, ServerMessage::Log { level: LogLevel::Info, text, .. } if text.contains("done"))
        })
        .await
        .unwrap();
        // The server decodes every completed flicker itself and says so on the dashboard.
        let decoded = exp
            .recv_until_within(
                Duration::from_secs(5),
                |m| matches!(m, ServerMessage::Log { text, .. } if text.starts_with("SSVEP")),
            )
            .await
            .unwrap();
        let ServerMessage::Log { level, text, .. } = decoded.msg else {
            unreachable!()
        };
        eprintln!("dashboard: {text}");
        assert_eq!(level, LogLevel::Info, "{text}");
        assert!(
            text.contains(&format!("target {want} ("))
                && text.find(&format!("target {want} (")) < text.find("first"),
            "the server's own decoder ranked another target first: {text}"
        );
    }
    // The stream was healthy throughout: no gap, jump or NaN.
    let events = live.eeg().events_since(0);
    assert!(
        events
            .iter()
            .all(|e| matches!(e.event, noir_server::live::LiveEvent::Opened { .. })),
        "{events:?}"
    );
    drop((exp, page));
    server.shutdown().await.unwrap();
}
