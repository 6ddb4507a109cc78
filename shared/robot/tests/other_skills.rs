//! The remaining Franka skills run end to end: drawing and grating change state by geometry,
//! pulling moves what it grasped, reaching gets the tool there.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::*;
use noir_robot::scene::{ObjectSpec, Role, Shape};
use noir_robot::skills::{PickOrientation, PullDirection, PullOrientation};
use noir_robot::{Pose, SkillCommand};

#[test]
fn drawing_with_a_held_marker_marks_the_paper_under_it() {
    let marker = ObjectSpec::new(
        "marker",
        "marker.n.03",
        Shape::Box {
            size_m: [0.02, 0.02, 0.12],
        },
        Pose::at([0.45, -0.2, 0.06]),
        0.03,
    )
    .with_role(Role::Marker);
    let paper = ObjectSpec::new(
        "paper",
        "paper.n.01",
        Shape::Box {
            size_m: [0.2, 0.2, 0.001],
        },
        Pose::at([0.55, 0.1, 0.0]),
        0.01,
    )
    .with_role(Role::Drawable);
    let mut sim = sim(vec![marker, paper]);
    run(
        &mut sim,
        SkillCommand::Picking {
            position_m: [0.45, -0.2, 0.1],
            orientation: PickOrientation::TopDown,
        },
    );
    assert_eq!(sim.held_object().as_deref(), Some("marker"));
    run(
        &mut sim,
        SkillCommand::Drawing {
            position_m: [0.55, 0.1, 0.0],
        },
    );
    let marked = sim
        .object("paper")
        .unwrap()
        .condition
        .marked_fraction
        .unwrap();
    // Two 5.7 cm strokes with a 4 mm tip on a 20 cm sheet: a few percent, not nothing.
    assert!(marked > 0.005 && marked < 0.2, "marked {marked}");
}

#[test]
fn grating_over_the_cheese_grates_it_and_elsewhere_does_not() {
    let scene = |cheese_y: f64| {
        vec![
            ObjectSpec::new(
                "grater",
                "grater.n.01",
                Shape::Box {
                    size_m: [0.1, 0.05, 0.02],
                },
                Pose::at([0.45, -0.2, 0.01]),
                0.1,
            )
            .with_role(Role::Grater),
            ObjectSpec::new(
                "cheese",
                "cheese.n.01",
                Shape::Box {
                    size_m: [0.06, 0.06, 0.03],
                },
                Pose::at([0.55, cheese_y, 0.015]),
                0.5,
            )
            .with_role(Role::Gratable),
        ]
    };
    let grate = |cheese_y: f64| {
        let mut sim = sim(scene(cheese_y));
        run(
            &mut sim,
            SkillCommand::Picking {
                position_m: [0.45, -0.2, 0.015],
                orientation: PickOrientation::TopDown,
            },
        );
        run(
            &mut sim,
            SkillCommand::Grating {
                position_m: [0.55, 0.1, 0.03],
            },
        );
        sim.object("cheese")
            .unwrap()
            .condition
            .grated_fraction
            .unwrap()
    };
    let over = grate(0.1);
    assert!(over > 0.3, "grated {over}");
    assert_eq!(grate(0.35), 0.0);
}

#[test]
fn pulling_a_box_towards_the_robot_moves_it() {
    let mut sim = sim(vec![cube("box", 0.55, 0.0)]);
    run(
        &mut sim,
        SkillCommand::Pulling {
            position_m: [0.55, 0.0, 0.02],
            orientation: PullOrientation::TopDown,
            direction: PullDirection::Towards,
        },
    );
    settle(&mut sim, 0.3);
    let b = sim.object("box").unwrap();
    assert!(
        b.pose.position_m[0] < 0.45,
        "box at {:?}",
        b.pose.position_m
    );
    assert!(!b.held, "released");
}
