//! The participant page's stimuli in headless Chromium, checked from outside the page.
//!
//! The participant page follows the server: the photosensitivity warning until acknowledged,
//! flicker on the scene's masks (frame time printed at 1920x1080), MI calibration onsets on the
//! first frame presented at their planned time, the cursor moving as commanded, and Escape
//! stopping everything.
//!
//! The photodiode test pattern runs for 10 s in each mode while an independent probe reads the
//! canvas's pixels on every animation frame (drawImage of the stimulus canvas, not the page's
//! own log). Each quadrant's spectral peak must sit at its assigned frequency within 0.05 Hz,
//! every logged frame must carry the wave's value at its refresh index (square) or presentation
//! time (sine), and the page's frame log must agree with the probe on which frames were drawn and
//! what they showed.
//!
//! Nothing here asserts how fast the machine is (issue 17: two loaded cores drop frames): frame
//! rates and onset latencies are printed, and what is asserted holds at any frame rate: the
//! wave on each frame's refresh index, the frames' order, and which frame a screen starts on.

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
use noir_server::stimulus::log::{LoggedFrame, RunOutcome, RunRecord};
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
    t_present_ms: Vec<f64>,
    refresh_index: Vec<u64>,
    period_us: Vec<f64>,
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
    assert!(n_log > 1, "{mode}: no frames logged");
    assert_eq!(log.refresh_index.len(), n_log);
    assert_eq!(log.t_present_ms.len(), n_log);
    assert_eq!(log.period_us.len(), n_log);
    let n_refreshes = log.refresh_index[n_log - 1] + 1;
    let (p_lo, p_hi) = log
        .period_us
        .iter()
        .fold((f64::INFINITY, 0f64), |(lo, hi), &p| (lo.min(p), hi.max(p)));
    eprintln!(
        "{mode}: presented {n_log} of {n_refreshes} refreshes ({:.1} fps), counted with a \
         period of {p_lo:.1}..{p_hi:.1} µs",
        n_log as f64 * 1e3 / (log.t_raf_ms[n_log - 1] - log.t_raf_ms[0])
    );
    check_wave(mode, log);

    // The probe's view only: spectral peak of each quadrant's red channel over the pattern.
    let t_end = log.t_raf_ms[n_log - 1];
    let idx: Vec<usize> = (0..probe.t_ms.len())
        .filter(|&i| probe.t_ms[i] <= t_end)
        .collect();
    assert!(!idx.is_empty(), "{mode}: the probe saw no frames");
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

/// The page's log frame by frame, at whatever frame rate it ran: frames in order, each refresh
/// at most once, and each target's intensity the wave's value on that frame: square, on while
/// the refresh index is in the first half of a cycle of `refresh / f` frames (at the refresh
/// the page counted with: its start-up default until it has measured one); sine, at the
/// frame's presentation time since the first frame.
fn check_wave(mode: &str, log: &PageLog) {
    assert_eq!(
        log.refresh_index[0], 0,
        "{mode}: the pattern starts at refresh 0"
    );
    for k in 1..log.t_raf_ms.len() {
        assert!(
            log.t_raf_ms[k] > log.t_raf_ms[k - 1]
                && log.t_present_ms[k] > log.t_present_ms[k - 1]
                && log.refresh_index[k] > log.refresh_index[k - 1],
            "{mode}: frame {k} out of order"
        );
    }
    let t0_ms = log.t_present_ms[0];
    let mut n_wrong = 0;
    for (k, levels) in log.intensities.iter().enumerate() {
        for (q, &f) in NOIR_HZ.iter().enumerate() {
            let want = match mode {
                "square" => {
                    let n = (1e6 / (log.period_us[k] * f)).round();
                    let pos = (log.refresh_index[k] as f64).rem_euclid(n);
                    if pos < n / 2.0 - 1e-9 { 1.0 } else { 0.0 }
                }
                _ => {
                    let t_s = (log.t_present_ms[k] - t0_ms) * 1e-3;
                    0.5 * (1.0 + (std::f64::consts::TAU * f * t_s).sin())
                }
            };
            if (levels[q] - want).abs() > 1e-3 {
                n_wrong += 1;
                if n_wrong <= 5 {
                    eprintln!(
                        "{mode}: frame {k} (refresh {}) quadrant {q}: {} want {want}",
                        log.refresh_index[k], levels[q]
                    );
                }
            }
        }
    }
    assert_eq!(n_wrong, 0, "{mode}: frames off the {mode} wave");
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

/// Wait for the flicker run after `last_run` to be accepted (`None`) or refused (the reason).
async fn started_or_refused(stimulus: &Stimulus, last_run: Option<u64>) -> Option<String> {
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    loop {
        let state = stimulus.with_log(|log| {
            let run = log
                .runs
                .iter()
                .filter(|r| last_run.is_none_or(|id| r.run_id > id))
                .find(|r| r.kind.name() == "flicker")?;
            match &run.outcome {
                RunOutcome::Refused { reason } => Some(Some(reason.clone())),
                _ if run.flicker.is_some() => Some(None),
                _ => None,
            }
        });
        if let Some(state) = state {
            return state;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "the flicker was neither started nor refused"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// The frame log of the page that presented screen `seq`, once it holds `seq`'s first frame
/// and, with `and_next`, a frame of the screen after it: frame logs arrive in order, so then
/// every frame of `seq` is in. Waiting on the log, not a sleep, keeps this right on a slow page.
async fn frames_through(
    stimulus: &Stimulus,
    seq: u32,
    and_next: bool,
    timeout: Duration,
) -> Vec<LoggedFrame> {
    let deadline = std::time::Instant::now() + timeout;
    loop {
        let frames = stimulus.with_log(|log| {
            log.frames
                .values()
                .find(|ring| ring.iter().any(|f| f.screen_seq == seq))
                .map(|ring| ring.iter().cloned().collect::<Vec<_>>())
        });
        if let Some(frames) = frames {
            let first = frames.iter().position(|f| f.screen_seq == seq).unwrap();
            if !and_next || frames[first..].iter().any(|f| f.screen_seq != seq) {
                return frames;
            }
        }
        assert!(
            std::time::Instant::now() < deadline,
            "screen #{seq}'s frames never all logged"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Seq of the newest screen the server sent.
fn newest_seq(stimulus: &Stimulus) -> u32 {
    stimulus.with_log(|log| log.screens.iter().next_back().map_or(0, |s| s.seq))
}

/// Wait for a screen newer than `after_seq` to be sent and drawn (a frame of it logged).
async fn next_screen_drawn(stimulus: &Stimulus, after_seq: u32) {
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    while newest_seq(stimulus) == after_seq {
        assert!(
            std::time::Instant::now() < deadline,
            "no screen after #{after_seq}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    frames_through(
        stimulus,
        newest_seq(stimulus),
        false,
        Duration::from_secs(10),
    )
    .await;
}

/// Clock estimates can move between the presenter's decision and the frame log's conversion to
/// server time; far below the half refresh a wrong frame would be off by.
const CLOCK_TOLERANCE_US: i64 = 4_000;

/// Screen `seq` (due at `at_us`) first appears on `frames[first]`: the first frame presented at
/// or after its time (the presenter's rule: within half a refresh), so neither early nor a
/// frame late. Returns how late that frame is presented after `at_us`, µs.
fn check_onset(
    frames: &[LoggedFrame],
    first: usize,
    at_us: i64,
    period_us: f64,
    what: &str,
) -> i64 {
    let due_us = at_us - (period_us / 2.0) as i64;
    let t_first = frames[first].frame.t_present_server_us;
    assert!(
        t_first >= due_us - CLOCK_TOLERANCE_US,
        "{what} shown early: frame at {t_first}, due {due_us}"
    );
    let prev = first.checked_sub(1).map(|i| &frames[i]);
    let prev = prev.expect("a frame before the onset");
    assert_eq!(
        prev.frame.index + 1,
        frames[first].frame.index,
        "{what}: the frame before the onset is not in the log"
    );
    assert!(
        prev.frame.t_present_server_us < due_us + CLOCK_TOLERANCE_US,
        "{what} a frame late: frame {} at {} was already due ({due_us})",
        prev.frame.index,
        prev.frame.t_present_server_us
    );
    t_first - at_us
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

    // Flicker on the scene's 4 masks, square. The server measures the page's refresh first; a
    // page starved of frames while it measures (two loaded cores, more than half its frames
    // dropped) reads a rate that is not its display's, and a square flicker is rightly refused:
    // asked 3 times, then in sine mode, which any refresh can show. Refusals are printed.
    let mut n_refused = 0;
    let mode = loop {
        let mode = if n_refused < 3 {
            FlickerMode::Square
        } else {
            FlickerMode::Sine
        };
        let last_run = stimulus.with_log(|log| log.runs.iter().map(|r| r.run_id).max());
        control(
            &mut exp,
            ControlCommand::StartFlicker {
                freqs_hz: NOIR_HZ.to_vec(),
                mode,
                duration_s: 4.0,
            },
        )
        .await;
        let refused = started_or_refused(&stimulus, last_run).await;
        let Some(reason) = refused else { break mode };
        n_refused += 1;
        eprintln!("{mode:?} flicker refused ({n_refused}): {reason}");
        assert!(
            mode == FlickerMode::Square && reason.contains("refreshes at"),
            "flicker refused: {reason}"
        );
    };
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
    let refresh_hz = flicker.refresh_hz[0].1;
    eprintln!("{mode:?} flicker planned at {refresh_hz:.3} Hz refresh: {presented:?} Hz");
    assert_eq!(flicker.mode, mode);
    if mode == FlickerMode::Square {
        assert!(
            (presented[2] - refresh_hz / 7.0).abs() < 1e-6,
            "8.57 Hz is 7 frames a cycle: {presented:?}"
        );
    } else {
        assert_eq!(presented, NOIR_HZ, "sine shows what was asked");
    }
    let period_us = 1e6 / refresh_hz;
    let frames = frames_through(&stimulus, flicker.seq, true, Duration::from_secs(20)).await;
    let first = frames
        .iter()
        .position(|f| f.screen_seq == flicker.seq)
        .unwrap();
    let end = first
        + frames[first..]
            .iter()
            .position(|f| f.screen_seq != flicker.seq)
            .unwrap();
    let flick = &frames[first..end];
    let counts = stimulus.with_log(|log| log.counts_for(flicker.seq));
    // Whether they came at 60 Hz is printed, not asserted: that depends on the machine's load.
    eprintln!(
        "flicker frames at the server: {counts:?} ({} presented of {} refreshes)",
        flick.len(),
        flick.len() as u64 + counts.n_missed - u64::from(flick[0].frame.n_missed_before)
    );
    assert_eq!(counts.n_frames, flick.len() as u64, "{counts:?}");
    // Every frame of the flicker: presented in order, each carrying every target's square wave
    // at its refresh index (dropped refreshes counted, so the phase holds across them), or its
    // sine at its presentation time since the first frame.
    let t0_us = flick[0].frame.t_present_server_us;
    let mut k = 0u64;
    for (i, f) in flick.iter().enumerate() {
        if i > 0 {
            let before = &flick[i - 1].frame;
            assert_eq!(
                f.frame.index,
                before.index + 1,
                "frames missing from the log"
            );
            assert!(f.frame.t_present_server_us > before.t_present_server_us);
            k += 1 + u64::from(f.frame.n_missed_before);
        }
        assert_eq!(f.frame.intensities.len(), 4, "frame {i}: 4 intensities");
        for (t, p) in flicker.targets.iter().zip(&flicker.planned) {
            let (want, tolerance) = if mode == FlickerMode::Square {
                let n = (refresh_hz / p.presented_hz).round();
                let offset = t.phase_rad / std::f64::consts::TAU * n;
                let on = ((k as f64 + offset) / n).rem_euclid(1.0) < 0.5 - 1e-9;
                (if on { 1.0 } else { 0.0 }, 0.0)
            } else {
                // On server-clock times, which the clock estimate may move by up to
                // CLOCK_TOLERANCE_US between frames: the sine's largest change over that.
                let t_s = (f.frame.t_present_server_us - t0_us) as f64 * 1e-6;
                let phase = std::f64::consts::TAU * p.presented_hz * t_s + t.phase_rad;
                let slack =
                    std::f64::consts::PI * p.presented_hz * CLOCK_TOLERANCE_US as f64 * 1e-6;
                (0.5 * (1.0 + phase.sin()), slack + 1e-3)
            };
            let got = f64::from(f.frame.intensities[t.object_index as usize]);
            assert!(
                (got - want).abs() <= tolerance,
                "refresh {k} of the flicker: target {} ({} Hz) at {got}, want {want}",
                t.object_index,
                p.presented_hz
            );
        }
    }
    // It starts and ends on the frames due at its onset and its end.
    let late_on = check_onset(
        &frames,
        first,
        flicker.onset_server_us,
        period_us,
        "flicker",
    );
    let late_off = check_onset(
        &frames,
        end,
        flicker.end_server_us,
        period_us,
        "flicker end",
    );
    eprintln!("flicker on {late_on:+} µs, off {late_off:+} µs from plan");

    // MI calibration: every onset on the first frame presented at its planned time.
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
    let run = finished_run(&stimulus, "MI calibration", Duration::from_secs(60)).await;
    assert!(
        matches!(run.outcome, RunOutcome::Completed { .. }),
        "{run:?}"
    );
    let last_seq = run.steps.last().unwrap().seq;
    let frames = frames_through(&stimulus, last_seq, false, Duration::from_secs(20)).await;
    let shown = stimulus.with_log(|log| log.shown.iter().cloned().collect::<Vec<_>>());
    let mut n_checked = 0;
    for (j, step) in run.steps.iter().enumerate() {
        let s = shown
            .iter()
            .find(|s| s.seq == step.seq)
            .unwrap_or_else(|| panic!("step {step:?} never reported shown"));
        let first = frames
            .iter()
            .position(|f| f.screen_seq == step.seq)
            .unwrap_or_else(|| panic!("step {step:?}: no frame of it logged"));
        assert_eq!(
            s.frame_index, frames[first].frame.index,
            "{}: reported shown on another frame than it was drawn on",
            step.kind
        );
        if let Some(prev) = j.checked_sub(1).map(|i| &run.steps[i]) {
            assert_eq!(
                frames[first - 1].screen_seq,
                prev.seq,
                "{} follows {}",
                step.kind,
                prev.kind
            );
        }
        let late_us = check_onset(&frames, first, step.at_server_us, period_us, step.kind);
        eprintln!(
            "{:>6} planned {} shown {:+} µs (frame presented {late_us:+} µs)",
            step.kind,
            step.at_server_us,
            s.shown_server_us - step.at_server_us
        );
        n_checked += 1;
    }
    assert_eq!(n_checked, 2 * 3 + 2, "title, 2 × (ready, cue, rest), done");

    let seq_before = newest_seq(&stimulus);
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
    // Once a frame of the screen is in the frame log, it was drawn.
    next_screen_drawn(&stimulus, seq_before).await;
    let seq_before = newest_seq(&stimulus);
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
    next_screen_drawn(&stimulus, seq_before).await;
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
    // A liveness bound only: what Escape stops is checked below, on the server's record.
    let pressed = std::time::Instant::now();
    b.wait_for(
        "stopped on the page",
        "return document.body.dataset.screen === 'stopped'",
        Duration::from_secs(20),
    )
    .await
    .unwrap();
    eprintln!("Escape to the stopped screen seen: {:?}", pressed.elapsed());
    let run = finished_run(&stimulus, "EMG calibration", Duration::from_secs(5)).await;
    assert!(matches!(run.outcome, RunOutcome::Stopped { .. }), "{run:?}");

    b.quit().await.unwrap();
    server.shutdown().await.unwrap();
}
