//! Time to parse every BEHAVIOR activity definition (`../shared/data/bddl/activity_definitions`,
//! 1016 files, about 1.5 MB), and to write them back as BDDL. Without `../shared` the bench runs
//! on the 11 copies in `tests/fixtures/definitions` and says so in its name.
//!
//! `cargo bench -p noir-bddl`.

use std::fs;
use std::path::{Path, PathBuf};

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use noir_bddl::parse_problem;

fn unwrap<T, E: std::fmt::Display>(r: Result<T, E>) -> T {
    match r {
        Ok(v) => v,
        Err(e) => panic!("{e}"),
    }
}

/// (name, text) of every `<task>/problem*.bddl` under `root`.
fn load(root: &Path) -> Vec<(String, String)> {
    let mut files = Vec::new();
    for task in unwrap(fs::read_dir(root)) {
        let task = unwrap(task).path();
        if !task.is_dir() {
            continue;
        }
        for file in unwrap(fs::read_dir(&task)) {
            let path = unwrap(file).path();
            if path.extension().is_some_and(|e| e == "bddl") {
                files.push((
                    path.display().to_string(),
                    unwrap(fs::read_to_string(&path)),
                ));
            }
        }
    }
    files
}

fn parse_all(c: &mut Criterion) {
    let crate_dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let real = crate_dir.join("../../../shared/data/bddl/activity_definitions");
    let (root, what) = if real.is_dir() {
        (real, "real")
    } else {
        (
            crate_dir.join("tests/fixtures/definitions"),
            "fixture_copies",
        )
    };
    let files = load(&root);
    let n_bytes: usize = files.iter().map(|(_, text)| text.len()).sum();
    let problems: Vec<_> = files
        .iter()
        .map(|(name, text)| unwrap(parse_problem(name, text)))
        .collect();

    let mut group = c.benchmark_group(format!("bddl_{}_{what}_definitions", files.len()));
    group.throughput(Throughput::Bytes(n_bytes as u64));
    group.bench_function("parse", |b| {
        b.iter(|| {
            files
                .iter()
                .map(|(name, text)| unwrap(parse_problem(name, text)).n_goal_atoms())
                .sum::<usize>()
        })
    });
    group.bench_function("write", |b| {
        b.iter(|| problems.iter().map(|p| p.to_string().len()).sum::<usize>())
    });
    group.finish();
}

criterion_group!(benches, parse_all);
criterion_main!(benches);
