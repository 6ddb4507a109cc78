//! `noir bddl check PATH...`: parse BDDL problem files (or every `*.bddl` under folders) and
//! report how many parsed, each failure with file, line and column, and the totals of objects,
//! init atoms and goal atoms.

use std::path::{Path, PathBuf};

use serde::Serialize;
use thiserror::Error;

/// One file that did not parse.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Failure {
    pub file: String,
    pub line: u32,
    pub column: u32,
    pub message: String,
}

/// What a check found.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct CheckReport {
    /// Problem files read (domain files are counted apart).
    pub files: usize,
    pub parsed: usize,
    pub failed: Vec<Failure>,
    pub objects: usize,
    pub init_atoms: usize,
    pub goal_atoms: usize,
    /// `(define (domain ...))` files met in folders: not problems, not parsed.
    pub domains_skipped: Vec<String>,
}

/// Why the check could not run at all (a file it could parse but that is wrong is a
/// [`Failure`], not this).
#[derive(Debug, Error)]
pub enum CheckError {
    #[error("cannot read {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path} is neither a file nor a folder")]
    NotFound { path: PathBuf },
}

/// Check every path: a file is parsed whatever its name; a folder contributes every `*.bddl`
/// below it, in sorted order.
pub fn check_paths(paths: &[PathBuf]) -> Result<CheckReport, CheckError> {
    let mut report = CheckReport::default();
    for path in paths {
        if path.is_dir() {
            let mut files = Vec::new();
            collect_bddl(path, &mut files)?;
            files.sort();
            for file in files {
                check_file(&file, true, &mut report)?;
            }
        } else if path.is_file() {
            check_file(path, false, &mut report)?;
        } else {
            return Err(CheckError::NotFound { path: path.clone() });
        }
    }
    Ok(report)
}

fn collect_bddl(dir: &Path, out: &mut Vec<PathBuf>) -> Result<(), CheckError> {
    let read = |e| CheckError::Read {
        path: dir.to_owned(),
        source: e,
    };
    for entry in std::fs::read_dir(dir).map_err(read)? {
        let path = entry.map_err(read)?.path();
        if path.is_dir() {
            collect_bddl(&path, out)?;
        } else if path.extension().is_some_and(|e| e == "bddl") {
            out.push(path);
        }
    }
    Ok(())
}

fn check_file(path: &Path, in_folder: bool, report: &mut CheckReport) -> Result<(), CheckError> {
    let text = std::fs::read_to_string(path).map_err(|e| CheckError::Read {
        path: path.to_owned(),
        source: e,
    })?;
    let name = path.display().to_string();
    if in_folder && is_domain(&text) {
        report.domains_skipped.push(name);
        return Ok(());
    }
    report.files += 1;
    match noir_bddl::parse_problem(&name, &text) {
        Ok(problem) => {
            report.parsed += 1;
            report.objects += problem.n_objects();
            report.init_atoms += problem.n_init_atoms();
            report.goal_atoms += problem.n_goal_atoms();
        }
        Err(e) => report.failed.push(Failure {
            file: name,
            line: e.line,
            column: e.column,
            message: e.kind.to_string(),
        }),
    }
    Ok(())
}

/// A domain definition, `(define (domain NAME) ...)`, after comments and whitespace.
fn is_domain(text: &str) -> bool {
    let code: String = text
        .lines()
        .map(|l| l.split(';').next().unwrap_or(""))
        .collect::<Vec<_>>()
        .join(" ");
    let compact: String = code.split_whitespace().collect::<Vec<_>>().join(" ");
    compact.starts_with("(define (domain")
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn domain_files_are_recognised() {
        assert!(is_domain(
            "; c\n(define\n  (domain omnigibson) (:requirements))"
        ));
        assert!(!is_domain("(define (problem x) (:domain omnigibson))"));
    }
}
