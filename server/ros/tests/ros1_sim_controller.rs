//! End to end over a real roscore: NOIR's RosBackend sends skills, the reference controller
//! node (`noir_ros::controller`) runs them on NOIR's Franka simulator behind ROS, and its
//! progress, results, refusals, joint states and stops come back over TCPROS. What a lab gets
//! when it puts its robot behind the same contract.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)] // test code

use std::time::{Duration, Instant};

use noir_robot::backend::{RobotBackend, SkillStatus};
use noir_robot::scene::{SceneSpec, Shape};
use noir_robot::skills::{PickOrientation, PlaceOrientation, SkillCommand, SkillName};
use noir_robot::{FrankaSim, ObjectSpec, Pose};
use noir_ros::controller::{Pacing, spawn_controller};
use noir_ros::{RosBackend, RosConfig, Transport};

mod common;
use common::{ms, ros_installed, start_roscore, until};

#[test]
fn skills_run_on_the_simulator_behind_a_real_roscore() {
    if !ros_installed("skills_run_on_the_simulator_behind_a_real_roscore") {
        return;
    }
    // SAFETY: the only test in this binary, before any other thread exists (the runtime is
    // built below); roslibrust reads ROS_HOSTNAME to choose the address it advertises.
    #[allow(unsafe_code)]
    unsafe {
        std::env::set_var("ROS_HOSTNAME", "127.0.0.1");
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(run());
}

async fn run() {
    let core = start_roscore();
    let master_uri = core.master_uri().to_owned();
    let config = RosConfig {
        transport: Transport::Ros1,
        master_uri: master_uri.clone(),
        connect_timeout_s: 2.0,
        wait_for_controller_s: 10.0,
        ..Default::default()
    };
    let scene = SceneSpec {
        objects: vec![ObjectSpec::new(
            "cube",
            "cube.n.05",
            Shape::Box { size_m: [0.04; 3] },
            Pose::at([0.5, 0.0, 0.02]),
            0.05,
        )],
        ..Default::default()
    };
    // 0.05 s of robot time per step, 5 ms of sleep: about 10x real time, slow enough to stop.
    let pacing = Pacing {
        step_s: 0.05,
        sleep: Duration::from_millis(5),
    };
    let t0 = Instant::now();
    let _controller = loop {
        match spawn_controller(
            Box::new(FrankaSim::new(&scene).unwrap()),
            &config,
            "/franka_sim_controller",
            pacing,
        )
        .await
        {
            Ok(c) => break c,
            Err(e) => {
                assert!(
                    t0.elapsed() < Duration::from_secs(20),
                    "roscore never came up: {e}"
                );
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        }
    };
    let mut backend = RosBackend::connect(config).await.unwrap();

    // Pick the cube: the simulator grasps it; NOIR hears every waypoint and the result.
    let t = Instant::now();
    backend
        .start_skill(&SkillCommand::Picking {
            position_m: [0.5, 0.0, 0.02],
            orientation: PickOrientation::TopDown,
        })
        .unwrap();
    let s = backend.wait_settled(Duration::from_secs(120)).await;
    let pick_wall = t.elapsed();
    assert_eq!(
        s,
        SkillStatus::Done {
            skill: SkillName::Picking,
            held_object: Some("cube".into())
        }
    );
    let statuses = backend.stats().statuses_received;
    assert!(statuses >= 3, "running, waypoints, done: got {statuses}");
    until(
        "the simulator's joint states",
        Duration::from_secs(5),
        || !backend.state().joints.is_empty(),
    )
    .await;
    let st = backend.state();
    assert!(
        st.joints.iter().any(|j| j.name == "panda_joint1"),
        "{:?}",
        st.joints
    );
    assert!(st.joints.iter().all(|j| j.position.is_finite()));
    assert_eq!(st.held_object.as_deref(), Some("cube"));

    // An unreachable pose passes NOIR's checks (inside the workspace box) but the robot side's
    // inverse kinematics refuses it: aborted, with the simulator's reason.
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

    // Place it: done, nothing held.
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

    // A reach interrupted on its way: the simulator stops and says where.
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
    let before = backend.stats().statuses_received;
    until(
        "the controller to confirm the stop",
        Duration::from_secs(5),
        || backend.stats().statuses_received > before,
    )
    .await;
    let confirm = t_stop.elapsed();
    assert!(
        matches!(
            backend.status(),
            SkillStatus::Interrupted {
                skill: SkillName::Reaching,
                waypoint: 1..
            }
        ),
        "{:?}",
        backend.status()
    );
    assert!(
        !backend
            .last_error()
            .is_some_and(|e| e.to_string().contains("no controller")),
        "{:?}",
        backend.last_error()
    );
    // The stop took effect on the simulator (not left pending there): the next goal runs.
    backend
        .start_skill(&SkillCommand::Reaching {
            position_m: [0.45, 0.0, 0.3],
            rpy_rad: [std::f64::consts::PI, 0.0, 0.0],
        })
        .unwrap();
    let s = backend.wait_settled(Duration::from_secs(60)).await;
    assert!(
        matches!(
            s,
            SkillStatus::Done {
                skill: SkillName::Reaching,
                ..
            }
        ),
        "{s:?} {:?}",
        backend.last_error()
    );
    eprintln!(
        "simulator behind roscore: pick {:.1} s wall ({} statuses), stop confirmed by the robot side in {:.1} ms",
        pick_wall.as_secs_f64(),
        statuses,
        ms(confirm)
    );
}
