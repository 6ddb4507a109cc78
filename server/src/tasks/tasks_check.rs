//! `noir tasks check`: every task in `config/tasks` is a BDDL problem `<Name>.bddl` beside a
//! scene and reference solution `<Name>.toml`. The scene is loaded into the Franka simulator,
//! the solution's skills run one after another, and the BDDL goal is evaluated on the world
//! afterwards (from poses and geometric conditions, `noir_robot::goals`).
//!
//! Everything is checked before anything runs: the BDDL parses, the TOML parses, every BDDL
//! object is in the scene (except the table and the robot) and every scene object is declared.

use std::path::{Path, PathBuf};

use noir_bddl::Problem;
use noir_robot::backend::{RobotBackend, SkillStatus};
use noir_robot::goals::{self, AGENT_ID, TABLE_ID, WorldSnapshot};
use noir_robot::scene::{ObjectSpec, SceneSpec, TableSpec};
use noir_robot::tiago::{NamedPose, TiagoConfig};
use noir_robot::{FrankaSim, SkillCommand, TiagoSim};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Longest a single skill may run, s of simulated time (the slowest, pouring, takes ~6 s).
pub const SKILL_TIMEOUT_S: f64 = 30.0;

/// The TOML half of a task: the scene and the reference solution.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskFile {
    /// Which robot runs it.
    #[serde(default)]
    pub robot: TaskRobot,
    /// Tiago only: the named base poses it can drive to.
    #[serde(default)]
    pub poses: Vec<NamedPose>,
    /// Tiago only: where its base starts, `[x_m, y_m, yaw_rad]`.
    #[serde(default)]
    pub start: [f64; 3],
    /// The table (the default one when absent).
    #[serde(default)]
    pub table: TableSpec,
    /// The objects; each id is a BDDL object name (`mug.n.04_1`).
    pub objects: Vec<ObjectSpec>,
    /// The reference solution, in order (`skill = "picking"`, then the skill's parameters).
    pub solution: Vec<SkillCommand>,
}

/// The robot a task is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TaskRobot {
    /// The Franka Panda on the table (rapier3d physics).
    #[default]
    Franka,
    /// The kinematic Tiago on the floor.
    Tiago,
}

/// A loaded, checked task.
#[derive(Debug, Clone, PartialEq)]
pub struct Task {
    /// The file stem, e.g. `WipeSpill`.
    pub name: String,
    /// The BDDL problem.
    pub problem: Problem,
    /// The scene.
    pub scene: SceneSpec,
    /// Which robot, and for Tiago its poses and start.
    pub robot: TaskRobot,
    /// Tiago's named poses.
    pub poses: Vec<NamedPose>,
    /// Tiago's start, `[x_m, y_m, yaw_rad]`.
    pub start: [f64; 3],
    /// The reference solution.
    pub solution: Vec<SkillCommand>,
}

/// The outcome of one task.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TaskResult {
    /// The task's name.
    pub task: String,
    /// Whether the BDDL goal holds after the solution ran.
    pub solved: bool,
    /// Skills run.
    pub steps: usize,
    /// Simulated time the solution took, s.
    pub sim_time_s: f64,
    /// Only when unsolved: every ground goal atom with its value (`(filled cup.n.01_1) = false`);
    /// under a `not` the culprit is one that is true.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub failed_atoms: Option<Vec<String>>,
}

/// Why a task could not be loaded or run.
#[derive(Debug, Error)]
pub enum TaskError {
    /// A file could not be read.
    #[error("cannot read {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    /// The BDDL file did not parse.
    #[error("{0}")]
    Bddl(#[from] noir_bddl::ParseError),
    /// The TOML file did not parse (its message names line and column).
    #[error("{file}: {message}")]
    Toml { file: String, message: String },
    /// A task has a BDDL file but no TOML file (or the reverse).
    #[error("task {task}: {missing} is missing")]
    Missing { task: String, missing: PathBuf },
    /// The BDDL names an object the scene does not have.
    #[error("{file}:{line}:{column}: object {name} is not in the task's scene")]
    UnknownObject {
        file: String,
        line: usize,
        column: usize,
        name: String,
    },
    /// The scene has an object the BDDL does not declare.
    #[error("{file}: scene object {id} is not declared in the BDDL :objects")]
    Undeclared { file: String, id: String },
    /// The scene is unusable.
    #[error("{file}: {message}")]
    Scene { file: String, message: String },
    /// A solution step was refused.
    #[error("task {task}, step {step} ({command}): {message}")]
    Step {
        task: String,
        step: usize,
        command: String,
        message: String,
    },
    /// The goal cannot be evaluated on the simulator.
    #[error("task {task}: {source}")]
    Goal {
        task: String,
        source: goals::GoalError,
    },
}

fn read(path: &Path) -> Result<String, TaskError> {
    std::fs::read_to_string(path).map_err(|e| TaskError::Read {
        path: path.to_owned(),
        source: e,
    })
}

/// The 1-based line and column of the first whole-word occurrence of `name` in `text`.
fn locate(text: &str, name: &str) -> (usize, usize) {
    let is_word = |c: char| c.is_alphanumeric() || "._-?".contains(c);
    for (i, line) in text.lines().enumerate() {
        let mut from = 0;
        while let Some(k) = line[from..].find(name) {
            let start = from + k;
            let end = start + name.len();
            let before_ok = line[..start]
                .chars()
                .next_back()
                .is_none_or(|c| !is_word(c) || c == '?');
            let after_ok = line[end..].chars().next().is_none_or(|c| !is_word(c));
            if before_ok && after_ok {
                return (i + 1, line[..start].chars().count() + 1);
            }
            from = end;
        }
    }
    (1, 1)
}

/// Loads `<dir>/<name>.bddl` and `<dir>/<name>.toml` and checks that they agree.
pub fn load_task(dir: &Path, name: &str) -> Result<Task, TaskError> {
    let bddl_path = dir.join(format!("{name}.bddl"));
    let toml_path = dir.join(format!("{name}.toml"));
    for (path, _) in [(&bddl_path, ()), (&toml_path, ())] {
        if !path.is_file() {
            return Err(TaskError::Missing {
                task: name.into(),
                missing: path.clone(),
            });
        }
    }
    let bddl_file = bddl_path.display().to_string();
    let toml_file = toml_path.display().to_string();
    let bddl_text = read(&bddl_path)?;
    let problem = noir_bddl::parse_problem(&bddl_file, &bddl_text)?;
    let file: TaskFile = toml::from_str(&read(&toml_path)?).map_err(|e| TaskError::Toml {
        file: toml_file.clone(),
        message: e.to_string(),
    })?;
    let scene = SceneSpec {
        table: file.table,
        objects: file.objects,
    };
    scene.validate().map_err(|e| TaskError::Scene {
        file: toml_file.clone(),
        message: e.to_string(),
    })?;
    for decl in &problem.objects {
        let known = decl.name == TABLE_ID
            || decl.name == AGENT_ID
            || scene.objects.iter().any(|o| o.id == decl.name);
        if !known {
            let (line, column) = locate(&bddl_text, &decl.name);
            return Err(TaskError::UnknownObject {
                file: bddl_file,
                line,
                column,
                name: decl.name.clone(),
            });
        }
    }
    if let Some(o) = scene
        .objects
        .iter()
        .find(|o| !problem.objects.iter().any(|d| d.name == o.id))
    {
        return Err(TaskError::Undeclared {
            file: toml_file,
            id: o.id.clone(),
        });
    }
    Ok(Task {
        name: name.into(),
        problem,
        scene,
        robot: file.robot,
        poses: file.poses,
        start: file.start,
        solution: file.solution,
    })
}

/// Loads every task in the folder (each `*.bddl` with its `.toml`), sorted by name. Any bad
/// task stops the load, so nothing runs.
pub fn load_tasks(dir: &Path) -> Result<Vec<Task>, TaskError> {
    let entries = std::fs::read_dir(dir).map_err(|e| TaskError::Read {
        path: dir.to_owned(),
        source: e,
    })?;
    let mut names = Vec::new();
    for entry in entries {
        let path = entry
            .map_err(|e| TaskError::Read {
                path: dir.to_owned(),
                source: e,
            })?
            .path();
        let ext = path.extension().and_then(|e| e.to_str());
        if let (Some("bddl" | "toml"), Some(stem)) =
            (ext, path.file_stem().and_then(|s| s.to_str()))
        {
            names.push(stem.to_string());
        }
    }
    names.sort();
    names.dedup();
    names.iter().map(|n| load_task(dir, n)).collect()
}

/// The world the goal is evaluated on.
pub fn snapshot(robot: &dyn RobotBackend, table: TableSpec) -> WorldSnapshot {
    let state = robot.state();
    WorldSnapshot {
        table,
        objects: state.objects,
        held_object: state.held_object,
    }
}

/// The task's robot on its scene, as the simulator builds it: the Franka's physics or the
/// kinematic Tiago at its start pose.
pub fn simulator(task: &Task) -> Result<Box<dyn RobotBackend + Send>, TaskError> {
    let scene_error = |e: noir_robot::LoadError| TaskError::Scene {
        file: task.name.clone(),
        message: e.to_string(),
    };
    Ok(match task.robot {
        TaskRobot::Franka => Box::new(FrankaSim::new(&task.scene).map_err(scene_error)?),
        TaskRobot::Tiago => {
            let cfg = TiagoConfig {
                poses: task.poses.clone(),
                start: task.start,
                ..TiagoConfig::default()
            };
            Box::new(TiagoSim::new(&task.scene, cfg).map_err(scene_error)?)
        }
    })
}

/// Runs `solution` (the task's own, or another to show it fails) on a fresh scene and
/// evaluates the goal. A refused step is an error; a step that does not finish ends the run
/// and the goal is evaluated as it stands.
pub fn run_task(task: &Task, solution: &[SkillCommand]) -> Result<TaskResult, TaskError> {
    let mut robot = simulator(task)?;
    let mut steps = 0;
    for (i, command) in solution.iter().enumerate() {
        let status = robot
            .run_skill(command, SKILL_TIMEOUT_S)
            .map_err(|e| TaskError::Step {
                task: task.name.clone(),
                step: i + 1,
                command: format!("{command:?}"),
                message: e.to_string(),
            })?;
        steps += 1;
        if !matches!(status, SkillStatus::Done { .. }) {
            break;
        }
    }
    let report = goals::evaluate(&task.problem, &snapshot(robot.as_ref(), task.scene.table))
        .map_err(|e| TaskError::Goal {
            task: task.name.clone(),
            source: e,
        })?;
    let failed: Vec<String> = report
        .atoms
        .iter()
        .map(|(a, holds)| format!("{a} = {holds}"))
        .collect();
    Ok(TaskResult {
        task: task.name.clone(),
        solved: report.satisfied,
        steps,
        sim_time_s: robot.state().time_s,
        failed_atoms: (!report.satisfied).then_some(failed),
    })
}

/// Loads every task in `dir` and runs each reference solution.
pub fn check_dir(dir: &Path) -> Result<Vec<TaskResult>, TaskError> {
    load_tasks(dir)?
        .iter()
        .map(|t| run_task(t, &t.solution))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_located_as_whole_words() {
        let text = "(define\n  (:objects cup.n.01_10 cup.n.01_1 - cup.n.01)";
        assert_eq!(locate(text, "cup.n.01_1"), (2, 25));
    }
}
