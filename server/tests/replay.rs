//! Replaying real EDF+ EEG (PhysioNet EEGMMIDB S001, ODC-By) through the live path: every frame
//! and every annotation arrives in order on the server clock, into a ring buffer that sees no
//! gap, and epochs cut at the markers equal the file's samples.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)]

use std::path::Path;
use std::time::Instant;

use noir_server::acquisition::replay::{Pace, Replay, Source};
use noir_server::acquisition::ring::StreamRing;
use noir_server::recording::edf;

fn physionet(file: &str) -> Option<edf::EdfRecording> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data/eeg/mi_physionet_eegbci")
        .join(&file[..4])
        .join(format!("{file}.edf"));
    if !path.is_file() {
        noir_testkit::skip("replay", &format!("{} not found", path.display()));
        return None;
    }
    Some(edf::read(&path).unwrap())
}

#[test]
fn edf_replay_delivers_every_frame_and_marker_on_the_server_clock() {
    let Some(rec) = physionet("S001R04") else {
        return;
    };
    let t0_us = 5_000_000;
    let mut replay = Replay::from_edf(&rec, 0.1, t0_us, Pace::AsFastAsPossible).unwrap();
    let info = replay.info().clone();
    assert_eq!((info.n_channels, info.sfreq_hz), (64, 160.0));
    let mut ring = StreamRing::new(info.n_channels, info.sfreq_hz, 200.0);
    let (mut n_frames, mut markers) = (0, Vec::new());
    while let Some(chunk) = replay.next_chunk().unwrap() {
        n_frames += chunk.t_us.len();
        assert_eq!(
            ring.push(&chunk.frames, &chunk.t_us).unwrap(),
            vec![],
            "no gap, jump or drift"
        );
        markers.extend(chunk.markers);
    }
    assert_eq!(n_frames, rec.signals[0].samples.len());
    assert_eq!(markers.len(), rec.annotations.len());
    for (m, a) in markers.iter().zip(&rec.annotations) {
        assert_eq!(m.text, a.text);
        assert_eq!(m.t_us, t0_us + (a.onset_s * 1e6).round() as i64);
    }
    // The epoch after the fourth cue equals the file's samples from that onset on.
    let cue = &rec.annotations[3];
    let epoch = ring.epoch(markers[3].t_us, 0.5, 1.0).unwrap();
    let first = ((cue.onset_s + 0.5) * 160.0).round() as usize;
    for c in [0, 10, 63] {
        for s in [0, 80, 159] {
            let want = rec.signals[c].samples[first + s] as f32;
            assert_eq!(
                epoch[c * 160 + s],
                f64::from(want),
                "channel {c} sample {s}"
            );
        }
    }
}

#[test]
fn real_time_replay_waits_for_each_chunk() {
    let Some(rec) = physionet("S001R04") else {
        return;
    };
    let mut replay = Replay::from_edf(&rec, 0.05, 0, Pace::RealTime).unwrap();
    let began = Instant::now();
    let mut frames = 0;
    while frames < 48 {
        frames += replay.next_chunk().unwrap().unwrap().t_us.len();
    }
    // 48 frames at 160 Hz are 0.3 s of signal: released no sooner than they were "sampled".
    assert!(
        began.elapsed().as_secs_f64() >= 0.3 - 1e-3,
        "{:?}",
        began.elapsed()
    );
}
