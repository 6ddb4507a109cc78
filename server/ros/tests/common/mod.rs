//! Shared by the ROS tests: a real roscore (noir_ros::roscore) and the ROS tools beside it, and
//! the Python with Cyclone DDS that plays the ROS 2 peers.

#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)] // test code; not every test uses all

use std::process::Command;
use std::time::{Duration, Instant};

pub use noir_ros::roscore::Roscore;

pub fn start_roscore() -> Roscore {
    Roscore::start(Duration::from_secs(20)).unwrap()
}

pub fn rostopic(core: &Roscore, args: &[&str]) -> Command {
    let mut cmd = Command::new("rostopic");
    cmd.args(args);
    core.env(&mut cmd);
    cmd
}

pub fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

pub async fn until(what: &str, timeout: Duration, mut cond: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !cond() {
        assert!(t0.elapsed() < timeout, "timed out waiting for {what}");
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

/// Whether roscore and rostopic are installed; prints the SKIPPED line when not.
pub fn ros_installed(test: &str) -> bool {
    use noir_ros::roscore::on_path;
    if on_path("roscore").is_some() && on_path("rostopic").is_some() {
        return true;
    }
    noir_testkit::skip(
        test,
        "roscore not found (scripts/setup installs Debian's ros-core)",
    );
    false
}

/// build/ros-venv's Python when it has Cyclone DDS (the ROS 2 tests' independent peer);
/// a skip naming scripts/setup when not.
pub fn cyclonedds_python(test: &str) -> Option<std::path::PathBuf> {
    let py = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../build/ros-venv/bin/python");
    let ok = Command::new(&py)
        .args(["-c", "import cyclonedds.domain"])
        .status()
        .is_ok_and(|s| s.success());
    if !ok {
        noir_testkit::skip(test, "build/ros-venv has no cyclonedds (run scripts/setup)");
        return None;
    }
    Some(py)
}
