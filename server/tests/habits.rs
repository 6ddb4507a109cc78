//! The session's learning on real pictures: CookPasta's stages rendered by the simulator camera
//! at the session's 640×480, compared by the real EfficientNet-Lite0 through the real ONNX
//! Runtime, with the embedded config's `[session.learning]` thresholds. One remembered scene
//! per (object, skill), as after a participant's first session; then new renderings of the same
//! stages (jittered, and with the objects moved) must get that stage's choice proposed, and
//! hardly ever a wrong one. Without the model, the runtime or a camera the test says
//! "SKIPPED: ..."; under CI (`CI` set) a missing piece fails instead.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)] // test code

use noir_learn::RgbImage;
use noir_server::learning::dataset::{self, DatasetConfig, Split};
use noir_server::session::habits::{ChosenPosition, CursorStart, Habits, PointMaps};

fn png(image: &RgbImage) -> Vec<u8> {
    let mut out = Vec::new();
    let mut encoder = png::Encoder::new(&mut out, image.width_px(), image.height_px());
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().unwrap();
    writer.write_image_data(image.rgb()).unwrap();
    writer.finish().unwrap();
    out
}

fn skip(what: &str) {
    noir_testkit::skip("the learning test", what);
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
    let points = &config.learn.points;
    let maps = PointMaps {
        maps: noir_learn::OnnxFeatureMaps::open(points).unwrap(),
        window_cells: points.window_cells,
        refine: points.refine,
    };
    let mut habits = Habits::open(
        &dir,
        "P",
        Box::new(encoder),
        config.session.learning.clone(),
    )
    .unwrap()
    .with_points(maps);
    let mut offered: Vec<String> = Vec::new();
    let (w, h) = (640.0, 480.0);
    for o in observations.iter().filter(|o| o.split == Split::Train) {
        let features = habits.encode(&o.image).unwrap();
        // The chosen point as the session keeps it; its "robot frame" here is the image
        // fractions themselves, so a predicted start can be compared with the true point.
        let positions = o
            .point_px
            .map(|p| {
                let frac = [p[0] / w, p[1] / h];
                vec![ChosenPosition {
                    param: "position".into(),
                    position_m: [frac[0], frac[1], 0.0],
                    image_frac: Some(frac),
                }]
            })
            .unwrap_or_default();
        habits
            .remember(
                0,
                "CookPasta",
                &o.label.object,
                &o.label.skill,
                positions,
                &features,
                &png(&o.image),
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
    // The cursor's start: the remembered point found on the new scene, against the point as it
    // was, in pixels from where the step's point really is.
    for split in [Split::Base, Split::Position] {
        let (mut predicted_px, mut remembered_px, mut n, mut n_found) = (0.0, 0.0, 0, 0);
        for o in observations.iter().filter(|o| o.split == split) {
            let Some(truth) = o.point_px else { continue };
            let features = habits.encode(&o.image).unwrap();
            let start = habits
                .cursor_start(
                    &features,
                    Some(&o.image),
                    (&o.label.object, &o.label.skill, "position"),
                    |frac, z| Some([frac[0], frac[1], z]),
                )
                .unwrap();
            let error = |p: [f64; 3]| (p[0] * w - truth[0]).hypot(p[1] * h - truth[1]);
            predicted_px += error(start.position_m());
            if let CursorStart::Predicted { score, .. } = start {
                n_found += 1;
                eprintln!(
                    "{split:?} stage {}: match {score:.2}, {:.1} px",
                    o.stage,
                    error(start.position_m())
                );
            }
            let plain = habits
                .cursor_start(
                    &features,
                    None,
                    (&o.label.object, &o.label.skill, "position"),
                    |_, _| None,
                )
                .unwrap();
            remembered_px += error(plain.position_m());
            n += 1;
        }
        let (predicted_px, remembered_px) = (predicted_px / n as f64, remembered_px / n as f64);
        eprintln!(
            "{split:?}: cursor start {predicted_px:.1} px from the point found on the scene \
             ({n_found} of {n} found, the others as remembered), {remembered_px:.1} px all as \
             remembered"
        );
        assert!(n >= 10, "{split:?}: only {n} positions");
        assert!(
            n_found * 2 >= n,
            "{split:?}: only {n_found} of {n} found on the scene"
        );
        if split == Split::Position {
            assert!(
                predicted_px < remembered_px,
                "{split:?}: predicted {predicted_px:.1} px, remembered {remembered_px:.1} px"
            );
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}
