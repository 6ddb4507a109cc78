//! Streaming filter throughput, sized to live EEG: the paper's 8-30 Hz MI band-pass (order 4,
//! four sections) over one second of 8 and 64 channels at 250 Hz and 1000 Hz.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use noir_decode::{Band, Sos, StreamingFilter};

fn streaming_bandpass(c: &mut Criterion) {
    let mut group = c.benchmark_group("streaming_bandpass_8_30hz_order4");
    for (n_channels, sfreq_hz) in [(8usize, 250.0), (64, 250.0), (8, 1000.0), (64, 1000.0)] {
        let sos = match Sos::butter(
            4,
            Band::Bandpass {
                low_hz: 8.0,
                high_hz: 30.0,
            },
            sfreq_hz,
        ) {
            Ok(sos) => sos,
            Err(e) => panic!("design failed: {e}"),
        };
        let n_samples = sfreq_hz as usize;
        let mut filter = StreamingFilter::new(sos, n_channels);
        let block: Vec<f64> = (0..n_channels * n_samples)
            .map(|i| ((i * 7919) % 1013) as f64 - 506.0)
            .collect();
        let mut work = block.clone();
        group.throughput(Throughput::Elements((n_channels * n_samples) as u64));
        group.bench_function(format!("{n_channels}ch_{sfreq_hz}hz_1s"), |b| {
            b.iter(|| {
                work.copy_from_slice(&block);
                if let Err(e) = filter.process(std::hint::black_box(&mut work)) {
                    panic!("{e}");
                }
            });
        });
    }
    group.finish();
}

criterion_group!(benches, streaming_bandpass);
criterion_main!(benches);
