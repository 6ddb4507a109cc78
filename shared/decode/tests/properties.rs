//! Property tests: decoders given random shapes and values (NaN, Inf, flat channels, windows too
//! short, frequencies past Nyquist) return a result or a typed error, never panic; and the fast
//! paths agree with the plain ones.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code

use noir_decode::mi::{FittedMi, MiConfig, MiMethod};
use noir_decode::{
    Band, CcaConfig, CcaPlan, FbccaConfig, FbccaPlan, FittedClench, FittedTrca, Sos,
    StreamingFilter, TrcaConfig, folds, window_score,
};
use proptest::prelude::*;

/// Samples that are mostly ordinary, sometimes NaN, infinite or huge, and channels sometimes flat.
fn samples(n: usize) -> impl Strategy<Value = Vec<f64>> {
    prop::collection::vec(
        prop_oneof![
            20 => -100.0..100.0f64,
            1 => Just(f64::NAN),
            1 => Just(f64::INFINITY),
            1 => Just(1e300),
            1 => Just(0.0),
        ],
        n,
    )
}

fn block() -> impl Strategy<Value = (usize, usize, Vec<f64>)> {
    (1usize..5, 1usize..200).prop_flat_map(|(c, n)| (Just(c), Just(n), samples(c * n)))
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn cca_and_fbcca_never_panic(
        (n_channels, n_samples, x) in block(),
        freqs in prop::collection::vec(0.5..200.0f64, 0..4),
        sfreq_hz in prop_oneof![Just(128.0), Just(256.0), 50.0..1000.0f64],
        harmonics in 0usize..4,
        notch in any::<bool>(),
        extra in 0usize..3,
    ) {
        let config = CcaConfig {
            freqs_hz: freqs.clone(),
            n_harmonics: harmonics,
            sfreq_hz,
            line_hz: notch.then_some(50.0),
            notch_q: 30.0,
        };
        // Sometimes the window has the wrong length for the plan.
        if let Ok(plan) = CcaPlan::new(config.clone(), n_samples + extra)
            && let Ok(rho) = plan.correlations(&x, n_channels) {
                prop_assert_eq!(rho.len(), freqs.len());
                prop_assert!(rho.iter().all(|r| (0.0..=1.0).contains(r)), "{:?}", rho);
            }
        if let Ok(plan) = FbccaPlan::new(FbccaConfig::chen2015(config), n_samples)
            && let Ok(scores) = plan.scores(&x, n_channels) {
                prop_assert!(scores.iter().all(|s| s.is_finite()));
            }
    }

    #[test]
    fn trca_and_mi_never_panic(
        n_channels in 1usize..4,
        n_samples in 1usize..120,
        labels in prop::collection::vec(0usize..3, 0..8),
        seed in any::<u64>(),
        poison in prop::option::of((0usize..8, 0usize..400, prop_oneof![Just(f64::NAN), Just(f64::NEG_INFINITY)])),
        method in prop::sample::select(MiMethod::ALL.to_vec()),
    ) {
        let mut state = seed | 1;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let mut data: Vec<Vec<f64>> =
            labels.iter().map(|_| (0..n_channels * n_samples).map(|_| next()).collect()).collect();
        if let Some((t, i, v)) = poison
            && let Some(trial) = data.get_mut(t) {
                let len = trial.len();
                if len > 0 {
                    trial[i % len] = v;
                }
            }
        let trials: Vec<&[f64]> = data.iter().map(Vec::as_slice).collect();
        let config = TrcaConfig { sfreq_hz: 128.0, line_hz: Some(50.0), notch_q: 30.0 };
        if let Ok(model) = FittedTrca::fit(config, &trials, &labels, n_channels, n_samples)
            && let Some(t) = trials.first() {
                let _ = model.scores(t, true);
            }
        if let Ok(model) = FittedMi::fit(&MiConfig::new(method, 128.0), &trials, &labels, n_channels) {
            let p = model.predict_proba(trials[0]).unwrap();
            prop_assert!((p.iter().sum::<f64>() - 1.0).abs() < 1e-9);
        }
    }

    #[test]
    fn emg_never_panics((n_channels, _n, x) in block(), split in 0usize..6) {
        let _ = window_score(&x, n_channels);
        let windows: Vec<&[f64]> = x.chunks(x.len().div_ceil(6).max(1)).collect();
        let (rest, clench) = windows.split_at(split.min(windows.len()));
        if let Ok(model) = FittedClench::fit(rest, clench, n_channels) {
            let _ = model.predict(&x);
        }
    }

    #[test]
    fn streaming_in_random_blocks_equals_one_pass(
        n_channels in 1usize..4,
        cuts in prop::collection::vec(1usize..50, 1..8),
        sfreq_hz in 100.0..1000.0f64,
    ) {
        let sos = Sos::butter(4, Band::Bandpass { low_hz: 8.0, high_hz: 30.0 }, sfreq_hz).unwrap();
        let n_samples: usize = cuts.iter().sum();
        let x: Vec<f64> = (0..n_channels * n_samples).map(|i| ((i * 7919) % 101) as f64 - 50.0).collect();
        let whole: Vec<Vec<f64>> = x.chunks_exact(n_samples).map(|c| sos.filter(c)).collect();
        let mut filter = StreamingFilter::new(sos.clone(), n_channels);
        let mut start = 0;
        for cut in cuts {
            // Channel-major block of `cut` samples per channel.
            let mut block: Vec<f64> = (0..n_channels)
                .flat_map(|c| x[c * n_samples + start..c * n_samples + start + cut].to_vec())
                .collect();
            filter.process(&mut block).unwrap();
            for c in 0..n_channels {
                for k in 0..cut {
                    let want = whole[c][start + k];
                    prop_assert!((block[c * cut + k] - want).abs() <= 1e-9 * want.abs().max(1.0));
                }
            }
            start += cut;
        }
    }

    #[test]
    fn lockstep_filtfilt_equals_per_channel(n_channels in 1usize..6, n_samples in 40usize..300) {
        let sos = Sos::notch(50.0, 30.0, 256.0).unwrap();
        let x: Vec<f64> = (0..n_channels * n_samples).map(|i| ((i * 104_729) % 997) as f64).collect();
        let mut fast = x.clone();
        sos.filtfilt_channels(&mut fast, n_channels).unwrap();
        for (c, chunk) in x.chunks_exact(n_samples).enumerate() {
            let slow = sos.filtfilt(chunk).unwrap();
            prop_assert_eq!(&fast[c * n_samples..(c + 1) * n_samples], slow.as_slice());
        }
    }

    #[test]
    fn folds_spread_every_class_evenly(labels in prop::collection::vec(0usize..4, 0..60), k in 2usize..6) {
        if let Ok(fold) = folds::assign(&labels, k) {
            for class in 0..4 {
                let mut per_fold = vec![0usize; k];
                for (l, f) in labels.iter().zip(&fold) {
                    if *l == class {
                        per_fold[*f] += 1;
                    }
                }
                let (lo, hi) = (per_fold.iter().min().unwrap(), per_fold.iter().max().unwrap());
                prop_assert!(hi - lo <= 1, "class {} per fold {:?}", class, per_fold);
            }
        }
    }
}

/// Finite but enormous samples once sent nalgebra's eigen iteration into an endless loop (NaN
/// from overflowed products): every decoder must answer, quickly.
#[test]
fn enormous_finite_samples_are_answered() {
    let n = 256;
    let x: Vec<f64> = (0..4 * n)
        .map(|i| if i % 7 == 0 { 1e300 } else { (i as f64).sin() })
        .collect();
    let config = CcaConfig {
        freqs_hz: vec![10.0, 12.0],
        n_harmonics: 2,
        sfreq_hz: 256.0,
        line_hz: Some(50.0),
        notch_q: 30.0,
    };
    let plan = CcaPlan::new(config.clone(), n).unwrap();
    if let Ok(rho) = plan.correlations(&x, 4) {
        assert!(rho.iter().all(|r| (0.0..=1.0).contains(r)));
    }
    let fb = FbccaPlan::new(FbccaConfig::chen2015(config), n).unwrap();
    let _ = fb.scores(&x, 4);
    let trials: Vec<&[f64]> = vec![&x, &x, &x, &x];
    let trca = FittedTrca::fit(
        TrcaConfig {
            sfreq_hz: 256.0,
            line_hz: None,
            notch_q: 30.0,
        },
        &trials,
        &[0, 0, 1, 1],
        4,
        n,
    );
    assert!(
        trca.is_err(),
        "identical overflowing trials cannot calibrate TRCA"
    );
    for method in MiMethod::ALL {
        let err =
            FittedMi::fit(&MiConfig::new(method, 256.0), &trials, &[0, 0, 1, 1], 4).unwrap_err();
        assert!(err.to_string().contains("1e100"), "{method}: {err}");
    }
}
