//! Errors: loading a robot or a scene, and refused skill commands.

use thiserror::Error;

use crate::kinematics::ChainError;
use crate::obj::ObjError;

/// Why a robot model could not be loaded.
#[derive(Debug, Error, PartialEq)]
pub enum LoadError {
    /// The URDF text did not parse.
    #[error("URDF: {message}")]
    Urdf {
        /// The parser's message.
        message: String,
    },
    /// A joint the controller needs is not in the URDF.
    #[error("URDF has no joint {joint:?}")]
    MissingJoint {
        /// The joint's name.
        joint: String,
    },
    /// The URDF names a mesh the caller did not give.
    #[error("mesh {mesh:?} named by the URDF was not given")]
    MissingMesh {
        /// The mesh path as the URDF names it, without `package://`.
        mesh: String,
    },
    /// A mesh has no volume to build a convex hull from.
    #[error("mesh {mesh:?}: no convex hull (flat or degenerate)")]
    BadHull {
        /// The mesh path.
        mesh: String,
    },
    /// A mesh could not be read.
    #[error(transparent)]
    Obj(#[from] ObjError),
    /// The tool chain could not be built.
    #[error(transparent)]
    Chain(#[from] ChainError),
    /// The scene description is not usable.
    #[error(transparent)]
    Scene(#[from] SceneError),
    /// A setting is not usable.
    #[error("setting {field}: {reason}")]
    BadConfig {
        /// The setting.
        field: String,
        /// What is wrong.
        reason: String,
    },
}

use crate::pose::Pose;
use crate::skills::{RobotKind, SkillName};

/// Why a skill command was refused. A refused command never moves the robot.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum SkillError {
    /// The skill belongs to the other robot.
    #[error("{skill}: not a skill of the {robot:?}")]
    WrongRobot {
        /// The skill.
        skill: SkillName,
        /// The robot asked.
        robot: RobotKind,
    },
    /// Another skill is still running.
    #[error("{skill}: refused, {running} is still running")]
    Busy {
        /// The skill asked for.
        skill: SkillName,
        /// The one running.
        running: SkillName,
    },
    /// A parameter the schema requires is missing.
    #[error("{skill}: parameter {parameter:?} is missing")]
    MissingParameter {
        /// The skill.
        skill: SkillName,
        /// The parameter.
        parameter: String,
    },
    /// A parameter the schema does not know.
    #[error("{skill}: no parameter {parameter:?}")]
    UnknownParameter {
        /// The skill.
        skill: SkillName,
        /// The parameter.
        parameter: String,
    },
    /// A value of the wrong type.
    #[error("{skill}: parameter {parameter:?} must be {expected}, got {value}")]
    WrongType {
        /// The skill.
        skill: SkillName,
        /// The parameter.
        parameter: String,
        /// What the schema asks for.
        expected: String,
        /// What was sent.
        value: String,
    },
    /// A number outside its range, or not finite (NaN fails every range).
    #[error("{skill}: parameter {parameter:?} {component} = {value} is outside [{min}, {max}]")]
    OutOfRange {
        /// The skill.
        skill: SkillName,
        /// The parameter.
        parameter: String,
        /// Which component (`x`, `y`, `z`, `roll`, ...).
        component: String,
        /// The value sent.
        value: f64,
        /// Lower bound.
        min: f64,
        /// Upper bound.
        max: f64,
    },
    /// An option the schema does not list.
    #[error("{skill}: parameter {parameter:?} = {value:?} is not one of {options:?}")]
    UnknownOption {
        /// The skill.
        skill: SkillName,
        /// The parameter.
        parameter: String,
        /// The value sent.
        value: String,
        /// The allowed values.
        options: Vec<String>,
    },
    /// No object with this id in the scene.
    #[error("{skill}: parameter {parameter:?} names no object {object_id:?}")]
    UnknownObject {
        /// The skill.
        skill: SkillName,
        /// The parameter.
        parameter: String,
        /// The id sent.
        object_id: String,
    },
    /// No named pose with this id.
    #[error("{skill}: parameter {parameter:?} names no pose {pose_id:?}")]
    UnknownPose {
        /// The skill.
        skill: SkillName,
        /// The parameter.
        parameter: String,
        /// The id sent.
        pose_id: String,
    },
    /// Inverse kinematics found no joint positions for a waypoint (all are solved before
    /// anything moves).
    #[error(
        "{skill}: waypoint {waypoint} of {n_waypoints} unreachable at {pose:?} \
         (residual {position_residual_m:.4} m, {orientation_residual_rad:.4} rad)"
    )]
    Unreachable {
        /// The skill.
        skill: SkillName,
        /// Index of the first unreachable waypoint.
        waypoint: usize,
        /// How many waypoints the skill has.
        n_waypoints: usize,
        /// The tool pose asked for there (world frame).
        pose: Pose,
        /// Remaining position error of the best solution, m.
        position_residual_m: f64,
        /// Remaining orientation error of the best solution, rad.
        orientation_residual_rad: f64,
    },
    /// The skill needs a held object and the gripper holds none.
    #[error("{skill}: nothing is held")]
    NothingHeld {
        /// The skill.
        skill: SkillName,
    },
    /// The skill needs an empty gripper.
    #[error("{skill}: already holding {object_id:?}")]
    AlreadyHolding {
        /// The skill.
        skill: SkillName,
        /// What is held.
        object_id: String,
    },
    /// Tiago: the object is too far from the base to reach.
    #[error("{skill}: {object_id:?} is {distance_m:.2} m from the base, reach is {reach_m:.2} m")]
    OutOfReach {
        /// The skill.
        skill: SkillName,
        /// The object.
        object_id: String,
        /// Its horizontal distance from the base, m.
        distance_m: f64,
        /// The arm's reach, m.
        reach_m: f64,
    },
    /// The object cannot take part in this skill (e.g. picking a fixed object).
    #[error("{skill}: {object_id:?} cannot be used: {reason}")]
    NotApplicable {
        /// The skill.
        skill: SkillName,
        /// The object.
        object_id: String,
        /// Why.
        reason: String,
    },
}

/// Why a scene description was refused.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum SceneError {
    /// Two objects share an id.
    #[error("object id {id:?} is used twice")]
    DuplicateId {
        /// The id.
        id: String,
    },
    /// An object field is not usable (not finite, not positive, empty).
    #[error("object {id:?}: field {field} {reason}")]
    BadField {
        /// The object's id.
        id: String,
        /// The field.
        field: String,
        /// What is wrong.
        reason: String,
    },
}
