//! Shared by the tests that run the real `noir serve` binary: the server process, a websocket
//! client playing the participant page or the experimenter, and the Python venvs with pyxdf
//! and pylsl.

#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::print_stderr,
    dead_code
)] // test code; not every test uses every helper

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use futures_util::{SinkExt, StreamExt};
use noir_protocol::stimulus::{FlickerMode, FlickerTarget, FrameRecord, RefreshReport, Screen};
use noir_protocol::{ClientEnvelope, ClientMessage, Role, ServerEvent, ServerMessage};
use noir_stimulus::modulation;
use tokio_tungstenite::tungstenite::Message;

pub const TOKEN: &str = "serve-test-token-0123456789abcdef";
/// The participant pairing code the test config sets; [`Ws::join`] says it for participants.
pub const PAIR_CODE: &str = "serve-test-pair";

/// The repository root.
pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// A fresh directory under the target's temp dir.
pub fn tmp_dir(name: &str) -> PathBuf {
    let nanos = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.subsec_nanos());
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("{name}-{}-{nanos}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// `noir serve` in a child process, killed when dropped.
pub struct Serve {
    pub child: Child,
    pub base_url: String,
    pub recording: Option<PathBuf>,
    /// The server's log (its stderr).
    pub log: PathBuf,
    _stdout: BufReader<ChildStdout>,
}

impl Serve {
    /// Start with `extra_toml` appended to a config that serves the repository's static files
    /// on a free loopback port with [`TOKEN`]; waits for the URLs to be printed.
    pub fn start(dir: &Path, extra_toml: &str) -> Self {
        let static_dir = repo().join("static");
        let config = dir.join("noir.toml");
        std::fs::write(
            &config,
            format!(
                "[server]\nport = 0\nstatic_dir = {static_dir:?}\nexperimenter_token = \"{TOKEN}\"\nparticipant_pairing_code = \"{PAIR_CODE}\"\n\n{extra_toml}\n"
            ),
        )
        .unwrap();
        let log = dir.join("serve.log");
        let mut child = Command::new(env!("CARGO_BIN_EXE_noir"))
            .args(["serve", "--config"])
            .arg(&config)
            .current_dir(dir)
            .env("NOIR_LOG__FILTER", "info")
            .env("NO_COLOR", "1")
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(&log).unwrap())
            .spawn()
            .unwrap();
        let mut stdout = BufReader::new(child.stdout.take().unwrap());
        let (mut base_url, mut recording) = (None, None);
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            assert!(
                Instant::now() < deadline,
                "noir serve did not print its URLs"
            );
            let mut line = String::new();
            if stdout.read_line(&mut line).unwrap() == 0 {
                panic!(
                    "noir serve exited before printing its URLs ({:?}): {}",
                    child.wait(),
                    std::fs::read_to_string(&log).unwrap_or_default()
                );
            }
            if let Some(url) = line.trim().strip_prefix("NOIR server listening on ") {
                base_url = Some(url.to_owned());
            }
            if let Some(path) = line.trim().strip_prefix("recording:") {
                let path = path.trim();
                if !path.starts_with("off") {
                    recording = Some(dir.join(path));
                }
            }
            if line.contains("Press Ctrl-C") {
                break;
            }
        }
        Self {
            child,
            base_url: base_url.expect("a listening line"),
            recording,
            log,
            _stdout: stdout,
        }
    }

    /// What the server logged so far.
    pub fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    pub fn ws_url(&self) -> String {
        format!(
            "{}{}",
            self.base_url.replace("http://", "ws://"),
            noir_protocol::WS_PATH
        )
    }

    /// SIGKILL: no footers, no flush; the file holds what was written.
    pub fn kill9(&mut self) {
        self.child.kill().unwrap();
        let status = self.child.wait().unwrap();
        use std::os::unix::process::ExitStatusExt;
        assert_eq!(status.signal(), Some(9), "{status:?}");
    }

    /// SIGTERM and wait: the server closes the session cleanly.
    pub fn terminate(&mut self) {
        let pid = self.child.id().to_string();
        let ok = Command::new("kill")
            .args(["-TERM", &pid])
            .status()
            .unwrap()
            .success();
        assert!(ok);
        let deadline = Instant::now() + Duration::from_secs(15);
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                assert!(
                    status.success(),
                    "noir serve exited with {status:?}: {}",
                    self.log_text()
                );
                return;
            }
            assert!(
                Instant::now() < deadline,
                "noir serve did not stop on SIGTERM"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for Serve {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

type Socket =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// A websocket client speaking the protocol. A background task reads the socket all the time
/// (as a browser does), so the server's pings are answered while the test is busy elsewhere.
pub struct Ws {
    sink: futures_util::stream::SplitSink<Socket, Message>,
    frames: tokio::sync::mpsc::UnboundedReceiver<Message>,
    reader: tokio::task::JoinHandle<()>,
    /// The newest server stamp seen, and when it arrived: the server clock, estimated.
    last_stamp: Option<(i64, Instant)>,
    pub client_id: u64,
}

impl Drop for Ws {
    fn drop(&mut self) {
        self.reader.abort();
    }
}

impl Ws {
    /// Connect and say hello; a participant without a `token` says [`PAIR_CODE`].
    pub async fn join(url: &str, role: Role, token: Option<&str>) -> Self {
        let (socket, _) = tokio_tungstenite::connect_async(url).await.unwrap();
        let (sink, mut stream) = socket.split();
        let (tx, frames) = tokio::sync::mpsc::unbounded_channel();
        let reader = tokio::spawn(async move {
            while let Some(Ok(frame)) = stream.next().await {
                if tx.send(frame).is_err() {
                    return;
                }
            }
        });
        let mut ws = Self {
            sink,
            frames,
            reader,
            last_stamp: None,
            client_id: 0,
        };
        let token = match (role, token) {
            (Role::Participant, None) => Some(PAIR_CODE),
            (_, token) => token,
        };
        ws.send(ClientMessage::Hello {
            role,
            token: token.map(str::to_owned),
            client_name: format!("serve test {role:?}"),
        })
        .await;
        let welcome = ws
            .recv_until(|m| matches!(m, ServerMessage::Welcome { .. }))
            .await;
        if let ServerMessage::Welcome { client_id, .. } = welcome.msg {
            ws.client_id = client_id;
        }
        ws
    }

    pub async fn send(&mut self, msg: ClientMessage) {
        let text = serde_json::to_string(&ClientEnvelope::new(msg)).unwrap();
        self.sink.send(Message::text(text)).await.unwrap();
    }

    pub async fn control(&mut self, command: noir_protocol::ControlCommand) {
        self.send(ClientMessage::Control { command }).await;
    }

    /// The server clock now, from the newest stamp received.
    pub fn server_now_us(&self) -> i64 {
        let (t, at) = self.last_stamp.expect("a server frame arrived");
        t + at.elapsed().as_micros() as i64
    }

    pub async fn recv_until(&mut self, want: impl Fn(&ServerMessage) -> bool) -> ServerEvent {
        let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
        loop {
            let frame = tokio::time::timeout_at(deadline, self.frames.recv())
                .await
                .expect("the expected frame within 10 s")
                .expect("the socket open");
            if let Message::Text(text) = frame {
                let event = noir_protocol::decode_server(text.as_str()).unwrap();
                self.last_stamp = Some((event.t_server_us, Instant::now()));
                if want(&event.msg) {
                    return event;
                }
            }
        }
    }

    /// A clock exchange, to learn the server clock.
    pub async fn ping(&mut self, seq: u32) -> i64 {
        self.send(ClientMessage::ClockPing {
            seq,
            t_client_tx_us: 0,
        })
        .await;
        self.recv_until(|m| matches!(m, ServerMessage::ClockPong { seq: s, .. } if *s == seq))
            .await
            .t_server_us
    }
}

/// The frames a page presents for a flicker from `onset_us` to `end_us` at 60 Hz, with every
/// target's intensity as the page computes it.
pub fn flicker_frames(
    targets: &[FlickerTarget],
    mode: FlickerMode,
    onset_us: i64,
    end_us: i64,
) -> Vec<FrameRecord> {
    let period_s = 1.0 / 60.0;
    (0u64..)
        .map(|k| (k, k as f64 * period_s))
        .take_while(|(_, t_s)| onset_us + ((t_s * 1e6).round() as i64) < end_us)
        .map(|(k, t_s)| FrameRecord {
            index: 500 + k,
            t_present_server_us: onset_us + (t_s * 1e6).round() as i64,
            n_missed_before: u32::from(k == 7),
            intensities: targets
                .iter()
                .map(|t| modulation::intensity(mode, t.freq_hz, t.phase_rad, t_s, period_s) as f32)
                .collect(),
        })
        .collect()
}

/// Play the participant page through a flicker of `duration_s` at 60 Hz: answer the refresh
/// measurement, report the screen shown, send its frames in real time in 250 ms batches.
/// Returns the flicker screen's seq and the frames sent.
pub async fn play_flicker(page: &mut Ws, duration_s: f64) -> (u32, Vec<FrameRecord>) {
    let ev = page
        .recv_until(|m| matches!(m, ServerMessage::MeasureRefresh { .. }))
        .await;
    let ServerMessage::MeasureRefresh { seq, .. } = ev.msg else {
        unreachable!()
    };
    page.send(ClientMessage::RefreshMeasured {
        seq: Some(seq),
        report: RefreshReport {
            refresh_hz: 60.0,
            period_us: 16_666.7,
            n_intervals: 59,
            n_dropped: 0,
            jitter_us: 50.0,
        },
    })
    .await;
    let ev = page
        .recv_until(|m| {
            matches!(
                m,
                ServerMessage::ShowScreen {
                    screen: Screen::Flicker { .. },
                    ..
                }
            )
        })
        .await;
    let ServerMessage::ShowScreen {
        seq,
        screen: Screen::Flicker { mode, targets, .. },
        at_server_us: Some(onset_us),
    } = ev.msg
    else {
        panic!("a timed flicker screen, got {ev:?}");
    };
    page.send(ClientMessage::ScreenShown {
        seq,
        frame_index: 500,
        t_shown_server_us: onset_us,
    })
    .await;
    let end_us = onset_us + (duration_s * 1e6) as i64;
    let frames = flicker_frames(&targets, mode, onset_us, end_us);
    let mut sent = 0;
    while sent < frames.len() {
        tokio::time::sleep(Duration::from_millis(250)).await;
        let now_us = page.server_now_us();
        let due = frames[sent..]
            .iter()
            .take_while(|f| f.t_present_server_us <= now_us)
            .count();
        if due > 0 {
            page.send(ClientMessage::FrameLog {
                screen_seq: seq,
                frames: frames[sent..sent + due].to_vec(),
            })
            .await;
            sent += due;
        }
    }
    (seq, frames)
}

/// `KEY=` from `build/lsl.env` (written by scripts/setup), if it names an existing file.
pub fn lsl_env(key: &str) -> Option<PathBuf> {
    let text = std::fs::read_to_string(repo().join("build/lsl.env")).ok()?;
    text.lines()
        .find_map(|l| l.strip_prefix(key)?.strip_prefix('='))
        .map(|p| PathBuf::from(p.trim()))
        .filter(|p| p.is_file())
}

/// A python that imports `module`: build/lsl-venv, then build/venv; otherwise why not.
pub fn python_with(module: &str) -> Result<PathBuf, String> {
    let mut why = Vec::new();
    for venv in ["lsl-venv", "venv"] {
        let python = repo().join("build").join(venv).join("bin/python");
        if !python.exists() {
            why.push(format!("{} not found", python.display()));
            continue;
        }
        let ok = Command::new(&python)
            .args(["-c", &format!("import {module}")])
            .output()
            .is_ok_and(|o| o.status.success());
        if ok {
            return Ok(python);
        }
        why.push(format!("{} has no {module}", python.display()));
    }
    Err(format!("{} (run scripts/setup)", why.join("; ")))
}

/// A python child, killed when dropped, read line by line.
pub struct Py {
    child: Child,
    stdout: BufReader<ChildStdout>,
}

impl Py {
    pub fn spawn(python: &Path, script: &str, args: &[&str]) -> Self {
        let mut child = Command::new(python)
            .arg("-c")
            .arg(script)
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::null()) // liblsl logs its start-up to stderr
            .spawn()
            .unwrap();
        let stdout = BufReader::new(child.stdout.take().unwrap());
        Self { child, stdout }
    }

    /// The next line ("" at the end of its output).
    pub fn line(&mut self) -> String {
        let mut line = String::new();
        let _ = self.stdout.read_line(&mut line);
        line.trim().to_owned()
    }
}

impl Drop for Py {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Loads an XDF file with pyxdf and prints, per stream: name, type, labels, sample count,
/// timestamps, values (numbers as floats, NaN as null), clock offset count and footer presence.
/// `sync` passes pyxdf's defaults (clock synchronisation, dejitter) instead of raw values.
pub const PYXDF_SUMMARY: &str = r#"
import json, math, sys
import numpy as np
import pyxdf
sync = sys.argv[2] == "sync"
streams, header = pyxdf.load_xdf(sys.argv[1], synchronize_clocks=sync, dejitter_timestamps=sync)
out = []
for s in streams:
    info = s["info"]
    desc = info["desc"][0]
    chans = desc["channels"][0]["channel"] if isinstance(desc, dict) and "channels" in desc else []
    series = s["time_series"]
    if isinstance(series, list):
        values = [row[0] for row in series]
    else:
        values = [[None if math.isnan(v) else float(v) for v in row] for row in np.asarray(series, dtype=np.float64)]
    out.append({
        "name": info["name"][0],
        "type": info["type"][0],
        "nominal_srate": float(info["nominal_srate"][0]),
        "labels": [c["label"][0] for c in chans if "label" in c],
        "timestamps": [float(t) for t in s["time_stamps"]],
        "values": values,
        "n_clock_offsets": len(s["clock_times"]),
        "footer": "footer" in s,
    })
print(json.dumps(out))
"#;

pub fn pyxdf_summary(python: &Path, file: &Path, sync: bool) -> serde_json::Value {
    let out = Command::new(python)
        .args(["-c", PYXDF_SUMMARY])
        .arg(file)
        .arg(if sync { "sync" } else { "raw" })
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "pyxdf failed on {}: {}",
        file.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}
