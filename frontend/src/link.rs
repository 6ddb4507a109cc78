//! The protocol side of a page's websocket connection, without the socket: what to send on open,
//! how to answer each server frame, when to ping, when and how long to wait before reconnecting,
//! and which reports must wait for a clock estimate. `ws.rs` drives it from browser events;
//! the tests here drive it directly.
//!
//! Every method returns the [`Effect`]s the caller must carry out, in order.

use std::collections::VecDeque;

use noir_protocol::clock::{ClockEstimate, ClockEstimator, ClockEstimatorConfig, ClockSample};
use noir_protocol::stimulus::FrameRecord;
use noir_protocol::{ClientId, ClientMessage, ErrorCode, Role, ServerEvent, ServerMessage};

use crate::backoff::{Backoff, BackoffPolicy, Retry};
use crate::frames::FramePeriod;
use crate::state::ConnectionStatus;

/// Pings sent right after a welcome, [`CLOCK_BURST_SPACING_MS`] apart, before the slow cadence.
pub const CLOCK_BURST_PINGS: u32 = 8;
/// Spacing of the initial ping burst, ms.
pub const CLOCK_BURST_SPACING_MS: u32 = 50;
/// Outgoing messages held while disconnected or unsynchronised; beyond it the oldest is dropped.
pub const MAX_QUEUED: usize = 256;

/// Who this page is and how its clock reads.
#[derive(Debug, Clone)]
pub struct LinkConfig {
    pub role: Role,
    /// The role's credential in `hello`: the experimenter token, or the participant URL's
    /// pairing code.
    pub token: Option<String>,
    /// Shown on the dashboard.
    pub client_name: String,
    /// Resolution of `performance.now()` here, µs (5 when cross-origin isolated, else 100).
    pub client_resolution_us: i64,
    pub backoff: BackoffPolicy,
    /// Bound of the outgoing queue, messages.
    pub max_queued: usize,
}

impl LinkConfig {
    pub fn new(
        role: Role,
        token: Option<String>,
        client_name: &str,
        client_resolution_us: i64,
    ) -> Self {
        Self {
            role,
            token,
            client_name: client_name.to_owned(),
            client_resolution_us,
            backoff: BackoffPolicy::default(),
            max_queued: MAX_QUEUED,
        }
    }
}

/// One presented frame on the client clock; [`Report::stamp`] maps it onto the server clock.
#[derive(Debug, Clone, PartialEq)]
pub struct ClientFrame {
    pub index: u64,
    pub t_present_client_us: i64,
    pub n_missed_before: u32,
    pub intensities: Vec<f32>,
}

/// Something the page observed at a client-clock time; sent once it can be stamped in server time.
#[derive(Debug, Clone, PartialEq)]
pub enum Report {
    /// A `show_status` with this `seq` became visible.
    Ack {
        seq: u32,
        t_shown_client_us: i64,
    },
    KeyPressed {
        key: String,
        t_client_us: i64,
    },
    VisibilityChanged {
        hidden: bool,
        t_client_us: i64,
    },
    Frames(FramePeriod),
    /// A `show_screen` with this `seq` became visible on frame `frame_index`.
    ScreenShown {
        seq: u32,
        frame_index: u64,
        t_shown_client_us: i64,
    },
    /// Frames presented while screen `screen_seq` was up.
    FrameLog {
        screen_seq: u32,
        frames: Vec<ClientFrame>,
    },
    TrialInvalidated {
        screen_seq: u32,
        reason: String,
        t_client_us: i64,
    },
}

impl Report {
    /// The wire message, with every time mapped onto the server clock by `estimate`.
    pub fn stamp(&self, estimate: &ClockEstimate) -> ClientMessage {
        match self {
            Report::Ack {
                seq,
                t_shown_client_us,
            } => ClientMessage::Ack {
                seq: *seq,
                t_shown_server_us: estimate.server_from_client_us(*t_shown_client_us),
            },
            Report::KeyPressed { key, t_client_us } => ClientMessage::KeyPressed {
                key: key.clone(),
                t_server_us: estimate.server_from_client_us(*t_client_us),
            },
            Report::VisibilityChanged {
                hidden,
                t_client_us,
            } => ClientMessage::VisibilityChanged {
                hidden: *hidden,
                t_server_us: estimate.server_from_client_us(*t_client_us),
            },
            Report::Frames(period) => ClientMessage::FrameReport {
                stats: period.to_wire(estimate),
            },
            Report::ScreenShown {
                seq,
                frame_index,
                t_shown_client_us,
            } => ClientMessage::ScreenShown {
                seq: *seq,
                frame_index: *frame_index,
                t_shown_server_us: estimate.server_from_client_us(*t_shown_client_us),
            },
            Report::FrameLog { screen_seq, frames } => ClientMessage::FrameLog {
                screen_seq: *screen_seq,
                frames: frames
                    .iter()
                    .map(|f| FrameRecord {
                        index: f.index,
                        t_present_server_us: estimate.server_from_client_us(f.t_present_client_us),
                        n_missed_before: f.n_missed_before,
                        intensities: f.intensities.clone(),
                    })
                    .collect(),
            },
            Report::TrialInvalidated {
                screen_seq,
                reason,
                t_client_us,
            } => ClientMessage::TrialInvalidated {
                screen_seq: *screen_seq,
                reason: reason.clone(),
                t_server_us: estimate.server_from_client_us(*t_client_us),
            },
        }
    }
}

/// What the caller must do, in order.
#[derive(Debug, Clone, PartialEq)]
pub enum Effect {
    /// Send this on the open socket (as a `ClientEnvelope` JSON text frame).
    Send(ClientMessage),
    /// (Re)start the ping timer: call [`Link::next_ping`] now and after each delay it returns.
    StartClockPings,
    /// Close the socket; [`Link::on_closed`] then decides whether to retry.
    Close,
    /// Hand this server event to the page.
    Deliver(ServerEvent),
    /// The clock estimate changed.
    Clock(ClockEstimate),
    /// Worth a line in the browser console.
    Note(String),
    /// Worth a warning in the browser console.
    Warn(String),
}

#[derive(Debug, Clone, PartialEq)]
enum Outgoing {
    /// Needs only a joined connection.
    Plain(ClientMessage),
    /// Needs a joined connection and a clock estimate.
    Stamped(Report),
}

#[derive(Debug, Clone, Copy)]
struct Joined {
    clock_ping_interval_ms: u32,
}

/// One page's connection state across any number of sockets.
#[derive(Debug)]
pub struct Link {
    config: LinkConfig,
    estimator: ClockEstimator,
    backoff: Backoff,
    status: ConnectionStatus,
    /// Set between a welcome and the socket's close.
    joined: Option<Joined>,
    /// Id of the server run that last welcomed us.
    server_run_id: Option<String>,
    last_client_id: Option<ClientId>,
    next_ping_seq: u32,
    n_pings_since_join: u32,
    /// In send order; the head blocks everything behind it.
    queue: VecDeque<Outgoing>,
    n_dropped: u64,
    /// Sent again after every welcome (e.g. renderer info), at most one per message kind.
    on_every_join: Vec<ClientMessage>,
}

impl Link {
    pub fn new(config: LinkConfig) -> Self {
        let estimator = ClockEstimator::new(ClockEstimatorConfig {
            client_resolution_us: config.client_resolution_us,
            ..ClockEstimatorConfig::default()
        });
        Self {
            backoff: Backoff::new(config.backoff),
            config,
            estimator,
            status: ConnectionStatus::Connecting,
            joined: None,
            server_run_id: None,
            last_client_id: None,
            next_ping_seq: 0,
            n_pings_since_join: 0,
            queue: VecDeque::new(),
            n_dropped: 0,
            on_every_join: Vec::new(),
        }
    }

    pub fn status(&self) -> &ConnectionStatus {
        &self.status
    }

    /// The id of the latest welcome, kept after a disconnect.
    pub fn client_id(&self) -> Option<ClientId> {
        self.last_client_id
    }

    /// Whether the server has welcomed the current socket.
    pub fn is_joined(&self) -> bool {
        self.joined.is_some()
    }

    /// The best clock estimate at client time `now_client_us`.
    pub fn estimate(&self, now_client_us: i64) -> Option<ClockEstimate> {
        self.estimator.estimate(now_client_us)
    }

    /// Messages dropped from the full queue since page load.
    pub fn n_dropped(&self) -> u64 {
        self.n_dropped
    }

    /// The socket opened: introduce ourselves.
    pub fn on_open(&mut self) -> Vec<Effect> {
        vec![Effect::Send(ClientMessage::Hello {
            role: self.config.role,
            token: self.config.token.clone(),
            client_name: self.config.client_name.clone(),
        })]
    }

    /// A text frame arrived at client time `now_client_us`.
    pub fn on_text(&mut self, text: &str, now_client_us: i64) -> Vec<Effect> {
        match noir_protocol::decode_server(text) {
            Ok(event) => self.on_event(event, now_client_us),
            Err(e) => vec![Effect::Warn(format!("ignoring a server frame: {e}"))],
        }
    }

    /// A decoded server event arrived at client time `now_client_us`.
    pub fn on_event(&mut self, event: ServerEvent, now_client_us: i64) -> Vec<Effect> {
        let mut effects = Vec::new();
        match &event.msg {
            ServerMessage::Welcome {
                client_id,
                server_run_id,
                clock_ping_interval_ms,
                ..
            } => {
                if self
                    .server_run_id
                    .as_ref()
                    .is_some_and(|run| run != server_run_id)
                {
                    self.estimator.reset();
                    let n_before = self.queue.len();
                    self.queue.retain(|item| matches!(item, Outgoing::Plain(_)));
                    effects.push(Effect::Note(format!(
                        "server restarted (run {server_run_id}): clock estimate reset, {} \
                         unsent reports from the previous run dropped",
                        n_before - self.queue.len()
                    )));
                }
                self.server_run_id = Some(server_run_id.clone());
                self.joined = Some(Joined {
                    clock_ping_interval_ms: *clock_ping_interval_ms,
                });
                self.last_client_id = Some(*client_id);
                self.backoff.reset();
                self.status = ConnectionStatus::Connected;
                self.n_pings_since_join = 0;
                effects.push(Effect::Note(format!(
                    "welcomed as client {client_id} of server run {server_run_id}"
                )));
                effects.push(Effect::Deliver(event.clone()));
                effects.extend(self.on_every_join.iter().cloned().map(Effect::Send));
                effects.push(Effect::StartClockPings);
                effects.extend(self.flush(now_client_us));
            }
            ServerMessage::ClockPong {
                t_client_tx_us,
                t_server_rx_us,
                t_server_tx_us,
                ..
            } => {
                let sample = ClockSample {
                    t0_client_tx_us: *t_client_tx_us,
                    t1_server_rx_us: *t_server_rx_us,
                    t2_server_tx_us: *t_server_tx_us,
                    t3_client_rx_us: now_client_us,
                };
                if let Err(e) = self.estimator.add(sample) {
                    effects.push(Effect::Warn(format!("clock sample refused: {e}")));
                } else if let Some(estimate) = self.estimator.estimate(now_client_us) {
                    effects.push(Effect::Clock(estimate));
                    if self.joined.is_some() {
                        effects.push(Effect::Send(ClientMessage::ClockReport { estimate }));
                        effects.extend(self.flush(now_client_us));
                    }
                }
            }
            ServerMessage::Error {
                code: ErrorCode::Unauthorized,
                message,
            } => {
                self.status = ConnectionStatus::Failed {
                    reason: message.clone(),
                };
                effects.push(Effect::Warn(format!(
                    "server refused us, not retrying: {message}"
                )));
                effects.push(Effect::Close);
                effects.push(Effect::Deliver(event.clone()));
            }
            ServerMessage::Error { code, message } => {
                effects.push(Effect::Warn(format!("server error {code:?}: {message}")));
                effects.push(Effect::Deliver(event.clone()));
            }
            ServerMessage::Goodbye { reason } => {
                effects.push(Effect::Note(format!("server said goodbye: {reason}")));
                effects.push(Effect::Close);
                effects.push(Effect::Deliver(event.clone()));
            }
            ServerMessage::ShowStatus { .. }
            | ServerMessage::SetStyle { .. }
            | ServerMessage::LoadScene { .. }
            | ServerMessage::ShowScreen { .. }
            | ServerMessage::MeasureRefresh { .. }
            | ServerMessage::Dashboard { .. }
            | ServerMessage::Log { .. }
            | ServerMessage::SessionStatus { .. }
            | ServerMessage::ScreenMirror { .. }
            | ServerMessage::EegPreview { .. } => {
                effects.push(Effect::Deliver(event));
            }
        }
        effects
    }

    /// The socket closed (or never opened). Returns the retry to schedule, or `None` once the
    /// server has refused us for good.
    pub fn on_closed(&mut self, unit_random: f64) -> Option<Retry> {
        self.joined = None;
        if matches!(self.status, ConnectionStatus::Failed { .. }) {
            return None;
        }
        let retry = self.backoff.next_retry(unit_random);
        self.status = ConnectionStatus::Reconnecting {
            attempt: retry.attempt,
            delay_ms: retry.delay_ms,
        };
        Some(retry)
    }

    /// Give up for good (e.g. no socket can be opened in this browser).
    pub fn on_fatal(&mut self, reason: String) {
        self.joined = None;
        self.status = ConnectionStatus::Failed { reason };
    }

    /// The retry delay elapsed and a new socket is being opened.
    pub fn on_retry_started(&mut self) {
        if let ConnectionStatus::Reconnecting { delay_ms, .. } = &mut self.status {
            *delay_ms = 0;
        }
    }

    /// The next clock ping to send at `now_client_us`, and the delay until the one after, ms;
    /// `None` when not joined (the ping timer should stop).
    pub fn next_ping(&mut self, now_client_us: i64) -> Option<(ClientMessage, u32)> {
        let joined = self.joined?;
        let seq = self.next_ping_seq;
        self.next_ping_seq = self.next_ping_seq.wrapping_add(1);
        self.n_pings_since_join = self.n_pings_since_join.saturating_add(1);
        let delay_ms = if self.n_pings_since_join < CLOCK_BURST_PINGS {
            CLOCK_BURST_SPACING_MS
        } else {
            joined.clock_ping_interval_ms.max(1)
        };
        Some((
            ClientMessage::ClockPing {
                seq,
                t_client_tx_us: now_client_us,
            },
            delay_ms,
        ))
    }

    /// Report an observation; it is sent as soon as it can be stamped in server time.
    pub fn report(&mut self, report: Report, now_client_us: i64) -> Vec<Effect> {
        let mut effects = self.enqueue(Outgoing::Stamped(report));
        effects.extend(self.flush(now_client_us));
        effects
    }

    /// Send a message that needs no stamping, once joined (queued behind earlier reports).
    pub fn send(&mut self, msg: ClientMessage, now_client_us: i64) -> Vec<Effect> {
        let mut effects = self.enqueue(Outgoing::Plain(msg));
        effects.extend(self.flush(now_client_us));
        effects
    }

    /// Send `msg` now if joined, and again after every future welcome; replaces an earlier
    /// message of the same kind.
    pub fn send_on_every_join(&mut self, msg: ClientMessage) -> Vec<Effect> {
        self.on_every_join.retain(|m| m.kind() != msg.kind());
        self.on_every_join.push(msg.clone());
        if self.joined.is_some() {
            vec![Effect::Send(msg)]
        } else {
            Vec::new()
        }
    }

    fn enqueue(&mut self, item: Outgoing) -> Vec<Effect> {
        let mut effects = Vec::new();
        if self.queue.len() >= self.config.max_queued.max(1)
            && let Some(dropped) = self.queue.pop_front()
        {
            self.n_dropped += 1;
            effects.push(Effect::Warn(format!(
                "outgoing queue full ({} messages): dropped the oldest, {dropped:?}",
                self.config.max_queued
            )));
        }
        self.queue.push_back(item);
        effects
    }

    /// Send what can be sent, in order; a report waiting for a clock estimate blocks the rest.
    fn flush(&mut self, now_client_us: i64) -> Vec<Effect> {
        let mut effects = Vec::new();
        if self.joined.is_none() {
            return effects;
        }
        let estimate = self.estimator.estimate(now_client_us);
        while let Some(item) = self.queue.front() {
            let msg = match (item, &estimate) {
                (Outgoing::Plain(msg), _) => msg.clone(),
                (Outgoing::Stamped(report), Some(estimate)) => report.stamp(estimate),
                (Outgoing::Stamped(_), None) => break,
            };
            self.queue.pop_front();
            effects.push(Effect::Send(msg));
        }
        effects
    }
}

#[cfg(test)]
mod tests {
    use noir_protocol::{ControlCommand, RendererInfo};

    use super::*;

    fn participant() -> Link {
        Link::new(LinkConfig::new(
            Role::Participant,
            None,
            "participant page",
            5,
        ))
    }

    fn welcome(client_id: ClientId, run: &str) -> ServerEvent {
        ServerEvent::new(
            1_000,
            ServerMessage::Welcome {
                client_id,
                role: Role::Participant,
                server_run_id: run.into(),
                clock_ping_interval_ms: 1_000,
            },
        )
    }

    /// A pong for a ping sent at client `t0`, with server clock = client clock + `offset`, and
    /// 100 µs each way.
    fn pong(t0: i64, offset: i64) -> (ServerEvent, i64) {
        let t1 = t0 + 100 + offset;
        let event = ServerEvent::new(
            t1,
            ServerMessage::ClockPong {
                seq: 0,
                t_client_tx_us: t0,
                t_server_rx_us: t1,
                t_server_tx_us: t1,
            },
        );
        (event, t0 + 200)
    }

    fn sent(effects: &[Effect]) -> Vec<&ClientMessage> {
        effects
            .iter()
            .filter_map(|e| match e {
                Effect::Send(m) => Some(m),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn hello_carries_role_token_and_name() {
        let mut link = Link::new(LinkConfig::new(
            Role::Experimenter,
            Some("t0k".into()),
            "experimenter dashboard",
            5,
        ));
        assert_eq!(
            link.on_open(),
            [Effect::Send(ClientMessage::Hello {
                role: Role::Experimenter,
                token: Some("t0k".into()),
                client_name: "experimenter dashboard".into(),
            })]
        );
        assert_eq!(link.status(), &ConnectionStatus::Connecting);
    }

    #[test]
    fn welcome_joins_and_starts_the_clock_burst_then_the_slow_cadence() {
        let mut link = participant();
        assert_eq!(link.next_ping(0), None);
        let effects = link.on_event(welcome(4, "run-a"), 0);
        assert!(effects.contains(&Effect::StartClockPings));
        assert!(effects.iter().any(|e| matches!(e, Effect::Deliver(_))));
        assert_eq!(link.status(), &ConnectionStatus::Connected);
        assert_eq!(link.client_id(), Some(4));

        let delays: Vec<u32> = (0..10)
            .map(|k| link.next_ping(k * 50_000).unwrap().1)
            .collect();
        assert_eq!(delays, [50, 50, 50, 50, 50, 50, 50, 1_000, 1_000, 1_000]);
        let (ping, _) = link.next_ping(777).unwrap();
        assert_eq!(
            ping,
            ClientMessage::ClockPing {
                seq: 10,
                t_client_tx_us: 777
            }
        );
    }

    #[test]
    fn reports_wait_for_a_join_and_an_estimate_then_go_out_in_order_in_server_time() {
        let mut link = participant();
        let offset = 5_000_000;
        assert!(
            sent(&link.report(
                Report::KeyPressed {
                    key: "a".into(),
                    t_client_us: 10
                },
                10
            ))
            .is_empty()
        );
        link.on_event(welcome(1, "run-a"), 20);
        // Joined but unsynchronised: a plain message queues behind the report.
        let control = ClientMessage::Control {
            command: ControlCommand::SetParticipantStatus { text: "x".into() },
        };
        assert!(sent(&link.send(control.clone(), 30)).is_empty());
        assert!(
            sent(&link.report(
                Report::Ack {
                    seq: 2,
                    t_shown_client_us: 40
                },
                40
            ))
            .is_empty()
        );

        let (event, t3) = pong(50, offset);
        let effects = link.on_event(event, t3);
        let estimate = link.estimate(t3).unwrap();
        assert_eq!(estimate.offset_us, offset);
        assert!(effects.contains(&Effect::Clock(estimate)));
        assert_eq!(
            sent(&effects),
            [
                &ClientMessage::ClockReport { estimate },
                &ClientMessage::KeyPressed {
                    key: "a".into(),
                    t_server_us: 10 + offset
                },
                &control,
                &ClientMessage::Ack {
                    seq: 2,
                    t_shown_server_us: 40 + offset
                },
            ]
        );
        // Synchronised: straight out.
        let effects = link.report(
            Report::VisibilityChanged {
                hidden: true,
                t_client_us: 500,
            },
            500,
        );
        assert_eq!(
            sent(&effects),
            [&ClientMessage::VisibilityChanged {
                hidden: true,
                t_server_us: 500 + offset
            }]
        );
    }

    #[test]
    fn the_queue_is_bounded_and_drops_the_oldest() {
        let mut config = LinkConfig::new(Role::Participant, None, "p", 5);
        config.max_queued = 2;
        let mut link = Link::new(config);
        for t in 0..3 {
            let effects = link.report(
                Report::KeyPressed {
                    key: t.to_string(),
                    t_client_us: t,
                },
                t,
            );
            assert_eq!(effects.iter().any(|e| matches!(e, Effect::Warn(_))), t == 2);
        }
        assert_eq!(link.n_dropped(), 1);
        link.on_event(welcome(1, "r"), 10);
        let (event, t3) = pong(20, 0);
        let keys: Vec<String> = sent(&link.on_event(event, t3))
            .into_iter()
            .filter_map(|m| match m {
                ClientMessage::KeyPressed { key, .. } => Some(key.clone()),
                _ => None,
            })
            .collect();
        assert_eq!(keys, ["1", "2"]);
    }

    #[test]
    fn a_new_server_run_resets_the_clock_and_drops_old_reports() {
        let mut link = participant();
        link.on_event(welcome(1, "run-a"), 0);
        let (event, t3) = pong(0, 1_000);
        link.on_event(event, t3);
        assert!(link.estimate(t3).is_some());

        assert!(link.on_closed(0.5).is_some());
        link.report(
            Report::KeyPressed {
                key: "old".into(),
                t_client_us: 300,
            },
            300,
        );
        // Same run again: the estimate survives and the report goes out at once.
        let effects = link.on_event(welcome(2, "run-a"), 400);
        assert!(
            sent(&effects)
                .iter()
                .any(|m| matches!(m, ClientMessage::KeyPressed { .. }))
        );

        link.on_closed(0.5);
        link.report(
            Report::KeyPressed {
                key: "stale".into(),
                t_client_us: 500,
            },
            500,
        );
        let effects = link.on_event(welcome(3, "run-b"), 600);
        assert!(link.estimate(600).is_none());
        assert!(
            effects
                .iter()
                .any(|e| matches!(e, Effect::Note(n) if n.contains("1 unsent")))
        );
        let (event, t3) = pong(700, -9);
        assert!(
            !sent(&link.on_event(event, t3))
                .iter()
                .any(|m| matches!(m, ClientMessage::KeyPressed { .. }))
        );
    }

    #[test]
    fn reconnects_with_growing_backoff_that_resets_on_welcome() {
        let mut link = participant();
        let retries: Vec<Retry> = (0..3).map(|_| link.on_closed(0.5).unwrap()).collect();
        assert_eq!(
            retries.iter().map(|r| r.delay_ms).collect::<Vec<_>>(),
            [250, 500, 1_000]
        );
        assert_eq!(
            link.status(),
            &ConnectionStatus::Reconnecting {
                attempt: 3,
                delay_ms: 1_000
            }
        );
        link.on_retry_started();
        assert_eq!(
            link.status(),
            &ConnectionStatus::Reconnecting {
                attempt: 3,
                delay_ms: 0
            }
        );
        link.on_event(welcome(1, "r"), 0);
        let goodbye = ServerEvent::new(
            5,
            ServerMessage::Goodbye {
                reason: "restart".into(),
            },
        );
        assert!(link.on_event(goodbye, 10).contains(&Effect::Close));
        assert_eq!(
            link.on_closed(0.0),
            Some(Retry {
                attempt: 1,
                delay_ms: 200
            })
        );
        assert_eq!(
            link.status(),
            &ConnectionStatus::Reconnecting {
                attempt: 1,
                delay_ms: 200
            }
        );
        assert!(!link.is_joined());
    }

    #[test]
    fn unauthorized_fails_for_good() {
        let mut link = participant();
        let refused = ServerEvent::new(
            5,
            ServerMessage::Error {
                code: ErrorCode::Unauthorized,
                message: "wrong token".into(),
            },
        );
        let effects = link.on_event(refused, 0);
        assert!(effects.contains(&Effect::Close));
        assert_eq!(
            link.status(),
            &ConnectionStatus::Failed {
                reason: "wrong token".into()
            }
        );
        assert_eq!(link.on_closed(0.5), None);
        assert_eq!(link.status().dataset_value(), "failed");
    }

    #[test]
    fn renderer_info_is_repeated_after_every_welcome() {
        let mut link = participant();
        let info = |w| ClientMessage::RendererInfo {
            info: RendererInfo {
                backend: "webgl2".into(),
                adapter: "test".into(),
                width_px: w,
                height_px: 10,
                device_pixel_ratio: 1.0,
            },
        };
        assert!(link.send_on_every_join(info(1)).is_empty());
        assert!(link.send_on_every_join(info(2)).is_empty());
        assert_eq!(sent(&link.on_event(welcome(1, "r"), 0)), [&info(2)]);
        assert_eq!(link.send_on_every_join(info(3)), [Effect::Send(info(3))]);
        link.on_closed(0.5);
        assert_eq!(sent(&link.on_event(welcome(2, "r"), 0)), [&info(3)]);
    }

    #[test]
    fn garbage_frames_are_warned_about_and_ignored() {
        let mut link = participant();
        let effects = link.on_text("{\"v\":2,\"type\":\"launch\"}", 0);
        assert!(matches!(effects.as_slice(), [Effect::Warn(w)] if w.contains("launch")));
        let ok = serde_json::to_string(&welcome(9, "r")).unwrap();
        assert!(link.on_text(&ok, 0).contains(&Effect::StartClockPings));
    }
}
