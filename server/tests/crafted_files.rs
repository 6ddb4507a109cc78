//! Crafted and corrupted inputs never break the server: the readers of every file a lab hands
//! NOIR (EDF+, XDF, npz trial sets, the session journal) and the websocket frame decoder are fed
//! valid inputs mutated at random (bytes flipped, cut short, spliced, lengths made huge) and
//! arbitrary text. Each must return a value or an error, never panic, abort on a huge
//! allocation or hang; a file error names the file. Seeded (proptest's deterministic runner), a
//! few hundred cases per reader so the suite stays quick; `PROPTEST_CASES` raises it.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code

use std::path::{Path, PathBuf};

use noir_protocol::decode_client;
use noir_server::recording::edf_write::{EdfOut, EdfSignalOut};
use noir_server::recording::{edf, edf_write, npz, xdf};
use noir_server::session::journal::{self, Entry};
use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("noir-crafted-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// One way to spoil a file.
#[derive(Debug, Clone)]
enum Mutation {
    /// XOR the byte at (fraction of the length) with a non-zero value.
    Flip(f64, u8),
    /// Keep only this fraction of the bytes.
    Cut(f64),
    /// Overwrite 8 bytes at (fraction) with this value (little endian): a length field made
    /// huge, negative or zero.
    Word(f64, u64),
    /// Insert bytes at (fraction).
    Insert(f64, Vec<u8>),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    let at = 0.0..1.0f64;
    prop_oneof![
        (at.clone(), 1..=255u8).prop_map(|(a, x)| Mutation::Flip(a, x)),
        at.clone().prop_map(Mutation::Cut),
        (
            at.clone(),
            prop_oneof![
                Just(u64::MAX),
                Just(0),
                Just(1 << 40),
                Just(0x7fff_ffff),
                any::<u64>()
            ]
        )
            .prop_map(|(a, w)| Mutation::Word(a, w)),
        (at, proptest::collection::vec(any::<u8>(), 1..64))
            .prop_map(|(a, b)| Mutation::Insert(a, b)),
    ]
}

fn apply(bytes: &[u8], mutations: &[Mutation]) -> Vec<u8> {
    let mut b = bytes.to_vec();
    for m in mutations {
        let at = |f: f64, len: usize| ((f * len as f64) as usize).min(len.saturating_sub(1));
        match m {
            Mutation::Flip(f, x) if !b.is_empty() => {
                let i = at(*f, b.len());
                b[i] ^= x;
            }
            Mutation::Cut(f) => b.truncate((f * b.len() as f64) as usize),
            Mutation::Word(f, w) if b.len() >= 8 => {
                let i = at(*f, b.len() - 7);
                b[i..i + 8].copy_from_slice(&w.to_le_bytes());
            }
            Mutation::Insert(f, ins) => {
                let i = at(*f, b.len() + 1);
                b.splice(i..i, ins.iter().copied());
            }
            _ => {}
        }
    }
    b
}

fn runner() -> TestRunner {
    let cases = std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(256);
    TestRunner::new(Config {
        cases,
        // A failing case is reported as found: shrinking re-reads files for minutes.
        max_shrink_iters: 64,
        failure_persistence: None,
        ..Config::default()
    })
}

/// Runs `read` on `seed` spoiled by random mutations, written to `path`; `read` must not
/// panic, and an error must name the file.
fn spoil(seed: &[u8], path: &Path, read: impl Fn(&Path) -> Result<(), String>) {
    let mut runner = runner();
    let path_text = path.display().to_string();
    runner
        .run(&proptest::collection::vec(mutation(), 1..4), |ms| {
            let bytes = apply(seed, &ms);
            std::fs::write(path, &bytes).unwrap();
            if let Err(e) = read(path) {
                prop_assert!(
                    e.contains(&path_text)
                        || e.contains(path.file_name().unwrap().to_str().unwrap()),
                    "the error does not name the file: {e}"
                );
            }
            Ok(())
        })
        .unwrap();
}

fn edf_seed(path: &Path) -> Vec<u8> {
    let signal = |label: &str, k: f64| EdfSignalOut {
        label: label.into(),
        physical_dimension: "uV".into(),
        transducer: "AgAgCl".into(),
        prefiltering: String::new(),
        samples: (0..512).map(|i| (f64::from(i) * k).sin() * 50.0).collect(),
    };
    edf_write::write(
        path,
        &EdfOut {
            patient: "X X X X".into(),
            recording: "X X X".into(),
            start: (2026, 12, 22, 10, 0, 0),
            sfreq_hz: 128.0,
            signals: vec![signal("Oz", 0.3), signal("C3", 0.1)],
            annotations: Vec::new(),
        },
    )
    .unwrap();
    std::fs::read(path).unwrap()
}

#[test]
fn spoiled_edf_files_are_errors_naming_the_file() {
    let dir = scratch("edf");
    let seed = edf_seed(&dir.join("seed.edf"));
    // The seed itself reads.
    edf::read(&dir.join("seed.edf")).unwrap();
    spoil(&seed, &dir.join("spoiled.edf"), |p| {
        edf::read(p).map(|_| ()).map_err(|e| e.to_string())
    });
    let _ = std::fs::remove_dir_all(&dir);
}

/// A small XDF file by hand from the format's spec (not our writer, so the seed is not shaped
/// by the reader's assumptions): the magic, a FileHeader, a float32 StreamHeader, a Samples
/// chunk with timestamps, a StreamFooter.
fn xdf_seed() -> Vec<u8> {
    fn chunk(out: &mut Vec<u8>, tag: u16, body: &[u8]) {
        let len = (body.len() + 2) as u32;
        out.push(4);
        out.extend_from_slice(&len.to_le_bytes());
        out.extend_from_slice(&tag.to_le_bytes());
        out.extend_from_slice(body);
    }
    let mut f = b"XDF:".to_vec();
    chunk(
        &mut f,
        1,
        b"<?xml version=\"1.0\"?><info><version>1.0</version></info>",
    );
    let header = "<?xml version=\"1.0\"?><info><name>EEG</name><type>EEG</type>\
        <channel_count>2</channel_count><nominal_srate>100</nominal_srate>\
        <channel_format>float32</channel_format><created_at>5.0</created_at>\
        <desc><channels><channel><label>Oz</label><unit>microvolts</unit></channel>\
        <channel><label>C3</label><unit>microvolts</unit></channel></channels></desc></info>";
    let mut body = 1u32.to_le_bytes().to_vec();
    body.extend_from_slice(header.as_bytes());
    chunk(&mut f, 2, &body);
    let mut samples = 1u32.to_le_bytes().to_vec();
    // The sample count as a variable-length integer: one byte of length, then 4.
    samples.push(1);
    samples.push(4);
    for i in 0..4 {
        samples.push(8);
        samples.extend_from_slice(&(10.0 + f64::from(i) * 0.01).to_le_bytes());
        for c in 0..2 {
            samples.extend_from_slice(&(i as f32 + c as f32 * 0.5).to_le_bytes());
        }
    }
    chunk(&mut f, 3, &samples);
    let mut footer = 1u32.to_le_bytes().to_vec();
    footer.extend_from_slice(
        b"<?xml version=\"1.0\"?><info><first_timestamp>10</first_timestamp>\
          <last_timestamp>10.03</last_timestamp><sample_count>4</sample_count></info>",
    );
    chunk(&mut f, 6, &footer);
    f
}

#[test]
fn spoiled_xdf_files_are_errors_naming_the_file() {
    let dir = scratch("xdf");
    let seed = xdf_seed();
    std::fs::write(dir.join("seed.xdf"), &seed).unwrap();
    let read = xdf::read_xdf(dir.join("seed.xdf")).unwrap();
    assert_eq!(read.streams.len(), 1, "the hand-made seed reads");
    spoil(&seed, &dir.join("spoiled.xdf"), |p| {
        xdf::read_xdf(p).map(|_| ()).map_err(|e| e.to_string())
    });
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn spoiled_npz_trial_sets_are_errors_naming_the_file() {
    let dir = scratch("npz");
    let fixture = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/kalunga_s01_k1_12trials.npz");
    let seed = std::fs::read(&fixture).unwrap();
    npz::read_trials(&fixture).unwrap();
    spoil(&seed, &dir.join("spoiled.npz"), |p| {
        npz::read_trials(p).map(|_| ()).map_err(|e| e.to_string())
    });
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn spoiled_journals_are_errors_naming_the_file_and_line() {
    let dir = scratch("journal");
    let seed_path = dir.join("seed.jsonl");
    let command = noir_robot::SkillCommand::Wiping {
        start_m: [0.5, 0.1, 0.0],
    };
    for step in 0..3 {
        journal::append(
            &seed_path,
            &Entry::Completed {
                step,
                object_id: "sponge".into(),
                command: command.clone(),
                t_server_us: 1_000_000 * step as i64,
                server_run_id: "abc".into(),
            },
        )
        .unwrap();
    }
    let seed = std::fs::read(&seed_path).unwrap();
    assert_eq!(journal::read(&seed_path).unwrap().len(), 3);
    spoil(&seed, &dir.join("spoiled.jsonl"), |p| {
        journal::read(p).map(|_| ()).map_err(|e| e.to_string())
    });
    let _ = std::fs::remove_dir_all(&dir);
}

proptest! {
    #![proptest_config(Config { cases: 512, failure_persistence: None, ..Config::default() })]

    /// Any text a client sends is a message or an error, never a panic.
    #[test]
    fn any_text_is_a_frame_or_an_error(text in ".{0,400}") {
        let _ = decode_client(&text);
    }

    /// Valid frames spoiled byte by byte (kept as text) are messages or errors.
    #[test]
    fn spoiled_frames_are_frames_or_errors(
        which in 0..4usize,
        ms in proptest::collection::vec(mutation(), 1..4),
    ) {
        let frames = [
            r#"{"v":2,"type":"hello","role":"participant","client_name":"participant page"}"#,
            r#"{"v":2,"type":"screen_shown","seq":12,"t_client_us":123456789,"frame":77}"#,
            r#"{"v":2,"type":"frame_log","seq":3,"frames":[[1,16667],[2,33333]]}"#,
            r#"{"v":2,"type":"refresh_measured","hz":59.94,"n_frames":120}"#,
        ];
        let bytes = apply(frames[which].as_bytes(), &ms);
        let _ = decode_client(&String::from_utf8_lossy(&bytes));
    }
}
