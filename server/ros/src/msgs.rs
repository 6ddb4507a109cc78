//! The standard ROS 1 message types the bridge speaks, written out by hand so the build
//! needs no ROS install (roslibrust's code generator would read `.msg` files at compile time).
//! The MD5 sums and definitions are the ones Debian's `rosmsg md5` / genpy report; the roscore
//! test checks the sums against `rosmsg` and that `rostopic echo` decodes what is sent.

use roslibrust::{MessageDescriptor, RosMessageType};
use serde::{Deserialize, Serialize};

/// `std_msgs/String`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StdString {
    /// The text (here: one JSON document).
    pub data: String,
}

impl RosMessageType for StdString {
    const DESCRIPTION: MessageDescriptor = MessageDescriptor::new::<Self>(
        "std_msgs/String",
        "992ce8a1687cec8c8bd883ec73ca41d1",
        "string data\n",
        "std_msgs/msg/String",
        &[0; 32],
    );
}

/// `std_msgs/Empty`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StdEmpty {}

impl RosMessageType for StdEmpty {
    const DESCRIPTION: MessageDescriptor = MessageDescriptor::new::<Self>(
        "std_msgs/Empty",
        "d41d8cd98f00b204e9800998ecf8427e",
        "",
        "std_msgs/msg/Empty",
        &[0; 32],
    );
}

/// ROS 1 `time`: two unsigned 32-bit integers on the wire.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RosTime {
    /// Seconds since the Unix epoch.
    pub secs: u32,
    /// Nanoseconds within the second.
    pub nsecs: u32,
}

/// `std_msgs/Header` (ROS 1: with `seq`): inside the stamped messages, and on its own as the
/// deadman heartbeat.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// Consecutive message number.
    pub seq: u32,
    /// When the message was sent.
    pub stamp: RosTime,
    /// The frame a pose is expressed in (the heartbeat: the sending backend's run id).
    pub frame_id: String,
}

impl RosMessageType for Header {
    const DESCRIPTION: MessageDescriptor = MessageDescriptor::new::<Self>(
        "std_msgs/Header",
        "2176decaecbce78abc3b96ef049fabed",
        "uint32 seq\ntime stamp\nstring frame_id\n",
        "std_msgs/msg/Header",
        &[0; 32],
    );
}

impl Header {
    /// The same header as rosbridge for ROS 2 writes it: `{sec, nanosec}`, no `seq`.
    pub fn to_ros2_json(&self) -> serde_json::Value {
        serde_json::json!({
            "stamp": { "sec": self.stamp.secs, "nanosec": self.stamp.nsecs },
            "frame_id": self.frame_id,
        })
    }
}

/// `geometry_msgs/Point`, m.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Point {
    /// x, m.
    pub x: f64,
    /// y, m.
    pub y: f64,
    /// z, m.
    pub z: f64,
}

/// `geometry_msgs/Quaternion`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}

/// `geometry_msgs/Pose`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct RosPose {
    /// Position, m.
    pub position: Point,
    /// Orientation.
    pub orientation: Quaternion,
}

/// `geometry_msgs/PoseStamped`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseStamped {
    /// Frame and time.
    pub header: Header,
    /// The pose.
    pub pose: RosPose,
}

/// The expanded definition (`gendeps --cat`) a ROS 1 publisher sends in its connection header.
const POSE_STAMPED_DEFINITION: &str = "\
# A Pose with reference coordinate frame and timestamp
Header header
Pose pose

================================================================================
MSG: std_msgs/Header
uint32 seq
time stamp
string frame_id

================================================================================
MSG: geometry_msgs/Pose
Point position
Quaternion orientation

================================================================================
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z

================================================================================
MSG: geometry_msgs/Quaternion
float64 x
float64 y
float64 z
float64 w
";

impl RosMessageType for PoseStamped {
    const DESCRIPTION: MessageDescriptor = MessageDescriptor::new::<Self>(
        "geometry_msgs/PoseStamped",
        "d3812c3cbc69362b77dc0b19b345f8f5",
        POSE_STAMPED_DEFINITION,
        "geometry_msgs/msg/PoseStamped",
        &[0; 32],
    );
}

impl PoseStamped {
    /// A stamped pose from NOIR's pose (quaternion `[x, y, z, w]`).
    pub fn from_pose(pose: &noir_robot::Pose, frame_id: &str, seq: u32, stamp: RosTime) -> Self {
        let [x, y, z] = pose.position_m;
        let [qx, qy, qz, qw] = pose.orientation_xyzw;
        PoseStamped {
            header: Header {
                seq,
                stamp,
                frame_id: frame_id.to_owned(),
            },
            pose: RosPose {
                position: Point { x, y, z },
                orientation: Quaternion {
                    x: qx,
                    y: qy,
                    z: qz,
                    w: qw,
                },
            },
        }
    }

    /// The same message as rosbridge for ROS 2 writes it: `builtin_interfaces/Time` is
    /// `{sec, nanosec}` and ROS 2's header has no `seq`.
    pub fn to_ros2_json(&self) -> serde_json::Value {
        let p = &self.pose;
        serde_json::json!({
            "header": self.header.to_ros2_json(),
            "pose": {
                "position": { "x": p.position.x, "y": p.position.y, "z": p.position.z },
                "orientation": {
                    "x": p.orientation.x, "y": p.orientation.y,
                    "z": p.orientation.z, "w": p.orientation.w,
                },
            },
        })
    }
}

/// `sensor_msgs/JointState`: what the robot's driver publishes on `/joint_states`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct JointStateMsg {
    /// Frame and time.
    pub header: Header,
    /// Joint names.
    pub name: Vec<String>,
    /// Positions, rad or m (same order as `name`).
    pub position: Vec<f64>,
    /// Speeds, rad/s or m/s (may be empty).
    pub velocity: Vec<f64>,
    /// Efforts, N·m or N (may be empty).
    pub effort: Vec<f64>,
}

const JOINT_STATE_DEFINITION: &str = "\
Header header
string[] name
float64[] position
float64[] velocity
float64[] effort

================================================================================
MSG: std_msgs/Header
uint32 seq
time stamp
string frame_id
";

impl RosMessageType for JointStateMsg {
    const DESCRIPTION: MessageDescriptor = MessageDescriptor::new::<Self>(
        "sensor_msgs/JointState",
        "3066dcd76a6cfaef579bd0f34173e9fd",
        JOINT_STATE_DEFINITION,
        "sensor_msgs/msg/JointState",
        &[0; 32],
    );
}

/// Now as a ROS time stamp (0 if the clock is before 1970 or past 2106).
pub fn now_stamp() -> RosTime {
    match std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH) {
        Ok(d) => RosTime {
            secs: u32::try_from(d.as_secs()).unwrap_or(0),
            nsecs: d.subsec_nanos(),
        },
        Err(_) => RosTime::default(),
    }
}
