//! The two speed targets, with the paper's retrieval model (5 hidden layers of 1024, a
//! 1024-d embedding) over EfficientNet-Lite0's 1280 features:
//! - one suggestion: encode a camera image (coffee.png, 600×400) and retrieve from a memory of
//!   150 entries; target under 30 ms on one core (run as
//!   `RAYON_NUM_THREADS=1 taskset -c 0 cargo bench -p noir-learn`; the encoder uses one thread);
//! - one training epoch on the dataset size: 15 samples for each of 10 object-skill
//!   pairs, batches of 40 (the measured time includes the weights' initialisation and building
//!   the memory, which a real 100-epoch run pays once); target: 100 epochs under 60 s.
//!   `NOIR_BENCH_FULL_TRAIN=1` also times one whole 100-epoch training.
//!
//! The features are synthetic (10 clusters) so the training bench needs no model; the suggestion
//! bench needs ../shared/models/efficientnet_lite0.onnx, ../shared/data/images/coffee.png and the
//! ONNX Runtime library from scripts/setup, and says what it skipped otherwise (the retrieval
//! part alone is still measured).
//!
//! Also one one-shot point prediction: matching a remembered 3×3 window over a 14×14×80 map
//! (EfficientNet-Lite0's `add_92`; synthetic values), and with the backbone's map of coffee.png
//! when the model is there.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)] // bench code

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use noir_learn::{
    Encoder, EncoderConfig, FeatureMap, Label, OnnxEncoder, OnnxFeatureMaps, PointPredictor,
    PointsConfig, RetrievalConfig, RetrievalModel, RgbImage, Sample,
};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{RngCore, SeedableRng};

const FEATURES: usize = 1280;
const PAIRS: usize = 10;
const PER_PAIR: usize = 15;

/// 15 samples of each of 10 labels, 1280 features in [0, 6] as EfficientNet's pooled ReLU6.
fn dataset() -> Vec<Sample> {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut unit = || (rng.next_u32() >> 8) as f32 / (1u32 << 24) as f32;
    let centres: Vec<Vec<f32>> = (0..PAIRS)
        .map(|_| (0..FEATURES).map(|_| 2.0 * unit()).collect())
        .collect();
    let mut samples = Vec::new();
    for (k, centre) in centres.iter().enumerate() {
        for _ in 0..PER_PAIR {
            samples.push(Sample {
                features: centre
                    .iter()
                    .map(|&c| (c + unit() - 0.5).clamp(0.0, 6.0))
                    .collect(),
                label: Label::new(format!("object{}", k / 2), ["pick", "place"][k % 2]),
            });
        }
    }
    samples
}

fn training(c: &mut Criterion) {
    let samples = dataset();
    let one_epoch = RetrievalConfig {
        epochs: 1,
        ..RetrievalConfig::default()
    };
    let mut group = c.benchmark_group("retrieval training");
    group.sample_size(10);
    group.bench_function(
        "1 epoch, 150 samples x 1280 features, MLP 5x1024 -> 1024, batch 40",
        |b| b.iter(|| RetrievalModel::train(black_box(&one_epoch), black_box(&samples)).unwrap()),
    );
    group.finish();
    if std::env::var_os("NOIR_BENCH_FULL_TRAIN").is_some() {
        let (_, report) = RetrievalModel::train(&RetrievalConfig::default(), &samples).unwrap();
        eprintln!(
            "full training: {} epochs in {:.1} s, loss {:.3} -> {:.3}",
            report.epoch_loss.len(),
            report.train_s,
            report.epoch_loss.first().unwrap_or(&f32::NAN),
            report.epoch_loss.last().unwrap_or(&f32::NAN),
        );
    }
}

fn suggestion(c: &mut Criterion) {
    let samples = dataset();
    let config = RetrievalConfig {
        epochs: 1,
        ..RetrievalConfig::default()
    };
    let (model, _) = RetrievalModel::train(&config, &samples).unwrap();
    let mut group = c.benchmark_group("suggestion");
    group.sample_size(50);
    let query = samples[7].features.clone();
    group.bench_function("retrieval only (embed 1280 -> 1024, 150 neighbours)", |b| {
        b.iter(|| model.suggest(black_box(&query)).unwrap())
    });
    let image_path = noir_onnx::workspace_root().join("../shared/data/images/coffee.png");
    let encoder = RgbImage::read_png(&image_path)
        .map_err(|e| e.to_string())
        .and_then(|image| {
            let encoder =
                OnnxEncoder::open(&EncoderConfig::default()).map_err(|e| e.to_string())?;
            Ok((image, encoder))
        });
    match encoder {
        Ok((image, mut encoder)) => {
            group.bench_function("encoder only (efficientnet_lite0, 600x400 image)", |b| {
                b.iter(|| encoder.encode(black_box(&image)).unwrap())
            });
            group.bench_function(
                "encoder + retrieval (efficientnet_lite0, 600x400 image)",
                |b| {
                    b.iter(|| {
                        let features = encoder.encode(black_box(&image)).unwrap();
                        model.suggest(&features).unwrap()
                    })
                },
            );
        }
        Err(e) => eprintln!("skipped: the encoder part of the suggestion bench: {e}"),
    }
    group.finish();
}

fn point(c: &mut Criterion) {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut map = || {
        let values = (0..14 * 14 * 80)
            .map(|_| (rng.next_u32() >> 8) as f32 / (1u32 << 24) as f32)
            .collect();
        FeatureMap::from_cells(values, 80, 14, 14, 320, 240).unwrap()
    };
    let (train, test) = (map(), map());
    let predictor = PointPredictor::remember(&train, [160.0, 120.0], 3, true).unwrap();
    let mut group = c.benchmark_group("one-shot point");
    group.bench_function("predict on a 14x14x80 map, 3x3 window", |b| {
        b.iter(|| predictor.predict(black_box(&test)).unwrap())
    });
    let image = noir_onnx::workspace_root().join("../shared/data/images/coffee.png");
    match (
        OnnxFeatureMaps::open(&PointsConfig::default()),
        RgbImage::read_png(&image),
    ) {
        (Ok(mut maps), Ok(image)) => {
            let remembered = maps.map(&image).unwrap();
            let predictor = PointPredictor::remember(&remembered, [300.0, 200.0], 3, true).unwrap();
            group.bench_function("map coffee.png (add_92) and predict", |b| {
                b.iter(|| {
                    predictor
                        .predict(&maps.map(black_box(&image)).unwrap())
                        .unwrap()
                })
            });
        }
        (Err(e), _) => eprintln!("SKIPPED the backbone's map: {e}"),
        (_, Err(e)) => eprintln!("SKIPPED the backbone's map: {e}"),
    }
    group.finish();
}

criterion_group!(benches, suggestion, training, point);
criterion_main!(benches);
