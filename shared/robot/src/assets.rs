//! The vendored Franka Emika Panda (URDF + collision meshes), embedded in the binary so the
//! crate needs no file access. Source and licence: `assets/franka_panda/PROVENANCE.md`.

/// The Panda's URDF, as vendored (mesh paths are `package://meshes/collision/NAME.obj`).
pub const PANDA_URDF: &str = include_str!("../assets/franka_panda/panda.urdf");

macro_rules! mesh {
    ($name:literal) => {
        (
            concat!("meshes/collision/", $name, ".obj"),
            include_bytes!(concat!(
                "../assets/franka_panda/meshes/collision/",
                $name,
                ".obj"
            )),
        )
    };
}

/// The Panda's collision meshes, keyed by the path the URDF uses without `package://`.
pub const PANDA_MESHES: &[(&str, &[u8])] = &[
    mesh!("link0"),
    mesh!("link1"),
    mesh!("link2"),
    mesh!("link3"),
    mesh!("link4"),
    mesh!("link5"),
    mesh!("link6"),
    mesh!("link7"),
    mesh!("hand"),
    mesh!("finger"),
];

/// The Panda's revolute arm joints, base to hand.
pub const PANDA_ARM_JOINTS: [&str; 7] = [
    "panda_joint1",
    "panda_joint2",
    "panda_joint3",
    "panda_joint4",
    "panda_joint5",
    "panda_joint6",
    "panda_joint7",
];

/// The Panda's two prismatic finger joints (each 0..0.04 m, the gap is their sum).
pub const PANDA_FINGER_JOINTS: [&str; 2] = ["panda_finger_joint1", "panda_finger_joint2"];

/// The link at the base of the arm.
pub const PANDA_BASE_LINK: &str = "panda_link0";

/// The tool centre point between the fingertips (a fixed frame 0.105 m past the hand).
pub const PANDA_TCP_LINK: &str = "panda_grasptarget";

/// Looks up one embedded mesh by the path the URDF names (with or without `package://`).
pub fn panda_mesh(path: &str) -> Option<&'static [u8]> {
    let path = path.strip_prefix("package://").unwrap_or(path);
    PANDA_MESHES
        .iter()
        .find(|(p, _)| *p == path)
        .map(|(_, bytes)| *bytes)
}
