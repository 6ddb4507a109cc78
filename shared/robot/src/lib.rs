//! NOIR robot core: the primitive skill library (paper, Appendix 3), a deterministic
//! single-threaded rapier3d simulator with the Franka Panda, and a kinematic Tiago.
//!
//! Pure: no async runtime, no files, no network. The URDF text and the mesh bytes are given by
//! the caller; the vendored Panda is embedded ([`assets`]). Seams for what comes later: a
//! renderer reads [`FrankaSim::objects`] and [`FrankaSim::link_poses`]; BDDL goals read
//! [`scene::ObjectState`] (poses and geometric conditions); a ROS bridge implements
//! [`RobotBackend`].

pub mod assets;
pub mod backend;
pub mod error;
pub mod goals;
pub mod kinematics;
pub mod obj;
pub mod pose;
pub mod scene;
pub mod sim;
pub mod skills;
pub mod tiago;
pub mod triggers;
pub mod twin;

pub use backend::{RobotBackend, RobotState, SkillStatus};
pub use error::{LoadError, SceneError, SkillError};
pub use goals::{GoalError, GoalReport, WorldSnapshot};
pub use pose::Pose;
pub use scene::{ObjectSpec, Role, SceneSpec, Shape};
pub use sim::{FrankaConfig, FrankaSim};
pub use skills::{SkillCommand, SkillName, SkillRequest};
pub use tiago::TiagoSim;
pub use twin::{Divergence, TwinError, Twinned};
