//! The experimenter dashboard: connection and server clock, the session (stage and countdown,
//! proposal, decoders, goal, the participant's screen, live EEG) with its controls, every client
//! the server knows, the log, and the stimulus controls.

mod session;
mod traces;

use std::cell::{OnceCell, RefCell};
use std::rc::Rc;
use std::time::Duration;

use leptos::prelude::*;
use noir_protocol::stimulus::{FlickerMode, MiCue};
use noir_protocol::{
    ClientMessage, ClientSummary, ControlCommand, LogLevel, Role, ServerEvent, ServerMessage,
};

use crate::browser;
use crate::format::dashboard::{self, Traces};
use crate::format::{self, ClientRow};
use crate::link::LinkConfig;
use crate::route;
use crate::state::LogLines;
use crate::ws::WsClient;

/// How often the server-time readout refreshes.
const CLOCK_REFRESH: Duration = Duration::from_millis(100);

#[component]
pub fn ExperimenterPage() -> impl IntoView {
    let token = browser::window()
        .and_then(|w| w.location().hash().ok())
        .and_then(|hash| route::token_from_fragment(&hash));
    if token.is_none() {
        browser::warn("no #token=… in the URL; the server will refuse the dashboard");
    }

    let clients = RwSignal::new(Vec::<ClientSummary>::new());
    let log = RwSignal::new(LogLines::default());
    let log_ref = NodeRef::<leptos::html::Div>::new();
    let saw_dashboard = std::cell::Cell::new(false);
    let session_status = RwSignal::new(None::<noir_protocol::session::SessionStatus>);
    let mirror = RwSignal::new(None::<dashboard::Mirror>);
    let mirror_queue = StoredValue::new_local(dashboard::MirrorQueue::default());
    let traces = Rc::new(RefCell::new(Traces::default()));
    // The client is made from the handler, so the handler reaches it through this cell.
    let client_cell = Rc::new(OnceCell::<WsClient>::new());
    let on_event = {
        let traces = Rc::clone(&traces);
        let client_cell = Rc::clone(&client_cell);
        move |event: &ServerEvent| {
            let t = event.t_server_us;
            match &event.msg {
                ServerMessage::Dashboard { clients: latest } => {
                    clients.set(latest.clone());
                    if !saw_dashboard.replace(true) {
                        // The view updates in a microtask; a zero timeout runs after it (and, unlike
                        // requestAnimationFrame, also in a background tab).
                        set_timeout(|| browser::set_body_data("noirReady", "1"), Duration::ZERO);
                    }
                }
                ServerMessage::Log {
                    level,
                    text,
                    t_logged_us,
                } => push_log(log, log_ref, *t_logged_us, *level, text.clone()),
                ServerMessage::Error { code, message } => {
                    push_log(
                        log,
                        log_ref,
                        t,
                        LogLevel::Error,
                        format!("{code:?}: {message}"),
                    );
                }
                ServerMessage::Goodbye { reason } => {
                    push_log(
                        log,
                        log_ref,
                        t,
                        LogLevel::Warn,
                        format!("server said goodbye: {reason}"),
                    );
                }
                ServerMessage::Welcome {
                    client_id,
                    server_run_id,
                    ..
                } => push_log(
                    log,
                    log_ref,
                    t,
                    LogLevel::Info,
                    format!("joined as client {client_id} (server run {server_run_id})"),
                ),
                ServerMessage::SessionStatus { status } => {
                    let since_us = status.since_server_us;
                    session_status.set(Some((**status).clone()));
                    // Stamp when the change is on screen: the view updates in a microtask, a zero
                    // timeout runs after it. The e2e test reads this to measure the latency.
                    let client_cell = Rc::clone(&client_cell);
                    set_timeout(
                        move || {
                            let now = client_cell
                                .get()
                                .and_then(WsClient::estimate_now)
                                .map(|e| e.server_from_client_us(browser::now_us()));
                            browser::set_body_data("sessionSinceUs", &since_us.to_string());
                            if let Some(now) = now {
                                browser::set_body_data("sessionShownServerUs", &now.to_string());
                            }
                        },
                        Duration::ZERO,
                    );
                }
                ServerMessage::ScreenMirror {
                    seq,
                    screen,
                    at_server_us,
                    scene_image_url,
                    scene_object_ids,
                } => {
                    mirror_queue.update_value(|q| {
                        q.push(dashboard::Mirror {
                            seq: *seq,
                            screen: screen.clone(),
                            at_server_us: *at_server_us,
                            scene_image_url: scene_image_url.clone(),
                            scene_object_ids: scene_object_ids.clone(),
                        });
                    });
                    // An untimed screen shows at once; a timed one on a timer set for its time (the
                    // clock readout's 100 ms tick would make it up to that late).
                    let server_now = {
                        let client_cell = Rc::clone(&client_cell);
                        move || {
                            client_cell
                                .get()
                                .and_then(WsClient::estimate_now)
                                .map(|e| e.server_from_client_us(browser::now_us()))
                        }
                    };
                    let now = server_now();
                    show_due_mirror(mirror_queue, mirror, now);
                    if let (Some(at), Some(now)) = (*at_server_us, now) {
                        // A millisecond over, so the timer does not fire just before the time.
                        let wait_us = u64::try_from(at - now).unwrap_or(0) + 1_000;
                        set_timeout(
                            move || show_due_mirror(mirror_queue, mirror, server_now()),
                            Duration::from_micros(wait_us),
                        );
                    }
                }
                ServerMessage::EegPreview { preview } => traces.borrow_mut().push(preview),
                // Participant-only messages.
                ServerMessage::ClockPong { .. }
                | ServerMessage::ShowStatus { .. }
                | ServerMessage::SetStyle { .. }
                | ServerMessage::LoadScene { .. }
                | ServerMessage::ShowScreen { .. }
                | ServerMessage::MeasureRefresh { .. } => {}
            }
        }
    };
    let client = WsClient::connect(
        LinkConfig::new(
            Role::Experimenter,
            token,
            "experimenter dashboard",
            browser::clock_resolution_us(),
        ),
        on_event,
    );
    super::mirror_connection(&client);
    // Set once, just now: the cell cannot already hold a client.
    let _ = client_cell.set(client.clone());
    let send_control: session::SendControl = {
        let client = client.clone();
        StoredValue::new_local(Box::new(move |command: ControlCommand| {
            browser::log(&format!("control: {command:?}"));
            client.send(ClientMessage::Control { command });
        }))
    };

    let clock = client.clock();
    Effect::new(move |_| {
        if let Some(estimate) = clock.get() {
            browser::set_body_data("clockUncertaintyUs", &estimate.uncertainty_us.to_string());
        }
    });

    // Server time = performance.now() + offset, refreshed continuously.
    let now_server_us = RwSignal::new(None::<i64>);
    {
        let client = client.clone();
        set_interval(
            move || {
                let now = client
                    .estimate_now()
                    .map(|e| e.server_from_client_us(browser::now_us()));
                now_server_us.set(now);
                show_due_mirror(mirror_queue, mirror, now);
            },
            CLOCK_REFRESH,
        );
    }

    let status_text = RwSignal::new(String::new());
    let send_status = {
        let client = client.clone();
        move || {
            let text = status_text.get_untracked();
            browser::log(&format!("setting participant status to {text:?}"));
            client.send(ClientMessage::Control {
                command: ControlCommand::SetParticipantStatus { text },
            });
        }
    };
    let send_on_enter = send_status.clone();
    // The stimulus controls: each button sends one control command.
    let command = {
        let client = client.clone();
        move |command: ControlCommand| {
            let client = client.clone();
            move |_| {
                browser::log(&format!("control: {command:?}"));
                client.send(ClientMessage::Control {
                    command: command.clone(),
                });
            }
        }
    };
    let flicker = |mode| ControlCommand::StartFlicker {
        freqs_hz: vec![6.0, 7.5, 8.57, 10.0],
        mode,
        duration_s: 10.0,
    };

    let stop = command(ControlCommand::Stop);
    view! {
        <header class="bar">
            <h1>"NOIR experimenter"</h1>
            <super::ConnectionIndicator status=client.status() />
            <div id="server-time" title="server clock (performance.now() + estimated offset)">
                "server time "
                <span class="value">
                    {move || now_server_us.get().map_or_else(|| format::UNKNOWN.to_owned(), format::server_clock)}
                </span>
                " "
                <span class="uncertainty">
                    {move || clock.get().map(|e| format::plus_minus_ms(e.uncertainty_us)).unwrap_or_default()}
                </span>
            </div>
            // The emergency stop: in the header, which stays on screen however far the page
            // scrolls.
            <button id="stop" class="stop" title="stop every stimulus, the session and the robot" on:click=stop>
                "Stop"
            </button>
        </header>
        <main>
            {session::session_controls(session_status, send_control)}
            <div class="session-grid">
                {session::session_panel(session_status, now_server_us)}
                {session::mirror_panel(mirror, now_server_us)}
                {session::decoder_panel(session_status)}
                {traces::eeg_traces(Rc::clone(&traces), client.clone())}
            </div>
            <section class="control">
                <label for="status-text">"Participant status"</label>
                <input
                    id="status-text"
                    type="text"
                    placeholder="text for the participant's status line"
                    prop:value=move || status_text.get()
                    on:input=move |ev| status_text.set(event_target_value(&ev))
                    on:keydown=move |ev: leptos::ev::KeyboardEvent| {
                        if ev.key() == "Enter" {
                            send_on_enter();
                        }
                    }
                />
                <button id="send-status" on:click=move |_| send_status()>"Send status"</button>
            </section>
            <section class="control stimuli">
                <label>"Stimuli"</label>
                <button id="ack-photosensitivity" on:click=command(ControlCommand::AcknowledgePhotosensitivity)>
                    "Participant informed: allow flicker"
                </button>
                <button id="flicker-square" on:click=command(flicker(FlickerMode::Square))>"Flicker 10 s (square)"</button>
                <button id="flicker-sine" on:click=command(flicker(FlickerMode::Sine))>"Flicker 10 s (sine)"</button>
                <button id="mi-calibration" on:click=command(ControlCommand::RunMiCalibration {
                    classes: MiCue::ALL.to_vec(),
                    n_blocks: 4,
                    trials_per_class: 5,
                    seed: js_sys::Math::random().to_bits(),
                })>"MI calibration (4 × 5 per class)"</button>
                // The cursor's left vs right hand model.
                <button id="mi2-calibration" on:click=command(ControlCommand::RunMiCalibration {
                    classes: vec![MiCue::Left, MiCue::Right],
                    n_blocks: 4,
                    trials_per_class: 5,
                    seed: js_sys::Math::random().to_bits(),
                })>"MI 2-class calibration (4 × 5 per class)"</button>
                <button id="emg-calibration" on:click=command(ControlCommand::RunEmgCalibration)>"EMG calibration"</button>
                // The session's TRCA calibration: fitted and stored for the participant.
                <button id="ssvep-calibration" on:click=command(ControlCommand::CalibrateSsvep)>"Calibrate SSVEP"</button>
            </section>
            <section class="clients">
                <table id="clients">
                    <thead>
                        <tr>
                            <th>"id"</th>
                            <th>"role"</th>
                            <th>"name"</th>
                            <th>"state"</th>
                            <th>"clock offset"</th>
                            <th>"uncertainty"</th>
                            <th>"rtt"</th>
                            <th>"renderer"</th>
                            <th>"frames"</th>
                            <th>"hidden"</th>
                            <th>"last seen"</th>
                        </tr>
                    </thead>
                    <tbody>
                        {move || {
                            clients
                                .get()
                                .iter()
                                .map(|c| client_row(c, now_server_us))
                                .collect_view()
                        }}
                    </tbody>
                </table>
            </section>
            <section class="log">
                <h2>"Log"</h2>
                <div id="log" node_ref=log_ref>
                    <For
                        each=move || log.with(|l| l.lines().cloned().collect::<Vec<_>>())
                        key=|line| line.id
                        children=move |line| {
                            let level = format::log_level_name(line.level);
                            view! {
                                <div class=format!("line {level}") data-level=level>
                                    <span class="t">{format::server_clock(line.t_server_us)}</span>
                                    " "
                                    <span class="text">{line.text}</span>
                                </div>
                            }
                        }
                    />
                </div>
            </section>
        </main>
    }
}

/// Show the mirrored screen due at `now_server_us`, if it changed.
fn show_due_mirror(
    queue: StoredValue<dashboard::MirrorQueue, LocalStorage>,
    mirror: RwSignal<Option<dashboard::Mirror>>,
    now_server_us: Option<i64>,
) {
    let shown = queue
        .try_update_value(|q| q.advance(now_server_us).then(|| q.shown().cloned()))
        .flatten();
    if let Some(shown) = shown {
        let seq = shown.as_ref().map(|m| m.seq);
        mirror.set(shown);
        // When the page put it up (the view follows in a microtask), for the e2e lateness check.
        if let (Some(seq), Some(now)) = (seq, now_server_us) {
            set_timeout(
                move || {
                    browser::set_body_data("mirrorSeq", &seq.to_string());
                    browser::set_body_data("mirrorShownServerUs", &now.to_string());
                },
                Duration::ZERO,
            );
        }
    }
}

fn client_row(c: &ClientSummary, now_server_us: RwSignal<Option<i64>>) -> impl IntoView + use<> {
    let row = ClientRow::new(c);
    let client_id = row.client_id.clone();
    let last_seen_us = c.last_seen_us;
    let connected = c.state == noir_protocol::ConnectionState::Connected;
    view! {
        <tr
            class="client"
            data-client-id=client_id
            data-role=row.role
            data-state=row.state
            data-offset-us=row.offset_us
            data-uncertainty-us=row.uncertainty_us
            data-rtt-us=row.rtt_us
        >
            <td class="id">{row.client_id}</td>
            <td class="role">{row.role}</td>
            <td class="name">{row.name}</td>
            <td class=if connected { "state ok" } else { "state gone" }>{row.state}</td>
            <td class="num">{row.offset}</td>
            <td class="num">{row.uncertainty}</td>
            <td class="num">{row.rtt}</td>
            <td>{row.backend}</td>
            <td class="num">{row.frames}</td>
            <td>{row.hidden}</td>
            <td class="num">
                {move || match now_server_us.get() {
                    Some(now) => format::ago(now, last_seen_us),
                    None => format::server_clock(last_seen_us),
                }}
            </td>
        </tr>
    }
}

/// Append a log line, keeping the pane scrolled to the bottom if it was there.
fn push_log(
    log: RwSignal<LogLines>,
    log_ref: NodeRef<leptos::html::Div>,
    t_server_us: i64,
    level: LogLevel,
    text: String,
) {
    let pinned = log_ref
        .get_untracked()
        .is_none_or(|pane| pane.scroll_height() - pane.scroll_top() - pane.client_height() < 8);
    log.update(|l| l.push(t_server_us, level, text));
    if pinned {
        request_animation_frame(move || {
            if let Some(pane) = log_ref.get_untracked() {
                pane.set_scroll_top(pane.scroll_height());
            }
        });
    }
}
