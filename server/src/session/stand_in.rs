//! A stand-in for a lab's robot on ROS 1: NOIR's reference controller node
//! (`noir_ros::controller`) with the task's simulator behind it, paced to real time, on the
//! master of `[robot.ros]` or on a roscore of its own. `noir robot-sim` runs it, so that the
//! ROS path of a session (`[robot] backend = "ros"`) can be tried, and is tested, without a
//! robot. It keeps the deadman of the contract (`[robot.ros] deadman_timeout_s`, 0.3 s): a
//! skill halts when the server's heartbeat stops (a `kill -9` of the server mid-skill), and a
//! goal is refused while none arrives.

use std::time::{Duration, Instant};

use noir_robot::backend::RobotBackend;
use noir_robot::skills::RobotKind;
use noir_ros::controller::{ControllerHandle, Pacing, spawn_controller};
use noir_ros::roscore::Roscore;
use noir_ros::{RosConfig, RosError};

use crate::tasks::tasks_check::TaskError;

/// The controller node's name.
pub const NODE_NAME: &str = "/noir_robot_sim";

/// A running stand-in; dropping it stops the node (and its roscore, if it started one).
#[derive(Debug)]
pub struct StandIn {
    /// The master the node is registered with.
    pub master_uri: String,
    /// The robot it plays.
    pub robot: RobotKind,
    _controller: ControllerHandle,
    // Dropped after the node.
    _roscore: Option<Roscore>,
}

/// Why the stand-in did not start.
#[derive(Debug, thiserror::Error)]
pub enum StandInError {
    #[error(transparent)]
    Task(#[from] TaskError),
    #[error(transparent)]
    Ros(#[from] RosError),
}

/// Starts the controller node for the robot `make` builds (`tasks_check::simulator`) with `ros`'s
/// topics, on `ros`'s master or, with `own_roscore`, on a roscore started here. The master may
/// still be coming up: the node is retried (with a fresh robot) for up to 20 s.
pub async fn start(
    mut make: impl FnMut() -> Result<Box<dyn RobotBackend + Send>, StandInError>,
    ros: &RosConfig,
    own_roscore: bool,
) -> Result<StandIn, StandInError> {
    let roscore = if own_roscore {
        Some(Roscore::start(Duration::from_secs(20))?)
    } else {
        None
    };
    let mut ros = ros.clone();
    if let Some(core) = &roscore {
        core.master_uri().clone_into(&mut ros.master_uri);
    }
    // The first robot built serves the first attempt too: a simulator is not cheap to build.
    let first = make()?;
    let kind = first.robot();
    let mut robot = Some(first);
    ros.robot = kind;
    // 50 ms of robot time, then 50 ms of sleep: about real time, as a robot moves.
    let pacing = Pacing {
        step_s: 0.05,
        sleep: Duration::from_millis(50),
    };
    let t0 = Instant::now();
    let controller = loop {
        let r = match robot.take() {
            Some(r) => r,
            None => make()?,
        };
        match spawn_controller(r, &ros, NODE_NAME, pacing).await {
            Ok(c) => break c,
            Err(e) => {
                if t0.elapsed() > Duration::from_secs(20) {
                    return Err(e.into());
                }
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        }
    };
    Ok(StandIn {
        master_uri: ros.master_uri,
        robot: kind,
        _controller: controller,
        _roscore: roscore,
    })
}
