//! The session's learning on real pictures: CookPasta's stages rendered by the simulator camera
//! at the session's 640×480, compared by the real EfficientNet-Lite0 through the real ONNX
//! Runtime, with the embedded config's `[session.learning]` thresholds. One remembered scene
//! per (object, skill), as after a participant's first session; then new renderings of the same
//! stages (jittered, and with the objects moved) must get that stage's choice proposed, and
//! hardly ever a wrong one. Without the model, the runtime or a camera the test says
//! "SKIPPED: ..."; under CI (`CI` set) a missing piece fails instead.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)] // test code

use noir_server::learning::dataset::{self, DatasetConfig, Split};
use noir_server::session::habits::Habits;

fn skip(what: &str) {
    assert!(
        std::env::var_os("CI").is_none(),
        "CI must run the learning test, but {what}"
    );
    eprintln!("SKIPPED: {what}");
}

#[test]
fn a_scene_like_a_remembered_one_gets_its_choice_proposed() {
    let config = noir_server::Config::embedded().unwrap();
    let model = config.learn.encoder.model_path();
    if !model.is_file() {
        return skip(&format!("the encoder {} is missing", model.display()));
    }
    if let Err(e) = noir_onnx::runtime::locate(None) {
        return skip(&format!("no ONNX Runtime library: {e}"));
    }
    if let Err(e) = noir_server::camera::Camera::new(8, 8) {
        return skip(&format!("no camera on this machine: {e}"));
    }
    let observations = dataset::generate(
        &DatasetConfig {
            train_per_label: 1,
            test_per_label: 3,
            width_px: 640,
            height_px: 480,
            ..DatasetConfig::default()
        },
        |_| {},
    )
    .unwrap();
    let dir = std::env::temp_dir().join(format!("noir-habits-test-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let encoder = noir_learn::OnnxEncoder::open(&config.learn.encoder).unwrap();
    let mut habits = Habits::open(
        &dir,
        "P",
        Box::new(encoder),
        config.session.learning.clone(),
    )
    .unwrap();
    let mut offered: Vec<String> = Vec::new();
    for o in observations.iter().filter(|o| o.split == Split::Train) {
        let features = habits.encode(&o.image).unwrap();
        habits
            .remember(
                0,
                "CookPasta",
                &o.label.object,
                &o.label.skill,
                Vec::new(),
                &features,
                b"",
            )
            .unwrap();
        if !offered.contains(&o.label.object) {
            offered.push(o.label.object.clone());
        }
    }
    assert_eq!(
        habits.memory().len(),
        6,
        "CookPasta's six (object, skill) pairs"
    );
    for split in [Split::Base, Split::Position] {
        let (mut right, mut wrong, mut none) = (0, 0, 0);
        for o in observations.iter().filter(|o| o.split == split) {
            let features = habits.encode(&o.image).unwrap();
            match habits.suggest(&features, &offered) {
                Some((s, d)) => {
                    let ok = s.object_id == o.label.object && s.skill == o.label.skill;
                    eprintln!(
                        "{split:?} stage {} {:?}: {} {} confidence {:.2} distance {d:.4}{}",
                        o.stage,
                        o.label,
                        s.skill,
                        s.object_id,
                        s.confidence,
                        if ok { "" } else { "  WRONG" }
                    );
                    if ok {
                        right += 1;
                    } else {
                        wrong += 1;
                    }
                }
                None => {
                    eprintln!("{split:?} stage {} {:?}: none", o.stage, o.label);
                    none += 1;
                }
            }
        }
        eprintln!("{split:?}: {right} right, {wrong} wrong, {none} not proposed");
        let n = right + wrong + none;
        assert!(
            wrong * 10 <= n,
            "{split:?}: {wrong} of {n} proposals were wrong"
        );
        if split == Split::Base {
            assert!(
                right * 10 >= n * 8,
                "{split:?}: only {right} of {n} proposed right"
            );
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}
