//! The participant page: a full-window stimulus canvas redrawn on every animation frame, a text
//! layer for cues and prompts, a status line, a connection indicator.
//!
//! Every frame: estimate when it will be presented (the rAF time plus one refresh), let the
//! [`Presenter`] switch to any screen due by then and compute flicker intensities, draw, and log
//! the frame. Screen onsets (`screen_shown`), the batched frame log, refresh measurements, key
//! presses and visibility go to the server stamped in server time. With
//! `?pattern=flicker&...` the page is the photodiode test pattern instead (see [`pattern`]).

mod pattern;

use std::cell::{Cell, RefCell};
use std::rc::Rc;
use std::time::Duration;

use leptos::prelude::*;
use noir_protocol::stimulus::{FlickerMode, Screen, StimulusStyle};
use noir_protocol::{ClientMessage, RendererInfo, Role, SceneInfo, ServerEvent, ServerMessage};
use wasm_bindgen::JsCast;
use wasm_bindgen::closure::Closure;
use web_sys::{HtmlCanvasElement, HtmlElement};

use crate::browser;
use crate::frames::FrameTracker;
use crate::link::{ClientFrame, LinkConfig, Report};
use crate::present::{PATTERN_SCENE_ID, Presenter};
use crate::render::scene::{CursorOverlay, Layer, MAX_TARGETS, Scene, Srgb};
use crate::render::{FrameOutcome, Renderer};
use crate::route::{self, PatternSpec};
use crate::ws::WsClient;

/// How often frame statistics go to the server.
const FRAME_REPORT_PERIOD: Duration = Duration::from_secs(1);
/// How often the frame log is flushed to the server.
const FRAME_LOG_PERIOD: Duration = Duration::from_millis(250);
/// Frame-log entries held between flushes (4 s at 240 Hz); more are dropped and counted.
const FRAME_LOG_CAPACITY: usize = 1024;
/// `body.dataset.framesRendered` is refreshed every this many frames (and on each report).
const FRAMES_DATASET_EVERY: u64 = 10;
/// Render errors logged before going quiet.
const MAX_LOGGED_RENDER_ERRORS: u32 = 5;
/// Refresh assumed until the page has measured its own (60 Hz).
const DEFAULT_PERIOD_US: f64 = 1e6 / 60.0;
/// The page measures its refresh on its own over this long after start.
const STARTUP_REFRESH_MS: u32 = 1000;
/// Frame CPU times kept for the dataset statistics.
const CPU_WINDOW: usize = 600;

/// One frame waiting to go to the server: its intensities live in `FrameLog::intensities`.
#[derive(Debug, Clone, Copy)]
struct LogEntry {
    screen_seq: u32,
    index: u64,
    t_present_client_us: i64,
    n_missed_before: u32,
    n_targets: usize,
}

/// Frames since the last flush, in preallocated storage (no allocation per frame).
struct FrameLog {
    entries: Vec<LogEntry>,
    intensities: Vec<f32>,
    n_overflow: u64,
}

/// An ongoing refresh measurement: answer to `measure_refresh` (`seq`) or the page's own.
struct RefreshProbe {
    seq: Option<u32>,
    until_client_us: Option<i64>,
    duration_us: i64,
    stamps_us: Vec<f64>,
}

/// The scene the server asked for, once its image is decoded and its masks painted.
struct DecodedScene {
    scene_id: u64,
    bitmap: web_sys::ImageBitmap,
    labels: Vec<u8>,
    width_px: u32,
    height_px: u32,
}

/// Everything the frame loop and the page's callbacks share.
struct Stage {
    client: WsClient,
    presenter: RefCell<Presenter>,
    style: Cell<StimulusStyle>,
    /// Decoded but not yet uploaded to the GPU.
    pending_scene: RefCell<Option<DecodedScene>>,
    /// On the GPU: scene id and image size.
    scene: Cell<Option<(u64, u32, u32)>>,
    /// The latest `show_status` not yet put on screen (the socket callback parks it here).
    pending_status: RefCell<Option<(u32, String)>>,
    /// Seq of the status put on screen in the previous frame, acked at the next frame.
    ack_due: Cell<Option<u32>>,
    status_line: RefCell<Option<HtmlElement>>,
    text_layer: RefCell<Option<HtmlElement>>,
    frames: RefCell<FrameTracker>,
    last_frame_us: Cell<Option<i64>>,
    log: RefCell<FrameLog>,
    refresh: RefCell<Option<RefreshProbe>>,
    /// The latest measured period, µs.
    period_us: Cell<f64>,
    pattern: RefCell<Option<pattern::PatternRun>>,
    cpu_us: RefCell<Vec<f64>>,
    cpu_next: Cell<usize>,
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
    let pattern_spec = browser::window()
        .and_then(|w| w.location().search().ok())
        .and_then(|q| PatternSpec::from_query(&q));
    let stage_slot: Rc<RefCell<Option<Rc<Stage>>>> = Rc::default();

    let on_event = {
        let stage_slot = stage_slot.clone();
        move |event: &ServerEvent| {
            if matches!(event.msg, ServerMessage::Welcome { .. }) {
                welcomed.set(true);
            }
            if let Some(stage) = stage_slot.borrow().as_ref() {
                stage.on_event(event);
            }
        }
    };
    let name = if pattern_spec.is_some() {
        "participant page (test pattern)"
    } else {
        "participant page"
    };
    // The pairing code of the participant URL: without it the server refuses this page.
    let pair = browser::window()
        .and_then(|w| w.location().hash().ok())
        .and_then(|hash| route::pair_from_fragment(&hash));
    if pair.is_none() {
        browser::warn("no #pair=… in the URL; the server refuses an unpaired participant page");
    }
    let client = WsClient::connect(
        LinkConfig::new(
            Role::Participant,
            pair,
            name,
            browser::clock_resolution_us(),
        ),
        on_event,
    );
    super::mirror_connection(&client);

    let initial = match &pattern_spec {
        Some(_) => Screen::Blank,
        None => Screen::Fixation,
    };
    let stage = Rc::new(Stage {
        client: client.clone(),
        presenter: RefCell::new(Presenter::new(initial)),
        style: Cell::new(StimulusStyle::default()),
        pending_scene: RefCell::new(None),
        scene: Cell::new(None),
        pending_status: RefCell::new(None),
        ack_due: Cell::new(None),
        status_line: RefCell::new(None),
        text_layer: RefCell::new(None),
        frames: RefCell::new(FrameTracker::new()),
        last_frame_us: Cell::new(None),
        log: RefCell::new(FrameLog {
            entries: Vec::with_capacity(FRAME_LOG_CAPACITY),
            intensities: Vec::with_capacity(FRAME_LOG_CAPACITY * MAX_TARGETS),
            n_overflow: 0,
        }),
        refresh: RefCell::new(Some(RefreshProbe {
            seq: None,
            until_client_us: None,
            duration_us: i64::from(STARTUP_REFRESH_MS) * 1000,
            stamps_us: Vec::with_capacity(512),
        })),
        period_us: Cell::new(DEFAULT_PERIOD_US),
        pattern: RefCell::new(None),
        cpu_us: RefCell::new(vec![0.0; CPU_WINDOW]),
        cpu_next: Cell::new(0),
        first_frame,
        renderer_info: RefCell::new(None),
        renderer_info_sent: RefCell::new(None),
        n_render_errors: Cell::new(0),
        n_recoveries: Cell::new(0),
    });
    *stage_slot.borrow_mut() = Some(stage.clone());
    match pattern_spec {
        Some(Ok(spec)) => {
            browser::set_body_data("pattern", "flicker");
            *stage.pattern.borrow_mut() = Some(pattern::PatternRun::new(spec, &stage.presenter));
        }
        Some(Err(e)) => {
            browser::error(&format!("bad test-pattern URL: {e}"));
            browser::set_body_data("patternError", &e);
            stage.presenter.borrow_mut().schedule(
                None,
                Screen::Text {
                    text: format!("Test pattern not started: {e}"),
                },
                None,
            );
        }
        None => {}
    }
    Effect::new(move |_| {
        if welcomed.get() && first_frame.get() {
            browser::set_body_data("noirReady", "1");
        }
    });

    listen_for_input(&stage);
    start_frame_reports(stage.clone());

    let canvas_ref = NodeRef::<leptos::html::Canvas>::new();
    let status_ref = NodeRef::<leptos::html::Div>::new();
    let text_ref = NodeRef::<leptos::html::Div>::new();
    {
        let stage = stage.clone();
        Effect::new(move |started: Option<bool>| {
            if started == Some(true) {
                return true;
            }
            let (Some(canvas), Some(status), Some(text)) =
                (canvas_ref.get(), status_ref.get(), text_ref.get())
            else {
                return false;
            };
            *stage.status_line.borrow_mut() = Some(status.unchecked_into());
            *stage.text_layer.borrow_mut() = Some(text.unchecked_into());
            leptos::task::spawn_local(start_rendering(stage.clone(), canvas));
            true
        });
    }

    view! {
        <canvas id="stimulus" node_ref=canvas_ref></canvas>
        <div id="screen-text" node_ref=text_ref></div>
        <div id="status" node_ref=status_ref></div>
        <super::ConnectionIndicator status=client.status() />
    }
}

impl Stage {
    fn on_event(self: &Rc<Self>, event: &ServerEvent) {
        match &event.msg {
            ServerMessage::ShowStatus { seq, text } => {
                *self.pending_status.borrow_mut() = Some((*seq, text.clone()));
            }
            ServerMessage::SetStyle { style } => {
                self.style.set(*style);
                apply_style(style);
            }
            ServerMessage::LoadScene { scene } => {
                leptos::task::spawn_local(load_scene(self.clone(), scene.clone()));
            }
            ServerMessage::ShowScreen {
                seq,
                screen,
                at_server_us,
            } => {
                if self.pattern.borrow().is_some() {
                    return; // The test pattern owns the screen.
                }
                self.presenter
                    .borrow_mut()
                    .schedule(Some(*seq), screen.clone(), *at_server_us);
            }
            ServerMessage::MeasureRefresh { seq, duration_ms } => {
                *self.refresh.borrow_mut() = Some(RefreshProbe {
                    seq: Some(*seq),
                    until_client_us: None,
                    duration_us: i64::from(*duration_ms) * 1000,
                    stamps_us: Vec::with_capacity(512),
                });
            }
            _ => {}
        }
    }

    /// One animation frame at `t_us` (the rAF timestamp, client clock).
    fn on_frame(&self, renderer: &mut Renderer, t_us: i64) {
        let cpu_start_us = browser::now_us_f64();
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
        if let Some(decoded) = self.pending_scene.borrow_mut().take() {
            self.upload_scene(renderer, decoded);
        }

        let rect = renderer.canvas().get_bounding_client_rect();
        let dpr = browser::window().map_or(1.0, |w| w.device_pixel_ratio());
        renderer.fit(rect.width(), rect.height(), dpr);
        self.note_renderer(renderer);

        // What this callback draws reaches the screen at the next refresh, at the earliest.
        let period_us = self.period_us.get();
        let t_present_us = t_us + period_us.round() as i64;
        let t_present_server_us = self
            .client
            .estimate_now()
            .map(|e| e.server_from_client_us(t_present_us));
        let frame_index = self.frames.borrow().n_frames_total();
        {
            let mut presenter = self.presenter.borrow_mut();
            if let Some(run) = self.pattern.borrow_mut().as_mut() {
                run.before_frame(&mut presenter, t_present_us);
            }
            let change = presenter.frame(t_present_us, t_present_server_us, period_us);
            for &seq in &change.shown {
                self.client.report(Report::ScreenShown {
                    seq,
                    frame_index,
                    t_shown_client_us: t_present_us,
                });
            }
            if change.screen_changed || change.countdown_changed {
                self.show_text(&presenter);
            }
            for seq in presenter.take_dropped() {
                browser::warn(&format!("screen #{seq} dropped: too many screens waiting"));
            }
        }

        let presenter = self.presenter.borrow();
        let scene = self.scene_for(&presenter);
        match renderer.render(&scene) {
            Ok(FrameOutcome::Presented) => {
                let index = self.frames.borrow_mut().push(t_us);
                let n_missed_before = self.missed_before(t_us, period_us);
                if let Some(screen_seq) = presenter.seq() {
                    self.log_frame(
                        LogEntry {
                            screen_seq,
                            index,
                            t_present_client_us: t_present_us,
                            n_missed_before,
                            n_targets: scene.intensities.len(),
                        },
                        scene.intensities,
                    );
                }
                if let Some(run) = self.pattern.borrow_mut().as_mut() {
                    let k = presenter.flicker_refresh().unwrap_or(0);
                    run.after_frame(t_us, t_present_us, (k, period_us), scene.intensities);
                }
                self.measure_refresh(t_us);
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
        let i = self.cpu_next.get();
        if let Some(slot) = self.cpu_us.borrow_mut().get_mut(i % CPU_WINDOW) {
            *slot = browser::now_us_f64() - cpu_start_us;
        }
        self.cpu_next.set(i + 1);
    }

    /// What the renderer draws for the presenter's current screen.
    fn scene_for<'a>(&self, presenter: &'a Presenter) -> Scene<'a> {
        let style = self.style.get();
        let rgb = |c: [u8; 3]| Srgb {
            r: f64::from(c[0]) / 255.0,
            g: f64::from(c[1]) / 255.0,
            b: f64::from(c[2]) / 255.0,
        };
        let mut scene = Scene {
            background: rgb(style.background_rgb),
            flicker: rgb(style.flicker_rgb),
            contrast: 1.0,
            layer: Layer::Plain,
            intensities: presenter.intensities(),
            fixation: None,
            cursor: None,
        };
        let loaded = self.scene.get();
        let scene_layer = |id: u64| match loaded {
            Some((loaded_id, width_px, height_px)) if loaded_id == id => Layer::Scene {
                width_px,
                height_px,
            },
            _ => Layer::Plain,
        };
        match presenter.screen() {
            Screen::Fixation => {
                scene.fixation = Some(crate::render::scene::Fixation {
                    color: rgb(style.text_rgb),
                    ..Scene::FIXATION
                });
            }
            Screen::Flicker {
                scene_id, contrast, ..
            } => {
                if *scene_id == PATTERN_SCENE_ID {
                    let (cols, rows) = self
                        .pattern
                        .borrow()
                        .as_ref()
                        .map_or((1, 1), pattern::PatternRun::grid);
                    scene.layer = Layer::Pattern { cols, rows };
                } else {
                    scene.layer = scene_layer(*scene_id);
                    scene.contrast = *contrast;
                }
            }
            Screen::Cursor {
                scene_id, position, ..
            } => {
                scene.layer = scene_layer(*scene_id);
                scene.intensities = &[];
                scene.cursor = Some(CursorOverlay {
                    x: position.x,
                    y: position.y,
                    z: position.z,
                    color: rgb(style.cursor_rgb),
                });
            }
            _ => {}
        }
        scene
    }

    /// The text layer for the current screen (`data-screen` says which, for styling and tests).
    fn show_text(&self, presenter: &Presenter) {
        let Some(layer) = self.text_layer.borrow().clone() else {
            return;
        };
        let screen = presenter.screen();
        let text = match screen {
            Screen::Blank | Screen::Fixation | Screen::Flicker { .. } | Screen::Cursor { .. } => {
                String::new()
            }
            Screen::Ready => ".".into(),
            Screen::Cue { cue } => cue.symbol().into(),
            Screen::Text { text } => text.clone(),
            Screen::Options {
                instruction,
                options,
            } => {
                let mut lines = vec![instruction.clone(), String::new()];
                lines.extend(
                    options
                        .iter()
                        .map(|o| format!("{}   {}", o.cue.symbol(), o.label)),
                );
                lines.join("\n")
            }
            Screen::Countdown { text, .. } => {
                format!("{text}\n{}", presenter.countdown_left().unwrap_or(0))
            }
            Screen::PhotosensitivityWarning => "Before we start\n\nSome screens in this session \
                flicker. If you have epilepsy or have ever had a seizure, or if flicker makes you \
                unwell, tell the experimenter now.\n\nPress Escape at any time to stop \
                everything.\n\nThe experimenter will continue when you are ready."
                .into(),
            Screen::Stopped { reason } => format!("Stopped\n\n{reason}"),
        };
        layer.set_text_content(Some(&text));
        if let Err(e) = layer.set_attribute("data-screen", screen.kind()) {
            browser::warn(&format!(
                "cannot mark the screen: {}",
                browser::describe(&e)
            ));
        }
        browser::set_body_data("screen", screen.kind());
        if let Some(seq) = presenter.seq() {
            browser::set_body_data("screenSeq", &seq.to_string());
        }
    }

    fn upload_scene(&self, renderer: &mut Renderer, decoded: DecodedScene) {
        let DecodedScene {
            scene_id,
            bitmap,
            labels,
            width_px,
            height_px,
        } = decoded;
        let result = renderer.set_scene(bitmap, &labels, width_px, height_px);
        let error = result.as_ref().err().map(ToString::to_string);
        if let Some(e) = &error {
            browser::error(&format!("scene {scene_id} not shown: {e}"));
        } else {
            self.scene.set(Some((scene_id, width_px, height_px)));
            browser::set_body_data("sceneId", &scene_id.to_string());
        }
        self.client
            .send(ClientMessage::SceneLoaded { scene_id, error });
    }

    fn missed_before(&self, t_us: i64, period_us: f64) -> u32 {
        let missed = self.last_frame_us.get().map_or(0, |last| {
            (((t_us - last) as f64 / period_us).round() as i64 - 1).max(0) as u32
        });
        self.last_frame_us.set(Some(t_us));
        missed
    }

    fn log_frame(&self, entry: LogEntry, intensities: &[f32]) {
        let mut log = self.log.borrow_mut();
        if log.entries.len() >= FRAME_LOG_CAPACITY {
            log.n_overflow += 1;
            return;
        }
        log.entries.push(entry);
        log.intensities.extend_from_slice(intensities);
    }

    /// Send the frame log gathered since the last flush, one report per screen.
    fn flush_frame_log(&self) {
        let mut log = self.log.borrow_mut();
        if log.n_overflow > 0 {
            browser::warn(&format!(
                "{} frame-log entries dropped (not flushed in time)",
                log.n_overflow
            ));
            log.n_overflow = 0;
        }
        let mut at = 0usize;
        let mut batch: Vec<ClientFrame> = Vec::new();
        let mut batch_seq = None;
        let entries = std::mem::take(&mut log.entries);
        for e in &entries {
            if batch_seq.is_some_and(|s| s != e.screen_seq) {
                self.send_frame_batch(batch_seq, std::mem::take(&mut batch));
            }
            batch_seq = Some(e.screen_seq);
            batch.push(ClientFrame {
                index: e.index,
                t_present_client_us: e.t_present_client_us,
                n_missed_before: e.n_missed_before,
                intensities: log.intensities[at..at + e.n_targets].to_vec(),
            });
            at += e.n_targets;
        }
        self.send_frame_batch(batch_seq, batch);
        log.entries = entries;
        log.entries.clear();
        log.intensities.clear();
    }

    fn send_frame_batch(&self, screen_seq: Option<u32>, frames: Vec<ClientFrame>) {
        if let (Some(screen_seq), false) = (screen_seq, frames.is_empty()) {
            self.client.report(Report::FrameLog { screen_seq, frames });
        }
    }

    /// Feed the running refresh measurement; answer when it is complete.
    fn measure_refresh(&self, t_us: i64) {
        let mut slot = self.refresh.borrow_mut();
        let Some(probe) = slot.as_mut() else {
            return;
        };
        let until = *probe
            .until_client_us
            .get_or_insert(t_us + probe.duration_us);
        probe.stamps_us.push(t_us as f64);
        if t_us < until {
            return;
        }
        let Some(probe) = slot.take() else {
            return;
        };
        match noir_stimulus::refresh::estimate(&probe.stamps_us) {
            Ok(report) => {
                self.period_us.set(report.period_us);
                browser::set_body_data("refreshHz", &format!("{:.3}", report.refresh_hz));
                browser::log(&format!(
                    "refresh {:.3} Hz over {} intervals ({} dropped, jitter {:.0} µs)",
                    report.refresh_hz, report.n_intervals, report.n_dropped, report.jitter_us
                ));
                self.client.send(ClientMessage::RefreshMeasured {
                    seq: probe.seq,
                    report,
                });
            }
            Err(e) => browser::warn(&format!("refresh not measured: {e}")),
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

    /// Median, 99th percentile and largest CPU time of the last frames, µs.
    fn cpu_stats(&self) -> Option<(f64, f64, f64)> {
        let n = self.cpu_next.get().min(CPU_WINDOW);
        if n == 0 {
            return None;
        }
        let mut values = self.cpu_us.borrow()[..n].to_vec();
        values.sort_by(f64::total_cmp);
        let at = |q: f64| values[((n - 1) as f64 * q).round() as usize];
        Some((at(0.5), at(0.99), values[n - 1]))
    }
}

/// Fetch the scene image, decode it in the browser, paint the masks into a label buffer, and
/// park the result for the next frame to upload.
async fn load_scene(stage: Rc<Stage>, scene: SceneInfo) {
    let scene_id = scene.scene_id;
    match decode_scene(&scene).await {
        Ok(decoded) => *stage.pending_scene.borrow_mut() = Some(decoded),
        Err(e) => {
            browser::error(&format!("scene {scene_id} not loaded: {e}"));
            stage.client.send(ClientMessage::SceneLoaded {
                scene_id,
                error: Some(e),
            });
        }
    }
}

async fn decode_scene(scene: &SceneInfo) -> Result<DecodedScene, String> {
    if scene.objects.len() > MAX_TARGETS {
        return Err(format!(
            "{} objects; the page flickers at most {MAX_TARGETS}",
            scene.objects.len()
        ));
    }
    scene.validate().map_err(|e| e.to_string())?;
    let mut labels = vec![0u8; scene.width_px as usize * scene.height_px as usize];
    for (i, object) in scene.objects.iter().enumerate() {
        object
            .mask
            .paint(&mut labels, (i + 1) as u8)
            .map_err(|e| format!("mask of {:?}: {e}", object.object_id))?;
    }
    let bitmap = browser::fetch_image_bitmap(&scene.image_url).await?;
    if (bitmap.width(), bitmap.height()) != (scene.width_px, scene.height_px) {
        return Err(format!(
            "{} is {}x{} px, the scene says {}x{}",
            scene.image_url,
            bitmap.width(),
            bitmap.height(),
            scene.width_px,
            scene.height_px
        ));
    }
    Ok(DecodedScene {
        scene_id: scene.scene_id,
        bitmap,
        labels,
        width_px: scene.width_px,
        height_px: scene.height_px,
    })
}

/// Colours of the DOM layers follow the style too.
fn apply_style(style: &StimulusStyle) {
    let css = |c: [u8; 3]| format!("rgb({} {} {})", c[0], c[1], c[2]);
    if let Some(body) = browser::body() {
        let s = body.style();
        let set = |k: &str, v: String| {
            if s.set_property(k, &v).is_err() {
                browser::warn(&format!("cannot set {k}"));
            }
        };
        set("--stimulus-background", css(style.background_rgb));
        set("--stimulus-text", css(style.text_rgb));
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
    // A new renderer has no scene textures: upload the scene again when it comes back.
    stage.scene.set(None);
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

/// Every second: frame statistics, the frame counter and CPU-time hooks, renderer info. Every
/// 250 ms: the frame log.
fn start_frame_reports(stage: Rc<Stage>) {
    {
        let stage = stage.clone();
        set_interval(move || stage.flush_frame_log(), FRAME_LOG_PERIOD);
    }
    set_interval(
        move || {
            let period = stage.frames.borrow_mut().take_period();
            if let Some(period) = period {
                stage.client.report(Report::Frames(period));
            }
            let n_rendered = stage.frames.borrow().n_frames_total();
            browser::set_body_data("framesRendered", &n_rendered.to_string());
            if let Some((p50, p99, max)) = stage.cpu_stats() {
                browser::set_body_data("frameCpuUs", &format!("{p50:.0},{p99:.0},{max:.0}"));
            }
            send_renderer_info(&stage);
        },
        FRAME_REPORT_PERIOD,
    );
}

/// Key presses and visibility changes, reported with the event's own timestamp. Escape stops
/// everything on the page at once, before the server hears of it.
fn listen_for_input(stage: &Rc<Stage>) {
    let Some(window) = browser::window() else {
        return;
    };
    let Some(document) = window.document() else {
        return;
    };
    {
        let stage = stage.clone();
        let document_for_listener = document.clone();
        browser::listen(&document, "visibilitychange", move |event| {
            let hidden = document_for_listener.hidden();
            let t_client_us = browser::ms_to_us(event.time_stamp());
            browser::log(if hidden {
                "page hidden"
            } else {
                "page visible"
            });
            stage.client.report(Report::VisibilityChanged {
                hidden,
                t_client_us,
            });
            let presenter = stage.presenter.borrow();
            if let (true, Some(screen_seq)) = (hidden, presenter.seq())
                && is_stimulus(presenter.screen())
            {
                stage.client.report(Report::TrialInvalidated {
                    screen_seq,
                    reason: format!(
                        "page hidden during {}: the participant did not see it",
                        presenter.screen().kind()
                    ),
                    t_client_us,
                });
            }
        });
    }
    if document.hidden() {
        stage.client.report(Report::VisibilityChanged {
            hidden: true,
            t_client_us: browser::now_us(),
        });
    }
    let stage = stage.clone();
    browser::listen(&window, "keydown", move |event| {
        let Some(event) = event.dyn_ref::<web_sys::KeyboardEvent>() else {
            return;
        };
        if event.repeat() {
            return;
        }
        let key = event.key();
        if key == "Escape" {
            stage.presenter.borrow_mut().stop("You pressed Escape.");
            if let Some(run) = stage.pattern.borrow_mut().as_mut() {
                run.stop();
            }
        }
        stage.client.report(Report::KeyPressed {
            key,
            t_client_us: browser::ms_to_us(event.time_stamp()),
        });
    });
}

/// Screens whose trial is void if the participant could not see them.
fn is_stimulus(screen: &Screen) -> bool {
    matches!(
        screen,
        Screen::Flicker { .. }
            | Screen::Cue { .. }
            | Screen::Ready
            | Screen::Options { .. }
            | Screen::Countdown { .. }
            | Screen::Cursor { .. }
            | Screen::Text { .. }
    )
}

/// Square or sine, for the pattern report.
fn mode_name(mode: FlickerMode) -> &'static str {
    match mode {
        FlickerMode::Square => "square",
        FlickerMode::Sine => "sine",
    }
}
