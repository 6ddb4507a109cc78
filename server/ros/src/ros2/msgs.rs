//! ROS 2 message layouts, as serde structs whose field order is the CDR wire order (ros2-client
//! serialises them with RustDDS's CDR serializer). Written out by hand: a ROS 2 code generator
//! needs a ROS 2 install. Each type's ROS 2 name is in its docs; [`type_name`]s below are what
//! DDS discovery matches on (`pkg::msg::dds_::Type_`).

use noir_robot::skills::{RobotKind, SkillCommand};
use ros2_client::{Message, MessageTypeName};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

/// `builtin_interfaces/Time`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    /// The wall clock now (ROS time without a /clock).
    pub fn now() -> Time {
        let d = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default();
        Time {
            sec: i32::try_from(d.as_secs()).unwrap_or(i32::MAX),
            nanosec: d.subsec_nanos(),
        }
    }

    /// Seconds since the epoch.
    pub fn as_secs_f64(&self) -> f64 {
        f64::from(self.sec) + f64::from(self.nanosec) * 1e-9
    }
}

/// `std_msgs/Header` (ROS 2: no `seq`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}
impl Message for Header {}

/// `geometry_msgs/Point`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Point {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

impl From<[f64; 3]> for Point {
    fn from(p: [f64; 3]) -> Self {
        Point {
            x: p[0],
            y: p[1],
            z: p[2],
        }
    }
}

impl From<Point> for [f64; 3] {
    fn from(p: Point) -> Self {
        [p.x, p.y, p.z]
    }
}

/// `geometry_msgs/Vector3` (same layout as a point).
pub type Vector3 = Point;

/// `geometry_msgs/Quaternion`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

/// `geometry_msgs/Pose`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub position: Point,
    pub orientation: Quaternion,
}

/// `geometry_msgs/PoseStamped`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseStamped {
    pub header: Header,
    pub pose: Pose,
}
impl Message for PoseStamped {}

impl PoseStamped {
    /// A NOIR pose in `frame_id`, stamped now.
    pub fn from_pose(pose: &noir_robot::Pose, frame_id: &str) -> PoseStamped {
        let [x, y, z, w] = pose.orientation_xyzw;
        PoseStamped {
            header: Header {
                stamp: Time::now(),
                frame_id: frame_id.into(),
            },
            pose: Pose {
                position: Point::from(pose.position_m),
                orientation: Quaternion { x, y, z, w },
            },
        }
    }
}

/// `geometry_msgs/Transform`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Transform {
    pub translation: Vector3,
    pub rotation: Quaternion,
}

/// `geometry_msgs/TransformStamped`: `child_frame_id`'s pose in `header.frame_id`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TransformStamped {
    pub header: Header,
    pub child_frame_id: String,
    pub transform: Transform,
}

/// `tf2_msgs/TFMessage` (on `/tf` and `/tf_static`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TfMessage {
    pub transforms: Vec<TransformStamped>,
}
impl Message for TfMessage {}

/// `sensor_msgs/JointState`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct JointState {
    pub header: Header,
    pub name: Vec<String>,
    pub position: Vec<f64>,
    pub velocity: Vec<f64>,
    pub effort: Vec<f64>,
}
impl Message for JointState {}

/// `sensor_msgs/Image`: `encoding` is `rgb8`, `bgr8`, `16UC1` (depth, mm) or `32FC1` (depth, m)
/// here; `step` is the row length in bytes.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Image {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub encoding: String,
    pub is_bigendian: u8,
    pub step: u32,
    #[serde(with = "serde_bytes_seq")]
    pub data: Vec<u8>,
}
impl Message for Image {}

/// `sensor_msgs/CompressedImage`: `format` is `jpeg` or `png` (image_transport's
/// `compressed` plugin writes e.g. `rgb8; jpeg compressed bgr8`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CompressedImage {
    pub header: Header,
    pub format: String,
    #[serde(with = "serde_bytes_seq")]
    pub data: Vec<u8>,
}
impl Message for CompressedImage {}

/// `sensor_msgs/RegionOfInterest`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct RegionOfInterest {
    pub x_offset: u32,
    pub y_offset: u32,
    pub height: u32,
    pub width: u32,
    pub do_rectify: bool,
}

/// `sensor_msgs/CameraInfo`: `k` is the row-major 3×3 intrinsic matrix (fx 0 cx; 0 fy cy; 0 0 1),
/// pixels.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CameraInfo {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub distortion_model: String,
    pub d: Vec<f64>,
    pub k: [f64; 9],
    pub r: [f64; 9],
    pub p: [f64; 12],
    pub binning_x: u32,
    pub binning_y: u32,
    pub roi: RegionOfInterest,
}
impl Message for CameraInfo {}

/// `noir_msgs/action/Skill`'s goal (server/ros/interfaces/noir_msgs/action/Skill.action).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SkillGoal {
    pub skill: String,
    pub robot: String,
    pub position: Point,
    pub rpy: Vector3,
    pub orientation: String,
    pub direction: String,
    pub object_id: String,
    pub pose_id: String,
}
impl Message for SkillGoal {}

/// `Skill.action`'s `outcome` constants.
pub const OUTCOME_DONE: u8 = 1;
pub const OUTCOME_INTERRUPTED: u8 = 2;
pub const OUTCOME_ABORTED: u8 = 3;

/// `noir_msgs/action/Skill`'s result.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SkillResult {
    pub outcome: u8,
    pub held_object: String,
    pub waypoint: u32,
    pub reason: String,
}
impl Message for SkillResult {}

/// `noir_msgs/action/Skill`'s feedback.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct SkillFeedback {
    pub waypoint: u32,
    pub n_waypoints: u32,
}
impl Message for SkillFeedback {}

/// The DDS type names of the topics' messages.
pub mod type_name {
    use super::MessageTypeName;

    pub fn header() -> MessageTypeName {
        MessageTypeName::new("std_msgs", "Header")
    }
    pub fn pose_stamped() -> MessageTypeName {
        MessageTypeName::new("geometry_msgs", "PoseStamped")
    }
    pub fn joint_state() -> MessageTypeName {
        MessageTypeName::new("sensor_msgs", "JointState")
    }
    pub fn image() -> MessageTypeName {
        MessageTypeName::new("sensor_msgs", "Image")
    }
    pub fn compressed_image() -> MessageTypeName {
        MessageTypeName::new("sensor_msgs", "CompressedImage")
    }
    pub fn camera_info() -> MessageTypeName {
        MessageTypeName::new("sensor_msgs", "CameraInfo")
    }
    pub fn tf() -> MessageTypeName {
        MessageTypeName::new("tf2_msgs", "TFMessage")
    }
}

/// Why a goal cannot become a [`SkillCommand`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("noir_msgs/Skill goal: field `{field}`: {reason}")]
pub struct GoalError {
    pub field: &'static str,
    pub reason: String,
}

/// An enum's snake_case name, as its serde derive writes it.
fn enum_name<T: Serialize>(v: &T) -> String {
    match serde_json::to_value(v) {
        Ok(serde_json::Value::String(s)) => s,
        _ => String::new(),
    }
}

fn parse_enum<T: DeserializeOwned>(field: &'static str, s: &str) -> Result<T, GoalError> {
    serde_json::from_value(serde_json::Value::String(s.to_owned())).map_err(|_| GoalError {
        field,
        reason: format!("`{s}` is not one of its values"),
    })
}

impl SkillGoal {
    /// The goal for `command` on `robot`: each field the skill takes, the rest default.
    pub fn from_command(robot: RobotKind, command: &SkillCommand) -> SkillGoal {
        let mut g = SkillGoal {
            skill: enum_name(&command.skill()),
            robot: enum_name(&robot),
            ..SkillGoal::default()
        };
        if let Some((_, p)) = command.position() {
            g.position = p.into();
        }
        match command {
            SkillCommand::Reaching { rpy_rad, .. } => g.rpy = (*rpy_rad).into(),
            SkillCommand::Picking { orientation, .. } => g.orientation = enum_name(orientation),
            SkillCommand::Placing { orientation, .. } => g.orientation = enum_name(orientation),
            SkillCommand::Pouring { orientation, .. } => g.orientation = enum_name(orientation),
            SkillCommand::Pushing { axis, .. } => g.direction = enum_name(axis),
            SkillCommand::Pulling {
                orientation,
                direction,
                ..
            } => {
                g.orientation = enum_name(orientation);
                g.direction = enum_name(direction);
            }
            SkillCommand::Navigating { pose_id } => g.pose_id.clone_from(pose_id),
            SkillCommand::PickingById { object_id }
            | SkillCommand::PlacingById { object_id }
            | SkillCommand::PouringById { object_id }
            | SkillCommand::Dropping { object_id } => g.object_id.clone_from(object_id),
            SkillCommand::Wiping { .. }
            | SkillCommand::Drawing { .. }
            | SkillCommand::Grating { .. } => {}
        }
        g
    }

    /// The robot this goal names.
    pub fn robot_kind(&self) -> Result<RobotKind, GoalError> {
        parse_enum("robot", &self.robot)
    }

    /// The command this goal carries (what a controller runs); names the field it cannot read.
    pub fn to_command(&self) -> Result<SkillCommand, GoalError> {
        use noir_robot::skills::SkillName as N;
        let skill: N = parse_enum("skill", &self.skill)?;
        let p: [f64; 3] = self.position.into();
        let finite = p
            .iter()
            .chain([self.rpy.x, self.rpy.y, self.rpy.z].iter())
            .all(|v| v.is_finite());
        if !finite {
            return Err(GoalError {
                field: "position",
                reason: "not finite".into(),
            });
        }
        let id = |field: &'static str, s: &str| {
            if s.is_empty() {
                Err(GoalError {
                    field,
                    reason: "empty".into(),
                })
            } else {
                Ok(s.to_owned())
            }
        };
        let o = self.orientation.as_str();
        let d = self.direction.as_str();
        Ok(match skill {
            N::Reaching => SkillCommand::Reaching {
                position_m: p,
                rpy_rad: self.rpy.into(),
            },
            N::Picking => SkillCommand::Picking {
                position_m: p,
                orientation: parse_enum("orientation", o)?,
            },
            N::Placing => SkillCommand::Placing {
                position_m: p,
                orientation: parse_enum("orientation", o)?,
            },
            N::Pushing => SkillCommand::Pushing {
                start_m: p,
                axis: parse_enum("direction", d)?,
            },
            N::Wiping => SkillCommand::Wiping { start_m: p },
            N::Drawing => SkillCommand::Drawing { position_m: p },
            N::Pouring => SkillCommand::Pouring {
                position_m: p,
                orientation: parse_enum("orientation", o)?,
            },
            N::Pulling => SkillCommand::Pulling {
                position_m: p,
                orientation: parse_enum("orientation", o)?,
                direction: parse_enum("direction", d)?,
            },
            N::Grating => SkillCommand::Grating { position_m: p },
            N::Navigating => SkillCommand::Navigating {
                pose_id: id("pose_id", &self.pose_id)?,
            },
            N::PickingById => SkillCommand::PickingById {
                object_id: id("object_id", &self.object_id)?,
            },
            N::PlacingById => SkillCommand::PlacingById {
                object_id: id("object_id", &self.object_id)?,
            },
            N::PouringById => SkillCommand::PouringById {
                object_id: id("object_id", &self.object_id)?,
            },
            N::Dropping => SkillCommand::Dropping {
                object_id: id("object_id", &self.object_id)?,
            },
        })
    }
}

/// `uint8[]` as a CDR sequence, written and read as one byte string instead of element by
/// element (a 640×480 RGB frame is 921,600 elements).
mod serde_bytes_seq {
    use serde::{Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &[u8], s: S) -> Result<S::Ok, S::Error> {
        s.serialize_bytes(v)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<u8>, D::Error> {
        struct Bytes;
        impl<'de> serde::de::Visitor<'de> for Bytes {
            type Value = Vec<u8>;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("a byte sequence")
            }
            fn visit_bytes<E: serde::de::Error>(self, v: &[u8]) -> Result<Vec<u8>, E> {
                Ok(v.to_vec())
            }
            fn visit_byte_buf<E: serde::de::Error>(self, v: Vec<u8>) -> Result<Vec<u8>, E> {
                Ok(v)
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(
                self,
                mut a: A,
            ) -> Result<Vec<u8>, A::Error> {
                let mut out = Vec::with_capacity(a.size_hint().unwrap_or(0).min(1 << 24));
                while let Some(b) = a.next_element::<u8>()? {
                    out.push(b);
                }
                Ok(out)
            }
        }
        d.deserialize_bytes(Bytes)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use noir_robot::skills::{PickOrientation, PullDirection, PullOrientation, PushAxis};

    #[test]
    fn every_kind_of_command_survives_the_goal() {
        let commands = [
            SkillCommand::Reaching {
                position_m: [0.4, 0.1, 0.3],
                rpy_rad: [3.1, 0.0, 0.5],
            },
            SkillCommand::Picking {
                position_m: [0.5, -0.1, 0.02],
                orientation: PickOrientation::TopDownDiagonal,
            },
            SkillCommand::Pushing {
                start_m: [0.5, 0.0, 0.02],
                axis: PushAxis::Left,
            },
            SkillCommand::Pulling {
                position_m: [0.6, 0.0, 0.2],
                orientation: PullOrientation::Side,
                direction: PullDirection::Towards,
            },
            SkillCommand::Wiping {
                start_m: [0.5, 0.2, 0.0],
            },
            SkillCommand::Navigating {
                pose_id: "counter".into(),
            },
            SkillCommand::Dropping {
                object_id: "can_1".into(),
            },
        ];
        for c in commands {
            let g = SkillGoal::from_command(RobotKind::Franka, &c);
            assert_eq!(g.robot, "franka");
            assert_eq!(g.to_command().unwrap(), c, "{g:?}");
        }
    }

    #[test]
    fn a_bad_goal_names_its_field() {
        let mut g = SkillGoal::from_command(
            RobotKind::Franka,
            &SkillCommand::Picking {
                position_m: [0.5, 0.0, 0.0],
                orientation: PickOrientation::Side,
            },
        );
        g.orientation = "upside_down".into();
        assert_eq!(g.to_command().unwrap_err().field, "orientation");
        g.skill = "juggling".into();
        assert_eq!(g.to_command().unwrap_err().field, "skill");
        let mut g = SkillGoal::from_command(
            RobotKind::Tiago,
            &SkillCommand::Dropping {
                object_id: "x".into(),
            },
        );
        g.object_id.clear();
        assert_eq!(g.to_command().unwrap_err().field, "object_id");
        g.position.x = f64::NAN;
        assert_eq!(g.to_command().unwrap_err().field, "position");
    }
}
