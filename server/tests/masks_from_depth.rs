//! Masks from depth, measured against the simulator's ground truth: simulator scenes (the
//! Franka's default workspace, Franka tasks, Tiago tasks seen from a head-height camera) are
//! rendered, their depth goes through the RGB-D noise model, the class-agnostic tabletop
//! segmentation runs on RGB + noisy depth + intrinsics + extrinsics alone, and its masks are
//! matched (greedily by IoU) to the id buffer. Pixel → 3-D targeting is measured at each solid
//! object's top centre, whose position the simulator knows. The numbers are in
//! docs/perception.md, "Masks from depth"; the thresholds are the measured values less a margin.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)] // test code

use std::path::PathBuf;
use std::time::Instant;

use nalgebra::{Point3, UnitQuaternion, Vector3};
use noir_robot::FrankaSim;
use noir_robot::scene::{ObjectState, Shape, TableSpec};
use noir_server::camera::robot_view::{HullMeshes, default_scene, franka_scene, tiago_scene};
use noir_server::camera::{Camera, CameraScene, View};
use noir_server::perception::depth_noise::{self, DepthNoise};
use noir_server::perception::geometry::pixel_to_base;
use noir_server::perception::tabletop::{TabletopParams, segment_tabletop};
use noir_server::tasks::tasks_check::{self, TaskRobot};

const W: u32 = 640;
const H: u32 = 480;

fn camera() -> Option<Camera> {
    match Camera::new(W, H) {
        Ok(c) => Some(c),
        Err(e) => {
            noir_testkit::skip(
                "the masks-from-depth tests",
                &format!("no camera on this machine: {e}"),
            );
            None
        }
    }
}

fn tasks_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../config/tasks")
}

/// One object's result.
#[derive(Debug)]
struct ObjectResult {
    id: String,
    gt_area_px: usize,
    iou: f64,
    /// Segment centroid (visible surface) to the object's centre, mm.
    centroid_error_mm: Option<f64>,
    /// `pixel_to_base` at the projected top centre to the top centre, mm.
    target_error_mm: Option<f64>,
}

#[derive(Debug)]
struct FrameResult {
    objects: Vec<ObjectResult>,
    n_segments: usize,
    n_unmatched_segments: usize,
    segment_ms: f64,
}

impl FrameResult {
    fn mean_iou(&self) -> f64 {
        self.objects.iter().map(|o| o.iou).sum::<f64>() / self.objects.len().max(1) as f64
    }
}

/// The top centre of a solid object (`None` for a container: its top centre is air).
fn top_centre(o: &ObjectState) -> Option<Point3<f64>> {
    if o.wall_m.is_some() {
        return None;
    }
    let half_m = match o.shape {
        Shape::Box { size_m } => size_m[2] / 2.0,
        Shape::Cylinder { height_m, .. } => height_m / 2.0,
        Shape::Sphere { radius_m } => radius_m,
    };
    let [x, y, z, w] = o.pose.orientation_xyzw;
    let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z));
    Some(Point3::from(o.pose.position_m) + q * Vector3::new(0.0, 0.0, half_m))
}

/// Gaussian noise of `sigma` levels on every 8-bit channel (a camera's RGB is not the
/// renderer's flat colours), seeded.
fn rgb_noise(rgb: &[u8], sigma: f64, seed: u64) -> Vec<u8> {
    use rand_chacha::ChaCha8Rng;
    use rand_chacha::rand_core::{RngCore, SeedableRng};
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut uniform = || ((rng.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
    rgb.iter()
        .map(|&c| {
            let g = (-2.0 * uniform().ln()).sqrt() * (std::f64::consts::TAU * uniform()).cos();
            (f64::from(c) + sigma * g).round().clamp(0.0, 255.0) as u8
        })
        .collect()
}

/// The segmentation without its RGB refinement (depth alone; enclosed holes are still filled).
fn depth_only() -> TabletopParams {
    TabletopParams {
        fill_iterations: 0,
        close_radius_px: 0,
        ..TabletopParams::default()
    }
}

/// Render, add noise, segment, match, target.
fn measure(
    name: &str,
    camera: &mut Camera,
    scene: &CameraScene,
    selectable: &[(u32, String, String)],
    objects: &[ObjectState],
    seed: u64,
    params: &TabletopParams,
) -> FrameResult {
    let mut frame = camera.render(scene).unwrap();
    frame.rgb = rgb_noise(&frame.rgb, 4.0, seed);
    let (w, h) = (W as usize, H as usize);
    let k = scene.view.intrinsics(W, H);
    let camera_to_base = scene.view.camera_to_world().unwrap();
    let noise = DepthNoise {
        seed,
        ..DepthNoise::default()
    };
    let noisy = depth_noise::apply(&frame.depth_m, w, h, &noise).unwrap();
    let t0 = Instant::now();
    let segments = segment_tabletop(&frame.rgb, &noisy, w, h, &k, &camera_to_base, params).unwrap();
    let segment_ms = t0.elapsed().as_secs_f64() * 1e3;

    // Ground truth: every object that is not a flat patch and shows at least the smallest mask
    // the segmentation keeps.
    let mut gt = Vec::new();
    for ((mask_id, id, _), o) in selectable.iter().zip(objects) {
        assert_eq!(id, &o.id);
        let area = frame.area_px(*mask_id);
        if o.role.is_patch() || area < params.min_area_px {
            eprintln!(
                "  {name}: {id} left out ({area} px, patch: {})",
                o.role.is_patch()
            );
            continue;
        }
        let inside: Vec<bool> = frame.ids.iter().map(|v| v == mask_id).collect();
        gt.push((*mask_id, o, inside, area));
    }
    // Greedy one-to-one matching by IoU, best pair first.
    let mut pairs = Vec::new();
    for (g, (_, _, inside, _)) in gt.iter().enumerate() {
        for (s, seg) in segments.iter().enumerate() {
            let inter = inside
                .iter()
                .zip(&seg.mask.inside)
                .filter(|(a, b)| **a && **b)
                .count();
            if inter > 0 {
                let union = inside
                    .iter()
                    .zip(&seg.mask.inside)
                    .filter(|(a, b)| **a || **b)
                    .count();
                pairs.push((inter as f64 / union as f64, g, s));
            }
        }
    }
    pairs.sort_by(|a, b| b.0.total_cmp(&a.0));
    let (mut gt_match, mut seg_used) = (vec![None; gt.len()], vec![false; segments.len()]);
    for (iou, g, s) in pairs {
        if gt_match[g].is_none() && !seg_used[s] {
            gt_match[g] = Some((s, iou));
            seg_used[s] = true;
        }
    }
    for (seg, _) in segments.iter().zip(&seg_used).filter(|(_, used)| !**used) {
        eprintln!(
            "  {name}: unmatched segment of {} px at {:.3?}, heights {:.3}..{:.3} m, box {:?}",
            seg.mask.area_px(),
            seg.centroid_base_m.coords.as_slice(),
            seg.bottom_height_m,
            seg.top_height_m,
            seg.bbox_px
        );
    }
    let mut results = Vec::new();
    for ((mask_id, o, _, area), matched) in gt.iter().zip(&gt_match) {
        let centroid_error_mm = matched.map(|(s, _)| {
            (segments[s].centroid_base_m - Point3::from(o.pose.position_m)).norm() * 1e3
        });
        // Targeting at the top centre, where the exact depth shows it (not hidden).
        let target_error_mm = top_centre(o).and_then(|top| {
            let [u, v] = k.project(&(camera_to_base.inverse() * top))?;
            let (ui, vi) = (u.round() as usize, v.round() as usize);
            if ui >= w || vi >= h || frame.ids[vi * w + ui] != *mask_id {
                return None;
            }
            let exact = pixel_to_base(u, v, &frame.depth_m, w, h, &k, &camera_to_base, 0).ok()?;
            if (exact - top).norm() > 0.003 {
                return None; // the ray meets something else first
            }
            let p = pixel_to_base(u, v, &noisy, w, h, &k, &camera_to_base, 3).unwrap();
            Some((p - top).norm() * 1e3)
        });
        results.push(ObjectResult {
            id: o.id.clone(),
            gt_area_px: *area,
            iou: matched.map_or(0.0, |(_, iou)| iou),
            centroid_error_mm,
            target_error_mm,
        });
    }
    let result = FrameResult {
        n_unmatched_segments: seg_used.iter().filter(|u| !**u).count(),
        n_segments: segments.len(),
        objects: results,
        segment_ms,
    };
    eprintln!(
        "{name}: {} segments ({} unmatched), mean IoU {:.3}, segmentation {:.0} ms",
        result.n_segments,
        result.n_unmatched_segments,
        result.mean_iou(),
        result.segment_ms
    );
    for o in &result.objects {
        let mm = |v: Option<f64>| v.map_or("-".to_owned(), |v| format!("{v:.1}"));
        eprintln!(
            "  {:<28} {:>6} px  IoU {:.3}  centroid {:>6} mm  target {:>5} mm",
            o.id,
            o.gt_area_px,
            o.iou,
            mm(o.centroid_error_mm),
            mm(o.target_error_mm)
        );
    }
    result
}

/// The Franka scene measured with the full segmentation, and without its RGB refinement.
fn franka_frame(
    camera: &mut Camera,
    name: &str,
    scene: &noir_robot::SceneSpec,
    table: &TableSpec,
) -> (FrameResult, FrameResult) {
    let mut sim = FrankaSim::new(scene).unwrap();
    for _ in 0..48 {
        sim.step();
    }
    let (cam_scene, selectable) = franka_scene(&sim, table, &mut HullMeshes::default());
    let objects = sim.objects();
    let params = TabletopParams::default();
    let full = measure(name, camera, &cam_scene, &selectable, &objects, 7, &params);
    let name = format!("{name} (depth only)");
    let depth = measure(
        &name,
        camera,
        &cam_scene,
        &selectable,
        &objects,
        7,
        &depth_only(),
    );
    (full, depth)
}

/// A head-height camera (1.2 m, Tiago's head with the torso down) 1.1 m from `object` on the
/// side facing the robot's start, looking at its foot: what Tiago sees after driving up to it.
fn head_view(object: &ObjectState, start_xy: [f64; 2]) -> View {
    let [ox, oy, _] = object.pose.position_m;
    let d = Vector3::new(start_xy[0] - ox, start_xy[1] - oy, 0.0)
        .try_normalize(1e-9)
        .unwrap_or(Vector3::x());
    let eye = [ox + 1.1 * d.x, oy + 1.1 * d.y, 1.2].map(|v| v as f32);
    View {
        eye_m: eye,
        target_m: [ox as f32, oy as f32, 0.05],
        up: [0.0, 0.0, 1.0],
        fov_y_rad: 45f32.to_radians(), // an Xtion's vertical field of view
        near_m: 0.05,
        far_m: 20.0,
    }
}

/// Thresholds: measured values (docs/perception.md) less a margin. With the RGB refinement
/// every segmentable object measured IoU ≥ 0.998; targeting ≤ 2.0 mm; the visible surface's
/// centroid within 125 mm of the object's centre (a large pot seen from one side).
const MIN_IOU: f64 = 0.97;
const MAX_TARGET_MM: f64 = 4.0;
const MAX_CENTROID_MM: f64 = 140.0;

/// Every object but `known_misses` (limits of the method, in the docs) is found and targeted.
fn assert_objects(result: &FrameResult, known_misses: &[&str]) {
    for o in &result.objects {
        if let Some(mm) = o.target_error_mm {
            assert!(mm <= MAX_TARGET_MM, "{}: target error {mm:.1} mm", o.id);
        }
        if known_misses.contains(&o.id.as_str()) {
            continue;
        }
        assert!(o.iou >= MIN_IOU, "{}: IoU {:.3} < {MIN_IOU}", o.id, o.iou);
        let mm = o.centroid_error_mm.unwrap();
        assert!(mm <= MAX_CENTROID_MM, "{}: centroid {mm:.0} mm off", o.id);
    }
    assert_eq!(
        result.n_unmatched_segments, 0,
        "a segment that is no object"
    );
}

#[test]
fn franka_default_workspace_masks_from_noisy_depth() {
    let Some(mut camera) = camera() else { return };
    let (full, depth) = franka_frame(
        &mut camera,
        "franka default",
        &default_scene(),
        &TableSpec::default(),
    );
    assert_eq!(
        full.objects.len(),
        4,
        "mug, bowl, sponge, teapot (the spill is flat)"
    );
    assert_objects(&full, &[]);
    // Depth alone (no RGB refinement) measured a mean IoU of 0.904, each object ≥ 0.866: the
    // refinement is what recovers the edges and the bottom 12 mm.
    assert!(depth.mean_iou() >= 0.87, "{:.3}", depth.mean_iou());
    assert!(depth.objects.iter().all(|o| o.iou >= 0.83));
}

#[test]
fn franka_task_scenes_masks_from_noisy_depth() {
    let Some(mut camera) = camera() else { return };
    // The pot stands on the stove: one segment (matched to the stove, IoU 0.57). The place mat
    // is 4 mm thick: part of the table by depth.
    let known_misses = ["pot.n.01_1", "stove.n.01_1", "place_mat.n.01_1"];
    for name in ["PourTea", "CookPasta", "SetTable", "CollectToy", "Sandwich"] {
        let task = tasks_check::load_task(&tasks_dir(), name).unwrap();
        assert_eq!(task.robot, TaskRobot::Franka);
        let (full, _) = franka_frame(&mut camera, name, &task.scene, &task.scene.table);
        assert_objects(&full, &known_misses);
    }
}

#[test]
fn tiago_task_scenes_from_a_head_camera() {
    let Some(mut camera) = camera() else { return };
    for name in ["TrashDisposal", "WaterPlant"] {
        let task = tasks_check::load_task(&tasks_dir(), name).unwrap();
        assert_eq!(task.robot, TaskRobot::Tiago);
        let robot = tasks_check::simulator(&task).unwrap();
        let state = robot.state();
        for (i, object) in state.objects.iter().enumerate() {
            let view = head_view(object, [task.start[0], task.start[1]]);
            let (scene, selectable) = tiago_scene(&state, view);
            let r = measure(
                &format!("{name} at {}", object.id),
                &mut camera,
                &scene,
                &selectable,
                &state.objects,
                11 + i as u64,
                &TabletopParams::default(),
            );
            assert_objects(&r, &[]);
            assert_eq!(r.objects.len(), 1, "one object in view");
        }
    }
}
