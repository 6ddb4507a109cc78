//! The one typed websocket client. Pages talk to the server only through [`WsClient`]: they get
//! server events through a callback and the connection state and clock estimate as signals, and
//! hand it typed messages and [`Report`]s. The protocol logic lives in [`Link`]; this module only
//! carries out its [`Effect`]s with timers and a socket.
//!
//! The `WebSocket` itself lives in a small worker (`ws_worker.js`) that stamps each server frame
//! with its arrival time on the page's clock. On the main thread a pong can wait a whole frame
//! behind drawing or a GPU readback, and that wait would count as network round trip: with the
//! socket in the worker, clock sync is as good while the stimulus renders as when it is idle.

use std::cell::{Cell, RefCell};
use std::rc::Rc;
use std::time::Duration;

use leptos::prelude::{
    GetUntracked, ReadSignal, RwSignal, Set, TimeoutHandle, set_timeout_with_handle,
};
use noir_protocol::clock::ClockEstimate;
use noir_protocol::{ClientEnvelope, ClientId, ClientMessage, ServerEvent};
use wasm_bindgen::closure::Closure;
use wasm_bindgen::{JsCast, JsValue};
use web_sys::{Blob, BlobPropertyBag, MessageEvent, Url, Worker};

use crate::browser;
use crate::link::{Effect, Link, LinkConfig, Report};
use crate::route;
use crate::state::ConnectionStatus;

/// A connection to the NOIR server that reconnects by itself. Cheap to clone.
#[derive(Clone)]
pub struct WsClient {
    inner: Rc<Inner>,
}

impl std::fmt::Debug for WsClient {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WsClient")
            .field("url", &self.inner.url)
            .finish_non_exhaustive()
    }
}

struct Inner {
    url: String,
    link: RefCell<Link>,
    /// Runs the socket; `None` if it could not be started (the status then says why).
    worker: Option<Worker>,
    /// The worker's `message` and `error` handlers, kept alive with it.
    _worker_listeners: RefCell<Vec<WorkerListener>>,
    /// Id of the current socket; worker events about earlier ones are ignored.
    socket_id: Cell<u64>,
    socket_open: Cell<bool>,
    ping_timer: RefCell<Option<TimeoutHandle>>,
    retry_timer: RefCell<Option<TimeoutHandle>>,
    status: RwSignal<ConnectionStatus>,
    clock: RwSignal<Option<ClockEstimate>>,
    on_event: Box<dyn Fn(&ServerEvent)>,
}

type WorkerListener = Closure<dyn FnMut(web_sys::Event)>;

/// The worker script, started from a Blob so the bundle needs no extra file.
const WORKER_JS: &str = include_str!("ws_worker.js");

fn spawn_worker() -> Result<Worker, JsValue> {
    let options = BlobPropertyBag::new();
    options.set_type("text/javascript");
    let parts = js_sys::Array::of1(&JsValue::from_str(WORKER_JS));
    let blob = Blob::new_with_str_sequence_and_options(&parts, &options)?;
    // One small Blob per page; not revoked, as the worker may still be fetching it.
    let url = Url::create_object_url_with_blob(&blob)?;
    Worker::new(&url)
}

impl WsClient {
    /// Connect to `/ws` on the page's own host; `on_event` receives every server event the page
    /// should see (welcome, show_status, dashboard, log, error, goodbye), in order.
    pub fn connect(config: LinkConfig, on_event: impl Fn(&ServerEvent) + 'static) -> WsClient {
        let url = browser::window()
            .map(|w| {
                let location = w.location();
                let protocol = location.protocol().unwrap_or_default();
                let host = location.host().unwrap_or_default();
                route::ws_url(&protocol, &host)
            })
            .unwrap_or_default();
        let mut link = Link::new(config);
        let worker = match spawn_worker() {
            Ok(worker) => Some(worker),
            Err(e) => {
                let reason = format!("cannot start the socket worker: {}", browser::describe(&e));
                browser::error(&reason);
                link.on_fatal(reason);
                None
            }
        };
        let inner = Rc::new(Inner {
            url,
            status: RwSignal::new(link.status().clone()),
            clock: RwSignal::new(None),
            link: RefCell::new(link),
            worker,
            _worker_listeners: RefCell::new(Vec::new()),
            socket_id: Cell::new(0),
            socket_open: Cell::new(false),
            ping_timer: RefCell::new(None),
            retry_timer: RefCell::new(None),
            on_event: Box::new(on_event),
        });
        if let Some(worker) = &inner.worker {
            let weak = Rc::downgrade(&inner);
            let on_message = WorkerListener::new(move |ev: web_sys::Event| {
                if let (Some(inner), Some(ev)) = (weak.upgrade(), ev.dyn_ref::<MessageEvent>()) {
                    on_worker_event(&inner, &ev.data());
                }
            });
            let weak = Rc::downgrade(&inner);
            let on_error = WorkerListener::new(move |ev: web_sys::Event| {
                // The script did not load or threw (e.g. a policy forbids blob: workers).
                ev.prevent_default();
                if let Some(inner) = weak.upgrade() {
                    let reason = "the socket worker failed to start".to_owned();
                    browser::error(&reason);
                    inner.link.borrow_mut().on_fatal(reason);
                    sync_status(&inner);
                }
            });
            worker.set_onmessage(Some(on_message.as_ref().unchecked_ref()));
            worker.set_onerror(Some(on_error.as_ref().unchecked_ref()));
            inner
                ._worker_listeners
                .borrow_mut()
                .extend([on_message, on_error]);
            open_socket(&inner);
        }
        WsClient { inner }
    }

    /// The connection state, for indicators.
    pub fn status(&self) -> ReadSignal<ConnectionStatus> {
        self.inner.status.read_only()
    }

    /// The latest clock estimate, updated on every clock pong.
    pub fn clock(&self) -> ReadSignal<Option<ClockEstimate>> {
        self.inner.clock.read_only()
    }

    /// The best estimate right now (its uncertainty grows with the age of its sample).
    pub fn estimate_now(&self) -> Option<ClockEstimate> {
        self.inner.link.borrow().estimate(browser::now_us())
    }

    /// The client id of the latest welcome.
    pub fn client_id(&self) -> Option<ClientId> {
        self.inner.link.borrow().client_id()
    }

    /// Report an observation made at a client-clock time; sent once it can be stamped.
    pub fn report(&self, report: Report) {
        let effects = self
            .inner
            .link
            .borrow_mut()
            .report(report, browser::now_us());
        apply(&self.inner, effects);
    }

    /// Send a message once joined.
    pub fn send(&self, msg: ClientMessage) {
        let effects = self.inner.link.borrow_mut().send(msg, browser::now_us());
        apply(&self.inner, effects);
    }

    /// Send a message now if joined and again after every reconnect (one per message kind).
    pub fn send_on_every_join(&self, msg: ClientMessage) {
        let effects = self.inner.link.borrow_mut().send_on_every_join(msg);
        apply(&self.inner, effects);
    }
}

fn open_socket(inner: &Rc<Inner>) {
    let Some(worker) = &inner.worker else {
        return;
    };
    let id = inner.socket_id.get() + 1;
    inner.socket_id.set(id);
    inner.socket_open.set(false);
    let time_origin_ms = browser::window()
        .and_then(|w| w.performance())
        .map_or(0.0, |p| p.time_origin());
    browser::log(&format!("connecting to {}", inner.url));
    let posted = post(
        worker,
        &[
            ("op", "open".into()),
            ("id", (id as f64).into()),
            ("url", inner.url.as_str().into()),
            ("timeOriginMs", time_origin_ms.into()),
        ],
    );
    if let Err(e) = posted {
        browser::warn(&format!(
            "cannot reach the socket worker: {}",
            browser::describe(&e)
        ));
        on_closed(inner, id, "socket worker unreachable");
    }
}

/// Post `{key: value, ...}` to the worker.
fn post(worker: &Worker, fields: &[(&str, JsValue)]) -> Result<(), JsValue> {
    let message = js_sys::Object::new();
    for (key, value) in fields {
        js_sys::Reflect::set(&message, &JsValue::from_str(key), value)?;
    }
    worker.post_message(&message)
}

fn field(message: &JsValue, key: &str) -> JsValue {
    js_sys::Reflect::get(message, &JsValue::from_str(key)).unwrap_or(JsValue::UNDEFINED)
}

/// One event from the socket worker (see `ws_worker.js`).
fn on_worker_event(inner: &Rc<Inner>, message: &JsValue) {
    let id = field(message, "id").as_f64().unwrap_or(-1.0);
    if id != inner.socket_id.get() as f64 {
        return; // about a socket we already replaced
    }
    let id = inner.socket_id.get();
    match field(message, "ev").as_string().as_deref() {
        Some("open") => {
            inner.socket_open.set(true);
            let effects = inner.link.borrow_mut().on_open();
            apply(inner, effects);
        }
        Some("message") => {
            let t_rx_us = field(message, "tUs")
                .as_f64()
                .map_or_else(browser::now_us, |t| t.round() as i64);
            let text = field(message, "text").as_string().unwrap_or_default();
            let effects = inner.link.borrow_mut().on_text(&text, t_rx_us);
            apply(inner, effects);
        }
        Some("close") => {
            inner.socket_open.set(false);
            let code = field(message, "code").as_f64().unwrap_or(0.0);
            let reason = field(message, "reason").as_string().unwrap_or_default();
            let why = if reason.is_empty() {
                format!("closed (code {code})")
            } else {
                format!("closed (code {code}: {reason})")
            };
            on_closed(inner, id, &why);
        }
        // A close event always follows an error; the reconnect is handled there.
        Some("error") => browser::warn("websocket error"),
        Some("binary") => browser::warn("ignoring a binary frame from the server"),
        other => browser::warn(&format!("unexpected socket worker event {other:?}")),
    }
}

fn on_closed(inner: &Rc<Inner>, id: u64, why: &str) {
    if inner.socket_id.get() != id {
        return;
    }
    if let Some(timer) = inner.ping_timer.take() {
        timer.clear();
    }
    let retry = inner.link.borrow_mut().on_closed(browser::unit_random());
    sync_status(inner);
    let Some(retry) = retry else {
        browser::warn(&format!("connection {why}; not reconnecting"));
        return;
    };
    browser::log(&format!(
        "connection {why}; reconnect attempt {} in {} ms",
        retry.attempt, retry.delay_ms
    ));
    let weak = Rc::downgrade(inner);
    let timer = set_timeout_with_handle(
        move || {
            if let Some(inner) = weak.upgrade() {
                inner.retry_timer.take();
                inner.link.borrow_mut().on_retry_started();
                sync_status(&inner);
                open_socket(&inner);
            }
        },
        Duration::from_millis(u64::from(retry.delay_ms)),
    );
    match timer {
        Ok(handle) => {
            if let Some(old) = inner.retry_timer.replace(Some(handle)) {
                old.clear();
            }
        }
        Err(e) => browser::error(&format!(
            "cannot schedule a reconnect: {}",
            browser::describe(&e)
        )),
    }
}

/// Carry out what the link asked for, in order.
fn apply(inner: &Rc<Inner>, effects: Vec<Effect>) {
    for effect in effects {
        match effect {
            Effect::Send(msg) => send_now(inner, &msg),
            Effect::StartClockPings => start_pings(inner),
            Effect::Close => {
                if let Some(worker) = &inner.worker {
                    let id = (inner.socket_id.get() as f64).into();
                    if let Err(e) = post(worker, &[("op", "close".into()), ("id", id)]) {
                        browser::warn(&format!("close failed: {}", browser::describe(&e)));
                    }
                }
            }
            Effect::Deliver(event) => (inner.on_event)(&event),
            Effect::Clock(estimate) => inner.clock.set(Some(estimate)),
            Effect::Note(text) => browser::log(&text),
            Effect::Warn(text) => browser::warn(&text),
        }
    }
    sync_status(inner);
}

fn send_now(inner: &Inner, msg: &ClientMessage) {
    let (Some(worker), true) = (&inner.worker, inner.socket_open.get()) else {
        browser::warn(&format!("socket not open; {} not sent", msg.kind()));
        return;
    };
    let text = match serde_json::to_string(&ClientEnvelope::new(msg.clone())) {
        Ok(text) => text,
        Err(e) => {
            browser::error(&format!("cannot encode {}: {e}", msg.kind()));
            return;
        }
    };
    let id = (inner.socket_id.get() as f64).into();
    if let Err(e) = post(
        worker,
        &[("op", "send".into()), ("id", id), ("text", text.into())],
    ) {
        browser::warn(&format!(
            "sending {} failed: {}",
            msg.kind(),
            browser::describe(&e)
        ));
    }
}

/// Send a ping now and keep pinging at the cadence the link asks for, until it stops joining.
fn start_pings(inner: &Rc<Inner>) {
    if let Some(timer) = inner.ping_timer.take() {
        timer.clear();
    }
    ping_tick(inner);
}

fn ping_tick(inner: &Rc<Inner>) {
    let next = inner.link.borrow_mut().next_ping(browser::now_us());
    let Some((ping, delay_ms)) = next else {
        return;
    };
    send_now(inner, &ping);
    let weak = Rc::downgrade(inner);
    let timer = set_timeout_with_handle(
        move || {
            if let Some(inner) = weak.upgrade() {
                inner.ping_timer.take();
                ping_tick(&inner);
            }
        },
        Duration::from_millis(u64::from(delay_ms)),
    );
    match timer {
        Ok(handle) => *inner.ping_timer.borrow_mut() = Some(handle),
        Err(e) => browser::error(&format!(
            "cannot schedule a clock ping: {}",
            browser::describe(&e)
        )),
    }
}

fn sync_status(inner: &Inner) {
    let status = inner.link.borrow().status().clone();
    if inner.status.get_untracked() != status {
        inner.status.set(status);
    }
}
