//! Loading the Panda (or any URDF arm with a two-finger gripper) into a rapier world as one
//! multibody, with convex collision hulls built from the caller's mesh bytes.

use std::collections::BTreeMap;
use std::path::Path;

use rapier3d::prelude::*;
use rapier3d_urdf::{UrdfLoaderOptions, UrdfMultibodyOptions, UrdfRobot, urdf_rs};

use crate::assets;
use crate::error::LoadError;
use crate::kinematics::SerialChain;
use crate::obj;

/// What names the loader needs to find in a URDF: the arm's joints, the fingers, the frames.
#[derive(Debug, Clone)]
pub struct ArmDescription<'a> {
    /// The URDF text.
    pub urdf: &'a str,
    /// Mesh bytes by the path the URDF names (without `package://`).
    pub meshes: &'a [(&'a str, &'a [u8])],
    /// The arm's movable joints, base to hand.
    pub arm_joints: &'a [&'a str],
    /// The gripper's finger joints (prismatic, 0 = closed).
    pub finger_joints: &'a [&'a str],
    /// The base link (fixed to the world).
    pub base_link: &'a str,
    /// The tool frame the skills place (between the fingertips).
    pub tcp_link: &'a str,
}

impl ArmDescription<'static> {
    /// The vendored Franka Emika Panda.
    pub fn panda() -> Self {
        Self {
            urdf: assets::PANDA_URDF,
            meshes: assets::PANDA_MESHES,
            arm_joints: &assets::PANDA_ARM_JOINTS,
            finger_joints: &assets::PANDA_FINGER_JOINTS,
            base_link: assets::PANDA_BASE_LINK,
            tcp_link: assets::PANDA_TCP_LINK,
        }
    }
}

/// One actuated joint in the physics world.
#[derive(Debug, Clone)]
pub(crate) struct ActuatedJoint {
    pub name: String,
    pub handle: MultibodyJointHandle,
    /// Which of the six spatial axes the joint moves along.
    pub axis: JointAxis,
    /// Index into `MultibodyJoint::coords` for that axis.
    pub coord: usize,
    pub lower: f64,
    pub upper: f64,
}

/// The arm once inserted.
#[derive(Debug, Clone)]
pub(crate) struct LoadedArm {
    pub arm: Vec<ActuatedJoint>,
    pub fingers: Vec<ActuatedJoint>,
    pub chain: SerialChain,
    /// The finger links' colliders, one list per finger.
    pub finger_colliders: Vec<Vec<ColliderHandle>>,
    /// Rigid body of each URDF link kept by the loader, by link name.
    pub link_bodies: BTreeMap<String, RigidBodyHandle>,
}

fn to_rapier_pose(p: &urdf_rs::Pose) -> Pose {
    let q = nalgebra::UnitQuaternion::from_euler_angles(p.rpy[0], p.rpy[1], p.rpy[2]);
    Pose::from_parts(
        Vector::new(p.xyz[0] as f32, p.xyz[1] as f32, p.xyz[2] as f32),
        Rotation::from_xyzw(q.i as f32, q.j as f32, q.k as f32, q.w as f32),
    )
}

/// Parses the URDF, builds hull colliders from the given meshes and inserts the arm as one
/// multibody whose root is fixed at `base`. Links never sleep (a sleeping multibody ignores
/// motor targets) and feel no gravity (the real arm's controller compensates gravity).
pub(crate) fn load_arm(
    desc: &ArmDescription<'_>,
    base: Pose,
    friction: f32,
    world: &mut PhysicsWorld,
) -> Result<LoadedArm, LoadError> {
    let options = UrdfLoaderOptions {
        create_colliders_from_collision_shapes: false,
        create_colliders_from_visual_shapes: false,
        make_roots_fixed: true,
        rigid_body_blueprint: RigidBodyBuilder::dynamic()
            .can_sleep(false)
            .gravity_scale(0.0),
        shift: base,
        ..UrdfLoaderOptions::default()
    };
    let (mut robot, urdf) =
        UrdfRobot::from_str(desc.urdf, options, Path::new("")).map_err(|e| LoadError::Urdf {
            message: e.to_string(),
        })?;
    let chain = SerialChain::from_urdf(&urdf, desc.base_link, desc.tcp_link)?;
    for name in desc.arm_joints.iter().chain(desc.finger_joints) {
        if !urdf.joints.iter().any(|j| j.name == *name) {
            return Err(LoadError::MissingJoint {
                joint: (*name).into(),
            });
        }
    }

    // Colliders from the collision meshes, as convex hulls: a hull has volume (a triangle
    // mesh on a moving body does not) and hull-hull contacts are cheap and steady.
    let mut link_names = Vec::new();
    for link in &mut robot.links {
        let Some(ulink) = urdf.links.get(link.urdf_link_index) else {
            continue;
        };
        link_names.push(ulink.name.clone());
        for col in &ulink.collision {
            let urdf_rs::Geometry::Mesh { filename, scale } = &col.geometry else {
                continue;
            };
            let path = filename.strip_prefix("package://").unwrap_or(filename);
            let bytes = desc
                .meshes
                .iter()
                .find(|(p, _)| *p == path)
                .map(|(_, b)| *b)
                .ok_or_else(|| LoadError::MissingMesh { mesh: path.into() })?;
            let s = scale
                .map(|s| [s[0] as f32, s[1] as f32, s[2] as f32])
                .unwrap_or([1.0; 3]);
            let points: Vec<Vector> = obj::read_vertices(path, bytes)?
                .into_iter()
                .map(|v| Vector::new(v[0] * s[0], v[1] * s[1], v[2] * s[2]))
                .collect();
            let builder = ColliderBuilder::convex_hull(&points)
                .ok_or_else(|| LoadError::BadHull { mesh: path.into() })?;
            let collider = builder
                .position(to_rapier_pose(&col.origin))
                .density(0.0)
                .friction(friction)
                .build();
            link.colliders.push(rapier3d_urdf::UrdfCollider {
                collider,
                visual: None,
            });
        }
    }

    let joint_names: Vec<String> = robot
        .joints
        .iter()
        .map(|j| {
            urdf.joints
                .get(j.urdf_joint_index)
                .map(|u| u.name.clone())
                .unwrap_or_default()
        })
        .collect();
    let handles = robot.insert_using_multibody_joints(
        &mut world.bodies,
        &mut world.colliders,
        &mut world.multibody_joints,
        // Adjacent hulls overlap at the joints; self-collision is not what we study here.
        UrdfMultibodyOptions::DISABLE_SELF_CONTACTS,
    );
    let mut by_name = BTreeMap::new();
    for (name, j) in joint_names.iter().zip(&handles.joints) {
        if let Some(h) = j.joint {
            by_name.insert(name.clone(), h);
        }
    }
    let mut link_bodies = BTreeMap::new();
    let mut link_colliders = BTreeMap::new();
    for (name, l) in link_names.iter().zip(&handles.links) {
        link_bodies.insert(name.clone(), l.body);
        let cs: Vec<ColliderHandle> = l.colliders.iter().map(|c| c.handle).collect();
        link_colliders.insert(name.clone(), cs);
    }

    let actuated = |name: &str| -> Result<ActuatedJoint, LoadError> {
        let handle = *by_name
            .get(name)
            .ok_or_else(|| LoadError::MissingJoint { joint: name.into() })?;
        let uj = urdf
            .joints
            .iter()
            .find(|j| j.name == name)
            .ok_or_else(|| LoadError::MissingJoint { joint: name.into() })?;
        let (axis, coord) = match uj.joint_type {
            urdf_rs::JointType::Prismatic => (JointAxis::LinX, 0),
            _ => (JointAxis::AngX, 3),
        };
        Ok(ActuatedJoint {
            name: name.into(),
            handle,
            axis,
            coord,
            lower: uj.limit.lower,
            upper: uj.limit.upper,
        })
    };
    let arm = desc
        .arm_joints
        .iter()
        .map(|n| actuated(n))
        .collect::<Result<Vec<_>, _>>()?;
    let fingers = desc
        .finger_joints
        .iter()
        .map(|n| actuated(n))
        .collect::<Result<Vec<_>, _>>()?;
    let finger_colliders = desc
        .finger_joints
        .iter()
        .map(|n| {
            let child = urdf
                .joints
                .iter()
                .find(|j| j.name == *n)
                .map(|j| j.child.link.clone())
                .unwrap_or_default();
            link_colliders.get(&child).cloned().unwrap_or_default()
        })
        .collect();
    Ok(LoadedArm {
        arm,
        fingers,
        chain,
        finger_colliders,
        link_bodies,
    })
}
