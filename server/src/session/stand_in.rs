//! A stand-in for a lab's robot: NOIR's reference controller (`noir_ros::controller` on ROS 1,
//! `noir_ros::ros2::controller` serving the Skill action on ROS 2) with the task's simulator
//! behind it, paced to real time, on the master of `[robot.ros]` or on a roscore of its own
//! (ROS 1), or on the DDS domain of `[robot.ros.ros2]` (ROS 2). `noir robot-sim` runs it, so that the
//! ROS path of a session (`[robot] backend = "ros"`) can be tried, and is tested, without a
//! robot. It keeps the deadman of the contract (`[robot.ros] deadman_timeout_s`, 0.3 s): a
//! skill halts when the server's heartbeat stops (a `kill -9` of the server mid-skill), and a
//! goal is refused while none arrives.

use std::time::{Duration, Instant};

use noir_robot::backend::RobotBackend;
use noir_robot::skills::RobotKind;
use noir_ros::controller::{ControllerHandle, Pacing, spawn_controller};
use noir_ros::ros2::controller::{Ros2Controller, spawn_ros2_controller};
use noir_ros::roscore::Roscore;
use noir_ros::{RosConfig, RosError};

use crate::tasks::tasks_check::TaskError;

/// The controller node's name.
pub const NODE_NAME: &str = "/noir_robot_sim";

/// Which ROS the stand-in speaks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Middleware {
    /// ROS 1: the topic contract on a master.
    Ros1,
    /// ROS 2: the `noir_msgs/action/Skill` action over DDS.
    Ros2,
}

/// A running stand-in; dropping it stops the node (and its roscore, if it started one).
#[derive(Debug)]
pub struct StandIn {
    /// ROS 1: the master the node is registered with (empty on ROS 2).
    pub master_uri: String,
    /// ROS 2: the DDS domain it joined.
    pub domain_id: Option<u16>,
    /// The robot it plays.
    pub robot: RobotKind,
    _controller: Controller,
    // Dropped after the node.
    _roscore: Option<Roscore>,
}

#[derive(Debug)]
enum Controller {
    Ros1(#[allow(dead_code)] ControllerHandle),
    Ros2(#[allow(dead_code)] Ros2Controller),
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
    let pacing = real_time();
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
        domain_id: None,
        robot: kind,
        _controller: Controller::Ros1(controller),
        _roscore: roscore,
    })
}

/// 50 ms of robot time, then 50 ms of sleep: about real time, as a robot moves.
fn real_time() -> Pacing {
    Pacing {
        step_s: 0.05,
        sleep: Duration::from_millis(50),
    }
}

/// Starts the ROS 2 controller for the robot `make` builds, serving `ros`'s action on its
/// domain (`ros.ros2.domain_id`, else `ROS_DOMAIN_ID`). No master: DDS discovers peers itself.
pub fn start_ros2(
    make: impl FnOnce() -> Result<Box<dyn RobotBackend + Send>, StandInError>,
    ros: &RosConfig,
) -> Result<StandIn, StandInError> {
    let robot = make()?;
    let kind = robot.robot();
    let mut ros = ros.clone();
    ros.robot = kind;
    let controller = spawn_ros2_controller(robot, &ros, NODE_NAME, real_time())?;
    Ok(StandIn {
        master_uri: String::new(),
        domain_id: Some(controller.domain_id),
        robot: kind,
        _controller: Controller::Ros2(controller),
        _roscore: None,
    })
}
