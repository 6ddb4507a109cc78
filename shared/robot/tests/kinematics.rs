//! The Panda's model: joints, forward kinematics against rapier's own link poses, and the
//! inverse kinematics round trip.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use nalgebra::{Isometry3, Translation3};
use noir_robot::Pose;
use noir_robot::kinematics::{SerialChain, iso_from_pose};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{RngCore, SeedableRng};

fn uniform(rng: &mut ChaCha8Rng) -> f64 {
    (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64
}

#[test]
fn panda_loads_with_seven_arm_and_two_finger_joints() {
    let sim = common::sim(vec![]);
    assert_eq!(sim.joint_counts(), (7, 2));
    let state = noir_robot::RobotBackend::state(&sim);
    let names: Vec<&str> = state.joints.iter().map(|j| j.name.as_str()).collect();
    assert_eq!(names[0], "panda_joint1");
    assert_eq!(names[6], "panda_joint7");
    assert_eq!(&names[7..], ["panda_finger_joint1", "panda_finger_joint2"]);
    // Every link that has a collision mesh got a body; the hand is among them.
    let links: Vec<String> = sim.link_poses().into_iter().map(|(n, _)| n).collect();
    for l in [
        "panda_link0",
        "panda_link7",
        "panda_hand",
        "panda_leftfinger",
        "panda_rightfinger",
    ] {
        assert!(links.iter().any(|n| n == l), "no body for {l}: {links:?}");
    }
}

#[test]
fn a_missing_mesh_is_an_error_not_a_robot_without_colliders() {
    let mut desc = noir_robot::sim::ArmDescription::panda();
    let meshes: Vec<(&str, &[u8])> = desc
        .meshes
        .iter()
        .copied()
        .filter(|(p, _)| !p.ends_with("hand.obj"))
        .collect();
    desc.meshes = &meshes;
    let err = noir_robot::FrankaSim::with_config(&desc, &common::scene(vec![]), Default::default())
        .unwrap_err();
    assert_eq!(
        err,
        noir_robot::LoadError::MissingMesh {
            mesh: "meshes/collision/hand.obj".into()
        }
    );
}

#[test]
fn chain_forward_kinematics_matches_rapier_link_poses() {
    let mut sim = common::sim(vec![]);
    // Move somewhere away from home, then compare our tool frame with rapier's hand body.
    noir_robot::RobotBackend::run_skill(
        &mut sim,
        &noir_robot::SkillCommand::Reaching {
            position_m: [0.45, 0.2, 0.3],
            rpy_rad: [3.0, 0.3, 0.5],
        },
        10.0,
    )
    .unwrap();
    let hand = sim
        .link_poses()
        .into_iter()
        .find(|(n, _)| n == "panda_hand")
        .unwrap()
        .1;
    let from_rapier = iso_from_pose(&hand) * Translation3::new(0.0, 0.0, 0.105);
    let ours = iso_from_pose(&sim.tcp());
    let dp = (from_rapier.translation.vector - ours.translation.vector).norm();
    let dr = from_rapier.rotation.angle_to(&ours.rotation);
    assert!(dp < 1e-4 && dr < 1e-3, "chain vs rapier: {dp} m, {dr} rad");
    // And the arm got there: the tool is within 5 mm of the goal.
    let goal = [0.45, 0.2, 0.3];
    let p = sim.tcp().position_m;
    let err =
        ((p[0] - goal[0]).powi(2) + (p[1] - goal[1]).powi(2) + (p[2] - goal[2]).powi(2)).sqrt();
    assert!(err < 0.005, "tool at {p:?}, {err} m from the goal");
}

#[test]
fn ik_round_trip_on_random_reachable_poses() {
    let sim = common::sim(vec![]);
    let limits = sim.joint_limits();
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let n = 200;
    let mut solved = 0;
    for _ in 0..n {
        // A random configuration well inside the limits gives a pose that is reachable.
        let q: Vec<f64> = limits
            .iter()
            .map(|(lo, hi)| {
                let mid = (lo + hi) / 2.0;
                mid + (uniform(&mut rng) - 0.5) * 0.8 * (hi - lo)
            })
            .collect();
        let target = sim.forward_kinematics(&q);
        let sol = sim.inverse_kinematics(&target);
        if !sol.converged {
            continue;
        }
        solved += 1;
        let got = iso_from_pose(&sim.forward_kinematics(&sol.q));
        let want = iso_from_pose(&target);
        let dp = (got.translation.vector - want.translation.vector).norm();
        let dr = got.rotation.angle_to(&want.rotation);
        assert!(
            dp < 1e-3 && dr < 1e-2,
            "converged but off: {dp} m, {dr} rad"
        );
        for (v, (lo, hi)) in sol.q.iter().zip(&limits) {
            assert!(
                v >= lo && v <= hi,
                "joint outside its limits: {v} not in [{lo}, {hi}]"
            );
        }
    }
    assert!(
        solved >= n * 99 / 100,
        "only {solved} of {n} reachable poses solved"
    );
}

#[test]
fn ik_reports_the_residual_of_an_unreachable_pose() {
    let sim = common::sim(vec![]);
    let far = Pose::from_rpy([1.5, 0.0, 0.3], [std::f64::consts::PI, 0.0, 0.0]);
    let sol = sim.inverse_kinematics(&far);
    assert!(!sol.converged);
    // The Panda reaches about 0.86 m from its shoulder; the residual says how far short.
    assert!(sol.position_error_m > 0.4, "{sol:?}");
}

#[test]
fn chain_from_urdf_refuses_a_tip_that_is_not_connected() {
    let robot = rapier3d_urdf::urdf_rs::read_from_string(noir_robot::assets::PANDA_URDF).unwrap();
    let err = SerialChain::from_urdf(&robot, "panda_link0", "no_such_link").unwrap_err();
    assert!(
        matches!(err, noir_robot::kinematics::ChainError::NoPath { .. }),
        "{err:?}"
    );
    let chain = SerialChain::from_urdf(&robot, "panda_link0", "panda_grasptarget").unwrap();
    assert_eq!(chain.n_joints(), 7);
    // At zero the Panda stands up with its flange turned down: the tool is at
    // x = 0.088 (link 7's offset), z = 0.333 + 0.316 + 0.384 - 0.107 - 0.105 = 0.521 + 0.3.
    let t: Isometry3<f64> = chain.forward(&[0.0; 7]);
    let want = [0.088, 0.0, 0.821];
    for (got, want) in t.translation.vector.iter().zip(want) {
        assert!((got - want).abs() < 1e-9, "{t:?}");
    }
}
