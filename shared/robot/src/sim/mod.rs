//! The simulator: the rapier world, the skill executor, geometric state changes.

pub mod franka;
pub mod panda;
pub(crate) mod world;

pub use franka::{FrankaConfig, FrankaSim, LinkHull};
pub use panda::ArmDescription;
pub use world::PhysicsConfig;
