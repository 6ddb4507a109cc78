//! Shared by the LSL tests and the LSL throughput benchmark: liblsl and the pylsl venv from
//! `scripts/setup`, python children, resolving and pulling.

#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::print_stderr,
    dead_code
)] // test code; not every user uses every helper

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use noir_server::acquisition::lsl::{Inlet, LSL_ENV_FILE, Lsl, StreamInfo};

/// Generous: resolving on a loaded 2-core machine can take a while; it returns at first match.
pub const RESOLVE_TIMEOUT_S: f64 = 10.0;
pub const OPEN_TIMEOUT_S: f64 = 10.0;

pub fn lsl() -> Option<Lsl> {
    match Lsl::locate() {
        Ok(path) => Some(Lsl::load(&path).expect("liblsl found but does not load")),
        Err(e) => {
            noir_testkit::skip("the LSL tests", &format!("{e}"));
            None
        }
    }
}

/// The pylsl venv's python (written by scripts/setup next to the library path).
pub fn python() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("NOIR_LSL_PYTHON") {
        return Some(PathBuf::from(p));
    }
    let file = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(LSL_ENV_FILE);
    let text = std::fs::read_to_string(&file).ok()?;
    let p = text
        .lines()
        .find_map(|l| l.strip_prefix("NOIR_LSL_PYTHON="))?;
    let p = PathBuf::from(p.trim());
    if p.is_file() {
        Some(p)
    } else {
        noir_testkit::skip(
            "the LSL tests",
            &format!("{} names {} (missing)", file.display(), p.display()),
        );
        None
    }
}

pub fn lsl_and_python() -> Option<(Lsl, PathBuf)> {
    let lsl = lsl()?;
    match python() {
        Some(py) => Some((lsl, py)),
        None => {
            noir_testkit::skip("the LSL tests", "no pylsl python (run scripts/setup)");
            None
        }
    }
}

/// Unique per test and run, so parallel tests and earlier runs never see each other's streams.
pub fn unique(tag: &str) -> String {
    let nanos = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.subsec_nanos());
    format!("noir-test-{tag}-{}-{nanos}", std::process::id())
}

/// A python child that is killed when the test ends, however it ends.
pub struct Py {
    pub child: Child,
    stdout: BufReader<ChildStdout>,
}

impl Py {
    pub fn spawn(python: &Path, script: &str, args: &[&str]) -> Self {
        let mut child = Command::new(python)
            .arg("-c")
            .arg(script)
            .args(args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::null()) // liblsl logs its start-up to stderr
            .spawn()
            .expect("spawn the pylsl python");
        let stdout = BufReader::new(child.stdout.take().unwrap());
        Self { child, stdout }
    }

    pub fn line(&mut self) -> String {
        let mut line = String::new();
        self.stdout.read_line(&mut line).unwrap();
        line.trim().to_owned()
    }
}

impl Drop for Py {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

pub fn resolve_one(lsl: &Lsl, name: &str) -> StreamInfo {
    let mut found = lsl.resolve("name", name, RESOLVE_TIMEOUT_S).unwrap();
    assert_eq!(found.len(), 1, "streams named {name}: {found:?}");
    found.remove(0)
}

/// Pulls until `n` samples arrived or `deadline_s` passed.
pub fn pull_n(inlet: &mut Inlet, n: usize, deadline_s: f64) -> (Vec<f32>, Vec<f64>) {
    let (mut x, mut t) = (Vec::new(), Vec::new());
    let end = Instant::now() + Duration::from_secs_f64(deadline_s);
    while t.len() < n && Instant::now() < end {
        let want = n - t.len();
        inlet.pull_chunk(&mut x, &mut t, want, 0.2).unwrap();
    }
    (x, t)
}

/// 256 channels x 2 kHz float32 from pylsl at real time, paced on the wall clock; channel 0 of
/// sample i is i, so a gap is a lost sample.
pub const PY_FAST_OUTLET: &str = r#"
import sys, time, numpy as np, pylsl
name, secs = sys.argv[1], float(sys.argv[2])
n_ch, rate, chunk = 256, 2000.0, 40
out = pylsl.StreamOutlet(pylsl.StreamInfo(name, 'EEG', n_ch, rate, 'float32', name))
print('ready', flush=True)
if not out.wait_for_consumers(30):
    sys.exit(3)
base = np.tile(np.arange(n_ch, dtype=np.float32) * np.float32(0.001), (chunk, 1))
n_total = int(secs * rate)
i = 0
t_start = time.perf_counter()
while i < n_total:
    out.push_chunk(base + np.arange(i, i + chunk, dtype=np.float32)[:, None])
    i += chunk
    lag = t_start + i / rate - time.perf_counter()
    if lag > 0:
        time.sleep(lag)
print('pushed', i, flush=True)
sys.stdin.read()
"#;

/// CPU seconds (user + system) from a /proc stat file; clock ticks at the usual 100 Hz.
pub fn cpu_s(stat_path: &str) -> f64 {
    let text = std::fs::read_to_string(stat_path).unwrap();
    let after = &text[text.rfind(')').unwrap() + 2..];
    let f: Vec<&str> = after.split_whitespace().collect();
    // Fields 14 and 15 of proc(5) (utime, stime) are 11 and 12 after the command name.
    (f[11].parse::<f64>().unwrap() + f[12].parse::<f64>().unwrap()) / 100.0
}
