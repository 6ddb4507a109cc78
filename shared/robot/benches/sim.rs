//! Simulator steps per second (the Panda and a few objects) and IK solve time.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use noir_robot::backend::RobotBackend;
use noir_robot::scene::{ObjectSpec, Role, SceneSpec, Shape};
use noir_robot::skills::PickOrientation;
use noir_robot::{FrankaSim, Pose, SkillCommand};

fn scene() -> SceneSpec {
    let cube = |id: &str, x: f64, y: f64| {
        ObjectSpec::new(
            id,
            "cube.n.05",
            Shape::Box { size_m: [0.04; 3] },
            Pose::at([x, y, 0.02]),
            0.05,
        )
    };
    SceneSpec {
        objects: vec![
            cube("a", 0.5, -0.1),
            cube("b", 0.6, 0.1),
            cube("c", 0.4, 0.2),
            ObjectSpec::new(
                "cup",
                "cup.n.01",
                Shape::Cylinder {
                    radius_m: 0.04,
                    height_m: 0.06,
                },
                Pose::at([0.55, -0.25, 0.03]),
                0.1,
            )
            .with_role(Role::Container { fill_fraction: 0.0 }),
            ObjectSpec::new(
                "spill",
                "stain.n.01",
                Shape::Box {
                    size_m: [0.08, 0.08, 0.001],
                },
                Pose::at([0.35, -0.2, 0.0]),
                0.01,
            )
            .with_role(Role::Stain),
        ],
        ..Default::default()
    }
}

fn steps(c: &mut Criterion) {
    let mut sim = FrankaSim::new(&scene()).unwrap();
    c.bench_function("step: Panda holding still, 4 bodies + a stain", |b| {
        b.iter(|| sim.step())
    });
    // While a pick runs: motors tracking, fingers closing on a cube, contacts.
    let mut sim = FrankaSim::new(&scene()).unwrap();
    let pick = SkillCommand::Picking {
        position_m: [0.5, -0.1, 0.02],
        orientation: PickOrientation::TopDown,
    };
    sim.start_skill(&pick).unwrap();
    c.bench_function("step: Panda picking a cube, 4 bodies + a stain", |b| {
        b.iter(|| {
            if !sim.advance(0.0).is_running() {
                sim = FrankaSim::new(&scene()).unwrap();
                sim.start_skill(&pick).unwrap();
            }
            sim.step();
        })
    });
}

fn ik(c: &mut Criterion) {
    let sim = FrankaSim::new(&scene()).unwrap();
    // Tool poses over the table, pointing down, that the planner asks for.
    let targets: Vec<Pose> = (0..16)
        .map(|i| {
            let x = 0.35 + 0.03 * (i % 4) as f64;
            let y = -0.2 + 0.12 * (i / 4) as f64;
            Pose::from_rpy(
                [x, y, 0.05 + 0.02 * (i % 3) as f64],
                [std::f64::consts::PI, 0.0, 0.3 * (i % 5) as f64],
            )
        })
        .collect();
    let mut k = 0;
    c.bench_function("IK: one tool pose over the table, from home", |b| {
        b.iter(|| {
            k = (k + 1) % targets.len();
            let s = sim.inverse_kinematics(black_box(&targets[k]));
            assert!(s.converged);
            s
        })
    });
    c.bench_function(
        "load the scene + plan a pick (every waypoint solved)",
        |b| {
            b.iter(|| {
                let mut s = FrankaSim::new(&scene()).unwrap();
                s.start_skill(black_box(&SkillCommand::Picking {
                    position_m: [0.5, -0.1, 0.02],
                    orientation: PickOrientation::TopDown,
                }))
                .unwrap();
            })
        },
    );
}

criterion_group!(benches, steps, ik);
criterion_main!(benches);
