//! Converters from public datasets' own files (see each folder's PROVENANCE.md under
//! `shared/data/eeg`) into the `.npz` trial layout, so `noir eval` runs on them.
//!
//! Both cut consecutive non-overlapping 5 s trials from the start of each continuous stimulation
//! file and order trials class by class (classes by stimulus frequency), in time order.

use std::path::{Path, PathBuf};

use super::npz::{occurrence_index, read_npy_f64, write_trials};
use super::{RecordingError, TrialSet, edf};

/// Length of every converted trial.
pub const TRIAL_S: f64 = 5.0;

/// One output file: its name (no directory) and its trials.
#[derive(Debug, Clone, PartialEq)]
pub struct Converted {
    pub file_name: String,
    pub trials: TrialSet,
}

/// Write every converted set into `out` (created if missing); returns the paths written.
pub fn write_all(out: &Path, sets: &[Converted]) -> Result<Vec<PathBuf>, RecordingError> {
    std::fs::create_dir_all(out).map_err(|e| RecordingError::io(out, e))?;
    sets.iter()
        .map(|c| {
            let path = out.join(&c.file_name);
            write_trials(&path, &c.trials)?;
            Ok(path)
        })
        .collect()
}

/// Kołodziej et al. 2023 LED SSVEP (`ssvep_kolodziej_led`): 256 Hz, channels O2, Oz, O1, volts.
pub const KOLODZIEJ_FREQS_HZ: [f64; 4] = [5.0, 6.0, 7.0, 8.0];
const KOLODZIEJ_SFREQ_HZ: f64 = 256.0;
const KOLODZIEJ_CHANNELS: [&str; 3] = ["O2", "Oz", "O1"];

/// One `kolodziej_s{k}.npz` per subject from `dir/derived_npy/Subject_k_session_FHz_{train,test}.npy`
/// (float64, `(n_samples, 3)`): 4 train + 2 test trials per frequency, train first.
pub fn kolodziej(dir: &Path) -> Result<Vec<Converted>, RecordingError> {
    let npy_dir = dir.join("derived_npy");
    let entries = std::fs::read_dir(&npy_dir).map_err(|e| RecordingError::io(&npy_dir, e))?;
    let mut subjects = Vec::new();
    for entry in entries {
        let name = entry
            .map_err(|e| RecordingError::io(&npy_dir, e))?
            .file_name();
        let subject = name
            .to_str()
            .and_then(|n| n.strip_prefix("Subject_"))
            .and_then(|n| n.split('_').next())
            .and_then(|k| k.parse::<u32>().ok());
        if let Some(k) = subject
            && !subjects.contains(&k)
        {
            subjects.push(k);
        }
    }
    subjects.sort_unstable();
    if subjects.is_empty() {
        return Err(RecordingError::Layout {
            path: npy_dir,
            detail: "holds no Subject_k_session_FHz_{train,test}.npy files".into(),
        });
    }
    let trial_len = (TRIAL_S * KOLODZIEJ_SFREQ_HZ).round() as usize;
    subjects
        .into_iter()
        .map(|k| {
            let mut x = Vec::new();
            let mut labels = Vec::new();
            let mut sources = Vec::new();
            for (class, f) in KOLODZIEJ_FREQS_HZ.iter().enumerate() {
                for part in ["train", "test"] {
                    let name = format!("Subject_{k}_session_{f}Hz_{part}.npy");
                    let path = npy_dir.join(&name);
                    let (shape, values) = read_npy_f64(&path)?;
                    let [n_samples, n_channels] = shape[..] else {
                        return Err(RecordingError::Layout {
                            path,
                            detail: format!("has shape {shape:?}, not (n_samples, 3)"),
                        });
                    };
                    if n_channels != KOLODZIEJ_CHANNELS.len() || n_samples < trial_len {
                        return Err(RecordingError::Layout {
                            path,
                            detail: format!(
                                "has shape {shape:?}, not (n_samples >= {trial_len}, 3)"
                            ),
                        });
                    }
                    for t in 0..n_samples / trial_len {
                        for c in 0..n_channels {
                            x.extend(
                                (t * trial_len..(t + 1) * trial_len)
                                    .map(|i| values[i * n_channels + c] as f32),
                            );
                        }
                        labels.push(class);
                    }
                    sources.push(format!("ssvep_kolodziej_led/derived_npy/{name}"));
                }
            }
            let trials = TrialSet {
                source: dir.to_owned(),
                n_trials: labels.len(),
                n_channels: KOLODZIEJ_CHANNELS.len(),
                n_samples: trial_len,
                x,
                blocks: occurrence_index(&labels),
                labels,
                sfreq_hz: KOLODZIEJ_SFREQ_HZ,
                freqs_hz: KOLODZIEJ_FREQS_HZ.to_vec(),
                ch_names: KOLODZIEJ_CHANNELS.map(str::to_owned).to_vec(),
                class_names: KOLODZIEJ_FREQS_HZ.map(|f| format!("{f}Hz")).to_vec(),
                kind: "ssvep".into(),
                meta: meta(
                    &sources,
                    "consecutive 5 s trials from the start of each file (train 4, test 2)",
                    50,
                ),
            };
            trials.validate()?;
            Ok(Converted {
                file_name: format!("kolodziej_s{k}.npz"),
                trials,
            })
        })
        .collect()
}

fn meta(
    sources: &[String],
    window: &str,
    line_freq: u32,
) -> serde_json::Map<String, serde_json::Value> {
    let serde_json::Value::Object(map) = serde_json::json!({
        "source": sources.join(", "),
        "window": window,
        "line_freq": line_freq,
        "units": "V",
    }) else {
        return serde_json::Map::new();
    };
    map
}

/// Marley DSI-24 LED SSVEP (`ssvep_marley_dsi`): per class (8, 10, 12 Hz) the file of that
/// stimulus, per file the EDF's sample rate.
const MARLEY_CLASSES: [(f64, &str); 3] = [
    (8.0, "Marley_01_raw.edf"),
    (10.0, "Marley_03_raw.edf"),
    (12.0, "Marley_02_raw.edf"),
];
const MARLEY_REST: &str = "Marley_04_baseline_raw.edf";
const MARLEY_TRIALS_PER_FILE: usize = 5;

/// The EEG signals of one Marley file.
struct Eeg {
    labels: Vec<String>,
    sfreq_hz: f64,
    /// Per channel, every sample in volts.
    volts: Vec<Vec<f64>>,
}

/// The EEG signals of one Marley file: labels starting `"EEG "`; the all-zero `Trigger` and the
/// annotations are left out.
fn marley_eeg(path: &Path) -> Result<Eeg, RecordingError> {
    let rec = edf::read(path)?;
    let layout = |detail: String| RecordingError::Layout {
        path: path.to_owned(),
        detail,
    };
    let eeg: Vec<usize> = (0..rec.signals.len())
        .filter(|&i| rec.signals[i].label.starts_with("EEG "))
        .collect();
    let Some(&first) = eeg.first() else {
        return Err(layout("has no \"EEG ...\" signals".into()));
    };
    let sfreq_hz = rec.sfreq_hz(first);
    let mut labels = Vec::with_capacity(eeg.len());
    let mut volts = Vec::with_capacity(eeg.len());
    for &i in &eeg {
        let s = &rec.signals[i];
        if rec.sfreq_hz(i) != sfreq_hz {
            return Err(layout(format!(
                "signal {i} ({}) is sampled at {} Hz, signal {first} at {sfreq_hz} Hz",
                s.label,
                rec.sfreq_hz(i)
            )));
        }
        let Some(scale) = s.volts_per_unit() else {
            return Err(layout(format!(
                "signal {i} ({}) has physical dimension {:?}, not a voltage",
                s.label, s.physical_dimension
            )));
        };
        labels.push(s.label.clone());
        volts.push(s.samples.iter().map(|v| v * scale).collect());
    }
    Ok(Eeg {
        labels,
        sfreq_hz,
        volts,
    })
}

/// Append `n_trials` consecutive trials of `trial_len` samples from the start of `volts`.
fn cut_trials(
    path: &Path,
    volts: &[Vec<f64>],
    n_trials: usize,
    trial_len: usize,
    x: &mut Vec<f32>,
) -> Result<(), RecordingError> {
    let have = volts.first().map_or(0, Vec::len);
    if have < n_trials * trial_len {
        return Err(RecordingError::Layout {
            path: path.to_owned(),
            detail: format!(
                "holds {have} samples per channel, fewer than {n_trials} trials of {trial_len}"
            ),
        });
    }
    for t in 0..n_trials {
        for channel in volts {
            x.extend(
                channel[t * trial_len..(t + 1) * trial_len]
                    .iter()
                    .map(|&v| v as f32),
            );
        }
    }
    Ok(())
}

/// For each `wearable_demo_trialN` folder of `dir`: `marley_tN.npz` (5 trials per class, classes
/// 8 / 10 / 12 Hz) and `marley_tN_rest.npz` (5 trials of the eyes-open baseline, class "rest",
/// `freqs` kept so CCA scores can be computed on it).
pub fn marley(dir: &Path) -> Result<Vec<Converted>, RecordingError> {
    let mut out = Vec::new();
    for n in 1..=2 {
        let folder = format!("wearable_demo_trial{n}");
        let sub = dir.join(&folder);
        let mut x = Vec::new();
        let mut labels = Vec::new();
        let mut sources = Vec::new();
        let mut shape: Option<(Vec<String>, f64)> = None;
        let mut check_same = |path: &Path, names: Vec<String>, sfreq_hz: f64| {
            match &shape {
                Some((want, fs)) if *want != names || *fs != sfreq_hz => {
                    return Err(RecordingError::Layout {
                        path: path.to_owned(),
                        detail: format!(
                            "has channels {names:?} at {sfreq_hz} Hz; the first file had {want:?} at {fs} Hz"
                        ),
                    });
                }
                Some(_) => {}
                None => shape = Some((names, sfreq_hz)),
            }
            Ok(())
        };
        let mut trial_len = 0;
        for (class, (_, file)) in MARLEY_CLASSES.iter().enumerate() {
            let path = sub.join(file);
            let eeg = marley_eeg(&path)?;
            trial_len = (TRIAL_S * eeg.sfreq_hz).round() as usize;
            check_same(&path, eeg.labels, eeg.sfreq_hz)?;
            cut_trials(&path, &eeg.volts, MARLEY_TRIALS_PER_FILE, trial_len, &mut x)?;
            labels.extend([class; MARLEY_TRIALS_PER_FILE]);
            sources.push(format!("ssvep_marley_dsi/{folder}/{file}"));
        }
        let rest_path = sub.join(MARLEY_REST);
        let rest_eeg = marley_eeg(&rest_path)?;
        check_same(&rest_path, rest_eeg.labels, rest_eeg.sfreq_hz)?;
        let mut rest_x = Vec::new();
        cut_trials(
            &rest_path,
            &rest_eeg.volts,
            MARLEY_TRIALS_PER_FILE,
            trial_len,
            &mut rest_x,
        )?;
        let Some((ch_names, sfreq_hz)) = shape else {
            continue;
        };
        let freqs_hz: Vec<f64> = MARLEY_CLASSES.iter().map(|(f, _)| *f).collect();
        let window = "5 consecutive 5 s trials from the start of each file";
        let task = TrialSet {
            source: sub.clone(),
            n_trials: labels.len(),
            n_channels: ch_names.len(),
            n_samples: trial_len,
            x,
            blocks: occurrence_index(&labels),
            labels,
            sfreq_hz,
            freqs_hz: freqs_hz.clone(),
            ch_names: ch_names.clone(),
            class_names: freqs_hz.iter().map(|f| format!("{f}Hz")).collect(),
            kind: "ssvep".into(),
            meta: meta(&sources, window, 60),
        };
        task.validate()?;
        let rest_labels = vec![0; MARLEY_TRIALS_PER_FILE];
        let rest = TrialSet {
            source: sub.clone(),
            n_trials: MARLEY_TRIALS_PER_FILE,
            n_channels: ch_names.len(),
            n_samples: trial_len,
            x: rest_x,
            blocks: occurrence_index(&rest_labels),
            labels: rest_labels,
            sfreq_hz,
            freqs_hz,
            ch_names,
            class_names: vec!["rest".into()],
            kind: "ssvep_rest".into(),
            meta: meta(
                &[format!("ssvep_marley_dsi/{folder}/{MARLEY_REST}")],
                window,
                60,
            ),
        };
        rest.validate()?;
        out.push(Converted {
            file_name: format!("marley_t{n}.npz"),
            trials: task,
        });
        out.push(Converted {
            file_name: format!("marley_t{n}_rest.npz"),
            trials: rest,
        });
    }
    Ok(out)
}
