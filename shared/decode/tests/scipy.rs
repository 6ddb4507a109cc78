//! Filters against scipy.signal: vectors from `tools/reference/gen_filter_vectors.py`.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)] // test code

use noir_decode::{Band, Sos};
use serde_json::Value;

fn fixture() -> Value {
    let text = include_str!("fixtures/scipy_filters.json");
    serde_json::from_str(text).unwrap()
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// Largest error relative to the reference's largest magnitude.
fn rel_err(got: &[f64], want: &[f64]) -> f64 {
    assert_eq!(got.len(), want.len());
    let scale = want.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    got.iter()
        .zip(want)
        .fold(0.0f64, |m, (g, w)| m.max((g - w).abs()))
        / scale
}

fn design(case: &Value) -> Sos {
    let fs = case["sfreq_hz"].as_f64().unwrap();
    let d = &case["design"];
    let order = d["order"].as_u64().unwrap_or(0) as usize;
    match d["kind"].as_str().unwrap() {
        "lowpass" => Sos::butter(
            order,
            Band::Lowpass {
                cutoff_hz: d["cutoff_hz"].as_f64().unwrap(),
            },
            fs,
        ),
        "highpass" => Sos::butter(
            order,
            Band::Highpass {
                cutoff_hz: d["cutoff_hz"].as_f64().unwrap(),
            },
            fs,
        ),
        "bandpass" => {
            let edges = floats(&d["cutoff_hz"]);
            Sos::butter(
                order,
                Band::Bandpass {
                    low_hz: edges[0],
                    high_hz: edges[1],
                },
                fs,
            )
        }
        "notch" => Sos::notch(d["freq_hz"].as_f64().unwrap(), d["q"].as_f64().unwrap(), fs),
        other => panic!("unknown case kind {other}"),
    }
    .unwrap()
}

#[test]
fn every_case_matches_scipy_within_1e_6() {
    let fx = fixture();
    let cases = fx["cases"].as_array().unwrap();
    assert!(cases.len() >= 9);
    for case in cases {
        let name = case["name"].as_str().unwrap();
        let fs = case["sfreq_hz"].as_f64().unwrap();
        let sos = design(case);
        // The design: frequency response everywhere (independent of how poles pair into sections).
        let (re, im) = (floats(&case["h_re"]), floats(&case["h_im"]));
        for (i, f) in floats(&case["freqs_hz"]).iter().enumerate() {
            let h = sos.response(*f, fs);
            let err = ((h.re - re[i]).powi(2) + (h.im - im[i]).powi(2)).sqrt();
            assert!(
                err < 1e-6 * (1.0 + re[i].hypot(im[i])),
                "{name}: H({f} Hz) = {h} vs {}+{}i",
                re[i],
                im[i]
            );
        }
        let x = floats(&case["x"]);
        let e = rel_err(&sos.filter(&x), &floats(&case["sosfilt"]));
        eprintln!("{name}: sosfilt {e:.1e}");
        assert!(e < 1e-6, "{name}: sosfilt relative error {e:e}");
        let e = rel_err(&sos.filtfilt(&x).unwrap(), &floats(&case["sosfiltfilt"]));
        eprintln!("{name}: sosfiltfilt {e:.1e}");
        assert!(e < 1e-6, "{name}: sosfiltfilt relative error {e:e}");
        if let (Some(b), Some(a)) = (case.get("b"), case.get("a")) {
            let s = sos.sections()[0];
            let (b, a) = (floats(b), floats(a));
            for k in 0..3 {
                assert!(
                    (s[k] - b[k]).abs() < 1e-12 && (s[3 + k] - a[k]).abs() < 1e-12,
                    "{name}: {s:?} vs {b:?} {a:?}"
                );
            }
        }
    }
}
