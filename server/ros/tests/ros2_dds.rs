//! The ROS 2 wire against an independent DDS implementation: Eclipse Cyclone DDS's Python
//! binding (build/ros-venv, scripts/setup) serves `noir_msgs/action/Skill` as a lab's controller
//! would on rmw_cyclonedds (tests/peers/ros2_skill_server.py), and our backend drives it. Every
//! test runs in a private network namespace of its own (noir-testkit's `in_private_network`):
//! DDS discovery multicasts, and nothing may leave this machine.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)] // test code

use std::path::PathBuf;
use std::process::Stdio;
use std::time::{Duration, Instant};

use noir_robot::backend::{RobotBackend, SkillStatus};
use noir_robot::skills::{PickOrientation, RobotKind, SkillCommand, SkillName};
use noir_ros::{RosBackend, RosConfig, Transport};
use serde_json::Value;
use tokio::io::{AsyncBufReadExt, BufReader};
use tokio::process::{Child, Command};
use tokio::sync::mpsc;

mod common;

fn python(test: &str) -> Option<PathBuf> {
    common::cyclonedds_python(test)
}

/// The peer and the events it prints.
struct Peer {
    child: Child,
    events: mpsc::UnboundedReceiver<Value>,
    seen: Vec<Value>,
}

impl Peer {
    async fn start(py: &PathBuf, args: &[&str]) -> Peer {
        let script =
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/peers/ros2_skill_server.py");
        let mut child = Command::new(py)
            .arg(script)
            .args(args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .kill_on_drop(true)
            .spawn()
            .expect("start the cyclonedds peer");
        let out = child.stdout.take().unwrap();
        let (tx, events) = mpsc::unbounded_channel();
        tokio::spawn(async move {
            let mut lines = BufReader::new(out).lines();
            while let Ok(Some(line)) = lines.next_line().await {
                eprintln!("peer: {line}");
                if let Ok(v) = serde_json::from_str::<Value>(&line) {
                    let _ = tx.send(v);
                }
            }
        });
        let mut p = Peer {
            child,
            events,
            seen: Vec::new(),
        };
        p.expect("ready", Duration::from_secs(20), |_| true).await;
        p
    }

    /// The next event named `event` for which `pred` holds (earlier ones are kept in `seen`).
    async fn expect(
        &mut self,
        event: &str,
        timeout: Duration,
        pred: impl Fn(&Value) -> bool,
    ) -> Value {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let v = tokio::time::timeout(left, self.events.recv())
                .await
                .unwrap_or_else(|_| {
                    panic!(
                        "the peer printed no {event} within {timeout:?}; seen {:?}",
                        self.seen
                    )
                })
                .expect("the peer exited");
            self.seen.push(v.clone());
            if v["event"] == event && pred(&v) {
                return v;
            }
        }
    }
}

fn config() -> RosConfig {
    RosConfig {
        transport: Transport::Ros2,
        robot: RobotKind::Franka,
        connect_timeout_s: 20.0,
        ..RosConfig::default()
    }
}

fn pick() -> SkillCommand {
    SkillCommand::Picking {
        position_m: [0.5, -0.1, 0.02],
        orientation: PickOrientation::TopDown,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_skill_runs_as_an_action_goal_and_a_stop_is_a_confirmed_cancel() {
    const NAME: &str = "a_skill_runs_as_an_action_goal_and_a_stop_is_a_confirmed_cancel";
    if !noir_testkit::in_private_network(NAME) {
        return;
    }
    let Some(py) = python(NAME) else { return };
    let mut peer = Peer::start(
        &py,
        &["--robot", "franka", "--waypoints", "5", "--step-s", "0.1"],
    )
    .await;
    let t0 = Instant::now();
    let mut robot = RosBackend::connect(config())
        .await
        .expect("connect over DDS");
    eprintln!(
        "connected (action server discovered) in {:.0} ms",
        t0.elapsed().as_secs_f64() * 1e3
    );
    peer.expect("heartbeat", Duration::from_secs(10), |v| {
        v["frame_id"]
            .as_str()
            .is_some_and(|f| f.starts_with("noir-"))
    })
    .await;

    // 1. A goal runs to its end; the peer read every field with the ROS 2 types.
    robot.start_skill(&pick()).unwrap();
    let goal = peer.expect("goal", Duration::from_secs(10), |_| true).await;
    assert_eq!(goal["accepted"], true);
    assert_eq!(goal["skill"], "picking");
    assert_eq!(goal["robot"], "franka");
    assert_eq!(goal["orientation"], "top_down");
    assert_eq!(goal["position"], serde_json::json!([0.5, -0.1, 0.02]));
    let done = robot.wait_settled(Duration::from_secs(10)).await;
    assert!(
        matches!(
            done,
            SkillStatus::Done {
                skill: SkillName::Picking,
                ..
            }
        ),
        "{done:?}"
    );
    peer.expect("ended", Duration::from_secs(5), |v| v["state"] == 4)
        .await;

    // 2. A stop mid-skill is a cancel; the skill counts as stopped once the result says so.
    let long = SkillCommand::Wiping {
        start_m: [0.5, 0.1, 0.0],
    };
    robot.start_skill(&long).unwrap();
    peer.expect("goal", Duration::from_secs(10), |v| v["skill"] == "wiping")
        .await;
    assert!(
        robot
            .wait_for(
                Duration::from_secs(10),
                |s| matches!(s, SkillStatus::Running { waypoint, .. } if *waypoint >= 2)
            )
            .await,
        "no feedback reached the backend"
    );
    let asked = Instant::now();
    robot.interrupt();
    let stopped = robot.wait_settled(Duration::from_secs(5)).await;
    let confirm_ms = asked.elapsed().as_secs_f64() * 1e3;
    assert!(
        matches!(
            stopped,
            SkillStatus::Interrupted {
                skill: SkillName::Wiping,
                ..
            }
        ),
        "{stopped:?}"
    );
    assert!(robot.stop_confirmed());
    peer.expect("cancel", Duration::from_secs(5), |v| v["canceling"] == 1)
        .await;
    peer.expect("ended", Duration::from_secs(5), |v| v["state"] == 5)
        .await;
    eprintln!("cancel confirmed {confirm_ms:.1} ms after the stop was asked");

    // 3. Dropped mid-skill: the drop cancels the goal before the backend is gone.
    robot.start_skill(&long).unwrap();
    peer.expect("goal", Duration::from_secs(10), |v| v["skill"] == "wiping")
        .await;
    assert!(
        robot
            .wait_for(
                Duration::from_secs(10),
                |s| matches!(s, SkillStatus::Running { waypoint, .. } if *waypoint >= 1)
            )
            .await
    );
    drop(robot);
    let ended = peer.expect("ended", Duration::from_secs(5), |_| true).await;
    assert_eq!(
        ended["state"], 5,
        "the drop's cancel stopped it, not the deadman: {ended}"
    );
    drop(peer.child.stdin.take());
    let _ = peer.child.wait().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_controller_s_deadman_stop_is_an_interruption_with_its_reason() {
    const NAME: &str = "a_controller_s_deadman_stop_is_an_interruption_with_its_reason";
    if !noir_testkit::in_private_network(NAME) {
        return;
    }
    let Some(py) = python(NAME) else { return };
    // A deadman shorter than the heartbeat period (0.1 s): the controller halts the skill
    // between two beats, as it would when they stop coming. (The server's side of a missed
    // heartbeat, a killed `noir`, is robot-sim's test.)
    let mut peer = Peer::start(
        &py,
        &[
            "--robot",
            "franka",
            "--waypoints",
            "200",
            "--step-s",
            "0.05",
            "--deadman-s",
            "0.05",
        ],
    )
    .await;
    let mut robot = RosBackend::connect(config())
        .await
        .expect("connect over DDS");
    robot.start_skill(&pick()).unwrap();
    peer.expect("goal", Duration::from_secs(10), |_| true).await;
    let ended = peer.expect("ended", Duration::from_secs(5), |_| true).await;
    assert_eq!(ended["state"], 6, "{ended}");
    assert!(
        ended["reason"].as_str().unwrap().starts_with("deadman"),
        "{ended}"
    );
    let s = robot.wait_settled(Duration::from_secs(5)).await;
    assert!(
        matches!(
            s,
            SkillStatus::Interrupted {
                skill: SkillName::Picking,
                ..
            }
        ),
        "{s:?}"
    );
    let err = robot
        .last_error()
        .expect("the controller's own stop is said");
    assert!(err.to_string().contains("deadman"), "{err}");
    drop(peer.child.stdin.take());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn connecting_without_an_action_server_fails_naming_the_action() {
    const NAME: &str = "connecting_without_an_action_server_fails_naming_the_action";
    if !noir_testkit::in_private_network(NAME) {
        return;
    }
    let mut c = config();
    c.connect_timeout_s = 1.5;
    let err = RosBackend::connect(c)
        .await
        .expect_err("no server in this namespace");
    let text = err.to_string();
    assert!(
        text.contains("/noir/skill") && text.contains("noir_msgs/action/Skill"),
        "{text}"
    );
}
