//! The hub: every client the server knows, the one clock, and the fan-out to them.
//!
//! Connections register here and get an outbox; the hub keeps each client's dashboard row and
//! tells experimenter connections when rows change (a version counter on a `watch`, so a slow
//! dashboard skips intermediate states instead of queueing them). Log lines for the dashboard go
//! out on a `broadcast`; a dashboard that lags is told how many lines it missed.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Mutex, OnceLock};
use std::time::Instant;

use noir_protocol::clock::ClockEstimate;
use noir_protocol::stimulus::{FrameRecord, RefreshReport};
use noir_protocol::{
    ClientId, ClientMessage, ClientSummary, ConnectionState, FrameStats, LogLevel, RendererInfo,
    Role, ServerMessage,
};
use tokio::sync::{broadcast, mpsc, watch};

/// Disconnected clients kept on the dashboard.
const MAX_DISCONNECTED_ROWS: usize = 32;
/// Outbox depth per connection. A participant whose outbox is full loses broadcast messages (and
/// a warning says so) rather than stall everyone else.
pub const OUTBOX_DEPTH: usize = 256;
const LOG_DEPTH: usize = 512;

/// The server's one monotonic clock. Every `t_server_us` comes from here.
#[derive(Debug, Clone, Copy)]
pub struct ServerClock {
    start: Instant,
}

impl ServerClock {
    pub fn new() -> Self {
        Self {
            start: Instant::now(),
        }
    }

    /// µs since server start.
    pub fn now_us(&self) -> i64 {
        i64::try_from(self.start.elapsed().as_micros()).unwrap_or(i64::MAX)
    }
}

impl Default for ServerClock {
    fn default() -> Self {
        Self::new()
    }
}

/// Compare without an early exit, so response timing does not leak a secret's prefix.
fn constant_time_eq(secret: &str, candidate: &str) -> bool {
    let (a, b) = (secret.as_bytes(), candidate.as_bytes());
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// What a connection's writer sends.
#[derive(Debug, Clone, PartialEq)]
pub enum Outgoing {
    Message(ServerMessage),
    /// The connection joined with this role (experimenters then get the dashboard feed).
    Joined(Role),
    /// Send a close frame with this code and reason, then stop.
    Close {
        code: u16,
        reason: String,
    },
}

/// One dashboard log line.
#[derive(Debug, Clone)]
pub struct LogLine {
    pub level: LogLevel,
    pub text: String,
    pub t_logged_us: i64,
}

/// Log lines a dashboard that joins late is sent first.
pub const LOG_BACKLOG: usize = 200;

/// The session's receiver of experimenter commands (start, pause, resume, override, stop).
/// Called on a connection's reader; returns at once.
pub trait SessionControl: Send + Sync + std::fmt::Debug {
    /// An experimenter's command; `true` when it is the session's alone (the stimulus
    /// controller does not see it).
    fn control(&self, who: &str, command: &noir_protocol::ControlCommand) -> bool;
}

/// Sees the protocol as it happens: the session recording and the simulated participant's eye
/// hang off this (`crate::live`). Called on live paths (a connection's reader and writer, the
/// stimulus controller, [`Hub::log`]), never under the hub's lock but possibly under the
/// stimulus lock: an observer returns at once, never blocks, and never calls back into the
/// hub or the stimulus controller.
pub trait Observer: Send + Sync + std::fmt::Debug {
    /// A frame decoded from a client, read at `t_server_us`; `client` is `None` before hello.
    fn received(&self, client: Option<(ClientId, Role)>, t_server_us: i64, msg: &ClientMessage);
    /// A frame written to a client: `event_json` is the text sent, stamped `t_server_us`.
    fn sent(
        &self,
        client: Option<(ClientId, Role)>,
        t_server_us: i64,
        msg: &ServerMessage,
        event_json: &str,
    );
    /// A dashboard log line.
    fn logged(&self, line: &LogLine);
    /// A participant page's frame log (for screen `screen_seq`), received at `t_server_us`.
    fn frames(
        &self,
        client_id: ClientId,
        screen_seq: u32,
        frames: &[FrameRecord],
        t_server_us: i64,
    );
    /// A stimulus run was requested, planned or ended: its record (`StimulusLog` run) as JSON.
    fn run(&self, t_server_us: i64, run_json: &str);
}

#[derive(Debug)]
struct Entry {
    summary: ClientSummary,
    /// `None` once disconnected.
    outbox: Option<mpsc::Sender<Outgoing>>,
    disconnected_at_us: i64,
}

#[derive(Debug, Default)]
struct Inner {
    clients: BTreeMap<ClientId, Entry>,
    /// The latest participant status, shown to participants that join later.
    status: Option<(u32, String)>,
    /// The last [`LOG_BACKLOG`] dashboard log lines.
    log_backlog: std::collections::VecDeque<LogLine>,
    status_seq: u32,
    /// The participant page that presents the stimuli: the first participant to join while
    /// none did, and when it leaves, the oldest participant still connected (a page that
    /// reconnected before its old socket was found dead). Only its reports count, and the
    /// watchdogs follow it alone.
    presenter: Option<ClientId>,
}

/// Shared state of all connections.
#[derive(Debug)]
pub struct Hub {
    clock: ServerClock,
    run_id: String,
    experimenter_token: String,
    /// What a participant's hello must carry; `None` when pairing is off (local development).
    pairing_code: Option<String>,
    ping_interval_ms: u32,
    next_id: AtomicU64,
    inner: Mutex<Inner>,
    dashboard_version: watch::Sender<u64>,
    log_tx: broadcast::Sender<LogLine>,
    shutdown: watch::Sender<bool>,
    active_connections: AtomicUsize,
    observer: OnceLock<std::sync::Arc<dyn Observer>>,
    session_control: OnceLock<std::sync::Arc<dyn SessionControl>>,
    /// The latest session status, for a dashboard that joins later.
    session_status: Mutex<Option<noir_protocol::session::SessionStatus>>,
}

impl Hub {
    pub fn new(experimenter_token: String, ping_interval_ms: u32, run_id: String) -> Self {
        Self {
            clock: ServerClock::new(),
            run_id,
            experimenter_token,
            pairing_code: None,
            ping_interval_ms,
            next_id: AtomicU64::new(1),
            inner: Mutex::new(Inner::default()),
            dashboard_version: watch::Sender::new(0),
            log_tx: broadcast::Sender::new(LOG_DEPTH),
            shutdown: watch::Sender::new(false),
            active_connections: AtomicUsize::new(0),
            observer: OnceLock::new(),
            session_status: Mutex::new(None),
            session_control: OnceLock::new(),
        }
    }

    /// The clock every `t_server_us` comes from (acquisition stamps EEG with it).
    pub fn clock(&self) -> ServerClock {
        self.clock
    }

    /// Install the one observer of this hub's protocol; `false` if one already is.
    pub fn set_observer(&self, observer: std::sync::Arc<dyn Observer>) -> bool {
        self.observer.set(observer).is_ok()
    }

    /// The observer, if one is installed.
    pub fn observer(&self) -> Option<&std::sync::Arc<dyn Observer>> {
        self.observer.get()
    }

    pub fn now_us(&self) -> i64 {
        self.clock.now_us()
    }

    pub fn run_id(&self) -> &str {
        &self.run_id
    }

    pub fn ping_interval_ms(&self) -> u32 {
        self.ping_interval_ms
    }

    /// Require `code` in every participant's hello (`None`: any participant hello is taken).
    #[must_use]
    pub fn with_pairing_code(mut self, code: Option<String>) -> Self {
        self.pairing_code = code;
        self
    }

    /// The code the participant URL carries, if pairing is on.
    pub fn pairing_code(&self) -> Option<&str> {
        self.pairing_code.as_deref()
    }

    /// Constant-time comparison, so response timing does not leak the token prefix.
    pub fn token_matches(&self, candidate: &str) -> bool {
        constant_time_eq(&self.experimenter_token, candidate)
    }

    /// Whether a participant's hello with `candidate` may join: always when pairing is off.
    pub fn pairing_matches(&self, candidate: Option<&str>) -> bool {
        match (&self.pairing_code, candidate) {
            (None, _) => true,
            (Some(code), Some(c)) => constant_time_eq(code, c),
            (Some(_), None) => false,
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        // A panic while holding this lock cannot leave the map half-updated in a way that
        // matters more than losing the whole dashboard, so recover the guard.
        self.inner
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    fn changed(&self) {
        self.dashboard_version.send_modify(|v| *v += 1);
    }

    /// Send one line to every dashboard log pane, and to the server log.
    pub fn log(&self, level: LogLevel, text: String) {
        match level {
            LogLevel::Info => tracing::info!("{text}"),
            LogLevel::Warn => tracing::warn!("{text}"),
            LogLevel::Error => tracing::error!("{text}"),
        }
        let line = LogLine {
            level,
            text,
            t_logged_us: self.now_us(),
        };
        if let Some(observer) = self.observer.get() {
            observer.logged(&line);
        }
        // Under the lock, so a dashboard subscribing meanwhile gets each line exactly once.
        let mut inner = self.lock();
        if inner.log_backlog.len() == LOG_BACKLOG {
            inner.log_backlog.pop_front();
        }
        inner.log_backlog.push_back(line.clone());
        // No receivers (no dashboard open) is fine.
        let _ = self.log_tx.send(line);
    }

    /// Register a joined connection. Returns its id and the status it should show first.
    pub fn join(
        &self,
        role: Role,
        client_name: String,
        outbox: mpsc::Sender<Outgoing>,
    ) -> (ClientId, Option<(u32, String)>) {
        let client_id = self.next_id.fetch_add(1, Ordering::Relaxed);
        let now_us = self.now_us();
        let summary = ClientSummary {
            client_id,
            role,
            client_name,
            state: ConnectionState::Connected,
            connected_at_us: now_us,
            last_seen_us: now_us,
            clock: None,
            renderer: None,
            frames: None,
            refresh: None,
            hidden: false,
        };
        let status = {
            let mut inner = self.lock();
            // The first participant while none presents becomes the presenter.
            if role == Role::Participant && inner.presenter.is_none() {
                inner.presenter = Some(client_id);
            }
            inner.clients.insert(
                client_id,
                Entry {
                    summary,
                    outbox: Some(outbox),
                    disconnected_at_us: 0,
                },
            );
            inner.status.clone()
        };
        self.changed();
        (client_id, status)
    }

    /// Mark a connection gone; its row stays (disconnected) until pruned. Returns the
    /// participant that presents in its place, when it was the presenter and another is left.
    pub fn leave(&self, client_id: ClientId) -> Option<ClientId> {
        let now_us = self.now_us();
        let promoted = {
            let mut inner = self.lock();
            if let Some(e) = inner.clients.get_mut(&client_id) {
                e.summary.state = ConnectionState::Disconnected;
                e.outbox = None;
                e.disconnected_at_us = now_us;
            }
            let promoted = if inner.presenter == Some(client_id) {
                // Ids grow with each join: the first connected one is the oldest page.
                inner.presenter = inner
                    .clients
                    .values()
                    .find(|e| e.outbox.is_some() && e.summary.role == Role::Participant)
                    .map(|e| e.summary.client_id);
                inner.presenter
            } else {
                None
            };
            let mut gone: Vec<(i64, ClientId)> = inner
                .clients
                .values()
                .filter(|e| e.outbox.is_none())
                .map(|e| (e.disconnected_at_us, e.summary.client_id))
                .collect();
            if gone.len() > MAX_DISCONNECTED_ROWS {
                gone.sort_unstable();
                for (_, id) in &gone[..gone.len() - MAX_DISCONNECTED_ROWS] {
                    inner.clients.remove(id);
                }
            }
            promoted
        };
        self.changed();
        promoted
    }

    /// Note that a frame arrived from this client (no dashboard push: rows carry it next time).
    pub fn seen(&self, client_id: ClientId) {
        let now_us = self.now_us();
        if let Some(e) = self.lock().clients.get_mut(&client_id) {
            e.summary.last_seen_us = now_us;
        }
    }

    fn update(&self, client_id: ClientId, f: impl FnOnce(&mut ClientSummary)) {
        if let Some(e) = self.lock().clients.get_mut(&client_id) {
            f(&mut e.summary);
        }
        self.changed();
    }

    pub fn set_clock(&self, client_id: ClientId, estimate: ClockEstimate) {
        self.update(client_id, |s| s.clock = Some(estimate));
    }

    pub fn set_renderer(&self, client_id: ClientId, info: RendererInfo) {
        self.update(client_id, |s| s.renderer = Some(info));
    }

    pub fn set_frames(&self, client_id: ClientId, stats: FrameStats) {
        self.update(client_id, |s| s.frames = Some(stats));
    }

    pub fn set_hidden(&self, client_id: ClientId, hidden: bool) {
        self.update(client_id, |s| s.hidden = hidden);
    }

    /// The page's latest refresh measurement, shown on its dashboard row.
    pub fn set_refresh(&self, client_id: ClientId, report: RefreshReport) {
        self.update(client_id, |s| s.refresh = Some(report));
    }

    /// The latest refresh measurement this client reported, if any.
    pub fn refresh_of(&self, client_id: ClientId) -> Option<RefreshReport> {
        self.lock()
            .clients
            .get(&client_id)
            .and_then(|e| e.summary.refresh.clone())
    }

    /// The participant page that presents the stimuli, if one is connected: the page the
    /// session's watchdogs follow and the only one whose reports count.
    pub fn presenter(&self) -> Option<ClientId> {
        self.lock().presenter
    }

    /// Every connected participant, by id (the presenter and any second page).
    pub fn participant_ids(&self) -> Vec<ClientId> {
        self.lock()
            .clients
            .values()
            .filter(|e| e.outbox.is_some() && e.summary.role == Role::Participant)
            .map(|e| e.summary.client_id)
            .collect()
    }

    /// Queue `msg` for every connected participant; returns how many it was queued for. A
    /// participant whose outbox is full loses it, and a dashboard warning names the message.
    pub fn send_to_participants(&self, msg: &ServerMessage) -> usize {
        self.send_to(Role::Participant, msg, true)
    }

    /// Install the receiver of session commands (once); `false` if one is installed already.
    pub fn set_session_control(&self, control: std::sync::Arc<dyn SessionControl>) -> bool {
        self.session_control.set(control).is_ok()
    }

    /// The receiver of session commands, if one is installed.
    pub fn session_control(&self) -> Option<&std::sync::Arc<dyn SessionControl>> {
        self.session_control.get()
    }

    /// Whether an experimenter dashboard is connected.
    pub fn has_experimenter(&self) -> bool {
        self.lock()
            .clients
            .values()
            .any(|e| e.outbox.is_some() && e.summary.role == Role::Experimenter)
    }

    /// Queue `msg` for every connected experimenter. A full outbox loses it silently: these
    /// are frequent updates the next one replaces.
    pub fn send_to_experimenters(&self, msg: &ServerMessage) -> usize {
        self.send_to(Role::Experimenter, msg, false)
    }

    /// Publish the session's status to every dashboard, and keep it for later ones.
    pub fn set_session_status(&self, status: noir_protocol::session::SessionStatus) {
        let msg = ServerMessage::SessionStatus {
            status: Box::new(status.clone()),
        };
        *self
            .session_status
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner) = Some(status);
        self.send_to_experimenters(&msg);
    }

    /// The latest session status, if a session ran.
    pub fn session_status(&self) -> Option<noir_protocol::session::SessionStatus> {
        self.session_status
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .clone()
    }

    fn send_to(&self, role: Role, msg: &ServerMessage, warn_when_full: bool) -> usize {
        let mut lagging = Vec::new();
        let mut n_sent = 0;
        {
            let inner = self.lock();
            for e in inner.clients.values() {
                let Some(outbox) = &e.outbox else {
                    continue;
                };
                if e.summary.role != role {
                    continue;
                }
                match outbox.try_send(Outgoing::Message(msg.clone())) {
                    Ok(()) => n_sent += 1,
                    Err(_) => lagging.push(e.summary.client_id),
                }
            }
        }
        if !warn_when_full {
            return n_sent;
        }
        for id in lagging {
            self.log(
                LogLevel::Warn,
                format!("client {id}: outbox full, {} not sent", msg.kind()),
            );
        }
        n_sent
    }

    /// Every row, ordered by client id.
    pub fn snapshot(&self) -> Vec<ClientSummary> {
        self.lock()
            .clients
            .values()
            .map(|e| e.summary.clone())
            .collect()
    }

    /// Show `text` on every participant page (and on those that join later).
    /// Returns the sequence number and how many participants it was queued for.
    pub fn set_participant_status(&self, text: &str) -> (u32, usize) {
        let mut lagging = Vec::new();
        let (seq, n_sent) = {
            let mut inner = self.lock();
            inner.status_seq = inner.status_seq.wrapping_add(1);
            let seq = inner.status_seq;
            inner.status = Some((seq, text.to_owned()));
            let mut n_sent = 0;
            for e in inner.clients.values() {
                let (Some(outbox), Role::Participant) = (&e.outbox, e.summary.role) else {
                    continue;
                };
                let msg = Outgoing::Message(ServerMessage::ShowStatus {
                    seq,
                    text: text.to_owned(),
                });
                match outbox.try_send(msg) {
                    Ok(()) => n_sent += 1,
                    Err(_) => lagging.push(e.summary.client_id),
                }
            }
            (seq, n_sent)
        };
        for id in lagging {
            self.log(
                LogLevel::Warn,
                format!("client {id}: outbox full, status #{seq} not sent"),
            );
        }
        (seq, n_sent)
    }

    pub fn subscribe_dashboard(&self) -> watch::Receiver<u64> {
        self.dashboard_version.subscribe()
    }

    /// The recent log lines and a receiver for every later one, with no gap or overlap.
    pub fn subscribe_log(&self) -> (Vec<LogLine>, broadcast::Receiver<LogLine>) {
        let inner = self.lock();
        (
            inner.log_backlog.iter().cloned().collect(),
            self.log_tx.subscribe(),
        )
    }

    pub fn subscribe_shutdown(&self) -> watch::Receiver<bool> {
        self.shutdown.subscribe()
    }

    /// Ask every connection to say goodbye and close.
    pub fn begin_shutdown(&self) {
        self.shutdown.send_replace(true);
    }

    /// Counts live websocket tasks so shutdown can wait for their goodbyes.
    pub fn connection_guard(self: &std::sync::Arc<Self>) -> ConnectionGuard {
        self.active_connections.fetch_add(1, Ordering::SeqCst);
        ConnectionGuard {
            hub: std::sync::Arc::clone(self),
        }
    }

    pub fn active_connections(&self) -> usize {
        self.active_connections.load(Ordering::SeqCst)
    }
}

/// Held by a websocket task for its lifetime.
#[derive(Debug)]
pub struct ConnectionGuard {
    hub: std::sync::Arc<Hub>,
}

impl Drop for ConnectionGuard {
    fn drop(&mut self) {
        self.hub.active_connections.fetch_sub(1, Ordering::SeqCst);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hub() -> Hub {
        Hub::new("0123456789abcdef".into(), 1000, "run".into())
    }

    #[test]
    fn clock_is_monotonic() {
        let c = ServerClock::new();
        let a = c.now_us();
        let b = c.now_us();
        assert!(b >= a && a >= 0);
    }

    #[test]
    fn token_comparison() {
        let h = hub();
        assert!(h.token_matches("0123456789abcdef"));
        assert!(!h.token_matches("0123456789abcdeF"));
        assert!(!h.token_matches("0123456789abcde"));
        assert!(!h.token_matches(""));
    }

    #[test]
    fn status_reaches_participants_only_and_late_joiners() {
        let h = hub();
        let (ptx, mut prx) = mpsc::channel(4);
        let (etx, mut erx) = mpsc::channel(4);
        h.join(Role::Participant, "p".into(), ptx);
        h.join(Role::Experimenter, "e".into(), etx);
        assert_eq!(h.set_participant_status("Relax"), (1, 1));
        assert_eq!(
            prx.try_recv().unwrap(),
            Outgoing::Message(ServerMessage::ShowStatus {
                seq: 1,
                text: "Relax".into()
            })
        );
        assert!(erx.try_recv().is_err());
        let (ltx, _lrx) = mpsc::channel(4);
        let (_, status) = h.join(Role::Participant, "late".into(), ltx);
        assert_eq!(status, Some((1, "Relax".into())));
    }

    #[test]
    fn participant_fan_out_and_refresh_rows() {
        let h = hub();
        let (ptx, mut prx) = mpsc::channel(1);
        let (etx, mut erx) = mpsc::channel(4);
        let p = h.join(Role::Participant, "p".into(), ptx).0;
        h.join(Role::Experimenter, "e".into(), etx);
        assert_eq!(h.participant_ids(), vec![p]);
        assert_eq!(h.presenter(), Some(p));
        let msg = ServerMessage::MeasureRefresh {
            seq: 1,
            duration_ms: 1000,
        };
        assert_eq!(h.send_to_participants(&msg), 1);
        assert_eq!(h.send_to_participants(&msg), 0, "outbox of one is full");
        assert_eq!(prx.try_recv().unwrap(), Outgoing::Message(msg));
        assert!(erx.try_recv().is_err());
        assert_eq!(h.refresh_of(p), None);
        let report = RefreshReport {
            refresh_hz: 60.0,
            period_us: 16_666.7,
            n_intervals: 59,
            n_dropped: 0,
            jitter_us: 40.0,
        };
        h.set_refresh(p, report.clone());
        assert_eq!(h.refresh_of(p), Some(report));
        h.leave(p);
        assert!(h.participant_ids().is_empty());
        assert_eq!(h.presenter(), None);
    }

    #[test]
    fn the_first_participant_presents_and_the_oldest_left_takes_over() {
        let h = hub();
        let (tx, _rx) = mpsc::channel(4);
        let first = h.join(Role::Participant, "first".into(), tx.clone()).0;
        let second = h.join(Role::Participant, "second".into(), tx.clone()).0;
        let third = h.join(Role::Participant, "third".into(), tx.clone()).0;
        assert_eq!(h.presenter(), Some(first));
        assert_eq!(h.leave(third), None, "not the presenter: nothing changes");
        assert_eq!(h.presenter(), Some(first));
        assert_eq!(h.leave(first), Some(second));
        assert_eq!(h.presenter(), Some(second));
        assert_eq!(h.leave(second), None);
        assert_eq!(h.presenter(), None);
        let fourth = h.join(Role::Participant, "fourth".into(), tx).0;
        assert_eq!(h.presenter(), Some(fourth));
    }

    #[test]
    fn pairing_code_is_required_only_when_set() {
        assert!(hub().pairing_matches(None));
        let h = hub().with_pairing_code(Some("c0de".into()));
        assert!(h.pairing_matches(Some("c0de")));
        assert!(!h.pairing_matches(Some("c0dE")));
        assert!(!h.pairing_matches(Some("")));
        assert!(!h.pairing_matches(None));
    }

    #[test]
    fn full_outbox_loses_the_message_not_the_hub() {
        let h = hub();
        let (ptx, _prx) = mpsc::channel(1);
        h.join(Role::Participant, "p".into(), ptx);
        assert_eq!(h.set_participant_status("a"), (1, 1));
        assert_eq!(h.set_participant_status("b"), (2, 0));
    }

    #[test]
    fn rows_survive_disconnect_and_are_pruned() {
        let h = hub();
        let mut ids = Vec::new();
        for i in 0..(MAX_DISCONNECTED_ROWS + 5) {
            let (tx, _rx) = mpsc::channel(1);
            ids.push(h.join(Role::Participant, format!("p{i}"), tx).0);
        }
        let (tx, _rx) = mpsc::channel(1);
        let live = h.join(Role::Experimenter, "e".into(), tx).0;
        for id in &ids {
            h.leave(*id);
        }
        let rows = h.snapshot();
        assert_eq!(rows.len(), MAX_DISCONNECTED_ROWS + 1);
        assert!(
            rows.iter()
                .any(|r| r.client_id == live && r.state == ConnectionState::Connected)
        );
        // The oldest disconnections went first.
        assert!(!rows.iter().any(|r| r.client_id == ids[0]));
    }
}
