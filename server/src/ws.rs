//! One websocket connection: a reader that decodes frames at the edge and a writer that stamps
//! and sends. Generic over `Sink`/`Stream` of axum messages, so it runs on any transport.
//!
//! Bad input never ends a connection: a malformed, oversized, unknown or forbidden frame gets an
//! `error` reply and a dashboard log line, and the next frame is read as usual. The only closes
//! the server starts are a wrong experimenter token, no `hello` in time, and shutdown.

use std::fmt::Display;
use std::sync::Arc;
use std::time::Duration;

use axum::extract::ws::{CloseFrame, Message};
use futures_util::{Sink, SinkExt, Stream, StreamExt};
use noir_protocol::{
    ClientId, ClientMessage, ErrorCode, LogLevel, Role, ServerEvent, ServerMessage, decode_client,
};
use tokio::sync::{broadcast, mpsc, watch};
use tokio::time::{Instant, MissedTickBehavior};

use crate::hub::{Hub, OUTBOX_DEPTH, Outgoing};
use crate::stimulus::Stimulus;

/// How long a new connection may take to say `hello`.
pub const HELLO_TIMEOUT: Duration = Duration::from_secs(10);
/// Dashboards get at most this many pushes per second; changes in between are coalesced.
const DASHBOARD_MIN_INTERVAL: Duration = Duration::from_millis(100);
/// And at least one a second, so `last_seen` stays fresh.
const DASHBOARD_MAX_INTERVAL: Duration = Duration::from_secs(1);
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
    let writer = tokio::spawn(write_loop(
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
    };
    let mut shutdown = hub.subscribe_shutdown();
    let hello_deadline = Instant::now() + HELLO_TIMEOUT;
    // Once we have asked to close, keep reading (and ignoring) until the peer's close reply: a
    // socket dropped with unread data is reset, and the peer would lose our goodbye and close.
    let mut closing: Option<Instant> = None;
    loop {
        let next = tokio::select! {
            biased;
            () = stopping(&mut shutdown), if closing.is_none() => {
                // The writer sends the goodbye and the close frame.
                closing = Some(Instant::now() + CLOSE_DRAIN);
                continue;
            }
            () = sleep_until_opt(closing) => break,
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
            Some(Ok(_)) if closing.is_some() => continue,
            Some(Ok(frame)) => frame,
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
            // tungstenite answers pings itself; Close was handled above.
            Message::Ping(_) | Message::Pong(_) | Message::Close(_) => Flow::Continue,
        };
        if matches!(flow, Flow::Stop) {
            closing = Some(Instant::now() + CLOSE_DRAIN);
        }
    }
    if let Some((client_id, role)) = conn.joined {
        hub.leave(client_id);
        hub.log(
            LogLevel::Info,
            format!("client {client_id} ({}) disconnected", role_name(role)),
        );
    }
    drop(conn);
    // The writer ends when every outbox sender is gone (ours just now, the hub's in `leave`).
    let _ = writer.await;
}

enum Flow {
    Continue,
    Stop,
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
        // Fails only once the writer has stopped, and then the reader stops next.
        let _ = self.tx.send(Outgoing::Message(msg)).await;
    }

    async fn close(&self, code: u16, reason: &str) {
        let _ = self
            .tx
            .send(Outgoing::Close {
                code,
                reason: reason.into(),
            })
            .await;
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
        if let Some((client_id, _)) = self.joined {
            self.hub.seen(client_id);
        }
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
        if role == Role::Experimenter && !token.is_some_and(|t| self.hub.token_matches(&t)) {
            self.refuse(
                ErrorCode::Unauthorized,
                "experimenter token missing or wrong".into(),
            )
            .await;
            self.close(CLOSE_POLICY, "unauthorized").await;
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
        let _ = self.tx.send(Outgoing::Joined(role)).await;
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
        self.hub.log(
            LogLevel::Info,
            format!("{} joined as {client_name:?}", self.who()),
        );
        Flow::Continue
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
                if role == Role::Participant && key == "Escape" {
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

    /// A connection over in-memory channels instead of a socket.
    fn in_memory(
        hub: Arc<Hub>,
    ) -> (
        mpsc::Sender<Message>,
        mpsc::Receiver<Message>,
        tokio::task::JoinHandle<()>,
    ) {
        let (to_server, from_client) = mpsc::channel::<Message>(16);
        let (to_client, from_server) = mpsc::channel::<Message>(16);
        let sink = Box::pin(sink::unfold(to_client, |tx, msg: Message| async move {
            tx.send(msg).await.map(|()| tx).map_err(|_| "client gone")
        }));
        let stream = Box::pin(stream::unfold(from_client, |mut rx| async move {
            rx.recv().await.map(|m| (Ok::<_, Infallible>(m), rx))
        }));
        let config = crate::Config::embedded().unwrap();
        let stimulus = Stimulus::new(hub, &config.stimulus);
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
        let sink = Box::pin(sink::unfold(to_client, |tx, msg: Message| async move {
            tx.send(msg).await.map(|()| tx).map_err(|_| "client gone")
        }));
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
