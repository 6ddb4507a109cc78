//! NOIR's ROS backend: the primitive skills of `noir-robot` sent to a lab's Franka or Tiago
//! controllers. Three wires: ROS 2 native over DDS (ros2-client; each skill a
//! `noir_msgs/action/Skill` goal, typed messages: [`ros2`]), ROS 1 native through roslibrust
//! (XML-RPC master, TCPROS), and the rosbridge v2 JSON protocol over a WebSocket.
//!
//! ROS 1 and rosbridge use this topic contract (ROS 2: the action instead of the first three):
//!
//! Standard message types only. Per robot namespace (default `/noir`):
//! - `skill/command` (`std_msgs/String`, out): a [`wire::GoalMessage`] as JSON;
//! - `skill/status` (`std_msgs/String`, in): a [`wire::StatusMessage`] as JSON;
//! - `skill/stop` (`std_msgs/Empty`, out): stop now;
//! - `heartbeat` (`std_msgs/Header`, out, 10 Hz from connect until drop): the controller's
//!   deadman halts a running skill when it misses `deadman_timeout_s` (0.3 s) of it;
//! - optionally a `geometry_msgs/PoseStamped` topic (out) with Reaching / Placing / Navigating
//!   targets for a stock Cartesian or navigation controller.
//!
//! A goal is repeated until the controller acknowledges it and a stop until the controller
//! confirms it, so neither is lost silently; a skill counts as stopped only once confirmed. docs/robot-bridge.md has the per-skill table, the
//! controller's side of the contract and how a lab configures it.
//!
//! Use: `RosBackend::connect(config).await` inside a tokio runtime; then the synchronous
//! [`noir_robot::RobotBackend`] methods (`advance` blocks for real time: call it from
//! `spawn_blocking`), or the async `wait_settled` / `wait_for`.

pub mod backend;
pub mod config;
pub mod controller;
pub mod error;
mod link;
pub mod msgs;
pub mod ros2;
pub mod roscore;
pub mod wire;

pub use backend::{LinkStats, RosBackend};
pub use config::{
    NamedPose, ResolvedTopics, Ros2Settings, RosConfig, ServiceMapping, Topics, Transport,
};
pub use error::RosError;

#[cfg(test)]
mod tests {
    /// The server keeps the backend across tasks and blocking threads.
    #[test]
    fn backend_is_send_and_sync() {
        fn check<T: Send + Sync>() {}
        check::<crate::RosBackend>();
    }
}
