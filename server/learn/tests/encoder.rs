//! The real EfficientNet-Lite0 (../shared/models/efficientnet_lite0.onnx) through the real ONNX
//! Runtime (scripts/setup's onnxruntime wheel) on the CC0 images in ../shared/data/images, then
//! retrieval over its features, and the errors for a missing model or a model that does not fit
//! the config. Without the model, the images or the library a test prints "skipped: ..." naming
//! what is missing; under CI (`CI` set), where setup has run and ../shared is laid out, a
//! missing piece fails instead.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)] // test code

use std::path::PathBuf;
use std::sync::{Mutex, MutexGuard, OnceLock};

use noir_learn::{
    Encoder, EncoderConfig, Label, LearnError, OnnxEncoder, RetrievalConfig, RetrievalModel,
    RgbImage, Sample,
};
use noir_onnx::{models_dir, runtime, workspace_root};

const IMAGES: [&str; 3] = ["coffee.png", "chelsea.png", "astronaut.png"];

fn images_dir() -> PathBuf {
    workspace_root().join("../shared/data/images")
}

/// Skip (saying why) outside CI; fail under CI, where everything must be present.
fn skip(what: &str) {
    noir_testkit::skip("the encoder tests", what);
}

/// One encoder for all tests; `None` when something is missing, after saying what.
fn encoder() -> Option<MutexGuard<'static, OnnxEncoder>> {
    static ENCODER: OnceLock<Result<Mutex<OnnxEncoder>, String>> = OnceLock::new();
    let made = ENCODER.get_or_init(|| {
        let config = EncoderConfig::default();
        let model = config.model_path();
        if !model.is_file() {
            return Err(format!(
                "the encoder model {} is missing (../shared/models beside the repository)",
                model.display()
            ));
        }
        if let Err(e) = runtime::locate(None) {
            return Err(format!("no ONNX Runtime library: {e}"));
        }
        OnnxEncoder::open(&config)
            .map(Mutex::new)
            .map_err(|e| panic!("the model and the runtime are present but do not load: {e}"))
    });
    match made {
        Ok(e) => Some(e.lock().unwrap_or_else(|p| p.into_inner())),
        Err(why) => {
            skip(why);
            None
        }
    }
}

fn image(name: &str) -> Option<RgbImage> {
    let path = images_dir().join(name);
    if !path.is_file() {
        skip(&format!("the image {} is missing", path.display()));
        return None;
    }
    Some(RgbImage::read_png(&path).unwrap())
}

#[test]
fn efficientnet_features_are_1280_finite_values_and_coffee_is_espresso() {
    let Some(mut encoder) = encoder() else { return };
    assert_eq!(encoder.dim(), 1280);
    assert_eq!(encoder.name(), "efficientnet_lite0.onnx:features");
    let mut all = Vec::new();
    for name in IMAGES {
        let Some(img) = image(name) else { return };
        let features = encoder.encode(&img).unwrap();
        assert_eq!(features.len(), 1280, "{name}");
        assert!(features.iter().all(|v| v.is_finite()), "{name}");
        // Pooled after ReLU6: in [0, 6], and not all zero.
        assert!(features.iter().all(|v| (0.0..=6.0).contains(v)), "{name}");
        assert!(features.iter().any(|&v| v > 0.1), "{name}");
        all.push(features);
    }
    // Different images, different features.
    assert_ne!(all[0], all[1]);
    let Some(coffee) = image("coffee.png") else {
        return;
    };
    let [features, logits] =
        <[Vec<f32>; 2]>::try_from(encoder.outputs(&coffee, &["features", "logits"]).unwrap())
            .unwrap();
    assert_eq!(features, all[0], "the same image encodes the same");
    assert_eq!(logits.len(), 1000);
    let top = (0..logits.len())
        .max_by(|&a, &b| logits[a].total_cmp(&logits[b]))
        .unwrap();
    assert_eq!(top, 967, "coffee.png should be ImageNet 967 (espresso)");
}

#[test]
fn retrieval_over_real_features_finds_the_same_scene_under_changes() {
    let Some(mut encoder) = encoder() else { return };
    // Three "scenes" (one image each), each seen as 6 crops; a held-out crop of each must be
    // retrieved as its scene.
    let mut train = Vec::new();
    let mut held_out = Vec::new();
    for (k, name) in IMAGES.iter().enumerate() {
        let Some(img) = image(name) else { return };
        for c in 0..7 {
            let crop = crop(&img, c);
            let sample = Sample {
                features: encoder.encode(&crop).unwrap(),
                label: Label::new(format!("object{k}"), "pick"),
            };
            if c == 3 {
                held_out.push(sample)
            } else {
                train.push(sample)
            }
        }
    }
    let config = RetrievalConfig {
        hidden: vec![64],
        output: 32,
        epochs: 20,
        batch_size: 6,
        ..RetrievalConfig::default()
    };
    let (model, report) = RetrievalModel::train(&config, &train).unwrap();
    assert!(
        report.epoch_loss.last() < report.epoch_loss.first(),
        "{:?}",
        report.epoch_loss
    );
    for s in &held_out {
        let got = model.suggest(&s.features).unwrap();
        assert_eq!(got.label, s.label, "{got:?}");
    }
}

/// The `c`-th of 7 crops: 80% of the image, the window moving along the diagonal.
fn crop(img: &RgbImage, c: usize) -> RgbImage {
    let (w, h) = (img.width_px() as usize, img.height_px() as usize);
    let (cw, ch) = (w * 4 / 5, h * 4 / 5);
    let (x0, y0) = ((w - cw) * c / 6, (h - ch) * c / 6);
    let mut rgb = Vec::with_capacity(cw * ch * 3);
    for y in y0..y0 + ch {
        rgb.extend_from_slice(&img.rgb()[(y * w + x0) * 3..(y * w + x0 + cw) * 3]);
    }
    RgbImage::new(cw as u32, ch as u32, rgb).unwrap()
}

#[test]
fn a_missing_model_names_the_path_and_the_way_out() {
    let config = EncoderConfig {
        model: Some("/nonexistent/r3m.onnx".into()),
        ..EncoderConfig::default()
    };
    let err = OnnxEncoder::open(&config).unwrap_err();
    let text = err.to_string();
    assert!(matches!(err, LearnError::ModelNotFound { .. }), "{text}");
    assert!(text.contains("/nonexistent/r3m.onnx"), "{text}");
    assert!(
        text.contains("learn.encoder.model") && text.contains("NOIR_MODELS_DIR"),
        "{text}"
    );
}

#[test]
fn a_model_that_does_not_fit_the_config_names_what() {
    let model = models_dir().join("efficientnet_lite0.onnx");
    if !model.is_file() || runtime::locate(None).is_err() {
        return skip(&format!("needs {} and ONNX Runtime", model.display()));
    }
    let open = |config: EncoderConfig| OnnxEncoder::open(&config).unwrap_err().to_string();
    let e = open(EncoderConfig {
        output: "embedding".into(),
        ..EncoderConfig::default()
    });
    assert!(
        e.contains("`embedding`") && e.contains("`features`") && e.contains("`logits`"),
        "{e}"
    );
    let e = open(EncoderConfig {
        input_width_px: 300,
        ..EncoderConfig::default()
    });
    assert!(
        e.contains("224") && e.contains("300") && e.contains("input_width_px"),
        "{e}"
    );
    let e = open(EncoderConfig {
        input: Some("pixels".into()),
        ..EncoderConfig::default()
    });
    assert!(e.contains("`pixels`"), "{e}");
    // The SSD detector has an image input but its outputs are not one vector.
    let ssd = models_dir().join("ssd_oidv4.onnx");
    if ssd.is_file() {
        let e = open(EncoderConfig {
            model: Some(ssd),
            output: "raw_outputs/class_predictions".into(),
            input_width_px: 300,
            input_height_px: 300,
            ..EncoderConfig::default()
        });
        assert!(e.contains("one feature vector"), "{e}");
    }
}
