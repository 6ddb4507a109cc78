//! A few-shot dataset rendered by the simulator camera (paper NOIR, Sec. 3.3 and App. 7.1).
//!
//! A Franka task's reference solution is run on its simulator; before each step the camera's
//! scene is kept as a *stage*, labelled with the (object, skill) that step does: the object as
//! the participant would pick it under "what" ([`object_of`]: the held object for placing, else
//! the object nearest the step's point; a pouring step's is the container poured into), the
//! skill by its name. Each label gets
//! `per_label` observations per split, cycling through the stages it occurs at (CookPasta pushes
//! its knob at the first and the last step). An observation is its stage's scene with the
//! objects changed in the rendered scene, not re-simulated, which for objects at rest is the same
//! picture. Objects resting on another (the pot on the stove, the pasta in the pot) move with
//! it; the held object and the arm stay where they are.
//!
//! Every observation gets a small jitter (each resting group moved up to 1 cm in x and y and
//! turned up to 5° about z), so no two are the same picture. The splits then differ by:
//! - `train`, `base`: the jitter only (different seeded draws: `base` is the held-out set the
//!   training data is most like);
//! - `position`: each group moved 5–10 cm in a random direction (kept on the table and, where
//!   30 draws allow, clear of the groups moved before it);
//! - `pose`: each group turned 45–135° either way about z (invisible on a cylinder's body: only
//!   what is not symmetric, boxes and groups, shows it);
//! - `instance`: each object scaled by 0.7–0.85 or 1.15–1.3 about its base, and its colour's
//!   channels permuted (another variant of the same category: colour and size; the scene
//!   spec has no shape variants of a category);
//! - `context`: 2–4 distractors (boxes, cylinders and spheres of 2.5–5 cm, random colours) on
//!   free spots of the table, at least 10 cm from every object.
//!
//! Stages whose skill has a position (every CookPasta step: picking, placing, pouring at a
//! point, pushing from a start point) also keep that point, the skill parameter the participant
//! would choose, for the one-shot point prediction (App. 7.2). It moves with what it is about:
//! the label's object (the knob for a push from 13 cm beside it, the pot for a pour), or for
//! placing (the object is held) the object under the point (the pot for the pasta); a point on
//! the bare table (putting the pitcher back) stays where it is. Each observation has it
//! projected to the image ([`Observation::point_px`]) and the pixels of the object it follows
//! ([`Observation::mask_px`]).
//!
//! One seed gives one dataset.

use std::path::PathBuf;

use nalgebra::{Point3, UnitQuaternion, Vector3};
use noir_learn::{Label, RgbImage};
use noir_robot::FrankaSim;
use noir_robot::backend::{RobotBackend, SkillStatus};
use noir_robot::scene::{ObjectState, Role, Shape as ObjectShape, TableSpec};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{RngCore, SeedableRng};
use serde::Serialize;
use thiserror::Error;

use crate::camera::robot_view::{HullMeshes, franka_scene};
use crate::camera::{Camera, CameraError, CameraScene, Item, Shape};
use crate::session::catalog::object_of;
use crate::tasks::tasks_check::{self, SKILL_TIMEOUT_S, TaskError, TaskRobot};

/// A dataset split.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Split {
    Train,
    Base,
    Position,
    Pose,
    Instance,
    Context,
}

impl Split {
    /// The held-out splits, in report order.
    pub const TESTS: [Split; 5] = [
        Split::Base,
        Split::Position,
        Split::Pose,
        Split::Instance,
        Split::Context,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Base => "base",
            Split::Position => "position",
            Split::Pose => "pose",
            Split::Instance => "instance",
            Split::Context => "context",
        }
    }
}

/// What to generate.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetConfig {
    /// The folder of tasks (`config/tasks`).
    pub tasks_dir: PathBuf,
    /// A Franka task, e.g. `CookPasta`.
    pub task: String,
    /// Observations of each label in the training split (the paper: 15).
    pub train_per_label: usize,
    /// Observations of each label in each held-out split.
    pub test_per_label: usize,
    /// Seeds every variation.
    pub seed: u64,
    pub width_px: u32,
    pub height_px: u32,
}

impl Default for DatasetConfig {
    fn default() -> Self {
        Self {
            tasks_dir: noir_onnx::workspace_root().join("config/tasks"),
            task: "CookPasta".into(),
            train_per_label: 15,
            test_per_label: 15,
            seed: 0,
            width_px: 320,
            height_px: 240,
        }
    }
}

/// One rendered observation.
#[derive(Debug, Clone)]
pub struct Observation {
    pub split: Split,
    /// The solution step (0-based) whose scene this is.
    pub stage: usize,
    pub label: Label,
    pub image: RgbImage,
    /// The step's position parameter as seen in this image, `[x_px, y_px]` from the top-left
    /// corner; `None` for a skill without a position or a point out of view.
    pub point_px: Option<[f64; 2]>,
    /// Row-major indices of the pixels of the object the point follows (else the label's
    /// object): the "random point on the object" baseline draws from them.
    pub mask_px: Vec<u32>,
}

/// Why the dataset could not be made.
#[derive(Debug, Error)]
pub enum DatasetError {
    #[error(transparent)]
    Task(#[from] TaskError),
    #[error("task {task} is for the {robot:?} robot; the dataset renders Franka tasks")]
    NotFranka { task: String, robot: TaskRobot },
    #[error("task {task}, step {step}: {problem}")]
    Step {
        task: String,
        step: usize,
        problem: String,
    },
    #[error("task {task}: {problem}")]
    Labels { task: String, problem: String },
    #[error("the dataset's camera: {0}")]
    Camera(#[from] CameraError),
    #[error("a rendered frame: {0}")]
    Image(#[from] noir_learn::OnnxError),
}

/// A stage: the scene before a solution step, and what that step does.
#[derive(Debug, Clone)]
pub struct Stage {
    pub step: usize,
    pub label: Label,
    scene: CameraScene,
    groups: Vec<Group>,
    point: Option<StagePoint>,
}

/// A stage's skill position and what carries it when the scene is varied.
#[derive(Debug, Clone)]
struct StagePoint {
    point_m: [f32; 3],
    /// The group and member it moves with (`None`: it stays put).
    follows: Option<(usize, usize)>,
    /// The mask of the object it is about.
    mask_id: u32,
}

impl Stage {
    /// The step's position parameter (world frame, m), if its skill has one.
    pub fn point_m(&self) -> Option<[f32; 3]> {
        self.point.as_ref().map(|p| p.point_m)
    }
}

/// Objects moved together: a root resting on the table and whatever rests on it.
#[derive(Debug, Clone)]
struct Group {
    /// Mask ids (the root first).
    members: Vec<Member>,
    /// The root's centre, m.
    centre_m: [f32; 3],
    /// The root's footprint radius, m.
    radius_m: f32,
}

#[derive(Debug, Clone)]
struct Member {
    mask_id: u32,
    centre_m: [f32; 3],
    half_height_m: f32,
    /// Its footprint radius, m.
    radius_m: f32,
}

/// The stages of `config.task`, in solution order.
pub fn stages(config: &DatasetConfig) -> Result<Vec<Stage>, DatasetError> {
    let task = tasks_check::load_task(&config.tasks_dir, &config.task)?;
    if task.robot != TaskRobot::Franka {
        return Err(DatasetError::NotFranka {
            task: task.name,
            robot: task.robot,
        });
    }
    let step_error = |step: usize, problem: String| DatasetError::Step {
        task: task.name.clone(),
        step: step + 1,
        problem,
    };
    let mut sim = FrankaSim::new(&task.scene).map_err(|e| step_error(0, e.to_string()))?;
    let mut hulls = HullMeshes::default();
    let mut out = Vec::with_capacity(task.solution.len());
    for (step, command) in task.solution.iter().enumerate() {
        let state = sim.state();
        let object = object_of(command, &state, &[])
            .map(|id| on_top(&id, command, &state.objects))
            .ok_or_else(|| {
                step_error(
                    step,
                    "no object the step acts on (nothing held, nothing near)".into(),
                )
            })?;
        let (scene, selectable) = franka_scene(&sim, &task.scene.table, &mut hulls);
        let groups = groups(&sim.objects());
        let point = command
            .position()
            .map(|(_, p)| stage_point(p, &object, &selectable, &groups));
        out.push(Stage {
            step,
            label: Label::new(object, command.skill().as_str()),
            scene,
            groups,
            point,
        });
        let status = sim
            .run_skill(command, SKILL_TIMEOUT_S)
            .map_err(|e| step_error(step, e.to_string()))?;
        if !matches!(status, SkillStatus::Done { .. }) {
            return Err(step_error(
                step,
                format!("the step did not finish: {status:?}"),
            ));
        }
    }
    Ok(out)
}

/// Where a step's position `p_m` is and what carries it (see the module docs).
fn stage_point(
    p_m: [f64; 3],
    object: &str,
    selectable: &[(u32, String, String)],
    groups: &[Group],
) -> StagePoint {
    let point_m = p_m.map(|v| v as f32);
    let label_mask = selectable
        .iter()
        .find(|(_, id, _)| id == object)
        .map_or(0, |(mask_id, _, _)| *mask_id);
    let member_of = |mask_id: u32| {
        groups.iter().enumerate().find_map(|(g, group)| {
            group
                .members
                .iter()
                .position(|m| m.mask_id == mask_id)
                .map(|k| (g, k))
        })
    };
    // A held object is in no group: the point is then about the topmost object under it (the
    // pot, not the stove it stands on).
    let follows = member_of(label_mask).or_else(|| {
        groups
            .iter()
            .enumerate()
            .flat_map(|(gi, g)| g.members.iter().enumerate().map(move |(k, m)| ((gi, k), m)))
            .filter(|(_, m)| {
                (m.centre_m[0] - point_m[0]).hypot(m.centre_m[1] - point_m[1]) < m.radius_m
            })
            .max_by(|a, b| a.1.centre_m[2].total_cmp(&b.1.centre_m[2]))
            .map(|(at, _)| at)
    });
    StagePoint {
        point_m,
        follows,
        mask_id: follows.map_or(label_mask, |(g, k)| groups[g].members[k].mask_id),
    }
}

/// What a pouring step pours into: the topmost container whose footprint holds the step's
/// point, so pouring at the pot on the stove is the pot's, not the stove's under it nor a
/// mushroom already in it (the catalog's nearest-first choice can give either). Other steps,
/// and a pour at no container, keep `nearest`.
fn on_top(nearest: &str, command: &noir_robot::SkillCommand, objects: &[ObjectState]) -> String {
    let noir_robot::SkillCommand::Pouring { position_m: p, .. } = command else {
        return nearest.to_owned();
    };
    objects
        .iter()
        .filter(|o| {
            let q = o.pose.position_m;
            !o.held
                && matches!(o.role, Role::Container { .. })
                && (q[0] - p[0]).hypot(q[1] - p[1]) < f64::from(footprint_m(o))
        })
        .max_by(|a, b| a.pose.position_m[2].total_cmp(&b.pose.position_m[2]))
        .map_or_else(|| nearest.to_owned(), |o| o.id.clone())
}

/// The radius of an object's footprint on the table, m.
fn footprint_m(o: &ObjectState) -> f32 {
    match o.shape {
        ObjectShape::Box { size_m } => (size_m[0].hypot(size_m[1]) / 2.0) as f32,
        ObjectShape::Cylinder { radius_m, .. } | ObjectShape::Sphere { radius_m } => {
            radius_m as f32
        }
    }
}

/// The labels in order of first appearance, each with the stages it occurs at.
pub fn labels(stages: &[Stage]) -> Vec<(Label, Vec<usize>)> {
    let mut out: Vec<(Label, Vec<usize>)> = Vec::new();
    for (i, s) in stages.iter().enumerate() {
        match out.iter_mut().find(|(l, _)| *l == s.label) {
            Some((_, at)) => at.push(i),
            None => out.push((s.label.clone(), vec![i])),
        }
    }
    out
}

/// Render every split: `train_per_label` training and `test_per_label` held-out observations
/// per label and split. `progress` is told each split as it starts.
pub fn generate(
    config: &DatasetConfig,
    mut progress: impl FnMut(Split),
) -> Result<Vec<Observation>, DatasetError> {
    let stages = stages(config)?;
    let labels = labels(&stages);
    if labels.len() < 2 {
        return Err(DatasetError::Labels {
            task: config.task.clone(),
            problem: format!(
                "its solution has {} (object, skill) label(s); retrieval needs two",
                labels.len()
            ),
        });
    }
    let table = tasks_check::load_task(&config.tasks_dir, &config.task)?
        .scene
        .table;
    let mut camera = Camera::new(config.width_px, config.height_px)?;
    let mut out = Vec::new();
    let splits = std::iter::once((Split::Train, config.train_per_label))
        .chain(Split::TESTS.map(|s| (s, config.test_per_label)));
    for (split_index, (split, n)) in splits.enumerate() {
        progress(split);
        let mut rng = ChaCha8Rng::seed_from_u64(
            config
                .seed
                .wrapping_mul(0x9E37_79B9_7F4A_7C15)
                .wrapping_add(split_index as u64),
        );
        for (label, at) in &labels {
            for i in 0..n {
                let stage = &stages[at[i % at.len()]];
                let (scene, point_m) = vary(stage, split, &table, &mut rng);
                let frame = camera.render(&scene)?;
                let (w, h) = (f64::from(frame.width_px), f64::from(frame.height_px));
                let point_px = point_m
                    .and_then(|p| {
                        let aspect = frame.width_px as f32 / frame.height_px as f32;
                        scene.view.project(aspect, p.map(f64::from))
                    })
                    .map(|[fx, fy]| [fx * w, fy * h])
                    .filter(|&[x, y]| (0.0..w).contains(&x) && (0.0..h).contains(&y));
                let mask_px = stage.point.as_ref().map_or_else(Vec::new, |p| {
                    (0u32..)
                        .zip(&frame.ids)
                        .filter(|&(_, &id)| id == p.mask_id)
                        .map(|(i, _)| i)
                        .collect()
                });
                out.push(Observation {
                    split,
                    stage: stage.step,
                    label: label.clone(),
                    image: RgbImage::new(frame.width_px, frame.height_px, frame.rgb)?,
                    point_px,
                    mask_px,
                });
            }
        }
    }
    Ok(out)
}

/// The resting groups of the scene's objects (mask id `i + 1` is `objects[i]`, as
/// [`franka_scene`] numbers them); a held object is in none, so it stays in the gripper.
fn groups(objects: &[ObjectState]) -> Vec<Group> {
    let radius = footprint_m;
    let centre = |o: &ObjectState| o.pose.position_m.map(|v| v as f32);
    // What each object rests on: the lowest object under its centre, if any.
    let support = |i: usize| -> Option<usize> {
        let c = centre(&objects[i]);
        objects
            .iter()
            .enumerate()
            .filter(|&(j, o)| {
                let d = centre(o);
                j != i && !o.held && d[2] < c[2] && (c[0] - d[0]).hypot(c[1] - d[1]) < radius(o)
            })
            .min_by(|a, b| centre(a.1)[2].total_cmp(&centre(b.1)[2]))
            .map(|(j, _)| j)
    };
    let mut out: Vec<(usize, Group)> = Vec::new();
    for (i, o) in objects.iter().enumerate() {
        if o.held {
            continue;
        }
        let root = support(i).unwrap_or(i);
        let member = Member {
            mask_id: i as u32 + 1,
            centre_m: centre(o),
            half_height_m: o.shape.half_height_m() as f32,
            radius_m: radius(o),
        };
        match out.iter_mut().find(|(r, _)| *r == root) {
            Some((_, g)) if root == i => g.members.insert(0, member),
            Some((_, g)) => g.members.push(member),
            None => out.push((
                root,
                Group {
                    members: vec![member],
                    centre_m: centre(&objects[root]),
                    radius_m: radius(&objects[root]),
                },
            )),
        }
    }
    out.into_iter().map(|(_, g)| g).collect()
}

fn uniform(rng: &mut ChaCha8Rng, lo: f32, hi: f32) -> f32 {
    lo + (hi - lo) * ((rng.next_u32() >> 8) as f32 / (1u32 << 24) as f32)
}

fn sign(rng: &mut ChaCha8Rng) -> f32 {
    if rng.next_u32() & 1 == 0 { 1.0 } else { -1.0 }
}

const JITTER_M: f32 = 0.01;
const JITTER_RAD: f32 = 5.0 * std::f32::consts::PI / 180.0;

/// The stage's scene as `split` changes it (see the module docs), and where the stage's point
/// went.
fn vary(
    stage: &Stage,
    split: Split,
    table: &TableSpec,
    rng: &mut ChaCha8Rng,
) -> (CameraScene, Option<[f32; 3]>) {
    let mut scene = stage.scene.clone();
    let mut point_m = stage.point.as_ref().map(|p| p.point_m);
    let follows = stage.point.as_ref().and_then(|p| p.follows);
    let [x0, y0] = table.min_m.map(|v| v as f32);
    let [x1, y1] = table.max_m.map(|v| v as f32);
    // Each group's new centre and radius, so later groups keep clear of it.
    let mut placed: Vec<([f32; 2], [f32; 2], f32)> = Vec::new();
    for (group_index, group) in stage.groups.iter().enumerate() {
        let [cx, cy, _] = group.centre_m;
        let r = group.radius_m;
        let draw = |rng: &mut ChaCha8Rng| {
            let mut offset = [
                uniform(rng, -JITTER_M, JITTER_M),
                uniform(rng, -JITTER_M, JITTER_M),
            ];
            if split == Split::Position {
                let angle = uniform(rng, 0.0, std::f32::consts::TAU);
                let d = uniform(rng, 0.05, 0.10);
                offset[0] += d * angle.cos();
                offset[1] += d * angle.sin();
            }
            // Keep the group's footprint on the table.
            [
                (cx + offset[0]).clamp(x0 + r, (x1 - r).max(x0 + r)) - cx,
                (cy + offset[1]).clamp(y0 + r, (y1 - r).max(y0 + r)) - cy,
            ]
        };
        // Redraw (a few times) an offset that would put the group onto one already placed,
        // unless they were that close in the stage itself.
        let mut offset = draw(rng);
        for _ in 0..30 {
            let clear = placed.iter().all(|(moved, was, other_r)| {
                let gap = (r + other_r + 0.01).min((cx - was[0]).hypot(cy - was[1]));
                (cx + offset[0] - moved[0]).hypot(cy + offset[1] - moved[1]) >= gap
            });
            if clear {
                break;
            }
            offset = draw(rng);
        }
        placed.push(([cx + offset[0], cy + offset[1]], [cx, cy], r));
        let mut yaw = uniform(rng, -JITTER_RAD, JITTER_RAD);
        if split == Split::Pose {
            yaw += sign(rng) * uniform(rng, 45f32.to_radians(), 135f32.to_radians());
        }
        let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw);
        let pivot = Point3::from(group.centre_m);
        for (member_index, member) in group.members.iter().enumerate() {
            let instance = (split == Split::Instance).then(|| {
                let scale = if rng.next_u32() & 1 == 0 {
                    uniform(rng, 0.7, 0.85)
                } else {
                    uniform(rng, 1.15, 1.3)
                };
                (scale, (rng.next_u32() % 2) as usize + 1)
            });
            if follows == Some((group_index, member_index))
                && let Some(p) = point_m.as_mut()
            {
                // As the member's items move: scaled about its base, turned, shifted.
                let mut q = Point3::from(*p);
                if let Some((scale, _)) = instance {
                    let [mx, my, mz] = member.centre_m;
                    let base = Point3::new(mx, my, mz - member.half_height_m);
                    q = base + (q - base) * scale;
                }
                let q = pivot + turn * (q - pivot);
                *p = [q.x + offset[0], q.y + offset[1], q.z];
            }
            for item in scene
                .items
                .iter_mut()
                .filter(|i| i.mask_id == member.mask_id)
            {
                if let Some((scale, rotate)) = instance {
                    resize(item, member, scale);
                    item.color_rgb.rotate_left(rotate);
                }
                let p = pivot + turn * (Point3::from(item.translation_m) - pivot);
                item.translation_m = [p.x + offset[0], p.y + offset[1], p.z];
                let [qx, qy, qz, qw] = item.rotation_xyzw;
                let q = turn
                    * UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(qw, qx, qy, qz));
                let c = q.as_ref().coords;
                item.rotation_xyzw = [c.x, c.y, c.z, c.w];
            }
        }
    }
    if split == Split::Context {
        add_distractors(&mut scene, stage, table, rng);
    }
    (scene, point_m)
}

/// Scale an item of `member` by `scale` about the member's base (its bottom stays put).
fn resize(item: &mut Item, member: &Member, scale: f32) {
    let [cx, cy, cz] = member.centre_m;
    let base = [cx, cy, cz - member.half_height_m];
    for (t, b) in item.translation_m.iter_mut().zip(base) {
        *t = b + (*t - b) * scale;
    }
    match &mut item.shape {
        Shape::Box { half_extents_m } => half_extents_m.iter_mut().for_each(|h| *h *= scale),
        Shape::Cylinder {
            radius_m,
            half_height_m,
        } => {
            *radius_m *= scale;
            *half_height_m *= scale;
        }
        Shape::Sphere { radius_m } => *radius_m *= scale,
        Shape::Mesh { scale: s, .. } => s.iter_mut().for_each(|v| *v *= scale),
    }
}

/// 2–4 unselectable objects on free spots of the table.
fn add_distractors(
    scene: &mut CameraScene,
    stage: &Stage,
    table: &TableSpec,
    rng: &mut ChaCha8Rng,
) {
    let [x0, y0] = table.min_m.map(|v| v as f32);
    let [x1, y1] = table.max_m.map(|v| v as f32);
    let taken: Vec<[f32; 2]> = scene
        .items
        .iter()
        .filter(|i| i.mask_id != 0)
        .map(|i| [i.translation_m[0], i.translation_m[1]])
        .chain(stage.groups.iter().map(|g| [g.centre_m[0], g.centre_m[1]]))
        .collect();
    let mut placed: Vec<[f32; 2]> = Vec::new();
    let n = 2 + (rng.next_u32() % 3) as usize;
    for _ in 0..n {
        // A few tries for a free spot; a crowded table gets fewer distractors.
        for _ in 0..50 {
            let p = [
                uniform(rng, x0 + 0.05, x1 - 0.05),
                uniform(rng, y0 + 0.05, y1 - 0.05),
            ];
            let free = taken
                .iter()
                .chain(&placed)
                .all(|q| (p[0] - q[0]).hypot(p[1] - q[1]) >= 0.10);
            if !free {
                continue;
            }
            let size = uniform(rng, 0.025, 0.05);
            let (shape, half_height) = match rng.next_u32() % 3 {
                0 => (
                    Shape::Box {
                        half_extents_m: [
                            size / 2.0,
                            uniform(rng, 0.4, 1.0) * size / 2.0,
                            size / 2.0,
                        ],
                    },
                    size / 2.0,
                ),
                1 => (
                    Shape::Cylinder {
                        radius_m: size / 2.0,
                        half_height_m: size,
                    },
                    size,
                ),
                _ => (
                    Shape::Sphere {
                        radius_m: size / 2.0,
                    },
                    size / 2.0,
                ),
            };
            scene.items.push(Item {
                shape,
                translation_m: [p[0], p[1], half_height],
                rotation_xyzw: [0.0, 0.0, 0.0, 1.0],
                color_rgb: [
                    uniform(rng, 0.1, 0.95),
                    uniform(rng, 0.1, 0.95),
                    uniform(rng, 0.1, 0.95),
                ],
                mask_id: 0,
            });
            placed.push(p);
            break;
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)] // test code

    use super::*;

    #[test]
    fn pouring_is_labelled_with_the_container_not_what_is_in_it() {
        let config = DatasetConfig {
            task: "Sukiyaki".into(),
            ..DatasetConfig::default()
        };
        let pours: Vec<String> = stages(&config)
            .unwrap()
            .iter()
            .filter(|s| s.label.skill == "pouring")
            .map(|s| s.label.object.clone())
            .collect();
        assert_eq!(pours, ["pot.n.01_1"]);
    }

    #[test]
    fn cook_pasta_stages_are_labelled_with_what_each_step_acts_on() {
        let stages = stages(&DatasetConfig::default()).unwrap();
        let got: Vec<String> = stages
            .iter()
            .map(|s| format!("{} {}", s.label.object, s.label.skill))
            .collect();
        assert_eq!(
            got,
            [
                "knob.n.01_1 pushing",
                "pitcher.n.02_1 picking",
                "pot.n.01_1 pouring",
                "pitcher.n.02_1 placing",
                "pasta.n.02_1 picking",
                "pasta.n.02_1 placing",
                "knob.n.01_1 pushing",
            ]
        );
        // Six pairs: the knob is pushed at the first and the last stage.
        let labels = labels(&stages);
        assert_eq!(labels.len(), 6);
        assert_eq!(labels[0].1, [0, 6]);
        // The pot rests on the stove and moves with it; the held pitcher is in no group.
        let pour = &stages[2];
        let stove = pour
            .groups
            .iter()
            .find(|g| g.members[0].mask_id == 1)
            .unwrap();
        assert_eq!(
            stove.members.iter().map(|m| m.mask_id).collect::<Vec<_>>(),
            [1, 3]
        );
        assert!(
            pour.groups
                .iter()
                .all(|g| g.members.iter().all(|m| m.mask_id != 4))
        );
        // Every step has a position; each is carried by what the step is about: the knob's
        // push start by the knob (mask 2), the pour by the pot (3), the pasta's placing by the
        // pot under it, the pitcher's putting back by nothing (bare table).
        let carried: Vec<Option<u32>> = stages
            .iter()
            .map(|s| {
                let p = s.point.as_ref().unwrap();
                p.follows.map(|(g, k)| s.groups[g].members[k].mask_id)
            })
            .collect();
        assert_eq!(
            carried,
            [Some(2), Some(4), Some(3), None, Some(5), Some(3), Some(2)]
        );
    }
}
