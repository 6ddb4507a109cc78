//! Every bad-input rule, over a real socket against the real server: the offending frame gets a
//! typed error on that socket, the connection and the session carry on, the dashboard hears of it.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)] // test code

use noir_e2e::{TEST_PAIR_CODE, TEST_TOKEN, TestServer, WsClient, init_test_logging};
use noir_protocol::{
    ClientMessage, ControlCommand, ErrorCode, LogLevel, MAX_MESSAGE_BYTES, Role, ServerMessage,
};
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;

async fn expect_error(c: &mut WsClient, code: ErrorCode) -> String {
    let event = c
        .recv_until(|m| matches!(m, ServerMessage::Error { .. }))
        .await
        .unwrap();
    match event.msg {
        ServerMessage::Error { code: got, message } => {
            assert_eq!(got, code, "{message}");
            message
        }
        _ => unreachable!(),
    }
}

#[tokio::test]
async fn bad_frames_get_an_error_and_the_connection_survives() {
    init_test_logging();
    let server = TestServer::start().await.unwrap();
    let url = server.ws_url();
    let (mut exp, _) = WsClient::join(&url, Role::Experimenter, Some(TEST_TOKEN))
        .await
        .unwrap();
    let (mut p, _) = WsClient::join(&url, Role::Participant, None).await.unwrap();

    p.send_text("{\"v\":2,\n\"type\": clock_ping}".into())
        .await
        .unwrap();
    let m = expect_error(&mut p, ErrorCode::Malformed).await;
    assert!(m.contains("line 2, column 9"), "{m}");
    p.ping(1).await.unwrap();

    p.send_text("[1, 2, 3]".into()).await.unwrap();
    let m = expect_error(&mut p, ErrorCode::Malformed).await;
    assert!(m.contains("an array"), "{m}");

    let big = format!(
        r#"{{"v":2,"type":"clock_ping","pad":"{}"}}"#,
        "x".repeat(MAX_MESSAGE_BYTES)
    );
    p.send_text(big).await.unwrap();
    let m = expect_error(&mut p, ErrorCode::Oversized).await;
    assert!(m.contains("1048576"), "{m}");
    p.ping(2).await.unwrap();

    p.send_text(r#"{"v":2,"type":"self_destruct"}"#.into())
        .await
        .unwrap();
    let m = expect_error(&mut p, ErrorCode::UnknownType).await;
    assert!(m.contains("self_destruct"), "{m}");

    p.send_text(r#"{"v":2,"type":"clock_ping","seq":"x","t_client_tx_us":1}"#.into())
        .await
        .unwrap();
    let m = expect_error(&mut p, ErrorCode::InvalidMessage).await;
    assert!(m.contains("clock_ping"), "{m}");

    p.send_text(r#"{"v":99,"type":"clock_ping","seq":1,"t_client_tx_us":1}"#.into())
        .await
        .unwrap();
    expect_error(&mut p, ErrorCode::UnsupportedVersion).await;

    p.send_raw(Message::binary(vec![1u8, 2, 3])).await.unwrap();
    expect_error(&mut p, ErrorCode::BinaryUnsupported).await;

    p.send(ClientMessage::Hello {
        role: Role::Participant,
        token: None,
        client_name: "again".into(),
    })
    .await
    .unwrap();
    expect_error(&mut p, ErrorCode::AlreadyJoined).await;

    // A participant may not control the session.
    p.send(ClientMessage::Control {
        command: ControlCommand::SetParticipantStatus {
            text: "hijack".into(),
        },
    })
    .await
    .unwrap();
    expect_error(&mut p, ErrorCode::PermissionDenied).await;
    p.ping(3).await.unwrap();

    // The session survived: the experimenter still controls it and the participant obeys.
    exp.send(ClientMessage::Control {
        command: ControlCommand::SetParticipantStatus {
            text: "Relax".into(),
        },
    })
    .await
    .unwrap();
    let shown = p
        .recv_until(|m| matches!(m, ServerMessage::ShowStatus { .. }))
        .await
        .unwrap();
    assert!(matches!(shown.msg, ServerMessage::ShowStatus { ref text, .. } if text == "Relax"));

    // And the dashboard log pane heard about the refusals.
    let warn = exp
        .recv_until(|m| matches!(m, ServerMessage::Log { level: LogLevel::Warn, text, .. } if text.contains("permission") || text.contains("control")))
        .await
        .unwrap();
    assert!(matches!(warn.msg, ServerMessage::Log { .. }));

    // A dashboard opened later still sees what happened before, stamped when it happened.
    let (mut late, welcome) = WsClient::join(&url, Role::Experimenter, Some(TEST_TOKEN))
        .await
        .unwrap();
    let earlier = late
        .recv_until(|m| matches!(m, ServerMessage::Log { text, .. } if text.contains("unknown message type")))
        .await
        .unwrap();
    let ServerMessage::Log { t_logged_us, .. } = earlier.msg else {
        unreachable!()
    };
    assert!(
        t_logged_us < welcome.t_server_us,
        "{t_logged_us} vs {}",
        welcome.t_server_us
    );
    server.shutdown().await.unwrap();
}

#[tokio::test]
async fn messages_before_hello_are_refused_but_hello_still_works() {
    let server = TestServer::start().await.unwrap();
    let mut c = WsClient::connect(&server.ws_url()).await.unwrap();
    c.send(ClientMessage::ClockPing {
        seq: 1,
        t_client_tx_us: 0,
    })
    .await
    .unwrap();
    let m = expect_error(&mut c, ErrorCode::NotJoined).await;
    assert!(m.contains("clock_ping"), "{m}");
    c.send(ClientMessage::Hello {
        role: Role::Participant,
        token: Some(TEST_PAIR_CODE.into()),
        client_name: "late".into(),
    })
    .await
    .unwrap();
    c.recv_until(|m| matches!(m, ServerMessage::Welcome { .. }))
        .await
        .unwrap();
    server.shutdown().await.unwrap();
}

#[tokio::test]
async fn experimenter_needs_the_token() {
    let server = TestServer::start().await.unwrap();
    for token in [None, Some("wrong-token-0123456789")] {
        let mut c = WsClient::connect(&server.ws_url()).await.unwrap();
        c.send(ClientMessage::Hello {
            role: Role::Experimenter,
            token: token.map(str::to_owned),
            client_name: "intruder".into(),
        })
        .await
        .unwrap();
        expect_error(&mut c, ErrorCode::Unauthorized).await;
        assert_eq!(c.recv_close().await.unwrap(), Some(1008));
    }
    // Nobody joined.
    assert!(server.handle().hub().snapshot().is_empty());
    WsClient::join(&server.ws_url(), Role::Experimenter, Some(TEST_TOKEN))
        .await
        .unwrap();
    server.shutdown().await.unwrap();
}

#[tokio::test]
async fn foreign_origins_are_refused_own_origin_accepted() {
    let server = TestServer::start().await.unwrap();
    let mut req = server.ws_url().into_client_request().unwrap();
    req.headers_mut()
        .insert("origin", "http://evil.example".parse().unwrap());
    let err = tokio_tungstenite::connect_async(req).await.unwrap_err();
    match err {
        tokio_tungstenite::tungstenite::Error::Http(resp) => assert_eq!(resp.status(), 403),
        other => panic!("expected an HTTP 403, got {other}"),
    }
    let own = format!("http://127.0.0.1:{}", server.addr().port());
    let mut req = server.ws_url().into_client_request().unwrap();
    req.headers_mut().insert("origin", own.parse().unwrap());
    tokio_tungstenite::connect_async(req).await.unwrap();
    server.shutdown().await.unwrap();
}

#[tokio::test]
async fn clock_pong_stamps_are_ordered_and_on_the_server_clock() {
    let server = TestServer::start().await.unwrap();
    let (mut c, welcome) = WsClient::join(&server.ws_url(), Role::Participant, None)
        .await
        .unwrap();
    let mut last = welcome.t_server_us;
    for seq in 0..20 {
        let before = server.handle().hub().now_us();
        let pong = c.ping(seq).await.unwrap();
        let after = server.handle().hub().now_us();
        let ServerMessage::ClockPong {
            t_server_rx_us,
            t_server_tx_us,
            ..
        } = pong.msg
        else {
            unreachable!()
        };
        assert!(
            before <= t_server_rx_us && t_server_rx_us <= t_server_tx_us && t_server_tx_us <= after
        );
        assert_eq!(t_server_tx_us, pong.t_server_us);
        assert!(pong.t_server_us >= last);
        last = pong.t_server_us;
    }
    server.shutdown().await.unwrap();
}

#[tokio::test]
async fn shutdown_says_goodbye_and_closes() {
    let server = TestServer::start().await.unwrap();
    let url = server.ws_url();
    let (mut p, _) = WsClient::join(&url, Role::Participant, None).await.unwrap();
    let (mut e, _) = WsClient::join(&url, Role::Experimenter, Some(TEST_TOKEN))
        .await
        .unwrap();
    let stopping = tokio::spawn(server.shutdown());
    for c in [&mut p, &mut e] {
        c.recv_until(|m| matches!(m, ServerMessage::Goodbye { .. }))
            .await
            .unwrap();
        assert_eq!(c.recv_close().await.unwrap(), Some(1001));
    }
    stopping.await.unwrap().unwrap();
}

#[tokio::test]
async fn status_endpoint_and_pages_are_served_with_isolation_headers() {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let server = TestServer::start().await.unwrap();
    let (_p, _) = WsClient::join(&server.ws_url(), Role::Participant, None)
        .await
        .unwrap();
    let get = |path: &'static str| {
        let addr = server.addr();
        async move {
            let mut tcp = tokio::net::TcpStream::connect(addr).await.unwrap();
            let req = format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n");
            tcp.write_all(req.as_bytes()).await.unwrap();
            let mut resp = String::new();
            tcp.read_to_string(&mut resp).await.unwrap();
            resp
        }
    };
    let status = get("/api/status").await;
    assert!(status.starts_with("HTTP/1.1 200"), "{status}");
    let body: serde_json::Value =
        serde_json::from_str(status.split("\r\n\r\n").nth(1).unwrap()).unwrap();
    assert_eq!(body["n_clients"], 1);
    assert_eq!(body["protocol_version"], noir_protocol::PROTOCOL_VERSION);
    for page in ["/", "/participant", "/experimenter"] {
        let resp = get(page).await.to_ascii_lowercase();
        assert!(resp.starts_with("http/1.1 200"), "{page}: {resp}");
        assert!(
            resp.contains("cross-origin-opener-policy: same-origin"),
            "{page}"
        );
        assert!(
            resp.contains("cross-origin-embedder-policy: require-corp"),
            "{page}"
        );
        assert!(
            resp.contains("/pkg/noir_frontend.js"),
            "{page} is not the app page"
        );
    }
    assert!(get("/nonexistent").await.starts_with("HTTP/1.1 404"));
    server.shutdown().await.unwrap();
}

#[tokio::test]
async fn connections_beyond_the_cap_are_refused_and_a_freed_slot_is_taken_again() {
    let server = TestServer::start().await.unwrap();
    let url = server.ws_url();
    let mut open = Vec::new();
    for _ in 0..noir_server::ws::MAX_CONNECTIONS {
        open.push(WsClient::connect(&url).await.unwrap());
    }
    let refused = tokio_tungstenite::connect_async(url.as_str()).await;
    match refused {
        Err(tokio_tungstenite::tungstenite::Error::Http(response)) => {
            assert_eq!(response.status(), 503);
        }
        other => panic!(
            "the connection over the cap was not refused: {:?}",
            other.map(|_| ())
        ),
    }
    // One closes: its slot is free once its task has ended.
    drop(open.pop());
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    loop {
        match WsClient::connect(&url).await {
            Ok(c) => {
                open.push(c);
                break;
            }
            Err(e) => {
                assert!(std::time::Instant::now() < deadline, "no slot freed: {e:#}");
                tokio::time::sleep(std::time::Duration::from_millis(50)).await;
            }
        }
    }
    drop(open);
    server.shutdown().await.unwrap();
}
