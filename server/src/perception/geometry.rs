//! A camera as ROS knows it: pinhole intrinsics (`sensor_msgs/CameraInfo`'s K), a depth image in
//! metres, and the camera's optical frame in the robot's base frame. Back-projection of pixels to
//! points, and [`pixel_to_base`], the "where" stage's pixel → 3-D point.
//!
//! Conventions (REP 103 / REP 118, OpenCV): the optical frame has x right, y down, z forward;
//! pixel `(u, v)` is column `u`, row `v`, with pixel centres at integer coordinates; a depth is
//! the distance along z (not along the ray), and a pixel without a depth is NaN or 0 (a `32FC1`
//! image uses NaN, a `16UC1` one 0; both are read as missing).

use nalgebra::{Isometry3, Point3, Vector3};
use thiserror::Error;

/// Pinhole intrinsics, px: `K = [fx 0 cx; 0 fy cy; 0 0 1]`. No distortion (a rectified image).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    pub fx_px: f64,
    pub fy_px: f64,
    pub cx_px: f64,
    pub cy_px: f64,
}

impl Intrinsics {
    /// From a row-major `CameraInfo.k` (`[fx, 0, cx, 0, fy, cy, 0, 0, 1]`).
    pub fn from_k(k: &[f64; 9]) -> Result<Intrinsics, DepthError> {
        let intrinsics = Intrinsics {
            fx_px: k[0],
            fy_px: k[4],
            cx_px: k[2],
            cy_px: k[5],
        };
        intrinsics.validate()?;
        Ok(intrinsics)
    }

    /// Row-major K, as `CameraInfo.k` holds it.
    pub fn k(&self) -> [f64; 9] {
        [
            self.fx_px, 0.0, self.cx_px, 0.0, self.fy_px, self.cy_px, 0.0, 0.0, 1.0,
        ]
    }

    /// Focal lengths finite and positive, principal point finite.
    pub fn validate(&self) -> Result<(), DepthError> {
        for (field, value, positive) in [
            ("fx_px", self.fx_px, true),
            ("fy_px", self.fy_px, true),
            ("cx_px", self.cx_px, false),
            ("cy_px", self.cy_px, false),
        ] {
            if !value.is_finite() || (positive && value <= 0.0) {
                return Err(DepthError::BadIntrinsics { field, value });
            }
        }
        Ok(())
    }

    /// The point in the optical frame seen at pixel `(u_px, v_px)` at depth `z_m`.
    pub fn deproject(&self, u_px: f64, v_px: f64, z_m: f64) -> Point3<f64> {
        Point3::new(
            (u_px - self.cx_px) / self.fx_px * z_m,
            (v_px - self.cy_px) / self.fy_px * z_m,
            z_m,
        )
    }

    /// Where a point of the optical frame appears, `[u_px, v_px]`; `None` behind the camera.
    pub fn project(&self, p_m: &Point3<f64>) -> Option<[f64; 2]> {
        (p_m.z > 0.0).then(|| {
            [
                self.fx_px * p_m.x / p_m.z + self.cx_px,
                self.fy_px * p_m.y / p_m.z + self.cy_px,
            ]
        })
    }
}

/// Whether a depth image's value is a measurement (finite and positive).
pub fn is_valid_depth(z_m: f32) -> bool {
    z_m.is_finite() && z_m > 0.0
}

/// Why a depth image could not be used. Every variant names the field or pixel concerned.
#[derive(Debug, Error, PartialEq)]
pub enum DepthError {
    #[error("image size {width_px}×{height_px}: both sides must be at least 1 px")]
    EmptyImage { width_px: usize, height_px: usize },
    #[error("`{field}` has {got} values; a {width_px}×{height_px} image needs {expected}")]
    SizeMismatch {
        field: &'static str,
        width_px: usize,
        height_px: usize,
        expected: usize,
        got: usize,
    },
    #[error("intrinsics `{field}` is {value}; it must be finite (and positive for a focal length)")]
    BadIntrinsics { field: &'static str, value: f64 },
    #[error("camera_to_base is not a finite rigid transform")]
    BadExtrinsics,
    #[error("parameter `{field}` is {value}; expected {expected}")]
    BadParam {
        field: &'static str,
        value: f64,
        expected: &'static str,
    },
    #[error("pixel ({u_px}, {v_px}) is outside the {width_px}×{height_px} image")]
    PixelOutside {
        u_px: f64,
        v_px: f64,
        width_px: usize,
        height_px: usize,
    },
    #[error("no valid depth within {window_px} px of pixel ({u_px}, {v_px})")]
    NoDepth {
        u_px: f64,
        v_px: f64,
        window_px: usize,
    },
    #[error(
        "no support plane: {n_points} points with depth, none of {n_iterations} planes within \
         {max_tilt_deg:.0}° of the base's up axis had {min_inliers} inliers"
    )]
    NoSupportPlane {
        n_points: usize,
        n_iterations: usize,
        max_tilt_deg: f64,
        min_inliers: usize,
    },
}

/// Checks a depth image (and, if given, its RGB image) against its size.
pub fn check_image(
    rgb: Option<&[u8]>,
    depth_m: &[f32],
    width_px: usize,
    height_px: usize,
) -> Result<(), DepthError> {
    if width_px == 0 || height_px == 0 {
        return Err(DepthError::EmptyImage {
            width_px,
            height_px,
        });
    }
    let n = width_px * height_px;
    let mismatch = |field, expected, got| DepthError::SizeMismatch {
        field,
        width_px,
        height_px,
        expected,
        got,
    };
    if depth_m.len() != n {
        return Err(mismatch("depth_m", n, depth_m.len()));
    }
    match rgb {
        Some(rgb) if rgb.len() != 3 * n => Err(mismatch("rgb", 3 * n, rgb.len())),
        _ => Ok(()),
    }
}

/// Rotation and translation finite, rotation a unit quaternion.
pub fn check_extrinsics(camera_to_base: &Isometry3<f64>) -> Result<(), DepthError> {
    let q = camera_to_base.rotation.quaternion();
    let finite = camera_to_base
        .translation
        .vector
        .iter()
        .all(|v| v.is_finite())
        && q.coords.iter().all(|v| v.is_finite());
    if finite && (q.norm() - 1.0).abs() < 1e-6 {
        Ok(())
    } else {
        Err(DepthError::BadExtrinsics)
    }
}

/// The point in the robot's base frame seen at pixel `(u_px, v_px)`, m.
///
/// The depth is the median of the valid depths in the `(2 * window_px + 1)²` window around the
/// pixel, so a hole (or a speckle) at the pixel itself does not matter and noise is averaged;
/// the point is on the exact ray through `(u_px, v_px)` at that depth. At an object's edge the
/// window mixes two surfaces and the median takes the one with more pixels.
#[allow(clippy::too_many_arguments)] // the camera's four parts and the query, as ROS has them
pub fn pixel_to_base(
    u_px: f64,
    v_px: f64,
    depth_m: &[f32],
    width_px: usize,
    height_px: usize,
    intrinsics: &Intrinsics,
    camera_to_base: &Isometry3<f64>,
    window_px: usize,
) -> Result<Point3<f64>, DepthError> {
    check_image(None, depth_m, width_px, height_px)?;
    intrinsics.validate()?;
    check_extrinsics(camera_to_base)?;
    let (u, v) = (u_px.round(), v_px.round());
    if !(u >= 0.0 && v >= 0.0 && u < width_px as f64 && v < height_px as f64) {
        return Err(DepthError::PixelOutside {
            u_px,
            v_px,
            width_px,
            height_px,
        });
    }
    let (u, v) = (u as usize, v as usize);
    let mut window = Vec::with_capacity((2 * window_px + 1).pow(2));
    for y in v.saturating_sub(window_px)..(v + window_px + 1).min(height_px) {
        for x in u.saturating_sub(window_px)..(u + window_px + 1).min(width_px) {
            let z = depth_m[y * width_px + x];
            if is_valid_depth(z) {
                window.push(z);
            }
        }
    }
    if window.is_empty() {
        return Err(DepthError::NoDepth {
            u_px,
            v_px,
            window_px,
        });
    }
    window.sort_by(f32::total_cmp);
    let z_m = f64::from(window[window.len() / 2]);
    Ok(camera_to_base * intrinsics.deproject(u_px, v_px, z_m))
}

/// The base frame's up axis seen from the camera: used to tell a support plane from a wall.
pub fn base_up() -> Vector3<f64> {
    Vector3::z()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn k() -> Intrinsics {
        Intrinsics {
            fx_px: 500.0,
            fy_px: 500.0,
            cx_px: 3.5,
            cy_px: 2.5,
        }
    }

    #[test]
    fn deprojection_inverts_projection_and_k_round_trips() {
        let p = k().deproject(1.0, 4.0, 2.0);
        let [u, v] = k().project(&p).unwrap();
        assert!((u - 1.0).abs() < 1e-12 && (v - 4.0).abs() < 1e-12);
        assert_eq!(Intrinsics::from_k(&k().k()).unwrap(), k());
        assert!(k().project(&Point3::new(0.0, 0.0, -1.0)).is_none());
        let mut bad = k().k();
        bad[4] = 0.0;
        assert_eq!(
            Intrinsics::from_k(&bad),
            Err(DepthError::BadIntrinsics {
                field: "fy_px",
                value: 0.0
            })
        );
    }

    #[test]
    fn pixel_to_base_takes_the_window_median_and_names_what_is_wrong() {
        let (w, h) = (8, 6);
        let mut depth = vec![2.0f32; w * h];
        depth[2 * w + 3] = f32::NAN; // a hole at the pixel asked for
        depth[2 * w + 4] = 9.0; // and a speckle beside it
        // The camera 1 m above the base, looking straight down (optical z = base −z).
        let down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        let camera_to_base = Isometry3::from_parts(Translation3::new(0.0, 0.0, 1.0), down);
        let p = pixel_to_base(3.5, 2.5, &depth, w, h, &k(), &camera_to_base, 1).unwrap();
        assert!((p - Point3::new(0.0, 0.0, -1.0)).norm() < 1e-9, "{p}");

        let none = vec![f32::NAN; w * h];
        assert!(matches!(
            pixel_to_base(3.0, 2.0, &none, w, h, &k(), &camera_to_base, 2),
            Err(DepthError::NoDepth { .. })
        ));
        assert!(matches!(
            pixel_to_base(8.0, 2.0, &depth, w, h, &k(), &camera_to_base, 2),
            Err(DepthError::PixelOutside { .. })
        ));
        assert!(matches!(
            pixel_to_base(f64::NAN, 2.0, &depth, w, h, &k(), &camera_to_base, 2),
            Err(DepthError::PixelOutside { .. })
        ));
        assert!(matches!(
            pixel_to_base(3.0, 2.0, &depth[1..], w, h, &k(), &camera_to_base, 2),
            Err(DepthError::SizeMismatch {
                field: "depth_m",
                ..
            })
        ));
        let mut nan_pose = camera_to_base;
        nan_pose.translation.x = f64::NAN;
        assert_eq!(
            pixel_to_base(3.0, 2.0, &depth, w, h, &k(), &nan_pose, 2),
            Err(DepthError::BadExtrinsics)
        );
    }
}
