//! The robot's camera over ROS 2: colour, depth, intrinsics and where the camera is, as a lab's
//! RGB-D driver publishes them (RealSense, Orbbec, Tiago's Xtion: `sensor_msgs/Image` colour in
//! `rgb8` / `bgr8`, depth in `16UC1` millimetres or `32FC1` metres, `sensor_msgs/CameraInfo`, and
//! the camera's optical frame in the base frame on `/tf_static` or `/tf`).
//!
//! [`decode_rgb`] and [`decode_depth_m`] turn images into NOIR's layout (row-major RGB bytes,
//! depth in metres with NaN where there is none), naming the topic and field of anything they
//! cannot read; [`CameraPublisher`] is the stand-in robot's side and [`CameraSubscriber`] the
//! server's. Compressed images are not read yet (a JPEG decoder is a dependency to weigh).

use std::sync::{Arc, Mutex, PoisonError};

use futures_util::StreamExt;
use noir_robot::Pose;
use ros2_client::qos::{Durability, History};
use ros2_client::{Node, Publisher, QosProfile};
use serde::{Deserialize, Serialize};
use tokio::task::JoinHandle;

use crate::error::RosError;
use crate::ros2::link::ros2_name;
use crate::ros2::msgs::{
    CameraInfo, Header, Image, Quaternion, RegionOfInterest, TfMessage, Time, Transform,
    TransformStamped, Vector3, type_name,
};

/// Where the camera's messages are (`[robot.ros.camera]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraTopics {
    /// Colour image (`sensor_msgs/Image`, rgb8 or bgr8).
    pub image: String,
    /// Depth image registered to the colour image (same size and intrinsics), 16UC1 mm or
    /// 32FC1 m.
    pub depth: String,
    /// The colour camera's `sensor_msgs/CameraInfo`.
    pub camera_info: String,
    /// Transforms (`tf2_msgs/TFMessage`): the camera's optical frame in `base_frame` is read
    /// from here, from one transform whose parent is `base_frame` and child is the image's
    /// `header.frame_id`.
    pub tf_static: String,
    /// The robot's base frame, the frame skill positions are in.
    pub base_frame: String,
}

impl Default for CameraTopics {
    fn default() -> Self {
        CameraTopics {
            image: "/camera/color/image_raw".into(),
            depth: "/camera/aligned_depth_to_color/image_raw".into(),
            camera_info: "/camera/color/camera_info".into(),
            tf_static: "/tf_static".into(),
            base_frame: "panda_link0".into(),
        }
    }
}

/// One RGB-D frame in NOIR's layout.
#[derive(Debug, Clone, PartialEq)]
pub struct RgbdFrame {
    pub width_px: u32,
    pub height_px: u32,
    /// `width_px * height_px * 3`, row-major RGB.
    pub rgb: Vec<u8>,
    /// `width_px * height_px` depths along the optical axis, m; NaN where none was measured.
    pub depth_m: Vec<f32>,
    /// Row-major intrinsic matrix K, px.
    pub k: [f64; 9],
    /// The camera's optical frame (x right, y down, z forward) name.
    pub frame_id: String,
    /// The colour image's stamp.
    pub stamp: Time,
    /// The optical frame in the base frame (None until a transform for it arrived).
    pub camera_to_base: Option<Pose>,
}

/// Why an image could not be read.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{topic}: {field}: {reason}")]
pub struct ImageError {
    pub topic: String,
    pub field: &'static str,
    pub reason: String,
}

fn bad(topic: &str, field: &'static str, reason: impl Into<String>) -> ImageError {
    ImageError {
        topic: topic.into(),
        field,
        reason: reason.into(),
    }
}

/// Checks size, step and data length for `bytes_per_px`; returns the row stride.
fn layout(topic: &str, img: &Image, bytes_per_px: usize) -> Result<usize, ImageError> {
    let (w, h) = (img.width as usize, img.height as usize);
    if w == 0 || h == 0 || w > 8192 || h > 8192 {
        return Err(bad(
            topic,
            "width/height",
            format!("{w}×{h} (1..=8192 per side)"),
        ));
    }
    let row = w * bytes_per_px;
    let step = img.step as usize;
    if step < row {
        return Err(bad(
            topic,
            "step",
            format!("{step} bytes is under a row of {row}"),
        ));
    }
    let need = step * (h - 1) + row;
    if img.data.len() < need {
        return Err(bad(
            topic,
            "data",
            format!(
                "{} bytes, {need} needed for {w}×{h} at step {step}",
                img.data.len()
            ),
        ));
    }
    Ok(step)
}

/// A colour image as row-major RGB (rgb8, bgr8, rgba8, bgra8, mono8).
pub fn decode_rgb(topic: &str, img: &Image) -> Result<Vec<u8>, ImageError> {
    let (bpp, order): (usize, [usize; 3]) = match img.encoding.as_str() {
        "rgb8" => (3, [0, 1, 2]),
        "bgr8" => (3, [2, 1, 0]),
        "rgba8" => (4, [0, 1, 2]),
        "bgra8" => (4, [2, 1, 0]),
        "mono8" => (1, [0, 0, 0]),
        other => {
            return Err(bad(
                topic,
                "encoding",
                format!("{other:?} (rgb8, bgr8, rgba8, bgra8 or mono8)"),
            ));
        }
    };
    let step = layout(topic, img, bpp)?;
    let (w, h) = (img.width as usize, img.height as usize);
    let mut out = Vec::with_capacity(w * h * 3);
    for y in 0..h {
        let row = &img.data[y * step..y * step + w * bpp];
        for px in row.chunks_exact(bpp) {
            out.extend(order.iter().map(|&i| px[i]));
        }
    }
    Ok(out)
}

/// A depth image in metres (16UC1: millimetres, 0 = none; 32FC1: metres, NaN, 0 or ±inf =
/// none), NaN where there is none.
pub fn decode_depth_m(topic: &str, img: &Image) -> Result<Vec<f32>, ImageError> {
    let (w, h) = (img.width as usize, img.height as usize);
    let big = img.is_bigendian != 0;
    match img.encoding.as_str() {
        "16UC1" | "mono16" => {
            let step = layout(topic, img, 2)?;
            let mut out = Vec::with_capacity(w * h);
            for y in 0..h {
                for b in img.data[y * step..y * step + w * 2].chunks_exact(2) {
                    let mm = if big {
                        u16::from_be_bytes([b[0], b[1]])
                    } else {
                        u16::from_le_bytes([b[0], b[1]])
                    };
                    out.push(if mm == 0 {
                        f32::NAN
                    } else {
                        f32::from(mm) * 1e-3
                    });
                }
            }
            Ok(out)
        }
        "32FC1" => {
            let step = layout(topic, img, 4)?;
            let mut out = Vec::with_capacity(w * h);
            for y in 0..h {
                for b in img.data[y * step..y * step + w * 4].chunks_exact(4) {
                    let a = [b[0], b[1], b[2], b[3]];
                    let m = if big {
                        f32::from_be_bytes(a)
                    } else {
                        f32::from_le_bytes(a)
                    };
                    out.push(if m.is_finite() && m > 0.0 {
                        m
                    } else {
                        f32::NAN
                    });
                }
            }
            Ok(out)
        }
        other => Err(bad(
            topic,
            "encoding",
            format!("{other:?} (16UC1 or 32FC1)"),
        )),
    }
}

/// `rgb8` image of row-major RGB.
pub fn rgb8_image(header: Header, width_px: u32, height_px: u32, rgb: Vec<u8>) -> Image {
    Image {
        header,
        height: height_px,
        width: width_px,
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: width_px * 3,
        data: rgb,
    }
}

/// `16UC1` image (millimetres, 0 where NaN or out of range) of depths in metres: what most
/// RGB-D drivers publish.
pub fn depth_16uc1_image(header: Header, width_px: u32, height_px: u32, depth_m: &[f32]) -> Image {
    let mut data = Vec::with_capacity(depth_m.len() * 2);
    for &m in depth_m {
        let mm = if m.is_finite() && m > 0.0 {
            (f64::from(m) * 1e3).round().min(f64::from(u16::MAX)) as u16
        } else {
            0
        };
        data.extend_from_slice(&mm.to_le_bytes());
    }
    Image {
        header,
        height: height_px,
        width: width_px,
        encoding: "16UC1".into(),
        is_bigendian: 0,
        step: width_px * 2,
        data,
    }
}

/// A pinhole, undistorted CameraInfo for intrinsics `k`.
pub fn pinhole_info(header: Header, width_px: u32, height_px: u32, k: [f64; 9]) -> CameraInfo {
    CameraInfo {
        header,
        height: height_px,
        width: width_px,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k,
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [
            k[0], k[1], k[2], 0.0, k[3], k[4], k[5], 0.0, k[6], k[7], k[8], 0.0,
        ],
        binning_x: 0,
        binning_y: 0,
        roi: RegionOfInterest::default(),
    }
}

fn transform_of(pose: &Pose) -> Transform {
    let [x, y, z] = pose.position_m;
    let [qx, qy, qz, qw] = pose.orientation_xyzw;
    Transform {
        translation: Vector3 { x, y, z },
        rotation: Quaternion {
            x: qx,
            y: qy,
            z: qz,
            w: qw,
        },
    }
}

fn pose_of(t: &Transform) -> Pose {
    Pose {
        position_m: [t.translation.x, t.translation.y, t.translation.z],
        orientation_xyzw: [t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w],
    }
}

/// Reliable, last 1: what image_transport's raw publishers offer; a best-effort reader reads
/// it too.
fn image_qos() -> QosProfile {
    QosProfile::publisher_default().history(History::KeepLast { depth: 1 })
}

/// tf_static is latched (transient local), as tf2's static broadcaster publishes it.
fn tf_static_qos() -> QosProfile {
    QosProfile::publisher_default()
        .durability(Durability::TransientLocal)
        .history(History::KeepLast { depth: 1 })
}

fn topic_err(topic: &str, e: impl std::fmt::Display) -> RosError {
    RosError::Topic {
        topic: topic.to_owned(),
        message: e.to_string(),
    }
}

/// The stand-in robot's camera driver: publishes frames as a ROS 2 RGB-D camera does.
pub struct CameraPublisher {
    topics: CameraTopics,
    image: Publisher<Image>,
    depth: Publisher<Image>,
    info: Publisher<CameraInfo>,
    tf_static: Publisher<TfMessage>,
    /// The transform last latched on tf_static.
    latched: Mutex<Option<(String, Pose)>>,
}

impl std::fmt::Debug for CameraPublisher {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "CameraPublisher({:?})", self.topics)
    }
}

impl CameraPublisher {
    /// Advertises the camera's four topics on `node`.
    pub fn new(node: &mut Node, topics: &CameraTopics) -> Result<CameraPublisher, RosError> {
        let make = |field: &str, name: &str, ty, qos: QosProfile| {
            let topic = node
                .create_topic(&ros2_name(field, name)?, ty, &qos)
                .map_err(|e| topic_err(name, e))?;
            Ok::<_, RosError>((topic, qos))
        };
        let (t_image, q_image) = make(
            "camera.image",
            &topics.image,
            type_name::image(),
            image_qos(),
        )?;
        let (t_depth, q_depth) = make(
            "camera.depth",
            &topics.depth,
            type_name::image(),
            image_qos(),
        )?;
        let (t_info, q_info) = make(
            "camera.camera_info",
            &topics.camera_info,
            type_name::camera_info(),
            image_qos(),
        )?;
        let (t_tf, q_tf) = make(
            "camera.tf_static",
            &topics.tf_static,
            type_name::tf(),
            tf_static_qos(),
        )?;
        Ok(CameraPublisher {
            topics: topics.clone(),
            image: node
                .create_publisher(&t_image, Some(q_image))
                .map_err(|e| topic_err(&topics.image, e))?,
            depth: node
                .create_publisher(&t_depth, Some(q_depth))
                .map_err(|e| topic_err(&topics.depth, e))?,
            info: node
                .create_publisher(&t_info, Some(q_info))
                .map_err(|e| topic_err(&topics.camera_info, e))?,
            tf_static: node
                .create_publisher(&t_tf, Some(q_tf))
                .map_err(|e| topic_err(&topics.tf_static, e))?,
            latched: Mutex::new(None),
        })
    }

    /// Publishes one frame: colour (rgb8), depth (16UC1, as most drivers), CameraInfo, and the
    /// camera's pose on tf_static when it is new or moved.
    pub fn publish(&self, frame: &RgbdFrame) -> Result<(), RosError> {
        let header = Header {
            stamp: frame.stamp,
            frame_id: frame.frame_id.clone(),
        };
        if let Some(pose) = frame.camera_to_base {
            let mut latched = self.latched.lock().unwrap_or_else(PoisonError::into_inner);
            let same = latched
                .as_ref()
                .is_some_and(|(id, p)| *id == frame.frame_id && *p == pose);
            if !same {
                let tf = TfMessage {
                    transforms: vec![TransformStamped {
                        header: Header {
                            stamp: frame.stamp,
                            frame_id: self.topics.base_frame.clone(),
                        },
                        child_frame_id: frame.frame_id.clone(),
                        transform: transform_of(&pose),
                    }],
                };
                self.tf_static
                    .publish(tf)
                    .map_err(|e| topic_err(&self.topics.tf_static, e))?;
                *latched = Some((frame.frame_id.clone(), pose));
            }
        }
        self.info
            .publish(pinhole_info(
                header.clone(),
                frame.width_px,
                frame.height_px,
                frame.k,
            ))
            .map_err(|e| topic_err(&self.topics.camera_info, e))?;
        self.depth
            .publish(depth_16uc1_image(
                header.clone(),
                frame.width_px,
                frame.height_px,
                &frame.depth_m,
            ))
            .map_err(|e| topic_err(&self.topics.depth, e))?;
        self.image
            .publish(rgb8_image(
                header,
                frame.width_px,
                frame.height_px,
                frame.rgb.clone(),
            ))
            .map_err(|e| topic_err(&self.topics.image, e))
    }
}

/// What the subscriber has seen last.
#[derive(Debug, Default)]
struct Latest {
    rgb: Option<(Image, Vec<u8>)>,
    depth: Option<(Time, Vec<f32>)>,
    info: Option<CameraInfo>,
    transforms: Vec<TransformStamped>,
    frames: u64,
    last_error: Option<ImageError>,
}

/// The server's side: the newest colour frame with the depth and intrinsics that go with it.
#[derive(Debug)]
pub struct CameraSubscriber {
    topics: CameraTopics,
    latest: Arc<Mutex<Latest>>,
    tasks: Vec<JoinHandle<()>>,
}

impl Drop for CameraSubscriber {
    fn drop(&mut self) {
        for t in &self.tasks {
            t.abort();
        }
    }
}

impl CameraSubscriber {
    /// Subscribes on `node` (whose spinner runs) to the four topics; readers run on the
    /// current tokio runtime. Best effort with depth 1: the newest frame is all that matters,
    /// and a best-effort reader matches reliable and best-effort drivers alike.
    pub fn new(node: &mut Node, topics: &CameraTopics) -> Result<CameraSubscriber, RosError> {
        let latest = Arc::new(Mutex::new(Latest::default()));
        let sensor = QosProfile::subscription_default();
        let mut tasks = Vec::new();
        macro_rules! reader {
            ($field:expr, $name:expr, $ty:ty, $type_name:expr, $qos:expr, $on:expr) => {{
                let name: &str = $name;
                let topic = node
                    .create_topic(&ros2_name($field, name)?, $type_name, &$qos)
                    .map_err(|e| topic_err(name, e))?;
                let sub = node
                    .create_subscription::<$ty>(&topic, Some($qos))
                    .map_err(|e| topic_err(name, e))?;
                let latest = latest.clone();
                let name = name.to_owned();
                let on = $on;
                tasks.push(tokio::spawn(async move {
                    let mut stream = std::pin::pin!(sub.async_stream());
                    while let Some(m) = stream.next().await {
                        let mut l = latest.lock().unwrap_or_else(PoisonError::into_inner);
                        match m {
                            Ok((m, _)) => {
                                if let Err(e) = on(&name, m, &mut l) {
                                    l.last_error = Some(e);
                                }
                            }
                            Err(e) => l.last_error = Some(bad(&name, "message", e.to_string())),
                        }
                    }
                }));
            }};
        }
        reader!(
            "camera.image",
            &topics.image,
            Image,
            type_name::image(),
            sensor.clone(),
            |name: &str, m: Image, l: &mut Latest| {
                let rgb = decode_rgb(name, &m)?;
                l.rgb = Some((m, rgb));
                l.frames += 1;
                Ok(())
            }
        );
        reader!(
            "camera.depth",
            &topics.depth,
            Image,
            type_name::image(),
            sensor.clone(),
            |name: &str, m: Image, l: &mut Latest| {
                let d = decode_depth_m(name, &m)?;
                l.depth = Some((m.header.stamp, d));
                Ok(())
            }
        );
        reader!(
            "camera.camera_info",
            &topics.camera_info,
            CameraInfo,
            type_name::camera_info(),
            sensor.clone(),
            |_name: &str, m: CameraInfo, l: &mut Latest| {
                l.info = Some(m);
                Ok::<(), ImageError>(())
            }
        );
        let tf_qos = QosProfile::subscription_default()
            .reliability(ros2_client::qos::Reliability::Reliable {
                when_full: ros2_client::qos::WhenFull::DEFAULT,
            })
            .durability(Durability::TransientLocal)
            .history(History::KeepLast { depth: 16 });
        reader!(
            "camera.tf_static",
            &topics.tf_static,
            TfMessage,
            type_name::tf(),
            tf_qos,
            |_name: &str, m: TfMessage, l: &mut Latest| {
                for t in m.transforms {
                    l.transforms.retain(|o| {
                        o.child_frame_id != t.child_frame_id
                            || o.header.frame_id != t.header.frame_id
                    });
                    l.transforms.push(t);
                }
                Ok::<(), ImageError>(())
            }
        );
        Ok(CameraSubscriber {
            topics: topics.clone(),
            latest,
            tasks,
        })
    }

    /// Colour frames received so far.
    pub fn frames_received(&self) -> u64 {
        self.latest
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .frames
    }

    /// The last image that could not be read, if any.
    pub fn last_error(&self) -> Option<ImageError> {
        self.latest
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .last_error
            .clone()
    }

    /// The newest colour frame with its depth and intrinsics, once all three have arrived at
    /// the same size. The depth is the newest one (drivers publish both from one capture; the
    /// stamps are not matched exactly: `depth_stamp` says how far apart they are).
    pub fn latest(&self) -> Option<RgbdFrame> {
        let l = self.latest.lock().unwrap_or_else(PoisonError::into_inner);
        let (img, rgb) = l.rgb.as_ref()?;
        let (_, depth_m) = l.depth.as_ref()?;
        let info = l.info.as_ref()?;
        let n = img.width as usize * img.height as usize;
        if depth_m.len() != n || info.width != img.width || info.height != img.height {
            return None;
        }
        let camera_to_base = l
            .transforms
            .iter()
            .find(|t| {
                t.header.frame_id.trim_start_matches('/')
                    == self.topics.base_frame.trim_start_matches('/')
                    && t.child_frame_id.trim_start_matches('/')
                        == img.header.frame_id.trim_start_matches('/')
            })
            .map(|t| pose_of(&t.transform));
        Some(RgbdFrame {
            width_px: img.width,
            height_px: img.height,
            rgb: rgb.clone(),
            depth_m: depth_m.clone(),
            k: info.k,
            frame_id: img.header.frame_id.clone(),
            stamp: img.header.stamp,
            camera_to_base,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn img(encoding: &str, w: u32, h: u32, step: u32, data: Vec<u8>) -> Image {
        Image {
            header: Header::default(),
            height: h,
            width: w,
            encoding: encoding.into(),
            is_bigendian: 0,
            step,
            data,
        }
    }

    #[test]
    fn colour_encodings_become_rgb_and_padding_is_skipped() {
        // 2×2 bgr8 with a 2-byte pad per row.
        let data = vec![3, 2, 1, 6, 5, 4, 0, 0, 9, 8, 7, 12, 11, 10, 0, 0];
        let rgb = decode_rgb("/c", &img("bgr8", 2, 2, 8, data)).unwrap();
        assert_eq!(rgb, vec![1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12]);
        let rgb = decode_rgb("/c", &img("mono8", 2, 1, 2, vec![7, 9])).unwrap();
        assert_eq!(rgb, vec![7, 7, 7, 9, 9, 9]);
        let e = decode_rgb("/c", &img("yuv422", 2, 1, 4, vec![0; 4])).unwrap_err();
        assert_eq!((e.topic.as_str(), e.field), ("/c", "encoding"));
        let e = decode_rgb("/c", &img("rgb8", 2, 2, 6, vec![0; 11])).unwrap_err();
        assert_eq!(e.field, "data");
        let e = decode_rgb("/c", &img("rgb8", 2, 2, 5, vec![0; 12])).unwrap_err();
        assert_eq!(e.field, "step");
    }

    #[test]
    fn depth_is_metres_with_nan_for_none() {
        let mut data = Vec::new();
        for mm in [0u16, 1000, 1234, u16::MAX] {
            data.extend_from_slice(&mm.to_le_bytes());
        }
        let d = decode_depth_m("/d", &img("16UC1", 4, 1, 8, data)).unwrap();
        assert!(d[0].is_nan());
        assert!((d[1] - 1.0).abs() < 1e-6 && (d[2] - 1.234).abs() < 1e-6);
        assert!((d[3] - 65.535).abs() < 1e-3);
        let mut data = Vec::new();
        for m in [0.5f32, f32::NAN, 0.0, f32::INFINITY] {
            data.extend_from_slice(&m.to_le_bytes());
        }
        let d = decode_depth_m("/d", &img("32FC1", 4, 1, 16, data)).unwrap();
        assert_eq!(d[0], 0.5);
        assert!(d[1..].iter().all(|v| v.is_nan()));
        // Round trip through what the stand-in publishes: millimetres.
        let back = depth_16uc1_image(Header::default(), 2, 1, &[0.7514, f32::NAN]);
        let d = decode_depth_m("/d", &back).unwrap();
        assert!((d[0] - 0.751).abs() < 1e-6 && d[1].is_nan());
    }
}
