//! Poses on the wire and in scene descriptions: metres and unit quaternions, world frame
//! (z up, the table top at z = 0, the Panda's base at the origin).

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// A rigid pose: position in metres and orientation as a unit quaternion `[x, y, z, w]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Position, m.
    pub position_m: [f64; 3],
    /// Orientation quaternion `[x, y, z, w]` (normalised on use).
    pub orientation_xyzw: [f64; 4],
}

impl Default for Pose {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl Pose {
    /// The identity pose at the origin.
    pub const IDENTITY: Pose = Pose {
        position_m: [0.0; 3],
        orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
    };

    /// A pose at `position_m` with no rotation.
    pub fn at(position_m: [f64; 3]) -> Self {
        Self {
            position_m,
            ..Self::IDENTITY
        }
    }

    /// A pose from a position and fixed-axis roll, pitch, yaw (rad), as URDF writes them.
    pub fn from_rpy(position_m: [f64; 3], rpy_rad: [f64; 3]) -> Self {
        let q = UnitQuaternion::from_euler_angles(rpy_rad[0], rpy_rad[1], rpy_rad[2]);
        Self {
            position_m,
            orientation_xyzw: [q.i, q.j, q.k, q.w],
        }
    }

    /// The orientation as a unit quaternion (identity when the stored one is zero or not finite).
    pub fn rotation(&self) -> UnitQuaternion<f64> {
        let [x, y, z, w] = self.orientation_xyzw;
        let q = Quaternion::new(w, x, y, z);
        if q.norm().is_finite() && q.norm() > 1e-9 {
            UnitQuaternion::from_quaternion(q)
        } else {
            UnitQuaternion::identity()
        }
    }

    /// The position as a vector, m.
    pub fn position(&self) -> Vector3<f64> {
        Vector3::from(self.position_m)
    }

    /// Whether every number is finite and the quaternion is not near zero.
    pub fn is_finite(&self) -> bool {
        let q = self.orientation_xyzw;
        self.position_m
            .iter()
            .chain(q.iter())
            .all(|v| v.is_finite())
            && q.iter().map(|v| v * v).sum::<f64>() > 1e-12
    }
}
