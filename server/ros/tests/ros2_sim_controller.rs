//! End to end over DDS: NOIR's RosBackend (ROS 2 wire) sends skills to the reference ROS 2
//! controller (`noir_ros::ros2::controller`, what `noir robot-sim --middleware ros2` serves)
//! with NOIR's Franka simulator behind it; and an independent ROS 2 action client (Cyclone DDS's
//! Python binding, tests/peers/ros2_skill_client.py) drives the same controller, so the server
//! side is checked against another implementation too. Each test in a private network namespace.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)] // test code

use std::path::PathBuf;
use std::time::{Duration, Instant};

use noir_robot::backend::{RobotBackend, SkillStatus};
use noir_robot::scene::{SceneSpec, Shape};
use noir_robot::skills::{PickOrientation, PlaceOrientation, SkillCommand, SkillName};
use noir_robot::{FrankaSim, ObjectSpec, Pose};
use noir_ros::controller::Pacing;
use noir_ros::ros2::controller::spawn_ros2_controller;
use noir_ros::{RosBackend, RosConfig, Transport};

mod common;

fn config() -> RosConfig {
    RosConfig {
        transport: Transport::Ros2,
        connect_timeout_s: 20.0,
        wait_for_controller_s: 10.0,
        ..Default::default()
    }
}

fn scene() -> SceneSpec {
    SceneSpec {
        objects: vec![ObjectSpec::new(
            "cube",
            "cube.n.05",
            Shape::Box { size_m: [0.04; 3] },
            Pose::at([0.5, 0.0, 0.02]),
            0.05,
        )],
        ..Default::default()
    }
}

/// 0.05 s of robot time per step, 5 ms of sleep: about 10x real time, slow enough to stop.
const PACING: Pacing = Pacing {
    step_s: 0.05,
    sleep: Duration::from_millis(5),
};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn skills_run_on_the_simulator_behind_the_ros2_controller() {
    const NAME: &str = "skills_run_on_the_simulator_behind_the_ros2_controller";
    if !noir_testkit::in_private_network(NAME) {
        return;
    }
    let _controller = spawn_ros2_controller(
        Box::new(FrankaSim::new(&scene()).unwrap()),
        &config(),
        "/franka_sim_controller",
        PACING,
    )
    .unwrap();
    let t0 = Instant::now();
    let mut backend = RosBackend::connect(config()).await.unwrap();
    eprintln!("connected in {:.0} ms", t0.elapsed().as_secs_f64() * 1e3);

    // Pick the cube: the simulator grasps it; NOIR hears the waypoints and the result.
    backend
        .start_skill(&SkillCommand::Picking {
            position_m: [0.5, 0.0, 0.02],
            orientation: PickOrientation::TopDown,
        })
        .unwrap();
    let s = backend.wait_settled(Duration::from_secs(120)).await;
    assert_eq!(
        s,
        SkillStatus::Done {
            skill: SkillName::Picking,
            held_object: Some("cube".into())
        }
    );
    assert!(backend.stats().statuses_received >= 3);
    let deadline = Instant::now() + Duration::from_secs(5);
    while backend.state().joints.is_empty() && Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let st = backend.state();
    assert!(
        st.joints.iter().any(|j| j.name == "panda_joint1"),
        "{:?}",
        st.joints
    );

    // Unreachable for the simulator's IK though inside NOIR's box: aborted with the reason.
    backend
        .start_skill(&SkillCommand::Reaching {
            position_m: [0.85, 0.6, 0.6],
            rpy_rad: [0.0, std::f64::consts::FRAC_PI_2, 0.0],
        })
        .unwrap();
    let s = backend.wait_settled(Duration::from_secs(10)).await;
    assert!(matches!(s, SkillStatus::Interrupted { .. }), "{s:?}");
    let e = backend.last_error().unwrap().to_string();
    assert!(e.contains("aborted") && e.contains("unreachable"), "{e}");

    backend
        .start_skill(&SkillCommand::Placing {
            position_m: [0.5, 0.2, 0.0],
            orientation: PlaceOrientation::AsHeld,
        })
        .unwrap();
    let s = backend.wait_settled(Duration::from_secs(120)).await;
    assert_eq!(
        s,
        SkillStatus::Done {
            skill: SkillName::Placing,
            held_object: None
        }
    );

    // A reach cancelled on its way: the simulator stops, the CANCELED result confirms it.
    backend
        .start_skill(&SkillCommand::Reaching {
            position_m: [0.4, -0.3, 0.35],
            rpy_rad: [std::f64::consts::PI, 0.0, 0.0],
        })
        .unwrap();
    assert!(
        backend
            .wait_for(Duration::from_secs(30), |s| matches!(
                s,
                SkillStatus::Running { waypoint: 1.., .. }
            ))
            .await,
        "{:?}",
        backend.status()
    );
    let t_stop = Instant::now();
    backend.interrupt();
    let s = backend.wait_settled(Duration::from_secs(5)).await;
    eprintln!(
        "cancel to confirmed halt: {:.1} ms",
        t_stop.elapsed().as_secs_f64() * 1e3
    );
    assert!(
        matches!(
            s,
            SkillStatus::Interrupted {
                skill: SkillName::Reaching,
                waypoint: 1..
            }
        ),
        "{s:?}"
    );
    assert!(backend.stop_confirmed());
    // The stop took effect on the simulator: the next goal runs to its end.
    backend
        .start_skill(&SkillCommand::Reaching {
            position_m: [0.45, 0.0, 0.3],
            rpy_rad: [std::f64::consts::PI, 0.0, 0.0],
        })
        .unwrap();
    let s = backend.wait_settled(Duration::from_secs(120)).await;
    assert!(matches!(s, SkillStatus::Done { .. }), "{s:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_independent_ros2_client_drives_the_controller() {
    const NAME: &str = "an_independent_ros2_client_drives_the_controller";
    if !noir_testkit::in_private_network(NAME) {
        return;
    }
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let Some(py) = common::cyclonedds_python(NAME) else {
        return;
    };
    let _controller = spawn_ros2_controller(
        Box::new(FrankaSim::new(&scene()).unwrap()),
        &config(),
        "/franka_sim_controller",
        PACING,
    )
    .unwrap();
    // The client sends the heartbeat itself (the deadman refuses goals without one), a pick it
    // follows to SUCCEEDED, then a reach it cancels; it prints what it saw as JSON.
    let out = tokio::process::Command::new(&py)
        .arg(root.join("tests/peers/ros2_skill_client.py"))
        .output()
        .await
        .expect("run the cyclonedds client");
    let text = String::from_utf8_lossy(&out.stdout);
    eprintln!("{text}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "the client failed");
    let report: serde_json::Value =
        serde_json::from_str(text.lines().last().unwrap_or_default()).expect("a JSON report");
    assert_eq!(report["pick"]["accepted"], true, "{report}");
    assert_eq!(report["pick"]["status"], 4, "SUCCEEDED: {report}");
    assert_eq!(report["pick"]["held_object"], "cube", "{report}");
    assert!(
        report["pick"]["feedback"].as_u64().unwrap() >= 2,
        "{report}"
    );
    assert_eq!(report["cancel"]["return_code"], 0, "{report}");
    assert_eq!(report["cancel"]["status"], 5, "CANCELED: {report}");
    assert_eq!(report["bad_robot"]["accepted"], false, "{report}");
    assert_eq!(report["unknown_result"]["status"], 0, "{report}");
}
