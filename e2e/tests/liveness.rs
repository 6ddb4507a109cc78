//! Liveness is measured, not assumed: over real sockets against the real server, a participant
//! socket that goes silent (half-open) is dropped and counts as lost; the participant role
//! belongs to the page opened with the participant URL (its pairing code); a second participant
//! page cannot stop runs.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)] // test code

use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use noir_e2e::{TEST_PAIR_CODE, TEST_TOKEN, TestServer, WsClient, init_test_logging};
use noir_protocol::stimulus::MiCue;
use noir_protocol::{
    ClientEnvelope, ClientMessage, ConnectionState, ControlCommand, ErrorCode, LogLevel, Role,
    ServerMessage,
};
use tokio_tungstenite::tungstenite::Message;

/// A bound no healthy run comes near (the timeout is 3 s), loose enough for two loaded cores.
const DROPPED_WITHIN: Duration = Duration::from_secs(10);

#[tokio::test]
async fn a_half_open_participant_socket_is_dropped_and_counts_as_lost() {
    init_test_logging();
    let server = TestServer::start().await.unwrap();
    let url = server.ws_url();
    let hub = std::sync::Arc::clone(server.handle().hub());
    let (mut exp, _) = WsClient::join(&url, Role::Experimenter, Some(TEST_TOKEN))
        .await
        .unwrap();

    // A participant that does the handshake and the hello, then neither reads nor answers
    // again: the socket stays open (nothing closes it), as behind a proxy that stopped
    // forwarding or a laptop gone to sleep.
    let (mut silent, _) = tokio_tungstenite::connect_async(&url).await.unwrap();
    let hello = ClientEnvelope::new(ClientMessage::Hello {
        role: Role::Participant,
        token: Some(TEST_PAIR_CODE.into()),
        client_name: "goes silent".into(),
    });
    silent
        .send(Message::text(serde_json::to_string(&hello).unwrap()))
        .await
        .unwrap();
    let client_id = loop {
        let frame = tokio::time::timeout(Duration::from_secs(5), silent.next())
            .await
            .unwrap()
            .unwrap()
            .unwrap();
        if let Message::Text(t) = frame
            && let ServerMessage::Welcome { client_id, .. } =
                noir_protocol::decode_server(t.as_str()).unwrap().msg
        {
            break client_id;
        }
    };
    let silent_from = Instant::now();
    assert_eq!(hub.presenter(), Some(client_id));

    // The experimenter's dashboard (whose client answers pings) hears that it is lost.
    let line = exp
        .recv_until_within(DROPPED_WITHIN, |m| {
            matches!(m, ServerMessage::Log { level: LogLevel::Warn, text, .. }
                if text.contains("closed as half-open"))
        })
        .await
        .unwrap();
    let took = silent_from.elapsed();
    eprintln!("half-open participant dropped {took:?} after its last frame");
    let ServerMessage::Log { text, .. } = line.msg else {
        unreachable!()
    };
    assert!(
        text.contains(&format!("client {client_id} (participant)")),
        "{text}"
    );
    // Not before the timeout: three pings went unanswered first.
    assert!(took >= noir_server::ws::LIVENESS_TIMEOUT, "{took:?}");
    // Gone exactly as a closed page is: no presenter (the session's loss check sees it), no
    // participant, its row disconnected.
    assert_eq!(hub.presenter(), None);
    assert!(hub.participant_ids().is_empty());
    let row = exp
        .recv_until_within(DROPPED_WITHIN, |m| {
            matches!(m, ServerMessage::Dashboard { clients }
                if clients.iter().any(|c| c.client_id == client_id
                    && c.state == ConnectionState::Disconnected))
        })
        .await;
    assert!(row.is_ok(), "the dashboard never showed it disconnected");
    // The experimenter, who answered the pings meanwhile, is still connected.
    exp.ping(1).await.unwrap();
    drop(silent);
    server.shutdown().await.unwrap();
}

#[tokio::test]
async fn the_participant_role_needs_the_pairing_code_of_the_participant_url() {
    init_test_logging();
    let server = TestServer::start().await.unwrap();
    let url = server.ws_url();
    let page_url = server.handle().participant_url();
    assert!(
        page_url.ends_with(&format!("/participant#pair={TEST_PAIR_CODE}")),
        "{page_url}"
    );
    for code in [None, Some("e2e-pair-9999".to_owned())] {
        let mut c = WsClient::connect(&url).await.unwrap();
        c.send(ClientMessage::Hello {
            role: Role::Participant,
            token: code.clone(),
            client_name: "unpaired".into(),
        })
        .await
        .unwrap();
        let refusal = c.recv().await.unwrap();
        assert!(
            matches!(&refusal.msg, ServerMessage::Error { code: ErrorCode::Unauthorized, message }
                if message.contains("pairing code")),
            "{code:?}: {refusal:?}"
        );
        assert_eq!(c.recv_close().await.unwrap(), Some(1008), "{code:?}");
    }
    assert!(server.handle().hub().participant_ids().is_empty());
    // With the code, the page joins and presents.
    let (_page, welcome) = WsClient::join(&url, Role::Participant, None).await.unwrap();
    let ServerMessage::Welcome { client_id, .. } = welcome.msg else {
        unreachable!()
    };
    assert_eq!(server.handle().hub().presenter(), Some(client_id));
    server.shutdown().await.unwrap();
}

#[tokio::test]
async fn pairing_off_takes_any_participant_hello() {
    let server = TestServer::start_with(|c| c.server.participant_pairing = false)
        .await
        .unwrap();
    assert!(server.handle().participant_url().ends_with("/participant"));
    let mut c = WsClient::connect(&server.ws_url()).await.unwrap();
    c.send(ClientMessage::Hello {
        role: Role::Participant,
        token: None,
        client_name: "local dev".into(),
    })
    .await
    .unwrap();
    c.recv_until(|m| matches!(m, ServerMessage::Welcome { .. }))
        .await
        .unwrap();
    server.shutdown().await.unwrap();
}

#[tokio::test]
async fn a_second_participant_page_cannot_stop_a_run() {
    init_test_logging();
    let server = TestServer::start().await.unwrap();
    let url = server.ws_url();
    let (mut exp, _) = WsClient::join(&url, Role::Experimenter, Some(TEST_TOKEN))
        .await
        .unwrap();
    exp.control(ControlCommand::AcknowledgePhotosensitivity)
        .await
        .unwrap();
    exp.expect_log(LogLevel::Info, "photosensitivity acknowledged")
        .await;
    let (mut first, _) = WsClient::join(&url, Role::Participant, None).await.unwrap();
    let (mut second, welcome) = WsClient::join(&url, Role::Participant, None).await.unwrap();
    let ServerMessage::Welcome {
        client_id: second_id,
        ..
    } = welcome.msg
    else {
        unreachable!()
    };
    let line = exp
        .expect_log(LogLevel::Warn, "a second participant page")
        .await;
    assert!(line.contains(&format!("client {second_id}")), "{line}");

    exp.control(ControlCommand::RunMiCalibration {
        classes: vec![MiCue::Left, MiCue::Rest],
        n_blocks: 1,
        trials_per_class: 1,
        seed: 3,
    })
    .await
    .unwrap();
    // The run's first step (timed; the screen shown on joining is not).
    second
        .recv_until(|m| {
            matches!(
                m,
                ServerMessage::ShowScreen {
                    at_server_us: Some(_),
                    ..
                }
            )
        })
        .await
        .unwrap();
    let stimulus = std::sync::Arc::clone(server.handle().stimulus());
    assert!(stimulus.running().is_some());
    let now_us = server.handle().hub().now_us();
    second
        .send(ClientMessage::KeyPressed {
            key: "Escape".into(),
            t_server_us: now_us,
        })
        .await
        .unwrap();
    let refusal = second
        .recv_until(|m| matches!(m, ServerMessage::Error { .. }))
        .await
        .unwrap();
    assert!(
        matches!(&refusal.msg, ServerMessage::Error { code: ErrorCode::NotPresenting, message }
            if message.contains("Escape ignored")),
        "{refusal:?}"
    );
    let line = exp.expect_log(LogLevel::Warn, "refused a frame").await;
    assert!(line.contains("Escape ignored"), "{line}");
    assert!(
        stimulus.running().is_some(),
        "a second page stopped the run"
    );
    // The presenting page's Escape is the participant's stop.
    first
        .send(ClientMessage::KeyPressed {
            key: "Escape".into(),
            t_server_us: server.handle().hub().now_us(),
        })
        .await
        .unwrap();
    exp.expect_log(LogLevel::Warn, "stop (").await;
    assert_eq!(stimulus.running(), None);
    server.shutdown().await.unwrap();
}
