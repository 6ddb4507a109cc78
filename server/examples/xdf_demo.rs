//! Writes a small XDF session (8-channel EEG at 250 Hz, a marker stream, a JSON frame log, a
//! clock offset) to the given path, to try the writer or feed a reader:
//! `cargo run -p noir-server --example xdf_demo -- /tmp/demo.xdf`.

use std::f64::consts::TAU;

use anyhow::Context;
use noir_server::recording::xdf::{ChannelFormat, StreamSpec, XdfWriter};

#[allow(clippy::print_stdout)] // the summary is the output
fn main() -> anyhow::Result<()> {
    let path = std::env::args()
        .nth(1)
        .context("usage: xdf_demo OUT.xdf (the file must not exist)")?;
    let mut w = XdfWriter::create(&path)?;
    let eeg = w.add_stream(&StreamSpec {
        name: "demo-EEG".to_owned(),
        stream_type: "EEG".to_owned(),
        channel_format: ChannelFormat::Float32,
        channel_count: 8,
        nominal_srate_hz: 250.0,
        channel_labels: ["PO7", "PO3", "POz", "PO4", "PO8", "O1", "Oz", "O2"]
            .map(String::from)
            .to_vec(),
        channel_units: vec!["microvolts".to_owned(); 8],
        source_id: "noir-xdf-demo".to_owned(),
        created_at_s: 0.0,
    })?;
    let markers = w.add_stream(&StreamSpec::strings("noir-markers", "Markers", 0.0))?;
    let frames = w.add_stream(&StreamSpec::strings("noir-frames", "FrameLog", 0.0))?;
    w.clock_offset(eeg, 0.0, 0.0)?;
    // 10 s of a 10 Hz SSVEP-like sine, in 40 ms blocks, as an amplifier would deliver it.
    for block in 0..250_usize {
        let ts: Vec<f64> = (0..10).map(|k| (block * 10 + k) as f64 / 250.0).collect();
        let x: Vec<f32> = ts
            .iter()
            .flat_map(|t| {
                (0..8).map(move |c| (10.0 * (TAU * 10.0 * t + f64::from(c))).sin() as f32)
            })
            .collect();
        w.push_f32(eeg, &x, &ts)?;
        if block % 25 == 0 {
            w.push_strings(markers, &[format!("trial {}", block / 25)], &ts[..1])?;
        }
        let frame = format!(r#"{{"frame":{block},"t_present_us":{}}}"#, block * 40_000);
        w.push_strings(frames, &[frame], &ts[..1])?;
    }
    for s in w.finish()? {
        println!(
            "{}: {} samples, measured {:?} Hz",
            s.name, s.sample_count, s.measured_srate_hz
        );
    }
    Ok(())
}
