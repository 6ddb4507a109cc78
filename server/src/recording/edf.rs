//! EDF and EDF+ (continuous) reader, and BDF / BDF+ (BioSemi's 24-bit variant).
//!
//! Hand-written on purpose: the Rust EDF crates we found are either unmaintained (`edf-reader`,
//! last released 2019 on futures 0.1) or self-described as early and unstable (`edf-rs` 0.1), and
//! the format is small: a 256-byte ASCII header, 256 bytes per signal (each field stored as `ns`
//! consecutive entries), then data records of little-endian int16 samples, each signal's
//! `samples_per_record` in turn, scaled to physical units by the signal's physical and digital
//! min/max. Every header field is checked; an error names the file, the field and its bytes.
//! EDF+ annotation signals are kept out of the samples; their time-stamped annotation lists
//! (TALs) are decoded into [`EdfAnnotation`]s, minus each record's time-keeping entry. A BDF
//! file differs only in its version field (byte 0xFF then `BIOSEMI`), 3-byte samples, and its
//! annotation signal's label (`BDF Annotations`).

use std::path::{Path, PathBuf};

use thiserror::Error;

/// Size of the fixed header and of each signal's header.
const HEADER_BYTES: usize = 256;

/// Why an EDF file could not be read.
#[derive(Debug, Error)]
pub enum EdfError {
    #[error("{}: {cause}", path.display())]
    Io {
        path: PathBuf,
        cause: std::io::Error,
    },
    #[error("{}: EDF header field `{field}` (bytes {start}..{end}) is {value:?}: {why}", path.display())]
    Header {
        path: PathBuf,
        field: String,
        start: usize,
        end: usize,
        value: String,
        why: String,
    },
    #[error("{}: {detail}", path.display())]
    Layout { path: PathBuf, detail: String },
}

/// One signal of an EDF file.
#[derive(Debug, Clone, PartialEq)]
pub struct EdfSignal {
    /// e.g. `"EEG O1-Pz"`, trimmed.
    pub label: String,
    pub transducer: String,
    /// e.g. `"uV"`.
    pub physical_dimension: String,
    pub physical_min: f64,
    pub physical_max: f64,
    pub digital_min: i32,
    pub digital_max: i32,
    pub prefiltering: String,
    pub samples_per_record: usize,
    /// Every sample of the recording in physical units (`physical_dimension`); empty for an
    /// EDF+ annotation signal.
    pub samples: Vec<f64>,
}

/// EDF (16-bit samples) or BDF (24-bit).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EdfFormat {
    Edf,
    Bdf,
}

impl EdfFormat {
    /// Bytes per stored sample.
    pub fn sample_bytes(self) -> usize {
        match self {
            EdfFormat::Edf => 2,
            EdfFormat::Bdf => 3,
        }
    }

    /// The digital range a sample can hold.
    fn digital_range(self) -> (i64, i64) {
        match self {
            EdfFormat::Edf => (i64::from(i16::MIN), i64::from(i16::MAX)),
            EdfFormat::Bdf => (-(1 << 23), (1 << 23) - 1),
        }
    }
}

impl EdfSignal {
    /// EDF+ `"EDF Annotations"` (BDF+ `"BDF Annotations"`) signal: time-stamped annotation
    /// lists, not samples.
    pub fn is_annotation(&self) -> bool {
        self.label == "EDF Annotations" || self.label == "BDF Annotations"
    }

    /// Factor from the physical dimension to volts, for the voltage units EDF files use.
    pub fn volts_per_unit(&self) -> Option<f64> {
        super::units::VoltageUnit::parse(&self.physical_dimension).map(|u| u.volts_per_unit())
    }
}

/// One EDF+ annotation (an event such as PhysioNet's `T1` cue), times from the recording start.
#[derive(Debug, Clone, PartialEq)]
pub struct EdfAnnotation {
    pub onset_s: f64,
    /// Absent when the TAL gives none.
    pub duration_s: Option<f64>,
    pub text: String,
}

/// A whole EDF recording in memory.
#[derive(Debug, Clone, PartialEq)]
pub struct EdfRecording {
    pub path: PathBuf,
    pub format: EdfFormat,
    /// `"EDF+C"` for EDF+ continuous, empty for plain EDF.
    pub reserved: String,
    pub patient: String,
    pub recording: String,
    /// `dd.mm.yy` and `hh.mm.ss`, as stored.
    pub start_date: String,
    pub start_time: String,
    pub n_records: usize,
    pub record_duration_s: f64,
    pub signals: Vec<EdfSignal>,
    /// EDF+ annotations in file order (empty for plain EDF).
    pub annotations: Vec<EdfAnnotation>,
}

impl EdfRecording {
    /// Sampling rate of a signal, Hz.
    pub fn sfreq_hz(&self, signal: usize) -> f64 {
        self.signals[signal].samples_per_record as f64 / self.record_duration_s
    }

    /// Index of the signal with this label.
    pub fn signal_index(&self, label: &str) -> Option<usize> {
        self.signals.iter().position(|s| s.label == label)
    }
}

/// Reads fixed-width ASCII fields off the header, naming each in errors.
struct Fields<'a> {
    path: &'a Path,
    bytes: &'a [u8],
}

impl Fields<'_> {
    fn err(&self, field: &str, start: usize, len: usize, why: impl Into<String>) -> EdfError {
        EdfError::Header {
            path: self.path.to_owned(),
            field: field.to_owned(),
            start,
            end: start + len,
            value: String::from_utf8_lossy(&self.bytes[start..start + len]).into_owned(),
            why: why.into(),
        }
    }

    fn text(&self, field: &str, start: usize, len: usize) -> Result<String, EdfError> {
        let raw = &self.bytes[start..start + len];
        if !raw.iter().all(|b| (0x20..=0x7e).contains(b)) {
            return Err(self.err(field, start, len, "EDF header fields are printable ASCII"));
        }
        Ok(String::from_utf8_lossy(raw).trim().to_owned())
    }

    /// Free text (identifications, transducer, prefiltering): the spec says ASCII, but writers put
    /// names in other encodings there, and nothing is computed from it, so decode it lossily.
    fn free_text(&self, start: usize, len: usize) -> String {
        String::from_utf8_lossy(&self.bytes[start..start + len])
            .trim()
            .to_owned()
    }

    fn int(&self, field: &str, start: usize, len: usize) -> Result<i64, EdfError> {
        self.text(field, start, len)?
            .parse()
            .map_err(|_| self.err(field, start, len, "not an integer"))
    }

    fn float(&self, field: &str, start: usize, len: usize) -> Result<f64, EdfError> {
        let v: f64 = self
            .text(field, start, len)?
            .parse()
            .map_err(|_| self.err(field, start, len, "not a number"))?;
        if !v.is_finite() {
            return Err(self.err(field, start, len, "not a finite number"));
        }
        Ok(v)
    }
}

/// Read and check an EDF or EDF+C file; samples are scaled to physical units.
pub fn read(path: &Path) -> Result<EdfRecording, EdfError> {
    let bytes = std::fs::read(path).map_err(|cause| EdfError::Io {
        path: path.to_owned(),
        cause,
    })?;
    parse(path, &bytes)
}

/// [`read`] on bytes already in memory (`path` names them in errors).
pub fn parse(path: &Path, bytes: &[u8]) -> Result<EdfRecording, EdfError> {
    let layout = |detail: String| EdfError::Layout {
        path: path.to_owned(),
        detail,
    };
    if bytes.len() < HEADER_BYTES {
        return Err(layout(format!(
            "{} bytes is shorter than the {HEADER_BYTES}-byte EDF header",
            bytes.len()
        )));
    }
    let f = Fields { path, bytes };
    let format = if bytes[0] == 0xFF && &bytes[1..8] == b"BIOSEMI" {
        EdfFormat::Bdf
    } else {
        let version = f.text("version", 0, 8)?;
        if version != "0" {
            return Err(f.err(
                "version",
                0,
                8,
                "EDF files have version \"0\", BDF files byte 255 then \"BIOSEMI\"",
            ));
        }
        EdfFormat::Edf
    };
    let sample_bytes = format.sample_bytes();
    let (digital_lo, digital_hi) = format.digital_range();
    let patient = f.free_text(8, 80);
    let recording = f.free_text(88, 80);
    let start_date = f.text("start date", 168, 8)?;
    let start_time = f.text("start time", 176, 8)?;
    let header_bytes = f.int("number of header bytes", 184, 8)?;
    let reserved = f.text("reserved", 192, 44)?;
    if reserved.starts_with("EDF+D") || reserved.starts_with("BDF+D") {
        return Err(f.err(
            "reserved",
            192,
            44,
            "EDF+D / BDF+D (discontinuous records) is not supported; only continuous files",
        ));
    }
    let n_records = f.int("number of data records", 236, 8)?;
    let record_duration_s = f.float("duration of a data record", 244, 8)?;
    if record_duration_s <= 0.0 {
        return Err(f.err("duration of a data record", 244, 8, "must be > 0 seconds"));
    }
    let ns = f.int("number of signals", 252, 4)?;
    let ns = usize::try_from(ns)
        .ok()
        .filter(|&n| n > 0)
        .ok_or_else(|| f.err("number of signals", 252, 4, "must be at least 1"))?;
    let want_header = HEADER_BYTES * (ns + 1);
    if header_bytes != want_header as i64 {
        return Err(f.err(
            "number of header bytes",
            184,
            8,
            format!("must be 256 * (1 + {ns} signals) = {want_header}"),
        ));
    }
    if bytes.len() < want_header {
        return Err(layout(format!(
            "{} bytes is shorter than the {want_header}-byte header of {ns} signals",
            bytes.len()
        )));
    }

    // Per-signal fields: (name, width); each stored as ns consecutive entries.
    const WIDTHS: [(&str, usize); 10] = [
        ("label", 16),
        ("transducer type", 80),
        ("physical dimension", 8),
        ("physical minimum", 8),
        ("physical maximum", 8),
        ("digital minimum", 8),
        ("digital maximum", 8),
        ("prefiltering", 80),
        ("number of samples in each data record", 8),
        ("reserved", 32),
    ];
    let mut starts = [0usize; 10];
    let mut at = HEADER_BYTES;
    for (i, (_, width)) in WIDTHS.iter().enumerate() {
        starts[i] = at;
        at += width * ns;
    }
    let mut signals = Vec::with_capacity(ns);
    for s in 0..ns {
        let pos = |k: usize| {
            (
                format!("signal {s} {}", WIDTHS[k].0),
                starts[k] + s * WIDTHS[k].1,
                WIDTHS[k].1,
            )
        };
        let text = |k: usize| {
            let (name, start, len) = pos(k);
            f.text(&name, start, len)
        };
        let free_text = |k: usize| {
            let (_, start, len) = pos(k);
            f.free_text(start, len)
        };
        let float = |k: usize| {
            let (name, start, len) = pos(k);
            f.float(&name, start, len)
        };
        let int = |k: usize| {
            let (name, start, len) = pos(k);
            f.int(&name, start, len)
        };
        let label = text(0)?;
        let physical_min = float(3)?;
        let physical_max = float(4)?;
        let (digital_min, digital_max) = (int(5)?, int(6)?);
        let spr = int(8)?;
        let bits = 8 * sample_bytes;
        let in_range = |v: i64| (digital_lo..=digital_hi).contains(&v);
        if !in_range(digital_min) {
            let (name, start, len) = pos(5);
            return Err(f.err(&name, start, len, format!("samples are {bits}-bit")));
        }
        if !in_range(digital_max) || digital_max <= digital_min {
            let (name, start, len) = pos(6);
            return Err(f.err(
                &name,
                start,
                len,
                format!("must be {bits}-bit and above the digital minimum {digital_min}"),
            ));
        }
        if physical_max == physical_min {
            let (name, start, len) = pos(4);
            return Err(f.err(&name, start, len, "equals the physical minimum"));
        }
        let samples_per_record = usize::try_from(spr)
            .ok()
            .filter(|&n| n > 0)
            .ok_or_else(|| {
                let (name, start, len) = pos(8);
                f.err(&name, start, len, "must be at least 1")
            })?;
        signals.push(EdfSignal {
            label,
            transducer: free_text(1),
            physical_dimension: text(2)?,
            physical_min,
            physical_max,
            // Range-checked to 16 or 24 bits above.
            digital_min: digital_min as i32,
            digital_max: digital_max as i32,
            prefiltering: free_text(7),
            samples_per_record,
            samples: Vec::new(),
        });
    }

    let record_bytes: usize = signals
        .iter()
        .map(|s| sample_bytes * s.samples_per_record)
        .sum();
    let data_bytes = bytes.len() - want_header;
    let n_records = if n_records == -1 {
        // "-1" means unknown (still recording); take what the file holds.
        data_bytes / record_bytes
    } else {
        usize::try_from(n_records)
            .map_err(|_| f.err("number of data records", 236, 8, "must be >= 0 (or -1)"))?
    };
    if data_bytes < n_records * record_bytes {
        return Err(layout(format!(
            "truncated: {n_records} data records of {record_bytes} bytes need {} bytes after the header, the file has {data_bytes}",
            n_records * record_bytes
        )));
    }
    if data_bytes != n_records * record_bytes {
        return Err(layout(format!(
            "{} bytes after the {n_records} data records the header declares",
            data_bytes - n_records * record_bytes
        )));
    }

    for s in signals.iter_mut().filter(|s| !s.is_annotation()) {
        s.samples.reserve(n_records * s.samples_per_record);
    }
    let data = &bytes[want_header..];
    let mut annotations = Vec::new();
    for (r, record) in data.chunks_exact(record_bytes).enumerate() {
        let mut at = 0;
        for s in signals.iter_mut() {
            let n = sample_bytes * s.samples_per_record;
            if s.is_annotation() {
                annotations.extend(
                    tals(&record[at..at + n]).map_err(|detail| {
                        layout(format!("data record {r}, {}: {detail}", s.label))
                    })?,
                );
            } else {
                let gain =
                    (s.physical_max - s.physical_min) / f64::from(s.digital_max - s.digital_min);
                let (dmin, pmin) = (f64::from(s.digital_min), s.physical_min);
                let scale = |digital: i32| pmin + (f64::from(digital) - dmin) * gain;
                match format {
                    EdfFormat::Edf => s.samples.extend(
                        record[at..at + n]
                            .chunks_exact(2)
                            .map(|b| scale(i32::from(i16::from_le_bytes([b[0], b[1]])))),
                    ),
                    // 24-bit little-endian two's complement: sign-extend from bit 23.
                    EdfFormat::Bdf => s.samples.extend(
                        record[at..at + n]
                            .chunks_exact(3)
                            .map(|b| scale(i32::from_le_bytes([0, b[0], b[1], b[2]]) >> 8)),
                    ),
                }
            }
            at += n;
        }
    }

    Ok(EdfRecording {
        path: path.to_owned(),
        format,
        reserved,
        patient,
        recording,
        start_date,
        start_time,
        n_records,
        record_duration_s,
        signals,
        annotations,
    })
}

/// The annotations of one record's annotation signal: TALs `+onset[\x15duration]\x14text\x14
/// ...\x14\x00`, NUL-padded. The first TAL of a record (empty texts) only keeps time; skipped.
fn tals(bytes: &[u8]) -> Result<Vec<EdfAnnotation>, String> {
    let mut out = Vec::new();
    for (i, tal) in bytes
        .split(|&b| b == 0)
        .filter(|t| !t.is_empty())
        .enumerate()
    {
        let mut parts = tal.split(|&b| b == 0x14);
        let time = parts.next().unwrap_or_default();
        let time = std::str::from_utf8(time).map_err(|_| format!("TAL {i}: onset is not UTF-8"))?;
        let (onset, duration) = match time.split_once('\u{15}') {
            Some((o, d)) => (o, Some(d)),
            None => (time, None),
        };
        if !(onset.starts_with('+') || onset.starts_with('-')) {
            return Err(format!("TAL {i}: onset {onset:?} must start with + or -"));
        }
        let onset_s: f64 = onset
            .parse()
            .map_err(|_| format!("TAL {i}: onset {onset:?} is not a number"))?;
        let duration_s = duration
            .map(|d| {
                d.parse::<f64>()
                    .map_err(|_| format!("TAL {i}: duration {d:?} is not a number"))
            })
            .transpose()?;
        for text in parts.filter(|t| !t.is_empty()) {
            out.push(EdfAnnotation {
                onset_s,
                duration_s,
                text: String::from_utf8_lossy(text).into_owned(),
            });
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tals_decode_onsets_durations_and_texts() {
        let record =
            b"+0\x14\x14\x00+4.2\x154.1\x14T2\x14\x00-0.5\x14start\x14again\x14\x00\x00\x00";
        let got = tals(record).unwrap();
        let want = [
            (4.2, Some(4.1), "T2"),
            (-0.5, None, "start"),
            (-0.5, None, "again"),
        ];
        assert_eq!(got.len(), 3);
        for (a, (onset_s, duration_s, text)) in got.iter().zip(want) {
            assert_eq!(
                (a.onset_s, a.duration_s, a.text.as_str()),
                (onset_s, duration_s, text)
            );
        }
        assert!(
            tals(b"4.2\x14T1\x14\x00")
                .unwrap_err()
                .contains("must start with")
        );
        assert!(
            tals(b"+x\x14T1\x14\x00")
                .unwrap_err()
                .contains("not a number")
        );
    }

    fn field(text: &str, width: usize) -> Vec<u8> {
        let mut b = text.as_bytes().to_vec();
        b.resize(width, b' ');
        b
    }

    /// A 2-signal EDF+C file: "EEG Cz" (2 samples per record, uV) and annotations (1 sample).
    fn tiny(n_records: usize, records: &[i16]) -> Vec<u8> {
        let mut h = Vec::new();
        for (t, w) in [
            ("0", 8),
            ("X X X X", 80),
            ("Startdate X X X X", 80),
            ("01.01.20", 8),
            ("10.00.00", 8),
            ("768", 8),
            ("EDF+C", 44),
        ] {
            h.extend(field(t, w));
        }
        h.extend(field(&n_records.to_string(), 8));
        h.extend(field("0.5", 8));
        h.extend(field("2", 4));
        for pair in [
            ("EEG Cz", "EDF Annotations", 16),
            ("AgAgCl", "", 80),
            ("uV", "", 8),
            ("-100", "-1", 8),
            ("100", "1", 8),
            ("-2048", "-32768", 8),
            ("2047", "32767", 8),
            ("HP:0.1Hz", "", 80),
            ("2", "1", 8),
            ("", "", 32),
        ] {
            h.extend(field(pair.0, pair.2));
            h.extend(field(pair.1, pair.2));
        }
        for v in records {
            h.extend(v.to_le_bytes());
        }
        h
    }

    #[test]
    fn scales_digital_to_physical() {
        // Two records: Cz samples, then one annotation sample each.
        let bytes = tiny(2, &[-2048, 2047, 0, 0, 1024, 0]);
        let edf = parse(Path::new("t.edf"), &bytes).unwrap();
        assert_eq!(edf.n_records, 2);
        assert_eq!(edf.reserved, "EDF+C");
        assert_eq!(edf.sfreq_hz(0), 4.0);
        let cz = &edf.signals[0];
        assert_eq!(cz.label, "EEG Cz");
        assert_eq!(cz.volts_per_unit(), Some(1e-6));
        let gain = 200.0 / 4095.0;
        let want = [
            -100.0,
            100.0,
            -100.0 + 2048.0 * gain,
            -100.0 + 3072.0 * gain,
        ];
        for (got, want) in cz.samples.iter().zip(want) {
            assert!((got - want).abs() < 1e-9, "{:?}", cz.samples);
        }
        assert!(edf.signals[1].is_annotation() && edf.signals[1].samples.is_empty());
    }

    #[test]
    fn bad_headers_name_the_field() {
        let good = tiny(1, &[0, 0, 0]);
        let mut b = good.clone();
        b[0] = b'1';
        let e = parse(Path::new("v.edf"), &b).unwrap_err().to_string();
        assert!(e.contains("v.edf") && e.contains("`version`"), "{e}");

        let mut b = good.clone();
        // Signal 0's digital maximum starts after 256 + 2 * (16 + 80 + 8 + 8 + 8 + 8).
        let at = 256 + 2 * (16 + 80 + 8 + 8 + 8 + 8);
        b[at..at + 8].copy_from_slice(b"-4000   ");
        let e = parse(Path::new("d.edf"), &b).unwrap_err().to_string();
        assert!(e.contains("signal 0 digital maximum"), "{e}");

        let e = parse(Path::new("t.edf"), &good[..good.len() - 1])
            .unwrap_err()
            .to_string();
        assert!(e.contains("truncated"), "{e}");

        let mut b = good.clone();
        b[236..244].copy_from_slice(b"abc     ");
        let e = parse(Path::new("n.edf"), &b).unwrap_err().to_string();
        assert!(
            e.contains("`number of data records` (bytes 236..244)") && e.contains("integer"),
            "{e}"
        );
        assert!(parse(Path::new("s.edf"), &good[..100]).is_err());
    }

    /// A 2-signal BDF+C file: "EEG Cz" (2 samples per record, ±1000 uV over the full 24-bit
    /// range) and a "BDF Annotations" signal of 8 three-byte slots (24 bytes per record).
    fn tiny_bdf(cz: &[[i32; 2]], tals: &[&[u8]]) -> Vec<u8> {
        let mut h = vec![0xFFu8];
        h.extend(b"BIOSEMI");
        for (t, w) in [
            ("X X X X", 80),
            ("Startdate X X X X", 80),
            ("01.01.20", 8),
            ("10.00.00", 8),
            ("768", 8),
            ("BDF+C", 44),
        ] {
            h.extend(field(t, w));
        }
        h.extend(field(&cz.len().to_string(), 8));
        h.extend(field("1", 8));
        h.extend(field("2", 4));
        for pair in [
            ("EEG Cz", "BDF Annotations", 16),
            ("AgAgCl", "", 80),
            ("uV", "", 8),
            ("-1000", "-1", 8),
            ("1000", "1", 8),
            ("-8388608", "-8388608", 8),
            ("8388607", "8388607", 8),
            ("", "", 80),
            ("2", "8", 8),
            ("", "", 32),
        ] {
            h.extend(field(pair.0, pair.2));
            h.extend(field(pair.1, pair.2));
        }
        for (r, samples) in cz.iter().enumerate() {
            for v in samples {
                h.extend(&v.to_le_bytes()[..3]);
            }
            let mut tal = tals[r].to_vec();
            tal.resize(24, 0);
            h.extend(tal);
        }
        h
    }

    #[test]
    fn bdf_reads_24_bit_samples_and_its_annotations() {
        let bytes = tiny_bdf(
            &[[-8_388_608, 8_388_607], [-2, 4_194_304]],
            &[b"+0\x14\x14\x00+0.5\x14go\x14\x00", b"+1\x14\x14\x00"],
        );
        let rec = parse(Path::new("t.bdf"), &bytes).unwrap();
        assert_eq!(rec.format, EdfFormat::Bdf);
        assert_eq!(rec.reserved, "BDF+C");
        let cz = &rec.signals[0];
        let gain = 2000.0 / 16_777_215.0;
        let want = [
            -1000.0,
            1000.0,
            -1000.0 + (8_388_606.0) * gain,
            -1000.0 + (4_194_304.0 + 8_388_608.0) * gain,
        ];
        for (got, want) in cz.samples.iter().zip(want) {
            assert!((got - want).abs() < 1e-9, "{got} vs {want}");
        }
        assert!(
            cz.samples[2] < 0.0,
            "a negative 24-bit sample is sign-extended"
        );
        assert!(rec.signals[1].is_annotation() && rec.signals[1].samples.is_empty());
        assert_eq!(rec.annotations.len(), 1);
        assert_eq!(rec.annotations[0].text, "go");
        assert!((rec.annotations[0].onset_s - 0.5).abs() < 1e-12);
    }

    #[test]
    fn bdf_refuses_what_it_cannot_hold() {
        // A digital maximum beyond 24 bits names the field and the bit depth.
        let mut b = tiny_bdf(&[[0, 0]], &[b"+0\x14\x14\x00"]);
        let at = 256 + 2 * (16 + 80 + 8 + 8 + 8 + 8);
        b[at..at + 8].copy_from_slice(b"9999999 ");
        let e = parse(Path::new("t.bdf"), &b).unwrap_err().to_string();
        assert!(
            e.contains("signal 0 digital maximum") && e.contains("24-bit"),
            "{e}"
        );
        // A record cut short is a truncation, not garbage samples.
        let b = tiny_bdf(&[[0, 0], [1, 1]], &[b"+0\x14\x14\x00", b"+1\x14\x14\x00"]);
        let e = parse(Path::new("t.bdf"), &b[..b.len() - 5])
            .unwrap_err()
            .to_string();
        assert!(e.contains("truncated"), "{e}");
    }
}
