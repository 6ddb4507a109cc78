//! One websocket connection: a reader that decodes frames at the edge and a writer that stamps
//! and sends. Generic over `Sink`/`Stream` of axum messages, so it runs on any transport.
//!
//! Bad input never ends a connection: a malformed, oversized, unknown or forbidden frame gets an
//! `error` reply and a dashboard log line, and the next frame is read as usual. The only closes
//! the server starts are a wrong experimenter token or pairing code, no `hello` in time, a peer
//! silent for [`LIVENESS_TIMEOUT`], and shutdown.
//!
//! Liveness is measured, not assumed: the writer sends a websocket ping every [`PING_INTERVAL`]
//! (browsers answer on their own), and a connection from which nothing (a pong or any frame)
//! arrived for [`LIVENESS_TIMEOUT`] is half-open (a cable pulled, a laptop asleep, a proxy that
//! stopped forwarding): it is ended at once and leaves the hub exactly as a closed one does.
//! So is one that takes nothing we send for as long (its outbox stays full): the reader never
//! waits on a dead peer forever.

use std::fmt::Display;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use axum::extract::ws::{CloseFrame, Message};
use futures_util::{Sink, SinkExt, Stream, StreamExt};
use noir_protocol::{
    ClientId, ClientMessage, ErrorCode, LogLevel, Role, ServerEvent, ServerMessage, decode_client,
};
use tokio::sync::{broadcast, mpsc, watch};
use tokio::time::{Instant, MissedTickBehavior};

use crate::PARTICIPANT_PATH;
use crate::hub::{Hub, OUTBOX_DEPTH, Outgoing};
use crate::stimulus::Stimulus;

/// How long a new connection may take to say `hello`.
pub const HELLO_TIMEOUT: Duration = Duration::from_secs(10);
/// Dashboards get at most this many pushes per second; changes in between are coalesced.
const DASHBOARD_MIN_INTERVAL: Duration = Duration::from_millis(100);
/// And at least one a second, so `last_seen` stays fresh.
const DASHBOARD_MAX_INTERVAL: Duration = Duration::from_secs(1);
/// How often the server pings every connection.
pub const PING_INTERVAL: Duration = Duration::from_secs(1);
/// A connection from which nothing arrived for this long is taken as gone: three pings
/// unanswered. Short enough that a lost participant page halts the robot within seconds.
pub const LIVENESS_TIMEOUT: Duration = Duration::from_secs(3);
/// How long to wait for the peer's close reply after sending ours.
const CLOSE_DRAIN: Duration = Duration::from_secs(2);
/// Longest text a client may put in a name, a renderer string, a key, a reason or an error,
/// bytes: longer text is cut before anything logs, shows or records it.
pub const MAX_CLIENT_TEXT_BYTES: usize = 256;
/// Most websockets the server holds at once; more are refused before the upgrade (HTTP 503).
pub const MAX_CONNECTIONS: usize = 64;
/// Frames a connection may send per second, sustained; a page sends tens (clock pings, frame
/// logs, screen acknowledgements). Frames beyond are dropped with a `rate_limited` error.
pub const MAX_FRAMES_PER_S: f64 = 200.0;
/// Frames a connection may send in a burst above the sustained rate.
const FRAME_BURST: f64 = 400.0;
/// Refusals one connection may log per [`REFUSAL_LOG_WINDOW`]; the rest are counted and said
/// in one line, so no client can push the experimenter's log backlog out.
const REFUSALS_LOGGED: u32 = 10;
const REFUSAL_LOG_WINDOW: Duration = Duration::from_secs(10);
/// Close codes (RFC 6455 7.4).
const CLOSE_GOING_AWAY: u16 = 1001;
const CLOSE_POLICY: u16 = 1008;

/// Serve one connection until either side ends it.
pub async fn run_connection<S, R, E>(stimulus: Arc<Stimulus>, sink: S, mut stream: R, peer: String)
where
    S: Sink<Message> + Unpin + Send + 'static,
    S::Error: Display,
    R: Stream<Item = Result<Message, E>> + Unpin,
    E: Display,
{
    let hub = Arc::clone(stimulus.hub());
    let _guard = hub.connection_guard();
    let (tx, rx) = mpsc::channel(OUTBOX_DEPTH);
    let mut writer = tokio::spawn(write_loop(
        Arc::clone(&hub),
        Arc::clone(&stimulus),
        sink,
        rx,
    ));
    let mut conn = Conn {
        hub: Arc::clone(&hub),
        stimulus,
        tx,
        joined: None,
        peer,
        bucket: FrameBucket::new(Instant::now()),
        refusals: RefusalLog::new(Instant::now()),
        stalled: AtomicBool::new(false),
    };
    let mut shutdown = hub.subscribe_shutdown();
    let hello_deadline = Instant::now() + HELLO_TIMEOUT;
    // Once we have asked to close, keep reading (and ignoring) until the peer's close reply: a
    // socket dropped with unread data is reset, and the peer would lose our goodbye and close.
    let mut closing: Option<Instant> = None;
    // When anything last arrived from the peer (a pong counts).
    let mut last_rx = Instant::now();
    let mut half_open: Option<HalfOpen> = None;
    loop {
        if conn.stalled.load(Ordering::Relaxed) {
            half_open = Some(HalfOpen::NotReading);
            break;
        }
        let next = tokio::select! {
            biased;
            () = stopping(&mut shutdown), if closing.is_none() => {
                // The writer sends the goodbye and the close frame.
                closing = Some(Instant::now() + CLOSE_DRAIN);
                continue;
            }
            () = sleep_until_opt(closing) => break,
            () = tokio::time::sleep_until(last_rx + LIVENESS_TIMEOUT), if closing.is_none() => {
                // No drain: a peer that answers nothing will not answer our close either.
                half_open = Some(HalfOpen::Silent);
                break;
            }
            () = tokio::time::sleep_until(hello_deadline), if conn.joined.is_none() && closing.is_none() => {
                conn.refuse(ErrorCode::NotJoined, "no hello within 10 s".into()).await;
                conn.close(CLOSE_POLICY, "no hello").await;
                closing = Some(Instant::now() + CLOSE_DRAIN);
                continue;
            }
            next = stream.next() => next,
        };
        // t1 of the clock exchange: as soon as the frame is read, before any decoding.
        let t_rx_us = hub.now_us();
        let frame = match next {
            None => break,
            Some(Err(e)) => {
                tracing::debug!(peer = %conn.peer, "websocket read ended: {e}");
                break;
            }
            Some(Ok(Message::Close(_))) => break,
            Some(Ok(frame)) => {
                last_rx = Instant::now();
                if let Some((client_id, _)) = conn.joined {
                    hub.seen(client_id);
                }
                if closing.is_some() {
                    continue;
                }
                frame
            }
        };
        if !conn.bucket.take(Instant::now()) {
            let message = format!(
                "more than {MAX_FRAMES_PER_S} frames a second (burst {FRAME_BURST}): frame dropped"
            );
            conn.refuse(ErrorCode::RateLimited, message).await;
            continue;
        }
        let flow = match frame {
            Message::Text(text) => conn.on_text(text.as_str(), t_rx_us).await,
            Message::Binary(bytes) => {
                let message = format!(
                    "binary frames ({} bytes) are not part of the protocol; send JSON text",
                    bytes.len()
                );
                conn.refuse(ErrorCode::BinaryUnsupported, message).await;
                Flow::Continue
            }
            // tungstenite answers pings itself; a pong only proves liveness (above); Close was
            // handled above.
            Message::Ping(_) | Message::Pong(_) | Message::Close(_) => Flow::Continue,
        };
        if matches!(flow, Flow::Stop) {
            closing = Some(Instant::now() + CLOSE_DRAIN);
        }
    }
    if half_open.is_some() {
        // Best effort and never waiting: the writer may be stuck on the dead socket.
        let _ = conn.tx.try_send(Outgoing::Close {
            code: CLOSE_POLICY,
            reason: "no answer to pings".into(),
        });
    }
    if let Some((client_id, role)) = conn.joined {
        if let Some(next) = hub.leave(client_id) {
            hub.log(
                LogLevel::Warn,
                format!(
                    "client {next} (participant) now presents the stimuli in place of client \
                     {client_id}"
                ),
            );
        }
        if let Some(why) = half_open {
            let why = match why {
                HalfOpen::Silent => "nothing received for {} s (no answer to pings)",
                HalfOpen::NotReading => "it took nothing sent to it for {} s",
            };
            hub.log(
                LogLevel::Warn,
                format!(
                    "client {client_id} ({}) lost: {}; closed as half-open",
                    role_name(role),
                    why.replace("{}", &LIVENESS_TIMEOUT.as_secs().to_string())
                ),
            );
        } else {
            hub.log(
                LogLevel::Info,
                format!("client {client_id} ({}) disconnected", role_name(role)),
            );
        }
    } else if half_open.is_some() {
        tracing::debug!(peer = %conn.peer, "unjoined connection silent; closed as half-open");
    }
    drop(conn);
    // The writer ends when every outbox sender is gone (ours just now, the hub's in `leave`),
    // unless a send is stuck on a socket the peer no longer reads: then it is cut off.
    if tokio::time::timeout(CLOSE_DRAIN, &mut writer)
        .await
        .is_err()
    {
        writer.abort();
        let _ = writer.await;
    }
}

enum Flow {
    Continue,
    Stop,
}

/// Why a connection was taken for half-open.
#[derive(Debug, Clone, Copy)]
enum HalfOpen {
    /// Nothing arrived from the peer for [`LIVENESS_TIMEOUT`].
    Silent,
    /// The peer took nothing we sent for [`LIVENESS_TIMEOUT`] (the outbox stayed full).
    NotReading,
}

/// `text` as the server keeps a client's text: at most [`MAX_CLIENT_TEXT_BYTES`], cut at a
/// character boundary (marked `…`), control characters (newlines among them) escaped, so a
/// client's text can neither flood the log, the dashboard or the recording nor forge a line.
pub fn clip_client_text(text: &str) -> String {
    const CUT: &str = "…";
    let mut out = String::with_capacity(text.len().min(MAX_CLIENT_TEXT_BYTES));
    for c in text.chars() {
        let escaped: String = if c.is_control() {
            c.escape_default().collect()
        } else {
            c.to_string()
        };
        if out.len() + escaped.len() > MAX_CLIENT_TEXT_BYTES - CUT.len() {
            out.push_str(CUT);
            break;
        }
        out.push_str(&escaped);
    }
    out
}

/// `msg` with every free text a client chose clipped ([`clip_client_text`]); the token is
/// only compared, never shown, and stays as sent.
fn bounded(msg: ClientMessage) -> ClientMessage {
    match msg {
        ClientMessage::Hello {
            role,
            token,
            client_name,
        } => ClientMessage::Hello {
            role,
            token,
            client_name: clip_client_text(&client_name),
        },
        ClientMessage::RendererInfo { mut info } => {
            info.backend = clip_client_text(&info.backend);
            info.adapter = clip_client_text(&info.adapter);
            ClientMessage::RendererInfo { info }
        }
        ClientMessage::KeyPressed { key, t_server_us } => ClientMessage::KeyPressed {
            key: clip_client_text(&key),
            t_server_us,
        },
        ClientMessage::SceneLoaded { scene_id, error } => ClientMessage::SceneLoaded {
            scene_id,
            error: error.as_deref().map(clip_client_text),
        },
        ClientMessage::TrialInvalidated {
            screen_seq,
            reason,
            t_server_us,
        } => ClientMessage::TrialInvalidated {
            screen_seq,
            reason: clip_client_text(&reason),
            t_server_us,
        },
        other => other,
    }
}

struct Conn {
    hub: Arc<Hub>,
    stimulus: Arc<Stimulus>,
    tx: mpsc::Sender<Outgoing>,
    joined: Option<(ClientId, Role)>,
    peer: String,
    bucket: FrameBucket,
    refusals: RefusalLog,
    /// Set when the outbox stayed full for [`LIVENESS_TIMEOUT`]: the peer takes nothing we
    /// send (the writer is stuck on its socket), so the reader must not wait on it forever.
    stalled: AtomicBool,
}

/// A token bucket over a connection's frames.
#[derive(Debug)]
struct FrameBucket {
    tokens: f64,
    at: Instant,
}

impl FrameBucket {
    fn new(now: Instant) -> Self {
        Self {
            tokens: FRAME_BURST,
            at: now,
        }
    }

    /// Whether a frame arriving `now` may be read.
    fn take(&mut self, now: Instant) -> bool {
        let dt_s = now.saturating_duration_since(self.at).as_secs_f64();
        self.at = now;
        self.tokens = (self.tokens + dt_s * MAX_FRAMES_PER_S).min(FRAME_BURST);
        if self.tokens >= 1.0 {
            self.tokens -= 1.0;
            true
        } else {
            false
        }
    }
}

/// How many of a connection's refusals went into the log in the current window.
#[derive(Debug)]
struct RefusalLog {
    window_start: Instant,
    logged: u32,
    suppressed: u32,
}

impl RefusalLog {
    fn new(now: Instant) -> Self {
        Self {
            window_start: now,
            logged: 0,
            suppressed: 0,
        }
    }

    /// Whether a refusal at `now` is logged, and how many were not since the last one that
    /// was (said with it).
    fn admit(&mut self, now: Instant) -> Option<u32> {
        if now.saturating_duration_since(self.window_start) >= REFUSAL_LOG_WINDOW {
            self.window_start = now;
            self.logged = 0;
        }
        if self.logged < REFUSALS_LOGGED {
            self.logged += 1;
            Some(std::mem::take(&mut self.suppressed))
        } else {
            self.suppressed = self.suppressed.saturating_add(1);
            None
        }
    }
}

impl Conn {
    fn who(&self) -> String {
        match self.joined {
            Some((id, role)) => format!("client {id} ({})", role_name(role)),
            None => "an unjoined connection".to_owned(),
        }
    }

    async fn send(&self, msg: ServerMessage) {
        self.queue(Outgoing::Message(msg)).await;
    }

    async fn close(&self, code: u16, reason: &str) {
        self.queue(Outgoing::Close {
            code,
            reason: reason.into(),
        })
        .await;
    }

    /// Put `out` in the writer's outbox, waiting at most [`LIVENESS_TIMEOUT`] for room; a
    /// closed outbox (the writer stopped) drops it.
    async fn queue(&self, out: Outgoing) {
        if self.stalled.load(Ordering::Relaxed) {
            return;
        }
        if let Err(mpsc::error::SendTimeoutError::Timeout(_)) =
            self.tx.send_timeout(out, LIVENESS_TIMEOUT).await
        {
            self.stalled.store(true, Ordering::Relaxed);
        }
    }

    /// Answer a bad frame: an error on this socket and (a few per window) a warning on the
    /// dashboard.
    async fn refuse(&mut self, code: ErrorCode, message: String) {
        if let Some(suppressed) = self.refusals.admit(Instant::now()) {
            let also = if suppressed > 0 {
                format!(" ({suppressed} more refused since the last line, not logged)")
            } else {
                String::new()
            };
            self.hub.log(
                LogLevel::Warn,
                format!("{}: refused a frame: {message}{also}", self.who()),
            );
        }
        self.send(ServerMessage::Error { code, message }).await;
    }

    async fn on_text(&mut self, text: &str, t_rx_us: i64) -> Flow {
        let msg = match decode_client(text) {
            Ok(msg) => bounded(msg),
            Err(e) => {
                self.refuse(e.code(), e.to_string()).await;
                return Flow::Continue;
            }
        };
        if let Some(observer) = self.hub.observer() {
            observer.received(self.joined, t_rx_us, &msg);
        }
        match (self.joined, msg) {
            (
                None,
                ClientMessage::Hello {
                    role,
                    token,
                    client_name,
                },
            ) => self.on_hello(role, token, client_name).await,
            (None, other) => {
                let message = format!("send hello before {}", other.kind());
                self.refuse(ErrorCode::NotJoined, message).await;
                Flow::Continue
            }
            (Some(_), ClientMessage::Hello { .. }) => {
                self.refuse(
                    ErrorCode::AlreadyJoined,
                    "this connection already joined".into(),
                )
                .await;
                Flow::Continue
            }
            (Some((client_id, role)), msg) => {
                self.on_joined(client_id, role, msg, t_rx_us).await;
                Flow::Continue
            }
        }
    }

    async fn on_hello(&mut self, role: Role, token: Option<String>, client_name: String) -> Flow {
        if role == Role::Experimenter
            && !token.as_deref().is_some_and(|t| self.hub.token_matches(t))
        {
            self.refuse(
                ErrorCode::Unauthorized,
                "experimenter token missing or wrong".into(),
            )
            .await;
            self.close(CLOSE_POLICY, "unauthorized").await;
            return Flow::Stop;
        }
        // The participant role belongs to the page opened with the participant URL (its
        // pairing code), not to any socket that says hello.
        if role == Role::Participant && !self.hub.pairing_matches(token.as_deref()) {
            self.refuse(
                ErrorCode::Unauthorized,
                "participant pairing code missing or wrong: open the participant URL that \
                 `noir serve` printed (the dashboard shows it too)"
                    .into(),
            )
            .await;
            self.close(CLOSE_POLICY, "not paired").await;
            return Flow::Stop;
        }
        let (client_id, status) = self.hub.join(role, client_name.clone(), self.tx.clone());
        self.joined = Some((client_id, role));
        self.send(ServerMessage::Welcome {
            client_id,
            role,
            server_run_id: self.hub.run_id().to_owned(),
            clock_ping_interval_ms: self.hub.ping_interval_ms(),
        })
        .await;
        // After the welcome: an experimenter's writer then sends the log backlog and dashboards.
        self.queue(Outgoing::Joined(role)).await;
        if role == Role::Participant {
            if let Some((seq, text)) = status {
                self.send(ServerMessage::ShowStatus { seq, text }).await;
            }
            // The page's colours, the current scene, and the screen to show now.
            for msg in self.stimulus.on_participant_joined() {
                self.send(msg).await;
            }
        }
        // Privacy: the address stays out of the dashboard's log and the recording (labs follow
        // their IRB protocol); the server's own debug log has it.
        tracing::debug!(peer = %self.peer, client_id, "joined");
        let presents = match role {
            Role::Participant if self.presents(client_id) => ", presenting the stimuli",
            Role::Participant => {
                ", a second participant page: it is shown the stimuli but its reports do not \
                 count"
            }
            Role::Experimenter => "",
        };
        let level = if presents.starts_with(", a second") {
            LogLevel::Warn
        } else {
            LogLevel::Info
        };
        self.hub.log(
            level,
            format!("{} joined as {client_name:?}{presents}", self.who()),
        );
        if role == Role::Experimenter
            && let Some(code) = self.hub.pairing_code()
        {
            // To this dashboard only (not the shared log): where the participant page is.
            self.send(ServerMessage::Log {
                level: LogLevel::Info,
                text: format!(
                    "participant page: open {PARTICIPANT_PATH}#pair={code} on this server"
                ),
                t_logged_us: self.hub.now_us(),
            })
            .await;
        }
        Flow::Continue
    }

    /// Whether this client is the participant page presenting the stimuli now.
    fn presents(&self, client_id: ClientId) -> bool {
        self.hub.presenter() == Some(client_id)
    }

    /// Refuse a report a second participant page sent that only the presenting page may send
    /// (it would stop runs, void trials, answer refresh probes or move onsets); `true` when
    /// refused.
    async fn refuse_unless_presenting(&mut self, client_id: ClientId, kind: &str) -> bool {
        if self.presents(client_id) {
            return false;
        }
        let presenter = match self.hub.presenter() {
            Some(id) => format!("client {id}"),
            None => "none now".to_owned(),
        };
        let message = format!(
            "{kind} ignored: only the participant page presenting the stimuli ({presenter}) \
             may send it"
        );
        self.refuse(ErrorCode::NotPresenting, message).await;
        true
    }

    async fn on_joined(
        &mut self,
        client_id: ClientId,
        role: Role,
        msg: ClientMessage,
        t_rx_us: i64,
    ) {
        let hub = &self.hub;
        match msg {
            ClientMessage::ClockPing {
                seq,
                t_client_tx_us,
            } => {
                // t2 is stamped by the writer at the moment it sends.
                let pong = ServerMessage::ClockPong {
                    seq,
                    t_client_tx_us,
                    t_server_rx_us: t_rx_us,
                    t_server_tx_us: 0,
                };
                self.send(pong).await;
            }
            ClientMessage::ClockReport { estimate } => hub.set_clock(client_id, estimate),
            ClientMessage::RendererInfo { info } => {
                hub.log(
                    LogLevel::Info,
                    format!(
                        "{}: renders with {} on {:?}, {}x{} px",
                        self.who(),
                        info.backend,
                        info.adapter,
                        info.width_px,
                        info.height_px
                    ),
                );
                hub.set_renderer(client_id, info);
            }
            ClientMessage::FrameReport { stats } => hub.set_frames(client_id, stats),
            ClientMessage::Ack {
                seq,
                t_shown_server_us,
            } => hub.log(
                LogLevel::Info,
                format!(
                    "{}: status #{seq} shown at t={t_shown_server_us} µs",
                    self.who()
                ),
            ),
            ClientMessage::KeyPressed { key, t_server_us } => {
                hub.log(
                    LogLevel::Info,
                    format!("{}: key {key:?} at t={t_server_us} µs", self.who()),
                );
                // Escape on the participant page is the participant's own stop.
                if role == Role::Participant
                    && key == "Escape"
                    && !self.refuse_unless_presenting(client_id, "Escape").await
                {
                    self.stimulus
                        .stop(&format!("{} pressed Escape", self.who()));
                }
            }
            ClientMessage::VisibilityChanged {
                hidden,
                t_server_us,
            } => {
                let (level, what) = if hidden {
                    (LogLevel::Warn, "hidden")
                } else {
                    (LogLevel::Info, "visible")
                };
                hub.log(
                    level,
                    format!("{}: page {what} at t={t_server_us} µs", self.who()),
                );
                hub.set_hidden(client_id, hidden);
            }
            ClientMessage::Control { command } if role == Role::Experimenter => {
                let who = self.who();
                let sessions_only = self
                    .hub
                    .session_control()
                    .is_some_and(|s| s.control(&who, &command));
                if !sessions_only {
                    self.stimulus.control(&who, command);
                }
            }
            ClientMessage::Control { .. } => {
                self.refuse(
                    ErrorCode::PermissionDenied,
                    "a participant may not send control messages".into(),
                )
                .await;
            }
            ClientMessage::SceneLoaded { .. }
            | ClientMessage::ScreenShown { .. }
            | ClientMessage::RefreshMeasured { .. }
            | ClientMessage::FrameLog { .. }
            | ClientMessage::TrialInvalidated { .. }
                if role != Role::Participant =>
            {
                hub.log(
                    LogLevel::Warn,
                    format!(
                        "{}: {} is a participant page's report; ignored",
                        self.who(),
                        msg.kind()
                    ),
                );
            }
            ClientMessage::ScreenShown { .. }
            | ClientMessage::RefreshMeasured { .. }
            | ClientMessage::FrameLog { .. }
            | ClientMessage::TrialInvalidated { .. }
                if self.refuse_unless_presenting(client_id, msg.kind()).await => {}
            ClientMessage::SceneLoaded { scene_id, error } => {
                self.stimulus
                    .on_scene_loaded(&self.who(), client_id, scene_id, error);
            }
            ClientMessage::ScreenShown {
                seq,
                frame_index,
                t_shown_server_us,
            } => self.stimulus.on_screen_shown(
                &self.who(),
                client_id,
                seq,
                frame_index,
                t_shown_server_us,
            ),
            ClientMessage::RefreshMeasured { seq, report } => {
                self.stimulus
                    .on_refresh_measured(&self.who(), client_id, seq, report);
            }
            ClientMessage::FrameLog { screen_seq, frames } => {
                self.stimulus.on_frame_log(client_id, screen_seq, frames);
            }
            ClientMessage::TrialInvalidated {
                screen_seq,
                reason,
                t_server_us,
            } => self.stimulus.on_trial_invalidated(
                &self.who(),
                client_id,
                screen_seq,
                &reason,
                t_server_us,
            ),
            ClientMessage::Hello { .. } => {} // handled in on_text
        }
    }
}

fn role_name(role: Role) -> &'static str {
    match role {
        Role::Participant => "participant",
        Role::Experimenter => "experimenter",
    }
}

async fn sleep_until_opt(deadline: Option<Instant>) {
    match deadline {
        Some(deadline) => tokio::time::sleep_until(deadline).await,
        None => std::future::pending().await,
    }
}

/// Resolves once shutdown has begun (and never holds the watch guard across an await).
async fn stopping(shutdown: &mut watch::Receiver<bool>) {
    let _ = shutdown.wait_for(|stop| *stop).await;
}

/// Waits on a receiver that may not exist yet (before an experimenter joins).
async fn changed(rx: &mut Option<watch::Receiver<u64>>) -> bool {
    match rx {
        Some(rx) => rx.changed().await.is_ok(),
        None => std::future::pending().await,
    }
}

async fn next_log(
    rx: &mut Option<broadcast::Receiver<crate::hub::LogLine>>,
) -> Result<crate::hub::LogLine, broadcast::error::RecvError> {
    match rx {
        Some(rx) => rx.recv().await,
        None => std::future::pending().await,
    }
}

/// Owns the sink: sends outbox messages, and for experimenters the dashboard and log feed.
async fn write_loop<S>(
    hub: Arc<Hub>,
    stimulus: Arc<Stimulus>,
    mut sink: S,
    mut outbox: mpsc::Receiver<Outgoing>,
) where
    S: Sink<Message> + Unpin + Send + 'static,
    S::Error: Display,
{
    let mut shutdown = hub.subscribe_shutdown();
    let mut dashboard: Option<watch::Receiver<u64>> = None;
    let mut logs = None;
    let mut dashboard_due: Option<Instant> = None;
    let mut last_dashboard = Instant::now();
    let mut tick = tokio::time::interval(DASHBOARD_MAX_INTERVAL);
    tick.set_missed_tick_behavior(MissedTickBehavior::Delay);
    let mut ping = tokio::time::interval(PING_INTERVAL);
    ping.set_missed_tick_behavior(MissedTickBehavior::Delay);
    // Who this connection is, from the welcome it sends (for the observer).
    let mut who: Option<(ClientId, Role)> = None;
    loop {
        let msg = tokio::select! {
            biased;
            () = stopping(&mut shutdown) => {
                let bye = ServerMessage::Goodbye { reason: "server shutting down".into() };
                let _ = send(&hub, &mut sink, bye, who).await;
                let _ = close(&mut sink, CLOSE_GOING_AWAY, "server shutting down").await;
                return;
            }
            out = outbox.recv() => match out {
                Some(Outgoing::Message(msg)) => msg,
                Some(Outgoing::Close { code, reason }) => {
                    let _ = close(&mut sink, code, &reason).await;
                    return;
                }
                Some(Outgoing::Joined(Role::Experimenter)) => {
                    dashboard = Some(hub.subscribe_dashboard());
                    let (backlog, rx) = hub.subscribe_log();
                    logs = Some(rx);
                    dashboard_due = Some(Instant::now());
                    for line in backlog {
                        let msg = ServerMessage::Log { level: line.level, text: line.text, t_logged_us: line.t_logged_us };
                        if send(&hub, &mut sink, msg, who).await.is_err() {
                            return;
                        }
                    }
                    for mirror in stimulus.mirror_backlog() {
                        if send(&hub, &mut sink, mirror, who).await.is_err() {
                            return;
                        }
                    }
                    if let Some(status) = hub.session_status()
                        && send(&hub, &mut sink, ServerMessage::SessionStatus { status: Box::new(status) }, who).await.is_err() {
                            return;
                        }
                    continue;
                }
                Some(Outgoing::Joined(Role::Participant)) => continue,
                None => return,
            },
            () = async {
                match dashboard_due {
                    Some(due) => tokio::time::sleep_until(due).await,
                    None => std::future::pending().await,
                }
            } => {
                dashboard_due = None;
                last_dashboard = Instant::now();
                ServerMessage::Dashboard { clients: hub.snapshot() }
            }
            alive = changed(&mut dashboard) => {
                if alive && dashboard_due.is_none() {
                    dashboard_due = Some((last_dashboard + DASHBOARD_MIN_INTERVAL).max(Instant::now()));
                }
                continue;
            }
            line = next_log(&mut logs) => match line {
                Ok(line) => ServerMessage::Log { level: line.level, text: line.text, t_logged_us: line.t_logged_us },
                Err(broadcast::error::RecvError::Lagged(n)) => ServerMessage::Log {
                    t_logged_us: hub.now_us(),
                    level: LogLevel::Warn,
                    text: format!("dashboard fell behind: {n} log lines skipped"),
                },
                Err(broadcast::error::RecvError::Closed) => { logs = None; continue; }
            },
            _ = tick.tick(), if dashboard.is_some() => {
                dashboard_due.get_or_insert_with(Instant::now);
                continue;
            }
            _ = ping.tick() => {
                // The reader measures the answer (any frame counts); not shown to the observer.
                if let Err(e) = sink.send(Message::Ping(axum::body::Bytes::new())).await {
                    tracing::debug!("websocket write ended: {e}");
                    return;
                }
                continue;
            }
        };
        if let ServerMessage::Welcome {
            client_id, role, ..
        } = &msg
        {
            who = Some((*client_id, *role));
        }
        if let Err(e) = send(&hub, &mut sink, msg, who).await {
            tracing::debug!("websocket write ended: {e}");
            return;
        }
    }
}

/// Stamp with the server clock at the moment of sending, encode, send; then show the observer.
async fn send<S>(
    hub: &Hub,
    sink: &mut S,
    mut msg: ServerMessage,
    who: Option<(ClientId, Role)>,
) -> Result<(), String>
where
    S: Sink<Message> + Unpin,
    S::Error: Display,
{
    let t_server_us = hub.now_us();
    if let ServerMessage::ClockPong { t_server_tx_us, .. } = &mut msg {
        *t_server_tx_us = t_server_us;
    }
    let event = ServerEvent::new(t_server_us, msg);
    let text = serde_json::to_string(&event).map_err(|e| format!("encoding failed: {e}"))?;
    let observed = hub.observer().map(|o| (o, text.clone()));
    sink.send(Message::Text(text.into()))
        .await
        .map_err(|e| e.to_string())?;
    if let Some((observer, text)) = observed {
        observer.sent(who, t_server_us, &event.msg, &text);
    }
    Ok(())
}

async fn close<S>(sink: &mut S, code: u16, reason: &str) -> Result<(), String>
where
    S: Sink<Message> + Unpin,
    S::Error: Display,
{
    let frame = CloseFrame {
        code,
        reason: reason.to_owned().into(),
    };
    sink.send(Message::Close(Some(frame)))
        .await
        .map_err(|e| e.to_string())?;
    sink.close().await.map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use std::convert::Infallible;

    use futures_util::{sink, stream};
    use noir_protocol::{ClientEnvelope, ControlCommand, decode_server};

    use super::*;

    /// The server's side of an in-memory peer that answers pings at once, as browsers do
    /// (weakly held, so dropping the test's sender still ends the stream).
    fn answering_sink(
        to_client: mpsc::Sender<Message>,
        to_server: &mpsc::Sender<Message>,
    ) -> impl Sink<Message, Error = &'static str> + Unpin + Send + 'static {
        let pong_to = to_server.downgrade();
        Box::pin(sink::unfold(
            (to_client, pong_to),
            |(tx, pong_to), msg: Message| async move {
                if let Message::Ping(data) = msg {
                    if let Some(back) = pong_to.upgrade() {
                        let _ = back.send(Message::Pong(data)).await;
                    }
                    return Ok((tx, pong_to));
                }
                tx.send(msg)
                    .await
                    .map(|()| (tx, pong_to))
                    .map_err(|_| "client gone")
            },
        ))
    }

    /// A connection over in-memory channels instead of a socket.
    fn in_memory(
        hub: Arc<Hub>,
    ) -> (
        mpsc::Sender<Message>,
        mpsc::Receiver<Message>,
        tokio::task::JoinHandle<()>,
    ) {
        let config = crate::Config::embedded().unwrap();
        in_memory_on(Stimulus::new(hub, &config.stimulus))
    }

    /// [`in_memory`] on a given stimulus controller (several connections on one server).
    fn in_memory_on(
        stimulus: Arc<Stimulus>,
    ) -> (
        mpsc::Sender<Message>,
        mpsc::Receiver<Message>,
        tokio::task::JoinHandle<()>,
    ) {
        let (to_server, from_client) = mpsc::channel::<Message>(16);
        let (to_client, from_server) = mpsc::channel::<Message>(16);
        let sink = answering_sink(to_client, &to_server);
        let stream = Box::pin(stream::unfold(from_client, |mut rx| async move {
            rx.recv().await.map(|m| (Ok::<_, Infallible>(m), rx))
        }));
        let task = tokio::spawn(run_connection(stimulus, sink, stream, "in-memory".into()));
        (to_server, from_server, task)
    }

    fn text(msg: ClientMessage) -> Message {
        Message::Text(
            serde_json::to_string(&ClientEnvelope::new(msg))
                .unwrap()
                .into(),
        )
    }

    async fn next_event(rx: &mut mpsc::Receiver<Message>) -> ServerEvent {
        match rx.recv().await {
            Some(Message::Text(t)) => decode_server(t.as_str()).unwrap(),
            other => panic!("expected a text frame, got {other:?}"),
        }
    }

    #[tokio::test]
    async fn hello_ping_and_bad_frame_over_channels() {
        let hub = Arc::new(Hub::new("0123456789abcdef".into(), 1000, "run".into()));
        let (tx, mut rx, task) = in_memory(Arc::clone(&hub));
        tx.send(text(ClientMessage::Hello {
            role: Role::Participant,
            token: None,
            client_name: "p".into(),
        }))
        .await
        .unwrap();
        assert!(matches!(
            next_event(&mut rx).await.msg,
            ServerMessage::Welcome { client_id: 1, .. }
        ));
        // A participant then gets its colours and, until flicker is acknowledged, the warning.
        assert!(matches!(
            next_event(&mut rx).await.msg,
            ServerMessage::SetStyle { .. }
        ));
        assert!(matches!(
            next_event(&mut rx).await.msg,
            ServerMessage::ShowScreen {
                screen: noir_protocol::stimulus::Screen::PhotosensitivityWarning,
                at_server_us: None,
                ..
            }
        ));

        tx.send(Message::Text("not json".into())).await.unwrap();
        assert!(matches!(
            next_event(&mut rx).await.msg,
            ServerMessage::Error {
                code: ErrorCode::Malformed,
                ..
            }
        ));

        tx.send(text(ClientMessage::ClockPing {
            seq: 9,
            t_client_tx_us: 42,
        }))
        .await
        .unwrap();
        let pong = next_event(&mut rx).await;
        let ServerMessage::ClockPong {
            seq,
            t_client_tx_us,
            t_server_rx_us,
            t_server_tx_us,
        } = pong.msg
        else {
            panic!("expected a pong, got {pong:?}");
        };
        assert_eq!((seq, t_client_tx_us), (9, 42));
        assert!(t_server_rx_us <= t_server_tx_us && t_server_tx_us == pong.t_server_us);

        // The peer going away ends the connection and marks the row disconnected.
        drop(tx);
        task.await.unwrap();
        assert_eq!(
            hub.snapshot()[0].state,
            noir_protocol::ConnectionState::Disconnected
        );
        assert_eq!(hub.active_connections(), 0);
    }

    /// Frames a hostile (or broken) client may send: every number at its extremes, strings far
    /// longer than any page sends, for the seqs of screens the server really showed.
    fn hostile_frames(seqs: &[u32]) -> Vec<ClientMessage> {
        use noir_protocol::clock::ClockEstimate;
        use noir_protocol::stimulus::{FrameRecord, RefreshReport};
        use noir_protocol::{FrameStats, RendererInfo};
        let huge = "x\n".repeat(100_000);
        let mut frames = Vec::new();
        for &t in &[i64::MIN, i64::MIN + 1, -1, 0, i64::MAX - 1, i64::MAX] {
            frames.push(ClientMessage::ClockPing {
                seq: u32::MAX,
                t_client_tx_us: t,
            });
            frames.push(ClientMessage::ClockReport {
                estimate: ClockEstimate {
                    offset_us: t,
                    rtt_us: t,
                    uncertainty_us: t,
                    n_samples: u32::MAX,
                },
            });
            frames.push(ClientMessage::FrameReport {
                stats: FrameStats {
                    first_frame: u64::MAX,
                    n_frames: u32::MAX,
                    n_late: u32::MAX,
                    t_first_server_us: t,
                    t_last_server_us: t.wrapping_neg(),
                    median_interval_us: t,
                    max_interval_us: t,
                },
            });
            frames.push(ClientMessage::Ack {
                seq: u32::MAX,
                t_shown_server_us: t,
            });
            frames.push(ClientMessage::KeyPressed {
                key: huge.clone(),
                t_server_us: t,
            });
            frames.push(ClientMessage::VisibilityChanged {
                hidden: t < 0,
                t_server_us: t,
            });
            for &seq in seqs.iter().chain(&[0, u32::MAX]) {
                for frame_index in [0, 1, u64::MAX - 1, u64::MAX] {
                    frames.push(ClientMessage::ScreenShown {
                        seq,
                        frame_index,
                        t_shown_server_us: t,
                    });
                    frames.push(ClientMessage::FrameLog {
                        screen_seq: seq,
                        frames: vec![
                            FrameRecord {
                                index: frame_index,
                                t_present_server_us: t,
                                n_missed_before: u32::MAX,
                                intensities: vec![f32::MAX; 64],
                            },
                            FrameRecord {
                                index: frame_index.wrapping_add(1),
                                t_present_server_us: t.wrapping_neg(),
                                n_missed_before: 0,
                                intensities: Vec::new(),
                            },
                        ],
                    });
                }
                frames.push(ClientMessage::TrialInvalidated {
                    screen_seq: seq,
                    reason: huge.clone(),
                    t_server_us: t,
                });
            }
        }
        for refresh_hz in [0.0, -60.0, 1e-300, 1e300, f64::MAX, f64::MIN_POSITIVE] {
            frames.push(ClientMessage::RefreshMeasured {
                seq: Some(u32::MAX),
                report: RefreshReport {
                    refresh_hz,
                    period_us: 1.0 / refresh_hz,
                    n_intervals: u32::MAX,
                    n_dropped: u32::MAX,
                    jitter_us: refresh_hz,
                },
            });
            frames.push(ClientMessage::RendererInfo {
                info: RendererInfo {
                    backend: huge.clone(),
                    adapter: huge.clone(),
                    width_px: u32::MAX,
                    height_px: 0,
                    device_pixel_ratio: refresh_hz,
                },
            });
        }
        frames.push(ClientMessage::SceneLoaded {
            scene_id: u64::MAX,
            error: Some(huge),
        });
        frames
    }

    #[tokio::test]
    async fn a_hostile_participant_cannot_panic_its_connection_or_leave_a_zombie_row() {
        let hub = Arc::new(Hub::new("0123456789abcdef".into(), 1000, "run".into()));
        let config = crate::Config::embedded().unwrap();
        let stimulus = Stimulus::new(Arc::clone(&hub), &config.stimulus);
        let (to_server, from_client) = mpsc::channel::<Message>(16);
        let (to_client, mut from_server) = mpsc::channel::<Message>(16);
        let sink = answering_sink(to_client, &to_server);
        let stream = Box::pin(stream::unfold(from_client, |mut rx| async move {
            rx.recv().await.map(|m| (Ok::<_, Infallible>(m), rx))
        }));
        let task = tokio::spawn(run_connection(
            Arc::clone(&stimulus),
            sink,
            stream,
            "hostile".into(),
        ));
        // Everything the server sends, read as it comes (a full outbox would stall it).
        let (seen_tx, mut seen) = mpsc::unbounded_channel::<ServerMessage>();
        let reader = tokio::spawn(async move {
            while let Some(m) = from_server.recv().await {
                if let Message::Text(t) = m
                    && let Ok(e) = decode_server(t.as_str())
                {
                    let _ = seen_tx.send(e.msg);
                }
            }
        });
        to_server
            .send(text(ClientMessage::Hello {
                role: Role::Participant,
                token: None,
                client_name: "y".repeat(100_000),
            }))
            .await
            .unwrap();
        loop {
            match tokio::time::timeout(Duration::from_secs(10), seen.recv()).await {
                Ok(Some(ServerMessage::Welcome { .. })) => break,
                Ok(Some(_)) => {}
                other => panic!("no welcome: {other:?}"),
            }
        }
        stimulus.control("test", ControlCommand::AcknowledgePhotosensitivity);
        let run_id = stimulus
            .start_sequence(
                "test",
                crate::stimulus::RunKind::Session {
                    what: "confirm".into(),
                },
                &noir_stimulus::schedule::confirm_prompt(1),
            )
            .unwrap();
        // The seqs of the screens really shown (the sequence's timed steps among them), to aim
        // the frames at.
        let mut seqs = Vec::new();
        let until = Instant::now() + Duration::from_secs(3);
        while let Ok(Some(m)) = tokio::time::timeout_at(until, seen.recv()).await {
            if let ServerMessage::ShowScreen {
                seq,
                at_server_us: Some(_),
                ..
            } = m
            {
                seqs.push(seq);
            }
        }
        assert!(!seqs.is_empty(), "no timed screen shown");
        for frame in hostile_frames(&seqs) {
            to_server.send(text(frame)).await.unwrap();
        }
        // Still answering.
        to_server
            .send(text(ClientMessage::ClockPing {
                seq: 7,
                t_client_tx_us: 1,
            }))
            .await
            .unwrap();
        loop {
            match tokio::time::timeout(Duration::from_secs(30), seen.recv()).await {
                Ok(Some(ServerMessage::ClockPong { seq: 7, .. })) => break,
                Ok(Some(_)) => {}
                other => panic!("the connection stopped answering: {other:?}"),
            }
        }
        let _ = stimulus.end_sequence(run_id, "test over");
        drop(to_server);
        task.await.expect("the connection task panicked");
        reader.abort();
        // Its row is gone from the live set: nothing waits on it.
        assert!(hub.participant_ids().is_empty());
        assert_eq!(hub.active_connections(), 0);
        // Dashboard rows and log lines stay small whatever the client sent.
        for c in hub.snapshot() {
            assert!(c.client_name.len() <= 256, "{} bytes", c.client_name.len());
            if let Some(r) = &c.renderer {
                assert!(r.backend.len() <= 256 && r.adapter.len() <= 256);
            }
        }
    }

    #[test]
    fn client_text_is_clipped_on_one_line() {
        assert_eq!(clip_client_text("page"), "page");
        assert_eq!(clip_client_text("a\nb"), "a\\nb");
        let long = clip_client_text(&"é".repeat(1000));
        assert!(
            long.len() <= MAX_CLIENT_TEXT_BYTES && long.ends_with('…'),
            "{long}"
        );
        let forged = clip_client_text(&"x\n".repeat(1000));
        assert!(!forged.contains('\n') && forged.len() <= MAX_CLIENT_TEXT_BYTES);
    }

    #[tokio::test]
    async fn a_flood_of_bad_frames_is_rate_limited_and_cannot_push_the_log_out() {
        let hub = Arc::new(Hub::new("0123456789abcdef".into(), 1000, "run".into()));
        let (tx, mut rx, task) = in_memory(Arc::clone(&hub));
        tx.send(text(ClientMessage::Hello {
            role: Role::Participant,
            token: None,
            client_name: "flood".into(),
        }))
        .await
        .unwrap();
        hub.log(
            LogLevel::Error,
            "the robot halted: a line that must stay".into(),
        );
        // Read everything the server answers while the flood goes in.
        let reader = tokio::spawn(async move {
            let mut n_rate_limited = 0;
            while let Some(m) = rx.recv().await {
                if let Message::Text(t) = m {
                    match decode_server(t.as_str()).map(|e| e.msg) {
                        Ok(ServerMessage::Error {
                            code: ErrorCode::RateLimited,
                            ..
                        }) => n_rate_limited += 1,
                        Ok(ServerMessage::ClockPong { seq: 7, .. }) => return n_rate_limited,
                        _ => {}
                    }
                }
            }
            n_rate_limited
        });
        let n_frames = 3000;
        for _ in 0..n_frames {
            tx.send(Message::Text("not json".into())).await.unwrap();
        }
        // After the flood (the bucket refills at its rate), a good frame is answered.
        tokio::time::sleep(Duration::from_millis(100)).await;
        tx.send(text(ClientMessage::ClockPing {
            seq: 7,
            t_client_tx_us: 1,
        }))
        .await
        .unwrap();
        let n_rate_limited = tokio::time::timeout(Duration::from_secs(30), reader)
            .await
            .unwrap()
            .unwrap();
        // Sent far faster than MAX_FRAMES_PER_S: all beyond the burst (and what refilled
        // meanwhile) are dropped.
        assert!(
            n_rate_limited >= n_frames - 2 * FRAME_BURST as usize,
            "{n_rate_limited} of {n_frames} rate limited"
        );
        let (backlog, _) = hub.subscribe_log();
        let refusals = backlog
            .iter()
            .filter(|l| l.text.contains("refused a frame"))
            .count();
        assert!(
            refusals <= REFUSALS_LOGGED as usize,
            "{refusals} refusals logged"
        );
        assert!(
            backlog
                .iter()
                .any(|l| l.text.contains("a line that must stay"))
        );
        drop(tx);
        task.await.unwrap();
    }

    fn participant_hello(name: &str) -> Message {
        text(ClientMessage::Hello {
            role: Role::Participant,
            token: None,
            client_name: name.into(),
        })
    }

    #[tokio::test]
    async fn a_silent_peer_is_dropped_as_half_open_and_leaves_the_hub() {
        let hub = Arc::new(Hub::new("0123456789abcdef".into(), 1000, "run".into()));
        let config = crate::Config::embedded().unwrap();
        let stimulus = Stimulus::new(Arc::clone(&hub), &config.stimulus);
        let (to_server, from_client) = mpsc::channel::<Message>(16);
        // A peer that neither answers pings nor reads: the server's writes pile up unread.
        let (to_client, mut from_server) = mpsc::channel::<Message>(4);
        let sink = Box::pin(sink::unfold(to_client, |tx, msg: Message| async move {
            tx.send(msg).await.map(|()| tx).map_err(|_| "client gone")
        }));
        let stream = Box::pin(stream::unfold(from_client, |mut rx| async move {
            rx.recv().await.map(|m| (Ok::<_, Infallible>(m), rx))
        }));
        let mut task = tokio::spawn(run_connection(stimulus, sink, stream, "silent".into()));
        to_server.send(participant_hello("silent")).await.unwrap();
        assert!(matches!(
            next_event(&mut from_server).await.msg,
            ServerMessage::Welcome { .. }
        ));
        assert_eq!(hub.participant_ids().len(), 1);
        let silent_from = std::time::Instant::now();
        // The test's sender stays alive: to the server the socket is open, only silent.
        while hub.presenter().is_some() {
            assert!(
                silent_from.elapsed() < Duration::from_secs(10),
                "a silent peer kept its place for 10 s"
            );
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        let left = silent_from.elapsed();
        assert!(
            left >= LIVENESS_TIMEOUT,
            "left after {left:?}, before the timeout"
        );
        assert!(hub.participant_ids().is_empty());
        // The task ends too, its writer (stuck on the unread channel) cut off after the drain.
        let ended = tokio::time::timeout(Duration::from_secs(10), &mut task).await;
        assert!(
            ended.is_ok(),
            "the connection task outlived its peer by 10 s"
        );
        eprintln!(
            "silent peer left the hub {left:?} after its last frame; its task ended after {:?}",
            silent_from.elapsed()
        );
        assert_eq!(hub.active_connections(), 0);
        let (backlog, _) = hub.subscribe_log();
        assert!(
            backlog
                .iter()
                .any(|l| l.level == LogLevel::Warn && l.text.contains("closed as half-open")),
            "no half-open warning"
        );
        drop(to_server);
    }

    #[tokio::test]
    async fn a_peer_that_sends_but_never_reads_is_dropped_as_half_open() {
        let hub = Arc::new(Hub::new("0123456789abcdef".into(), 1000, "run".into()));
        let config = crate::Config::embedded().unwrap();
        let stimulus = Stimulus::new(Arc::clone(&hub), &config.stimulus);
        let (to_server, from_client) = mpsc::channel::<Message>(16);
        // The peer's receive side is dead: one frame fits, nothing is ever read.
        let (to_client, _from_server) = mpsc::channel::<Message>(1);
        let sink = Box::pin(sink::unfold(to_client, |tx, msg: Message| async move {
            tx.send(msg).await.map(|()| tx).map_err(|_| "client gone")
        }));
        let stream = Box::pin(stream::unfold(from_client, |mut rx| async move {
            rx.recv().await.map(|m| (Ok::<_, Infallible>(m), rx))
        }));
        let mut task = tokio::spawn(run_connection(stimulus, sink, stream, "deaf".into()));
        to_server.send(participant_hello("deaf")).await.unwrap();
        while hub.presenter().is_none() {
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        // It keeps sending (each clock ping wants a pong it never reads), under the rate limit.
        let t0 = std::time::Instant::now();
        let sender = tokio::spawn(async move {
            for seq in 0.. {
                let ping = text(ClientMessage::ClockPing {
                    seq,
                    t_client_tx_us: 1,
                });
                if to_server.send(ping).await.is_err() {
                    return;
                }
                tokio::time::sleep(Duration::from_millis(6)).await;
            }
        });
        let ended = tokio::time::timeout(Duration::from_secs(20), &mut task).await;
        assert!(
            ended.is_ok(),
            "a peer that never reads wedged its connection"
        );
        eprintln!("deaf peer's connection ended after {:?}", t0.elapsed());
        sender.abort();
        assert!(hub.presenter().is_none());
        let (backlog, _) = hub.subscribe_log();
        assert!(
            backlog
                .iter()
                .any(|l| l.text.contains("it took nothing sent to it")),
            "{:?}",
            backlog.iter().map(|l| &l.text).collect::<Vec<_>>()
        );
    }

    #[tokio::test]
    async fn a_peer_that_answers_pings_outlives_the_timeout() {
        let hub = Arc::new(Hub::new("0123456789abcdef".into(), 1000, "run".into()));
        let (tx, mut rx, task) = in_memory(Arc::clone(&hub));
        tx.send(participant_hello("quiet but alive")).await.unwrap();
        // Read what comes (pings are answered by the peer's sink), send nothing ourselves.
        let until = Instant::now() + LIVENESS_TIMEOUT + Duration::from_millis(1500);
        while tokio::time::timeout_at(until, rx.recv()).await.is_ok() {}
        assert_eq!(
            hub.participant_ids().len(),
            1,
            "dropped while answering pings"
        );
        tx.send(text(ClientMessage::ClockPing {
            seq: 3,
            t_client_tx_us: 1,
        }))
        .await
        .unwrap();
        loop {
            if let ServerMessage::ClockPong { seq: 3, .. } = next_event(&mut rx).await.msg {
                break;
            }
        }
        drop(tx);
        task.await.unwrap();
    }

    /// Every server message a connection receives, read as it comes (so its outbox never
    /// fills), on a channel.
    fn read_all(mut rx: mpsc::Receiver<Message>) -> mpsc::UnboundedReceiver<ServerMessage> {
        let (tx, seen) = mpsc::unbounded_channel();
        tokio::spawn(async move {
            while let Some(m) = rx.recv().await {
                if let Message::Text(t) = m
                    && let Ok(e) = decode_server(t.as_str())
                {
                    let _ = tx.send(e.msg);
                }
            }
        });
        seen
    }

    /// The messages up to the first `want` matches (included); panics after 10 s.
    async fn until(
        seen: &mut mpsc::UnboundedReceiver<ServerMessage>,
        want: impl Fn(&ServerMessage) -> bool,
    ) -> Vec<ServerMessage> {
        let mut got = Vec::new();
        loop {
            match tokio::time::timeout(Duration::from_secs(10), seen.recv()).await {
                Ok(Some(m)) => {
                    let done = want(&m);
                    got.push(m);
                    if done {
                        return got;
                    }
                }
                other => panic!("not received in 10 s: {other:?}; got {got:?}"),
            }
        }
    }

    fn paired_hello(name: &str, code: Option<&str>) -> Message {
        text(ClientMessage::Hello {
            role: Role::Participant,
            token: code.map(str::to_owned),
            client_name: name.into(),
        })
    }

    #[tokio::test]
    async fn a_participant_hello_without_the_pairing_code_is_refused_and_closed() {
        let hub = Arc::new(
            Hub::new("0123456789abcdef".into(), 1000, "run".into())
                .with_pairing_code(Some("pair-code-1".into())),
        );
        for code in [None, Some("pair-code-2"), Some("")] {
            let (tx, mut rx, task) = in_memory(Arc::clone(&hub));
            tx.send(paired_hello("unpaired", code)).await.unwrap();
            let ServerMessage::Error { code: err, message } = next_event(&mut rx).await.msg else {
                panic!("no error for a hello with {code:?}");
            };
            assert_eq!(err, ErrorCode::Unauthorized, "{message}");
            assert!(message.contains("pairing code"), "{message}");
            assert!(
                matches!(rx.recv().await, Some(Message::Close(Some(f))) if f.code == CLOSE_POLICY)
            );
            drop(tx);
            task.await.unwrap();
        }
        assert!(hub.participant_ids().is_empty(), "an unpaired page joined");
        let (tx, mut rx, task) = in_memory(Arc::clone(&hub));
        tx.send(paired_hello("paired", Some("pair-code-1")))
            .await
            .unwrap();
        assert!(matches!(
            next_event(&mut rx).await.msg,
            ServerMessage::Welcome { .. }
        ));
        assert_eq!(hub.presenter(), hub.participant_ids().first().copied());
        drop(tx);
        task.await.unwrap();
    }

    #[tokio::test]
    async fn a_second_participant_page_cannot_stop_void_answer_probes_or_move_onsets() {
        use noir_protocol::stimulus::{FrameRecord, RefreshReport};
        let code = Some("pair-code-1");
        let hub = Arc::new(
            Hub::new("0123456789abcdef".into(), 1000, "run".into())
                .with_pairing_code(code.map(str::to_owned)),
        );
        let config = crate::Config::embedded().unwrap();
        let stimulus = Stimulus::new(Arc::clone(&hub), &config.stimulus);
        let (a_tx, a_rx, a_task) = in_memory_on(Arc::clone(&stimulus));
        let mut a = read_all(a_rx);
        a_tx.send(paired_hello("presenting", code)).await.unwrap();
        until(&mut a, |m| matches!(m, ServerMessage::Welcome { .. })).await;
        let (b_tx, b_rx, b_task) = in_memory_on(Arc::clone(&stimulus));
        let mut b = read_all(b_rx);
        b_tx.send(paired_hello("second tab", code)).await.unwrap();
        let b_id = match until(&mut b, |m| matches!(m, ServerMessage::Welcome { .. }))
            .await
            .pop()
        {
            Some(ServerMessage::Welcome { client_id, .. }) => client_id,
            other => panic!("{other:?}"),
        };
        let a_id = hub.presenter().unwrap();
        assert_ne!(a_id, b_id);

        stimulus.control("test", ControlCommand::AcknowledgePhotosensitivity);
        let run_id = stimulus
            .start_sequence(
                "test",
                crate::stimulus::RunKind::Session {
                    what: "confirm".into(),
                },
                &noir_stimulus::schedule::confirm_prompt(3),
            )
            .unwrap();
        // The prompt's first timed screen, as both pages are sent it.
        let shown = until(&mut b, |m| {
            matches!(
                m,
                ServerMessage::ShowScreen {
                    at_server_us: Some(_),
                    ..
                }
            )
        })
        .await;
        let Some(ServerMessage::ShowScreen {
            seq,
            at_server_us: Some(at_us),
            ..
        }) = shown.last().cloned()
        else {
            panic!("no timed screen");
        };
        let refused = [
            ClientMessage::KeyPressed {
                key: "Escape".into(),
                t_server_us: at_us,
            },
            ClientMessage::TrialInvalidated {
                screen_seq: seq,
                reason: "second tab hidden".into(),
                t_server_us: at_us,
            },
            ClientMessage::ScreenShown {
                seq,
                frame_index: 1,
                t_shown_server_us: at_us + 500_000,
            },
            ClientMessage::RefreshMeasured {
                seq: Some(seq),
                report: RefreshReport {
                    refresh_hz: 60.0,
                    period_us: 16_666.7,
                    n_intervals: 59,
                    n_dropped: 0,
                    jitter_us: 10.0,
                },
            },
            ClientMessage::FrameLog {
                screen_seq: seq,
                frames: vec![FrameRecord {
                    index: 1,
                    t_present_server_us: at_us + 500_000,
                    n_missed_before: 0,
                    intensities: Vec::new(),
                }],
            },
        ];
        let n_refused = refused.len();
        for msg in refused {
            b_tx.send(text(msg)).await.unwrap();
        }
        b_tx.send(text(ClientMessage::ClockPing {
            seq: 5,
            t_client_tx_us: 1,
        }))
        .await
        .unwrap();
        let answers = until(&mut b, |m| {
            matches!(m, ServerMessage::ClockPong { seq: 5, .. })
        })
        .await;
        let not_presenting: Vec<&str> = answers
            .iter()
            .filter_map(|m| match m {
                ServerMessage::Error {
                    code: ErrorCode::NotPresenting,
                    message,
                } => Some(message.as_str()),
                _ => None,
            })
            .collect();
        assert_eq!(not_presenting.len(), n_refused, "{not_presenting:?}");
        assert!(
            not_presenting[0].contains("Escape ignored"),
            "{not_presenting:?}"
        );
        // Nothing it sent counted: the run goes on, no window is void, no onset or frame or
        // refresh of its is on record.
        assert!(
            stimulus.running().is_some(),
            "the second page stopped the run"
        );
        stimulus.with_log(|l| {
            assert!(l.invalidated.iter().next().is_none());
            assert!(
                l.runs
                    .iter()
                    .all(|r| r.windows.iter().all(|w| w.invalidated.is_none()))
            );
            assert!(l.shown.iter().all(|s| s.client_id != b_id));
            assert!(l.refresh.iter().all(|r| r.client_id != b_id));
            assert!(!l.frames.contains_key(&b_id));
        });
        let (backlog, _) = hub.subscribe_log();
        assert!(backlog.iter().any(|l| l.text.contains("refused a frame")
            && l.text.contains("only the participant page presenting")));

        // The presenting page's report counts.
        a_tx.send(text(ClientMessage::ScreenShown {
            seq,
            frame_index: 1,
            t_shown_server_us: at_us,
        }))
        .await
        .unwrap();
        a_tx.send(text(ClientMessage::ClockPing {
            seq: 6,
            t_client_tx_us: 1,
        }))
        .await
        .unwrap();
        until(&mut a, |m| {
            matches!(m, ServerMessage::ClockPong { seq: 6, .. })
        })
        .await;
        assert!(stimulus.with_log(|l| l.shown.iter().any(|s| s.client_id == a_id && s.seq == seq)));

        // When the presenting page goes, the page still connected takes over.
        drop(a_tx);
        a_task.await.unwrap();
        assert_eq!(hub.presenter(), Some(b_id));
        let _ = stimulus.end_sequence(run_id, "test over");
        drop(b_tx);
        b_task.await.unwrap();
        assert_eq!(hub.presenter(), None);
    }

    #[test]
    fn the_frame_bucket_refills_at_its_rate() {
        let t0 = Instant::now();
        let mut b = FrameBucket::new(t0);
        let n_burst = (0..1000).filter(|_| b.take(t0)).count();
        assert_eq!(n_burst, FRAME_BURST as usize);
        // A second later: one second's worth more.
        let t1 = t0 + Duration::from_secs(1);
        let n_next = (0..1000).filter(|_| b.take(t1)).count();
        assert_eq!(n_next, MAX_FRAMES_PER_S as usize);
    }
}
