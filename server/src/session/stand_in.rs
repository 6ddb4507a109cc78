//! A stand-in for a lab's robot: NOIR's reference controller (`noir_ros::controller` on ROS 1,
//! `noir_ros::ros2::controller` serving the Skill action on ROS 2) with the task's simulator
//! behind it, paced to real time, on the master of `[robot.ros]` or on a roscore of its own
//! (ROS 1), or on the DDS domain of `[robot.ros.ros2]` (ROS 2). `noir robot-sim` runs it, so that the
//! ROS path of a session (`[robot] backend = "ros"`) can be tried, and is tested, without a
//! robot. It keeps the deadman of the contract (`[robot.ros] deadman_timeout_s`, 0.3 s): a
//! skill halts when the server's heartbeat stops (a `kill -9` of the server mid-skill), and a
//! goal is refused while none arrives.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use noir_robot::backend::{RobotBackend, RobotState, SkillStatus};
use noir_robot::skills::{RobotKind, SkillCommand, SkillSchema};
use noir_robot::{FrankaSim, Pose, SkillError};
use noir_ros::controller::{ControllerHandle, Pacing, spawn_controller};
use noir_ros::ros2::camera::{CameraPublisher, RgbdFrame};
use noir_ros::ros2::controller::{Ros2Controller, spawn_ros2_controller};
use noir_ros::roscore::Roscore;
use noir_ros::{RosConfig, RosError};

use crate::camera::robot_view::{HullMeshes, franka_scene, franka_view, tiago_scene, tiago_view};
use crate::camera::{Camera, CameraError, CameraScene, View};
use crate::tasks::tasks_check::{Task, TaskError, TaskRobot};

/// The controller node's name.
pub const NODE_NAME: &str = "/noir_robot_sim";

/// Which ROS the stand-in speaks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Middleware {
    /// ROS 1: the topic contract on a master.
    Ros1,
    /// ROS 2: the `noir_msgs/action/Skill` action over DDS.
    Ros2,
}

/// A running stand-in; dropping it stops the node (and its roscore, if it started one).
#[derive(Debug)]
pub struct StandIn {
    /// ROS 1: the master the node is registered with (empty on ROS 2).
    pub master_uri: String,
    /// ROS 2: the DDS domain it joined.
    pub domain_id: Option<u16>,
    /// The robot it plays.
    pub robot: RobotKind,
    _controller: Controller,
    /// ROS 2: the camera publishing the simulator's view (stopped first on drop).
    _camera: Option<CameraThread>,
    // Dropped after the node.
    _roscore: Option<Roscore>,
}

#[derive(Debug)]
enum Controller {
    Ros1(#[allow(dead_code)] ControllerHandle),
    Ros2(#[allow(dead_code)] Ros2Controller),
}

/// Why the stand-in did not start.
#[derive(Debug, thiserror::Error)]
pub enum StandInError {
    #[error(transparent)]
    Task(#[from] TaskError),
    #[error(transparent)]
    Ros(#[from] RosError),
    #[error("the stand-in's camera: {0}")]
    Camera(#[from] CameraError),
    #[error("the stand-in's camera: {0}")]
    CameraThread(String),
}

/// Starts the controller node for the robot `make` builds (`tasks_check::simulator`) with `ros`'s
/// topics, on `ros`'s master or, with `own_roscore`, on a roscore started here. The master may
/// still be coming up: the node is retried (with a fresh robot) for up to 20 s.
pub async fn start(
    mut make: impl FnMut() -> Result<Box<dyn RobotBackend + Send>, StandInError>,
    ros: &RosConfig,
    own_roscore: bool,
) -> Result<StandIn, StandInError> {
    let pacing = real_time();
    let roscore = if own_roscore {
        Some(Roscore::start(Duration::from_secs(20))?)
    } else {
        None
    };
    let mut ros = ros.clone();
    if let Some(core) = &roscore {
        core.master_uri().clone_into(&mut ros.master_uri);
    }
    // The first robot built serves the first attempt too: a simulator is not cheap to build.
    let first = make()?;
    let kind = first.robot();
    let mut robot = Some(first);
    ros.robot = kind;
    let t0 = Instant::now();
    let controller = loop {
        let r = match robot.take() {
            Some(r) => r,
            None => make()?,
        };
        match spawn_controller(r, &ros, NODE_NAME, pacing).await {
            Ok(c) => break c,
            Err(e) => {
                if t0.elapsed() > Duration::from_secs(20) {
                    return Err(e.into());
                }
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        }
    };
    Ok(StandIn {
        master_uri: ros.master_uri,
        domain_id: None,
        robot: kind,
        _controller: Controller::Ros1(controller),
        _camera: None,
        _roscore: roscore,
    })
}

/// 50 ms of robot time, then 50 ms of sleep: about real time, as a robot moves.
fn real_time() -> Pacing {
    Pacing {
        step_s: 0.05,
        sleep: Duration::from_millis(50),
    }
}

/// Starts the ROS 2 controller for the robot `make` builds, serving `ros`'s action on its
/// domain (`ros.ros2.domain_id`, else `ROS_DOMAIN_ID`). No master: DDS discovers peers itself.
pub fn start_ros2(
    make: impl FnOnce() -> Result<Box<dyn RobotBackend + Send>, StandInError>,
    ros: &RosConfig,
) -> Result<StandIn, StandInError> {
    let robot = make()?;
    let kind = robot.robot();
    let mut ros = ros.clone();
    ros.robot = kind;
    let controller = spawn_ros2_controller(robot, &ros, NODE_NAME, real_time())?;
    Ok(StandIn {
        master_uri: String::new(),
        domain_id: Some(controller.domain_id),
        robot: kind,
        _controller: Controller::Ros2(controller),
        _camera: None,
        _roscore: None,
    })
}

/// How often the stand-in's camera publishes a frame (a real driver: 15-30 Hz; rendering on a
/// software GPU costs tens of ms, and the session needs a frame per scene refresh).
pub const CAMERA_PERIOD: Duration = Duration::from_millis(200);

/// The optical frame the stand-in's camera names.
pub const CAMERA_FRAME: &str = "camera_color_optical_frame";

/// The ROS 2 stand-in for `task` with a camera: the controller serves the Skill action as in
/// [`start_ros2`], and the simulator's camera view (colour, depth, CameraInfo and its pose on
/// /tf_static, `ros.camera`'s topics; the simulator's world frame named `ros.camera.base_frame`)
/// goes out every [`CAMERA_PERIOD`], rendered from the same simulator the skills move: the
/// Franka's view over its table, the Tiago's fixed camera over the floor plan.
pub fn start_ros2_with_camera(task: &Task, ros: &RosConfig) -> Result<StandIn, StandInError> {
    let scene_error = |e: noir_robot::LoadError| TaskError::Scene {
        file: task.name.clone(),
        message: e.to_string(),
    };
    let camera = Camera::new(640, 480)?;
    match task.robot {
        TaskRobot::Franka => {
            let sim = Arc::new(Mutex::new(
                FrankaSim::new(&task.scene).map_err(scene_error)?,
            ));
            let mut stand_in = start_ros2(|| Ok(Box::new(SharedSim(Arc::clone(&sim)))), ros)?;
            let table = task.scene.table;
            let mut hulls = HullMeshes::default();
            let render = move || {
                let sim = sim.lock().unwrap_or_else(PoisonError::into_inner);
                franka_scene(&sim, &table, &mut hulls).0
            };
            stand_in._camera = Some(CameraThread::start(camera, &franka_view(), render, ros)?);
            Ok(stand_in)
        }
        TaskRobot::Tiago => {
            let cfg = noir_robot::tiago::TiagoConfig {
                poses: task.poses.clone(),
                start: task.start,
                ..noir_robot::tiago::TiagoConfig::default()
            };
            let tiago = noir_robot::TiagoSim::new(&task.scene, cfg).map_err(scene_error)?;
            let view = tiago_view(&tiago.objects(), &task.poses);
            let sim = Arc::new(Mutex::new(tiago));
            let mut stand_in = start_ros2(|| Ok(Box::new(SharedSim(Arc::clone(&sim)))), ros)?;
            let v = view.clone();
            let render = move || {
                let state = sim.lock().unwrap_or_else(PoisonError::into_inner).state();
                tiago_scene(&state, v.clone()).0
            };
            stand_in._camera = Some(CameraThread::start(camera, &view, render, ros)?);
            Ok(stand_in)
        }
    }
}

/// A simulator shared by the controller's robot thread and whoever else reads it (the camera
/// thread; a test checking the robot's own goal).
#[derive(Debug)]
pub struct SharedSim<R>(pub Arc<Mutex<R>>);

impl<R> SharedSim<R> {
    fn lock(&self) -> std::sync::MutexGuard<'_, R> {
        self.0.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

impl<R: RobotBackend> RobotBackend for SharedSim<R> {
    fn robot(&self) -> RobotKind {
        self.lock().robot()
    }
    fn skill_schemas(&self) -> Vec<SkillSchema> {
        self.lock().skill_schemas()
    }
    fn start_skill(&mut self, command: &SkillCommand) -> Result<(), SkillError> {
        self.lock().start_skill(command)
    }
    fn advance(&mut self, duration_s: f64) -> SkillStatus {
        self.lock().advance(duration_s)
    }
    fn interrupt(&mut self) {
        self.lock().interrupt();
    }
    fn state(&self) -> RobotState {
        self.lock().state()
    }
}

/// The camera's thread: renders and publishes until dropped.
#[derive(Debug)]
struct CameraThread {
    quit: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Drop for CameraThread {
    fn drop(&mut self) {
        self.quit.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl CameraThread {
    /// Publishes what `scene` (the simulator's scene as it is now) renders to, seen from
    /// `view`, every [`CAMERA_PERIOD`].
    fn start(
        mut camera: Camera,
        view: &View,
        mut scene: impl FnMut() -> CameraScene + Send + 'static,
        ros: &RosConfig,
    ) -> Result<CameraThread, StandInError> {
        let mut own = ros.clone();
        "/noir_robot_sim_camera".clone_into(&mut own.node_name);
        let (context, mut node, _) = noir_ros::ros2::open_node(&own)?;
        let publisher = CameraPublisher::new(&mut node, &ros.camera)?;
        let (w, h) = (640, 480);
        let k = view.intrinsics(w, h).k();
        // The simulator's world frame is the base frame (the Franka's base; Tiago's map).
        let camera_to_base = view.camera_to_world().map(|iso| {
            let q = iso.rotation.quaternion();
            Pose {
                position_m: [iso.translation.x, iso.translation.y, iso.translation.z],
                orientation_xyzw: [q.i, q.j, q.k, q.w],
            }
        });
        let quit = Arc::new(AtomicBool::new(false));
        let q = Arc::clone(&quit);
        let thread = std::thread::Builder::new()
            .name("noir-sim-camera".into())
            .spawn(move || {
                let _keep = (context, node);
                let mut failing = false;
                while !q.load(Ordering::Relaxed) {
                    let t0 = Instant::now();
                    let scene = scene();
                    let sent = camera
                        .render(&scene)
                        .map_err(|e| e.to_string())
                        .and_then(|f| {
                            publisher
                                .publish(&RgbdFrame {
                                    width_px: f.width_px,
                                    height_px: f.height_px,
                                    rgb: f.rgb,
                                    depth_m: f.depth_m,
                                    k,
                                    frame_id: CAMERA_FRAME.into(),
                                    stamp: noir_ros::ros2::msgs::Time::now(),
                                    camera_to_base,
                                })
                                .map_err(|e| e.to_string())
                        });
                    match sent {
                        Ok(()) => failing = false,
                        Err(e) if !failing => {
                            tracing::warn!(error = e, "the stand-in's camera frame was not sent");
                            failing = true;
                        }
                        Err(_) => {}
                    }
                    std::thread::sleep(CAMERA_PERIOD.saturating_sub(t0.elapsed()));
                }
            })
            .map_err(|e| StandInError::CameraThread(e.to_string()))?;
        Ok(CameraThread {
            quit,
            thread: Some(thread),
        })
    }
}
