//! SSVEP CCA on real EEG (Kalunga 2016, CC0; 12 committed 1 s windows) against the Python
//! reference `tools/reference/gen_cca_fixture.py`: same CCA correlations and FBCCA scores, same
//! decisions.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code

use noir_decode::{CcaConfig, CcaPlan, FbccaConfig, FbccaPlan, FittedTrca, TrcaConfig};
use serde_json::Value;

/// The fixture: its metadata and the windows as `(n_trials, n_channels, n_samples)` f64.
struct Fixture {
    info: Value,
    samples: Vec<f64>,
    n_channels: usize,
    n_samples: usize,
}

/// Every value within `tol` of the reference (relative beyond magnitude 1).
fn assert_close(what: &str, got: &[f64], want: &[f64], tol: f64) {
    assert_eq!(got.len(), want.len(), "{what}");
    for (g, w) in got.iter().zip(want) {
        assert!(
            (g - w).abs() < tol * w.abs().max(1.0),
            "{what}: {got:?} vs reference {want:?}"
        );
    }
}

fn load() -> Fixture {
    let info: Value =
        serde_json::from_str(include_str!("fixtures/kalunga_s01_k1_w1s.json")).unwrap();
    let raw = include_bytes!("fixtures/kalunga_s01_k1_w1s.f32");
    let samples: Vec<f64> = raw
        .chunks_exact(4)
        .map(|b| f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])))
        .collect();
    let n_trials = info["n_trials"].as_u64().unwrap() as usize;
    let n_channels = info["n_channels"].as_u64().unwrap() as usize;
    let n_samples = info["n_samples"].as_u64().unwrap() as usize;
    assert_eq!(samples.len(), n_trials * n_channels * n_samples);
    Fixture {
        info,
        samples,
        n_channels,
        n_samples,
    }
}

#[test]
fn correlations_and_labels_match_the_reference() {
    let Fixture {
        info,
        samples,
        n_channels,
        n_samples,
    } = load();
    let floats = |v: &Value| -> Vec<f64> {
        v.as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect()
    };
    let config = CcaConfig {
        freqs_hz: floats(&info["freqs_hz"]),
        n_harmonics: info["n_harmonics"].as_u64().unwrap() as usize,
        sfreq_hz: info["sfreq_hz"].as_f64().unwrap(),
        line_hz: info["line_hz"].as_f64(),
        notch_q: info["notch_q"].as_f64().unwrap(),
    };
    let plan = CcaPlan::new(config.clone(), n_samples).unwrap();
    let fbcca = FbccaPlan::new(FbccaConfig::chen2015(config), n_samples).unwrap();
    let labels: Vec<u64> = info["labels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap())
        .collect();
    let mut n_correct = 0;
    for (trial, window) in samples.chunks_exact(n_channels * n_samples).enumerate() {
        let rho = plan.correlations(window, n_channels).unwrap();
        let want = floats(&info["rho"][trial]);
        assert_close(&format!("trial {trial} CCA"), &rho, &want, 1e-9);
        let best = plan.rank(window, n_channels).unwrap()[0].0 as u64;
        assert_eq!(
            best,
            info["predictions"][trial].as_u64().unwrap(),
            "trial {trial}"
        );
        n_correct += usize::from(best == labels[trial]);

        let scores = fbcca.scores(window, n_channels).unwrap();
        let want = floats(&info["fbcca_scores"][trial]);
        assert_close(&format!("trial {trial} FBCCA"), &scores, &want, 1e-9);
        let best = fbcca.rank(window, n_channels).unwrap()[0].0 as u64;
        assert_eq!(
            best,
            info["fbcca_predictions"][trial].as_u64().unwrap(),
            "trial {trial} (FBCCA)"
        );
    }
    // Three classes: chance is 1/3; the reference decodes 9 of these 12.
    assert_eq!(n_correct, 9);
}

/// TRCA and ensemble TRCA, each trial scored by a model fitted on the other 11.
#[test]
fn trca_leave_one_out_matches_the_reference() {
    let Fixture {
        info,
        samples,
        n_channels,
        n_samples,
    } = load();
    let trials: Vec<&[f64]> = samples.chunks_exact(n_channels * n_samples).collect();
    let labels: Vec<usize> = info["labels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as usize)
        .collect();
    let config = TrcaConfig {
        sfreq_hz: info["sfreq_hz"].as_f64().unwrap(),
        line_hz: info["line_hz"].as_f64(),
        notch_q: info["notch_q"].as_f64().unwrap(),
    };
    for held_out in 0..trials.len() {
        let keep: Vec<usize> = (0..trials.len()).filter(|&j| j != held_out).collect();
        let train: Vec<&[f64]> = keep.iter().map(|&j| trials[j]).collect();
        let train_labels: Vec<usize> = keep.iter().map(|&j| labels[j]).collect();
        let model =
            FittedTrca::fit(config.clone(), &train, &train_labels, n_channels, n_samples).unwrap();
        for (ensemble, key) in [(false, "trca_loo_scores"), (true, "etrca_loo_scores")] {
            let got = model.scores(trials[held_out], ensemble).unwrap();
            let want: Vec<f64> = info[key][held_out]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect();
            assert_close(&format!("trial {held_out} {key}"), &got, &want, 1e-6);
        }
    }
}
