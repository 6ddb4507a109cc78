//! Pick and place, push: the Panda moving real rigid bodies through its joint motors.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::*;
use noir_robot::SkillCommand;
use noir_robot::backend::SkillStatus;
use noir_robot::skills::{PickOrientation, PlaceOrientation, PushAxis};

#[test]
fn pick_a_cube_and_place_it_20_cm_away() {
    let mut sim = sim(vec![cube("cube", 0.5, -0.1)]);
    settle(&mut sim, 0.2);
    let status = run(
        &mut sim,
        SkillCommand::Picking {
            position_m: [0.5, -0.1, 0.02],
            orientation: PickOrientation::TopDown,
        },
    );
    assert_eq!(
        status,
        SkillStatus::Done {
            skill: noir_robot::SkillName::Picking,
            held_object: Some("cube".into())
        }
    );
    let lifted = sim.object("cube").unwrap();
    assert!(lifted.held);
    assert!(
        lifted.pose.position_m[2] > 0.12,
        "lifted to {:?}",
        lifted.pose.position_m
    );

    let target = [0.5, 0.1, 0.0];
    run(
        &mut sim,
        SkillCommand::Placing {
            position_m: target,
            orientation: PlaceOrientation::AsHeld,
        },
    );
    settle(&mut sim, 0.5);
    let cube = sim.object("cube").unwrap();
    let d = dist_xy(cube.pose.position_m, target);
    assert!(
        d < 0.02,
        "cube ended {d:.3} m from the target at {:?}",
        cube.pose.position_m
    );
    assert!(
        (cube.pose.position_m[2] - 0.02).abs() < 0.005,
        "cube not on the table: {:?}",
        cube.pose.position_m
    );
    assert!(!cube.held && sim.held_object().is_none(), "still held");
    assert!(cube.speed_m_s < 0.01, "not at rest: {} m/s", cube.speed_m_s);
}

#[test]
fn push_a_box_forward() {
    let mut sim = sim(vec![cube("box", 0.45, 0.0)]);
    settle(&mut sim, 0.2);
    // Start 4 cm behind the box's centre (2 cm behind its back face), fingertips 2 cm up.
    run(
        &mut sim,
        SkillCommand::Pushing {
            start_m: [0.41 - 0.01, 0.0, 0.02],
            axis: PushAxis::Forward,
        },
    );
    settle(&mut sim, 0.5);
    let b = sim.object("box").unwrap();
    let moved = b.pose.position_m[0] - 0.45;
    assert!(
        moved > 0.08,
        "box moved {moved:.3} m along x: {:?}",
        b.pose.position_m
    );
    assert!(
        b.pose.position_m[1].abs() < 0.03,
        "box drifted sideways: {:?}",
        b.pose.position_m
    );
}
