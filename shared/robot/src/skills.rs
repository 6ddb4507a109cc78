//! The primitive skill library (NOIR paper, Appendix 3): names, parameter schemas the session
//! and the UI read, typed commands, and the checks that need no robot (types, finiteness,
//! ranges, options). Plain serde types, so a later change can move them into the protocol.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::error::SkillError;

/// Which robot runs a skill.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RobotKind {
    /// Franka Emika Panda on a table (the tabletop tasks).
    Franka,
    /// PAL Tiago, a mobile manipulator (the mobile tasks).
    Tiago,
}

/// A skill's name on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SkillName {
    /// Franka: move the tool to a 6-D pose.
    Reaching,
    /// Franka: grasp at a point with one of four gripper orientations, then lift.
    Picking,
    /// Franka: put the held object down at a point, one of three orientations.
    Placing,
    /// Franka: push from a start point along one of three axes.
    Pushing,
    /// Franka: wipe a 10 cm square centred on a point.
    Wiping,
    /// Franka: draw a cross at a point with the held marker.
    Drawing,
    /// Franka: tilt the held container so its spout is over a point.
    Pouring,
    /// Franka: grasp at a point and pull towards the robot or upwards.
    Pulling,
    /// Franka: rub the held grater back and forth over a point.
    Grating,
    /// Tiago: drive the base to a named pose.
    Navigating,
    /// Tiago: grasp an object by id.
    PickingById,
    /// Tiago: put the held object on the object with this id.
    PlacingById,
    /// Tiago: pour the held container into the object with this id.
    PouringById,
    /// Tiago: drop the held object by the object with this id.
    Dropping,
}

impl SkillName {
    /// Every skill, Franka's first.
    pub const ALL: [SkillName; 14] = [
        SkillName::Reaching,
        SkillName::Picking,
        SkillName::Placing,
        SkillName::Pushing,
        SkillName::Wiping,
        SkillName::Drawing,
        SkillName::Pouring,
        SkillName::Pulling,
        SkillName::Grating,
        SkillName::Navigating,
        SkillName::PickingById,
        SkillName::PlacingById,
        SkillName::PouringById,
        SkillName::Dropping,
    ];

    /// The robot that runs it.
    pub fn robot(self) -> RobotKind {
        match self {
            SkillName::Navigating
            | SkillName::PickingById
            | SkillName::PlacingById
            | SkillName::PouringById
            | SkillName::Dropping => RobotKind::Tiago,
            _ => RobotKind::Franka,
        }
    }

    /// The wire name (`picking`, `placing_by_id`, ...).
    pub fn as_str(self) -> &'static str {
        match self {
            SkillName::Reaching => "reaching",
            SkillName::Picking => "picking",
            SkillName::Placing => "placing",
            SkillName::Pushing => "pushing",
            SkillName::Wiping => "wiping",
            SkillName::Drawing => "drawing",
            SkillName::Pouring => "pouring",
            SkillName::Pulling => "pulling",
            SkillName::Grating => "grating",
            SkillName::Navigating => "navigating",
            SkillName::PickingById => "picking_by_id",
            SkillName::PlacingById => "placing_by_id",
            SkillName::PouringById => "pouring_by_id",
            SkillName::Dropping => "dropping",
        }
    }
}

impl std::fmt::Display for SkillName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Gripper orientation for Picking (1 of 4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PickOrientation {
    /// From above, fingers closing along the table's y (left-right).
    TopDown,
    /// From above, turned 90°: fingers closing along x (front-back).
    TopDownTurned,
    /// From above, turned 45°.
    TopDownDiagonal,
    /// From the front, hand horizontal, fingers closing left-right (cups, bottles).
    Side,
}

/// How the held object is turned when placed (1 of 3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlaceOrientation {
    /// As it is held.
    AsHeld,
    /// Turned 90° anticlockwise about the vertical.
    TurnLeft,
    /// Turned 90° clockwise about the vertical.
    TurnRight,
}

/// Direction of a push (1 of 3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PushAxis {
    /// Away from the robot (+x).
    Forward,
    /// To the robot's left (+y).
    Left,
    /// To the robot's right (-y).
    Right,
}

/// Which way the held container is tilted when pouring (1 of 3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PourOrientation {
    /// Spout towards the robot's left (+y).
    Left,
    /// Spout towards the robot's right (-y).
    Right,
    /// Spout away from the robot (+x).
    Forward,
}

/// Gripper orientation for Pulling (1 of 2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PullOrientation {
    /// From above.
    TopDown,
    /// From the front, hand horizontal (a drawer handle).
    Side,
}

/// Direction of a pull (1 of 2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PullDirection {
    /// Towards the robot (-x): a drawer.
    Towards,
    /// Straight up (+z): a lid.
    Up,
}

/// A typed skill command: what the session sends once the participant has chosen the skill
/// and its parameters. Positions are in the world frame (z up, table top at z = 0), metres.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "skill", rename_all = "snake_case")]
pub enum SkillCommand {
    /// Move the tool centre point to a pose.
    Reaching {
        /// Position, m.
        position_m: [f64; 3],
        /// Fixed-axis roll, pitch, yaw of the tool frame, rad (`[π, 0, 0]` points down).
        rpy_rad: [f64; 3],
    },
    /// Grasp at a point and lift.
    Picking {
        /// Grasp point (between the fingertips), m.
        position_m: [f64; 3],
        /// Gripper orientation.
        orientation: PickOrientation,
    },
    /// Put the held object down.
    Placing {
        /// Where the bottom centre of the held object goes, m.
        position_m: [f64; 3],
        /// How it is turned.
        orientation: PlaceOrientation,
    },
    /// Push along an axis, 15 cm.
    Pushing {
        /// Where the closed fingertips start, m.
        start_m: [f64; 3],
        /// Direction.
        axis: PushAxis,
    },
    /// Wipe a 10 cm square centred on a point, with the held wiper or the closed fingers.
    Wiping {
        /// Centre of the wiped square on the surface, m.
        start_m: [f64; 3],
    },
    /// Draw a 4 cm cross with the held marker.
    Drawing {
        /// Centre of the cross on the surface, m.
        position_m: [f64; 3],
    },
    /// Tilt the held container with its spout over a point.
    Pouring {
        /// The point to pour at (e.g. the top of a cup), m; the spout goes 7 cm above it.
        position_m: [f64; 3],
        /// Tilt direction.
        orientation: PourOrientation,
    },
    /// Grasp at a point and pull 15 cm.
    Pulling {
        /// Grasp point, m.
        position_m: [f64; 3],
        /// Gripper orientation.
        orientation: PullOrientation,
        /// Pull direction.
        direction: PullDirection,
    },
    /// Rub the held grater back and forth over a point.
    Grating {
        /// Top of the object to grate, m.
        position_m: [f64; 3],
    },
    /// Drive Tiago's base to a named pose.
    Navigating {
        /// The pose's id.
        pose_id: String,
    },
    /// Tiago grasps an object.
    PickingById {
        /// The object's id.
        object_id: String,
    },
    /// Tiago puts the held object on another.
    PlacingById {
        /// Id of the object to place on.
        object_id: String,
    },
    /// Tiago pours the held container into another.
    PouringById {
        /// Id of the receiving container.
        object_id: String,
    },
    /// Tiago drops the held object by another.
    Dropping {
        /// Id of the object to drop by (a bin, a bowl).
        object_id: String,
    },
}

impl SkillCommand {
    /// The command's skill.
    pub fn skill(&self) -> SkillName {
        match self {
            SkillCommand::Reaching { .. } => SkillName::Reaching,
            SkillCommand::Picking { .. } => SkillName::Picking,
            SkillCommand::Placing { .. } => SkillName::Placing,
            SkillCommand::Pushing { .. } => SkillName::Pushing,
            SkillCommand::Wiping { .. } => SkillName::Wiping,
            SkillCommand::Drawing { .. } => SkillName::Drawing,
            SkillCommand::Pouring { .. } => SkillName::Pouring,
            SkillCommand::Pulling { .. } => SkillName::Pulling,
            SkillCommand::Grating { .. } => SkillName::Grating,
            SkillCommand::Navigating { .. } => SkillName::Navigating,
            SkillCommand::PickingById { .. } => SkillName::PickingById,
            SkillCommand::PlacingById { .. } => SkillName::PlacingById,
            SkillCommand::PouringById { .. } => SkillName::PouringById,
            SkillCommand::Dropping { .. } => SkillName::Dropping,
        }
    }

    /// The command's 3-D position parameter, if it has one: `(name, value)`.
    pub fn position(&self) -> Option<(&'static str, [f64; 3])> {
        match *self {
            SkillCommand::Reaching { position_m, .. }
            | SkillCommand::Picking { position_m, .. }
            | SkillCommand::Placing { position_m, .. }
            | SkillCommand::Drawing { position_m }
            | SkillCommand::Pouring { position_m, .. }
            | SkillCommand::Pulling { position_m, .. }
            | SkillCommand::Grating { position_m } => Some(("position_m", position_m)),
            SkillCommand::Pushing { start_m, .. } | SkillCommand::Wiping { start_m } => {
                Some(("start_m", start_m))
            }
            _ => None,
        }
    }

    /// Checks what can be checked without a robot: finite numbers within the schema's ranges.
    pub fn check_params(&self, workspace: &Workspace) -> Result<(), SkillError> {
        let skill = self.skill();
        if let Some((parameter, p)) = self.position() {
            workspace.check(skill, parameter, p)?;
        }
        if let SkillCommand::Reaching { rpy_rad, .. } = self {
            for (axis, v) in ["roll", "pitch", "yaw"].iter().zip(rpy_rad) {
                let lim = std::f64::consts::PI;
                if !(v.is_finite() && (-lim..=lim).contains(v)) {
                    return Err(SkillError::OutOfRange {
                        skill,
                        parameter: "rpy_rad".into(),
                        component: (*axis).into(),
                        value: *v,
                        min: -lim,
                        max: lim,
                    });
                }
            }
        }
        Ok(())
    }
}

/// A box the skills' positions must lie in, world frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Workspace {
    /// Minimum corner, m.
    pub min_m: [f64; 3],
    /// Maximum corner, m.
    pub max_m: [f64; 3],
}

impl Workspace {
    /// The Panda's tabletop workspace in front of its base.
    pub const FRANKA: Workspace = Workspace {
        min_m: [0.2, -0.6, -0.01],
        max_m: [0.85, 0.6, 0.6],
    };

    /// Refuses a position outside the box (or not finite), naming the axis.
    pub fn check(&self, skill: SkillName, parameter: &str, p: [f64; 3]) -> Result<(), SkillError> {
        for (i, axis) in ["x", "y", "z"].iter().enumerate() {
            let v = p[i];
            if !(v.is_finite() && v >= self.min_m[i] && v <= self.max_m[i]) {
                return Err(SkillError::OutOfRange {
                    skill,
                    parameter: parameter.into(),
                    component: (*axis).into(),
                    value: v,
                    min: self.min_m[i],
                    max: self.max_m[i],
                });
            }
        }
        Ok(())
    }
}

/// One labelled option of a discrete parameter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChoiceOption {
    /// The value sent in a command.
    pub value: String,
    /// What the participant reads.
    pub label: String,
}

/// A parameter's type, unit and range.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ParamKind {
    /// A 3-D point in metres within a box.
    Position {
        /// Always `"m"`.
        unit: String,
        /// Minimum corner, m.
        min_m: [f64; 3],
        /// Maximum corner, m.
        max_m: [f64; 3],
    },
    /// Roll, pitch, yaw in radians, each within `[min, max]`.
    Orientation {
        /// Always `"rad"`.
        unit: String,
        /// Lower bound of each angle, rad.
        min_rad: f64,
        /// Upper bound of each angle, rad.
        max_rad: f64,
    },
    /// One of a few labelled options.
    Choice {
        /// The options, in display order.
        options: Vec<ChoiceOption>,
    },
    /// The id of an object in the scene (the options are the scene's objects).
    ObjectId,
    /// The id of one of the robot's named poses.
    PoseId {
        /// The known poses (filled in by the backend that has them).
        options: Vec<ChoiceOption>,
    },
}

/// One parameter of a skill.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ParamSchema {
    /// The parameter's key in a command.
    pub name: String,
    /// What the participant reads.
    pub label: String,
    /// Type, unit, range or options.
    pub kind: ParamKind,
}

/// A skill's schema.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SkillSchema {
    /// The skill.
    pub skill: SkillName,
    /// The robot that runs it.
    pub robot: RobotKind,
    /// Display name (the paper's).
    pub label: String,
    /// One sentence on what it does.
    pub description: String,
    /// Its parameters, in the order they are asked for.
    pub params: Vec<ParamSchema>,
}

fn choice(options: &[(&str, &str)]) -> ParamKind {
    ParamKind::Choice {
        options: options
            .iter()
            .map(|(value, label)| ChoiceOption {
                value: (*value).into(),
                label: (*label).into(),
            })
            .collect(),
    }
}

fn param(name: &str, label: &str, kind: ParamKind) -> ParamSchema {
    ParamSchema {
        name: name.into(),
        label: label.into(),
        kind,
    }
}

fn position(ws: &Workspace) -> ParamKind {
    ParamKind::Position {
        unit: "m".into(),
        min_m: ws.min_m,
        max_m: ws.max_m,
    }
}

/// The schema of one skill; `ws` bounds the Franka's positions, `pose_ids` are Tiago's poses.
pub fn schema(skill: SkillName, ws: &Workspace, pose_ids: &[String]) -> SkillSchema {
    let pos = || param("position_m", "Position", position(ws));
    let (label, description, params) = match skill {
        SkillName::Reaching => (
            "Reaching",
            "Move the gripper to a position and orientation.",
            vec![
                pos(),
                param(
                    "rpy_rad",
                    "Orientation",
                    ParamKind::Orientation {
                        unit: "rad".into(),
                        min_rad: -std::f64::consts::PI,
                        max_rad: std::f64::consts::PI,
                    },
                ),
            ],
        ),
        SkillName::Picking => (
            "Picking",
            "Grasp what is at a position and lift it.",
            vec![
                pos(),
                param(
                    "orientation",
                    "Gripper orientation",
                    choice(&[
                        ("top_down", "From above"),
                        ("top_down_turned", "From above, turned 90°"),
                        ("top_down_diagonal", "From above, turned 45°"),
                        ("side", "From the side"),
                    ]),
                ),
            ],
        ),
        SkillName::Placing => (
            "Placing",
            "Put the held object down at a position.",
            vec![
                pos(),
                param(
                    "orientation",
                    "Orientation",
                    choice(&[
                        ("as_held", "As held"),
                        ("turn_left", "Turned left 90°"),
                        ("turn_right", "Turned right 90°"),
                    ]),
                ),
            ],
        ),
        SkillName::Pushing => (
            "Pushing",
            "Push from a start position along an axis.",
            vec![
                param("start_m", "Start", position(ws)),
                param(
                    "axis",
                    "Direction",
                    choice(&[("forward", "Forward"), ("left", "Left"), ("right", "Right")]),
                ),
            ],
        ),
        SkillName::Wiping => (
            "Wiping",
            "Wipe the surface around a position.",
            vec![param("start_m", "Start", position(ws))],
        ),
        SkillName::Drawing => (
            "Drawing",
            "Draw a cross at a position with the held pen.",
            vec![pos()],
        ),
        SkillName::Pouring => (
            "Pouring",
            "Tilt the held container over a position.",
            vec![
                pos(),
                param(
                    "orientation",
                    "Pour towards",
                    choice(&[("left", "Left"), ("right", "Right"), ("forward", "Forward")]),
                ),
            ],
        ),
        SkillName::Pulling => (
            "Pulling",
            "Grasp at a position and pull.",
            vec![
                pos(),
                param(
                    "orientation",
                    "Gripper orientation",
                    choice(&[("top_down", "From above"), ("side", "From the side")]),
                ),
                param(
                    "direction",
                    "Direction",
                    choice(&[("towards", "Towards the robot"), ("up", "Up")]),
                ),
            ],
        ),
        SkillName::Grating => (
            "Grating",
            "Rub the held grater over a position.",
            vec![pos()],
        ),
        SkillName::Navigating => (
            "Navigating",
            "Drive to a named place.",
            vec![param(
                "pose_id",
                "Place",
                ParamKind::PoseId {
                    options: pose_ids
                        .iter()
                        .map(|p| ChoiceOption {
                            value: p.clone(),
                            label: p.replace('_', " "),
                        })
                        .collect(),
                },
            )],
        ),
        SkillName::PickingById => (
            "Picking",
            "Grasp an object.",
            vec![param("object_id", "Object", ParamKind::ObjectId)],
        ),
        SkillName::PlacingById => (
            "Placing",
            "Put the held object on another object.",
            vec![param("object_id", "On", ParamKind::ObjectId)],
        ),
        SkillName::PouringById => (
            "Pouring",
            "Pour the held container into another.",
            vec![param("object_id", "Into", ParamKind::ObjectId)],
        ),
        SkillName::Dropping => (
            "Dropping",
            "Drop the held object by another object.",
            vec![param("object_id", "By", ParamKind::ObjectId)],
        ),
    };
    SkillSchema {
        skill,
        robot: skill.robot(),
        label: label.into(),
        description: description.into(),
        params,
    }
}

/// Every skill's schema for one robot.
pub fn schemas(robot: RobotKind, ws: &Workspace, pose_ids: &[String]) -> Vec<SkillSchema> {
    SkillName::ALL
        .iter()
        .filter(|s| s.robot() == robot)
        .map(|s| schema(*s, ws, pose_ids))
        .collect()
}

/// A parameter value as the UI sends it: a vector of numbers or a string (option or id).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum ParamValue {
    /// Numbers (a position or angles).
    Numbers(Vec<f64>),
    /// An option value or an id.
    Text(String),
}

/// An untyped request (skill + named values) as a UI builds it from a schema.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SkillRequest {
    /// The skill.
    pub skill: SkillName,
    /// Values by parameter name.
    pub params: BTreeMap<String, ParamValue>,
}

impl SkillRequest {
    /// Checks the values against the skill's schema and builds the typed command. Errors name
    /// the skill, the parameter and the value.
    pub fn to_command(&self, ws: &Workspace) -> Result<SkillCommand, SkillError> {
        let skill = self.skill;
        let sch = schema(skill, ws, &[]);
        for key in self.params.keys() {
            if !sch.params.iter().any(|p| &p.name == key) {
                return Err(SkillError::UnknownParameter {
                    skill,
                    parameter: key.clone(),
                });
            }
        }
        let get = |name: &str| {
            self.params
                .get(name)
                .ok_or_else(|| SkillError::MissingParameter {
                    skill,
                    parameter: name.into(),
                })
        };
        let vec3 = |name: &str| -> Result<[f64; 3], SkillError> {
            match get(name)? {
                ParamValue::Numbers(v) if v.len() == 3 => Ok([v[0], v[1], v[2]]),
                other => Err(SkillError::WrongType {
                    skill,
                    parameter: name.into(),
                    expected: "3 numbers".into(),
                    value: format!("{other:?}"),
                }),
            }
        };
        let text = |name: &str| -> Result<String, SkillError> {
            match get(name)? {
                ParamValue::Text(s) => Ok(s.clone()),
                other => Err(SkillError::WrongType {
                    skill,
                    parameter: name.into(),
                    expected: "a string".into(),
                    value: format!("{other:?}"),
                }),
            }
        };
        let pick = |name: &str| -> Result<String, SkillError> {
            let v = text(name)?;
            let options: Vec<String> = sch
                .params
                .iter()
                .find(|p| p.name == name)
                .and_then(|p| match &p.kind {
                    ParamKind::Choice { options } => {
                        Some(options.iter().map(|o| o.value.clone()).collect())
                    }
                    _ => None,
                })
                .unwrap_or_default();
            if options.contains(&v) {
                Ok(v)
            } else {
                Err(SkillError::UnknownOption {
                    skill,
                    parameter: name.into(),
                    value: v,
                    options,
                })
            }
        };
        // Options are checked against the schema above, so these parses cannot fail; the
        // fallback keeps them panic-free anyway.
        fn parse<T: serde::de::DeserializeOwned>(
            skill: SkillName,
            name: &str,
            v: String,
        ) -> Result<T, SkillError> {
            serde_json::from_value(serde_json::Value::String(v.clone())).map_err(|_| {
                SkillError::UnknownOption {
                    skill,
                    parameter: name.into(),
                    value: v,
                    options: Vec::new(),
                }
            })
        }
        let cmd = match skill {
            SkillName::Reaching => SkillCommand::Reaching {
                position_m: vec3("position_m")?,
                rpy_rad: vec3("rpy_rad")?,
            },
            SkillName::Picking => SkillCommand::Picking {
                position_m: vec3("position_m")?,
                orientation: parse(skill, "orientation", pick("orientation")?)?,
            },
            SkillName::Placing => SkillCommand::Placing {
                position_m: vec3("position_m")?,
                orientation: parse(skill, "orientation", pick("orientation")?)?,
            },
            SkillName::Pushing => SkillCommand::Pushing {
                start_m: vec3("start_m")?,
                axis: parse(skill, "axis", pick("axis")?)?,
            },
            SkillName::Wiping => SkillCommand::Wiping {
                start_m: vec3("start_m")?,
            },
            SkillName::Drawing => SkillCommand::Drawing {
                position_m: vec3("position_m")?,
            },
            SkillName::Pouring => SkillCommand::Pouring {
                position_m: vec3("position_m")?,
                orientation: parse(skill, "orientation", pick("orientation")?)?,
            },
            SkillName::Pulling => SkillCommand::Pulling {
                position_m: vec3("position_m")?,
                orientation: parse(skill, "orientation", pick("orientation")?)?,
                direction: parse(skill, "direction", pick("direction")?)?,
            },
            SkillName::Grating => SkillCommand::Grating {
                position_m: vec3("position_m")?,
            },
            SkillName::Navigating => SkillCommand::Navigating {
                pose_id: text("pose_id")?,
            },
            SkillName::PickingById => SkillCommand::PickingById {
                object_id: text("object_id")?,
            },
            SkillName::PlacingById => SkillCommand::PlacingById {
                object_id: text("object_id")?,
            },
            SkillName::PouringById => SkillCommand::PouringById {
                object_id: text("object_id")?,
            },
            SkillName::Dropping => SkillCommand::Dropping {
                object_id: text("object_id")?,
            },
        };
        if skill.robot() == RobotKind::Franka {
            cmd.check_params(ws)?;
        }
        Ok(cmd)
    }
}
