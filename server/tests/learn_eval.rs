//! `noir learn eval` end to end, small: CookPasta's dataset rendered by the simulator camera
//! (3 training and 2 held-out observations per pair and split), encoded by the real
//! EfficientNet-Lite0 through the real ONNX Runtime, a small retrieval MLP trained for a few
//! epochs. Without the model, the runtime or a camera the test says "SKIPPED: ..." and what is
//! missing; under CI (`CI` set) a missing piece fails instead.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)] // test code

use std::process::Command;

use noir_learn::{LearnConfig, RetrievalConfig};
use noir_server::learning::dataset::{DatasetConfig, Split};
use noir_server::learning::eval::{self, EvalConfig};

fn skip(what: &str) {
    assert!(
        std::env::var_os("CI").is_none(),
        "CI must run the learning eval, but {what}"
    );
    eprintln!("SKIPPED: {what}");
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
    let model = learn.encoder.model_path();
    if !model.is_file() {
        return skip(&format!(
            "the encoder {} is missing (../shared/models beside the repository)",
            model.display()
        ));
    }
    if let Err(e) = noir_onnx::runtime::locate(None) {
        return skip(&format!("no ONNX Runtime library: {e}"));
    }
    if let Err(e) = noir_server::camera::Camera::new(8, 8) {
        return skip(&format!("no camera on this machine: {e}"));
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
        stderr.contains("/nonexistent/encoder.onnx") && stderr.contains("../shared/models"),
        "{stderr}"
    );
    assert!(
        !stderr.contains("rendering"),
        "rendered before finding the model: {stderr}"
    );
}
