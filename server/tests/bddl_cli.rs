//! `noir bddl check` as a user runs it: every real BEHAVIOR definition parses, the totals match
//! the `bddl` package's counts (shared/bddl/tests/fixtures/bddl_counts.json), and a broken file
//! fails with its file, line and column and exit status 1.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)] // test code

use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn check(paths: &[&Path]) -> (bool, serde_json::Value) {
    let out = Command::new(env!("CARGO_BIN_EXE_noir"))
        .args(["bddl", "check", "--json"])
        .args(paths)
        .output()
        .unwrap();
    let report = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&out.stderr)));
    (out.status.success(), report)
}

#[test]
fn the_real_definitions_all_parse_with_the_reference_totals() {
    let dir = root().join("../shared/data/bddl/activity_definitions");
    if !dir.is_dir() {
        noir_testkit::skip(
            "bddl_cli",
            &format!(
                "{} is missing; checking the repository's 11 copied definitions only",
                dir.display()
            ),
        );
        let fixtures = root().join("shared/bddl/tests/fixtures/definitions");
        let (ok, r) = check(&[&fixtures]);
        assert!(ok, "{r}");
        assert_eq!(r["parsed"], 11, "{r}");
        return;
    }
    let (ok, r) = check(&[&dir]);
    assert!(ok, "{r}");
    // The bddl package's own parser, per file, summed (the fixture the parser tests use).
    let counts: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(root().join("shared/bddl/tests/fixtures/bddl_counts.json"))
            .unwrap(),
    )
    .unwrap();
    let rows = counts["rows"]
        .as_array()
        .expect("bddl_counts.json holds its rows");
    let sum = |key: &str| {
        rows.iter()
            .map(|row| row[key].as_u64().unwrap())
            .sum::<u64>()
    };
    assert_eq!(r["files"], rows.len() as u64, "{r}");
    assert_eq!(r["parsed"], rows.len() as u64);
    assert_eq!(r["failed"].as_array().unwrap().len(), 0);
    assert_eq!(r["objects"], sum("n_objects"));
    assert_eq!(r["init_atoms"], sum("n_init_atoms"));
    assert_eq!(r["goal_atoms"], sum("n_goal_atoms"));
    assert_eq!(r["domains_skipped"].as_array().unwrap().len(), 2, "{r}");
}

#[test]
fn a_broken_file_fails_with_file_line_and_column() {
    let dir = std::env::temp_dir().join(format!("noir-bddl-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let good = root().join("shared/bddl/tests/fixtures/definitions");
    let bad = dir.join("broken.bddl");
    std::fs::write(
        &bad,
        "(define (problem broken)\n  (:domain omnigibson)\n  (:objects mug.n.04_1 - mug.n.04)\n  \
         (:init (ontop mug.n.04_1 table.n.02_1))\n  (:goal (ontop ?x mug.n.04_1)))\n",
    )
    .unwrap();
    let (ok, r) = check(&[&good, &bad]);
    assert!(!ok, "a failure must give a non-zero exit status");
    assert_eq!(r["parsed"], 11, "{r}");
    let failed = r["failed"].as_array().unwrap();
    assert_eq!(failed.len(), 1, "{r}");
    assert!(failed[0]["file"].as_str().unwrap().ends_with("broken.bddl"));
    assert_eq!(failed[0]["line"], 4, "the undeclared table in :init: {r}");
    assert!(failed[0]["column"].as_u64().unwrap() > 1);
    eprintln!("{}", failed[0]["message"]);
    std::fs::remove_dir_all(&dir).unwrap();
}
