//! Camera in, masks from perception, over DDS: `noir robot-sim --middleware ros2`'s stand-in
//! (the task's Franka simulator behind the ROS 2 controller, its camera view published as a
//! ROS 2 RGB-D driver would: rgb8, 16UC1 depth, CameraInfo, /tf_static) and the server's side
//! (`perception::ros_camera::RosCameraScene`: the newest frame from the topics, masks from the
//! tabletop segmentation, no simulator state). The masks are matched to the ground-truth id
//! buffer of the same scene rendered here; IoU, frame-to-scene latency and a skill moving what
//! the camera shows are reported. In a private network namespace.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)] // test code

use std::path::PathBuf;
use std::time::{Duration, Instant};

use noir_robot::FrankaSim;
use noir_robot::backend::{RobotBackend, SkillStatus};
use noir_ros::ros2::camera::CameraSubscriber;
use noir_ros::ros2::msgs::Time;
use noir_ros::{RosBackend, RosConfig, Transport};
use noir_server::camera::Camera;
use noir_server::camera::robot_view::{HullMeshes, franka_scene};
use noir_server::perception::ros_camera::RosCameraScene;
use noir_server::perception::tabletop::TabletopParams;
use noir_server::session::stand_in;
use noir_server::tasks::tasks_check;

fn tasks_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../config/tasks")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_stand_in_s_camera_reaches_the_server_and_its_masks_come_from_depth() {
    const NAME: &str = "the_stand_in_s_camera_reaches_the_server_and_its_masks_come_from_depth";
    if !noir_testkit::in_private_network(NAME) {
        return;
    }
    let Ok(mut gt_camera) = Camera::new(640, 480) else {
        noir_testkit::skip(
            NAME,
            "no Vulkan adapter for the simulator's camera (scripts/setup)",
        );
        return;
    };
    let task = tasks_check::load_task(&tasks_dir(), "PourTea").unwrap();
    let ros = RosConfig {
        transport: Transport::Ros2,
        connect_timeout_s: 20.0,
        wait_for_controller_s: 10.0,
        ..RosConfig::default()
    };
    let robot = stand_in::start_ros2_with_camera(&task, &ros).unwrap();
    assert_eq!(robot.domain_id, Some(0));

    let (_context, mut node, _) = noir_ros::ros2::open_node(&ros).unwrap();
    let scene = RosCameraScene::new(
        CameraSubscriber::new(&mut node, &ros.camera).unwrap(),
        TabletopParams::default(),
    );
    let t0 = Instant::now();
    // Transport: how old the newest frame is when it is looked at (rendering to reception).
    let mut ages_ms = Vec::new();
    while ages_ms.len() < 10 && t0.elapsed() < Duration::from_secs(30) {
        if let Some(f) = scene.latest_frame() {
            ages_ms.push((Time::now().as_secs_f64() - f.stamp.as_secs_f64()) * 1e3);
        }
        tokio::time::sleep(stand_in::CAMERA_PERIOD / 2 + Duration::from_millis(37)).await;
    }
    ages_ms.sort_by(f64::total_cmp);
    eprintln!(
        "newest frame's age when read (stamp to now, includes up to one 200 ms period): median {:.0} ms, max {:.0} ms",
        ages_ms.get(ages_ms.len() / 2).copied().unwrap_or(f64::NAN),
        ages_ms.last().copied().unwrap_or(f64::NAN)
    );
    let t_seg = Instant::now();
    let captured = loop {
        match scene.capture_frame() {
            Ok(c) => break c,
            Err(e) => {
                assert!(
                    t0.elapsed() < Duration::from_secs(30),
                    "no scene from ROS 2: {e}"
                );
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
        }
    };
    eprintln!(
        "capture (segmentation of the newest frame, this build): {:.0} ms, {} segments",
        t_seg.elapsed().as_secs_f64() * 1e3,
        captured.segments.len()
    );

    // Ground truth: the same task scene, untouched (no skill ran yet), rendered here.
    let sim = FrankaSim::new(&task.scene).unwrap();
    let (gt_scene, selectable) = franka_scene(&sim, &task.scene.table, &mut HullMeshes::default());
    let gt = gt_camera.render(&gt_scene).unwrap();
    assert_eq!(
        captured.frame.rgb, gt.rgb,
        "the page's image is the camera's frame, pixel for pixel"
    );
    let mut ious = Vec::new();
    let mut used = vec![false; captured.segments.len()];
    for (mask_id, object_id, _) in &selectable {
        let gt_px: Vec<bool> = gt.ids.iter().map(|v| v == mask_id).collect();
        let area = gt_px.iter().filter(|&&b| b).count();
        if area < 200 {
            continue; // out of view, or a flat patch the depth cannot see
        }
        let best = captured
            .segments
            .iter()
            .enumerate()
            .filter(|(i, _)| !used[*i])
            .map(|(i, s)| {
                let m = &s.mask.inside;
                let inter = m.iter().zip(&gt_px).filter(|(a, b)| **a && **b).count();
                let union = m.iter().zip(&gt_px).filter(|(a, b)| **a || **b).count();
                (i, inter as f64 / union.max(1) as f64)
            })
            .max_by(|a, b| a.1.total_cmp(&b.1));
        let iou = best.map_or(0.0, |(i, iou)| {
            if iou > 0.3 {
                used[i] = true;
            }
            iou
        });
        eprintln!("{object_id}: {area} px, IoU {iou:.3}");
        ious.push((object_id.clone(), iou));
    }
    assert!(!ious.is_empty());
    let seen: Vec<f64> = ious.iter().map(|(_, i)| *i).filter(|&i| i > 0.3).collect();
    let mean = seen.iter().sum::<f64>() / seen.len().max(1) as f64;
    eprintln!(
        "{} of {} objects segmented, mean IoU {mean:.3}",
        seen.len(),
        ious.len()
    );
    assert!(seen.len() * 2 >= ious.len(), "most objects found: {ious:?}");
    assert!(mean > 0.9, "{ious:?}");

    // A skill on the stand-in moves what its camera shows: the next scene differs.
    let mut backend = RosBackend::connect(ros.clone()).await.unwrap();
    backend
        .start_skill(&noir_robot::skills::SkillCommand::Reaching {
            position_m: [0.45, 0.0, 0.3],
            rpy_rad: [std::f64::consts::PI, 0.0, 0.0],
        })
        .unwrap();
    let s = backend.wait_settled(Duration::from_secs(60)).await;
    assert!(matches!(s, SkillStatus::Done { .. }), "{s:?}");
    tokio::time::sleep(stand_in::CAMERA_PERIOD * 3).await;
    let after = scene.capture_frame().unwrap();
    assert_ne!(
        after.frame.rgb, captured.frame.rgb,
        "the arm moved in the camera's view"
    );
    drop(backend);
    drop(robot);
}
