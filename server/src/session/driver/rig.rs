//! The robot a session drives: the lab's ROS robot, checked against the task, or the simulator.

use super::*;

/// `[robot.ros]` as `task` needs it: refused, naming the key, when the robot is not the task's
/// or lacks a pose the task names; a Tiago without named poses is sent the task's own (the
/// simulator's floor plan).
pub fn ros_config_for(
    task: &Task,
    ros: &noir_ros::RosConfig,
) -> Result<noir_ros::RosConfig, String> {
    let wanted = match task.robot {
        tasks_check::TaskRobot::Franka => RobotKind::Franka,
        tasks_check::TaskRobot::Tiago => RobotKind::Tiago,
    };
    if ros.robot != wanted {
        return Err(format!(
            "the task is for the {wanted:?}, and robot.ros.robot is {:?}",
            ros.robot
        ));
    }
    let mut ros = ros.clone();
    if wanted == RobotKind::Tiago && ros.named_poses.is_empty() {
        ros.named_poses = task
            .poses
            .iter()
            .map(|p| {
                let pose = noir_ros::NamedPose {
                    position_m: [p.x_m, p.y_m, 0.0],
                    yaw_rad: p.yaw_rad,
                };
                (p.id.clone(), pose)
            })
            .collect();
    }
    let missing: Vec<&str> = task
        .poses
        .iter()
        .map(|p| p.id.as_str())
        .filter(|id| !ros.named_poses.contains_key(*id))
        .collect();
    if !missing.is_empty() {
        return Err(format!(
            "robot.ros.named_poses lacks the task's poses {missing:?}"
        ));
    }
    Ok(ros)
}

/// The lab's robot for `task` when `[robot] backend = "ros"`, checked against the task and
/// connected (before any calibration, so a wrong setting is found at once); `None` for the
/// simulator.
pub async fn connect_robot(
    task: &Task,
    config: &RobotSection,
) -> Result<Option<RosBackend>, SessionFailure> {
    if config.backend == RobotBackendKind::Sim {
        return Ok(None);
    }
    let fail = |reason: String| SessionFailure::Task {
        task: task.name.clone(),
        reason,
    };
    let ros = ros_config_for(task, &config.ros).map_err(fail)?;
    RosBackend::connect(ros)
        .await
        .map(Some)
        .map_err(|e| fail(format!("robot.ros: {e}")))
}
