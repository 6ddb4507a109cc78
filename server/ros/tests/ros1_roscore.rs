//! The ROS 1 backend against a real roscore (Debian's `ros-core`, started here on a free
//! loopback port) and real ROS tools: Debian's `rostopic` reads a goal off the wire and answers
//! with a status, then a controller stand-in node (roslibrust, playing a lab's Franka adapter)
//! checks fields, progress, a stop and that invalid commands publish nothing.
//!
//! One test function on purpose: it sets ROS_HOSTNAME for the whole process before any thread
//! starts, so every node (ours, roscore, rostopic) advertises 127.0.0.1.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)] // test code

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use noir_robot::SkillError;
use noir_robot::backend::{RobotBackend, SkillStatus};
use noir_robot::skills::{PickOrientation, SkillCommand, SkillName};
use noir_ros::msgs::{Header, JointStateMsg, PoseStamped, StdEmpty, StdString};
use noir_ros::wire::GoalMessage;
use noir_ros::{RosBackend, RosConfig, Transport};
use roslibrust::ros1::NodeHandle;

mod common;
use common::{ms, ros_installed, rostopic, start_roscore, until};

const POSE_TOPIC: &str = "/cartesian_impedance_example_controller/equilibrium_pose";

#[test]
fn ros1_backend_against_a_real_roscore() {
    if !ros_installed("ros1_backend_against_a_real_roscore") {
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
    let t0 = Instant::now();
    let core = start_roscore();
    let master_uri = core.master_uri().to_owned();

    // The message definitions match what the installed ROS says.
    for (ty, md5) in [
        ("std_msgs/String", "992ce8a1687cec8c8bd883ec73ca41d1"),
        ("std_msgs/Empty", "d41d8cd98f00b204e9800998ecf8427e"),
        (
            "geometry_msgs/PoseStamped",
            "d3812c3cbc69362b77dc0b19b345f8f5",
        ),
        ("std_msgs/Header", "2176decaecbce78abc3b96ef049fabed"),
    ] {
        let out = Command::new("rosmsg").args(["md5", ty]).output().unwrap();
        assert_eq!(String::from_utf8_lossy(&out.stdout).trim(), md5, "{ty}");
    }
    use roslibrust::RosMessageType;
    assert_eq!(
        StdString::DESCRIPTION.md5sum,
        "992ce8a1687cec8c8bd883ec73ca41d1"
    );
    assert_eq!(
        PoseStamped::DESCRIPTION.md5sum,
        "d3812c3cbc69362b77dc0b19b345f8f5"
    );
    assert_eq!(
        Header::DESCRIPTION.md5sum,
        "2176decaecbce78abc3b96ef049fabed"
    );

    let config = RosConfig {
        transport: Transport::Ros1,
        master_uri: master_uri.clone(),
        topics: noir_ros::Topics {
            pose_goal: POSE_TOPIC.into(),
            ..Default::default()
        },
        connect_timeout_s: 2.0,
        // Long enough for rostopic (Python) to start and subscribe while the goal repeats.
        wait_for_controller_s: 15.0,
        ..Default::default()
    };
    // The master takes a moment to come up: retry the connection until it answers.
    let connect = |config: RosConfig| async move {
        loop {
            match RosBackend::connect(config.clone()).await {
                Ok(b) => break b,
                Err(e) => {
                    assert!(
                        t0.elapsed() < Duration::from_secs(20),
                        "roscore never came up: {e}"
                    );
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
            }
        }
    };
    let mut backend = connect(config.clone()).await;
    eprintln!(
        "roscore up and backend connected after {:.0} ms",
        ms(t0.elapsed())
    );
    let topics = backend.topics().clone();
    assert_eq!(topics.command, "/noir/skill/command");

    // 1. No controller: a valid goal is repeated, then given up visibly, not lost silently.
    let reach = SkillCommand::Reaching {
        position_m: [0.5, 0.1, 0.3],
        rpy_rad: [std::f64::consts::PI, 0.0, 0.0],
    };
    {
        let mut lonely = connect(RosConfig {
            node_name: "/noir_lonely".into(),
            namespace: "/lonely".into(),
            wait_for_controller_s: 0.5,
            ..config.clone()
        })
        .await;
        let t = Instant::now();
        lonely.start_skill(&reach).unwrap();
        let s = lonely.wait_settled(Duration::from_secs(3)).await;
        assert!(
            matches!(s, SkillStatus::Interrupted { waypoint: 0, .. }),
            "{s:?}"
        );
        let e = lonely.last_error().unwrap().to_string();
        assert!(
            e.contains("no controller answered on /lonely/skill/command"),
            "{e}"
        );
        eprintln!(
            "no controller: goal given up after {:.0} ms",
            ms(t.elapsed())
        );
    }

    // 2. Debian's rostopic reads the goal, the pose goal and the heartbeat off the wire;
    // rostopic pub answers.
    let echo_beat = rostopic(&core, &["echo", "-n", "2", &topics.heartbeat])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let echo_cmd = rostopic(&core, &["echo", "-n", "1", &topics.command])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let echo_pose = rostopic(&core, &["echo", "-n", "1", POSE_TOPIC])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    backend.start_skill(&reach).unwrap();
    let goal_id = backend.goal_id().unwrap();
    let echo_cmd = tokio::task::spawn_blocking(move || echo_cmd.wait_with_output())
        .await
        .unwrap()
        .unwrap();
    let text = String::from_utf8_lossy(&echo_cmd.stdout).to_string();
    assert!(echo_cmd.status.success(), "{text}");
    // rostopic prints `data: "<json with escaped quotes>"` as YAML, folding long strings with
    // an escaped line break (`\` at the end of a line, the rest indented on the next).
    let after = text.split_once("data: ").expect("a data field").1;
    let scalar = after.split("\n---").next().unwrap();
    let mut unfolded = String::new();
    for line in scalar.lines() {
        match line.trim_start().strip_suffix('\\') {
            Some(part) => unfolded.push_str(part),
            None => unfolded.push_str(line.trim_start()),
        }
    }
    let json: String = serde_json::from_str(&unfolded).unwrap();
    let goal: GoalMessage = serde_json::from_str(&json).unwrap();
    assert_eq!(goal.goal_id, goal_id);
    assert_eq!(goal.command, reach);
    let echo_pose = tokio::task::spawn_blocking(move || echo_pose.wait_with_output())
        .await
        .unwrap()
        .unwrap();
    let pose_text = String::from_utf8_lossy(&echo_pose.stdout).to_string();
    assert!(
        pose_text.contains("frame_id: \"panda_link0\""),
        "{pose_text}"
    );
    assert!(
        pose_text.contains("x: 0.5") && pose_text.contains("y: 0.1"),
        "{pose_text}"
    );
    // Pointing down (roll = pi): the quaternion is (1, 0, 0, ~0).
    assert!(pose_text.contains("x: 1.0"), "{pose_text}");
    let echo_beat = tokio::task::spawn_blocking(move || echo_beat.wait_with_output())
        .await
        .unwrap()
        .unwrap();
    let beat_text = String::from_utf8_lossy(&echo_beat.stdout).to_string();
    assert!(echo_beat.status.success(), "{beat_text}");
    // Two consecutive heartbeats: seq counts up by one, the frame names this backend's run.
    let seqs: Vec<u64> = beat_text
        .lines()
        .filter_map(|l| l.trim().strip_prefix("seq: "))
        .map(|v| v.parse().unwrap())
        .collect();
    assert_eq!(seqs.len(), 2, "{beat_text}");
    assert_eq!(seqs[1], seqs[0] + 1, "{beat_text}");
    let run = goal_id.rsplit_once('-').unwrap().0;
    assert!(
        beat_text.contains(&format!("frame_id: \"{run}\"")),
        "{beat_text}"
    );
    assert!(beat_text.contains("secs: 1"), "{beat_text}");
    assert!(backend.status().is_running(), "{:?}", backend.status());
    let done = format!(r#"data: '{{"goal_id":"{goal_id}","state":"done","held_object":null}}'"#);
    let t_pub = Instant::now();
    let pub_out = rostopic(
        &core,
        &["pub", "-1", &topics.status, "std_msgs/String", &done],
    )
    .stdout(Stdio::null())
    .stderr(Stdio::piped())
    .spawn()
    .unwrap();
    let s = backend.wait_settled(Duration::from_secs(15)).await;
    assert_eq!(
        s,
        SkillStatus::Done {
            skill: SkillName::Reaching,
            held_object: None
        }
    );
    assert!(backend.goal_acknowledged());
    eprintln!(
        "rostopic echo decoded the goal, the pose goal and two heartbeats; rostopic pub's status arrived {:.0} ms after launching it",
        ms(t_pub.elapsed())
    );
    let _ = tokio::task::spawn_blocking(move || pub_out.wait_with_output()).await;

    // 3. A controller stand-in node: what a lab's Franka adapter does.
    let lab = NodeHandle::new(&master_uri, "/lab_controller")
        .await
        .unwrap();
    let mut commands = lab
        .subscribe::<StdString>(&topics.command, 8)
        .await
        .unwrap();
    let mut stops = lab.subscribe::<StdEmpty>(&topics.stop, 8).await.unwrap();
    let mut poses = lab.subscribe::<PoseStamped>(POSE_TOPIC, 8).await.unwrap();
    let status = lab
        .advertise::<StdString>(&topics.status, 8, false)
        .await
        .unwrap();
    let send = |json: String| {
        let status = &status;
        async move { status.publish(&StdString { data: json }).await.unwrap() }
    };

    // 3a. A valid goal arrives with every field (repeated until acknowledged, so the stand-in
    // gets it once its connection is up); progress and the result come back.
    let pick = SkillCommand::Picking {
        position_m: [0.55, -0.12, 0.03],
        orientation: PickOrientation::Side,
    };
    let t_send = Instant::now();
    backend.start_skill(&pick).unwrap();
    let msg = tokio::time::timeout(Duration::from_secs(10), commands.next())
        .await
        .expect("the goal arrives")
        .unwrap()
        .unwrap();
    let first_delivery = t_send.elapsed();
    let v: serde_json::Value = serde_json::from_str(&msg.data).unwrap();
    let id = backend.goal_id().unwrap();
    assert_eq!(
        v,
        serde_json::json!({"goal_id": id, "robot": "franka",
            "command": {"skill": "picking", "position_m": [0.55, -0.12, 0.03], "orientation": "side"}})
    );
    assert_eq!(
        backend.start_skill(&reach),
        Err(SkillError::Busy {
            skill: SkillName::Reaching,
            running: SkillName::Picking
        })
    );
    // The stand-in acknowledges (again until our subscription to it is connected).
    let t_ack = Instant::now();
    while !backend.goal_acknowledged() {
        assert!(
            t_ack.elapsed() < Duration::from_secs(10),
            "never acknowledged"
        );
        send(format!(
            r#"{{"goal_id":"{id}","state":"running","waypoint":0,"n_waypoints":4}}"#
        ))
        .await;
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    eprintln!(
        "stand-in connected: first goal delivery {:.0} ms, acknowledged after {:.0} ms more",
        ms(first_delivery),
        ms(t_ack.elapsed())
    );
    // Once acknowledged the goal is not sent again: drain what was in flight.
    while tokio::time::timeout(Duration::from_millis(300), commands.next())
        .await
        .is_ok()
    {}
    // Picking has no pose goal: nothing on the pose topic.
    assert!(
        tokio::time::timeout(Duration::from_millis(100), poses.next())
            .await
            .is_err()
    );
    // A stale goal's status is ignored.
    let ignored = backend.stats().statuses_ignored;
    send(format!(r#"{{"goal_id":"{goal_id}","state":"done"}}"#)).await;
    let t_status = Instant::now();
    send(format!(
        r#"{{"goal_id":"{id}","state":"running","waypoint":1,"n_waypoints":4}}"#
    ))
    .await;
    assert!(
        backend
            .wait_for(Duration::from_secs(5), |s| matches!(
                s,
                SkillStatus::Running {
                    waypoint: 1,
                    n_waypoints: 4,
                    ..
                }
            ))
            .await,
        "{:?}",
        backend.status()
    );
    let status_lat = t_status.elapsed();
    assert_eq!(backend.stats().statuses_ignored, ignored + 1);
    // The blocking trait method sees the same: `advance` waits for real time.
    let s = tokio::task::block_in_place(|| backend.advance(0.05));
    assert!(
        matches!(s, SkillStatus::Running { waypoint: 1, .. }),
        "{s:?}"
    );
    send(format!(
        r#"{{"goal_id":"{id}","state":"done","held_object":"cup"}}"#
    ))
    .await;
    let s = tokio::task::block_in_place(|| backend.advance(5.0));
    assert_eq!(
        s,
        SkillStatus::Done {
            skill: SkillName::Picking,
            held_object: Some("cup".into())
        }
    );
    assert_eq!(backend.state().held_object.as_deref(), Some("cup"));

    // 3b. Invalid commands publish nothing: out of the workspace, not finite, the other
    // robot's skill. The status stays as it was.
    let bad = SkillCommand::Picking {
        position_m: [2.0, 0.0, 0.05],
        orientation: PickOrientation::TopDown,
    };
    let e = backend.start_skill(&bad).unwrap_err();
    assert!(
        matches!(&e, SkillError::OutOfRange { parameter, component, .. } if parameter == "position_m" && component == "x"),
        "{e}"
    );
    let nan = SkillCommand::Reaching {
        position_m: [0.5, f64::NAN, 0.3],
        rpy_rad: [0.0; 3],
    };
    assert!(backend.start_skill(&nan).is_err());
    let e = backend
        .start_skill(&SkillCommand::Navigating {
            pose_id: "kitchen".into(),
        })
        .unwrap_err();
    assert!(matches!(e, SkillError::WrongRobot { .. }), "{e}");
    let nothing = tokio::time::timeout(Duration::from_millis(500), commands.next()).await;
    assert!(
        nothing.is_err(),
        "an invalid command reached the command topic: {nothing:?}"
    );
    assert_eq!(backend.status(), s, "a refused command changed the status");

    // 3c. Reaching: the stock controller's pose goal arrives too.
    backend.start_skill(&reach).unwrap();
    let p = tokio::time::timeout(Duration::from_secs(5), poses.next())
        .await
        .expect("the pose goal arrives")
        .unwrap()
        .unwrap();
    assert_eq!(p.header.frame_id, "panda_link0");
    assert_eq!(
        [p.pose.position.x, p.pose.position.y, p.pose.position.z],
        [0.5, 0.1, 0.3]
    );
    assert!((p.pose.orientation.x.abs() - 1.0).abs() < 1e-9, "{p:?}");
    let _ = commands.next().await;

    // 3c'. Interrupt: the stop reaches the controller at once; the status says interrupted.
    send(format!(
        r#"{{"goal_id":"{}","state":"running","waypoint":2,"n_waypoints":5}}"#,
        backend.goal_id().unwrap()
    ))
    .await;
    assert!(
        backend
            .wait_for(Duration::from_secs(5), |s| matches!(
                s,
                SkillStatus::Running { waypoint: 2, .. }
            ))
            .await
    );
    let t_stop = Instant::now();
    backend.interrupt();
    // Not stopped until the controller says so: asked, not confirmed.
    assert_eq!(
        backend.status(),
        SkillStatus::Running {
            skill: SkillName::Reaching,
            waypoint: 2,
            n_waypoints: 5
        }
    );
    assert!(!backend.stop_confirmed());
    tokio::time::timeout(Duration::from_secs(5), stops.next())
        .await
        .expect("the stop arrives")
        .unwrap()
        .unwrap();
    let stop_lat = t_stop.elapsed();
    // The robot moves on until it stops: its progress is still reported, the stop still
    // unconfirmed, and another goal is refused meanwhile.
    send(format!(
        r#"{{"goal_id":"{}","state":"running","waypoint":3,"n_waypoints":5}}"#,
        backend.goal_id().unwrap()
    ))
    .await;
    assert!(
        backend
            .wait_for(Duration::from_secs(5), |s| matches!(
                s,
                SkillStatus::Running { waypoint: 3, .. }
            ))
            .await,
        "{:?}",
        backend.status()
    );
    assert!(!backend.stop_confirmed());
    assert!(matches!(
        backend.start_skill(&pick),
        Err(SkillError::Busy { .. })
    ));
    // The controller confirms where it stopped; the stop is then no longer repeated.
    send(format!(
        r#"{{"goal_id":"{}","state":"interrupted","waypoint":3}}"#,
        backend.goal_id().unwrap()
    ))
    .await;
    assert!(
        backend
            .wait_for(Duration::from_secs(5), |s| matches!(
                s,
                SkillStatus::Interrupted { waypoint: 3, .. }
            ))
            .await
    );
    assert!(backend.stop_confirmed());
    while tokio::time::timeout(Duration::from_millis(300), stops.next())
        .await
        .is_ok()
    {}
    assert!(
        tokio::time::timeout(Duration::from_millis(300), stops.next())
            .await
            .is_err(),
        "the stop is still repeated after the controller confirmed it"
    );

    // 3d. The driver's joint states reach `state()`; the fingers give the gripper opening.
    let joint_pub = lab
        .advertise::<JointStateMsg>("/joint_states", 8, false)
        .await
        .unwrap();
    let names = [
        "panda_joint1",
        "panda_joint4",
        "panda_finger_joint1",
        "panda_finger_joint2",
    ];
    let js = JointStateMsg {
        name: names.iter().map(|n| n.to_string()).collect(),
        position: vec![0.1, -2.0, 0.02, 0.02],
        velocity: vec![0.0, 0.5, 0.0, 0.0],
        ..Default::default()
    };
    // Repeated until our subscription's connection is up (the driver publishes at a rate anyway).
    let t_js = Instant::now();
    while backend.state().joints.is_empty() {
        assert!(
            t_js.elapsed() < Duration::from_secs(10),
            "no joint state arrived"
        );
        joint_pub.publish(&js).await.unwrap();
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let st = backend.state();
    assert_eq!(st.joints.len(), 4);
    assert_eq!(st.joints[1].name, "panda_joint4");
    assert_eq!((st.joints[1].position, st.joints[1].velocity), (-2.0, 0.5));
    assert!(
        (st.gripper_opening_m - 0.04).abs() < 1e-12,
        "{}",
        st.gripper_opening_m
    );

    // 3e. The controller aborts a goal: interrupted, with its reason kept.
    backend.start_skill(&pick).unwrap();
    let _ = commands.next().await;
    send(format!(
        r#"{{"goal_id":"{}","state":"aborted","reason":"joint 4 limit"}}"#,
        backend.goal_id().unwrap()
    ))
    .await;
    let s = backend.wait_settled(Duration::from_secs(5)).await;
    assert!(matches!(s, SkillStatus::Interrupted { .. }), "{s:?}");
    assert!(
        backend
            .last_error()
            .unwrap()
            .to_string()
            .contains("joint 4 limit")
    );
    // And a malformed status is reported, not acted on.
    send("{not json".into()).await;
    until(
        "the bad status to be reported",
        Duration::from_secs(5),
        || {
            backend
                .last_error()
                .is_some_and(|e| e.to_string().contains("unreadable message"))
        },
    )
    .await;

    eprintln!(
        "ROS 1 over roscore (connected): status back {:.2} ms, stop {:.2} ms",
        ms(status_lat),
        ms(stop_lat)
    );
    drop(backend);
    drop(lab);
    drop(core);
}
