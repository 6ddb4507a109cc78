//! Every real BEHAVIOR activity definition parses, writes back to BDDL that parses to the same
//! problem, and agrees with BEHAVIOR's own parser (PyPI `bddl` 3.6.0) on
//! `tests/fixtures/bddl_counts.json` (tools/reference/gen_bddl_counts.py), row by row:
//!
//! - `n_objects`: distinct declared instance names;
//! - `n_init_atoms`: `:init` entries, `(not (atom))` counting one;
//! - `n_goal_atoms`: atom occurrences in the goal formula as written (not grounded);
//! - `fnv1a64`: FNV-1a 64 of a canonical text (name, domain, sorted objects, init literals, goal
//!   conjuncts with nested top-level `and`s flattened; `?` removed, lowercase), so names and
//!   structure agree too.
//!
//! The full set lives in `../shared/data/bddl/activity_definitions` beside the workspace; without
//! it the test says so on stderr and the copies under `tests/fixtures/definitions/` (MIT, see
//! `tests/fixtures/LICENSE`) are still checked.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)] // test code

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

use noir_bddl::{Formula, Literal, ObjectDecl, Problem, Term, parse_problem};
use serde::Deserialize;

#[derive(Debug, Deserialize, PartialEq, Eq)]
struct Row {
    file: String,
    n_objects: usize,
    n_init_atoms: usize,
    n_goal_atoms: usize,
    fnv1a64: String,
}

#[derive(Debug, Deserialize)]
struct Fixture {
    n_files: usize,
    rows: Vec<Row>,
}

fn crate_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn reference_rows() -> BTreeMap<String, Row> {
    let path = crate_dir().join("tests/fixtures/bddl_counts.json");
    let fixture: Fixture = serde_json::from_str(&fs::read_to_string(&path).unwrap()).unwrap();
    assert_eq!(fixture.rows.len(), fixture.n_files);
    fixture
        .rows
        .into_iter()
        .map(|row| (row.file.clone(), row))
        .collect()
}

/// `<task>/problem<N>.bddl` under `root`, sorted.
fn definitions(root: &Path) -> Vec<String> {
    let mut files = Vec::new();
    for task in fs::read_dir(root).unwrap() {
        let task = task.unwrap().path();
        if !task.is_dir() {
            continue; // domain_*.bddl sit beside the task folders
        }
        for file in fs::read_dir(&task).unwrap() {
            let name = file.unwrap().file_name().into_string().unwrap();
            if name.starts_with("problem") && name.ends_with(".bddl") {
                let task_name = task.file_name().unwrap().to_str().unwrap();
                files.push(format!("{task_name}/{name}"));
            }
        }
    }
    files.sort();
    files
}

fn fnv1a64(text: &str) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in text.bytes() {
        h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
    }
    format!("{h:016x}")
}

fn conjuncts(formula: &Formula) -> Vec<&Formula> {
    match formula {
        Formula::And(fs) => fs.iter().flat_map(conjuncts).collect(),
        other => vec![other],
    }
}

/// The same canonical text as gen_bddl_counts.py.
fn canonical(p: &Problem) -> String {
    let mut objects: Vec<&ObjectDecl> = p.objects.iter().collect();
    objects.sort_by(|a, b| (&a.name, &a.synset).cmp(&(&b.name, &b.synset)));
    let mut lines = vec![
        format!("problem {}", p.name),
        format!("domain {}", p.domain),
    ];
    lines.push("objects".into());
    lines.extend(objects.iter().map(|o| format!("{} {}", o.name, o.synset)));
    lines.push("init".into());
    lines.extend(p.init.iter().map(Literal::to_string));
    lines.push("goal".into());
    lines.extend(conjuncts(&p.goal).iter().map(|f| f.to_string()));
    lines.join("\n").replace('?', "").to_lowercase()
}

/// Parses, round-trips and compares one file; the problems found, as messages.
fn check(path: &Path, key: &str, rows: &BTreeMap<String, Row>) -> Vec<String> {
    let text = fs::read_to_string(path).unwrap();
    let problem = match parse_problem(key, &text) {
        Ok(p) => p,
        Err(e) => return vec![format!("parse failed: {e}")],
    };
    let mut problems = Vec::new();
    match parse_problem(key, &problem.to_string()) {
        Ok(again) if again == problem => {}
        Ok(_) => problems.push(format!("{key}: written BDDL parses to a different problem")),
        Err(e) => problems.push(format!("{key}: written BDDL does not parse: {e}")),
    }
    let canonical = canonical(&problem);
    let ours = Row {
        file: key.to_owned(),
        n_objects: problem.n_objects(),
        n_init_atoms: problem.n_init_atoms(),
        n_goal_atoms: problem.n_goal_atoms(),
        fnv1a64: fnv1a64(&canonical),
    };
    match rows.get(key) {
        None => problems.push(format!("{key}: no reference row")),
        Some(reference) if *reference != ours => problems.push(format!(
            "{key}: reference {reference:?}, ours {ours:?}; ours canonically:\n{canonical}\n\
             (compare: build/bddl-venv/bin/python tools/reference/gen_bddl_counts.py --show {key})"
        )),
        Some(_) => {}
    }
    problems
}

fn assert_all_agree(root: &Path, files: &[String], rows: &BTreeMap<String, Row>) {
    let problems: Vec<String> = files
        .iter()
        .flat_map(|key| check(&root.join(key), key, rows))
        .collect();
    assert!(
        problems.is_empty(),
        "{} of {} files disagree; first ones:\n{}",
        problems.len(),
        files.len(),
        problems
            .iter()
            .take(10)
            .cloned()
            .collect::<Vec<_>>()
            .join("\n")
    );
}

#[test]
fn every_real_definition_parses_round_trips_and_agrees_with_the_reference_parser() {
    let root = crate_dir().join("../../../shared/data/bddl/activity_definitions");
    if !root.is_dir() {
        noir_testkit::skip(
            "the real BEHAVIOR definitions",
            &format!(
                "the 1016 real BEHAVIOR definitions: {} is absent (clone ../shared beside \
             the workspace); only the copies in tests/fixtures/definitions are checked, by \
             fixture_copies_agree_with_the_reference_parser",
                root.display()
            ),
        );
        return;
    }
    let rows = reference_rows();
    let files = definitions(&root);
    // Same file set on both sides: none missed, none stale.
    assert_eq!(files, rows.keys().cloned().collect::<Vec<_>>());
    assert_eq!(files.len(), 1016);
    assert_all_agree(&root, &files, &rows);
    eprintln!("{} real definitions agree with bddl 3.6.0", files.len());
}

#[test]
fn fixture_copies_agree_with_the_reference_parser() {
    let root = crate_dir().join("tests/fixtures/definitions");
    let files = definitions(&root);
    assert_eq!(files.len(), 11);
    assert_all_agree(&root, &files, &reference_rows());
}

fn fixture(task: &str) -> Problem {
    let path = crate_dir().join(format!("tests/fixtures/definitions/{task}/problem0.bddl"));
    parse_problem(task, &fs::read_to_string(path).unwrap()).unwrap()
}

fn object(name: &str) -> Term {
    Term::Object(name.to_owned())
}

#[test]
fn two_goal_formulas_are_read_as_their_conjunction() {
    // loading_the_car: `(:goal (and a b c) (not d))`; the reference parser drops `(not d)`.
    let Formula::And(parts) = fixture("loading_the_car").goal else {
        panic!("not a conjunction")
    };
    assert_eq!(parts.len(), 2);
    assert!(matches!(&parts[0], Formula::And(inner) if inner.len() == 3));
    let Formula::Not(body) = &parts[1] else {
        panic!("second part is not a negation")
    };
    let Formula::Atom(open) = body.as_ref() else {
        panic!("not an atom")
    };
    assert_eq!(open.predicate, "open");
    assert_eq!(open.args, [object("car.n.01_1")]);
}

#[test]
fn a_repeated_declaration_is_one_object() {
    let p = fixture("passing_out_drinks");
    let beer: Vec<_> = p
        .objects
        .iter()
        .filter(|o| o.name == "beer_bottle.n.01_1")
        .collect();
    assert_eq!(beer.len(), 1);
    assert_eq!(beer[0].synset, "beer_bottle.n.01");
}

#[test]
fn bare_goal_objects_wildcard_names_and_rooms() {
    let p = fixture("carrying_in_groceries");
    assert!(
        p.objects
            .iter()
            .any(|o| o.name == "electric_refrigerator.n.01_*")
    );
    let inroom = p
        .init
        .iter()
        .find(|l| l.atom.predicate == "inroom")
        .unwrap();
    assert_eq!(
        inroom.atom.args,
        [object("car.n.01_1"), Term::Room("garage".into())]
    );
    // `(not (open car.n.01_1))` without `?` is the same object as `?car.n.01_1`.
    let atoms = p.goal.atoms();
    let open = atoms.iter().find(|a| a.predicate == "open").unwrap();
    assert_eq!(open.args, [object("car.n.01_1")]);
    let inside = atoms.iter().find(|a| a.predicate == "inside").unwrap();
    assert_eq!(
        inside.args,
        [
            object("beefsteak_tomato.n.01_1"),
            Term::Variable("electric_refrigerator.n.01".into())
        ]
    );
}

#[test]
fn stray_backslash_between_sections_is_skipped() {
    let p = fixture("wash_a_baseball_cap");
    assert_eq!(p.n_goal_atoms(), 1);
    assert!(!p.to_string().contains('\\'));
}

#[test]
fn nested_quantifiers_may_rebind_a_name_and_case_is_kept() {
    let Formula::And(parts) = fixture("clean_snap_peas").goal else {
        panic!("not a conjunction")
    };
    let Formula::ForAll {
        variable: outer,
        body,
    } = &parts[0]
    else {
        panic!("not forall")
    };
    let Formula::ForAll {
        variable: inner, ..
    } = body.as_ref()
    else {
        panic!("not forall")
    };
    assert_eq!(outer, inner);
    assert_eq!(fixture("clean_a_LED_screen").name, "clean_a_LED_screen-0");
}

#[test]
fn forn_and_forpairs_keep_their_counts_and_variables() {
    let p = fixture("setting_mousetraps");
    let text = p.goal.to_string();
    assert!(
        text.contains("(forn (2) (?mousetrap.n.01 - mousetrap.n.01) (or "),
        "{text}"
    );
    let Formula::And(parts) = fixture("line_kitchen_shelves").goal else {
        panic!("no and")
    };
    let Formula::ForPairs { first, second, .. } = &parts[0] else {
        panic!("not forpairs")
    };
    assert_eq!(
        (first.name.as_str(), second.synset.as_str()),
        ("lining.n.01", "cabinet.n.01")
    );
}
