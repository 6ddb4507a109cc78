//! The simulator camera on the Franka simulator: each object gets its own mask where the view
//! puts it, the arm is drawn (and masks nothing), a stain fades as the robot wipes it... and a
//! picked-and-placed cube's mask moves with it. The frames become participant-page scenes.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)] // test code

use noir_robot::backend::RobotBackend;
use noir_robot::scene::{ObjectSpec, SceneSpec, Shape, TableSpec};
use noir_robot::skills::{PickOrientation, PlaceOrientation};
use noir_robot::{FrankaSim, Pose, SkillCommand};
use noir_server::camera::Camera;
use noir_server::camera::robot_view::{HullMeshes, capture_franka};
use noir_server::stimulus::scene::{RawScene, SceneStore};

fn cube(id: &str, x: f64, y: f64) -> ObjectSpec {
    ObjectSpec::new(
        id,
        "cube.n.05",
        Shape::Box { size_m: [0.04; 3] },
        Pose::at([x, y, 0.02]),
        0.05,
    )
}

fn can(id: &str, x: f64, y: f64) -> ObjectSpec {
    ObjectSpec::new(
        id,
        "can.n.01",
        Shape::Cylinder {
            radius_m: 0.03,
            height_m: 0.1,
        },
        Pose::at([x, y, 0.05]),
        0.1,
    )
}

fn centroid(raw: &RawScene, object: usize) -> (f64, f64, usize) {
    let w = raw.width_px as usize;
    let (mut sx, mut sy, mut n) = (0.0, 0.0, 0);
    for (i, &inside) in raw.objects[object].inside.iter().enumerate() {
        if inside {
            sx += (i % w) as f64;
            sy += (i / w) as f64;
            n += 1;
        }
    }
    (sx / n.max(1) as f64, sy / n.max(1) as f64, n)
}

#[test]
fn the_camera_sees_the_objects_and_follows_a_pick_and_place() {
    let mut camera = match Camera::new(640, 480) {
        Ok(c) => c,
        Err(e) => {
            noir_testkit::skip(
                "the simulator camera tests",
                &format!("no camera on this machine: {e}"),
            );
            return;
        }
    };
    let scene = SceneSpec {
        objects: vec![cube("cube", 0.5, -0.1), can("can", 0.45, 0.15)],
        ..Default::default()
    };
    let table = TableSpec::default();
    let mut sim = FrankaSim::new(&scene).unwrap();
    for _ in 0..48 {
        sim.step();
    }
    let mut hulls = HullMeshes::default();
    let before = capture_franka(&mut camera, &sim, &table, &mut hulls).unwrap();
    let ids: Vec<&str> = before
        .objects
        .iter()
        .map(|o| o.object_id.as_str())
        .collect();
    assert_eq!(ids, ["cube", "can"]);
    let (cx, cy, n_cube) = centroid(&before, 0);
    let (kx, _, n_can) = centroid(&before, 1);
    eprintln!("cube mask {n_cube} px at ({cx:.0}, {cy:.0}); can mask {n_can} px at x {kx:.0}");
    assert!(n_cube > 100 && n_can > 100);
    // The camera looks along −x: +y is to the image's right.
    assert!(cx < kx, "cube (y = −0.1) left of the can (y = 0.15)");
    // The arm is drawn: light grey pixels that belong to no mask.
    let n_arm = before
        .rgb
        .chunks_exact(3)
        .filter(|p| {
            let (lo, hi) = (p.iter().min().unwrap(), p.iter().max().unwrap());
            *lo > 120 && hi - lo < 30
        })
        .count();
    eprintln!("arm-coloured pixels: {n_arm}");
    assert!(n_arm > 2000, "the arm is not in view");

    // Pick the cube and put it 20 cm to the right: its mask follows.
    sim.run_skill(
        &SkillCommand::Picking {
            position_m: [0.5, -0.1, 0.02],
            orientation: PickOrientation::TopDown,
        },
        30.0,
    )
    .unwrap();
    sim.run_skill(
        &SkillCommand::Placing {
            position_m: [0.5, 0.1, 0.0],
            orientation: PlaceOrientation::AsHeld,
        },
        30.0,
    )
    .unwrap();
    for _ in 0..120 {
        sim.step();
    }
    let after = capture_franka(&mut camera, &sim, &table, &mut hulls).unwrap();
    let (ax, _, n_after) = centroid(&after, 0);
    eprintln!("cube after the place: {n_after} px at x {ax:.0} (was {cx:.0})");
    assert!(
        ax > cx + 40.0,
        "the cube's mask did not move right: {cx} → {ax}"
    );
    let mut store = SceneStore::default();
    let info = store.insert(&after, None).unwrap();
    assert_eq!(info.objects.len(), 2);
}

/// An open-top container is drawn as its floor and walls: what lies inside shows through the
/// opening (a solid box would hide it), for a box basket and a round pot.
#[test]
fn what_is_inside_an_open_container_is_seen() {
    let mut camera = match Camera::new(640, 480) {
        Ok(c) => c,
        Err(e) => {
            noir_testkit::skip(
                "the simulator camera tests",
                &format!("no camera on this machine: {e}"),
            );
            return;
        }
    };
    let basket = ObjectSpec::new(
        "basket",
        "basket.n.01",
        Shape::Box {
            size_m: [0.2, 0.2, 0.08],
        },
        Pose::at([0.5, -0.15, 0.04]),
        0.3,
    )
    .with_walls(0.01);
    let pot = ObjectSpec::new(
        "pot",
        "pot.n.01",
        Shape::Cylinder {
            radius_m: 0.1,
            height_m: 0.08,
        },
        Pose::at([0.5, 0.15, 0.04]),
        0.3,
    )
    .with_walls(0.01);
    let scene = SceneSpec {
        objects: vec![
            basket,
            pot,
            cube("in_basket", 0.5, -0.15),
            cube("in_pot", 0.5, 0.15),
        ],
        ..Default::default()
    };
    let mut sim = FrankaSim::new(&scene).unwrap();
    for _ in 0..48 {
        sim.step();
    }
    let mut hulls = HullMeshes::default();
    let raw = capture_franka(&mut camera, &sim, &TableSpec::default(), &mut hulls).unwrap();
    for (i, id) in ["basket", "pot", "in_basket", "in_pot"].iter().enumerate() {
        let (_, _, n) = centroid(&raw, i);
        eprintln!("{id}: {n} px");
        assert!(n > 100, "{id} is not seen: {n} px");
    }
}

/// Tiago's camera sees the whole floor plan: every object of a Tiago task has a mask.
#[test]
fn the_tiago_camera_sees_every_object_of_its_task() {
    use std::sync::{Arc, Mutex};

    use noir_robot::TiagoSim;
    use noir_robot::tiago::TiagoConfig;
    use noir_server::camera::robot_view::{TiagoCamera, tiago_view};
    use noir_server::stimulus::SceneSource;
    let camera = match Camera::new(640, 480) {
        Ok(c) => c,
        Err(e) => {
            noir_testkit::skip(
                "the simulator camera tests",
                &format!("no camera on this machine: {e}"),
            );
            return;
        }
    };
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/tasks");
    let task = noir_server::tasks::tasks_check::load_task(&dir, "TrashDisposal").unwrap();
    let cfg = TiagoConfig {
        poses: task.poses.clone(),
        start: task.start,
        ..TiagoConfig::default()
    };
    let sim = TiagoSim::new(&task.scene, cfg).unwrap();
    let view = tiago_view(&sim.objects(), &task.poses);
    let cam = TiagoCamera::new(camera, Arc::new(Mutex::new(sim)), view);
    let raw = cam.capture().unwrap();
    assert_eq!(raw.objects.len(), task.scene.objects.len());
    for (i, o) in raw.objects.iter().enumerate() {
        let (_, _, n) = centroid(&raw, i);
        eprintln!("{}: {n} px", o.object_id);
        assert!(n > 30, "{} is barely visible: {n} px", o.object_id);
    }
}
