//! The real SSD-MobileNetV2 (../shared/models/ssd_oidv4.onnx) through the real ONNX Runtime
//! (scripts/setup's onnxruntime wheel) on the CC0 images in ../shared/data/images, and the
//! errors for bad input. Without the model, the images or the library each test says
//! "SKIPPED: ..." and what is missing; under CI (`CI` set), where setup has run and ../shared is
//! laid out, a missing piece fails instead.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)] // test code

use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard, OnceLock};

use noir_server::perception::config::{models_dir, workspace_root};
use noir_server::perception::{
    Detection, Detector, MaskKind, OnnxError, PerceptionConfig, PerceptionError, RgbImage,
    SsdDetector, open_detector, runtime,
};

fn images_dir() -> PathBuf {
    workspace_root().join("../shared/data/images")
}

/// Skip (saying why) outside CI; fail under CI, where everything must be present.
fn skip(what: &str) {
    noir_testkit::skip("the perception tests", what);
}

/// One detector for all tests (loading the model takes a moment); `None` when something is
/// missing, after saying what.
fn detector() -> Option<MutexGuard<'static, SsdDetector>> {
    static DETECTOR: OnceLock<Result<Mutex<SsdDetector>, String>> = OnceLock::new();
    let made = DETECTOR.get_or_init(|| {
        let config = PerceptionConfig::default();
        let model = config.model_path();
        if !model.is_file() {
            return Err(format!(
                "the SSD model {} is missing (../shared/models beside the repository)",
                model.display()
            ));
        }
        if let Err(e) = runtime::locate(None) {
            return Err(format!("no ONNX Runtime library: {e}"));
        }
        SsdDetector::open(&config)
            .map(Mutex::new)
            .map_err(|e| panic!("the model and the runtime are present but do not load: {e}"))
    });
    match made {
        Ok(d) => Some(d.lock().unwrap_or_else(|p| p.into_inner())),
        Err(why) => {
            skip(why);
            None
        }
    }
}

fn image(name: &str) -> Option<RgbImage> {
    let path = images_dir().join(name);
    if !path.is_file() {
        skip(&format!("test image {} is missing", path.display()));
        return None;
    }
    Some(RgbImage::read_png(&path).unwrap())
}

fn print(name: &str, image: &RgbImage, found: &[Detection]) {
    eprintln!(
        "{name} ({}×{} px): {} detections",
        image.width_px(),
        image.height_px(),
        found.len()
    );
    for d in found {
        let b = &d.bbox_px;
        eprintln!(
            "  {:<14} {:.3}  x {:6.1}..{:6.1}  y {:6.1}..{:6.1}  mask {} px",
            d.label,
            d.score,
            b.x_min_px,
            b.x_max_px,
            b.y_min_px,
            b.y_max_px,
            d.mask.area_px()
        );
    }
}

/// Detect in `name`, check what every detection must satisfy, print them, and return the
/// detections with the one labelled `want` (case-insensitive substring) ranked at most `top`.
fn detect_expecting(name: &str, want: &str, top: usize) -> Option<(RgbImage, Vec<Detection>)> {
    let mut det = detector()?;
    let img = image(name)?;
    let found = det.detect(&img).unwrap();
    print(name, &img, &found);
    let (w, h) = (img.width_px() as f32, img.height_px() as f32);
    for pair in found.windows(2) {
        assert!(pair[0].score >= pair[1].score, "not sorted: {found:?}");
    }
    for d in &found {
        let b = &d.bbox_px;
        assert!(d.score >= 0.3 && d.score <= 1.0, "{d:?}");
        assert!(
            0.0 <= b.x_min_px && b.x_min_px < b.x_max_px && b.x_max_px <= w,
            "{d:?}"
        );
        assert!(
            0.0 <= b.y_min_px && b.y_min_px < b.y_max_px && b.y_max_px <= h,
            "{d:?}"
        );
        assert_ne!(d.class_id, 0, "background reported: {d:?}");
        assert_eq!(d.label, det.labels()[d.class_id]);
        // A box detector's mask is its box: area within a pixel row/column of the box's.
        assert_eq!(det.mask_kind(), MaskKind::Box);
        assert_eq!(d.mask.inside.len(), (w * h) as usize);
        let slack = b.width_px() + b.height_px() + 1.0;
        assert!(
            (d.mask.area_px() as f32 - b.area_px2()).abs() <= slack,
            "{d:?}"
        );
    }
    let rank = found
        .iter()
        .position(|d| d.label.to_lowercase().contains(want))
        .unwrap_or_else(|| panic!("{name}: no `{want}` among {found:?}"));
    assert!(rank < top, "{name}: `{want}` only at rank {rank}");
    Some((img, found))
}

#[test]
fn coffee_gives_a_cup() {
    let Some((img, found)) = detect_expecting("coffee.png", "cup", 3) else {
        return;
    };
    // The cup and saucer fill the middle of the photo: the cup's box is large and central.
    let cup = found.iter().find(|d| d.label.contains("cup")).unwrap();
    let b = &cup.bbox_px;
    let (cx, cy) = (
        (b.x_min_px + b.x_max_px) / 2.0,
        (b.y_min_px + b.y_max_px) / 2.0,
    );
    let (w, h) = (img.width_px() as f32, img.height_px() as f32);
    assert!(
        cx > 0.25 * w && cx < 0.75 * w && cy > 0.2 * h && cy < 0.8 * h,
        "{cup:?}"
    );
    assert!(b.area_px2() > 0.1 * w * h, "{cup:?}");
}

#[test]
fn astronaut_gives_a_person() {
    let Some((img, found)) = detect_expecting("astronaut.png", "person", 3) else {
        return;
    };
    let person = found.iter().find(|d| d.label == "Person").unwrap();
    assert!(person.bbox_px.area_px2() > 0.2 * (img.width_px() * img.height_px()) as f32);
}

#[test]
fn chelsea_gives_a_cat() {
    let Some((img, found)) = detect_expecting("chelsea.png", "cat", 1) else {
        return;
    };
    let cat = &found[0];
    assert_eq!(cat.label, "Cat");
    assert!(cat.score > 0.6, "{cat:?}");
    assert!(cat.bbox_px.area_px2() > 0.2 * (img.width_px() * img.height_px()) as f32);
}

#[test]
fn a_higher_threshold_keeps_fewer_and_nothing_below_it() {
    let Some(mut det) = detector() else { return };
    let Some(img) = image("coffee.png") else {
        return;
    };
    det.set_score_min(0.05).unwrap();
    let many = det.detect(&img);
    det.set_score_min(0.5).unwrap();
    let few = det.detect(&img);
    det.set_score_min(PerceptionConfig::default().score_min)
        .unwrap();
    let (many, few) = (many.unwrap(), few.unwrap());
    eprintln!("coffee.png: {} at 0.05, {} at 0.5", many.len(), few.len());
    assert!(many.len() > few.len());
    assert!(few.iter().all(|d| d.score >= 0.5));
    assert!(det.set_score_min(1.5).is_err());
    // Same image, same model: the same detections every time.
    let again = det.detect(&img).unwrap();
    assert_eq!(again, det.detect(&img).unwrap());
}

#[test]
fn an_image_that_is_not_png_is_named() {
    let path = std::env::temp_dir().join(format!("noir-not-a-png-{}.png", std::process::id()));
    std::fs::write(&path, "hello").unwrap();
    let err = RgbImage::read_png(&path).unwrap_err();
    std::fs::remove_file(&path).unwrap();
    let text = err.to_string();
    assert!(text.contains(&path.display().to_string()), "{text}");
    assert!(matches!(err, OnnxError::ImageDecode { .. }), "{text}");
    let missing = Path::new("/nonexistent/scene.png");
    let text = RgbImage::read_png(missing).unwrap_err().to_string();
    assert!(text.contains("/nonexistent/scene.png"), "{text}");
}

#[test]
fn a_missing_model_says_where_it_looked() {
    let config = PerceptionConfig {
        model: Some(PathBuf::from("/nonexistent/ssd.onnx")),
        ..PerceptionConfig::default()
    };
    let err = open_detector(&config).unwrap_err();
    let text = err.to_string();
    assert!(
        matches!(err, PerceptionError::ModelNotFound { .. }),
        "{text}"
    );
    assert!(
        text.contains("/nonexistent/ssd.onnx") && text.contains("NOIR_MODELS_DIR"),
        "{text}"
    );
}

#[test]
fn a_model_with_the_wrong_input_is_refused_naming_it() {
    // A real ONNX model of another shape: EfficientNet-Lite0 takes (1, 3, 224, 224).
    let Some(_loaded) = detector() else { return };
    let other = models_dir().join("efficientnet_lite0.onnx");
    if !other.is_file() {
        skip(&format!("{} is missing", other.display()));
        return;
    }
    let config = PerceptionConfig {
        model: Some(other.clone()),
        labels: Some(models_dir().join("labelmap.txt")),
        ..PerceptionConfig::default()
    };
    let err = SsdDetector::open(&config).unwrap_err();
    let text = err.to_string();
    eprintln!("{text}");
    assert!(matches!(err, PerceptionError::ModelShape { .. }), "{text}");
    assert!(
        text.contains("efficientnet_lite0.onnx") && text.contains("224"),
        "{text}"
    );
}

#[test]
fn a_file_that_is_not_a_model_is_refused_naming_it() {
    let Some(_loaded) = detector() else { return };
    let Some(_) = image("coffee.png") else { return };
    let config = PerceptionConfig {
        model: Some(images_dir().join("coffee.png")),
        labels: Some(models_dir().join("labelmap.txt")),
        ..PerceptionConfig::default()
    };
    let text = SsdDetector::open(&config).unwrap_err().to_string();
    assert!(text.contains("coffee.png"), "{text}");
}

#[test]
fn the_segmenter_hooks_are_named_until_built() {
    let config = PerceptionConfig::from_toml(
        "[perception]\ndetector = \"sam\"\nmodel = \"sam_vit_b.onnx\"\n",
        Path::new("lab.toml"),
    )
    .unwrap();
    let text = open_detector(&config).unwrap_err().to_string();
    assert!(
        text.contains("sam") && text.contains("sam_vit_b.onnx"),
        "{text}"
    );
}

#[test]
fn runtime_build_is_reported() {
    if detector().is_none() {
        return;
    }
    let info = runtime::build_info().unwrap();
    eprintln!("{info}");
    assert!(info.contains("git-branch"), "{info}");
}

#[test]
fn noir_detect_prints_the_cup_as_json_and_as_a_table() {
    if detector().is_none() {
        return;
    }
    let coffee = images_dir().join("coffee.png");
    let run = |extra: &[&str]| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_noir"))
            .arg("detect")
            .arg(&coffee)
            .args(extra)
            .output()
            .unwrap();
        let stdout = String::from_utf8(out.stdout).unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
        (out.status.success(), stdout, stderr)
    };
    let (ok, stdout, stderr) = run(&["--json", "--min-score", "0.2"]);
    assert!(ok, "{stderr}");
    let report: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    eprintln!("{report}");
    assert_eq!(report["width_px"], 600);
    let detections = report["detections"].as_array().unwrap();
    assert!(
        detections.iter().any(|d| d["label"] == "Coffee cup"),
        "{report}"
    );
    assert!(
        detections
            .iter()
            .all(|d| d["score"].as_f64().unwrap() >= 0.2)
    );
    assert!(detections[0]["bbox_px"]["x_max_px"].as_f64().unwrap() > 0.0);
    let (ok, table, stderr) = run(&[]);
    assert!(ok, "{stderr}");
    eprintln!("{table}");
    assert!(
        table.contains("Coffee cup") && table.contains("x_min_px"),
        "{table}"
    );
    // A bad threshold and a non-PNG fail with the reason, not a panic.
    let (ok, _, stderr) = run(&["--min-score", "2"]);
    assert!(!ok && stderr.contains("score_min"), "{stderr}");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_noir"))
        .args(["detect", "Cargo.toml"])
        .current_dir(workspace_root())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && stderr.contains("Cargo.toml") && stderr.contains("PNG"),
        "{stderr}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
}

#[test]
fn odd_images_give_no_panic_and_masks_of_their_size() {
    let Some(mut det) = detector() else { return };
    for (w, h) in [(1u32, 1u32), (2000, 3), (3, 900)] {
        let img = RgbImage::new(w, h, vec![128; (w * h * 3) as usize]).unwrap();
        let found = det.detect(&img).unwrap();
        eprintln!("{w}×{h} grey: {} detections", found.len());
        assert!(
            found
                .iter()
                .all(|d| d.mask.inside.len() == (w * h) as usize)
        );
    }
}

#[test]
fn a_label_map_that_does_not_fit_the_model_is_named() {
    let Some(_loaded) = detector() else { return };
    let labels = std::env::temp_dir().join(format!("noir-labels-{}.txt", std::process::id()));
    std::fs::write(&labels, "???\nCat\nDog\n").unwrap();
    let config = PerceptionConfig {
        labels: Some(labels.clone()),
        ..PerceptionConfig::default()
    };
    let err = SsdDetector::open(&config).unwrap_err();
    std::fs::remove_file(&labels).unwrap();
    let text = err.to_string();
    assert!(
        matches!(
            err,
            PerceptionError::LabelsCount {
                got: 3,
                expected: 24,
                ..
            }
        ),
        "{text}"
    );
    assert!(
        text.contains("noir-labels-") && text.contains("ssd_oidv4.onnx"),
        "{text}"
    );
}
