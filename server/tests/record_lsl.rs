//! `noir record --source lsl:name=...` against a pylsl outlet in another process: the stream is
//! resolved by name, recorded to XDF with its labels, rate and every value pushed.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use noir_server::recording::xdf::{XdfValues, read_xdf};

fn lsl_python() -> Option<PathBuf> {
    let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("../build/lsl.env");
    let text = std::fs::read_to_string(&file).ok();
    let py = text
        .as_deref()
        .and_then(|t| t.lines().find_map(|l| l.strip_prefix("NOIR_LSL_PYTHON=")))
        .map(|p| PathBuf::from(p.trim()))
        .filter(|p| p.is_file());
    if py.is_none() {
        noir_testkit::skip(
            "record_lsl",
            &format!("no pylsl python in {} (run scripts/setup)", file.display()),
        );
    }
    py
}

const OUTLET: &str = r#"
import sys, time
from pylsl import StreamInfo, StreamOutlet, local_clock
name = sys.argv[1]
info = StreamInfo(name, "EEG", 3, 200.0, "float32", name + "-src")
chans = info.desc().append_child("channels")
for label in ["C3", "Cz", "C4"]:
    chans.append_child("channel").append_child_value("label", label)
out = StreamOutlet(info, chunk_size=10)
print("ready", flush=True)
sent = 0
start = local_clock()
while sent < 1200:
    due = int((local_clock() - start) * 200.0) + 1
    while sent < min(due, 1200):
        # Stamped on the device's sample clock, as an amplifier's driver does: push-time
        # stamps would move with this script's scheduling and read as gaps on a busy machine.
        out.push_sample([sent, sent + 0.5, -sent], start + sent / 200.0)
        sent += 1
    time.sleep(0.005)
time.sleep(3)
"#;

#[test]
fn an_lsl_stream_records_to_xdf() {
    let Some(py) = lsl_python() else { return };
    let name = format!("noir-record-{}", std::process::id());
    let mut child = Command::new(&py)
        .args(["-c", OUTLET, &name])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    assert_eq!(line.trim(), "ready");
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("record_lsl");
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join(format!("{name}.xdf"));
    let o = Command::new(env!("CARGO_BIN_EXE_noir"))
        .args([
            "record",
            "--source",
            &format!("lsl:name={name}"),
            "--seconds",
            "2",
            "--out",
            out.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let _ = child.kill();
    let _ = child.wait();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        stdout.contains("400 samples of 3 channels") && stdout.contains("0 gaps"),
        "{stdout}"
    );
    let xdf = read_xdf(&out).unwrap();
    let eeg = xdf.streams.iter().find(|s| s.stream_type == "EEG").unwrap();
    assert_eq!(eeg.channel_labels, ["C3", "Cz", "C4"]);
    assert_eq!(eeg.nominal_srate_hz, 200.0);
    let XdfValues::F32(v) = &eeg.values else {
        panic!("not float32")
    };
    // Consecutive pushed samples: channel 0 counts up by one, the others follow it.
    let first = v[0];
    for (k, frame) in v.chunks_exact(3).enumerate() {
        assert_eq!(
            frame,
            [
                first + k as f32,
                first + k as f32 + 0.5,
                -(first + k as f32)
            ]
        );
    }
    let ts = &eeg.timestamps_s;
    assert!(ts.windows(2).all(|w| w[1] > w[0]), "timestamps increase");
}
