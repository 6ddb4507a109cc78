//! The speed measurement of issue 4: 256 channels × 2 kHz float32 from a pylsl outlet in
//! another process, pulled by our liblsl binding for NOIR_LSL_BENCH_S seconds (default 600, the
//! issue's 10 minutes): samples received and lost, CPU share of the reader, push-to-pull
//! latency. A measurement, run with `cargo bench -p noir-server --bench lsl_throughput`; it
//! asserts only that nothing was lost. Skips, saying so, without liblsl and pylsl.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)] // bench code

use std::time::{Duration, Instant};

#[path = "../tests/lsl_support/mod.rs"]
mod lsl_support;
use lsl_support::*;
use noir_server::acquisition::lsl::Inlet;

fn main() {
    // `cargo bench` passes --bench; any other argument is a criterion-style filter we ignore.
    let Some((lsl, python)) = lsl_and_python() else {
        return;
    };
    let secs: f64 = std::env::var("NOIR_LSL_BENCH_S")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(600.0);
    // How long one pull waits for a full buffer: bounds the latency, sets the pull rate.
    let pull_timeout_s: f64 = std::env::var("NOIR_LSL_BENCH_PULL_S")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0.05);
    const N_CH: usize = 256;
    let n_total = (secs * 2000.0) as usize;
    let name = unique("bench");
    let mut py = Py::spawn(&python, PY_FAST_OUTLET, &[&name, &secs.to_string()]);
    assert_eq!(py.line(), "ready");
    let info = resolve_one(&lsl, &name);
    let mut inlet = Inlet::open(&lsl, &info, 30.0, OPEN_TIMEOUT_S).unwrap();

    let (mut x, mut t) = (Vec::with_capacity(4096 * N_CH), Vec::with_capacity(4096));
    let (mut received, mut lost, mut next) = (0usize, 0usize, 0.0f32);
    let mut latency_ms = Vec::new();
    let (cpu0, thread0, wall0) = (
        cpu_s("/proc/self/stat"),
        cpu_s("/proc/thread-self/stat"),
        Instant::now(),
    );
    let end = wall0 + Duration::from_secs_f64(secs + 10.0);
    while received + lost < n_total && Instant::now() < end {
        x.clear();
        t.clear();
        let n = inlet
            .pull_chunk(&mut x, &mut t, 4096, pull_timeout_s)
            .unwrap();
        if n == 0 {
            continue;
        }
        latency_ms.push((lsl.local_clock() - t[n - 1]) * 1e3);
        for i in 0..n {
            let v = x[i * N_CH];
            if v != next {
                lost += (v - next).max(0.0) as usize;
            }
            next = v + 1.0;
        }
        received += n;
    }
    let wall = wall0.elapsed().as_secs_f64();
    let (cpu, thread) = (
        cpu_s("/proc/self/stat") - cpu0,
        cpu_s("/proc/thread-self/stat") - thread0,
    );
    let py_cpu = cpu_s(&format!("/proc/{}/stat", py.child.id()));
    latency_ms.sort_by(f64::total_cmp);
    let q = |p: f64| latency_ms[((latency_ms.len() - 1) as f64 * p) as usize];
    eprintln!(
        "256 ch x 2 kHz float32 for {secs} s from pylsl, pulls waiting {pull_timeout_s} s: {received}/{n_total} samples, {lost} lost, \
         {} pulls; reader CPU {:.1}% of one core (process, incl. liblsl threads), pulling thread \
         {:.1}%; pylsl outlet {py_cpu:.1} s CPU; push-to-pull latency median {:.1} ms, p99 {:.1} ms, \
         max {:.1} ms",
        latency_ms.len(),
        100.0 * cpu / wall,
        100.0 * thread / wall,
        q(0.5),
        q(0.99),
        q(1.0),
    );
    assert_eq!(received, n_total, "samples received");
    assert_eq!(lost, 0);
}
