//! The robot's camera over ROS 2 against an independent DDS implementation (Cyclone DDS's
//! Python binding, tests/peers/ros2_camera_peer.py): NOIR reads a driver's bgr8 colour with row
//! padding, 16UC1 depth with a hole, CameraInfo and latched /tf_static into its own layout, and
//! a peer reads what NOIR's stand-in camera publishes. Each test in a private network namespace.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)] // test code

use std::path::PathBuf;
use std::process::Stdio;
use std::time::{Duration, Instant};

use noir_robot::Pose;
use noir_ros::RosConfig;
use noir_ros::ros2::camera::{CameraPublisher, CameraSubscriber, CameraTopics, RgbdFrame};
use noir_ros::ros2::msgs::Time;
use noir_ros::ros2::open_node;
use tokio::io::{AsyncBufReadExt, BufReader};
use tokio::process::Command;

mod common;

fn python(test: &str) -> Option<PathBuf> {
    common::cyclonedds_python(test)
}

fn peer() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/peers/ros2_camera_peer.py")
}

/// The peer's pattern (ros2_camera_peer.py `pattern`), 4×3.
fn pattern() -> (Vec<u8>, Vec<Option<u16>>) {
    let mut rgb = Vec::new();
    let mut depth = Vec::new();
    for y in 0..3u32 {
        for x in 0..4u32 {
            rgb.extend([
                ((x * 40 + 10) % 256) as u8,
                ((y * 70 + 20) % 256) as u8,
                ((x * y * 13 + 30) % 256) as u8,
            ]);
            depth.push(((x, y) != (3, 0)).then(|| (700 + 10 * x + 100 * y) as u16));
        }
    }
    (rgb, depth)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_ros2_rgbd_camera_is_read_in_noir_s_layout() {
    const NAME: &str = "a_ros2_rgbd_camera_is_read_in_noir_s_layout";
    if !noir_testkit::in_private_network(NAME) {
        return;
    }
    let Some(py) = python(NAME) else { return };
    let mut child = Command::new(&py)
        .arg(peer())
        .arg("publish")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .kill_on_drop(true)
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let ready = tokio::time::timeout(Duration::from_secs(20), lines.next_line()).await;
    assert!(
        matches!(ready, Ok(Ok(Some(_)))),
        "the camera peer did not start"
    );
    let (_context, mut node, _) = open_node(&RosConfig::default()).unwrap();
    let camera = CameraSubscriber::new(&mut node, &CameraTopics::default()).unwrap();
    let t0 = Instant::now();
    let frame = loop {
        if let Some(f) = camera.latest().filter(|f| f.camera_to_base.is_some()) {
            break f;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "no full frame; last error {:?}",
            camera.last_error()
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    eprintln!(
        "first full frame after {:.0} ms",
        t0.elapsed().as_secs_f64() * 1e3
    );
    let (rgb, depth_mm) = pattern();
    assert_eq!((frame.width_px, frame.height_px), (4, 3));
    assert_eq!(frame.rgb, rgb, "bgr8 with padding read as RGB");
    for (got, want) in frame.depth_m.iter().zip(&depth_mm) {
        match want {
            None => assert!(got.is_nan(), "a hole stays a hole: {got}"),
            Some(mm) => assert!(
                (got - f32::from(*mm) * 1e-3).abs() < 1e-6,
                "{got} vs {mm} mm"
            ),
        }
    }
    assert_eq!(frame.k, [500.0, 0.0, 1.5, 0.0, 510.0, 1.0, 0.0, 0.0, 1.0]);
    assert_eq!(frame.frame_id, "camera_color_optical_frame");
    let pose = frame.camera_to_base.unwrap();
    assert_eq!(pose.position_m, [0.1, 0.2, 0.9]);
    assert_eq!(pose.orientation_xyzw, [1.0, 0.0, 0.0, 0.0]);
    assert!(camera.last_error().is_none(), "{:?}", camera.last_error());
    drop(child.stdin.take());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn noir_s_camera_is_read_by_a_ros2_peer() {
    const NAME: &str = "noir_s_camera_is_read_by_a_ros2_peer";
    if !noir_testkit::in_private_network(NAME) {
        return;
    }
    let Some(py) = python(NAME) else { return };
    let (_context, mut node, _) = open_node(&RosConfig::default()).unwrap();
    let publisher = CameraPublisher::new(&mut node, &CameraTopics::default()).unwrap();
    let (rgb, _) = pattern();
    let frame = RgbdFrame {
        width_px: 4,
        height_px: 3,
        rgb: rgb.clone(),
        depth_m: (0..12)
            .map(|i| {
                if i == 5 {
                    f32::NAN
                } else {
                    0.5 + 0.001 * i as f32
                }
            })
            .collect(),
        k: [520.0, 0.0, 1.5, 0.0, 521.0, 1.0, 0.0, 0.0, 1.0],
        frame_id: "camera_color_optical_frame".into(),
        stamp: Time::now(),
        camera_to_base: Some(Pose {
            position_m: [0.3, -0.1, 1.2],
            orientation_xyzw: [0.0, 1.0, 0.0, 0.0],
        }),
    };
    let publishing = tokio::spawn(async move {
        loop {
            publisher.publish(&frame).unwrap();
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    });
    let out = Command::new(&py)
        .arg(peer())
        .arg("read")
        .output()
        .await
        .unwrap();
    publishing.abort();
    let text = String::from_utf8_lossy(&out.stdout);
    eprintln!("{text}{}", String::from_utf8_lossy(&out.stderr));
    let got: serde_json::Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
    let image = &got["image"];
    assert_eq!(image["encoding"], "rgb8", "{got}");
    assert_eq!(
        (
            image["width"].as_u64(),
            image["height"].as_u64(),
            image["step"].as_u64()
        ),
        (Some(4), Some(3), Some(12))
    );
    assert_eq!(image["frame_id"], "camera_color_optical_frame");
    // The digest of the bytes NOIR sent, by the same hashlib the peer used.
    let hex: String = rgb.iter().map(|b| format!("{b:02x}")).collect();
    let o = std::process::Command::new(&py)
        .args([
            "-c",
            "import sys,hashlib;print(hashlib.sha256(bytes.fromhex(sys.argv[1])).hexdigest())",
        ])
        .arg(&hex)
        .output()
        .unwrap();
    let digest = String::from_utf8_lossy(&o.stdout).trim().to_owned();
    assert_eq!(image["sha256"], digest.as_str(), "{got}");
    assert_eq!(got["depth"]["encoding"], "16UC1");
    assert_eq!(
        got["depth"]["mm"],
        serde_json::json!([500, 501, 502, 503, 504, 0, 506, 507])
    );
    assert_eq!(
        got["info"]["k"],
        serde_json::json!([520.0, 0.0, 1.5, 0.0, 521.0, 1.0, 0.0, 0.0, 1.0])
    );
    assert_eq!(got["tf"]["parent"], "panda_link0");
    assert_eq!(got["tf"]["child"], "camera_color_optical_frame");
    assert_eq!(
        got["tf"]["translation"],
        serde_json::json!([0.3, -0.1, 1.2])
    );
}
