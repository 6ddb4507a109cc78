//! NOIR end-to-end harness: the real server on a free port, real websocket clients, and Debian's
//! headless Chromium driven over WebDriver (chromedriver + fantoccini).
//!
//! Nothing here is mocked. When something the tests need is missing (the built frontend bundle,
//! Chromium), the harness fails with a message saying what to run; it never skips silently.

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use futures_util::{SinkExt, StreamExt};
use noir_protocol::{ClientEnvelope, ClientMessage, Role, ServerEvent, ServerMessage};
use noir_server::{Config, ServerHandle};
use tokio_tungstenite::tungstenite::Message;

/// The experimenter token every test server uses.
pub const TEST_TOKEN: &str = "e2e-token-0123456789abcdef";
/// The participant pairing code every test server uses (pages opened with
/// `handle().participant_url()` carry it in the URL, as `noir serve`'s printed URL does).
pub const TEST_PAIR_CODE: &str = "e2e-pair-0123";

/// The workspace root (this crate lives in `e2e/`).
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_owned)
        .unwrap_or_default()
}

/// The built frontend must exist for browser tests; say how to build it if not.
pub fn require_frontend_bundle() -> Result<()> {
    let js = workspace_root().join("static/pkg/noir_frontend.js");
    if !js.is_file() {
        bail!(
            "{} is missing: build the frontend with scripts/build-web (scripts/test does)",
            js.display()
        );
    }
    Ok(())
}

/// Show server logs in test output (captured by the test harness, printed on failure).
pub fn init_test_logging() {
    let _ = tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::new("info"))
        .with_test_writer()
        .try_init();
}

/// A NOIR server on a loopback port, serving the repository's `static/`.
#[derive(Debug)]
pub struct TestServer {
    handle: ServerHandle,
}

impl TestServer {
    /// On a free port.
    pub async fn start() -> Result<Self> {
        Self::start_on(0).await
    }

    /// On a given port (0 = free), e.g. to restart on the port pages are connected to.
    pub async fn start_on(port: u16) -> Result<Self> {
        Self::start_with(|config| config.server.port = port).await
    }

    /// On a free port, with the test settings and then `configure`'s changes.
    pub async fn start_with(configure: impl FnOnce(&mut Config)) -> Result<Self> {
        let mut config = Config::embedded()?;
        config.server.port = 0;
        config.server.static_dir = workspace_root().join("static");
        config.server.experimenter_token = TEST_TOKEN.into();
        config.server.participant_pairing_code = TEST_PAIR_CODE.into();
        // No session file per test server and no LSL outlet on the network; tests of those
        // turn them on in `configure`.
        config.recording.dir = PathBuf::new();
        config.lsl.marker_outlet = false;
        configure(&mut config);
        let handle = noir_server::start(&config).await?;
        Ok(Self { handle })
    }

    pub fn handle(&self) -> &ServerHandle {
        &self.handle
    }

    pub fn addr(&self) -> SocketAddr {
        self.handle.local_addr()
    }

    pub fn ws_url(&self) -> String {
        format!("ws://{}{}", self.addr(), noir_protocol::WS_PATH)
    }

    pub async fn shutdown(self) -> Result<()> {
        Ok(self.handle.shutdown().await?)
    }
}

/// The socket type of [`WsClient`].
type Socket =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// A raw protocol client over a real websocket, for bad-input and clock tests.
///
/// A background task reads the socket all the time, as a browser does: it answers the server's
/// pings (tungstenite replies on its next read) and queues frames until the test reads them, so
/// a test that is busy elsewhere for longer than the server's liveness timeout is not dropped.
#[derive(Debug)]
pub struct WsClient {
    sink: futures_util::stream::SplitSink<Socket, Message>,
    /// Every frame read, in order; closed when the socket ends.
    frames: tokio::sync::mpsc::UnboundedReceiver<Result<Message, String>>,
    reader: tokio::task::JoinHandle<()>,
}

impl Drop for WsClient {
    fn drop(&mut self) {
        // The reader holds the socket's read half: without it the connection closes.
        self.reader.abort();
    }
}

/// How long a test waits for one expected frame.
pub const FRAME_TIMEOUT: Duration = Duration::from_secs(5);

impl WsClient {
    pub async fn connect(url: &str) -> Result<Self> {
        let (socket, _) = tokio_tungstenite::connect_async(url)
            .await
            .context("websocket connect")?;
        let (sink, mut stream) = socket.split();
        // Unbounded: a test's client, read at the test's pace; a bound would stop the pongs.
        let (tx, frames) = tokio::sync::mpsc::unbounded_channel();
        let reader = tokio::spawn(async move {
            while let Some(frame) = stream.next().await {
                let end = frame.is_err();
                if tx.send(frame.map_err(|e| e.to_string())).is_err() || end {
                    return;
                }
            }
        });
        Ok(Self {
            sink,
            frames,
            reader,
        })
    }

    /// Connect and complete `hello`, returning the client and its welcome. A participant
    /// without a `token` says [`TEST_PAIR_CODE`], as a page opened with the participant URL
    /// does (tests of pairing send their own hello).
    pub async fn join(url: &str, role: Role, token: Option<&str>) -> Result<(Self, ServerEvent)> {
        let mut c = Self::connect(url).await?;
        let token = match (role, token) {
            (Role::Participant, None) => Some(TEST_PAIR_CODE),
            (_, token) => token,
        };
        c.send(ClientMessage::Hello {
            role,
            token: token.map(str::to_owned),
            client_name: format!("e2e {role:?}"),
        })
        .await?;
        let welcome = c
            .recv_until(|m| matches!(m, ServerMessage::Welcome { .. }))
            .await?;
        Ok((c, welcome))
    }

    pub async fn send(&mut self, msg: ClientMessage) -> Result<()> {
        self.send_text(serde_json::to_string(&ClientEnvelope::new(msg))?)
            .await
    }

    pub async fn send_text(&mut self, text: String) -> Result<()> {
        Ok(self.sink.send(Message::text(text)).await?)
    }

    pub async fn send_raw(&mut self, msg: Message) -> Result<()> {
        Ok(self.sink.send(msg).await?)
    }

    /// The next server frame, decoded. Errors on close, timeout or an undecodable frame.
    pub async fn recv(&mut self) -> Result<ServerEvent> {
        self.recv_within(FRAME_TIMEOUT).await
    }

    /// [`WsClient::recv`] with its own timeout (e.g. for a sequence step seconds away).
    pub async fn recv_within(&mut self, timeout: Duration) -> Result<ServerEvent> {
        self.next_within(timeout)
            .await?
            .with_context(|| format!("no frame within {timeout:?}"))
    }

    /// The next decoded frame, or `None` when none came within `timeout`.
    async fn next_within(&mut self, timeout: Duration) -> Result<Option<ServerEvent>> {
        let deadline = tokio::time::Instant::now() + timeout;
        loop {
            let Ok(frame) = tokio::time::timeout_at(deadline, self.frames.recv()).await else {
                return Ok(None);
            };
            match frame {
                Some(Ok(Message::Text(text))) => {
                    return noir_protocol::decode_server(text.as_str())
                        .map(Some)
                        .with_context(|| format!("server sent an undecodable frame: {text}"));
                }
                Some(Ok(Message::Close(frame))) => bail!("server closed the socket: {frame:?}"),
                Some(Ok(_)) => continue,
                Some(Err(e)) => bail!("websocket error: {e}"),
                None => bail!("websocket ended"),
            }
        }
    }

    /// Skip frames until one matches.
    /// Send an experimenter command.
    pub async fn control(&mut self, command: noir_protocol::ControlCommand) -> Result<()> {
        self.send(ClientMessage::Control { command }).await
    }

    /// The next dashboard log line of `level` containing `needle` (panics naming them when
    /// none comes in time: a test helper).
    pub async fn expect_log(&mut self, level: noir_protocol::LogLevel, needle: &str) -> String {
        let found = self
            .recv_until(|m| {
                matches!(m, ServerMessage::Log { level: l, text, .. } if *l == level && text.contains(needle))
            })
            .await;
        match found.map(|ev| ev.msg) {
            Ok(ServerMessage::Log { text, .. }) => text,
            other => panic!("no {level:?} log line with {needle:?}: {other:?}"),
        }
    }

    pub async fn recv_until(
        &mut self,
        want: impl Fn(&ServerMessage) -> bool,
    ) -> Result<ServerEvent> {
        let deadline = Instant::now() + FRAME_TIMEOUT;
        loop {
            if Instant::now() > deadline {
                bail!("no matching frame within {FRAME_TIMEOUT:?}");
            }
            let event = self.recv().await?;
            if want(&event.msg) {
                return Ok(event);
            }
        }
    }

    /// Skip frames until one matches, waiting at most `timeout` in all.
    pub async fn recv_until_within(
        &mut self,
        timeout: Duration,
        want: impl Fn(&ServerMessage) -> bool,
    ) -> Result<ServerEvent> {
        let deadline = tokio::time::Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(tokio::time::Instant::now());
            if left.is_zero() {
                bail!("no matching frame within {timeout:?}");
            }
            let event = self.recv_within(left).await?;
            if want(&event.msg) {
                return Ok(event);
            }
        }
    }

    /// Every frame that arrives during `duration` (none is fine); errors only if the socket ends.
    pub async fn recv_for(&mut self, duration: Duration) -> Result<Vec<ServerEvent>> {
        let deadline = tokio::time::Instant::now() + duration;
        let mut events = Vec::new();
        loop {
            let left = deadline.saturating_duration_since(tokio::time::Instant::now());
            match self.next_within(left).await? {
                Some(event) => events.push(event),
                None => return Ok(events),
            }
        }
    }

    /// The close frame the server ends with (skipping text frames before it).
    pub async fn recv_close(&mut self) -> Result<Option<u16>> {
        loop {
            let frame = tokio::time::timeout(FRAME_TIMEOUT, self.frames.recv())
                .await
                .context("no close within the timeout")?;
            match frame {
                Some(Ok(Message::Close(frame))) => {
                    // The reader reading on sends our close reply, completing the handshake.
                    while let Ok(Some(Ok(_))) =
                        tokio::time::timeout(FRAME_TIMEOUT, self.frames.recv()).await
                    {
                    }
                    return Ok(frame.map(|f| u16::from(f.code)));
                }
                Some(Ok(_)) => continue,
                Some(Err(_)) | None => return Ok(None),
            }
        }
    }

    /// One clock exchange: proves the connection is alive and returns the pong.
    pub async fn ping(&mut self, seq: u32) -> Result<ServerEvent> {
        self.send(ClientMessage::ClockPing {
            seq,
            t_client_tx_us: 0,
        })
        .await?;
        self.recv_until(|m| matches!(m, ServerMessage::ClockPong { seq: s, .. } if *s == seq))
            .await
    }
}

/// One HTTP response, as [`http_get`] read it.
#[derive(Debug, Clone)]
pub struct HttpResponse {
    pub status: u16,
    /// Header names in lower case, in the order sent.
    pub headers: Vec<(String, String)>,
    pub body: Vec<u8>,
}

impl HttpResponse {
    /// The first header of this (lower-case) name.
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| v.as_str())
    }
}

/// `GET path` over a plain HTTP/1.1 connection (`Connection: close`), body read to the end.
pub async fn http_get(addr: SocketAddr, path: &str) -> Result<HttpResponse> {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut tcp = tokio::net::TcpStream::connect(addr).await?;
    let req = format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n");
    tcp.write_all(req.as_bytes()).await?;
    let mut raw = Vec::new();
    tokio::time::timeout(FRAME_TIMEOUT, tcp.read_to_end(&mut raw))
        .await
        .context("no full HTTP response within the timeout")??;
    let split = raw
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .context("HTTP response without a header end")?;
    let head = String::from_utf8_lossy(&raw[..split]).into_owned();
    let mut lines = head.split("\r\n");
    let status_line = lines.next().unwrap_or_default();
    let status = status_line
        .split(' ')
        .nth(1)
        .and_then(|s| s.parse().ok())
        .with_context(|| format!("bad status line {status_line:?}"))?;
    let headers: Vec<(String, String)> = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(n, v)| (n.trim().to_ascii_lowercase(), v.trim().to_owned()))
        .collect();
    if headers
        .iter()
        .any(|(n, v)| n == "transfer-encoding" && v.contains("chunked"))
    {
        bail!("chunked responses are not supported by this helper");
    }
    Ok(HttpResponse {
        status,
        headers,
        body: raw[split + 4..].to_vec(),
    })
}

static PROFILE_COUNTER: AtomicU32 = AtomicU32::new(0);

fn find_program(candidates: &[&str]) -> Option<PathBuf> {
    candidates
        .iter()
        .map(PathBuf::from)
        .find(|p| p.is_file())
        .or_else(|| {
            let path = std::env::var_os("PATH")?;
            std::env::split_paths(&path)
                .flat_map(|dir| candidates.iter().map(move |c| dir.join(c)))
                .find(|p| p.is_file())
        })
}

#[allow(clippy::print_stderr)] // the test harness captures stderr per test
fn forward_browser_line(line: &str) {
    eprintln!("[browser] {line}");
}

fn free_port() -> Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

/// Headless Chromium under chromedriver, with its console forwarded to the test log.
#[derive(Debug)]
pub struct Browser {
    pub client: fantoccini::Client,
    driver: Child,
    profile_dir: PathBuf,
}

impl Browser {
    /// Chromium as TOOLCHAIN.md says works here: no WebGPU adapter, so pages use WebGL2.
    pub async fn launch() -> Result<Self> {
        Self::launch_with(&[]).await
    }

    /// With a software WebGPU adapter (SwiftShader over Vulkan), so pages take the WebGPU path.
    pub async fn launch_with_webgpu() -> Result<Self> {
        Self::launch_with(&[
            "--enable-unsafe-webgpu",
            "--use-angle=swiftshader",
            "--enable-features=Vulkan",
        ])
        .await
    }

    /// With extra Chromium arguments.
    pub async fn launch_with(extra_args: &[&str]) -> Result<Self> {
        let chromium = find_program(&["/usr/bin/chromium", "chromium", "chromium-browser"])
            .context("Chromium not found: run scripts/setup (installs Debian's chromium)")?;
        let chromedriver = find_program(&["/usr/bin/chromedriver", "chromedriver"])
            .context("chromedriver not found: run scripts/setup (installs chromium-driver)")?;
        let port = free_port()?;
        let n = PROFILE_COUNTER.fetch_add(1, Ordering::Relaxed);
        let profile_dir =
            std::env::temp_dir().join(format!("noir-e2e-chromium-{}-{n}", std::process::id()));
        std::fs::create_dir_all(&profile_dir)?;
        let mut driver = {
            use std::os::unix::process::CommandExt as _;
            Command::new(&chromedriver)
                .arg(format!("--port={port}"))
                // Chromium's own stderr (console lines included) through chromedriver's.
                .arg("--enable-chrome-logs")
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                // Its own process group, so Drop can end Chromium's processes with it.
                .process_group(0)
                .spawn()
                .with_context(|| format!("starting {}", chromedriver.display()))?
        };
        if let Some(stderr) = driver.stderr.take() {
            std::thread::Builder::new()
                .name("chromium-console".into())
                .spawn(move || {
                    for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                        // Chromium's --enable-logging=stderr prints page console lines as CONSOLE(...).
                        // Page console lines, and Chromium's own errors except its D-Bus noise
                        // (these machines run no system bus).
                        if line.contains(":CONSOLE")
                            || (line.contains(":ERROR:") && !line.contains("dbus"))
                        {
                            forward_browser_line(&line);
                        }
                    }
                })?;
        }
        // What works as root on these machines (../shared/TOOLCHAIN.md), as `noir demo` runs
        // it: two pages side by side, neither throttled as a background one.
        let mut args: Vec<String> = noir_server::session::demo::CHROMIUM_ARGS
            .iter()
            .chain(&[
                "--enable-logging=stderr",
                "--v=0",
                // WebGL2 on SwiftShader (no GPU here) without the deprecation fallback.
                "--enable-unsafe-swiftshader",
            ])
            .chain(extra_args)
            .map(|a| (*a).to_owned())
            .collect();
        args.push(format!("--user-data-dir={}", profile_dir.display()));
        let mut caps = serde_json::Map::new();
        caps.insert(
            "goog:chromeOptions".into(),
            serde_json::json!({ "binary": chromium, "args": args }),
        );
        let connector = hyper_util::client::legacy::connect::HttpConnector::new();
        let url = format!("http://127.0.0.1:{port}");
        let deadline = Instant::now() + Duration::from_secs(20);
        let client = loop {
            match fantoccini::ClientBuilder::new(connector.clone())
                .capabilities(caps.clone())
                .connect(&url)
                .await
            {
                Ok(client) => break client,
                Err(e) if Instant::now() < deadline => {
                    tracing::debug!("chromedriver not ready yet: {e}");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
                Err(e) => bail!("cannot start a Chromium session through chromedriver: {e}"),
            }
        };
        Ok(Self {
            client,
            driver,
            profile_dir,
        })
    }

    /// Run a script in the current window and return its value.
    pub async fn eval(&self, script: &str) -> Result<serde_json::Value> {
        Ok(self.client.execute(script, vec![]).await?)
    }

    /// Poll a script until it returns a truthy value; returns that value.
    pub async fn wait_for(
        &self,
        what: &str,
        script: &str,
        timeout: Duration,
    ) -> Result<serde_json::Value> {
        let deadline = Instant::now() + timeout;
        loop {
            let v = self.eval(script).await?;
            let truthy = !matches!(&v, serde_json::Value::Null | serde_json::Value::Bool(false))
                && v != serde_json::json!("")
                && v != serde_json::json!(0);
            if truthy {
                return Ok(v);
            }
            if Instant::now() > deadline {
                bail!("timed out after {timeout:?} waiting for {what} (last value {v})");
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    /// End the session and Chromium.
    pub async fn quit(self) -> Result<()> {
        let client = self.client.clone();
        client
            .close()
            .await
            .context("closing the WebDriver session")?;
        Ok(())
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        // Chromium runs in chromedriver's process group; end them all.
        let _ = Command::new("kill")
            .args(["-KILL", "--", &format!("-{}", self.driver.id())])
            .stderr(Stdio::null())
            .status();
        let _ = self.driver.kill();
        let _ = self.driver.wait();
        let _ = std::fs::remove_dir_all(&self.profile_dir);
    }
}

/// Count pixels of a PNG screenshot that are bright (the fixation cross) and report the colour
/// at a corner (the background).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScreenshotStats {
    pub width: u32,
    pub height: u32,
    pub n_bright: usize,
    pub n_distinct_colours: usize,
    pub centre_rgb: [u8; 3],
    pub corner_rgb: [u8; 3],
}

pub fn screenshot_stats(png_bytes: &[u8]) -> Result<ScreenshotStats> {
    let mut decoder = png::Decoder::new(std::io::Cursor::new(png_bytes));
    decoder.set_transformations(png::Transformations::normalize_to_color8());
    let mut reader = decoder.read_info()?;
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf)?;
    let channels = info.color_type.samples();
    if channels < 3 {
        bail!("screenshot is not RGB ({:?})", info.color_type);
    }
    let (w, h) = (info.width as usize, info.height as usize);
    let px = |x: usize, y: usize| {
        let i = (y * w + x) * channels;
        [buf[i], buf[i + 1], buf[i + 2]]
    };
    let mut colours = std::collections::HashSet::new();
    let mut n_bright = 0;
    for y in 0..h {
        for x in 0..w {
            let p = px(x, y);
            if colours.len() < 1024 {
                colours.insert(p);
            }
            if p.iter().all(|&c| c > 200) {
                n_bright += 1;
            }
        }
    }
    Ok(ScreenshotStats {
        width: info.width,
        height: info.height,
        n_bright,
        n_distinct_colours: colours.len(),
        centre_rgb: px(w / 2, h / 2),
        corner_rgb: px(2, h - 3),
    })
}

/// A participant page's frames for a flicker: presented every `1 / refresh_hz` from `onset_us`
/// (server clock) until `end_us`, each with every target's intensity as the page computes it
/// (`noir_stimulus::modulation`), indices from `first_index`.
pub fn flicker_frames(
    targets: &[noir_protocol::stimulus::FlickerTarget],
    mode: noir_protocol::stimulus::FlickerMode,
    onset_us: i64,
    end_us: i64,
    refresh_hz: f64,
    first_index: u64,
) -> Vec<noir_protocol::stimulus::FrameRecord> {
    let period_s = 1.0 / refresh_hz;
    let mut frames = Vec::new();
    for k in 0u64.. {
        let t_s = k as f64 * period_s;
        let t_us = onset_us + (t_s * 1e6).round() as i64;
        if t_us >= end_us {
            break;
        }
        let intensities = targets
            .iter()
            .map(|t| {
                noir_stimulus::modulation::intensity(mode, t.freq_hz, t.phase_rad, t_s, period_s)
                    as f32
            })
            .collect();
        frames.push(noir_protocol::stimulus::FrameRecord {
            index: first_index + k,
            t_present_server_us: t_us,
            n_missed_before: 0,
            intensities,
        });
    }
    frames
}

/// A flicker a [`play_flicker`] page showed, and every frame it reported.
#[derive(Debug, Clone)]
pub struct PlayedFlicker {
    pub seq: u32,
    pub mode: noir_protocol::stimulus::FlickerMode,
    pub targets: Vec<noir_protocol::stimulus::FlickerTarget>,
    pub onset_us: i64,
    pub end_us: i64,
    pub frames: Vec<noir_protocol::stimulus::FrameRecord>,
}

/// Play a participant page through one flicker of `duration_s`, as the real page does: answer
/// `measure_refresh` with `refresh_hz`, take the flicker screen, report it shown at its onset,
/// and send its frames in real time, batched every 250 ms (the page's `FRAME_LOG_PERIOD`), a
/// frame only once its presentation time has passed on the server clock (estimated from the
/// screen's own stamp), until the flicker's end.
pub async fn play_flicker(
    page: &mut WsClient,
    refresh_hz: f64,
    duration_s: f64,
) -> Result<PlayedFlicker> {
    use noir_protocol::stimulus::{RefreshReport, Screen};
    let ev = page
        .recv_until(|m| matches!(m, ServerMessage::MeasureRefresh { .. }))
        .await?;
    let ServerMessage::MeasureRefresh { seq, .. } = ev.msg else {
        bail!("expected measure_refresh, got {ev:?}");
    };
    page.send(ClientMessage::RefreshMeasured {
        seq: Some(seq),
        report: RefreshReport {
            refresh_hz,
            period_us: 1e6 / refresh_hz,
            n_intervals: refresh_hz as u32 - 1,
            n_dropped: 0,
            jitter_us: 50.0,
        },
    })
    .await?;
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
        .await?;
    // The server clock here: the screen's stamp plus the time since it arrived.
    let (stamp_us, arrived) = (ev.t_server_us, Instant::now());
    let server_now_us = move || stamp_us + arrived.elapsed().as_micros() as i64;
    let ServerMessage::ShowScreen {
        seq,
        screen: Screen::Flicker { mode, targets, .. },
        at_server_us,
    } = ev.msg
    else {
        unreachable!("matched above");
    };
    let onset_us = at_server_us.context("a flicker screen is timed")?;
    let end_us = onset_us + (duration_s * 1e6).round() as i64;
    page.send(ClientMessage::ScreenShown {
        seq,
        frame_index: 1_000,
        t_shown_server_us: onset_us,
    })
    .await?;
    let frames = flicker_frames(&targets, mode, onset_us, end_us, refresh_hz, 1_000);
    let mut sent = 0;
    while sent < frames.len() {
        tokio::time::sleep(Duration::from_millis(250)).await;
        let now_us = server_now_us();
        let due = frames[sent..]
            .iter()
            .take_while(|f| f.t_present_server_us <= now_us)
            .count();
        if due > 0 {
            page.send(ClientMessage::FrameLog {
                screen_seq: seq,
                frames: frames[sent..sent + due].to_vec(),
            })
            .await?;
            sent += due;
        }
    }
    Ok(PlayedFlicker {
        seq,
        mode,
        targets,
        onset_us,
        end_us,
        frames,
    })
}
