//! Detector latency on one camera-sized image, end to end: resize and normalise, run
//! SSD-MobileNetV2 in ONNX Runtime, decode the 1917 anchors, threshold and NMS.
//!
//! Needs ../shared/models/ssd_oidv4.onnx, ../shared/data/images/coffee.png and the ONNX Runtime
//! library from scripts/setup; says what it skipped otherwise.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)] // bench code

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use noir_server::perception::config::workspace_root;
use noir_server::perception::{Detector, PerceptionConfig, RgbImage, SsdDetector};

fn detector_latency(c: &mut Criterion) {
    let image_path = workspace_root().join("../shared/data/images/coffee.png");
    let image = match RgbImage::read_png(&image_path) {
        Ok(i) => i,
        Err(e) => {
            eprintln!("SKIPPED detector bench: {e}");
            return;
        }
    };
    let mut detector = match SsdDetector::open(&PerceptionConfig::default()) {
        Ok(d) => d,
        Err(e) => {
            eprintln!("SKIPPED detector bench: {e}");
            return;
        }
    };
    let mut group = c.benchmark_group("detector");
    group.sample_size(30);
    group.bench_function(
        "ssd_mobilenet_v2 coffee.png 600x400 (preprocess+run+decode)",
        |b| b.iter(|| detector.detect(black_box(&image)).unwrap()),
    );
    group.bench_function(
        "ssd preprocess only (resize 600x400 -> 300x300, normalise)",
        |b| b.iter(|| SsdDetector::preprocess(black_box(&image))),
    );
    group.finish();
}

criterion_group!(benches, detector_latency);
criterion_main!(benches);
