//! What every robot backend offers the session: the simulator here, a ROS bridge later.

use serde::{Deserialize, Serialize};

use crate::error::SkillError;
use crate::pose::Pose;
use crate::scene::ObjectState;
use crate::skills::{RobotKind, SkillCommand, SkillName, SkillSchema};

/// One joint's state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JointState {
    /// The joint's name.
    pub name: String,
    /// Position, rad (revolute) or m (prismatic).
    pub position: f64,
    /// Speed, rad/s or m/s.
    pub velocity: f64,
}

/// Where a skill is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "status", rename_all = "snake_case")]
pub enum SkillStatus {
    /// Nothing has run yet.
    Idle,
    /// Running: on waypoint `waypoint` of `n_waypoints`.
    Running {
        /// The skill.
        skill: SkillName,
        /// Current waypoint, 0-based.
        waypoint: usize,
        /// How many.
        n_waypoints: usize,
    },
    /// Finished every waypoint.
    Done {
        /// The skill.
        skill: SkillName,
        /// What the gripper holds afterwards.
        held_object: Option<String>,
    },
    /// Stopped by `interrupt`; the joints hold where they were.
    Interrupted {
        /// The skill.
        skill: SkillName,
        /// The waypoint it stopped on.
        waypoint: usize,
    },
}

impl SkillStatus {
    /// Whether a skill is running.
    pub fn is_running(&self) -> bool {
        matches!(self, SkillStatus::Running { .. })
    }
}

/// A snapshot of the robot and the scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotState {
    /// Which robot.
    pub robot: RobotKind,
    /// Time since start, s (simulated time for the simulator).
    pub time_s: f64,
    /// Arm (and gripper) joints.
    pub joints: Vec<JointState>,
    /// Gripper opening (distance between the fingers), m.
    pub gripper_opening_m: f64,
    /// The tool centre point (between the fingertips), world frame.
    pub tcp: Pose,
    /// The mobile base's pose (Tiago), world frame.
    pub base: Pose,
    /// The id of the held object.
    pub held_object: Option<String>,
    /// Every object.
    pub objects: Vec<ObjectState>,
    /// The current or last skill.
    pub skill: SkillStatus,
}

/// Fixed steps of `dt_s` that cover `duration_s` (at least one for a positive duration, none
/// for a non-positive or non-finite one): how a simulated backend's `advance` counts.
pub fn steps_for(duration_s: f64, dt_s: f64) -> u64 {
    if duration_s.is_finite() && duration_s > 0.0 && dt_s > 0.0 {
        (duration_s / dt_s).round().max(1.0) as u64
    } else {
        0
    }
}

/// A robot that runs primitive skills. The simulator advances its own clock in `advance`; a
/// ROS backend would wait for real time and poll its action servers there.
pub trait RobotBackend {
    /// Which robot this is.
    fn robot(&self) -> RobotKind;

    /// The schemas of the skills this robot runs.
    fn skill_schemas(&self) -> Vec<SkillSchema>;

    /// Validates the command completely (parameters, object ids, gripper state, reachability of
    /// every waypoint) and starts it. A refused command leaves the robot untouched.
    fn start_skill(&mut self, command: &SkillCommand) -> Result<(), SkillError>;

    /// Runs the current skill for up to `duration_s` (stopping early when it ends).
    fn advance(&mut self, duration_s: f64) -> SkillStatus;

    /// Stops the running skill at once: the joints hold their current positions.
    fn interrupt(&mut self);

    /// The robot and scene now.
    fn state(&self) -> RobotState;

    /// Starts a skill and advances until it ends or `timeout_s` of robot time has passed.
    fn run_skill(
        &mut self,
        command: &SkillCommand,
        timeout_s: f64,
    ) -> Result<SkillStatus, SkillError> {
        self.start_skill(command)?;
        let mut elapsed_s = 0.0;
        let mut status = self.advance(0.0);
        while status.is_running() && elapsed_s < timeout_s {
            status = self.advance(0.1);
            elapsed_s += 0.1;
        }
        Ok(status)
    }
}
