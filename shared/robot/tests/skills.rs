//! Geometric state changes (wiping, pouring) with their negative cases, refused commands that
//! leave the state bit-identical, interruption, and determinism.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::*;
use noir_robot::backend::{RobotBackend, SkillStatus};
use noir_robot::scene::{ObjectSpec, Role, Shape};
use noir_robot::skills::{
    ParamValue, PickOrientation, PlaceOrientation, PourOrientation, SkillRequest, Workspace,
};
use noir_robot::{Pose, SkillCommand, SkillError, SkillName};

fn stain_left(sim: &noir_robot::FrankaSim, id: &str) -> f64 {
    sim.object(id).unwrap().condition.stain_remaining.unwrap()
}

#[test]
fn wiping_over_the_stain_cleans_it() {
    let mut sim = sim(vec![stain("spill", 0.5, 0.0)]);
    assert_eq!(stain_left(&sim, "spill"), 1.0);
    run(
        &mut sim,
        SkillCommand::Wiping {
            start_m: [0.5, 0.0, 0.0],
        },
    );
    let left = stain_left(&sim, "spill");
    assert!(left < 0.1, "{:.0}% of the stain is left", left * 100.0);
}

#[test]
fn wiping_elsewhere_leaves_the_stain() {
    let mut sim = sim(vec![stain("spill", 0.5, 0.0)]);
    run(
        &mut sim,
        SkillCommand::Wiping {
            start_m: [0.5, 0.25, 0.0],
        },
    );
    assert_eq!(stain_left(&sim, "spill"), 1.0);
}

#[test]
fn wiping_in_the_air_above_the_stain_leaves_it() {
    // The path covers the stain's footprint, 8 cm up: geometry says no contact, no cleaning.
    let mut sim = sim(vec![stain("spill", 0.5, 0.0)]);
    run(
        &mut sim,
        SkillCommand::Wiping {
            start_m: [0.5, 0.0, 0.08],
        },
    );
    assert_eq!(stain_left(&sim, "spill"), 1.0);
}

fn pour_scene(cup_y: f64) -> Vec<ObjectSpec> {
    vec![
        ObjectSpec::new(
            "teapot",
            "teapot.n.01",
            Shape::Cylinder {
                radius_m: 0.03,
                height_m: 0.1,
            },
            Pose::at([0.45, -0.15, 0.05]),
            0.15,
        )
        .with_role(Role::Container { fill_fraction: 1.0 }),
        ObjectSpec::new(
            "cup",
            "cup.n.01",
            Shape::Cylinder {
                radius_m: 0.04,
                height_m: 0.06,
            },
            Pose::at([0.5, cup_y, 0.03]),
            0.1,
        )
        .with_role(Role::Container { fill_fraction: 0.0 }),
    ]
}

fn pick_teapot_and_pour_at(sim: &mut noir_robot::FrankaSim, at: [f64; 3]) {
    run(
        sim,
        SkillCommand::Picking {
            position_m: [0.45, -0.15, 0.07],
            orientation: PickOrientation::TopDown,
        },
    );
    assert_eq!(sim.held_object().as_deref(), Some("teapot"));
    run(
        sim,
        SkillCommand::Pouring {
            position_m: at,
            orientation: PourOrientation::Left,
        },
    );
}

fn fill(sim: &noir_robot::FrankaSim, id: &str) -> f64 {
    sim.object(id).unwrap().condition.fill_fraction.unwrap()
}

#[test]
fn pouring_with_the_spout_over_the_cup_fills_it() {
    let mut sim = sim(pour_scene(0.1));
    pick_teapot_and_pour_at(&mut sim, [0.5, 0.1, 0.06]);
    assert!(fill(&sim, "cup") > 0.5, "cup at {:.2}", fill(&sim, "cup"));
    assert!(
        fill(&sim, "teapot") < 0.5,
        "teapot still at {:.2}",
        fill(&sim, "teapot")
    );
    // The teapot is upright again and still held.
    assert_eq!(sim.held_object().as_deref(), Some("teapot"));
}

#[test]
fn pouring_with_the_cup_elsewhere_spills_and_leaves_it_empty() {
    let mut sim = sim(pour_scene(0.35));
    pick_teapot_and_pour_at(&mut sim, [0.5, 0.1, 0.06]);
    assert_eq!(fill(&sim, "cup"), 0.0);
    assert!(
        fill(&sim, "teapot") < 0.5,
        "the teapot did not pour: {:.2}",
        fill(&sim, "teapot")
    );
}

/// Refused commands: every one leaves the state bit-identical, and the world then evolves
/// exactly as one that never saw them.
#[test]
fn invalid_commands_are_refused_and_move_nothing() {
    let mut sim = sim(vec![cube("cube", 0.5, 0.0)]);
    let mut twin = common::sim(vec![cube("cube", 0.5, 0.0)]);
    settle(&mut sim, 0.1);
    settle(&mut twin, 0.1);
    let before = sim.state_digest();
    let t0 = sim.time_s();
    let refused = [
        (
            SkillCommand::Picking {
                position_m: [f64::NAN, 0.0, 0.02],
                orientation: PickOrientation::TopDown,
            },
            "OutOfRange",
        ),
        (
            SkillCommand::Wiping {
                start_m: [0.5, 2.0, 0.0],
            },
            "OutOfRange",
        ),
        (
            SkillCommand::Reaching {
                position_m: [0.5, 0.0, 0.3],
                rpy_rad: [f64::INFINITY, 0.0, 0.0],
            },
            "OutOfRange",
        ),
        (
            // Inside the workspace box but 1.04 m from the base: beyond the arm's reach.
            SkillCommand::Reaching {
                position_m: [0.85, 0.6, 0.0],
                rpy_rad: [std::f64::consts::PI, 0.0, 0.0],
            },
            "Unreachable",
        ),
        (
            SkillCommand::Placing {
                position_m: [0.5, 0.2, 0.0],
                orientation: PlaceOrientation::AsHeld,
            },
            "NothingHeld",
        ),
        (
            SkillCommand::Pouring {
                position_m: [0.5, 0.2, 0.05],
                orientation: PourOrientation::Left,
            },
            "NothingHeld",
        ),
        (
            SkillCommand::Navigating {
                pose_id: "kitchen".into(),
            },
            "WrongRobot",
        ),
    ];
    for (cmd, kind) in &refused {
        let err = sim.start_skill(cmd).expect_err("must be refused");
        assert!(format!("{err:?}").starts_with(kind), "{cmd:?}: {err:?}");
        assert_eq!(sim.state_digest(), before, "{cmd:?} changed the state");
        assert_eq!(sim.time_s(), t0);
        assert_eq!(sim.advance(0.0), SkillStatus::Idle);
    }
    // The unreachable refusal names the first waypoint IK cannot reach, on the straight way
    // from the tool to the goal, and the residual.
    let start = sim.tcp().position_m;
    match sim.start_skill(&refused[3].0).unwrap_err() {
        SkillError::Unreachable {
            skill,
            pose,
            position_residual_m,
            waypoint,
            n_waypoints,
            ..
        } => {
            assert_eq!(skill, SkillName::Reaching);
            assert!(
                waypoint > 0 && waypoint < n_waypoints,
                "{waypoint} of {n_waypoints}"
            );
            let goal = [0.85, 0.6, 0.0];
            let on_line = (0..3)
                .map(|i| (pose.position_m[i] - start[i]) / (goal[i] - start[i]))
                .collect::<Vec<_>>();
            assert!(
                on_line.iter().all(|a| (a - on_line[0]).abs() < 1e-3),
                "{on_line:?}"
            );
            assert!(position_residual_m > 1e-4, "{position_residual_m}");
            assert!(!sim.inverse_kinematics(&pose).converged);
        }
        other => panic!("{other:?}"),
    }
    settle(&mut sim, 0.5);
    settle(&mut twin, 0.5);
    assert_eq!(sim.state_digest(), twin.state_digest());

    // Picking while holding is refused too.
    run(
        &mut sim,
        SkillCommand::Picking {
            position_m: [0.5, 0.0, 0.02],
            orientation: PickOrientation::TopDown,
        },
    );
    let held = sim.state_digest();
    let err = sim
        .start_skill(&SkillCommand::Picking {
            position_m: [0.5, 0.2, 0.02],
            orientation: PickOrientation::TopDown,
        })
        .unwrap_err();
    assert_eq!(
        err,
        SkillError::AlreadyHolding {
            skill: SkillName::Picking,
            object_id: "cube".into()
        }
    );
    assert_eq!(sim.state_digest(), held);
}

#[test]
fn a_refusal_names_the_skill_parameter_and_value() {
    let err = SkillCommand::Wiping {
        start_m: [0.5, 2.0, 0.0],
    }
    .check_params(&Workspace::FRANKA)
    .unwrap_err();
    assert_eq!(
        err,
        SkillError::OutOfRange {
            skill: SkillName::Wiping,
            parameter: "start_m".into(),
            component: "y".into(),
            value: 2.0,
            min: -0.6,
            max: 0.6
        }
    );
    assert_eq!(
        err.to_string(),
        "wiping: parameter \"start_m\" y = 2 is outside [-0.6, 0.6]"
    );
}

#[test]
fn a_running_skill_stops_within_a_few_steps_of_an_interrupt() {
    let mut sim = sim(vec![]);
    sim.start_skill(&SkillCommand::Reaching {
        position_m: [0.5, 0.3, 0.2],
        rpy_rad: [std::f64::consts::PI, 0.0, 0.0],
    })
    .unwrap();
    let status = sim.advance(0.4);
    assert!(
        matches!(status, SkillStatus::Running { waypoint, .. } if waypoint > 0),
        "{status:?}"
    );
    let speed =
        |s: &noir_robot::FrankaSim| s.arm_qdot().iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    assert!(
        speed(&sim) > 0.05,
        "not moving before the interrupt: {}",
        speed(&sim)
    );
    sim.interrupt();
    let before = speed(&sim);
    // Braking starts at once: 12 steps (50 ms) later the fastest joint is below a tenth of
    // its speed, and 48 steps (0.2 s) later the arm is still.
    for _ in 0..12 {
        sim.step();
    }
    assert!(matches!(
        sim.advance(0.0),
        SkillStatus::Interrupted {
            skill: SkillName::Reaching,
            ..
        }
    ));
    assert!(
        speed(&sim) < before / 10.0,
        "{} -> {} rad/s",
        before,
        speed(&sim)
    );
    for _ in 12..48 {
        sim.step();
    }
    assert!(speed(&sim) < 0.01, "still moving: {} rad/s", speed(&sim));
    let here = sim.tcp().position_m;
    settle(&mut sim, 1.0);
    let later = sim.tcp().position_m;
    let drift = ((here[0] - later[0]).powi(2)
        + (here[1] - later[1]).powi(2)
        + (here[2] - later[2]).powi(2))
    .sqrt();
    assert!(drift < 0.002, "the arm drifted {drift} m after stopping");
    // It did not reach the goal, and a new command is accepted.
    assert!(dist_xy(later, [0.5, 0.3, 0.2]) > 0.05);
    run(
        &mut sim,
        SkillCommand::Reaching {
            position_m: [0.4, 0.0, 0.3],
            rpy_rad: [std::f64::consts::PI, 0.0, 0.0],
        },
    );
}

fn pick_and_place(sim: &mut noir_robot::FrankaSim) {
    run(
        sim,
        SkillCommand::Picking {
            position_m: [0.5, -0.1, 0.02],
            orientation: PickOrientation::TopDown,
        },
    );
    run(
        sim,
        SkillCommand::Placing {
            position_m: [0.5, 0.1, 0.0],
            orientation: PlaceOrientation::TurnLeft,
        },
    );
    settle(sim, 0.3);
}

#[test]
fn same_commands_give_bit_identical_states() {
    let objects = || {
        vec![
            cube("cube", 0.5, -0.1),
            cube("other", 0.6, 0.2),
            stain("spill", 0.4, 0.2),
        ]
    };
    let mut a = sim(objects());
    let mut b = sim(objects());
    pick_and_place(&mut a);
    pick_and_place(&mut b);
    assert_eq!(a.steps(), b.steps());
    assert_eq!(a.state_digest(), b.state_digest());
    // The digest does see a difference: one more step changes it.
    b.step();
    assert_ne!(a.state_digest(), b.state_digest());
}

#[test]
fn a_request_from_the_ui_is_checked_against_the_schema() {
    let ws = Workspace::FRANKA;
    let req = |params: Vec<(&str, ParamValue)>| SkillRequest {
        skill: SkillName::Picking,
        params: params
            .into_iter()
            .map(|(k, v)| (k.to_string(), v))
            .collect(),
    };
    let ok = req(vec![
        ("position_m", ParamValue::Numbers(vec![0.5, 0.0, 0.02])),
        ("orientation", ParamValue::Text("side".into())),
    ]);
    assert_eq!(
        ok.to_command(&ws).unwrap(),
        SkillCommand::Picking {
            position_m: [0.5, 0.0, 0.02],
            orientation: PickOrientation::Side
        }
    );
    let bad_option = req(vec![
        ("position_m", ParamValue::Numbers(vec![0.5, 0.0, 0.02])),
        ("orientation", ParamValue::Text("upside_down".into())),
    ]);
    assert!(matches!(
        bad_option.to_command(&ws),
        Err(SkillError::UnknownOption { ref parameter, ref value, ref options, .. })
            if parameter == "orientation" && value == "upside_down" && options.len() == 4
    ));
    let missing = req(vec![(
        "position_m",
        ParamValue::Numbers(vec![0.5, 0.0, 0.02]),
    )]);
    assert!(matches!(
        missing.to_command(&ws),
        Err(SkillError::MissingParameter { .. })
    ));
    let wrong_type = req(vec![
        ("position_m", ParamValue::Text("here".into())),
        ("orientation", ParamValue::Text("side".into())),
    ]);
    assert!(matches!(
        wrong_type.to_command(&ws),
        Err(SkillError::WrongType { .. })
    ));
    // JSON as a UI would send it.
    let json = r#"{"skill":"pushing","params":{"start_m":[0.4,0.0,0.02],"axis":"left"}}"#;
    let r: SkillRequest = serde_json::from_str(json).unwrap();
    assert!(matches!(
        r.to_command(&ws).unwrap(),
        SkillCommand::Pushing { .. }
    ));
}

#[test]
fn schemas_list_the_papers_skills_with_their_options() {
    let sim = sim(vec![]);
    let schemas = sim.skill_schemas();
    let names: Vec<&str> = schemas.iter().map(|s| s.skill.as_str()).collect();
    assert_eq!(
        names,
        [
            "reaching", "picking", "placing", "pushing", "wiping", "drawing", "pouring", "pulling",
            "grating"
        ]
    );
    let n_options = |skill: &str, param: &str| {
        let s = schemas.iter().find(|s| s.skill.as_str() == skill).unwrap();
        match &s.params.iter().find(|p| p.name == param).unwrap().kind {
            noir_robot::skills::ParamKind::Choice { options } => options.len(),
            other => panic!("{other:?}"),
        }
    };
    // Appendix 3: 1 of 4, 1 of 3, 1 of 3, 1 of 3, 1 of 2 + 1 of 2.
    assert_eq!(n_options("picking", "orientation"), 4);
    assert_eq!(n_options("placing", "orientation"), 3);
    assert_eq!(n_options("pushing", "axis"), 3);
    assert_eq!(n_options("pouring", "orientation"), 3);
    assert_eq!(n_options("pulling", "orientation"), 2);
    assert_eq!(n_options("pulling", "direction"), 2);
    let json = serde_json::to_value(&schemas[1]).unwrap();
    assert_eq!(json["params"][0]["kind"]["type"], "position");
    assert_eq!(json["params"][0]["kind"]["unit"], "m");
    assert_eq!(
        json["params"][1]["kind"]["options"][3]["label"],
        "From the side"
    );
}

#[test]
fn bad_scenes_are_refused() {
    let mut nan = cube("cube", 0.5, 0.0);
    nan.pose.position_m[0] = f64::NAN;
    assert!(matches!(
        noir_robot::FrankaSim::new(&scene(vec![nan])),
        Err(noir_robot::LoadError::Scene(
            noir_robot::SceneError::BadField { .. }
        ))
    ));
    assert!(matches!(
        noir_robot::FrankaSim::new(&scene(vec![cube("a", 0.5, 0.0), cube("a", 0.6, 0.0)])),
        Err(noir_robot::LoadError::Scene(
            noir_robot::SceneError::DuplicateId { .. }
        ))
    ));
    // An empty scene is fine, and runs.
    let mut empty = sim(vec![]);
    settle(&mut empty, 0.1);
    assert!(empty.objects().is_empty());
}

#[test]
fn wiping_with_a_held_sponge_cleans_under_the_sponge() {
    let sponge = ObjectSpec::new(
        "sponge",
        "sponge.n.01",
        Shape::Box {
            size_m: [0.07, 0.05, 0.03],
        },
        Pose::at([0.45, -0.2, 0.015]),
        0.03,
    )
    .with_role(Role::Wiper);
    let mut sim = sim(vec![sponge, stain("spill", 0.5, 0.1)]);
    run(
        &mut sim,
        SkillCommand::Picking {
            position_m: [0.45, -0.2, 0.02],
            orientation: PickOrientation::TopDown,
        },
    );
    assert_eq!(sim.held_object().as_deref(), Some("sponge"));
    run(
        &mut sim,
        SkillCommand::Wiping {
            start_m: [0.5, 0.1, 0.0],
        },
    );
    let left = stain_left(&sim, "spill");
    assert!(left < 0.05, "{:.0}% of the stain is left", left * 100.0);
    assert_eq!(sim.held_object().as_deref(), Some("sponge"));
}

#[test]
fn unusable_settings_are_refused() {
    let mut cfg = noir_robot::FrankaConfig::default();
    cfg.home_q_rad[3] = 1.0; // the elbow only bends one way: [-3.14, 0]
    let err = noir_robot::FrankaSim::with_config(
        &noir_robot::sim::ArmDescription::panda(),
        &scene(vec![]),
        cfg,
    )
    .unwrap_err();
    assert!(
        matches!(err, noir_robot::LoadError::BadConfig { ref field, .. } if field == "home_q_rad"),
        "{err:?}"
    );
    let mut cfg = noir_robot::FrankaConfig::default();
    cfg.physics.dt_s = f64::NAN;
    assert!(
        noir_robot::FrankaSim::with_config(
            &noir_robot::sim::ArmDescription::panda(),
            &scene(vec![]),
            cfg
        )
        .is_err()
    );
}
