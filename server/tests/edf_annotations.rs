//! The EDF+ reader's annotations on real PhysioNet EEGMMIDB files (ODC-By) equal MNE-Python's
//! reading of them (`mne.io.read_raw_edf(...).annotations`, committed as a fixture).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)]

use std::path::Path;

use noir_server::recording::edf;
use serde_json::Value;

#[test]
fn annotations_match_mne_on_physionet_files() {
    let root =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/eeg/mi_physionet_eegbci");
    if !root.is_dir() {
        noir_testkit::skip("edf_annotations", &format!("{} not found", root.display()));
        return;
    }
    let want: Value =
        serde_json::from_str(include_str!("fixtures/physionet_annotations_mne.json")).unwrap();
    for (name, w) in want.as_object().unwrap() {
        let rec = edf::read(&root.join(&name[..4]).join(format!("{name}.edf"))).unwrap();
        let onsets: Vec<f64> = rec.annotations.iter().map(|a| a.onset_s).collect();
        let texts: Vec<&str> = rec.annotations.iter().map(|a| a.text.as_str()).collect();
        let want_onsets: Vec<f64> = w["onset_s"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        let want_texts: Vec<&str> = w["text"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_str().unwrap())
            .collect();
        assert_eq!(texts, want_texts, "{name}");
        assert_eq!(onsets.len(), want_onsets.len(), "{name}");
        for (g, e) in onsets.iter().zip(&want_onsets) {
            assert!((g - e).abs() < 1e-6, "{name}: onset {g} vs MNE {e}");
        }
        for (a, d) in rec
            .annotations
            .iter()
            .zip(w["duration_s"].as_array().unwrap())
        {
            assert!(
                (a.duration_s.unwrap_or(0.0) - d.as_f64().unwrap()).abs() < 1e-6,
                "{name}"
            );
        }
        let eeg = rec.signals.iter().position(|s| !s.is_annotation()).unwrap();
        assert_eq!(rec.sfreq_hz(eeg), w["sfreq_hz"].as_f64().unwrap());
        assert_eq!(
            rec.signals[eeg].samples.len() as u64,
            w["n_times"].as_u64().unwrap()
        );
    }
}
