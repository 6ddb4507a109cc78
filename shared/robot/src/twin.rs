//! A real robot with a simulator twin as its world model.
//!
//! A lab's robot (through ROS) runs the skills but reports only its joints, the skill's progress
//! and what it holds; the session also needs where every object is (for the scene it shows, the
//! skills each object affords, and the task's BDDL goal). [`Twinned`] sends each command to the
//! robot and mirrors it on a simulator of the same scene: the twin starts a command first (its
//! refusal, e.g. an unreachable waypoint, refuses the command before anything reaches the
//! robot), keeps pace with the robot while it runs, finishes when the robot reports done, and
//! stops when the robot stops. What the robot reports and the twin disagree on is kept as a
//! [`Divergence`] for the session to show; the robot's report always wins for the skill status.

use std::sync::{Arc, Mutex, MutexGuard, PoisonError};

use crate::SkillError;
use crate::backend::{RobotBackend, RobotState, SkillStatus};
use crate::skills::RobotKind;
use crate::skills::{SkillCommand, SkillSchema};

/// Simulated time the twin may take to finish a skill the robot reported done, s.
const FINISH_LIMIT_S: f64 = 120.0;
/// The twin's step while finishing or settling, s.
const STEP_S: f64 = 0.05;

/// Where the twin no longer matches what the robot reported.
#[derive(Debug, Clone, PartialEq)]
pub struct Divergence {
    /// The robot's time when it was seen, s.
    pub time_s: f64,
    /// What differs.
    pub what: String,
}

/// A twin that cannot mirror the robot.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TwinError {
    /// The simulator is of another robot.
    #[error("a {twin:?} simulator cannot be the twin of a {robot:?}")]
    WrongRobot {
        /// The robot.
        robot: RobotKind,
        /// The twin's robot.
        twin: RobotKind,
    },
}

/// The shared handle of a twin: the session's camera renders the same simulator.
pub type World = Arc<Mutex<dyn RobotBackend + Send>>;

/// `robot` executing, `world` (a simulator of the same scene) tracking what it does.
pub struct Twinned<R> {
    robot: R,
    world: World,
    divergences: Vec<Divergence>,
}

impl<R: std::fmt::Debug> std::fmt::Debug for Twinned<R> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Twinned")
            .field("robot", &self.robot)
            .field("divergences", &self.divergences)
            .finish_non_exhaustive()
    }
}

fn lock(world: &World) -> MutexGuard<'_, dyn RobotBackend + Send + 'static> {
    // The simulator is consistent between steps; a panic elsewhere must not stop the session
    // from reading it.
    world.lock().unwrap_or_else(PoisonError::into_inner)
}

impl<R: RobotBackend> Twinned<R> {
    /// `robot` mirrored on `world`. Refuses a twin of another robot kind.
    pub fn new(robot: R, world: World) -> Result<Self, TwinError> {
        let twin = lock(&world).robot();
        if twin != robot.robot() {
            return Err(TwinError::WrongRobot {
                robot: robot.robot(),
                twin,
            });
        }
        Ok(Twinned {
            robot,
            world,
            divergences: Vec::new(),
        })
    }

    /// The robot itself.
    pub fn robot(&self) -> &R {
        &self.robot
    }

    /// The twin.
    pub fn world(&self) -> &World {
        &self.world
    }

    /// Every disagreement seen so far, oldest first.
    pub fn divergences(&self) -> &[Divergence] {
        &self.divergences
    }

    /// Takes the disagreements seen since the last call.
    pub fn take_divergences(&mut self) -> Vec<Divergence> {
        std::mem::take(&mut self.divergences)
    }

    fn diverged(&mut self, what: String) {
        let time_s = self.robot.state().time_s;
        self.divergences.push(Divergence { time_s, what });
    }

    /// Steps the twin until its skill ends (or `limit_s` of its time): the robot's word that
    /// the skill is over.
    fn settle(world: &mut (dyn RobotBackend + Send), limit_s: f64) -> SkillStatus {
        let mut status = world.advance(0.0);
        let mut t_s = 0.0;
        while status.is_running() && t_s < limit_s {
            status = world.advance(STEP_S);
            t_s += STEP_S;
        }
        status
    }
}

impl<R: RobotBackend> RobotBackend for Twinned<R> {
    fn robot(&self) -> RobotKind {
        self.robot.robot()
    }

    fn skill_schemas(&self) -> Vec<SkillSchema> {
        self.robot.skill_schemas()
    }

    fn start_skill(&mut self, command: &SkillCommand) -> Result<(), SkillError> {
        let mut world = lock(&self.world);
        world.start_skill(command)?;
        if let Err(e) = self.robot.start_skill(command) {
            // The twin has not stepped yet: stopping it leaves the scene as it was.
            world.interrupt();
            Self::settle(&mut *world, 1.0);
            return Err(e);
        }
        Ok(())
    }

    /// Advances the robot (a real one blocks for up to `duration_s` of real time) and the twin
    /// by the same time; when the robot's skill ended, the twin ends it the same way.
    fn advance(&mut self, duration_s: f64) -> SkillStatus {
        let status = self.robot.advance(duration_s);
        let world = Arc::clone(&self.world);
        let mut world = lock(&world);
        let mirrored = match &status {
            SkillStatus::Running { .. } | SkillStatus::Idle => world.advance(duration_s),
            SkillStatus::Done { .. } => Self::settle(&mut *world, FINISH_LIMIT_S),
            SkillStatus::Interrupted { .. } => {
                if world.state().skill.is_running() {
                    world.interrupt();
                }
                Self::settle(&mut *world, 1.0)
            }
        };
        let twin_held = world.state().held_object;
        drop(world);
        match (&status, &mirrored) {
            (SkillStatus::Done { skill, held_object }, SkillStatus::Done { .. })
                if held_object.is_some() && *held_object != twin_held =>
            {
                self.diverged(format!(
                    "after {skill:?} the robot holds {held_object:?}, the twin {twin_held:?}"
                ));
            }
            // A robot that does not say what it holds agrees with its twin.
            (SkillStatus::Done { .. }, SkillStatus::Done { .. }) => {}
            (SkillStatus::Done { skill, .. }, other) => self.diverged(format!(
                "the robot finished {skill:?}; the twin did not ({other:?})"
            )),
            _ => {}
        }
        status
    }

    fn interrupt(&mut self) {
        self.robot.interrupt();
        lock(&self.world).interrupt();
    }

    /// The twin's scene and poses with the robot's own skill status, time and (when it reports
    /// them) joints and gripper opening.
    fn state(&self) -> RobotState {
        let robot = self.robot.state();
        let mut state = lock(&self.world).state();
        state.skill = robot.skill;
        state.time_s = robot.time_s;
        if !robot.joints.is_empty() {
            state.joints = robot.joints;
            state.gripper_opening_m = robot.gripper_opening_m;
        }
        state
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]

    use super::*;
    use crate::scene::{ObjectSpec, SceneSpec, Shape};
    use crate::skills::PickOrientation;
    use crate::{FrankaSim, Pose};

    fn scene() -> SceneSpec {
        let cube = ObjectSpec::new(
            "cube",
            "cube.n.05",
            Shape::Box { size_m: [0.04; 3] },
            Pose::at([0.5, -0.1, 0.02]),
            0.05,
        );
        SceneSpec {
            objects: vec![cube],
            ..Default::default()
        }
    }

    fn twinned() -> Twinned<FrankaSim> {
        let robot = FrankaSim::new(&scene()).unwrap();
        let world: World = Arc::new(Mutex::new(FrankaSim::new(&scene()).unwrap()));
        Twinned::new(robot, world).unwrap()
    }

    fn cube_z(state: &RobotState) -> f64 {
        let cube = state.objects.iter().find(|o| o.id == "cube").unwrap();
        cube.pose.position_m[2]
    }

    fn pick(position_m: [f64; 3]) -> SkillCommand {
        SkillCommand::Picking {
            position_m,
            orientation: PickOrientation::TopDown,
        }
    }

    #[test]
    fn the_twin_picks_what_the_robot_picks() {
        let mut t = twinned();
        let before = cube_z(&t.state());
        let status = t.run_skill(&pick([0.5, -0.1, 0.02]), 30.0).unwrap();
        assert!(matches!(status, SkillStatus::Done { .. }), "{status:?}");
        let state = t.state();
        assert_eq!(state.held_object.as_deref(), Some("cube"));
        assert!(cube_z(&state) > before + 0.05, "lifted in the twin");
        assert!(t.divergences().is_empty(), "{:?}", t.divergences());
    }

    #[test]
    fn a_refusal_by_the_twin_sends_nothing_to_the_robot() {
        let mut t = twinned();
        // Inside the workspace box, out of the arm's reach: the twin's IK refuses it.
        assert!(t.start_skill(&pick([0.84, 0.59, 0.02])).is_err());
        assert_eq!(t.robot().state().skill, SkillStatus::Idle);
    }

    #[test]
    fn a_stopped_robot_stops_the_twin() {
        let mut t = twinned();
        t.start_skill(&pick([0.5, -0.1, 0.02])).unwrap();
        t.advance(0.5);
        t.interrupt();
        let status = t.advance(0.1);
        assert!(
            matches!(status, SkillStatus::Interrupted { .. }),
            "{status:?}"
        );
        assert!(!lock(t.world()).state().skill.is_running());
        assert!(t.state().held_object.is_none());
    }

    #[test]
    fn the_robot_finishing_first_finishes_the_twin() {
        // The robot runs the whole pick while the twin is only started: its "done" ends the
        // twin's pick too, holding the same cube.
        let mut t = twinned();
        t.start_skill(&pick([0.5, -0.1, 0.02])).unwrap();
        let mut s = t.robot.advance(0.0);
        while s.is_running() {
            s = t.robot.advance(0.1);
        }
        let status = t.advance(0.0);
        assert!(matches!(status, SkillStatus::Done { .. }), "{status:?}");
        assert_eq!(lock(t.world()).state().held_object.as_deref(), Some("cube"));
        assert!(t.divergences().is_empty(), "{:?}", t.divergences());
    }

    #[test]
    fn a_twin_of_another_robot_is_refused() {
        let robot = FrankaSim::new(&scene()).unwrap();
        let tiago = crate::TiagoSim::new(&scene(), crate::tiago::TiagoConfig::default()).unwrap();
        let world: World = Arc::new(Mutex::new(tiago));
        let err = Twinned::new(robot, world).unwrap_err();
        assert_eq!(
            err.to_string(),
            "a Tiago simulator cannot be the twin of a Franka"
        );
    }
}
