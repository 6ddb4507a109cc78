//! The participant page's stimuli in headless Chromium, checked from outside the page.
//!
//! The participant page follows the server: the photosensitivity warning until acknowledged,
//! flicker on the scene's masks (frame time printed at 1920x1080), MI calibration onsets within
//! one frame of plan, the cursor moving as commanded, and Escape stopping everything.
//!
//! The photodiode test pattern runs for 10 s in each mode while an independent probe reads the
//! canvas's pixels on every animation frame (drawImage of the stimulus canvas, not the page's
//! own log). Each quadrant's spectral peak must sit at its assigned frequency within 0.05 Hz,
//! and the page's frame log must agree with the probe on which frames were drawn and what they
//! showed.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)] // test code

use std::sync::Arc;
use std::time::Duration;

use fantoccini::Locator;
use noir_e2e::{
    Browser, TEST_TOKEN, TestServer, WsClient, init_test_logging, require_frontend_bundle,
};
use noir_frontend::render::scene::image_rect;
use noir_protocol::stimulus::{CursorAxis, CursorPosition, FlickerMode, MiCue};
use noir_protocol::{ClientMessage, ControlCommand, Role};
use noir_server::stimulus::Stimulus;
use noir_server::stimulus::log::{RunOutcome, RunRecord};
use noir_stimulus::spectrum::peak_hz;
use serde::Deserialize;

/// Browser tests share two cores; run them one at a time so frame timing means something.
static ONE_BROWSER: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

const NOIR_HZ: [f64; 4] = [6.0, 7.5, 8.57, 10.0];

/// Samples the centre of each quadrant of the stimulus canvas on every animation frame, into
/// `window.noirProbe`, until the pattern says it is done. Injected once the page's frame loop
/// runs, so in each tick its callback comes after the page's and reads the frame just drawn
/// (after compositing, a WebGL canvas without preserveDrawingBuffer reads back empty).
const PROBE_JS: &str = r#"
const probe = { t_ms: [], rgb: [] };
window.noirProbe = probe;
const c = document.createElement('canvas');
c.width = 4; c.height = 1;
const ctx = c.getContext('2d', { willReadFrequently: true });
function tick(t) {
  const s = document.getElementById('stimulus');
  if (s && s.width > 8 && document.body.dataset.framesRendered) {
    const w = s.width, h = s.height;
    const pts = [[w / 4, h / 4], [3 * w / 4, h / 4], [w / 4, 3 * h / 4], [3 * w / 4, 3 * h / 4]];
    pts.forEach(([x, y], i) => ctx.drawImage(s, Math.floor(x), Math.floor(y), 1, 1, i, 0, 1, 1));
    const d = ctx.getImageData(0, 0, 4, 1).data;
    probe.t_ms.push(t);
    probe.rgb.push([d[0], d[4], d[8], d[12]]);
  }
  if (!document.body.dataset.patternDone) requestAnimationFrame(tick);
}
requestAnimationFrame(tick);
return true;
"#;

#[derive(Debug, Deserialize)]
struct Probe {
    t_ms: Vec<f64>,
    rgb: Vec<[f64; 4]>,
}

#[derive(Debug, Deserialize)]
struct PageLog {
    t_raf_ms: Vec<f64>,
    intensities: Vec<Vec<f64>>,
}

#[derive(Debug, Deserialize)]
struct PageReport {
    n_frames: usize,
    n_dropped: u32,
    refresh_hz: Option<f64>,
    peaks_hz: Vec<Option<f64>>,
}

async fn run_pattern(b: &Browser, server: &TestServer, mode: &str) -> (Probe, PageLog, PageReport) {
    let url = format!(
        "http://{}/participant?pattern=flicker&freqs=6,7.5,8.57,10&mode={mode}&seconds=10\
         #pair={}",
        server.addr(),
        noir_e2e::TEST_PAIR_CODE
    );
    b.client.goto(&url).await.unwrap();
    b.wait_for(
        "the pattern's first frames",
        "return Number(document.body.dataset.framesRendered) > 1",
        Duration::from_secs(30),
    )
    .await
    .unwrap();
    b.eval(PROBE_JS).await.unwrap();
    b.wait_for(
        "the test pattern to finish",
        "return document.body.dataset.patternDone === '1'",
        Duration::from_secs(40),
    )
    .await
    .unwrap();
    let probe: Probe =
        serde_json::from_value(b.eval("return window.noirProbe").await.unwrap()).unwrap();
    let log: PageLog = serde_json::from_str(
        b.eval("return window.noirPatternLog")
            .await
            .unwrap()
            .as_str()
            .unwrap(),
    )
    .unwrap();
    let report: PageReport = serde_json::from_str(
        b.eval("return window.noirPatternReport")
            .await
            .unwrap()
            .as_str()
            .unwrap(),
    )
    .unwrap();
    (probe, log, report)
}

/// Index in `sorted` of the value equal to `t` (rAF timestamps are shared by every callback of
/// one tick, so equal means the same tick).
fn find_tick(sorted: &[f64], t: f64) -> Option<usize> {
    let i = sorted.partition_point(|&x| x < t - 0.01);
    (i < sorted.len() && (sorted[i] - t).abs() < 0.01).then_some(i)
}

fn check_pattern(mode: &str, probe: &Probe, log: &PageLog, report: &PageReport) {
    let n_log = log.t_raf_ms.len();
    eprintln!(
        "{mode}: page drew {n_log} frames ({} dropped, refresh {:?} Hz), probe saw {} ticks; \
         page's own peaks {:?}",
        report.n_dropped,
        report.refresh_hz,
        probe.t_ms.len(),
        report.peaks_hz
    );
    assert_eq!(report.n_frames, n_log);
    assert!(n_log > 450, "{mode}: only {n_log} frames in 10 s");

    // The probe's view only: spectral peak of each quadrant's red channel over the pattern.
    let t_end = log.t_raf_ms[n_log - 1];
    let idx: Vec<usize> = (0..probe.t_ms.len())
        .filter(|&i| probe.t_ms[i] <= t_end)
        .collect();
    assert!(
        idx.len() > 450,
        "{mode}: the probe saw only {} frames",
        idx.len()
    );
    let times_s: Vec<f64> = idx.iter().map(|&i| probe.t_ms[i] * 1e-3).collect();
    for (q, &f) in NOIR_HZ.iter().enumerate() {
        let x: Vec<f64> = idx.iter().map(|&i| probe.rgb[i][q]).collect();
        let lo = x.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = x.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        assert!(
            hi - lo > 200.0,
            "{mode} quadrant {q}: probe saw {lo}..{hi}, no flicker"
        );
        let peak = peak_hz(&times_s, &x, 0.5, 30.0, 0.005).unwrap();
        eprintln!("{mode}: quadrant {q} ({f} Hz): probe peak {peak:.3} Hz");
        assert!(
            (peak - f).abs() <= 0.05,
            "{mode} quadrant {q}: peak {peak} Hz, want {f}"
        );
        let own = report.peaks_hz[q].unwrap();
        assert!(
            (own - f).abs() <= 0.05,
            "{mode}: page's own peak {own} for {f}"
        );
    }

    // Which frames were drawn: once the probe runs, every frame the page logged is a tick the
    // probe saw, and every probe tick is a frame the page logged.
    let probe_t0 = probe.t_ms[0];
    let logged: Vec<f64> = log
        .t_raf_ms
        .iter()
        .copied()
        .filter(|&t| t >= probe_t0)
        .collect();
    let missing = logged
        .iter()
        .filter(|&&t| find_tick(&probe.t_ms, t).is_none())
        .count();
    let unlogged = idx
        .iter()
        .filter(|&&i| find_tick(&logged, probe.t_ms[i]).is_none())
        .count();
    eprintln!(
        "{mode}: {missing} logged frames outside probe ticks, {unlogged} probe ticks not logged"
    );
    assert!(
        missing * 100 <= logged.len() && unlogged * 100 <= idx.len(),
        "{mode}: page log and probe disagree on which frames were drawn"
    );
    // What they showed: the probe reads the frame the page drew in the same tick (lag 0); lag 1
    // is tried too, in case callback order differs.
    let agree = |lag: usize| {
        let mut n = 0;
        let mut n_ok = 0;
        for (k, &t) in log.t_raf_ms.iter().enumerate() {
            let Some(i) = find_tick(&probe.t_ms, t) else {
                continue;
            };
            let Some(rgb) = probe.rgb.get(i + lag) else {
                continue;
            };
            n += 1;
            let ok = (0..4).all(|q| (rgb[q] / 255.0 - log.intensities[k][q]).abs() < 0.03);
            n_ok += usize::from(ok);
        }
        (n_ok, n)
    };
    let (best_ok, best_n, lag) = [0, 1]
        .into_iter()
        .map(|lag| {
            let (ok, n) = agree(lag);
            (ok, n, lag)
        })
        .max_by_key(|&(ok, _, _)| ok)
        .unwrap();
    eprintln!("{mode}: probe pixels match the page's log on {best_ok}/{best_n} frames (lag {lag})");
    assert!(
        best_ok * 100 >= best_n * 97,
        "{mode}: probe and page log agree on only {best_ok} of {best_n} frames"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn photodiode_pattern_flickers_at_its_frequencies_in_both_modes() {
    require_frontend_bundle().unwrap();
    let _one = ONE_BROWSER.lock().await;
    init_test_logging();
    let server = TestServer::start().await.unwrap();
    // Reading a WebGL canvas back stalls the (software) GPU for a copy of the whole canvas on
    // every probe sample: a small window keeps that copy cheap enough for 60 Hz.
    let b = Browser::launch_with(&["--window-size=320,240"])
        .await
        .unwrap();
    for mode in ["square", "sine"] {
        let (probe, log, report) = run_pattern(&b, &server, mode).await;
        check_pattern(mode, &probe, &log, &report);
    }
    let cpu = b
        .eval("return document.body.dataset.frameCpuUs")
        .await
        .unwrap();
    eprintln!("frame CPU time µs (median, p99, max) at 320x240 with the probe: {cpu}");
    b.quit().await.unwrap();
    server.shutdown().await.unwrap();
}

/// The experimenter's control, sent over a real websocket.
async fn control(exp: &mut WsClient, command: ControlCommand) {
    exp.send(ClientMessage::Control { command }).await.unwrap();
}

/// Wait until the stimulus log holds a finished run of `kind`; its record.
async fn finished_run(stimulus: &Stimulus, kind: &str, timeout: Duration) -> RunRecord {
    let deadline = std::time::Instant::now() + timeout;
    loop {
        let run = stimulus.with_log(|log| {
            log.runs
                .iter()
                .rev()
                .find(|r| r.kind.name() == kind && !matches!(r.outcome, RunOutcome::Running))
                .cloned()
        });
        if let Some(run) = run {
            return run;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "no finished {kind} run"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// Centroid (x, y) of the pixels in `a` of the cursor colour that are not in `b`.
fn cursor_centroid(a: &[u8], b: &[u8], width: usize, color: [u8; 3]) -> Option<(f64, f64)> {
    let is_cursor = |px: &[u8]| px.iter().zip(color).all(|(&c, k)| c.abs_diff(k) <= 12);
    let (mut sx, mut sy, mut n) = (0.0, 0.0, 0usize);
    for (i, (pa, pb)) in a.chunks_exact(3).zip(b.chunks_exact(3)).enumerate() {
        if is_cursor(pa) && !is_cursor(pb) {
            sx += (i % width) as f64;
            sy += (i / width) as f64;
            n += 1;
        }
    }
    (n > 50).then(|| (sx / n as f64, sy / n as f64))
}

fn rgb_pixels(png_bytes: &[u8]) -> (Vec<u8>, usize, usize) {
    let mut decoder = png::Decoder::new(std::io::Cursor::new(png_bytes));
    decoder.set_transformations(png::Transformations::normalize_to_color8());
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    let channels = info.color_type.samples();
    let rgb = buf[..info.buffer_size()]
        .chunks_exact(channels)
        .flat_map(|p| [p[0], p[1], p[2]])
        .collect();
    (rgb, info.width as usize, info.height as usize)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn participant_shows_warning_flicker_cues_on_time_and_the_cursor() {
    require_frontend_bundle().unwrap();
    let _one = ONE_BROWSER.lock().await;
    init_test_logging();
    let server = TestServer::start().await.unwrap();
    let stimulus = Arc::clone(server.handle().stimulus());
    // Full HD: the frame time below is measured at 1920x1080 with 4 masks.
    let b = Browser::launch_with(&["--window-size=1920,1080"])
        .await
        .unwrap();
    b.client
        .goto(&server.handle().participant_url())
        .await
        .unwrap();
    b.wait_for(
        "participant connected, warning shown, scene loaded",
        "return document.body.dataset.connection === 'connected' \
         && document.body.dataset.screen === 'photosensitivity_warning' \
         && document.body.dataset.sceneId === '1'",
        Duration::from_secs(30),
    )
    .await
    .unwrap();
    let (mut exp, _) = WsClient::join(&server.ws_url(), Role::Experimenter, Some(TEST_TOKEN))
        .await
        .unwrap();

    // The experimenter acknowledges the warning with the dashboard's button (second window).
    let participant_win = b.client.window().await.unwrap();
    let win = b.client.new_window(false).await.unwrap();
    b.client.switch_to_window(win.handle.clone()).await.unwrap();
    b.client
        .goto(&server.handle().experimenter_url())
        .await
        .unwrap();
    b.wait_for(
        "dashboard ready",
        "return document.body.dataset.noirReady === '1' \
         && document.body.dataset.connection === 'connected'",
        Duration::from_secs(30),
    )
    .await
    .unwrap();
    b.client
        .find(Locator::Css("#ack-photosensitivity"))
        .await
        .unwrap()
        .click()
        .await
        .unwrap();
    let deadline = std::time::Instant::now() + Duration::from_secs(5);
    while !stimulus.photosensitivity_acknowledged() {
        assert!(
            std::time::Instant::now() < deadline,
            "the click never reached the server"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    // The dashboard's window would compete for the two cores with the flicker measured below.
    b.client.close_window().await.unwrap();
    b.client.switch_to_window(participant_win).await.unwrap();
    b.wait_for(
        "the participant at rest after the acknowledgement",
        "return document.body.dataset.screen === 'fixation'",
        Duration::from_secs(5),
    )
    .await
    .unwrap();

    // Flicker on the scene's 4 masks.
    control(
        &mut exp,
        ControlCommand::StartFlicker {
            freqs_hz: NOIR_HZ.to_vec(),
            mode: FlickerMode::Square,
            duration_s: 4.0,
        },
    )
    .await;
    b.wait_for(
        "flicker on screen",
        "return document.body.dataset.screen === 'flicker'",
        Duration::from_secs(10),
    )
    .await
    .unwrap();
    tokio::time::sleep(Duration::from_secs(3)).await;
    let cpu = b
        .eval("return document.body.dataset.frameCpuUs")
        .await
        .unwrap();
    eprintln!("frame CPU time µs (median, p99, max) at 1920x1080 with 4 flickering masks: {cpu}");
    let run = finished_run(&stimulus, "flicker", Duration::from_secs(10)).await;
    let flicker = run.flicker.expect("an accepted flicker");
    let presented: Vec<f64> = flicker.planned.iter().map(|p| p.presented_hz).collect();
    assert!((presented[2] - 60.0 / 7.0).abs() < 0.01, "{presented:?}");
    tokio::time::sleep(Duration::from_millis(600)).await; // the last frame-log batch
    let counts = stimulus.with_log(|log| log.counts_for(flicker.seq));
    eprintln!("flicker frames at the server: {counts:?}");
    // Whether they came at 60 Hz is printed, not asserted: that depends on the machine's load.
    assert!(counts.n_frames > 120, "{counts:?}");
    let frames_ok = stimulus.with_log(|log| {
        log.frames
            .values()
            .flat_map(|f| f.iter())
            .filter(|f| f.screen_seq == flicker.seq)
            .all(|f| f.frame.intensities.len() == 4)
    });
    assert!(
        frames_ok,
        "every logged flicker frame carries 4 intensities"
    );

    // MI calibration: every onset within one frame of its plan.
    control(
        &mut exp,
        ControlCommand::RunMiCalibration {
            classes: vec![MiCue::Left, MiCue::Right],
            n_blocks: 1,
            trials_per_class: 1,
            seed: 5,
        },
    )
    .await;
    let run = finished_run(&stimulus, "MI calibration", Duration::from_secs(40)).await;
    assert!(
        matches!(run.outcome, RunOutcome::Completed { .. }),
        "{run:?}"
    );
    let refresh_us = 1e6 / 60.0;
    let shown = stimulus.with_log(|log| log.shown.iter().cloned().collect::<Vec<_>>());
    let mut n_checked = 0;
    for step in &run.steps {
        let s = shown
            .iter()
            .find(|s| s.seq == step.seq)
            .unwrap_or_else(|| panic!("step {step:?} never reported shown"));
        let late_us = s.shown_server_us - step.at_server_us;
        eprintln!(
            "{:>6} planned {} shown {late_us:+} µs",
            step.kind, step.at_server_us
        );
        assert!(
            (late_us.abs() as f64) <= refresh_us,
            "{} onset {late_us} µs off plan",
            step.kind
        );
        n_checked += 1;
    }
    assert_eq!(n_checked, 2 * 3 + 2, "title, 2 × (ready, cue, rest), done");

    // The cursor moves as commanded: its disc moves by half the image's width.
    control(
        &mut exp,
        ControlCommand::ShowCursor {
            position: CursorPosition {
                x: 0.25,
                y: 0.5,
                z: 0.2,
            },
            axis: CursorAxis::X,
        },
    )
    .await;
    b.wait_for(
        "cursor on screen",
        "return document.body.dataset.screen === 'cursor'",
        Duration::from_secs(5),
    )
    .await
    .unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    let shot_a = b.client.screenshot().await.unwrap();
    control(
        &mut exp,
        ControlCommand::MoveCursor {
            dx: 0.5,
            dy: 0.3,
            dz: 0.0,
        },
    )
    .await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    let shot_b = b.client.screenshot().await.unwrap();
    let (a, w, h) = rgb_pixels(&shot_a);
    let (bb, _, _) = rgb_pixels(&shot_b);
    let color = stimulus.style().cursor_rgb;
    let (xa, ya) = cursor_centroid(&a, &bb, w, color).expect("cursor before the move");
    let (xb, yb) = cursor_centroid(&bb, &a, w, color).expect("cursor after the move");
    let [_, _, image_w, _] = image_rect(640, 480, w as u32, h as u32);
    eprintln!(
        "cursor moved from ({xa:.1}, {ya:.1}) to ({xb:.1}, {yb:.1}) px; image {image_w} px wide"
    );
    assert!(
        ((xb - xa) - 0.5 * f64::from(image_w)).abs() < 3.0,
        "moved {} px along x",
        xb - xa
    );
    assert!(
        (yb - ya).abs() < 3.0,
        "the x axis only: y moved {} px",
        yb - ya
    );

    // Escape on the page stops a running sequence at once, there and on the server.
    control(&mut exp, ControlCommand::RunEmgCalibration).await;
    b.wait_for(
        "EMG calibration running",
        "return document.body.dataset.screen === 'text'",
        Duration::from_secs(5),
    )
    .await
    .unwrap();
    b.client
        .find(Locator::Css("body"))
        .await
        .unwrap()
        .send_keys(&fantoccini::key::Key::Escape)
        .await
        .unwrap();
    b.wait_for(
        "stopped on the page",
        "return document.body.dataset.screen === 'stopped'",
        Duration::from_secs(2),
    )
    .await
    .unwrap();
    let run = finished_run(&stimulus, "EMG calibration", Duration::from_secs(5)).await;
    assert!(matches!(run.outcome, RunOutcome::Stopped { .. }), "{run:?}");

    b.quit().await.unwrap();
    server.shutdown().await.unwrap();
}
