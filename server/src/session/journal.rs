//! The session's journal: one JSON line per completed skill, flushed as it happens, so a server
//! that is killed and restarted resumes the task at the last completed step. The simulator is
//! deterministic, so running the journal's commands again on the task's fresh scene brings the
//! world back to where it was.

use std::io::Write as _;
use std::path::{Path, PathBuf};

use noir_robot::SkillCommand;
use noir_robot::backend::{RobotBackend, SkillStatus};
use serde::{Deserialize, Serialize};

/// One line of the journal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "entry", rename_all = "snake_case")]
pub enum Entry {
    /// A skill ran to its end.
    Completed {
        step: usize,
        object_id: String,
        command: SkillCommand,
        t_server_us: i64,
        server_run_id: String,
    },
    /// A skill was halted before its end (a clench, a stop, a loss, its time limit): not run
    /// again on a resume, kept so the record says what the robot was doing.
    Interrupted {
        step: usize,
        object_id: String,
        command: SkillCommand,
        /// How it ended ("interrupted", "timed out …").
        outcome: String,
        t_server_us: i64,
        server_run_id: String,
    },
    /// The goal holds: a later session of this task starts afresh.
    Done { t_server_us: i64 },
}

/// Why the journal could not be used.
#[derive(Debug, thiserror::Error)]
pub enum JournalError {
    #[error("{path}: {reason}")]
    Io { path: PathBuf, reason: String },
    #[error("{path}:{line}: {reason}")]
    Line {
        path: PathBuf,
        line: usize,
        reason: String,
    },
    #[error("{path}: step {step} ({command}) does not run again on the task's scene: {reason}")]
    Replay {
        path: PathBuf,
        step: usize,
        command: String,
        reason: String,
    },
}

/// The journal of one task in `dir`.
pub fn path_for(dir: &Path, task: &str) -> PathBuf {
    dir.join(format!("journal-{task}.jsonl"))
}

/// The completed steps of an unfinished session, oldest first (none when the file is missing
/// or the last session finished). A torn last line (the server killed while writing it) is
/// dropped; any other bad line is an error naming it.
pub fn read(path: &Path) -> Result<Vec<Entry>, JournalError> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => {
            return Err(JournalError::Io {
                path: path.to_owned(),
                reason: e.to_string(),
            });
        }
    };
    let lines: Vec<&str> = text.lines().collect();
    let mut entries = Vec::new();
    for (i, line) in lines.iter().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        match serde_json::from_str::<Entry>(line) {
            Ok(Entry::Done { .. }) => entries.clear(),
            Ok(e) => entries.push(e),
            Err(_) if i + 1 == lines.len() && !text.ends_with('\n') => break,
            Err(e) => {
                return Err(JournalError::Line {
                    path: path.to_owned(),
                    line: i + 1,
                    reason: e.to_string(),
                });
            }
        }
    }
    Ok(entries)
}

/// Append one entry and flush it to disk: the line goes out in one write, after a torn last
/// line (the server killed while writing it) has been cut off, so a new line never lands on a
/// torn one.
pub fn append(path: &Path, entry: &Entry) -> Result<(), JournalError> {
    use std::io::{Read as _, Seek as _, SeekFrom};
    let fail = |e: &dyn std::fmt::Display| JournalError::Io {
        path: path.to_owned(),
        reason: e.to_string(),
    };
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| fail(&e))?;
    }
    let mut file = std::fs::OpenOptions::new()
        .create(true)
        .read(true)
        .append(true)
        .open(path)
        .map_err(|e| fail(&e))?;
    let len = file.metadata().map_err(|e| fail(&e))?.len();
    if len > 0 {
        let mut last = [0u8; 1];
        file.seek(SeekFrom::Start(len - 1)).map_err(|e| fail(&e))?;
        file.read_exact(&mut last).map_err(|e| fail(&e))?;
        if last[0] != b'\n' {
            // Keep everything up to the last whole line.
            let mut text = Vec::new();
            file.seek(SeekFrom::Start(0)).map_err(|e| fail(&e))?;
            file.read_to_end(&mut text).map_err(|e| fail(&e))?;
            let keep = text.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
            file.set_len(keep as u64).map_err(|e| fail(&e))?;
            tracing::warn!(path = %path.display(), "journal: a torn last line was cut off");
        }
    }
    let mut line = serde_json::to_string(entry).map_err(|e| fail(&e))?;
    line.push('\n');
    file.write_all(line.as_bytes()).map_err(|e| fail(&e))?;
    file.sync_data().map_err(|e| fail(&e))
}

/// Longest one journalled skill may take when run again, s of simulated time.
const REPLAY_TIMEOUT_S: f64 = 30.0;

/// Run the journal's completed skills again on `sim` (the task's fresh scene), as fast as it
/// computes; the number of steps restored.
pub fn replay(
    path: &Path,
    sim: &mut dyn RobotBackend,
    entries: &[Entry],
) -> Result<usize, JournalError> {
    let mut n = 0;
    for entry in entries {
        let Entry::Completed { step, command, .. } = entry else {
            continue;
        };
        let fail = |reason: String| JournalError::Replay {
            path: path.to_owned(),
            step: *step,
            command: format!("{command:?}"),
            reason,
        };
        let status = sim
            .run_skill(command, REPLAY_TIMEOUT_S)
            .map_err(|e| fail(e.to_string()))?;
        if !matches!(status, SkillStatus::Done { .. }) {
            return Err(fail(format!("it ended {status:?}")));
        }
        n += 1;
    }
    Ok(n)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tasks::tasks_check::{Task, load_task};
    use noir_robot::FrankaSim;

    fn wipe_spill() -> Task {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/tasks");
        load_task(&dir, "WipeSpill").unwrap()
    }

    fn completed(step: usize, command: &SkillCommand) -> Entry {
        Entry::Completed {
            step,
            object_id: "x".into(),
            command: command.clone(),
            t_server_us: 1,
            server_run_id: "r".into(),
        }
    }

    #[test]
    fn a_restart_resumes_with_the_world_as_it_was() {
        let task = wipe_spill();
        let dir = std::env::temp_dir().join(format!("noir-journal-{}", std::process::id()));
        let path = path_for(&dir, &task.name);
        let _ = std::fs::remove_file(&path);
        assert!(read(&path).unwrap().is_empty(), "no journal: start afresh");
        append(&path, &completed(0, &task.solution[0])).unwrap();
        // Killed while writing the next line: the torn line is dropped.
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .open(&path)
            .unwrap();
        write!(f, "{{\"entry\":\"completed\",\"st").unwrap();
        drop(f);
        let entries = read(&path).unwrap();
        assert_eq!(entries.len(), 1);
        // The next append cuts the torn line off first: every line reads.
        append(&path, &completed(1, &task.solution[1])).unwrap();
        assert_eq!(read(&path).unwrap().len(), 2);
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text.lines().count(), 2, "{text}");
        let mut sim = FrankaSim::new(&task.scene).unwrap();
        assert_eq!(replay(&path, &mut sim, &entries).unwrap(), 1);
        assert_eq!(sim.state().held_object.as_deref(), Some("sponge.n.01_1"));
        // A finished session leaves nothing to resume.
        std::fs::write(&path, "").unwrap();
        append(&path, &completed(0, &task.solution[0])).unwrap();
        append(&path, &Entry::Done { t_server_us: 2 }).unwrap();
        assert!(read(&path).unwrap().is_empty());
        // A damaged line in the middle is an error naming its line.
        std::fs::write(&path, "not json\n{}\n").unwrap();
        let e = read(&path).unwrap_err().to_string();
        assert!(e.contains(":1:"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
