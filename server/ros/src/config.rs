//! How a lab points NOIR at its robot: transport, addresses, topic names, frames and the named
//! poses and object ids the local validation checks. Deserialises from the server's config
//! (`[robot.ros]`); `check` names the field of every problem.

use std::collections::BTreeMap;

use noir_robot::skills::{RobotKind, Workspace};
use serde::{Deserialize, Serialize};

use crate::error::RosError;

/// Which wire the backend speaks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Transport {
    /// ROS 1 native: XML-RPC to the master, TCPROS to the controller node.
    Ros1,
    /// The rosbridge v2 JSON protocol over a WebSocket (a ROS 2 system's rosbridge_server).
    Rosbridge,
    /// ROS 2 native over DDS: each skill a `noir_msgs/action/Skill` goal on `topics.action`,
    /// typed messages throughout (server/ros/src/ros2/).
    Ros2,
}

/// How ROS 2 services (an action's goal, cancel and result calls) are laid out on DDS: it
/// depends on the robot's RMW.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ServiceMapping {
    /// rmw_cyclonedds_cpp (the request id in a header before the payload).
    Cyclone,
    /// rmw_fastrtps_cpp and rmw_connextdds (the request id in the sample's inline QoS).
    Enhanced,
}

/// ROS 2 settings (`[robot.ros.ros2]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Ros2Settings {
    /// The DDS domain; when absent, `ROS_DOMAIN_ID` from the environment, else 0.
    pub domain_id: Option<u16>,
    /// The robot's RMW's service layout.
    pub service_mapping: ServiceMapping,
}

impl Default for Ros2Settings {
    fn default() -> Self {
        Ros2Settings {
            domain_id: None,
            service_mapping: ServiceMapping::Cyclone,
        }
    }
}

impl Ros2Settings {
    /// The domain this process joins: `domain_id`, else `ROS_DOMAIN_ID`, else 0. ROS 2 allows
    /// 0..=232 (the port arithmetic of the RTPS spec runs out above).
    pub fn domain(&self) -> Result<u16, RosError> {
        let (d, field) = match self.domain_id {
            Some(d) => (d, "ros2.domain_id"),
            None => match std::env::var("ROS_DOMAIN_ID") {
                Ok(v) if !v.trim().is_empty() => (
                    v.trim().parse::<u16>().map_err(|_| {
                        bad("ROS_DOMAIN_ID", format!("{v:?} is not a number 0..=232"))
                    })?,
                    "ROS_DOMAIN_ID",
                ),
                _ => (0, "ros2.domain_id"),
            },
        };
        if d > 232 {
            return Err(bad(
                field,
                format!("{d} is above 232, ROS 2's largest domain"),
            ));
        }
        Ok(d)
    }
}

/// The topic names, relative to `namespace` unless they start with `/`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Topics {
    /// NOIR -> controller, `std_msgs/String`: one goal (JSON) per message.
    pub command: String,
    /// Controller -> NOIR, `std_msgs/String`: progress and result (JSON).
    pub status: String,
    /// NOIR -> controller, `std_msgs/Empty`: stop now.
    pub stop: String,
    /// NOIR -> controller, `geometry_msgs/PoseStamped`: the target pose of Reaching, Placing
    /// and Navigating, for a stock Cartesian or navigation controller. Off when empty.
    pub pose_goal: String,
    /// Robot -> NOIR, `sensor_msgs/JointState`: the joints `state()` reports. Off when empty.
    pub joint_states: String,
    /// ROS 2: the `noir_msgs/action/Skill` action the controller serves (its goal, cancel and
    /// result services and feedback and status topics live under `<action>/_action/`). ROS 2
    /// uses it instead of `command`, `status` and `stop`.
    pub action: String,
    /// NOIR -> controller, `std_msgs/Header`: the deadman heartbeat, every
    /// `heartbeat_period_s` from connect until the backend is dropped (`seq` counts, `stamp`
    /// is the send time, `frame_id` the backend run's `noir-<start time ms>`). Always on.
    pub heartbeat: String,
}

impl Default for Topics {
    fn default() -> Self {
        Topics {
            command: "skill/command".into(),
            status: "skill/status".into(),
            stop: "skill/stop".into(),
            pose_goal: String::new(),
            joint_states: "/joint_states".into(),
            heartbeat: "heartbeat".into(),
            action: "skill".into(),
        }
    }
}

/// A named base pose of a mobile robot (Tiago's Navigating), in `frame_id`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NamedPose {
    /// Position of the base, m.
    pub position_m: [f64; 3],
    /// Heading about +z, rad.
    pub yaw_rad: f64,
}

/// The ROS backend's settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RosConfig {
    /// Which robot the controllers drive (its skills are the ones accepted).
    pub robot: RobotKind,
    /// ROS 1 native or rosbridge.
    pub transport: Transport,
    /// ROS 1: the master, e.g. `http://127.0.0.1:11311`.
    pub master_uri: String,
    /// rosbridge: the server's WebSocket URL, e.g. `ws://127.0.0.1:9090`.
    pub rosbridge_url: String,
    /// ROS 1 and ROS 2: this node's name.
    pub node_name: String,
    /// ROS 2: the domain and the RMW's service layout.
    pub ros2: Ros2Settings,
    /// ROS 2: the robot's RGB-D camera topics and base frame.
    pub camera: crate::ros2::camera::CameraTopics,
    /// Prefix of the relative topic names.
    pub namespace: String,
    /// Topic names.
    pub topics: Topics,
    /// `header.frame_id` of the pose goals (`panda_link0`, `map`, ...).
    pub frame_id: String,
    /// Franka: the box positions must lie in (the simulator's when absent).
    pub workspace: Option<Workspace>,
    /// Tiago: the poses Navigating may name.
    pub named_poses: BTreeMap<String, NamedPose>,
    /// Tiago: the object ids the by-id skills may name; any non-empty id when empty.
    pub object_ids: Vec<String>,
    /// How long to wait for the master or the rosbridge server, s.
    pub connect_timeout_s: f64,
    /// How long a goal (or a stop) is repeated without the controller acknowledging it before
    /// it is given up, s.
    pub wait_for_controller_s: f64,
    /// How often an unacknowledged goal or stop is sent again, s.
    pub goal_resend_s: f64,
    /// How often the heartbeat goes out, s (10 Hz by default). At most half of
    /// `deadman_timeout_s`, so that one lost heartbeat does not halt the robot.
    pub heartbeat_period_s: f64,
    /// The controller's deadman: a running skill is halted when no heartbeat arrived for this
    /// long, s. NOIR does not act on it itself; it is the contract's number, read by the
    /// reference controller (`noir robot-sim`) and checked against `heartbeat_period_s`.
    pub deadman_timeout_s: f64,
}

impl Default for RosConfig {
    fn default() -> Self {
        RosConfig {
            robot: RobotKind::Franka,
            transport: Transport::Ros1,
            master_uri: "http://127.0.0.1:11311".into(),
            rosbridge_url: "ws://127.0.0.1:9090".into(),
            node_name: "/noir".into(),
            ros2: Ros2Settings::default(),
            camera: crate::ros2::camera::CameraTopics::default(),
            namespace: "/noir".into(),
            topics: Topics::default(),
            frame_id: "panda_link0".into(),
            workspace: None,
            named_poses: BTreeMap::new(),
            object_ids: Vec::new(),
            connect_timeout_s: 5.0,
            wait_for_controller_s: 2.0,
            goal_resend_s: 0.1,
            heartbeat_period_s: 0.1,
            deadman_timeout_s: 0.3,
        }
    }
}

/// The resolved (absolute) topic names.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ResolvedTopics {
    /// Goals out.
    pub command: String,
    /// Status in.
    pub status: String,
    /// Stop out.
    pub stop: String,
    /// Pose goals out, if configured.
    pub pose_goal: Option<String>,
    /// Joint states in, if configured.
    pub joint_states: Option<String>,
    /// Heartbeat out.
    pub heartbeat: String,
    /// ROS 2: the skill action.
    pub action: String,
}

fn bad(field: &str, reason: impl Into<String>) -> RosError {
    RosError::Config {
        field: field.into(),
        reason: reason.into(),
    }
}

/// A ROS graph name: letters, digits, `_` and `/` separators, each part starting with a
/// letter (or `_` after the first), no empty parts.
fn check_name(field: &str, name: &str) -> Result<(), RosError> {
    let body = name.strip_prefix('/').unwrap_or(name);
    if body.is_empty() {
        return Err(bad(field, format!("{name:?} is not a ROS name (empty)")));
    }
    for part in body.split('/') {
        let mut chars = part.chars();
        let ok_first = chars
            .next()
            .is_some_and(|c| c.is_ascii_alphabetic() || c == '_');
        if !ok_first || !chars.all(|c| c.is_ascii_alphanumeric() || c == '_') {
            return Err(bad(
                field,
                format!(
                    "{name:?} is not a ROS name (parts are a letter or _ then letters, digits, _)"
                ),
            ));
        }
    }
    Ok(())
}

fn resolve(namespace: &str, name: &str) -> String {
    if name.starts_with('/') {
        name.to_owned()
    } else {
        format!("{}/{}", namespace.trim_end_matches('/'), name)
    }
}

impl RosConfig {
    /// The workspace Franka positions are checked against.
    pub fn workspace(&self) -> Workspace {
        self.workspace.unwrap_or(Workspace::FRANKA)
    }

    /// Checks every setting the chosen transport uses and resolves the topic names.
    pub fn check(&self) -> Result<ResolvedTopics, RosError> {
        match self.transport {
            Transport::Ros1 => {
                if !(self.master_uri.starts_with("http://") && self.master_uri.len() > 7) {
                    return Err(bad(
                        "master_uri",
                        format!("{:?} must be http://HOST:PORT", self.master_uri),
                    ));
                }
                check_name("node_name", &self.node_name)?;
            }
            Transport::Rosbridge => {
                let u = &self.rosbridge_url;
                if !((u.starts_with("ws://") && u.len() > 5)
                    || (u.starts_with("wss://") && u.len() > 6))
                {
                    return Err(bad(
                        "rosbridge_url",
                        format!("{u:?} must be ws://HOST:PORT (or wss://)"),
                    ));
                }
            }
            Transport::Ros2 => {
                check_name("node_name", &self.node_name)?;
                self.ros2.domain()?;
            }
        }
        if !self.namespace.starts_with('/') {
            return Err(bad(
                "namespace",
                format!("{:?} must start with /", self.namespace),
            ));
        }
        if self.namespace != "/" {
            check_name("namespace", &self.namespace)?;
        }
        check_name("topics.command", &self.topics.command)?;
        check_name("topics.status", &self.topics.status)?;
        check_name("topics.stop", &self.topics.stop)?;
        check_name("topics.heartbeat", &self.topics.heartbeat)?;
        check_name("topics.action", &self.topics.action)?;
        if !self.topics.pose_goal.is_empty() {
            check_name("topics.pose_goal", &self.topics.pose_goal)?;
        }
        if !self.topics.joint_states.is_empty() {
            check_name("topics.joint_states", &self.topics.joint_states)?;
        }
        let t = ResolvedTopics {
            command: resolve(&self.namespace, &self.topics.command),
            status: resolve(&self.namespace, &self.topics.status),
            stop: resolve(&self.namespace, &self.topics.stop),
            heartbeat: resolve(&self.namespace, &self.topics.heartbeat),
            action: resolve(&self.namespace, &self.topics.action),
            pose_goal: (!self.topics.pose_goal.is_empty())
                .then(|| resolve(&self.namespace, &self.topics.pose_goal)),
            joint_states: (!self.topics.joint_states.is_empty())
                .then(|| resolve(&self.namespace, &self.topics.joint_states)),
        };
        let mut names = vec![
            ("topics.command", &t.command),
            ("topics.status", &t.status),
            ("topics.stop", &t.stop),
            ("topics.heartbeat", &t.heartbeat),
            ("topics.action", &t.action),
        ];
        if let Some(p) = &t.pose_goal {
            names.push(("topics.pose_goal", p));
        }
        if let Some(p) = &t.joint_states {
            names.push(("topics.joint_states", p));
        }
        for (i, (field, a)) in names.iter().enumerate() {
            if let Some((other, _)) = names[..i].iter().find(|(_, b)| b == a) {
                return Err(bad(field, format!("{a} is also {other}")));
            }
        }
        if self.frame_id.trim().is_empty() {
            return Err(bad("frame_id", "is empty"));
        }
        if let Some(ws) = &self.workspace {
            for i in 0..3 {
                if !(ws.min_m[i].is_finite()
                    && ws.max_m[i].is_finite()
                    && ws.min_m[i] < ws.max_m[i])
                {
                    return Err(bad(
                        "workspace",
                        format!("min_m[{i}] must be finite and below max_m[{i}]"),
                    ));
                }
            }
        }
        for (id, p) in &self.named_poses {
            if id.is_empty() {
                return Err(bad("named_poses", "a pose id is empty"));
            }
            if !(p.position_m.iter().all(|v| v.is_finite()) && p.yaw_rad.is_finite()) {
                return Err(bad(
                    &format!("named_poses.{id}"),
                    "position_m and yaw_rad must be finite",
                ));
            }
        }
        if let Some(i) = self.object_ids.iter().position(|o| o.is_empty()) {
            return Err(bad(&format!("object_ids[{i}]"), "is empty"));
        }
        for (field, v) in [
            ("connect_timeout_s", self.connect_timeout_s),
            ("wait_for_controller_s", self.wait_for_controller_s),
        ] {
            if !(0.0..=3600.0).contains(&v) {
                return Err(bad(field, format!("{v} must be within [0, 3600] s")));
            }
        }
        if !(self.goal_resend_s.is_finite() && (0.01..=10.0).contains(&self.goal_resend_s)) {
            return Err(bad(
                "goal_resend_s",
                format!("{} must be within [0.01, 10] s", self.goal_resend_s),
            ));
        }
        if !(self.deadman_timeout_s.is_finite() && (0.05..=10.0).contains(&self.deadman_timeout_s))
        {
            return Err(bad(
                "deadman_timeout_s",
                format!("{} must be within [0.05, 10] s", self.deadman_timeout_s),
            ));
        }
        // Two periods within the deadman: one heartbeat lost (or late behind a busy loop) is
        // not a halt, two in a row are.
        if !(self.heartbeat_period_s.is_finite()
            && self.heartbeat_period_s >= 0.01
            && self.heartbeat_period_s <= self.deadman_timeout_s / 2.0)
        {
            return Err(bad(
                "heartbeat_period_s",
                format!(
                    "{} must be within [0.01 s, deadman_timeout_s / 2 = {} s]",
                    self.heartbeat_period_s,
                    self.deadman_timeout_s / 2.0
                ),
            ));
        }
        Ok(t)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_resolve_under_the_namespace() {
        let t = RosConfig::default().check().unwrap();
        assert_eq!(t.command, "/noir/skill/command");
        assert_eq!(t.status, "/noir/skill/status");
        assert_eq!(t.stop, "/noir/skill/stop");
        assert_eq!(t.heartbeat, "/noir/heartbeat");
        assert_eq!(t.pose_goal, None);
        assert_eq!(t.joint_states.as_deref(), Some("/joint_states"));
    }

    #[test]
    fn absolute_names_stay_and_errors_name_the_field() {
        let mut c = RosConfig::default();
        c.topics.pose_goal = "/cartesian_impedance_example_controller/equilibrium_pose".into();
        let t = c.check().unwrap();
        assert_eq!(
            t.pose_goal.as_deref(),
            Some("/cartesian_impedance_example_controller/equilibrium_pose")
        );
        c.topics.stop = "skill/9stop".into();
        let e = c.check().unwrap_err().to_string();
        assert!(e.contains("topics.stop"), "{e}");
        c.topics.stop = "skill/command".into();
        let e = c.check().unwrap_err().to_string();
        assert!(
            e.contains("topics.stop") && e.contains("topics.command"),
            "{e}"
        );
        let mut c = RosConfig {
            master_uri: "127.0.0.1:11311".into(),
            ..RosConfig::default()
        };
        assert!(c.check().unwrap_err().to_string().contains("master_uri"));
        c.transport = Transport::Rosbridge;
        c.rosbridge_url = "http://x".into();
        assert!(c.check().unwrap_err().to_string().contains("rosbridge_url"));
    }

    #[test]
    fn the_heartbeat_must_fit_twice_into_the_deadman() {
        let mut c = RosConfig {
            heartbeat_period_s: 0.2,
            ..RosConfig::default()
        };
        let e = c.check().unwrap_err().to_string();
        assert!(
            e.contains("heartbeat_period_s") && e.contains("0.15"),
            "{e}"
        );
        c.deadman_timeout_s = 0.4;
        assert!(c.check().is_ok());
        c.deadman_timeout_s = f64::NAN;
        assert!(
            c.check()
                .unwrap_err()
                .to_string()
                .contains("deadman_timeout_s")
        );
        let c = RosConfig {
            topics: Topics {
                heartbeat: "skill/stop".into(),
                ..Topics::default()
            },
            ..RosConfig::default()
        };
        let e = c.check().unwrap_err().to_string();
        assert!(e.contains("topics.heartbeat"), "{e}");
    }

    #[test]
    fn deserialises_with_defaults_and_refuses_unknown_keys() {
        let c: RosConfig = serde_json::from_str(
            r#"{"robot":"tiago","transport":"rosbridge","topics":{"pose_goal":"/move_base_simple/goal"},
                "named_poses":{"kitchen":{"position_m":[1.0,2.0,0.0],"yaw_rad":1.57}}}"#,
        )
        .unwrap();
        assert_eq!(c.robot, RobotKind::Tiago);
        assert_eq!(c.topics.command, "skill/command");
        assert!(c.check().is_ok());
        let e = serde_json::from_str::<RosConfig>(r#"{"topics":{"comand":"x"}}"#)
            .unwrap_err()
            .to_string();
        assert!(e.contains("comand"), "{e}");
    }
}
