//! `noir eval` and the recorded-data readers, on a small committed fixture of real EEG
//! (12 Kalunga CC0 trials, `tools/reference/make_eval_fixture.py`) and, when present, on the
//! shared datasets (`<workspace root>/../shared/data/eeg`).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)] // test code

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::Command;

use noir_decode::channels::{OCCIPITAL, pick_any};
use noir_decode::{CcaConfig, CcaPlan, FbccaConfig, FbccaPlan, FittedTrca, TrcaConfig, folds};
use noir_server::eval::{self, SsvepEvalOptions, SsvepMethod};
use noir_server::recording::{self, TrialSet, convert};
use npyz::WriterBuilder;

fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/kalunga_s01_k1_12trials.npz")
}

/// `<workspace root>/../shared/data/eeg/<rel>`, or `None` (saying so) when it is absent.
fn shared_eeg(rel: &str) -> Option<PathBuf> {
    let path = workspace_root().join("../shared/data/eeg").join(rel);
    if path.exists() {
        Some(path)
    } else {
        noir_testkit::skip("eval", &format!("{} not found", path.display()));
        None
    }
}

fn tmp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("noir-eval-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn noir() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_noir"));
    c.current_dir(workspace_root());
    c
}

fn run_json(args: &[&str]) -> serde_json::Value {
    let out = noir().args(args).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn usizes(v: &serde_json::Value) -> Vec<usize> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_u64().unwrap() as usize)
        .collect()
}

#[test]
fn help_lists_eval_and_convert() {
    let out = noir().arg("--help").output().unwrap();
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("eval") && text.contains("convert"), "{text}");
    let out = noir().args(["eval", "ssvep", "--help"]).output().unwrap();
    let text = String::from_utf8(out.stdout).unwrap();
    for flag in [
        "--npz",
        "--method",
        "--window-s",
        "--offset-s",
        "--line-hz",
        "--no-notch",
    ] {
        assert!(text.contains(flag), "{flag} not in {text}");
    }
}

#[test]
fn fixture_reads_with_every_field() {
    let set = recording::read_trials(&fixture()).unwrap();
    assert_eq!((set.n_trials, set.n_channels, set.n_samples), (12, 8, 768));
    assert_eq!(set.sfreq_hz, 256.0);
    assert_eq!(set.freqs_hz, [13.0, 17.0, 21.0]);
    assert_eq!(set.class_names, ["13Hz", "17Hz", "21Hz"]);
    assert_eq!(set.ch_names[..3], ["Oz", "O1", "O2"]);
    assert_eq!(set.labels, [2, 1, 0, 2, 0, 1, 0, 2, 1, 2, 1, 0]);
    assert_eq!(set.blocks, [0, 0, 0, 1, 1, 1, 2, 2, 2, 3, 3, 3]);
    assert_eq!(set.kind, "ssvep");
    assert_eq!(set.line_freq_hz(), Some(50.0));
}

#[test]
fn json_output_has_the_fields() {
    let npz = fixture();
    let r = run_json(&[
        "eval",
        "ssvep",
        "--npz",
        npz.to_str().unwrap(),
        "--method",
        "cca",
        "--window-s",
        "2",
        "--json",
    ]);
    assert_eq!(r["method"], "cca");
    assert_eq!(r["window_s"], 2.0);
    assert_eq!(r["offset_s"], 0.5);
    assert_eq!(r["n_trials"], 12);
    assert_eq!(r["line_hz"], 50.0, "notch from meta.line_freq");
    let labels = usizes(&r["labels"]);
    let predictions = usizes(&r["predictions"]);
    assert_eq!(labels, recording::read_trials(&npz).unwrap().labels);
    assert_eq!(predictions.len(), 12);
    let correct = labels
        .iter()
        .zip(&predictions)
        .filter(|(l, p)| l == p)
        .count();
    assert_eq!(r["accuracy"].as_f64().unwrap(), correct as f64 / 12.0);
    let (median, p95) = (
        r["decode_ms"]["median"].as_f64().unwrap(),
        r["decode_ms"]["p95"].as_f64().unwrap(),
    );
    assert!(median > 0.0 && p95 >= median, "{}", r["decode_ms"]);

    let off = run_json(&[
        "eval",
        "ssvep",
        "--npz",
        npz.to_str().unwrap(),
        "--method",
        "cca",
        "--window-s",
        "2",
        "--no-notch",
        "--channels",
        "O1,O2",
        "--offset-s",
        "1",
        "--json",
    ]);
    assert!(off["line_hz"].is_null());
    assert_eq!(off["channels"], serde_json::json!(["O1", "O2"]));
    assert_eq!(off["offset_s"], 1.0);
}

/// What the eval should compute, by hand: the window, the plan, the best-ranked target.
fn direct_predictions(set: &TrialSet, window_s: f64, fbcca: bool) -> Vec<usize> {
    let channels = pick_any(&set.ch_names, OCCIPITAL).unwrap();
    let (start, len) = (128, (window_s * 256.0) as usize);
    let config = CcaConfig {
        freqs_hz: set.freqs_hz.clone(),
        n_harmonics: 2,
        sfreq_hz: 256.0,
        line_hz: Some(50.0),
        notch_q: 30.0,
    };
    let cca = CcaPlan::new(config.clone(), len).unwrap();
    let fb = FbccaPlan::new(FbccaConfig::chen2015(config), len).unwrap();
    (0..set.n_trials)
        .map(|t| {
            let mut w = Vec::new();
            for &c in &channels {
                let base = (t * set.n_channels + c) * set.n_samples + start;
                w.extend(set.x[base..base + len].iter().map(|&v| f64::from(v)));
            }
            let ranked = if fbcca {
                fb.rank(&w, channels.len()).unwrap()
            } else {
                cca.rank(&w, channels.len()).unwrap()
            };
            ranked[0].0
        })
        .collect()
}

#[test]
fn cca_and_fbcca_predictions_match_direct_plan_calls() {
    let set = recording::read_trials(&fixture()).unwrap();
    for (method, fbcca) in [(SsvepMethod::Cca, false), (SsvepMethod::Fbcca, true)] {
        let report = eval::ssvep(&set, &SsvepEvalOptions::new(method, 2.0), &|_, _| {}).unwrap();
        let want = direct_predictions(&set, 2.0, fbcca);
        assert_eq!(report.predictions, want, "{method}");
        // Real EEG, 3 classes: the decoders beat chance on this subject.
        assert!(report.accuracy > 0.4, "{method}: {}", report.accuracy);
    }
    let npz = fixture();
    let r = run_json(&[
        "eval",
        "ssvep",
        "--npz",
        npz.to_str().unwrap(),
        "--method",
        "cca",
        "--window-s",
        "2",
        "--json",
    ]);
    assert_eq!(
        usizes(&r["predictions"]),
        direct_predictions(&set, 2.0, false)
    );
}

#[test]
fn trca_predictions_are_out_of_fold() {
    let set = recording::read_trials(&fixture()).unwrap();
    let channels = pick_any(&set.ch_names, OCCIPITAL).unwrap();
    let len = 512;
    let windows: Vec<Vec<f64>> = (0..12)
        .map(|t| set.window(t, &channels, 128, len))
        .collect();
    let fold_of = folds::assign(&set.labels, 4).unwrap();
    for (method, ensemble) in [(SsvepMethod::Trca, false), (SsvepMethod::Etrca, true)] {
        let report = eval::ssvep(&set, &SsvepEvalOptions::new(method, 2.0), &|_, _| {}).unwrap();
        assert_eq!(report.folds, Some(4));
        for fold in 0..4 {
            let train: Vec<usize> = (0..12).filter(|&i| fold_of[i] != fold).collect();
            let trials: Vec<&[f64]> = train.iter().map(|&i| windows[i].as_slice()).collect();
            let labels: Vec<usize> = train.iter().map(|&i| set.labels[i]).collect();
            let config = TrcaConfig {
                sfreq_hz: 256.0,
                line_hz: Some(50.0),
                notch_q: 30.0,
            };
            let model = FittedTrca::fit(config, &trials, &labels, channels.len(), len).unwrap();
            for t in (0..12).filter(|&i| fold_of[i] == fold) {
                let scores = model.scores(&windows[t], ensemble).unwrap();
                let best = (0..scores.len())
                    .max_by(|&a, &b| scores[a].total_cmp(&scores[b]).then(b.cmp(&a)))
                    .unwrap();
                assert_eq!(report.predictions[t], best, "{method} trial {t}");
            }
        }
    }
    // 4 trials per class cannot fill 5 folds.
    let opts = SsvepEvalOptions {
        folds: 5,
        ..SsvepEvalOptions::new(SsvepMethod::Trca, 2.0)
    };
    let e = eval::ssvep(&set, &opts, &|_, _| {})
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("kalunga_s01_k1_12trials.npz") && e.contains("fewer than the 5 folds"),
        "{e}"
    );
}

#[test]
fn progress_counts_every_decision() {
    let set = recording::read_trials(&fixture()).unwrap();
    let seen = std::cell::RefCell::new(Vec::new());
    let opts = SsvepEvalOptions::new(SsvepMethod::Cca, 1.0);
    eval::ssvep(&set, &opts, &|done, total| {
        seen.borrow_mut().push((done, total))
    })
    .unwrap();
    assert_eq!(
        *seen.borrow(),
        (1..=12).map(|d| (d, 12)).collect::<Vec<_>>()
    );
    let sweep = eval::ssvep_window_sweep(&set, &opts, &|_, _| {}).unwrap();
    let windows: Vec<f64> = sweep.iter().map(|p| p.window_s).collect();
    // 3 s trials from 0.5 s hold up to 2.5 s windows.
    assert_eq!(windows, [0.5, 1.0, 1.5, 2.0, 2.5]);
    let odd = eval::ssvep::sweep_windows(&set, 0.5, 1.2);
    assert_eq!(odd, [0.5, 1.0, 1.2, 1.5, 2.0, 2.5]);
}

/// Copy the fixture archive, dropping `drop` and adding `(name, npy bytes)` members.
fn patched_fixture(dir: &Path, name: &str, drop: &[&str], add: &[(&str, Vec<u8>)]) -> PathBuf {
    let mut src = zip::ZipArchive::new(std::fs::File::open(fixture()).unwrap()).unwrap();
    let path = dir.join(name);
    let mut out = zip::ZipWriter::new(std::fs::File::create(&path).unwrap());
    for i in 0..src.len() {
        let entry = src.by_index_raw(i).unwrap();
        if !drop.contains(&entry.name()) {
            out.raw_copy_file(entry).unwrap();
        }
    }
    for (member, bytes) in add {
        out.start_file(*member, zip::write::SimpleFileOptions::default())
            .unwrap();
        out.write_all(bytes).unwrap();
    }
    out.finish().unwrap();
    path
}

fn npy<T: npyz::AutoSerialize>(shape: &[u64], values: Vec<T>) -> Vec<u8> {
    let mut buf = Vec::new();
    let mut w = npyz::WriteOptions::new()
        .default_dtype()
        .shape(shape)
        .writer(&mut buf)
        .begin_nd()
        .unwrap();
    w.extend(values).unwrap();
    w.finish().unwrap();
    buf
}

/// `noir eval ssvep` on `npz` fails with one stderr line holding every needle.
fn cli_fails_with(npz: &Path, needles: &[&str]) {
    let out = noir()
        .args([
            "eval",
            "ssvep",
            "--method",
            "cca",
            "--window-s",
            "1",
            "--npz",
        ])
        .arg(npz)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8(out.stderr).unwrap();
    assert_eq!(err.trim_end().lines().count(), 1, "not one line: {err}");
    for n in needles {
        assert!(err.contains(n), "{n:?} not in {err:?}");
    }
}

#[test]
fn bad_inputs_name_the_file_and_the_problem() {
    let dir = tmp_dir("bad");
    let bytes = std::fs::read(fixture()).unwrap();

    let truncated = dir.join("truncated.npz");
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    let e = recording::read_trials(&truncated).unwrap_err().to_string();
    assert!(
        e.contains("truncated.npz") && e.contains("not a readable .npz"),
        "{e}"
    );
    cli_fails_with(&truncated, &["truncated.npz", ".npz"]);

    let no_x = patched_fixture(&dir, "no_x.npz", &["X.npy"], &[]);
    let e = recording::read_trials(&no_x).unwrap_err().to_string();
    assert!(
        e.contains("no_x.npz") && e.contains("field `X` is missing"),
        "{e}"
    );
    cli_fails_with(&no_x, &["no_x.npz", "`X`", "missing"]);

    let float_y = npy(&[12], vec![0.0f64; 12]);
    let path = patched_fixture(&dir, "float_y.npz", &["y.npy"], &[("y.npy", float_y)]);
    let e = recording::read_trials(&path).unwrap_err().to_string();
    assert!(
        e.contains("field `y` has dtype <f8") && e.contains("int64"),
        "{e}"
    );

    let short_y = npy(&[11], vec![0i64; 11]);
    let path = patched_fixture(&dir, "short_y.npz", &["y.npy"], &[("y.npy", short_y)]);
    let e = recording::read_trials(&path).unwrap_err().to_string();
    assert!(
        e.contains("field `y` has 11 labels but X has 12 trials"),
        "{e}"
    );

    let flat_x = npy(&[12 * 8 * 768], vec![0.0f32; 12 * 8 * 768]);
    let path = patched_fixture(&dir, "flat_x.npz", &["X.npy"], &[("X.npy", flat_x)]);
    let e = recording::read_trials(&path).unwrap_err().to_string();
    assert!(e.contains("field `X` has shape [73728]"), "{e}");

    let set = recording::read_trials(&fixture()).unwrap();
    let mut x = set.x.clone();
    x[(3 * 8 + 2) * 768 + 100] = f32::NAN;
    let nan_x = npy(&[12, 8, 768], x);
    let path = patched_fixture(&dir, "nan.npz", &["X.npy"], &[("X.npy", nan_x)]);
    let e = recording::read_trials(&path).unwrap_err().to_string();
    assert!(
        e.contains("nan.npz") && e.contains("trial 3, channel 2, sample 100 is NaN"),
        "{e}"
    );
    cli_fails_with(&path, &["nan.npz", "trial 3, channel 2, sample 100"]);

    let mut cut = npy(&[12, 8, 768], set.x.clone());
    cut.truncate(cut.len() - 1000);
    let path = patched_fixture(&dir, "short_x.npz", &["X.npy"], &[("X.npy", cut)]);
    let e = recording::read_trials(&path).unwrap_err().to_string();
    assert!(e.contains("field `X` cannot be read"), "{e}");

    let e = eval::ssvep(
        &set,
        &SsvepEvalOptions::new(SsvepMethod::Cca, 3.0),
        &|_, _| {},
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("needs samples 128..896") && e.contains("768 samples"),
        "{e}"
    );
    let opts = SsvepEvalOptions {
        channels: Some(vec!["Cz".into()]),
        ..SsvepEvalOptions::new(SsvepMethod::Cca, 1.0)
    };
    let e = eval::ssvep(&set, &opts, &|_, _| {})
        .unwrap_err()
        .to_string();
    assert!(e.contains("\"Cz\" is not in the recording"), "{e}");
}

#[test]
fn report_writes_json_figures_and_index() {
    let dir = tmp_dir("report");
    let npz = fixture();
    let out = noir()
        .args([
            "eval",
            "ssvep",
            "--method",
            "cca",
            "--window-s",
            "1.2",
            "--report",
        ])
        .arg(&dir)
        .arg("--npz")
        .arg(&npz)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let table = String::from_utf8(out.stdout).unwrap();
    assert!(
        table.contains("confusion") && table.contains("13Hz") && table.contains("index.md"),
        "{table}"
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["window_s"], 1.2);
    let windows: Vec<f64> = report["accuracy_vs_window"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["window_s"].as_f64().unwrap())
        .collect();
    assert_eq!(windows, [0.5, 1.0, 1.2, 1.5, 2.0, 2.5]);
    for svg in ["confusion.svg", "accuracy_vs_window.svg"] {
        let text = std::fs::read_to_string(dir.join(svg)).unwrap();
        assert!(
            text.starts_with("<svg") && text.trim_end().ends_with("</svg>"),
            "{svg}"
        );
    }
    let index = std::fs::read_to_string(dir.join("index.md")).unwrap();
    for link in [
        "(report.json)",
        "(confusion.svg)",
        "(accuracy_vs_window.svg)",
    ] {
        assert!(index.contains(link), "{link} not in {index}");
    }
}

#[test]
fn written_npz_reads_back_in_rust_and_numpy() {
    let dir = tmp_dir("roundtrip");
    let set = recording::read_trials(&fixture()).unwrap();
    let path = dir.join("copy.npz");
    recording::write_trials(&path, &set).unwrap();
    let back = recording::read_trials(&path).unwrap();
    assert_eq!(
        TrialSet {
            source: set.source.clone(),
            ..back
        },
        set
    );

    let python = workspace_root().join("build/venv/bin/python");
    if !python.exists() {
        noir_testkit::skip(
            "eval",
            &format!("{} not found (numpy read-back)", python.display()),
        );
        return;
    }
    let script = "import sys, numpy as np\n\
        d = np.load(sys.argv[1])\n\
        print(d['ch_names'].dtype.str, ','.join(d['ch_names']), ','.join(d['class_names']))\n\
        print(d['kind'].dtype.str, str(d['kind']), d['X'].dtype.str, d['X'].shape, float(d['fs']))\n\
        print(repr(float(d['X'][3, 2, 100])), d['y'].tolist())";
    let out = Command::new(&python)
        .args(["-c", script])
        .arg(&path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], "<U3 Oz,O1,O2,PO3,POz,PO7,PO8,PO4 13Hz,17Hz,21Hz");
    assert_eq!(lines[1], "<U5 ssvep <f4 (12, 8, 768) 256.0");
    let v = f64::from(set.x[(3 * 8 + 2) * 768 + 100]);
    assert_eq!(
        lines[2],
        format!("{v:?} [2, 1, 0, 2, 0, 1, 0, 2, 1, 2, 1, 0]")
    );
}

/// A little-endian float64 `.npy` (the Kołodziej derived files) read directly, C order.
fn read_npy_f64(path: &Path) -> (Vec<u64>, Vec<f64>, bool) {
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .unwrap()
        .read_to_end(&mut bytes)
        .unwrap();
    let npy = npyz::NpyFile::new(&bytes[..]).unwrap();
    let shape = npy.shape().to_vec();
    let fortran = npy.order() == npyz::Order::Fortran;
    (shape, npy.into_vec::<f64>().unwrap(), fortran)
}

#[test]
fn convert_kolodziej_keeps_the_source_samples() {
    let Some(dir) = shared_eeg("ssvep_kolodziej_led") else {
        return;
    };
    let sets = convert::kolodziej(&dir).unwrap();
    let names: Vec<&str> = sets.iter().map(|c| c.file_name.as_str()).collect();
    assert_eq!(
        names,
        [
            "kolodziej_s1.npz",
            "kolodziej_s2.npz",
            "kolodziej_s3.npz",
            "kolodziej_s4.npz",
            "kolodziej_s5.npz"
        ]
    );
    let s2 = &sets[1].trials;
    assert_eq!((s2.n_trials, s2.n_channels, s2.n_samples), (24, 3, 1280));
    assert_eq!(s2.ch_names, ["O2", "Oz", "O1"]);
    assert_eq!(s2.freqs_hz, [5.0, 6.0, 7.0, 8.0]);
    assert_eq!(s2.labels, [[0; 6], [1; 6], [2; 6], [3; 6]].concat());
    assert_eq!(s2.line_freq_hz(), Some(50.0));
    // Trial 0: the 5 Hz train file's first 5 s; trial 11: the 6 Hz test file's second 5 s.
    for (trial, file, first) in [
        (0, "Subject_2_session_5Hz_train.npy", 0),
        (11, "Subject_2_session_6Hz_test.npy", 1280),
    ] {
        let (shape, v, fortran) = read_npy_f64(&dir.join("derived_npy").join(file));
        assert_eq!(shape[1], 3);
        let n = shape[0] as usize;
        let at = |i: usize, c: usize| if fortran { v[c * n + i] } else { v[i * 3 + c] };
        for c in 0..3 {
            let got = &s2.trial(trial)[c * 1280..(c + 1) * 1280];
            for (i, &g) in got.iter().enumerate() {
                assert_eq!(
                    g,
                    at(first + i, c) as f32,
                    "trial {trial} channel {c} sample {i}"
                );
            }
        }
    }
    // Written and read back, `noir eval` runs on it.
    let out = tmp_dir("kolodziej");
    let paths = convert::write_all(&out, &sets[..1]).unwrap();
    let r = run_json(&[
        "eval",
        "ssvep",
        "--npz",
        paths[0].to_str().unwrap(),
        "--method",
        "cca",
        "--window-s",
        "4",
        "--json",
    ]);
    assert_eq!(r["n_trials"], 24);
    assert!(r["accuracy"].as_f64().unwrap() > 0.5, "{r}");
}

#[test]
fn convert_marley_matches_mne() {
    let Some(dir) = shared_eeg("ssvep_marley_dsi") else {
        return;
    };
    let sets = convert::marley(&dir).unwrap();
    let names: Vec<&str> = sets.iter().map(|c| c.file_name.as_str()).collect();
    assert_eq!(
        names,
        [
            "marley_t1.npz",
            "marley_t1_rest.npz",
            "marley_t2.npz",
            "marley_t2_rest.npz"
        ]
    );
    let (t1, t1_rest, t2) = (&sets[0].trials, &sets[1].trials, &sets[2].trials);
    assert_eq!((t1.n_trials, t1.n_channels, t1.n_samples), (15, 24, 1500));
    assert_eq!(t1.sfreq_hz, 300.0);
    assert_eq!(t1.freqs_hz, [8.0, 10.0, 12.0]);
    assert_eq!(t1.labels, [[0; 5], [1; 5], [2; 5]].concat());
    assert_eq!(t1.ch_names[14], "EEG O1-Pz");
    assert_eq!(t1.line_freq_hz(), Some(60.0));
    assert_eq!(t1_rest.class_names, ["rest"]);
    assert_eq!(t1_rest.kind, "ssvep_rest");
    assert_eq!(t1_rest.freqs_hz, [8.0, 10.0, 12.0]);
    assert_eq!(t1_rest.labels, [0; 5]);
    let fp1 = t1.ch_names.iter().position(|n| n == "EEG Fp1-Pz").unwrap();
    let sample = |set: &TrialSet, trial: usize, channel: usize, i: usize| {
        f64::from(set.trial(trial)[channel * set.n_samples + i])
    };
    // mne.io.read_raw_edf(...).get_data() (volts) at these file samples.
    for (got, want, what) in [
        (
            sample(t1, 0, 14, 1000),
            -0.000_162_298_348_948_637_36,
            "t1 Marley_01 O1 @1000",
        ),
        (
            sample(t1, 4, fp1, 1499),
            -0.000_241_797_540_208_136_23,
            "t1 Marley_01 Fp1 @7499",
        ),
        (
            sample(t2, 5, 14, 1000),
            -9.509_903_256_324_961e-5,
            "t2 Marley_03 O1 @1000",
        ),
        (
            sample(t1_rest, 0, 14, 1000),
            -1.409_985_656_300_546_3e-5,
            "t1 baseline O1 @1000",
        ),
    ] {
        assert!(
            (got - want).abs() <= 1e-6 * want.abs(),
            "{what}: {got} vs {want}"
        );
    }
}

#[test]
fn edf_errors_name_the_file() {
    let Some(src) = shared_eeg("ssvep_marley_dsi/wearable_demo_trial1/Marley_01_raw.edf") else {
        return;
    };
    let dir = tmp_dir("edf");
    let bytes = std::fs::read(&src).unwrap();
    let cut = dir.join("cut.edf");
    std::fs::write(&cut, &bytes[..bytes.len() - 10]).unwrap();
    let e = recording::edf::read(&cut).unwrap_err().to_string();
    assert!(e.contains("cut.edf") && e.contains("truncated"), "{e}");
    let rec = recording::edf::read(&src).unwrap();
    assert_eq!(
        (rec.signals.len(), rec.n_records, rec.record_duration_s),
        (26, 59, 0.5)
    );
    assert_eq!(rec.sfreq_hz(14), 300.0);
    assert_eq!(rec.signals[24].label, "Trigger");
    assert!(rec.signals[25].is_annotation());
}

fn mi_fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/physionet_S001_lr_16trials.npz")
}

#[test]
fn mi_json_has_the_fields_and_out_of_fold_predictions() {
    let npz = mi_fixture();
    let r = run_json(&[
        "eval",
        "mi",
        "--npz",
        npz.to_str().unwrap(),
        "--method",
        "csp-qda",
        "--json",
    ]);
    assert_eq!(r["method"], "csp-qda");
    assert_eq!(r["n_trials"], 16);
    assert_eq!(r["folds"], 4);
    let labels = usizes(&r["labels"]);
    assert_eq!(labels, [[0; 8], [1; 8]].concat());
    let predictions = usizes(&r["predictions"]);
    let folds_acc: Vec<f64> = r["fold_accuracy"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a.as_f64().unwrap())
        .collect();
    assert_eq!(folds_acc.len(), 4);
    // Every fold holds 2 trials of each class here, so the mean of the folds is the accuracy.
    let mean = folds_acc.iter().sum::<f64>() / 4.0;
    assert!((mean - r["accuracy"].as_f64().unwrap()).abs() < 1e-12);
    let correct = labels
        .iter()
        .zip(&predictions)
        .filter(|(l, p)| l == p)
        .count();
    assert_eq!(r["accuracy"].as_f64().unwrap(), correct as f64 / 16.0);
    assert!(r["decode_ms"]["p95"].as_f64().unwrap() >= r["decode_ms"]["median"].as_f64().unwrap());

    // The same predictions as fitting and predicting fold by fold directly.
    let set = recording::read_trials(&npz).unwrap();
    let fold_of = folds::assign(&set.labels, 4).unwrap();
    let all: Vec<usize> = (0..set.n_channels).collect();
    let trials: Vec<Vec<f64>> = (0..16)
        .map(|t| set.window(t, &all, 0, set.n_samples))
        .collect();
    for method in noir_decode::MiMethod::ALL {
        let report = eval::mi(&set, &eval::MiEvalOptions::new(method), &|_, _| {}).unwrap();
        let config = noir_decode::MiConfig::new(method, set.sfreq_hz);
        for fold in 0..4 {
            let train: Vec<usize> = (0..16).filter(|&i| fold_of[i] != fold).collect();
            let x: Vec<&[f64]> = train.iter().map(|&i| trials[i].as_slice()).collect();
            let y: Vec<usize> = train.iter().map(|&i| set.labels[i]).collect();
            let model = noir_decode::FittedMi::fit(&config, &x, &y, set.n_channels).unwrap();
            for t in (0..16).filter(|&i| fold_of[i] == fold) {
                assert_eq!(
                    report.predictions[t],
                    model.predict(&trials[t]).unwrap(),
                    "{method} trial {t}"
                );
            }
        }
        if method == noir_decode::MiMethod::CspQda {
            assert_eq!(report.predictions, predictions, "binary and library agree");
        }
    }
}

#[test]
fn mi_bad_options_and_report() {
    let set = recording::read_trials(&mi_fixture()).unwrap();
    let opts = eval::MiEvalOptions {
        folds: 9,
        ..eval::MiEvalOptions::new(noir_decode::MiMethod::CspLda)
    };
    let e = eval::mi(&set, &opts, &|_, _| {}).unwrap_err().to_string();
    assert!(
        e.contains("physionet_S001_lr_16trials.npz") && e.contains("fewer than the 9 folds"),
        "{e}"
    );
    let out = noir()
        .args(["eval", "mi", "--method", "csp-svm", "--npz"])
        .arg(mi_fixture())
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("csp-svm"));

    let dir = tmp_dir("mi-report");
    let out = noir()
        .args([
            "eval",
            "mi",
            "--method",
            "csp-lda",
            "--channels",
            "C3,Cz,C4",
            "--report",
        ])
        .arg(&dir)
        .arg("--npz")
        .arg(mi_fixture())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let table = String::from_utf8(out.stdout).unwrap();
    assert!(
        table.contains("left_fist") && table.contains("per fold"),
        "{table}"
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["channels"], serde_json::json!(["C3", "Cz", "C4"]));
    assert!(dir.join("confusion.svg").is_file() && !dir.join("accuracy_vs_window.svg").exists());
    let index = std::fs::read_to_string(dir.join("index.md")).unwrap();
    assert!(
        index.contains("(report.json)") && index.contains("(confusion.svg)"),
        "{index}"
    );
}
