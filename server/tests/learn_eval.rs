//! `noir learn eval` end to end, small: CookPasta's dataset rendered by the simulator camera
//! (3 training and 2 held-out observations per pair and split), encoded by the real
//! EfficientNet-Lite0 through the real ONNX Runtime, a small retrieval MLP trained for a few
//! epochs; and the one-shot point prediction on its own (2 training and 3 held-out observations
//! per pair and split), EfficientNet-Lite0's 14×14 stage output against the random baselines.
//! Without the model, the runtime or a camera the test says "SKIPPED: ..." and what is
//! missing; under CI (`CI` set) a missing piece fails instead.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)] // test code

use std::process::Command;

use noir_learn::{LearnConfig, RetrievalConfig};
use noir_server::learning::dataset::{DatasetConfig, Split};
use noir_server::learning::eval::{self, EvalConfig};

fn skip(what: &str) {
    noir_testkit::skip("the learning eval", what);
}

/// Why the learning eval cannot run here, if it cannot.
fn missing(learn: &LearnConfig) -> Option<String> {
    let model = learn.encoder.model_path();
    if !model.is_file() {
        return Some(format!(
            "the encoder {} is missing (../shared/models beside the repository)",
            model.display()
        ));
    }
    if let Err(e) = noir_onnx::runtime::locate(None) {
        return Some(format!("no ONNX Runtime library: {e}"));
    }
    if let Err(e) = noir_server::camera::Camera::new(8, 8) {
        return Some(format!("no camera on this machine: {e}"));
    }
    None
}

#[test]
fn one_shot_points_beat_random_on_every_split() {
    let learn = LearnConfig::default();
    if let Some(why) = missing(&learn) {
        return skip(&why);
    }
    let config = EvalConfig {
        dataset: DatasetConfig {
            train_per_label: 2,
            test_per_label: 3,
            width_px: 160,
            height_px: 120,
            ..DatasetConfig::default()
        },
        learn,
    };
    let report = eval::run_points(&config, |line| eprintln!("{line}")).unwrap();
    eprintln!("{}", report.markdown());
    // Seven stages, each with a position: the knob's two pushes are remembered apart.
    assert_eq!(report.n_examples, 7);
    assert_eq!(report.map, [14, 14, 80]);
    assert_eq!(report.splits.len(), 5);
    for s in &report.splits {
        assert_eq!(s.n, 18, "{:?}", s.split);
        assert!(
            s.feature.mse_px2 < s.random.mse_px2 / 5.0,
            "{:?}: feature {:.0} px² vs random {:.0} px² (a fifth of it at most)",
            s.split,
            s.feature.mse_px2,
            s.random.mse_px2
        );
    }
    let json = serde_json::to_value(&report).unwrap();
    for key in [
        "random",
        "random_on_mask",
        "pixel",
        "feature_cell",
        "feature",
    ] {
        let v = json["splits"][0][key]["mse_px2"].as_f64().unwrap();
        assert!(v.is_finite() && v >= 0.0, "{key} = {v}");
    }
}

#[test]
fn retrieval_beats_random_and_every_split_is_reported() {
    let learn = LearnConfig {
        retrieval: RetrievalConfig {
            hidden: vec![64, 64],
            output: 32,
            batch_size: 8,
            epochs: 8,
            ..RetrievalConfig::default()
        },
        ..LearnConfig::default()
    };
    if let Some(why) = missing(&learn) {
        return skip(&why);
    }
    let config = EvalConfig {
        dataset: DatasetConfig {
            train_per_label: 3,
            test_per_label: 2,
            width_px: 160,
            height_px: 120,
            ..DatasetConfig::default()
        },
        learn,
    };
    let report = eval::run(&config, |line| eprintln!("{line}")).unwrap();
    eprintln!("{}", report.markdown());
    assert_eq!(report.labels.len(), 6);
    assert_eq!(report.n_train, 18);
    let base = &report.splits[0];
    assert_eq!((base.split, base.n), (Split::Base, 12));
    assert!(
        base.retrieval > base.random + 0.3,
        "retrieval {} vs random {}",
        base.retrieval,
        base.random
    );
    assert!((base.random - 1.0 / 6.0).abs() < 1e-9);
    let json = serde_json::to_value(&report).unwrap();
    let splits: Vec<&str> = json["splits"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["split"].as_str().unwrap())
        .collect();
    assert_eq!(splits, ["base", "position", "pose", "instance", "context"]);
    assert_eq!(json["points"]["splits"].as_array().unwrap().len(), 5);
    for s in json["splits"].as_array().unwrap() {
        for key in ["n", "random", "classifier", "retrieval", "mean_confidence"] {
            let v = s[key].as_f64().unwrap();
            assert!((0.0..=12.0).contains(&v), "{key} = {v}");
        }
    }
}

#[test]
fn a_missing_encoder_is_named_with_what_to_do() {
    let out = Command::new(env!("CARGO_BIN_EXE_noir"))
        .args(["learn", "eval", "--model", "/nonexistent/encoder.onnx"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("/nonexistent/encoder.onnx") && stderr.contains("learn.encoder.model"),
        "{stderr}"
    );
    assert!(
        !stderr.contains("rendering"),
        "rendered before finding the model: {stderr}"
    );
}
