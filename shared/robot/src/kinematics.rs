//! Kinematics of a serial chain read from a URDF: forward kinematics, the geometric Jacobian
//! and a damped-least-squares inverse kinematics that respects joint limits.
//!
//! Why our own instead of rapier's `Multibody::inverse_kinematics`: rapier's solver ignores
//! joint limits (the Panda's elbow only bends one way, so it finds poses the motors cannot
//! reach), targets link frames rather than a tool point, and runs in f32. `k` would bring a
//! second nalgebra (0.30). This is ~200 lines of f64 nalgebra, which the workspace already has.

use nalgebra::{
    DMatrix, DVector, Isometry3, Matrix6, Translation3, Unit, UnitQuaternion, Vector3, Vector6,
};
use thiserror::Error;

use crate::pose::Pose;

/// Why a chain could not be built from a URDF.
#[derive(Debug, Error, PartialEq)]
pub enum ChainError {
    /// No joint has this link as its child, and it is not the base.
    #[error("no path from link {base:?} to link {tip:?} (stuck at {at:?})")]
    NoPath {
        /// The base link asked for.
        base: String,
        /// The tip link asked for.
        tip: String,
        /// The link whose parent joint is missing.
        at: String,
    },
    /// A joint type a serial arm chain cannot hold (floating, planar, spherical).
    #[error("joint {joint:?}: type {kind} is not supported in a serial chain")]
    UnsupportedJoint {
        /// The joint's name.
        joint: String,
        /// Its URDF type.
        kind: String,
    },
}

/// How one movable joint moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    /// Rotation about the axis, in radians.
    Revolute,
    /// Translation along the axis, in metres.
    Prismatic,
}

/// One movable joint of a chain.
#[derive(Debug, Clone)]
pub struct ChainJoint {
    /// The URDF joint name.
    pub name: String,
    /// Revolute or prismatic.
    pub kind: JointKind,
    /// The joint frame in the previous movable joint's moved frame (fixed joints folded in).
    pub origin: Isometry3<f64>,
    /// The axis in the joint frame (unit).
    pub axis: Unit<Vector3<f64>>,
    /// Lower limit (rad or m).
    pub lower: f64,
    /// Upper limit (rad or m).
    pub upper: f64,
    /// Speed limit from the URDF (rad/s or m/s).
    pub max_velocity: f64,
}

/// A serial chain from a base link to a tip frame.
#[derive(Debug, Clone)]
pub struct SerialChain {
    /// The movable joints, base first.
    pub joints: Vec<ChainJoint>,
    /// The tip frame in the last movable joint's moved frame.
    pub tip: Isometry3<f64>,
}

/// Options of the inverse-kinematics solver.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkOptions {
    /// Iterations per seed.
    pub max_iters: usize,
    /// Accepted position error, m.
    pub tol_position_m: f64,
    /// Accepted orientation error, rad.
    pub tol_orientation_rad: f64,
    /// Damping of the least-squares step (larger: slower but steadier near singularities).
    pub damping: f64,
    /// Largest joint step per iteration, rad (or m).
    pub max_step: f64,
    /// Extra starts spread over the joint ranges (a Halton sequence, so deterministic) tried
    /// when every given seed ends in a local minimum.
    pub restarts: usize,
}

impl Default for IkOptions {
    fn default() -> Self {
        Self {
            max_iters: 200,
            tol_position_m: 1e-4,
            tol_orientation_rad: 1e-3,
            damping: 0.05,
            max_step: 0.2,
            restarts: 24,
        }
    }
}

/// The result of one inverse-kinematics solve (converged or not).
#[derive(Debug, Clone, PartialEq)]
pub struct IkSolution {
    /// Joint positions, one per movable joint, within limits.
    pub q: Vec<f64>,
    /// Remaining distance of the tip from the target, m.
    pub position_error_m: f64,
    /// Remaining rotation from the tip's orientation to the target's, rad.
    pub orientation_error_rad: f64,
    /// Whether both errors are within tolerance.
    pub converged: bool,
}

fn urdf_iso(p: &rapier3d_urdf::urdf_rs::Pose) -> Isometry3<f64> {
    // URDF rpy: fixed-axis roll, pitch, yaw = Rz(yaw) * Ry(pitch) * Rx(roll).
    Isometry3::from_parts(
        Translation3::new(p.xyz[0], p.xyz[1], p.xyz[2]),
        UnitQuaternion::from_euler_angles(p.rpy[0], p.rpy[1], p.rpy[2]),
    )
}

impl SerialChain {
    /// Builds the chain from `base` to `tip` (link names) of a parsed URDF.
    pub fn from_urdf(
        robot: &rapier3d_urdf::urdf_rs::Robot,
        base: &str,
        tip: &str,
    ) -> Result<Self, ChainError> {
        use rapier3d_urdf::urdf_rs::JointType;
        // Walk from the tip up to the base, then replay the path downwards.
        let mut path = Vec::new();
        let mut at = tip.to_owned();
        while at != base {
            let joint = robot
                .joints
                .iter()
                .find(|j| j.child.link == at)
                .ok_or_else(|| ChainError::NoPath {
                    base: base.into(),
                    tip: tip.into(),
                    at: at.clone(),
                })?;
            path.push(joint);
            at = joint.parent.link.clone();
        }
        path.reverse();
        let mut joints = Vec::new();
        let mut pending = Isometry3::identity();
        for j in path {
            let origin = pending * urdf_iso(&j.origin);
            let kind = match j.joint_type {
                JointType::Fixed => {
                    pending = origin;
                    continue;
                }
                JointType::Revolute | JointType::Continuous => JointKind::Revolute,
                JointType::Prismatic => JointKind::Prismatic,
                ref other => {
                    return Err(ChainError::UnsupportedJoint {
                        joint: j.name.clone(),
                        kind: format!("{other:?}"),
                    });
                }
            };
            let (lower, upper) = if matches!(j.joint_type, JointType::Continuous) {
                (-f64::INFINITY, f64::INFINITY)
            } else {
                (j.limit.lower, j.limit.upper)
            };
            let axis = Vector3::new(j.axis.xyz[0], j.axis.xyz[1], j.axis.xyz[2]);
            joints.push(ChainJoint {
                name: j.name.clone(),
                kind,
                origin,
                axis: Unit::try_new(axis, 1e-9).unwrap_or(Vector3::z_axis()),
                lower,
                upper,
                max_velocity: j.limit.velocity,
            });
            pending = Isometry3::identity();
        }
        Ok(Self {
            joints,
            tip: pending,
        })
    }

    /// Number of movable joints.
    pub fn n_joints(&self) -> usize {
        self.joints.len()
    }

    fn joint_motion(j: &ChainJoint, q: f64) -> Isometry3<f64> {
        match j.kind {
            JointKind::Revolute => Isometry3::from_parts(
                Translation3::identity(),
                UnitQuaternion::from_axis_angle(&j.axis, q),
            ),
            JointKind::Prismatic => Isometry3::from_parts(
                Translation3::from(j.axis.into_inner() * q),
                UnitQuaternion::identity(),
            ),
        }
    }

    /// The tip frame in the base frame for joint positions `q` (missing entries count as 0).
    pub fn forward(&self, q: &[f64]) -> Isometry3<f64> {
        let mut t = Isometry3::identity();
        for (i, j) in self.joints.iter().enumerate() {
            t = t * j.origin * Self::joint_motion(j, q.get(i).copied().unwrap_or(0.0));
        }
        t * self.tip
    }

    /// Tip frame and geometric Jacobian `(6, n_joints)`: rows are linear velocity (m/s) then
    /// angular velocity (rad/s) of the tip, in the base frame.
    pub fn forward_with_jacobian(&self, q: &[f64]) -> (Isometry3<f64>, DMatrix<f64>) {
        let n = self.joints.len();
        let mut axes = Vec::with_capacity(n);
        let mut t = Isometry3::identity();
        for (i, j) in self.joints.iter().enumerate() {
            t *= j.origin;
            axes.push((
                t.rotation * j.axis.into_inner(),
                t.translation.vector,
                j.kind,
            ));
            t *= Self::joint_motion(j, q.get(i).copied().unwrap_or(0.0));
        }
        let tip = t * self.tip;
        let p = tip.translation.vector;
        let mut jac = DMatrix::zeros(6, n);
        for (c, (axis, origin, kind)) in axes.into_iter().enumerate() {
            let (lin, ang) = match kind {
                JointKind::Revolute => (axis.cross(&(p - origin)), axis),
                JointKind::Prismatic => (axis, Vector3::zeros()),
            };
            jac.fixed_view_mut::<3, 1>(0, c).copy_from(&lin);
            jac.fixed_view_mut::<3, 1>(3, c).copy_from(&ang);
        }
        (tip, jac)
    }

    /// Clamps joint positions into their limits.
    pub fn clamp(&self, q: &mut [f64]) {
        for (v, j) in q.iter_mut().zip(&self.joints) {
            *v = v.clamp(j.lower, j.upper);
        }
    }

    /// Whether every joint position is finite and within its limits (with `slack`).
    pub fn within_limits(&self, q: &[f64], slack: f64) -> bool {
        q.len() == self.joints.len()
            && q.iter()
                .zip(&self.joints)
                .all(|(v, j)| v.is_finite() && *v >= j.lower - slack && *v <= j.upper + slack)
    }

    /// Solves for joint positions putting the tip at `target` (base frame), starting from each
    /// seed in turn and returning the first that converges, else the best one found. A `posture`
    /// (same length as the chain) is pulled towards in the null space so that redundant arms
    /// stay near a comfortable configuration; deterministic: same inputs, same answer.
    pub fn inverse(
        &self,
        target: &Isometry3<f64>,
        seeds: &[&[f64]],
        posture: Option<&[f64]>,
        opts: &IkOptions,
    ) -> IkSolution {
        let n = self.joints.len();
        let mut best: Option<IkSolution> = None;
        let restarts: Vec<Vec<f64>> = (1..=opts.restarts).map(|k| self.halton_seed(k)).collect();
        for seed in seeds
            .iter()
            .copied()
            .chain(restarts.iter().map(Vec::as_slice))
        {
            let mut q: Vec<f64> = (0..n)
                .map(|i| seed.get(i).copied().unwrap_or(0.0))
                .collect();
            self.clamp(&mut q);
            let sol = self.solve_from(target, q, posture, opts);
            if sol.converged {
                return sol;
            }
            let better = best.as_ref().is_none_or(|b| {
                sol.position_error_m + 0.1 * sol.orientation_error_rad
                    < b.position_error_m + 0.1 * b.orientation_error_rad
            });
            if better {
                best = Some(sol);
            }
        }
        best.unwrap_or(IkSolution {
            q: vec![0.0; n],
            position_error_m: f64::INFINITY,
            orientation_error_rad: f64::INFINITY,
            converged: false,
        })
    }

    /// The `k`-th point of a Halton sequence over the joint ranges (70% of each, centred).
    fn halton_seed(&self, k: usize) -> Vec<f64> {
        const PRIMES: [usize; 10] = [2, 3, 5, 7, 11, 13, 17, 19, 23, 29];
        self.joints
            .iter()
            .enumerate()
            .map(|(i, j)| {
                let base = PRIMES[i % PRIMES.len()];
                let (mut f, mut r, mut n) = (1.0, 0.0, k);
                while n > 0 {
                    f /= base as f64;
                    r += f * (n % base) as f64;
                    n /= base;
                }
                let (lo, hi) = if j.lower.is_finite() && j.upper.is_finite() {
                    (j.lower, j.upper)
                } else {
                    (-std::f64::consts::PI, std::f64::consts::PI)
                };
                let mid = (lo + hi) / 2.0;
                mid + (r - 0.5) * 0.7 * (hi - lo)
            })
            .collect()
    }

    fn errors(target: &Isometry3<f64>, tip: &Isometry3<f64>) -> Vector6<f64> {
        let dp = target.translation.vector - tip.translation.vector;
        let dr = (target.rotation * tip.rotation.inverse()).scaled_axis();
        Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z)
    }

    fn solve_from(
        &self,
        target: &Isometry3<f64>,
        mut q: Vec<f64>,
        posture: Option<&[f64]>,
        opts: &IkOptions,
    ) -> IkSolution {
        let n = q.len();
        let finish = |q: Vec<f64>, e: &Vector6<f64>| {
            let position_error_m = e.fixed_rows::<3>(0).norm();
            let orientation_error_rad = e.fixed_rows::<3>(3).norm();
            IkSolution {
                converged: position_error_m <= opts.tol_position_m
                    && orientation_error_rad <= opts.tol_orientation_rad,
                q,
                position_error_m,
                orientation_error_rad,
            }
        };
        if n == 0 || !target.translation.vector.iter().all(|v| v.is_finite()) {
            let e = Vector6::repeat(f64::INFINITY);
            return finish(q, &e);
        }
        let lambda2 = opts.damping * opts.damping;
        for iter in 0..opts.max_iters {
            let (tip, jac) = self.forward_with_jacobian(&q);
            let e = Self::errors(target, &tip);
            if e.fixed_rows::<3>(0).norm() <= opts.tol_position_m
                && e.fixed_rows::<3>(3).norm() <= opts.tol_orientation_rad
            {
                return finish(q, &e);
            }
            let jjt: Matrix6<f64> = (&jac * jac.transpose())
                .fixed_view::<6, 6>(0, 0)
                .into_owned()
                + Matrix6::identity() * lambda2;
            let Some(inv) = jjt.try_inverse() else {
                return finish(q, &e);
            };
            let jpinv = jac.transpose() * DMatrix::from_iterator(6, 6, inv.iter().copied());
            let mut dq: DVector<f64> = &jpinv * DVector::from_iterator(6, e.iter().copied());
            // The posture pull only in the first half: damped least squares does not project
            // it exactly into the null space, and it would leave a residual at the end.
            if let Some(posture) = posture.filter(|_| 2 * iter < opts.max_iters) {
                // Null-space pull towards the posture: (I - J+ J) k (q0 - q).
                let bias = DVector::from_iterator(
                    n,
                    (0..n).map(|i| 0.1 * (posture.get(i).copied().unwrap_or(q[i]) - q[i])),
                );
                let null = DMatrix::identity(n, n) - &jpinv * &jac;
                dq += null * bias;
            }
            let norm = dq.amax();
            if norm > opts.max_step {
                dq *= opts.max_step / norm;
            }
            for (v, d) in q.iter_mut().zip(dq.iter()) {
                *v += d;
            }
            self.clamp(&mut q);
        }
        let e = Self::errors(target, &self.forward(&q));
        finish(q, &e)
    }
}

/// Converts a public pose into a nalgebra isometry.
pub fn iso_from_pose(p: &Pose) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(p.position_m[0], p.position_m[1], p.position_m[2]),
        p.rotation(),
    )
}

/// Converts a nalgebra isometry into a public pose.
pub fn pose_from_iso(t: &Isometry3<f64>) -> Pose {
    let q = t.rotation.into_inner();
    Pose {
        position_m: [t.translation.x, t.translation.y, t.translation.z],
        orientation_xyzw: [q.i, q.j, q.k, q.w],
    }
}
