//! `noir export bids`: a recorded session (XDF) as a BIDS 1.9 EEG dataset.
//!
//! Writes `dataset_description.json`, `participants.tsv`/`.json`, a README when there is none,
//! and under `sub-S/[ses-E/]eeg/` the EDF+ data file (our [`super::edf_write`]; its annotation
//! signal repeats the events), `_eeg.json`, `_channels.tsv`, `_events.tsv` and `_events.json`.
//! Samples go into the EDF in µV (volts do not fit the 8-character range fields), scaled from
//! each channel's own unit in the XDF (`desc/channels/channel/unit`: volts, millivolts,
//! microvolts or nanovolts, in the spellings of [`super::units::VoltageUnit::parse`]); event
//! onsets are seconds from the first EEG sample, on the XDF stream clock.
//!
//! **Units are never guessed.** A channel whose unit is not a voltage is refused, naming the
//! file, stream, channel and unit. A channel with no unit (an LSL outlet that declares none) is
//! refused too, unless [`BidsOptions::assume_unit`] (`--assume-unit uV`) says what the unstated
//! ones are; the channels it was applied to are listed in [`BidsExport::assumed_unit`].

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde_json::json;
use thiserror::Error;

use super::edf::EdfAnnotation;
use super::edf_write::{self, EdfOut, EdfSignalOut, EdfWriteError};
use super::units::VoltageUnit;
use super::xdf::{self, XdfError, XdfValues};
use super::xml::Element;

/// Why a session could not be exported.
#[derive(Debug, Error)]
pub enum BidsError {
    #[error(transparent)]
    Xdf(#[from] XdfError),
    #[error(transparent)]
    Edf(#[from] EdfWriteError),
    #[error("{}: no EEG stream (streams: {streams})", path.display())]
    NoEeg { path: PathBuf, streams: String },
    #[error("{}: the EEG stream {stream:?} {detail}", path.display())]
    Eeg {
        path: PathBuf,
        stream: String,
        detail: String,
    },
    #[error(
        "{}: the EEG stream {stream:?}, channel {channel} ({label:?}) states no unit; pass --assume-unit (V, mV, uV or nV) if you know what it is",
        path.display()
    )]
    NoUnit {
        path: PathBuf,
        stream: String,
        channel: usize,
        label: String,
    },
    #[error(
        "{}: the EEG stream {stream:?}, channel {channel} ({label:?}) has unit {unit:?}, not a voltage (V, mV, uV or nV)",
        path.display()
    )]
    Unit {
        path: PathBuf,
        stream: String,
        channel: usize,
        label: String,
        unit: String,
    },
    #[error("--assume-unit {value:?}: not a voltage unit (V, mV, uV, nV, or volts ... nanovolts)")]
    AssumeUnit { value: String },
    #[error("--{entity} {value:?}: a BIDS label is letters and digits only{extra}")]
    Label {
        entity: &'static str,
        value: String,
        extra: &'static str,
    },
    #[error("{}: already exists and is not empty; pass --overwrite to replace this recording's files", path.display())]
    Exists { path: PathBuf },
    #[error("{}: {cause}", path.display())]
    Io {
        path: PathBuf,
        cause: std::io::Error,
    },
}

/// Data file format.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DataFormat {
    Edf,
}

/// What to export and how to name it.
#[derive(Debug, Clone, PartialEq)]
pub struct BidsOptions {
    pub subject: String,
    pub session: Option<String>,
    pub task: String,
    pub run: Option<String>,
    /// `PowerLineFrequency`; `None`: the XDF's `line_freq` (stream `desc`), else 50 Hz.
    pub line_hz: Option<f64>,
    /// `EEGReference`, `"n/a"` when unknown.
    pub reference: String,
    pub format: DataFormat,
    /// Replace this recording's files when the subject folder already holds files.
    pub overwrite: bool,
    /// The unit of the channels whose XDF header states none (`--assume-unit`); `None`: such a
    /// channel is refused. Never overrides a stated unit.
    pub assume_unit: Option<String>,
}

impl Default for BidsOptions {
    fn default() -> Self {
        Self {
            subject: "01".into(),
            session: None,
            task: "noir".into(),
            run: None,
            line_hz: None,
            reference: "n/a".into(),
            format: DataFormat::Edf,
            overwrite: false,
            assume_unit: None,
        }
    }
}

/// What was exported.
#[derive(Debug, Clone, PartialEq)]
pub struct BidsExport {
    pub data_file: PathBuf,
    pub n_channels: usize,
    pub sfreq_hz: f64,
    /// Samples per channel in the data file (padded to whole EDF records).
    pub n_samples: usize,
    /// Padding added at the end.
    pub padded: usize,
    pub events: usize,
    /// Markers before the first or after the last EEG sample, left out.
    pub events_outside: usize,
    pub line_hz: f64,
    /// Labels of the channels exported in [`BidsOptions::assume_unit`] (they stated none).
    pub assumed_unit: Vec<String>,
}

/// Export the session in `xdf_path` into the BIDS dataset at `out` (created if missing).
pub fn export(xdf_path: &Path, out: &Path, opts: &BidsOptions) -> Result<BidsExport, BidsError> {
    check_label("subject", &opts.subject, "")?;
    check_label("task", &opts.task, "")?;
    if let Some(s) = &opts.session {
        check_label("session", s, "")?;
    }
    if let Some(r) = &opts.run
        && (r.is_empty() || !r.bytes().all(|b| b.is_ascii_digit()))
    {
        return Err(BidsError::Label {
            entity: "run",
            value: r.clone(),
            extra: " (a run is a number)",
        });
    }
    let assume_unit = match &opts.assume_unit {
        None => None,
        Some(value) => Some(
            VoltageUnit::parse(value).ok_or_else(|| BidsError::AssumeUnit {
                value: value.clone(),
            })?,
        ),
    };
    let file = xdf::read_xdf(xdf_path)?;
    let eeg = file
        .streams
        .iter()
        .find(|s| s.stream_type.eq_ignore_ascii_case("EEG"))
        .ok_or_else(|| BidsError::NoEeg {
            path: xdf_path.to_owned(),
            streams: if file.streams.is_empty() {
                "none".into()
            } else {
                file.streams
                    .iter()
                    .map(|s| format!("{:?} of type {:?}", s.name, s.stream_type))
                    .collect::<Vec<_>>()
                    .join(", ")
            },
        })?;
    let bad = |detail: String| BidsError::Eeg {
        path: xdf_path.to_owned(),
        stream: eeg.name.clone(),
        detail,
    };
    let n_ch = eeg.channel_count;
    let n = eeg.timestamps_s.len();
    if n == 0 {
        return Err(bad("holds no samples".into()));
    }
    if !(eeg.nominal_srate_hz.is_finite() && eeg.nominal_srate_hz > 0.0) {
        return Err(bad(format!(
            "has nominal rate {} Hz; a regular rate is needed",
            eeg.nominal_srate_hz
        )));
    }
    let sfreq_hz = eeg.nominal_srate_hz;
    let header = Element::parse(&eeg.header_xml).map_err(|e| bad(format!("header: {e}")))?;
    let value = |k: usize| -> f64 { eeg.values.f64_at(k).unwrap_or(f64::NAN) };
    if matches!(eeg.values, XdfValues::Strings(_)) {
        return Err(bad("holds strings, not samples".into()));
    }
    let labels: Vec<String> = (0..n_ch)
        .map(|c| {
            eeg.channel_labels
                .get(c)
                .filter(|l| !l.is_empty())
                .cloned()
                .unwrap_or_else(|| format!("EEG{:03}", c + 1))
        })
        .collect();
    // µV per stored value, channel by channel, from the unit each states.
    let mut to_uv = Vec::with_capacity(n_ch);
    let mut assumed_unit = Vec::new();
    for (c, label) in labels.iter().enumerate() {
        let stated = eeg.channel_units.get(c).map_or("", |u| u.trim());
        let unit = if stated.is_empty() {
            assumed_unit.push(label.clone());
            assume_unit.ok_or_else(|| BidsError::NoUnit {
                path: xdf_path.to_owned(),
                stream: eeg.name.clone(),
                channel: c,
                label: label.clone(),
            })?
        } else {
            VoltageUnit::parse(stated).ok_or_else(|| BidsError::Unit {
                path: xdf_path.to_owned(),
                stream: eeg.name.clone(),
                channel: c,
                label: label.clone(),
                unit: stated.to_owned(),
            })?
        };
        to_uv.push(unit.microvolts_per_unit());
    }

    // Events: every Markers stream, onsets from the first EEG sample.
    let t0 = eeg.timestamps_s[0];
    let t_end = t0 + n as f64 / sfreq_hz;
    let mut events: Vec<EdfAnnotation> = Vec::new();
    let mut outside = 0;
    for s in file
        .streams
        .iter()
        .filter(|s| s.stream_type.eq_ignore_ascii_case("Markers"))
    {
        let XdfValues::Strings(texts) = &s.values else {
            continue;
        };
        let width = s.channel_count.max(1);
        for (i, &t) in s.timestamps_s.iter().enumerate() {
            if !(t0..t_end).contains(&t) {
                outside += 1;
                continue;
            }
            let text = texts[i * width..(i + 1) * width].join("/");
            events.push(EdfAnnotation {
                onset_s: t - t0,
                duration_s: Some(0.0),
                text,
            });
        }
    }
    events.sort_by(|a, b| a.onset_s.total_cmp(&b.onset_s));
    let line_hz = opts
        .line_hz
        .or_else(|| header.text_at(&["desc", "line_freq"])?.parse().ok())
        .unwrap_or(50.0);

    // Where the files go.
    let mut stem = format!("sub-{}", opts.subject);
    let mut eeg_dir = out.join(format!("sub-{}", opts.subject));
    let subject_dir = eeg_dir.clone();
    if let Some(s) = &opts.session {
        stem.push_str(&format!("_ses-{s}"));
        eeg_dir = eeg_dir.join(format!("ses-{s}"));
    }
    eeg_dir = eeg_dir.join("eeg");
    stem.push_str(&format!("_task-{}", opts.task));
    if let Some(r) = &opts.run {
        stem.push_str(&format!("_run-{r}"));
    }
    let non_empty = std::fs::read_dir(&subject_dir).is_ok_and(|mut d| d.next().is_some());
    if non_empty && !opts.overwrite {
        return Err(BidsError::Exists { path: subject_dir });
    }
    let io = |path: &Path| {
        let path = path.to_owned();
        move |cause| BidsError::Io { path, cause }
    };
    std::fs::create_dir_all(&eeg_dir).map_err(io(&eeg_dir))?;

    let signals: Vec<EdfSignalOut> = (0..n_ch)
        .map(|c| EdfSignalOut {
            label: labels[c].clone(),
            physical_dimension: "uV".into(),
            transducer: String::new(),
            prefiltering: String::new(),
            samples: (0..n).map(|k| value(k * n_ch + c) * to_uv[c]).collect(),
        })
        .collect();
    let start = Element::parse(&file.file_header_xml)
        .ok()
        .and_then(|h| parse_datetime(h.text_at(&["datetime"])?))
        .unwrap_or_else(now_utc);
    let data_file = eeg_dir.join(format!("{stem}_eeg.edf"));
    let written = edf_write::write(
        &data_file,
        &EdfOut {
            patient: format!("sub-{} X X X", opts.subject),
            recording: "X X NOIR".into(),
            start,
            sfreq_hz,
            signals,
            annotations: events.clone(),
        },
    )?;
    let duration_s = written.n_records as f64 * written.record_duration_s;

    let write = |path: PathBuf, text: String| -> Result<(), BidsError> {
        std::fs::write(&path, text).map_err(io(&path))
    };
    let pretty = |v: serde_json::Value| format!("{v:#}\n");
    write(
        eeg_dir.join(format!("{stem}_eeg.json")),
        pretty(json!({
            "TaskName": opts.task,
            "SamplingFrequency": sfreq_hz,
            "EEGReference": opts.reference,
            "PowerLineFrequency": line_hz,
            "SoftwareFilters": "n/a",
            "RecordingDuration": duration_s,
            "RecordingType": "continuous",
            "EEGChannelCount": n_ch,
            "EOGChannelCount": 0,
            "ECGChannelCount": 0,
            "EMGChannelCount": 0,
            "MiscChannelCount": 0,
            "TriggerChannelCount": 0,
            "Manufacturer": "n/a",
            "ManufacturersModelName": eeg.name,
            "EEGGround": "n/a",
            "CapManufacturer": "n/a",
        })),
    )?;
    let mut channels = String::from("name\ttype\tunits\tstatus\n");
    for l in &labels {
        let _ = writeln!(channels, "{}\tEEG\tµV\tgood", tsv(l));
    }
    write(eeg_dir.join(format!("{stem}_channels.tsv")), channels)?;
    let mut tsv_events = String::from("onset\tduration\ttrial_type\tsample\n");
    for e in &events {
        let _ = writeln!(
            tsv_events,
            "{:.6}\t0\t{}\t{}",
            e.onset_s,
            tsv(&e.text),
            (e.onset_s * sfreq_hz).round() as i64
        );
    }
    write(eeg_dir.join(format!("{stem}_events.tsv")), tsv_events)?;
    write(
        eeg_dir.join(format!("{stem}_events.json")),
        pretty(json!({
            "onset": {"Description": "Marker time from the first EEG sample", "Units": "s"},
            "duration": {"Description": "Markers are instantaneous", "Units": "s"},
            "trial_type": {"Description": "The marker text of the NOIR session (XDF Markers stream)"},
            "sample": {"Description": "onset in samples from the first EEG sample"},
        })),
    )?;
    write_dataset_files(out, &opts.subject, xdf_path)?;
    Ok(BidsExport {
        data_file,
        n_channels: n_ch,
        sfreq_hz,
        n_samples: written.n_samples,
        padded: written.padded,
        events: events.len(),
        events_outside: outside,
        line_hz,
        assumed_unit,
    })
}

/// `dataset_description.json`, README (when missing) and the subject's row in participants.tsv.
fn write_dataset_files(out: &Path, subject: &str, xdf_path: &Path) -> Result<(), BidsError> {
    let io = |path: &Path| {
        let path = path.to_owned();
        move |cause| BidsError::Io { path, cause }
    };
    let desc = out.join("dataset_description.json");
    if !desc.exists() {
        let name = xdf_path
            .file_stem()
            .map_or("session".into(), |s| s.to_string_lossy().into_owned());
        let text = json!({
            "Name": format!("NOIR recording {name}"),
            "BIDSVersion": "1.9.0",
            "DatasetType": "raw",
            "GeneratedBy": [{
                "Name": "NOIR",
                "Version": env!("CARGO_PKG_VERSION"),
                "Description": "noir export bids, from an XDF session recorded by noir record",
            }],
        });
        std::fs::write(&desc, format!("{text:#}\n")).map_err(io(&desc))?;
    }
    let readme = out.join("README");
    if !readme.exists() && !out.join("README.md").exists() {
        std::fs::write(
            &readme,
            "EEG sessions recorded with NOIR (noir record) and exported with noir export bids.\n",
        )
        .map_err(io(&readme))?;
    }
    let participants = out.join("participants.tsv");
    let id = format!("sub-{subject}");
    let mut text = match std::fs::read_to_string(&participants) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => "participant_id\n".into(),
        Err(e) => return Err(io(&participants)(e)),
    };
    if !text
        .lines()
        .any(|l| l.split('\t').next() == Some(id.as_str()))
    {
        if !text.ends_with('\n') {
            text.push('\n');
        }
        // Keep the row as wide as the header.
        let n_cols = text.lines().next().map_or(1, |h| h.split('\t').count());
        text.push_str(&id);
        for _ in 1..n_cols {
            text.push_str("\tn/a");
        }
        text.push('\n');
        std::fs::write(&participants, text).map_err(io(&participants))?;
    }
    let pjson = out.join("participants.json");
    if !pjson.exists() {
        let text = json!({"participant_id": {"Description": "Unique participant identifier"}});
        std::fs::write(&pjson, format!("{text:#}\n")).map_err(io(&pjson))?;
    }
    Ok(())
}

fn check_label(entity: &'static str, value: &str, extra: &'static str) -> Result<(), BidsError> {
    if value.is_empty() || !value.bytes().all(|b| b.is_ascii_alphanumeric()) {
        return Err(BidsError::Label {
            entity,
            value: value.to_owned(),
            extra,
        });
    }
    Ok(())
}

/// A TSV cell: no tabs or line breaks; empty is `n/a`.
fn tsv(s: &str) -> String {
    if s.is_empty() {
        return "n/a".into();
    }
    s.chars()
        .map(|c| {
            if matches!(c, '\t' | '\n' | '\r') {
                ' '
            } else {
                c
            }
        })
        .collect()
}

/// `YYYY-MM-DDThh:mm:ss[...]` into its six parts.
fn parse_datetime(s: &str) -> Option<(i64, u32, u32, u32, u32, u32)> {
    let num = |a: usize, b: usize| s.get(a..b).and_then(|x| x.parse::<u32>().ok());
    let dt = (
        i64::from(num(0, 4)?),
        num(5, 7)?,
        num(8, 10)?,
        num(11, 13)?,
        num(14, 16)?,
        num(17, 19)?,
    );
    ((1..=12).contains(&dt.1) && (1..=31).contains(&dt.2) && dt.3 < 24 && dt.4 < 60 && dt.5 < 61)
        .then_some(dt)
}

fn now_utc() -> (i64, u32, u32, u32, u32, u32) {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs() as i64);
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    // Howard Hinnant's civil-from-days.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let y = yoe + era * 400 + i64::from(m <= 2);
    (
        y,
        m,
        d,
        (rem / 3600) as u32,
        (rem % 3600 / 60) as u32,
        (rem % 60) as u32,
    )
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn datetimes_parse() {
        assert_eq!(
            parse_datetime("2024-03-02T10:20:30Z"),
            Some((2024, 3, 2, 10, 20, 30))
        );
        assert_eq!(parse_datetime("garbage"), None);
        let (y, m, d, ..) = now_utc();
        assert!(y >= 2024 && (1..=12).contains(&m) && (1..=31).contains(&d));
    }
}
