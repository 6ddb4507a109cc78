//! Shared scenes and helpers for the simulator tests.

#![allow(
    dead_code,
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::needless_pass_by_value
)]

use noir_robot::backend::{RobotBackend, SkillStatus};
use noir_robot::scene::{ObjectSpec, Role, SceneSpec, Shape};
use noir_robot::{FrankaSim, Pose, SkillCommand};

/// A 4 cm cube of 50 g at `(x, y)` on the table.
pub fn cube(id: &str, x: f64, y: f64) -> ObjectSpec {
    ObjectSpec::new(
        id,
        "cube.n.05",
        Shape::Box { size_m: [0.04; 3] },
        Pose::at([x, y, 0.02]),
        0.05,
    )
}

pub fn scene(objects: Vec<ObjectSpec>) -> SceneSpec {
    SceneSpec {
        objects,
        ..Default::default()
    }
}

pub fn sim(objects: Vec<ObjectSpec>) -> FrankaSim {
    FrankaSim::new(&scene(objects)).unwrap()
}

/// Runs a command to its end (30 s of simulated time at most) and returns how it ended.
pub fn run(sim: &mut FrankaSim, cmd: SkillCommand) -> SkillStatus {
    let status = sim
        .run_skill(&cmd, 30.0)
        .unwrap_or_else(|e| panic!("{cmd:?} refused: {e}"));
    assert!(
        matches!(status, SkillStatus::Done { .. }),
        "{cmd:?} ended {status:?}"
    );
    status
}

/// Lets the world settle for `seconds`.
pub fn settle(sim: &mut FrankaSim, seconds: f64) {
    let n = (seconds / sim.config().physics.dt_s).round() as usize;
    for _ in 0..n {
        sim.step();
    }
}

pub fn dist_xy(a: [f64; 3], b: [f64; 3]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// A flat stain patch 8 × 8 cm centred at `(x, y)` on the table.
pub fn stain(id: &str, x: f64, y: f64) -> ObjectSpec {
    ObjectSpec::new(
        id,
        "stain.n.01",
        Shape::Box {
            size_m: [0.08, 0.08, 0.001],
        },
        Pose::at([x, y, 0.0]),
        0.01,
    )
    .with_role(Role::Stain)
}
