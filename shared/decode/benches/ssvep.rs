//! Per-decision latency of SSVEP CCA: NOIR's 4 targets (6 / 7.5 / 8.57 / 10 Hz, 2 harmonics),
//! 8 occipital channels, 1, 2 and 4 s windows at 256 Hz, with and without the mains notch.

use criterion::{Criterion, criterion_group, criterion_main};
use noir_decode::{CcaConfig, CcaPlan};

fn cca_decision(c: &mut Criterion) {
    let mut group = c.benchmark_group("cca_4_targets_8ch_256hz");
    for (window_s, line_hz) in [
        (1.0, None),
        (1.0, Some(50.0)),
        (2.0, Some(50.0)),
        (4.0, Some(50.0)),
    ] {
        let n_samples = (256.0 * window_s) as usize;
        let config = CcaConfig {
            freqs_hz: vec![6.0, 7.5, 8.57, 10.0],
            n_harmonics: 2,
            sfreq_hz: 256.0,
            line_hz,
            notch_q: 30.0,
        };
        let plan = match CcaPlan::new(config, n_samples) {
            Ok(plan) => plan,
            Err(e) => panic!("{e}"),
        };
        let window: Vec<f64> = (0..8 * n_samples)
            .map(|i| ((i * 7919) % 1013) as f64 + (i as f64 * 0.147).sin() * 300.0)
            .collect();
        let notch = if line_hz.is_some() {
            "notch"
        } else {
            "no_notch"
        };
        group.bench_function(format!("{window_s}s_{notch}"), |b| {
            b.iter(|| plan.rank(std::hint::black_box(&window), 8).map(|r| r[0].0))
        });
    }
    group.finish();
}

criterion_group!(benches, cca_decision);
criterion_main!(benches);
