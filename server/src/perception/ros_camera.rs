//! A real robot's camera as the participant's scene: the newest RGB-D frame from ROS 2
//! ([`noir_ros::ros2::camera::CameraSubscriber`]), its masks from the class-agnostic tabletop
//! segmentation ([`super::tabletop`]), never from a simulator. Each capture is one frozen frame:
//! the page shows that image while the objects flicker on its masks, so they stay on their
//! objects while the robot or a person moves.

use std::sync::{Mutex, PoisonError};

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use noir_ros::ros2::camera::{CameraSubscriber, RgbdFrame};

use super::geometry::Intrinsics;
use super::tabletop::{Segment, TabletopParams, segment_tabletop, to_raw_scene};
use crate::stimulus::scene::{RawScene, SceneError, SceneSource};

/// The camera's pose as an isometry (the quaternion normalised; a zero one is refused).
pub fn isometry_of(pose: &noir_robot::Pose) -> Option<Isometry3<f64>> {
    let [x, y, z, w] = pose.orientation_xyzw;
    let q = Quaternion::new(w, x, y, z);
    let finite = pose.position_m.iter().all(|v| v.is_finite());
    if !(q.norm().is_finite() && q.norm() > 1e-9 && finite) {
        return None;
    }
    let [px, py, pz] = pose.position_m;
    Some(Isometry3::from_parts(
        Translation3::new(px, py, pz),
        UnitQuaternion::from_quaternion(q),
    ))
}

/// The frame a capture was made from, and what was found in it (for the where stage: a
/// cursor's pixel through this frame's depth to the base frame).
#[derive(Debug, Clone)]
pub struct Captured {
    pub frame: RgbdFrame,
    pub intrinsics: Intrinsics,
    pub camera_to_base: Isometry3<f64>,
    pub segments: Vec<Segment>,
}

/// The ROS 2 camera as a [`SceneSource`].
#[derive(Debug)]
pub struct RosCameraScene {
    camera: CameraSubscriber,
    params: TabletopParams,
    last: Mutex<Option<Captured>>,
}

impl RosCameraScene {
    pub fn new(camera: CameraSubscriber, params: TabletopParams) -> Self {
        RosCameraScene {
            camera,
            params,
            last: Mutex::new(None),
        }
    }

    /// The last capture, if any.
    pub fn last_capture(&self) -> Option<Captured> {
        self.last
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone()
    }

    /// The newest frame as it came (not segmented).
    pub fn latest_frame(&self) -> Option<RgbdFrame> {
        self.camera.latest()
    }

    /// Colour frames received from the camera so far.
    pub fn frames_received(&self) -> u64 {
        self.camera.frames_received()
    }

    /// Segments the newest frame.
    pub fn capture_frame(&self) -> Result<Captured, SceneError> {
        let err = |reason: String| SceneError::Capture {
            source_name: "ROS 2 camera".into(),
            reason,
        };
        let frame = self.camera.latest().ok_or_else(|| {
            err(match self.camera.last_error() {
                Some(e) => format!("no usable frame yet (last: {e})"),
                None => "no colour, depth and CameraInfo of one size received yet".into(),
            })
        })?;
        let intrinsics = Intrinsics::from_k(&frame.k).map_err(|e| err(e.to_string()))?;
        let pose = frame.camera_to_base.ok_or_else(|| {
            err(format!(
                "no transform from the base frame to {:?} on tf_static yet",
                frame.frame_id
            ))
        })?;
        let camera_to_base = isometry_of(&pose).ok_or_else(|| {
            err(format!(
                "the transform to {:?} is not a pose",
                frame.frame_id
            ))
        })?;
        let segments = segment_tabletop(
            &frame.rgb,
            &frame.depth_m,
            frame.width_px as usize,
            frame.height_px as usize,
            &intrinsics,
            &camera_to_base,
            &self.params,
        )
        .map_err(|e| err(e.to_string()))?;
        let captured = Captured {
            frame,
            intrinsics,
            camera_to_base,
            segments,
        };
        *self.last.lock().unwrap_or_else(PoisonError::into_inner) = Some(captured.clone());
        Ok(captured)
    }
}

impl SceneSource for RosCameraScene {
    fn name(&self) -> &str {
        "ROS 2 camera"
    }

    fn capture(&self) -> Result<RawScene, SceneError> {
        let c = self.capture_frame()?;
        Ok(to_raw_scene(
            &c.frame.rgb,
            c.frame.width_px,
            c.frame.height_px,
            &c.segments,
        ))
    }
}
