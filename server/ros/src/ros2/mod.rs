//! ROS 2 native, without a ROS 2 install: DDS through ros2-client (pure Rust, RustDDS).
//! [`msgs`] has the message layouts; the backend's link speaks the controller's
//! `noir_msgs/action/Skill` action (server/ros/interfaces/noir_msgs).

pub mod camera;
pub mod controller;
pub(crate) mod link;
pub mod msgs;

pub use link::{open_node, ros2_name};
