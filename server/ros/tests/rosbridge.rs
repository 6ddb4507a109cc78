//! The rosbridge v2 client against roslibpy, the reference rosbridge client, as the lab's
//! controller (tests/fixtures/roslibpy_controller.py, from build/ros-venv that scripts/setup
//! makes). No rosbridge server runs here (the one on PyPI needs a sourced ROS 2), so the two
//! clients meet at a minimal rosbridge v2 relay written below from the protocol spec: it
//! routes `publish` ops to the clients that `subscribe`d to the topic, which is what
//! rosbridge_server does between two WebSocket clients, and logs every op it receives.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)] // test code

use std::collections::HashMap;
use std::path::PathBuf;
use std::process::Stdio;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use noir_robot::SkillError;
use noir_robot::backend::{RobotBackend, SkillStatus};
use noir_robot::skills::{PickOrientation, RobotKind, SkillCommand, SkillName};
use noir_ros::{NamedPose, RosBackend, RosConfig, Transport};
use serde_json::Value;
use tokio::io::{AsyncBufReadExt, BufReader};
use tokio::net::TcpListener;
use tokio::sync::mpsc;
use tokio_tungstenite::tungstenite::Message;

#[derive(Default)]
struct Relay {
    clients: HashMap<usize, mpsc::UnboundedSender<String>>,
    subscribers: HashMap<String, Vec<usize>>,
    /// Every op received: (client, op).
    log: Vec<(usize, Value)>,
}

/// Closes every connection once set to true (a rosbridge server going away). A watch, not a
/// Notify: a client busy with a frame at that moment must still see it afterwards.
type Kick = Arc<tokio::sync::watch::Sender<bool>>;

type Shared = Arc<Mutex<Relay>>;

async fn serve_relay(listener: TcpListener, relay: Shared, kick: Kick) {
    let mut next_id = 0;
    while let Ok((tcp, _)) = listener.accept().await {
        next_id += 1;
        let id = next_id;
        let relay = relay.clone();
        let mut kick = kick.subscribe();
        tokio::spawn(async move {
            let Ok(ws) = tokio_tungstenite::accept_async(tcp).await else {
                return;
            };
            let (mut sink, mut stream) = ws.split();
            let (tx, mut rx) = mpsc::unbounded_channel::<String>();
            relay.lock().unwrap().clients.insert(id, tx);
            let writer = tokio::spawn(async move {
                while let Some(text) = rx.recv().await {
                    if sink.send(Message::text(text)).await.is_err() {
                        break;
                    }
                }
            });
            loop {
                let frame = tokio::select! {
                    f = stream.next() => f,
                    _ = kick.wait_for(|k| *k) => break,
                };
                let Some(Ok(frame)) = frame else { break };
                let Message::Text(text) = frame else { continue };
                let Ok(op) = serde_json::from_str::<Value>(text.as_str()) else {
                    continue;
                };
                let mut r = relay.lock().unwrap();
                r.log.push((id, op.clone()));
                let topic = op["topic"].as_str().unwrap_or_default().to_owned();
                match op["op"].as_str() {
                    Some("subscribe") => r.subscribers.entry(topic).or_default().push(id),
                    Some("publish") => {
                        let out =
                            serde_json::json!({"op": "publish", "topic": topic, "msg": op["msg"]})
                                .to_string();
                        for sub in r.subscribers.get(&topic).cloned().unwrap_or_default() {
                            if let Some(tx) = r.clients.get(&sub) {
                                let _ = tx.send(out.clone());
                            }
                        }
                    }
                    _ => {}
                }
            }
            writer.abort();
            relay.lock().unwrap().clients.remove(&id);
        });
    }
}

fn roslibpy_python() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("NOIR_ROSLIBPY_PYTHON") {
        return Some(PathBuf::from(p));
    }
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../build/ros-venv/bin/python");
    p.is_file().then_some(p)
}

fn publishes_on(relay: &Shared, topic: &str) -> Vec<Value> {
    relay
        .lock()
        .unwrap()
        .log
        .iter()
        .filter(|(_, op)| op["op"] == "publish" && op["topic"] == topic)
        .map(|(_, op)| op["msg"].clone())
        .collect()
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rosbridge_backend_with_roslibpy_as_the_controller() {
    let Some(python) = roslibpy_python() else {
        noir_testkit::skip(
            "rosbridge_backend_with_roslibpy_as_the_controller",
            "roslibpy not found (scripts/setup makes build/ros-venv; or set NOIR_ROSLIBPY_PYTHON)",
        );
        return;
    };
    let check = std::process::Command::new(&python)
        .args(["-c", "import roslibpy"])
        .status()
        .unwrap();
    assert!(
        check.success(),
        "{} cannot import roslibpy",
        python.display()
    );

    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let port = listener.local_addr().unwrap().port();
    let relay: Shared = Arc::default();
    let kick: Kick = Arc::new(tokio::sync::watch::Sender::new(false));
    tokio::spawn(serve_relay(listener, relay.clone(), kick.clone()));

    let script =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/roslibpy_controller.py");
    let mut child = tokio::process::Command::new(&python)
        .arg(&script)
        .arg(port.to_string())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .kill_on_drop(true)
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let t0 = Instant::now();
    assert_eq!(next_line(&mut lines).await, "READY");
    eprintln!(
        "roslibpy connected and subscribed after {:.0} ms",
        ms(t0.elapsed())
    );

    let config = RosConfig {
        robot: RobotKind::Tiago,
        transport: Transport::Rosbridge,
        rosbridge_url: format!("ws://127.0.0.1:{port}"),
        frame_id: "map".into(),
        topics: noir_ros::Topics {
            pose_goal: "/move_base_simple/goal".into(),
            ..Default::default()
        },
        named_poses: [
            ("kitchen", [2.0, 1.0, 0.0], std::f64::consts::FRAC_PI_2),
            ("far", [9.0, 0.0, 0.0], 0.0),
        ]
        .into_iter()
        .map(|(id, position_m, yaw_rad)| {
            (
                id.to_owned(),
                NamedPose {
                    position_m,
                    yaw_rad,
                },
            )
        })
        .collect(),
        object_ids: vec!["cup".into(), "trash_can".into()],
        ..Default::default()
    };
    let mut backend = RosBackend::connect(config.clone()).await.unwrap();

    // The ops on the wire: ROS 2 type names, the topics under the namespace.
    tokio::time::sleep(Duration::from_millis(100)).await;
    {
        let r = relay.lock().unwrap();
        let ours: Vec<&Value> = r
            .log
            .iter()
            .filter(|(_, op)| op["op"] == "advertise" || op["op"] == "subscribe")
            .map(|(_, op)| op)
            .filter(|op| !op["id"].is_string()) // roslibpy's ops carry an id, ours do not
            .collect();
        let has = |op: &str, topic: &str, ty: &str| {
            ours.iter()
                .any(|o| o["op"] == op && o["topic"] == topic && o["type"] == ty)
        };
        assert!(
            has("advertise", "/noir/skill/command", "std_msgs/msg/String"),
            "{ours:?}"
        );
        assert!(
            has("advertise", "/noir/skill/stop", "std_msgs/msg/Empty"),
            "{ours:?}"
        );
        assert!(
            has(
                "advertise",
                "/move_base_simple/goal",
                "geometry_msgs/msg/PoseStamped"
            ),
            "{ours:?}"
        );
        assert!(
            has("subscribe", "/noir/skill/status", "std_msgs/msg/String"),
            "{ours:?}"
        );
        assert!(
            has("advertise", "/noir/heartbeat", "std_msgs/msg/Header"),
            "{ours:?}"
        );
    }

    // The heartbeat: 10 Hz, a ROS 2 header (no seq) naming this backend's run.
    let n0 = publishes_on(&relay, "/noir/heartbeat").len();
    tokio::time::sleep(Duration::from_secs(1)).await;
    let beats = publishes_on(&relay, "/noir/heartbeat");
    let n_beats = beats.len() - n0;
    assert!((8..=12).contains(&n_beats), "{n_beats} heartbeats in 1 s");
    let beat = beats.last().unwrap();
    assert!(
        beat["stamp"]["sec"].as_u64().unwrap() > 1_600_000_000,
        "{beat}"
    );
    assert!(beat["stamp"]["nanosec"].is_u64(), "{beat}");
    assert!(beat.get("seq").is_none(), "{beat}");
    assert!(
        beat["frame_id"].as_str().unwrap().starts_with("noir-"),
        "{beat}"
    );

    // Invalid commands publish nothing.
    let e = backend
        .start_skill(&SkillCommand::Navigating {
            pose_id: "moon".into(),
        })
        .unwrap_err();
    assert!(
        matches!(&e, SkillError::UnknownPose { pose_id, .. } if pose_id == "moon"),
        "{e}"
    );
    let e = backend
        .start_skill(&SkillCommand::PickingById {
            object_id: "dog".into(),
        })
        .unwrap_err();
    assert!(matches!(e, SkillError::UnknownObject { .. }), "{e}");
    let e = backend
        .start_skill(&SkillCommand::Picking {
            position_m: [0.5, 0.0, 0.1],
            orientation: PickOrientation::TopDown,
        })
        .unwrap_err();
    assert!(matches!(e, SkillError::WrongRobot { .. }), "{e}");
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert!(publishes_on(&relay, "/noir/skill/command").is_empty());
    assert_eq!(backend.status(), SkillStatus::Idle);

    // Navigating: roslibpy gets the goal and the ROS 2 PoseStamped; its statuses come back.
    let t_send = Instant::now();
    backend
        .start_skill(&SkillCommand::Navigating {
            pose_id: "kitchen".into(),
        })
        .unwrap();
    let id = backend.goal_id().unwrap();
    let s = backend.wait_settled(Duration::from_secs(10)).await;
    let round_trip = t_send.elapsed();
    assert_eq!(
        s,
        SkillStatus::Done {
            skill: SkillName::Navigating,
            held_object: None
        }
    );
    let goal_line = next_line(&mut lines).await;
    let goal: Value = serde_json::from_str(goal_line.strip_prefix("GOAL ").unwrap()).unwrap();
    assert_eq!(
        goal,
        serde_json::json!({"goal_id": id, "robot": "tiago",
            "command": {"skill": "navigating", "pose_id": "kitchen"}})
    );
    let pose_line = next_line(&mut lines).await;
    let pose: Value = serde_json::from_str(pose_line.strip_prefix("POSE ").unwrap()).unwrap();
    assert_eq!(pose["header"]["frame_id"], "map");
    assert!(pose["header"]["stamp"]["sec"].as_u64().unwrap() > 1_600_000_000);
    assert!(
        pose["header"].get("seq").is_none(),
        "ROS 2 headers have no seq"
    );
    assert_eq!(pose["pose"]["position"]["x"], 2.0);
    assert_eq!(pose["pose"]["position"]["y"], 1.0);
    let qz = pose["pose"]["orientation"]["z"].as_f64().unwrap();
    let qw = pose["pose"]["orientation"]["w"].as_f64().unwrap();
    assert!((qz - std::f64::consts::FRAC_1_SQRT_2).abs() < 1e-9 && (qw - qz).abs() < 1e-9);

    // Picking by id: held afterwards, as the controller reports.
    backend
        .start_skill(&SkillCommand::PickingById {
            object_id: "cup".into(),
        })
        .unwrap();
    let s = backend.wait_settled(Duration::from_secs(10)).await;
    assert_eq!(
        s,
        SkillStatus::Done {
            skill: SkillName::PickingById,
            held_object: Some("cup".into())
        }
    );
    assert!(next_line(&mut lines).await.starts_with("GOAL "));

    // A long drive, interrupted: the stop reaches roslibpy, which reports it stopped.
    backend
        .start_skill(&SkillCommand::Navigating {
            pose_id: "far".into(),
        })
        .unwrap();
    assert!(next_line(&mut lines).await.starts_with("GOAL "));
    assert!(next_line(&mut lines).await.starts_with("POSE "));
    let t = Instant::now();
    while !backend.goal_acknowledged() {
        assert!(t.elapsed() < Duration::from_secs(5), "never acknowledged");
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let t_stop = Instant::now();
    backend.interrupt();
    // Still running until roslibpy says it stopped.
    assert!(matches!(
        backend.status(),
        SkillStatus::Running {
            skill: SkillName::Navigating,
            ..
        }
    ));
    assert!(!backend.stop_confirmed());
    assert_eq!(next_line(&mut lines).await, "STOP");
    let stop_lat = t_stop.elapsed();
    let s = backend.wait_settled(Duration::from_secs(5)).await;
    assert!(
        matches!(
            s,
            SkillStatus::Interrupted {
                skill: SkillName::Navigating,
                ..
            }
        ),
        "{s:?}"
    );
    assert!(backend.stop_confirmed());
    // roslibpy confirms; from then on the stop is not repeated.
    let t = Instant::now();
    while !publishes_on(&relay, "/noir/skill/status").iter().any(|m| {
        m["data"]
            .as_str()
            .is_some_and(|d| d.contains("\"interrupted\""))
    }) {
        assert!(
            t.elapsed() < Duration::from_secs(5),
            "roslibpy never confirmed the stop"
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    tokio::time::sleep(Duration::from_millis(50)).await;
    let stops = publishes_on(&relay, "/noir/skill/stop").len();
    assert!(stops >= 1);
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert_eq!(
        publishes_on(&relay, "/noir/skill/stop").len(),
        stops,
        "the stop was confirmed, so it is not repeated"
    );
    assert!(backend.last_error().is_none(), "{:?}", backend.last_error());

    // roslibpy publishes the robot's joint states (ROS 2 JSON); they reach `state()`.
    let t = Instant::now();
    while backend.state().joints.is_empty() {
        assert!(
            t.elapsed() < Duration::from_secs(5),
            "no joint state arrived"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let st = backend.state();
    let names: Vec<&str> = st.joints.iter().map(|j| j.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "arm_1_joint",
            "gripper_left_finger_joint",
            "gripper_right_finger_joint"
        ]
    );
    assert_eq!(st.joints[0].position, 0.2);
    assert!((st.gripper_opening_m - 0.07).abs() < 1e-12);

    // A backend dropped mid-skill stops the robot: roslibpy gets the stop and confirms it.
    let n_stops = publishes_on(&relay, "/noir/skill/stop").len();
    let mut dropped = RosBackend::connect(config).await.unwrap();
    dropped
        .start_skill(&SkillCommand::Navigating {
            pose_id: "far".into(),
        })
        .unwrap();
    assert!(next_line(&mut lines).await.starts_with("GOAL "));
    assert!(next_line(&mut lines).await.starts_with("POSE "));
    let t = Instant::now();
    while !dropped.goal_acknowledged() {
        assert!(t.elapsed() < Duration::from_secs(5), "never acknowledged");
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let dropped_id = dropped.goal_id().unwrap();
    let t_drop = Instant::now();
    drop(dropped);
    let drop_took = t_drop.elapsed();
    assert_eq!(next_line(&mut lines).await, "STOP");
    let drop_stop_lat = t_drop.elapsed();
    assert!(publishes_on(&relay, "/noir/skill/stop").len() > n_stops);
    let t = Instant::now();
    while !publishes_on(&relay, "/noir/skill/status").iter().any(|m| {
        m["data"]
            .as_str()
            .is_some_and(|d| d.contains(&dropped_id) && d.contains("\"interrupted\""))
    }) {
        assert!(
            t.elapsed() < Duration::from_secs(5),
            "roslibpy never confirmed the stop on drop"
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    }

    // The server goes away mid-skill: the goal ends interrupted, and the error says why.
    backend
        .start_skill(&SkillCommand::Navigating {
            pose_id: "far".into(),
        })
        .unwrap();
    // A repeat of the stop on drop may still come first (harmless: nothing runs).
    let mut line = next_line(&mut lines).await;
    while line == "STOP" {
        line = next_line(&mut lines).await;
    }
    assert!(line.starts_with("GOAL "), "{line}");
    kick.send_replace(true);
    let s = backend.wait_settled(Duration::from_secs(5)).await;
    assert!(matches!(s, SkillStatus::Interrupted { .. }), "{s:?}");
    let e = backend.last_error().unwrap().to_string();
    assert!(e.contains("is closed"), "{e}");

    eprintln!(
        "rosbridge via roslibpy: goal -> done round trip {:.1} ms, stop delivered {:.1} ms; \
         {n_beats} heartbeats in 1 s; dropped mid-skill: the drop took {:.1} ms, its stop \
         reached roslibpy {:.1} ms after it",
        ms(round_trip),
        ms(stop_lat),
        ms(drop_took),
        ms(drop_stop_lat)
    );
    drop(backend);
    child.kill().await.unwrap();
}

async fn next_line(lines: &mut tokio::io::Lines<BufReader<tokio::process::ChildStdout>>) -> String {
    tokio::time::timeout(Duration::from_secs(10), lines.next_line())
        .await
        .expect("roslibpy answers within 10 s")
        .unwrap()
        .expect("roslibpy is still running")
}
