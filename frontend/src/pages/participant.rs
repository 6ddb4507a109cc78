//! The participant page: a full-window stimulus canvas redrawn on every animation frame, a status
//! line, a connection indicator. Reports frames, acks, key presses and visibility, all stamped in
//! server time by the websocket client.

use std::cell::{Cell, RefCell};
use std::rc::Rc;
use std::time::Duration;

use leptos::prelude::*;
use noir_protocol::{ClientMessage, RendererInfo, Role, ServerEvent, ServerMessage};
use wasm_bindgen::JsCast;
use wasm_bindgen::closure::Closure;
use web_sys::{HtmlCanvasElement, HtmlElement};

use crate::browser;
use crate::frames::FrameTracker;
use crate::link::{LinkConfig, Report};
use crate::render::scene::Scene;
use crate::render::{FrameOutcome, Renderer};
use crate::ws::WsClient;

/// How often frame statistics go to the server.
const FRAME_REPORT_PERIOD: Duration = Duration::from_secs(1);
/// `body.dataset.framesRendered` is refreshed every this many frames (and on each report).
const FRAMES_DATASET_EVERY: u64 = 10;
/// Render errors logged before going quiet.
const MAX_LOGGED_RENDER_ERRORS: u32 = 5;

/// Everything the frame loop and the page's callbacks share.
struct Stage {
    client: WsClient,
    /// The latest `show_status` not yet put on screen (the socket callback parks it here).
    pending_status: Rc<RefCell<Option<(u32, String)>>>,
    /// Seq of the status put on screen in the previous frame, acked at the next frame.
    ack_due: Cell<Option<u32>>,
    status_line: RefCell<Option<HtmlElement>>,
    frames: RefCell<FrameTracker>,
    scene: Scene,
    first_frame: RwSignal<bool>,
    /// The renderer as it is now, and as the server last heard of it.
    renderer_info: RefCell<Option<RendererInfo>>,
    renderer_info_sent: RefCell<Option<RendererInfo>>,
    n_render_errors: Cell<u32>,
    /// Renderers replaced after a lost device.
    n_recoveries: Cell<u32>,
}

#[component]
pub fn ParticipantPage() -> impl IntoView {
    let welcomed = RwSignal::new(false);
    let first_frame = RwSignal::new(false);
    let pending_status: Rc<RefCell<Option<(u32, String)>>> = Rc::default();

    let on_event = {
        let pending_status = pending_status.clone();
        move |event: &ServerEvent| match &event.msg {
            ServerMessage::Welcome { .. } => welcomed.set(true),
            ServerMessage::ShowStatus { seq, text } => {
                *pending_status.borrow_mut() = Some((*seq, text.clone()));
            }
            _ => {}
        }
    };
    let client = WsClient::connect(
        LinkConfig::new(
            Role::Participant,
            None,
            "participant page",
            browser::clock_resolution_us(),
        ),
        on_event,
    );
    super::mirror_connection(&client);

    let stage = Rc::new(Stage {
        client: client.clone(),
        pending_status,
        ack_due: Cell::new(None),
        status_line: RefCell::new(None),
        frames: RefCell::new(FrameTracker::new()),
        scene: Scene::default(),
        first_frame,
        renderer_info: RefCell::new(None),
        renderer_info_sent: RefCell::new(None),
        n_render_errors: Cell::new(0),
        n_recoveries: Cell::new(0),
    });
    Effect::new(move |_| {
        if welcomed.get() && first_frame.get() {
            browser::set_body_data("noirReady", "1");
        }
    });

    listen_for_input(&client);
    start_frame_reports(stage.clone());

    let canvas_ref = NodeRef::<leptos::html::Canvas>::new();
    let status_ref = NodeRef::<leptos::html::Div>::new();
    {
        let stage = stage.clone();
        Effect::new(move |started: Option<bool>| {
            if started == Some(true) {
                return true;
            }
            let (Some(canvas), Some(status)) = (canvas_ref.get(), status_ref.get()) else {
                return false;
            };
            *stage.status_line.borrow_mut() = Some(status.unchecked_into());
            leptos::task::spawn_local(start_rendering(stage.clone(), canvas));
            true
        });
    }

    view! {
        <canvas id="stimulus" node_ref=canvas_ref></canvas>
        <div id="status" node_ref=status_ref></div>
        <super::ConnectionIndicator status=client.status() />
    }
}

impl Stage {
    /// One animation frame at `t_us` (the rAF timestamp, client clock).
    fn on_frame(&self, renderer: &mut Renderer, t_us: i64) {
        // Text set in the previous callback was painted in that frame, which reached the screen
        // at about this frame's timestamp: ack it now, with this time.
        if let Some(seq) = self.ack_due.take() {
            self.client.report(Report::Ack {
                seq,
                t_shown_client_us: t_us,
            });
        }
        // Set the text here, not from the socket callback, so we know the frame that shows it.
        if let Some((seq, text)) = self.pending_status.borrow_mut().take() {
            if let Some(line) = self.status_line.borrow().as_ref() {
                line.set_text_content(Some(&text));
            }
            self.ack_due.set(Some(seq));
        }

        let rect = renderer.canvas().get_bounding_client_rect();
        let dpr = browser::window().map_or(1.0, |w| w.device_pixel_ratio());
        renderer.fit(rect.width(), rect.height(), dpr);
        self.note_renderer(renderer);

        match renderer.render(&self.scene) {
            Ok(FrameOutcome::Presented) => {
                let index = self.frames.borrow_mut().push(t_us);
                let n_rendered = index + 1;
                if index == 0 {
                    self.first_frame.set(true);
                    browser::log("first frame rendered");
                }
                if n_rendered % FRAMES_DATASET_EVERY == 1 {
                    browser::set_body_data("framesRendered", &n_rendered.to_string());
                }
            }
            Ok(FrameOutcome::Skipped) => {}
            Err(e) => {
                let n = self.n_render_errors.get() + 1;
                self.n_render_errors.set(n);
                if n <= MAX_LOGGED_RENDER_ERRORS {
                    browser::error(&format!("frame not rendered: {e}"));
                }
            }
        }
    }

    /// Keep the renderer info current (sent on change, at most once per report period).
    fn note_renderer(&self, renderer: &Renderer) {
        let (width_px, height_px) = renderer.size_px();
        let info = RendererInfo {
            backend: renderer.backend().name().to_owned(),
            adapter: renderer.adapter_name().to_owned(),
            width_px,
            height_px,
            device_pixel_ratio: renderer.device_pixel_ratio(),
        };
        let mut current = self.renderer_info.borrow_mut();
        if current.as_ref() != Some(&info) {
            *current = Some(info);
        }
    }
}

async fn start_rendering(stage: Rc<Stage>, canvas: HtmlCanvasElement) {
    let mut renderer = match Renderer::new(canvas).await {
        Ok(renderer) => renderer,
        Err(e) => {
            browser::error(&format!("cannot start the renderer: {e}"));
            if let Some(line) = stage.status_line.borrow().as_ref() {
                line.set_text_content(Some(&format!("Graphics unavailable: {e}")));
            }
            return;
        }
    };
    adopt_renderer(&stage, &mut renderer);
    run_frame_loop(stage, renderer);
}

/// Announce a (new) renderer: DOM hook, size to its canvas, and tell the server.
fn adopt_renderer(stage: &Stage, renderer: &mut Renderer) {
    browser::set_body_data("backend", renderer.backend().name());
    let rect = renderer.canvas().get_bounding_client_rect();
    let dpr = browser::window().map_or(1.0, |w| w.device_pixel_ratio());
    renderer.fit(rect.width(), rect.height(), dpr);
    stage.note_renderer(renderer);
    send_renderer_info(stage);
}

/// Send the renderer info if it changed since last sent (and again after every reconnect).
fn send_renderer_info(stage: &Stage) {
    let Some(info) = stage.renderer_info.borrow().clone() else {
        return;
    };
    if stage.renderer_info_sent.borrow().as_ref() != Some(&info) {
        *stage.renderer_info_sent.borrow_mut() = Some(info.clone());
        stage
            .client
            .send_on_every_join(ClientMessage::RendererInfo { info });
    }
}

/// requestAnimationFrame forever, drawing every frame. A renderer whose device is lost is
/// replaced by a WebGL2 one on a fresh canvas (frames are skipped meanwhile).
fn run_frame_loop(stage: Rc<Stage>, renderer: Renderer) {
    type FrameCallback = Closure<dyn FnMut(f64)>;
    let slot: Rc<RefCell<Option<FrameCallback>>> = Rc::new(RefCell::new(None));
    let renderer = Rc::new(RefCell::new(Some(renderer)));
    let next = slot.clone();
    let callback = Closure::<dyn FnMut(f64)>::new(move |t_ms: f64| {
        let lost = renderer.borrow().as_ref().and_then(Renderer::device_lost);
        if let Some(why) = lost {
            if let Some(old) = renderer.borrow_mut().take() {
                leptos::task::spawn_local(recover(stage.clone(), renderer.clone(), old, why));
            }
        } else if let Some(current) = renderer.borrow_mut().as_mut() {
            stage.on_frame(current, browser::ms_to_us(t_ms));
        }
        if let Some(callback) = next.borrow().as_ref() {
            request_frame(callback);
        }
    });
    request_frame(&callback);
    // The loop lives as long as the page: the closure owns the stage and holds itself.
    *slot.borrow_mut() = Some(callback);
}

/// Most device losses one page recovers from before it gives up and says so.
const MAX_RECOVERIES: u32 = 3;

async fn recover(
    stage: Rc<Stage>,
    slot: Rc<RefCell<Option<Renderer>>>,
    old: Renderer,
    why: String,
) {
    browser::set_body_data("gpuDeviceLost", &format!("{}: {why}", old.backend().name()));
    let n = stage.n_recoveries.get() + 1;
    stage.n_recoveries.set(n);
    if n > MAX_RECOVERIES {
        browser::error(&format!(
            "graphics device lost {n} times; not drawing any more"
        ));
        if let Some(line) = stage.status_line.borrow().as_ref() {
            line.set_text_content(Some("Graphics lost: reload the page"));
        }
        return;
    }
    browser::warn(&format!(
        "{} device lost ({why}); continuing on WebGL2",
        old.backend().name()
    ));
    match old.replace_with_webgl2().await {
        Ok(mut renderer) => {
            adopt_renderer(&stage, &mut renderer);
            *slot.borrow_mut() = Some(renderer);
        }
        Err(e) => {
            browser::error(&format!("cannot restart the renderer: {e}"));
            if let Some(line) = stage.status_line.borrow().as_ref() {
                line.set_text_content(Some(&format!("Graphics unavailable: {e}")));
            }
        }
    }
}

fn request_frame(callback: &Closure<dyn FnMut(f64)>) {
    let requested =
        browser::window().map(|w| w.request_animation_frame(callback.as_ref().unchecked_ref()));
    if let Some(Err(e)) = requested {
        browser::error(&format!(
            "requestAnimationFrame failed: {}",
            browser::describe(&e)
        ));
    }
}

/// Every second: frame statistics since the last report, the frame counter hook, renderer info.
fn start_frame_reports(stage: Rc<Stage>) {
    set_interval(
        move || {
            let period = stage.frames.borrow_mut().take_period();
            if let Some(period) = period {
                stage.client.report(Report::Frames(period));
            }
            let n_rendered = stage.frames.borrow().n_frames_total();
            browser::set_body_data("framesRendered", &n_rendered.to_string());
            send_renderer_info(&stage);
        },
        FRAME_REPORT_PERIOD,
    );
}

/// Key presses and visibility changes, reported with the event's own timestamp.
fn listen_for_input(client: &WsClient) {
    let Some(window) = browser::window() else {
        return;
    };
    let Some(document) = window.document() else {
        return;
    };
    {
        let client = client.clone();
        let document_for_listener = document.clone();
        browser::listen(&document, "visibilitychange", move |event| {
            let hidden = document_for_listener.hidden();
            browser::log(if hidden {
                "page hidden"
            } else {
                "page visible"
            });
            client.report(Report::VisibilityChanged {
                hidden,
                t_client_us: browser::ms_to_us(event.time_stamp()),
            });
        });
    }
    if document.hidden() {
        client.report(Report::VisibilityChanged {
            hidden: true,
            t_client_us: browser::now_us(),
        });
    }
    let client = client.clone();
    browser::listen(&window, "keydown", move |event| {
        let Some(event) = event.dyn_ref::<web_sys::KeyboardEvent>() else {
            return;
        };
        if event.repeat() {
            return;
        }
        client.report(Report::KeyPressed {
            key: event.key(),
            t_client_us: browser::ms_to_us(event.time_stamp()),
        });
    });
}
