//! The simulated participant's intent: what a person solving the task would attend, imagine
//! and clench at each moment, following the task's reference solution. It acts only through
//! the simulator's intent ([`crate::live::Live::set_sim_intent`]), so everything downstream
//! (the page's flicker, the EEG, the decoders) is the real path.

use noir_protocol::stimulus::MiCue;
use noir_robot::skills::Workspace;
use noir_robot::tiago::NamedPose;
use noir_robot::{RobotState, SkillCommand};
use noir_session::{ParamValue, Proposal};

use super::catalog;
use crate::acquisition::frames::TargetRef;
use crate::acquisition::sim::{Imagery, Intent, LiveIntent};

/// The imagery of an MI cue (rest: none).
pub fn imagery_of(cue: MiCue) -> Option<Imagery> {
    match cue {
        MiCue::Left => Some(Imagery::LeftHand),
        MiCue::Right => Some(Imagery::RightHand),
        MiCue::Legs => Some(Imagery::Feet),
        MiCue::Rest => None,
    }
}

/// Intent that looks at scene object `scene_index` while it flickers.
pub fn looking_at(scene_index: u32) -> LiveIntent {
    LiveIntent {
        intent: Intent::default(),
        look_at_target: Some(TargetRef::Object(scene_index)),
    }
}

/// Intent that imagines `cue`.
pub fn imagining(cue: MiCue) -> LiveIntent {
    LiveIntent {
        intent: Intent {
            imagine: imagery_of(cue),
            ..Intent::default()
        },
        look_at_target: None,
    }
}

/// Intent that clenches (or rests, `false`).
pub fn clenching(clench: bool) -> LiveIntent {
    LiveIntent {
        intent: Intent {
            clench,
            ..Intent::default()
        },
        look_at_target: None,
    }
}

/// The simulated participant at one cursor step along an axis: the hand that moves the cursor
/// toward `wanted` (right hand: larger), or `None` to clench (within `tolerance` of it).
pub fn axis_cue(now: f64, wanted: f64, tolerance: f64) -> Option<MiCue> {
    if (wanted - now).abs() <= tolerance {
        None
    } else if wanted > now {
        Some(MiCue::Right)
    } else {
        Some(MiCue::Left)
    }
}

/// The simulated participant at one planar cursor step (image fractions, y down): the class
/// whose direction (`noir_stimulus::cursor::plane_direction`) closes the larger of the two
/// gaps to `wanted`, or `None` to clench (both within `tolerance`). One class at a time: a
/// person imagines one movement, so a diagonal is walked as a staircase.
pub fn plane_cue(now: [f64; 2], wanted: [f64; 2], tolerance: f64) -> Option<MiCue> {
    let (gx, gy) = (wanted[0] - now[0], wanted[1] - now[1]);
    if gx.abs() <= tolerance && gy.abs() <= tolerance {
        None
    } else if gx.abs() >= gy.abs() {
        axis_cue(now[0], wanted[0], tolerance)
    } else if gy > 0.0 {
        Some(MiCue::Legs)
    } else {
        Some(MiCue::Rest)
    }
}

/// What the participant wants for the current step.
#[derive(Debug, Clone, PartialEq)]
pub struct Want {
    pub object_id: String,
    pub skill: String,
    pub values: Vec<(String, ParamValue)>,
}

/// A participant who solves the task by its reference solution, one step per executed skill.
#[derive(Debug, Clone)]
pub struct Script {
    pub solution: Vec<SkillCommand>,
    /// Tiago's named poses (a drive's object is the one its pose is nearest to).
    pub poses: Vec<NamedPose>,
    /// Objects to look at first by mistake (the reject-and-retry path): the first "what" looks
    /// at this object instead, then corrects itself by clenching.
    pub first_look_wrong: Option<String>,
    /// Clench this many seconds into executing step `.0` (the interrupt path).
    pub clench_during: Option<(usize, f64)>,
}

impl Script {
    pub fn new(solution: Vec<SkillCommand>) -> Self {
        Self {
            solution,
            poses: Vec::new(),
            first_look_wrong: None,
            clench_during: None,
        }
    }

    /// What the participant wants at step `step`, given the robot and scene now.
    pub fn want(&self, step: usize, state: &RobotState) -> Option<Want> {
        let command = self.solution.get(step)?;
        Some(Want {
            object_id: catalog::object_of(command, state, &self.poses)?,
            skill: command.skill().as_str().to_owned(),
            values: catalog::values_of(command, &Workspace::FRANKA),
        })
    }

    /// Whether the participant accepts `proposal` (and so does not clench).
    pub fn accepts(want: &Want, proposal: &Proposal, position_tolerance_m: f64) -> bool {
        match proposal {
            Proposal::Object { object_id } => *object_id == want.object_id,
            Proposal::Skill { skill } => *skill == want.skill,
            Proposal::Suggestion { object_id, skill } => {
                *object_id == want.object_id && *skill == want.skill
            }
            Proposal::Param { name, value } => {
                let wanted = want.values.iter().find(|(n, _)| n == name).map(|(_, v)| v);
                match (wanted, value) {
                    (Some(ParamValue::Position(a)), ParamValue::Position(b)) => {
                        let d = (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f64>().sqrt();
                        d <= position_tolerance_m
                    }
                    (Some(a), b) => a == b,
                    // A parameter the script does not know: nothing to object to.
                    (None, _) => true,
                }
            }
        }
    }
}
