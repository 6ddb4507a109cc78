//! The JSON carried in `std_msgs/String` on the command and status topics, and the pose goals.
//! A lab's controller adapter reads [`GoalMessage`] and writes [`StatusMessage`].

use noir_robot::Pose;
use noir_robot::skills::{PlaceOrientation, RobotKind, SkillCommand};
use serde::{Deserialize, Serialize};

use crate::config::RosConfig;

/// One goal on the command topic.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GoalMessage {
    /// Unique per backend run (`noir-<start time ms>-<n>`); the status names it.
    pub goal_id: String,
    /// The robot the goal is for.
    pub robot: RobotKind,
    /// The skill and its parameters exactly as `noir_robot::SkillCommand` serialises them
    /// (`{"skill":"picking","position_m":[x,y,z],"orientation":"top_down"}`).
    pub command: SkillCommand,
}

/// What the controller reports about a goal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "state", rename_all = "snake_case")]
pub enum ControllerState {
    /// Executing: on waypoint `waypoint` of `n_waypoints` (both may stay 0 if unknown).
    Running {
        /// Current waypoint, 0-based.
        #[serde(default)]
        waypoint: usize,
        /// How many waypoints.
        #[serde(default)]
        n_waypoints: usize,
    },
    /// Finished.
    Done {
        /// What the gripper holds now, if the controller knows.
        #[serde(default)]
        held_object: Option<String>,
    },
    /// Stopped (after a stop message, by the deadman, or by the lab's own e-stop).
    Interrupted {
        /// The waypoint it stopped on.
        #[serde(default)]
        waypoint: usize,
        /// Why, when the controller says (`stop requested on ...`, `deadman: no heartbeat on
        /// ... for 312 ms`); left out of the JSON when unknown.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        reason: Option<String>,
    },
    /// Refused or failed on the robot's side.
    Aborted {
        /// Why.
        #[serde(default)]
        reason: String,
    },
}

/// One message on the status topic.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StatusMessage {
    /// The goal it is about; statuses of other goals are ignored.
    pub goal_id: String,
    /// Where the goal is.
    #[serde(flatten)]
    pub state: ControllerState,
}

/// The target pose a stock controller can use directly, for the skills that have one:
/// Reaching (the tool pose), Placing (where the held object's bottom centre goes, turned about
/// +z by the chosen orientation relative to how it is held) and Navigating (the named base pose).
pub fn pose_goal(command: &SkillCommand, config: &RosConfig) -> Option<Pose> {
    match command {
        SkillCommand::Reaching {
            position_m,
            rpy_rad,
        } => Some(Pose::from_rpy(*position_m, *rpy_rad)),
        SkillCommand::Placing {
            position_m,
            orientation,
        } => {
            let yaw_rad = match orientation {
                PlaceOrientation::AsHeld => 0.0,
                PlaceOrientation::TurnLeft => std::f64::consts::FRAC_PI_2,
                PlaceOrientation::TurnRight => -std::f64::consts::FRAC_PI_2,
            };
            Some(Pose::from_rpy(*position_m, [0.0, 0.0, yaw_rad]))
        }
        SkillCommand::Navigating { pose_id } => config
            .named_poses
            .get(pose_id)
            .map(|p| Pose::from_rpy(p.position_m, [0.0, 0.0, p.yaw_rad])),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use noir_robot::skills::PickOrientation;

    #[test]
    fn goal_json_is_the_skill_command_inside_an_envelope() {
        let g = GoalMessage {
            goal_id: "noir-1-1".into(),
            robot: RobotKind::Franka,
            command: SkillCommand::Picking {
                position_m: [0.5, 0.1, 0.02],
                orientation: PickOrientation::TopDown,
            },
        };
        let v: serde_json::Value = serde_json::to_value(&g).unwrap();
        assert_eq!(
            v,
            serde_json::json!({"goal_id":"noir-1-1","robot":"franka",
                "command":{"skill":"picking","position_m":[0.5,0.1,0.02],"orientation":"top_down"}})
        );
    }

    #[test]
    fn status_json_parses_every_state() {
        let s: StatusMessage = serde_json::from_str(
            r#"{"goal_id":"g","state":"running","waypoint":2,"n_waypoints":5}"#,
        )
        .unwrap();
        assert_eq!(
            s.state,
            ControllerState::Running {
                waypoint: 2,
                n_waypoints: 5
            }
        );
        let s: StatusMessage =
            serde_json::from_str(r#"{"goal_id":"g","state":"done","held_object":"cup"}"#).unwrap();
        assert_eq!(
            s.state,
            ControllerState::Done {
                held_object: Some("cup".into())
            }
        );
        let s: StatusMessage =
            serde_json::from_str(r#"{"goal_id":"g","state":"interrupted","waypoint":2}"#).unwrap();
        assert_eq!(
            s.state,
            ControllerState::Interrupted {
                waypoint: 2,
                reason: None
            }
        );
        assert_eq!(
            serde_json::to_string(&s).unwrap(),
            r#"{"goal_id":"g","state":"interrupted","waypoint":2}"#
        );
        let s: StatusMessage = serde_json::from_str(
            r#"{"goal_id":"g","state":"interrupted","waypoint":1,"reason":"deadman"}"#,
        )
        .unwrap();
        assert_eq!(
            s.state,
            ControllerState::Interrupted {
                waypoint: 1,
                reason: Some("deadman".into())
            }
        );
        let s: StatusMessage =
            serde_json::from_str(r#"{"goal_id":"g","state":"aborted"}"#).unwrap();
        assert!(matches!(s.state, ControllerState::Aborted { .. }));
        assert!(
            serde_json::from_str::<StatusMessage>(r#"{"goal_id":"g","state":"flying"}"#).is_err()
        );
    }
}
