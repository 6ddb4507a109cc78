//! Validation on real EEG (`<workspace root>/../shared/data/eeg`): every decoder over every held
//! recording (24 Kalunga sessions; Kołodziej and Marley converted as `noir convert` does;
//! PhysioNet left/right and 4-class), compared with the Python reference's committed outputs
//! (`shared/decode/tests/fixtures/reference/validation.json`, from `tools/reference/validate.py`:
//! MNE, scikit-learn, pyRiemann, scipy) under the same windows and folds.
//!
//! Required: CCA labels identical to the reference on >= 99.9 % of trials; CSP+QDA accuracy
//! within 1 point of the reference on every file. The other methods must agree nearly as well.
//! The accuracy table goes to stderr and to `<target tmp>/validation/accuracy.md`.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)]

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use noir_decode::MiMethod;
use noir_server::eval::mi::{MiEvalOptions, mi};
use noir_server::eval::ssvep::{SsvepEvalOptions, SsvepMethod, ssvep};
use noir_server::recording::{TrialSet, convert, npz};
use serde_json::Value;

const WINDOWS_S: [f64; 3] = [1.0, 2.0, 4.0];

fn reference() -> Value {
    serde_json::from_str(include_str!(
        "../../shared/decode/tests/fixtures/reference/validation.json"
    ))
    .unwrap()
}

/// The shared data, or `None` after saying what is skipped.
fn shared_eeg(what: &str) -> Option<PathBuf> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/eeg");
    if path.is_dir() {
        Some(path)
    } else {
        noir_testkit::skip(
            "validation",
            &format!("{what}: {} not found", path.display()),
        );
        None
    }
}

fn digits(v: &[usize]) -> String {
    v.iter().map(|d| char::from(b'0' + *d as u8)).collect()
}

fn agreement(a: &str, b: &str) -> (usize, usize) {
    assert_eq!(a.len(), b.len());
    (
        a.chars().zip(b.chars()).filter(|(x, y)| x == y).count(),
        a.len(),
    )
}

/// Per (group, method, window): trials right (ours, reference), trials agreeing, total.
#[derive(Default, Clone, Copy)]
struct Tally {
    ours: usize,
    theirs: usize,
    agree: usize,
    total: usize,
}

fn write_table(name: &str, text: &str) {
    eprintln!("{text}");
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("validation");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join(name), text).unwrap();
}

/// Every SSVEP method and window over `sets` (name, trials), against the reference.
fn check_ssvep(group: &str, sets: &[(String, TrialSet)]) -> String {
    let reference = reference();
    let mut out = String::new();
    for method in SsvepMethod::ALL {
        let mut row = format!("| {group} | {} |", method.name());
        let mut worst = 1.0_f64;
        for w in WINDOWS_S {
            let mut t = Tally::default();
            for (name, set) in sets {
                let r = &reference["ssvep"][name];
                let opts = SsvepEvalOptions::new(method, w);
                let report =
                    ssvep(set, &opts, &|_, _| {}).unwrap_or_else(|e| panic!("{name}: {e}"));
                let labels = r["labels"].as_str().unwrap();
                assert_eq!(
                    digits(&report.labels),
                    labels,
                    "{name}: trial order differs from the reference"
                );
                let want = r[method.name()][format!("{w:.0}")].as_str().unwrap();
                let got = digits(&report.predictions);
                let (agree, total) = agreement(&got, want);
                t.agree += agree;
                t.total += total;
                t.ours += agreement(&got, labels).0;
                t.theirs += agreement(want, labels).0;
            }
            let share = t.agree as f64 / t.total as f64;
            worst = worst.min(share);
            write!(
                row,
                " {:.1} ({:.1}, {}/{}) |",
                100.0 * t.ours as f64 / t.total as f64,
                100.0 * t.theirs as f64 / t.total as f64,
                t.agree,
                t.total
            )
            .unwrap();
        }
        writeln!(out, "{row}").unwrap();
        // CCA is the paper's decoder (required >= 99.9 %); FBCCA is the same arithmetic per band;
        // TRCA's generalized eigenvectors are the least conditioned step.
        let need = match method {
            SsvepMethod::Cca | SsvepMethod::Fbcca => 0.999,
            _ => 0.98,
        };
        assert!(
            worst >= need,
            "{group} {}: labels agree with the reference on {:.2} % of trials",
            method.name(),
            100.0 * worst
        );
    }
    out
}

const SSVEP_HEADER: &str = "| data | method | 1 s | 2 s | 4 s |\n|---|---|---|---|---|\n";

#[test]
fn ssvep_on_every_kalunga_session() {
    let Some(root) = shared_eeg("Kalunga validation") else {
        return;
    };
    let sets: Vec<(String, TrialSet)> = (1..=12)
        .flat_map(|s| (1..=2).map(move |k| format!("kalunga_s{s:02}_k{k}")))
        .map(|name| {
            let set = npz::read_trials(&root.join(format!("npz/{name}.npz"))).unwrap();
            (name, set)
        })
        .collect();
    let table = check_ssvep("Kalunga, 24 sessions, 3 classes", &sets);
    write_table("ssvep_kalunga.md", &format!("{SSVEP_HEADER}{table}"));
}

#[test]
fn ssvep_on_kolodziej_and_marley() {
    let Some(root) = shared_eeg("Kołodziej and Marley validation") else {
        return;
    };
    let mut table = String::new();
    let kolodziej: Vec<(String, TrialSet)> = convert::kolodziej(&root.join("ssvep_kolodziej_led"))
        .unwrap()
        .into_iter()
        .map(|c| (c.file_name.trim_end_matches(".npz").to_owned(), c.trials))
        .collect();
    assert_eq!(kolodziej.len(), 5);
    table += &check_ssvep("Kołodziej, 5 subjects, 4 classes", &kolodziej);
    for c in convert::marley(&root.join("ssvep_marley_dsi")).unwrap() {
        let name = c.file_name.trim_end_matches(".npz").to_owned();
        if c.trials.kind == "ssvep_rest" {
            continue;
        }
        table += &check_ssvep(&format!("Marley {name}, 3 classes"), &[(name, c.trials)]);
    }
    write_table("ssvep_other.md", &format!("{SSVEP_HEADER}{table}"));
}

#[test]
fn mi_on_every_physionet_file() {
    let Some(root) = shared_eeg("PhysioNet validation") else {
        return;
    };
    let reference = reference();
    let mut table =
        String::from("| file | csp-qda | csp-lda | fbcsp | ts-lr |\n|---|---|---|---|---|\n");
    let files = [
        "physionet_S001_lr",
        "physionet_S002_lr",
        "physionet_S003_lr",
        "physionet_S004_lr",
        "physionet_S005_lr",
        "physionet_S001_4class",
    ];
    for name in files {
        let set = npz::read_trials(&root.join(format!("npz/{name}.npz"))).unwrap();
        let r = &reference["mi"][name];
        assert_eq!(
            digits(&set.labels),
            r["labels"].as_str().unwrap(),
            "{name}: trial order"
        );
        let mut row = format!("| {name} |");
        for method in MiMethod::ALL {
            let report = mi(&set, &MiEvalOptions::new(method), &|_, _| {})
                .unwrap_or_else(|e| panic!("{name} {method}: {e}"));
            let want = r[method.name()]["predictions"].as_str().unwrap();
            let want_acc = r[method.name()]["accuracy"].as_f64().unwrap();
            let (agree, total) = agreement(&digits(&report.predictions), want);
            write!(
                row,
                " {:.1} ({:.1}, {agree}/{total}) |",
                100.0 * report.accuracy,
                100.0 * want_acc
            )
            .unwrap();
            if method == MiMethod::CspQda {
                assert!(
                    (report.accuracy - want_acc).abs() <= 0.01 + 1e-12,
                    "{name}: CSP+QDA accuracy {:.3} vs reference {want_acc:.3}",
                    report.accuracy
                );
            }
            // ts-lr: the reference stops lbfgs at scikit-learn's default tolerance.
            assert!(
                agree as f64 >= 0.95 * total as f64,
                "{name} {method}: {agree}/{total} labels agree"
            );
        }
        writeln!(table, "{row}").unwrap();
    }
    write_table("mi_physionet.md", &table);
}
