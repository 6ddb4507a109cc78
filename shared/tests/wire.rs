//! Pins the wire shape of every message kind. A failing snapshot means peers built from an older
//! commit may no longer understand this one: accept it (`cargo insta accept`) only together with a
//! protocol version bump or a deliberate, compatible change.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)] // test code

use noir_protocol::clock::ClockEstimate;
use noir_protocol::stimulus::*;
use noir_protocol::*;

fn estimate() -> ClockEstimate {
    ClockEstimate {
        offset_us: -1_234_567,
        rtt_us: 420,
        uncertainty_us: 311,
        n_samples: 12,
    }
}

fn renderer() -> RendererInfo {
    RendererInfo {
        backend: "webgl2".into(),
        adapter: "ANGLE (Google, SwiftShader)".into(),
        width_px: 1280,
        height_px: 720,
        device_pixel_ratio: 1.0,
    }
}

fn frames() -> FrameStats {
    FrameStats {
        first_frame: 600,
        n_frames: 60,
        n_late: 1,
        t_first_server_us: 10_000_000,
        t_last_server_us: 10_983_333,
        median_interval_us: 16_667,
        max_interval_us: 33_334,
    }
}

fn refresh() -> RefreshReport {
    RefreshReport {
        refresh_hz: 60.0,
        period_us: 16_666.7,
        n_intervals: 59,
        n_dropped: 1,
        jitter_us: 40.0,
    }
}

fn scene() -> SceneInfo {
    SceneInfo {
        scene_id: 2,
        image_url: "/scenes/2.png".into(),
        width_px: 4,
        height_px: 2,
        objects: vec![SceneObject {
            object_id: "mug_1".into(),
            label: "mug".into(),
            mask: Rle {
                width_px: 4,
                height_px: 2,
                runs: vec![1, 2, 5],
            },
        }],
    }
}

fn screens() -> Vec<Screen> {
    vec![
        Screen::Blank,
        Screen::Fixation,
        Screen::Ready,
        Screen::Cue { cue: MiCue::Legs },
        Screen::Text {
            text: "Clench".into(),
        },
        Screen::Options {
            instruction: "Imagine the movement for the skill you want".into(),
            options: vec![CueOption {
                cue: MiCue::Left,
                label: "Pick".into(),
            }],
        },
        Screen::Countdown {
            text: "Clench if incorrect".into(),
            from_s: 3,
        },
        Screen::Flicker {
            scene_id: 2,
            mode: FlickerMode::Square,
            targets: vec![FlickerTarget {
                object_index: 0,
                freq_hz: 7.5,
                phase_rad: 0.5,
            }],
            contrast: 0.8,
        },
        Screen::Cursor {
            scene_id: 2,
            position: CursorPosition {
                x: 0.5,
                y: 0.25,
                z: 0.0,
            },
            axis: CursorAxis::X,
        },
        Screen::PhotosensitivityWarning,
        Screen::Stopped {
            reason: "Escape pressed".into(),
        },
    ]
}

fn client_examples() -> Vec<ClientMessage> {
    vec![
        ClientMessage::Hello {
            role: Role::Experimenter,
            token: Some("abc123".into()),
            client_name: "experimenter dashboard".into(),
        },
        ClientMessage::Hello {
            role: Role::Participant,
            token: None,
            client_name: "participant page".into(),
        },
        ClientMessage::ClockPing {
            seq: 7,
            t_client_tx_us: 5_000_100,
        },
        ClientMessage::ClockReport {
            estimate: estimate(),
        },
        ClientMessage::RendererInfo { info: renderer() },
        ClientMessage::FrameReport { stats: frames() },
        ClientMessage::Ack {
            seq: 3,
            t_shown_server_us: 11_000_000,
        },
        ClientMessage::KeyPressed {
            key: " ".into(),
            t_server_us: 11_500_000,
        },
        ClientMessage::VisibilityChanged {
            hidden: true,
            t_server_us: 12_000_000,
        },
        ClientMessage::SceneLoaded {
            scene_id: 2,
            error: None,
        },
        ClientMessage::ScreenShown {
            seq: 9,
            frame_index: 1200,
            t_shown_server_us: 20_016_667,
        },
        ClientMessage::RefreshMeasured {
            seq: Some(8),
            report: refresh(),
        },
        ClientMessage::FrameLog {
            screen_seq: 9,
            frames: vec![FrameRecord {
                index: 1200,
                t_present_server_us: 20_016_667,
                n_missed_before: 0,
                intensities: vec![1.0, 0.0],
            }],
        },
        ClientMessage::TrialInvalidated {
            screen_seq: 9,
            reason: "page hidden".into(),
            t_server_us: 21_000_000,
        },
        ClientMessage::Control {
            command: ControlCommand::SetParticipantStatus {
                text: "Relax".into(),
            },
        },
        ClientMessage::Control {
            command: ControlCommand::AcknowledgePhotosensitivity,
        },
        ClientMessage::Control {
            command: ControlCommand::StartFlicker {
                freqs_hz: vec![6.0, 7.5, 8.57, 10.0],
                mode: FlickerMode::Sine,
                duration_s: 10.0,
            },
        },
        ClientMessage::Control {
            command: ControlCommand::RunMiCalibration {
                classes: MiCue::ALL.to_vec(),
                n_blocks: 4,
                trials_per_class: 5,
                seed: 1,
            },
        },
        ClientMessage::Control {
            command: ControlCommand::RunEmgCalibration,
        },
        ClientMessage::Control {
            command: ControlCommand::CalibrateSsvep,
        },
        ClientMessage::Control {
            command: ControlCommand::ShowCursor {
                position: CursorPosition {
                    x: 0.5,
                    y: 0.5,
                    z: 0.2,
                },
                axis: CursorAxis::Xy,
            },
        },
        ClientMessage::Control {
            command: ControlCommand::MoveCursor {
                dx: 0.05,
                dy: 0.0,
                dz: 0.0,
            },
        },
        ClientMessage::Control {
            command: ControlCommand::Stop,
        },
        ClientMessage::Control {
            command: ControlCommand::StartSession {
                task: "WipeSpill".into(),
            },
        },
        ClientMessage::Control {
            command: ControlCommand::PauseSession,
        },
        ClientMessage::Control {
            command: ControlCommand::ResumeSession,
        },
        ClientMessage::Control {
            command: ControlCommand::Override { index: 1 },
        },
    ]
}

fn server_examples() -> Vec<ServerMessage> {
    [
        ServerMessage::Welcome {
            client_id: 4,
            role: Role::Participant,
            server_run_id: "5f1d0c2a9b7e4c11".into(),
            clock_ping_interval_ms: 1000,
        },
        ServerMessage::ClockPong {
            seq: 7,
            t_client_tx_us: 5_000_100,
            t_server_rx_us: 3_765_733,
            t_server_tx_us: 3_765_741,
        },
        ServerMessage::ShowStatus {
            seq: 3,
            text: "Relax".into(),
        },
        ServerMessage::SetStyle {
            style: StimulusStyle::default(),
        },
        ServerMessage::LoadScene { scene: scene() },
        ServerMessage::MeasureRefresh {
            seq: 8,
            duration_ms: 1000,
        },
    ]
    .into_iter()
    .chain(
        screens()
            .into_iter()
            .enumerate()
            .map(|(i, screen)| ServerMessage::ShowScreen {
                seq: 10 + i as u32,
                screen,
                at_server_us: (i % 2 == 0).then_some(30_000_000 + i as i64 * 1_000),
            }),
    )
    .chain([
        ServerMessage::Dashboard {
            clients: vec![ClientSummary {
                client_id: 4,
                role: Role::Participant,
                client_name: "participant page".into(),
                state: ConnectionState::Connected,
                connected_at_us: 1_000_000,
                last_seen_us: 12_000_000,
                clock: Some(estimate()),
                renderer: Some(renderer()),
                frames: Some(frames()),
                refresh: Some(refresh()),
                hidden: false,
            }],
        },
        ServerMessage::Log {
            level: LogLevel::Warn,
            text: "participant 4 page hidden".into(),
            t_logged_us: 3_700_000,
        },
        ServerMessage::Error {
            code: ErrorCode::PermissionDenied,
            message: "a participant may not send control messages".into(),
        },
        ServerMessage::Goodbye {
            reason: "server shutting down".into(),
        },
        ServerMessage::SessionStatus {
            status: Box::new(session::SessionStatus {
                task: "WipeSpill".into(),
                stage: "confirm".into(),
                detail: "Clench if incorrect".into(),
                since_server_us: 40_000_000,
                ends_server_us: Some(43_500_000),
                proposal: Some("object sponge".into()),
                skills: vec!["picking: completed".into()],
                goal_atoms: vec![session::GoalAtomView {
                    atom: "(ontop sponge.n.01_1 table.n.02_1)".into(),
                    holds: false,
                }],
                decisions: vec![session::DecisionView {
                    stage: "what".into(),
                    measure: "correlation".into(),
                    labels: vec!["sponge".into(), "stain".into()],
                    scores: vec![0.44, 0.21],
                    decoded: 0,
                    at_server_us: 39_900_000,
                }],
                choice: Some(session::PendingChoice {
                    stage: "what".into(),
                    labels: vec!["sponge".into(), "stain".into()],
                    proposed: Some(0),
                }),
                mi_cv_accuracy: Some(0.81),
                emg_margin: Some(2.2),
                mi2_cv_accuracy: Some(0.9),
                ssvep_cv_accuracy: Some(0.75),
            }),
        },
        ServerMessage::ScreenMirror {
            seq: 12,
            screen: Screen::Text {
                text: "Rest".into(),
            },
            at_server_us: Some(41_000_000),
            scene_image_url: Some("/scenes/3.png".into()),
            scene_object_ids: Vec::new(),
        },
        ServerMessage::ScreenMirror {
            seq: 13,
            screen: Screen::Flicker {
                scene_id: 3,
                mode: FlickerMode::Square,
                targets: vec![FlickerTarget {
                    object_index: 1,
                    freq_hz: 6.0,
                    phase_rad: 0.0,
                }],
                contrast: 1.0,
            },
            at_server_us: Some(42_000_000),
            scene_image_url: Some("/scenes/3.png".into()),
            scene_object_ids: vec!["table.n.02_1".into(), "sponge.n.01_1".into()],
        },
        ServerMessage::EegPreview {
            preview: session::EegPreview {
                t_first_server_us: 40_000_000,
                sfreq_hz: 125.0,
                ch_names: vec!["Oz".into(), "C3".into()],
                samples_uv: vec![vec![1.5, -2.0], vec![0.25, 3.0]],
            },
        },
    ])
    .collect()
}

#[test]
fn client_wire_shape() {
    let lines: Vec<String> = client_examples()
        .into_iter()
        .map(|m| serde_json::to_string(&ClientEnvelope::new(m)).unwrap())
        .collect();
    insta::assert_snapshot!(lines.join("\n"));
}

#[test]
fn server_wire_shape() {
    let lines: Vec<String> = server_examples()
        .into_iter()
        .map(|m| serde_json::to_string(&ServerEvent::new(3_765_741, m)).unwrap())
        .collect();
    insta::assert_snapshot!(lines.join("\n"));
}

#[test]
fn examples_cover_every_kind_and_round_trip() {
    // `kind()` is an exhaustive match, so a new variant must be named there; the decoder's tag
    // lists must then name it too, and the examples must show it.
    use std::collections::BTreeSet;
    let client_kinds: BTreeSet<_> = client_examples().iter().map(ClientMessage::kind).collect();
    assert_eq!(
        client_kinds,
        CLIENT_KINDS.iter().copied().collect::<BTreeSet<_>>()
    );
    let server_kinds: BTreeSet<_> = server_examples().iter().map(ServerMessage::kind).collect();
    assert_eq!(
        server_kinds,
        SERVER_KINDS.iter().copied().collect::<BTreeSet<_>>()
    );

    for m in client_examples() {
        let text = serde_json::to_string(&ClientEnvelope::new(m.clone())).unwrap();
        assert_eq!(decode_client(&text).unwrap(), m, "{text}");
    }
    for m in server_examples() {
        let event = ServerEvent::new(42, m);
        let text = serde_json::to_string(&event).unwrap();
        assert_eq!(decode_server(&text).unwrap(), event, "{text}");
    }
}
