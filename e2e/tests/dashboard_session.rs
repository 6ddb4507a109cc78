//! The experimenter dashboard's session panels in headless Chromium against the real server: a
//! published session status shows (stage, countdown, proposal, goal atoms, decoder bars), its
//! latency printed, the live EEG traces are drawn on every animation frame from the simulated
//! source, the
//! participant's screen is mirrored over the camera view, and the session buttons send controls:
//! Start session starts the server's session (its calibration shows in the mirror) and the
//! header's Stop ends it, as it ends the SSVEP calibration Calibrate SSVEP starts; in a running
//! session, an object chosen by clicking its override button is the one the session goes on
//! with (no confirmation window), and the mirror names the flickering objects.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)] // test code

use std::time::{Duration, Instant};

use fantoccini::Locator;
use noir_e2e::{
    Browser, TestServer, WsClient, init_test_logging, require_frontend_bundle, workspace_root,
};
use noir_protocol::session::{DecisionView, GoalAtomView, PendingChoice, SessionStatus};
use noir_protocol::{ControlCommand, Role};

const READY: Duration = Duration::from_secs(30);

/// Browser tests share two cores; one at a time so the printed timings mean something.
static ONE_BROWSER: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

const PAGE_CONNECTED: &str = "return document.body.dataset.noirReady === '1' \
    && document.body.dataset.connection === 'connected' && document.body.dataset.clientId";

/// The lab's latency target for a state change to be on the dashboard (printed against, not
/// asserted: on two loaded cores headless SwiftShader is slower, issue 17).
const LATENCY_BUDGET_US: i64 = 250_000;

/// How far a page's server-clock estimate may be off on loopback: a page stamping a screen
/// more than this before its time showed it early.
const CLOCK_TOLERANCE_US: i64 = 20_000;

fn status(now_us: i64, since_us: i64, proposal: Option<&str>) -> SessionStatus {
    SessionStatus {
        task: "WipeSpill".into(),
        stage: "confirm".into(),
        detail: "Clench if incorrect".into(),
        since_server_us: since_us,
        ends_server_us: Some(now_us + 10_000_000),
        proposal: proposal.map(str::to_owned),
        skills: vec![
            "pick sponge: completed".into(),
            "wipe stain: running".into(),
        ],
        goal_atoms: vec![
            GoalAtomView {
                atom: "(not (stained table.n.02_1))".into(),
                holds: false,
            },
            GoalAtomView {
                atom: "(ontop sponge.n.01_1 table.n.02_1)".into(),
                holds: true,
            },
        ],
        decisions: vec![
            DecisionView {
                stage: "what".into(),
                measure: "correlation".into(),
                labels: vec!["sponge".into(), "stain".into(), "bowl".into()],
                scores: vec![0.44, 0.21, 0.12],
                decoded: 0,
                at_server_us: now_us - 1_000_000,
            },
            DecisionView {
                stage: "how".into(),
                measure: "probability".into(),
                labels: vec!["Pick".into(), "Push".into()],
                scores: vec![0.81, 0.19],
                decoded: 0,
                at_server_us: now_us - 2_000_000,
            },
            DecisionView {
                stage: "confirm".into(),
                measure: "emg_ratio".into(),
                labels: vec!["clench".into()],
                scores: vec![0.4],
                decoded: 0,
                at_server_us: now_us - 3_000_000,
            },
        ],
        choice: Some(PendingChoice {
            stage: "what".into(),
            labels: vec!["sponge".into(), "stain".into(), "bowl".into()],
            proposed: proposal.map(|_| 0),
        }),
        mi_cv_accuracy: Some(0.81),
        emg_margin: Some(2.2),
        mi2_cv_accuracy: Some(0.9),
        ssvep_cv_accuracy: Some(0.75),
    }
}

async fn int(b: &Browser, script: &str) -> i64 {
    let v = b.eval(script).await.unwrap();
    v.as_i64()
        .or_else(|| v.as_str().and_then(|s| s.parse().ok()))
        .unwrap_or_else(|| panic!("{script} gave {v}"))
}

async fn text(b: &Browser, css: &str) -> String {
    let v = b
        .eval(&format!(
            "const e = document.querySelector('{css}'); return e ? e.textContent : null"
        ))
        .await
        .unwrap();
    v.as_str().unwrap_or_else(|| panic!("no {css}")).to_owned()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_dashboard_shows_the_session_traces_and_mirror_and_sends_controls() {
    require_frontend_bundle().unwrap();
    let _one = ONE_BROWSER.lock().await;
    init_test_logging();
    let server = TestServer::start().await.unwrap();
    let hub = std::sync::Arc::clone(server.handle().hub());
    let b = Browser::launch().await.unwrap();
    b.client
        .goto(&server.handle().experimenter_url())
        .await
        .unwrap();
    b.wait_for("experimenter page connected", PAGE_CONNECTED, READY)
        .await
        .unwrap();
    // A clock estimate first, so the page can stamp what it shows in server time.
    b.wait_for(
        "the dashboard's clock estimate",
        "return document.body.dataset.clockUncertaintyUs",
        Duration::from_secs(10),
    )
    .await
    .unwrap();

    // --- Live EEG traces: drawn every animation frame, fed by eeg_preview. ------------------
    b.wait_for(
        "EEG preview samples on the dashboard",
        "return Number(document.getElementById('eeg-traces').dataset.samplesReceived) > 0",
        Duration::from_secs(15),
    )
    .await
    .unwrap();
    // With the animation frames counted by our own callback (below), read in the same eval so
    // that both counts are of the same moment between two frames.
    let read_counts = "const c = document.getElementById('eeg-traces'); \
        return [Number(c.dataset.framesDrawn), Number(c.dataset.samplesReceived), \
        Number(c.dataset.gaps), c.dataset.channels || '', window.noirTicks];";
    let counts = |v: serde_json::Value| -> (i64, i64, i64, String, i64) {
        (
            v[0].as_i64().unwrap(),
            v[1].as_i64().unwrap(),
            v[2].as_i64().unwrap(),
            v[3].as_str().unwrap().to_owned(),
            v[4].as_i64().unwrap(),
        )
    };
    // The page's animation frames, counted by a callback of our own: the traces must be drawn
    // on every one of them, at whatever rate the machine gives.
    b.eval(
        "window.noirTicks = 0; \
         const tick = () => { window.noirTicks += 1; requestAnimationFrame(tick); }; \
         requestAnimationFrame(tick); return true;",
    )
    .await
    .unwrap();
    let (f0, s0, _, _, ticks0) = counts(b.eval(read_counts).await.unwrap());
    let t0 = Instant::now();
    tokio::time::sleep(Duration::from_secs(2)).await;
    let (f1, s1, gaps, channels, ticks1) = counts(b.eval(read_counts).await.unwrap());
    let dt_s = t0.elapsed().as_secs_f64();
    let fps = (f1 - f0) as f64 / dt_s;
    let samples_per_s = (s1 - s0) as f64 / dt_s;
    eprintln!(
        "EEG traces: {fps:.1} frames drawn/s ({} in {} animation frames), {samples_per_s:.1} \
         samples/s per channel, {gaps} gaps, channels {channels}",
        f1 - f0,
        ticks1 - ticks0
    );
    assert!(ticks1 > ticks0, "no animation frame in 2 s");
    // Both counts grow in every tick (one off if the page's callback and ours straddle one).
    assert!(
        (f1 - f0 - (ticks1 - ticks0)).abs() <= 1,
        "traces drawn on {} of {} animation frames",
        f1 - f0,
        ticks1 - ticks0
    );
    // The simulated source streams at 1x real time; counted over 2 s of wall time this is a
    // rate with a factor-2 margin either way, not a speed check.
    assert!(
        samples_per_s > 60.0 && samples_per_s < 250.0,
        "{samples_per_s:.1} samples/s (the preview is ~125 Hz)"
    );
    assert!(!channels.is_empty(), "no channel names");
    let eeg_status = text(&b, "#eeg-status").await;
    eprintln!("EEG status line: {eeg_status}");
    assert!(eeg_status.contains("channels at 125 Hz"), "{eeg_status}");
    // Something was drawn: the canvas has more than its background colour.
    let n_colours = int(
        &b,
        "const c = document.getElementById('eeg-traces'); \
         const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data; \
         const seen = new Set(); \
         for (let i = 0; i < d.length; i += 4 * 7) { seen.add((d[i] << 16) | (d[i+1] << 8) | d[i+2]); } \
         return seen.size;",
    )
    .await;
    assert!(
        n_colours > 2,
        "the traces canvas looks blank ({n_colours} colours)"
    );

    // --- Screen mirror: the fixation cross after the photosensitivity acknowledgement. -------
    let (_participant, _) = WsClient::join(&server.ws_url(), Role::Participant, None)
        .await
        .unwrap();
    server
        .handle()
        .stimulus()
        .control("e2e", ControlCommand::AcknowledgePhotosensitivity);
    b.wait_for(
        "the mirror of the fixation screen",
        "return document.querySelector('#mirror[data-screen=\"fixation\"]') !== null",
        Duration::from_secs(5),
    )
    .await
    .unwrap();
    assert_eq!(text(&b, "#mirror-text").await, "+");
    let camera = b
        .eval("const i = document.querySelector('#mirror img.camera'); return i ? i.getAttribute('src') : null")
        .await
        .unwrap();
    eprintln!("mirror camera view: {camera}");
    assert!(
        camera.as_str().is_some_and(|s| s.starts_with("/scenes/")),
        "camera view {camera}"
    );

    // Timed screens show in the mirror at their time, not when they arrive (300 ms ahead):
    // the EMG calibration's "Get ready", then "Rest" 1.5 s later.
    server
        .handle()
        .stimulus()
        .control("e2e", ControlCommand::RunEmgCalibration);
    b.wait_for(
        "the mirror of the EMG calibration's first screen",
        "const t = document.getElementById('mirror-text'); return t && t.textContent === 'Get ready'",
        Duration::from_secs(5),
    )
    .await
    .unwrap();
    let shown_ready = Instant::now();
    let read_mirror = "const m = document.getElementById('mirror'); \
         return [m.dataset.seq, document.body.dataset.mirrorSeq, \
                 Number(m.dataset.atServerUs), Number(document.body.dataset.mirrorShownServerUs), \
                 document.getElementById('mirror-text').textContent]";
    let ready = b.eval(read_mirror).await.unwrap();
    b.wait_for(
        "the mirror of the EMG calibration's Rest cue",
        "const t = document.getElementById('mirror-text'); return t && t.textContent === 'Rest'",
        Duration::from_secs(5),
    )
    .await
    .unwrap();
    let ready_to_rest = shown_ready.elapsed();
    let timing = b.eval(read_mirror).await.unwrap();
    assert_eq!(
        timing[0], timing[1],
        "the stamp is of another screen: {timing}"
    );
    let late_us = timing[3].as_i64().unwrap() - timing[2].as_i64().unwrap();
    eprintln!("mirror: 'Rest' put up {late_us} µs after its planned time");
    // Sent 300 ms ahead: put up on arrival it would be ~300 ms early. How late is the
    // machine's speed (printed).
    assert!(
        late_us > -CLOCK_TOLERANCE_US,
        "the mirror showed 'Rest' {late_us} µs before its time"
    );
    eprintln!("mirror: 'Get ready' to 'Rest' in {ready_to_rest:?} of wall time (the plan: 1.5 s)");
    // The plan, on the server clock: 'Rest' 1.5 s after 'Get ready' (read while it was up;
    // on a stalled page 'Rest' may already have replaced it).
    if ready[4] == "Get ready" {
        assert_eq!(
            ready[0], ready[1],
            "the stamp is of another screen: {ready}"
        );
        let ready_at = ready[2].as_i64().unwrap();
        assert!(
            ready[3].as_i64().unwrap() - ready_at > -CLOCK_TOLERANCE_US,
            "the mirror showed 'Get ready' before its time: {ready}"
        );
        assert_eq!(
            timing[2].as_i64().unwrap() - ready_at,
            1_500_000,
            "{ready} {timing}"
        );
    } else {
        eprintln!("mirror: 'Rest' was already up when 'Get ready' was read: {ready}");
    }

    server
        .handle()
        .stimulus()
        .control("e2e", ControlCommand::Stop);
    b.wait_for(
        "the mirror of the stop",
        "return document.querySelector('#mirror[data-screen=\"stopped\"]') !== null",
        Duration::from_secs(5),
    )
    .await
    .unwrap();

    // --- Session status: latency from publishing to the page showing it. --------------------
    let mut page_latencies_us = Vec::new();
    let mut wall_latencies_us = Vec::new();
    let mut ends_us = 0;
    for k in 0..5 {
        let now_us = hub.now_us();
        ends_us = now_us + 10_000_000;
        let since_us = now_us + k;
        let proposal = (k % 2 == 0).then_some("object sponge");
        let sent = Instant::now();
        let t_sent_us = hub.now_us();
        hub.set_session_status(status(now_us, since_us, proposal));
        let shown = format!("return document.body.dataset.sessionSinceUs === '{since_us}'");
        loop {
            if b.eval(&shown).await.unwrap() == serde_json::json!(true) {
                break;
            }
            assert!(
                sent.elapsed() < Duration::from_secs(5),
                "status {k} never shown"
            );
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        wall_latencies_us.push(sent.elapsed().as_micros() as i64);
        let shown_us = int(&b, "return document.body.dataset.sessionShownServerUs").await;
        page_latencies_us.push(shown_us - t_sent_us);
    }
    eprintln!(
        "session_status to DOM: page-stamped (server clock) {page_latencies_us:?} µs, \
         wall time with 5 ms polling {wall_latencies_us:?} µs"
    );
    let worst = page_latencies_us.iter().copied().max().unwrap();
    assert!(
        page_latencies_us.iter().all(|&l| l > -5_000),
        "a change shown before it was sent? {page_latencies_us:?}"
    );
    // Speed is printed, not asserted (issue 17): benches and the lab machine hold the budget.
    eprintln!(
        "session_status to DOM: worst {worst} µs against the lab's {LATENCY_BUDGET_US} µs target{}",
        if worst < LATENCY_BUDGET_US {
            ""
        } else {
            " (over it: a loaded machine?)"
        }
    );

    // The last status (k = 4) has a proposal: the panels show all of it.
    assert_eq!(text(&b, "#session-stage").await, "confirm");
    assert_eq!(text(&b, "#session-task").await, "WipeSpill");
    assert_eq!(text(&b, "#session-detail").await, "Clench if incorrect");
    assert_eq!(text(&b, "#session-proposal").await, "object sponge");
    assert_eq!(text(&b, "#mi-cv-accuracy").await, "81 %");
    assert_eq!(text(&b, "#emg-margin").await, "2.20 ×");
    assert_eq!(text(&b, "#mi2-cv-accuracy").await, "90 %");
    assert_eq!(text(&b, "#ssvep-cv-accuracy").await, "75 %");
    assert_eq!(
        int(&b, "return document.querySelectorAll('#skills li').length").await,
        2
    );
    let holds = b
        .eval("return [...document.querySelectorAll('#goal-atoms li')].map(l => l.dataset.holds)")
        .await
        .unwrap();
    assert_eq!(holds, serde_json::json!(["false", "true"]));
    // The countdown runs on the page's server-clock estimate: never ahead of the server's clock
    // (bracketed by server times read around each eval), and it counts down. How stale its
    // 100 ms readout is on a loaded page is printed.
    let read_left = "return document.getElementById('countdown').dataset.leftMs";
    let before_us = hub.now_us();
    let left0 = int(&b, read_left).await;
    let after_us = hub.now_us();
    let check_left = |left: i64, before_us: i64, after_us: i64| {
        let true_ms = |t_us: i64| (ends_us - t_us) / 1000;
        assert!(
            left >= true_ms(after_us) - CLOCK_TOLERANCE_US / 1000,
            "countdown {left} ms ahead of the server ({} ms left)",
            true_ms(after_us)
        );
        assert!(left <= 10_100, "countdown {left} ms of a 10 s deadline");
        eprintln!(
            "countdown: {left} ms, the server's {}..{} ms",
            true_ms(after_us),
            true_ms(before_us)
        );
    };
    check_left(left0, before_us, after_us);
    let deadline = Instant::now() + Duration::from_secs(20);
    let left1 = loop {
        tokio::time::sleep(Duration::from_millis(500)).await;
        let before_us = hub.now_us();
        let left = int(&b, read_left).await;
        let after_us = hub.now_us();
        if left < left0 {
            check_left(left, before_us, after_us);
            break left;
        }
        assert!(
            Instant::now() < deadline,
            "the countdown stays at {left} ms"
        );
    };
    eprintln!("countdown: {left0} ms, then {left1} ms");
    assert!(text(&b, "#countdown").await.ends_with(" s"));
    // Decoder bars, one group per decision, the decoded option marked, values as text.
    let bars = b
        .eval(
            "return [...document.querySelectorAll('#decoders .decision')].map(d => ({ \
               measure: d.dataset.measure, \
               n: d.querySelectorAll('.score-row').length, \
               decoded: [...d.querySelectorAll('.score-row')].findIndex(r => r.dataset.decoded === 'true'), \
               values: [...d.querySelectorAll('.value')].map(v => v.textContent), \
               widths: [...d.querySelectorAll('.fill')].map(f => f.style.width), \
               threshold: d.querySelector('.threshold') ? d.querySelector('.threshold').style.left : null }))",
        )
        .await
        .unwrap();
    eprintln!("decoder bars: {bars}");
    assert_eq!(bars[0]["measure"], "correlation");
    assert_eq!(bars[0]["n"], 3);
    assert_eq!(bars[0]["decoded"], 0);
    assert_eq!(
        bars[0]["values"],
        serde_json::json!(["0.44", "0.21", "0.12"])
    );
    assert_eq!(bars[0]["widths"][0], "44%");
    assert_eq!(bars[1]["values"], serde_json::json!(["81 %", "19 %"]));
    assert_eq!(bars[2]["measure"], "emg_ratio");
    assert_eq!(bars[2]["threshold"], "50%");
    // The bars are meters for assistive technology too, with their values in words.
    assert_eq!(
        b.eval("return [...document.querySelectorAll('#decoders [role=meter]')].map(m => m.getAttribute('aria-valuetext')).join(',')")
            .await
            .unwrap(),
        "0.44,0.21,0.12,81 %,19 %,0.40 ×"
    );
    // A waiting proposal offers accept / reject instead of the per-option overrides, and
    // lists the decision's options with the proposed one marked.
    assert_eq!(
        b.eval("return [!!document.getElementById('accept'), !!document.getElementById('reject'), document.querySelectorAll('button.override').length, \
                [...document.querySelectorAll('.decide .option')].map(o => o.textContent + ':' + o.dataset.proposed).join(',')]")
            .await
            .unwrap(),
        serde_json::json!([true, true, 0, "sponge:true,stain:false,bowl:false"])
    );
    // Without one, the options of the decision being made can be overridden.
    let mut what = status(hub.now_us(), 1, None);
    what.stage = "what".into();
    hub.set_session_status(what);
    b.wait_for(
        "override buttons for the decision being made",
        "return [...document.querySelectorAll('button.override')].map(b => b.textContent).join(',') === 'sponge,stain,bowl' \
         && !document.getElementById('accept')",
        Duration::from_secs(5),
    )
    .await
    .unwrap();

    // --- Controls: Pause reaches the server, which answers in the log. -----------------------
    let count_session_lines = "return [...document.querySelectorAll('#log .line .text')] \
        .filter(t => /session/i.test(t.textContent)).length";
    let before = int(&b, count_session_lines).await;
    click(&b, "#pause-session").await;
    b.wait_for(
        "the server's answer to pause_session in the dashboard log",
        &format!(
            "return ({}) > {before}",
            count_session_lines.trim_start_matches("return ")
        ),
        Duration::from_secs(5),
    )
    .await
    .unwrap();
    let last = b
        .eval(
            "const l = [...document.querySelectorAll('#log .line .text')] \
             .filter(t => /session/i.test(t.textContent)); return l[l.length - 1].textContent",
        )
        .await
        .unwrap();
    eprintln!("after Pause the log says: {last}");

    b.quit().await.unwrap();
    server.shutdown().await.unwrap();
}

/// The number of log lines on the dashboard containing `needle`.
fn count_log_lines(needle: &str) -> String {
    format!(
        "return [...document.querySelectorAll('#log .line .text')] \
         .filter(t => t.textContent.includes({needle:?})).length"
    )
}

/// Click `css` as a user would: scrolled to the middle of the window first, since WebDriver's
/// own scrolling puts it at the top edge, under the sticky header.
async fn click(b: &Browser, css: &str) {
    b.eval(&format!(
        "document.querySelector('{css}').scrollIntoView({{block: 'center'}})"
    ))
    .await
    .unwrap();
    b.client
        .find(Locator::Css(css))
        .await
        .unwrap()
        .click()
        .await
        .unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn start_session_runs_the_servers_session_and_the_header_stop_ends_it() {
    require_frontend_bundle().unwrap();
    let _one = ONE_BROWSER.lock().await;
    init_test_logging();
    let dir = std::env::temp_dir().join(format!("noir-e2e-dashboard-{}", std::process::id()));
    let models = dir.join("models");
    let server = TestServer::start_with(|c| {
        c.session.tasks_dir = workspace_root().join("config/tasks");
        c.session.models_dir = models.clone();
    })
    .await
    .unwrap();
    let b = Browser::launch().await.unwrap();
    b.client
        .goto(&server.handle().experimenter_url())
        .await
        .unwrap();
    b.wait_for("experimenter page connected", PAGE_CONNECTED, READY)
        .await
        .unwrap();
    let (_participant, _) = WsClient::join(&server.ws_url(), Role::Participant, None)
        .await
        .unwrap();
    click(&b, "#ack-photosensitivity").await;
    b.wait_for(
        "the mirror of the fixation screen",
        "return document.querySelector('#mirror[data-screen=\"fixation\"]') !== null",
        Duration::from_secs(5),
    )
    .await
    .unwrap();

    // Calibrate SSVEP runs the session's SSVEP calibration: its first cue is in the mirror;
    // the header's Stop ends it, and the session can start after it.
    click(&b, "#ssvep-calibration").await;
    b.wait_for(
        "the SSVEP calibration's first cue in the mirror",
        "const t = document.getElementById('mirror-text'); \
         return t && t.textContent.startsWith('Look at the ')",
        Duration::from_secs(10),
    )
    .await
    .unwrap();
    assert_eq!(
        int(&b, &count_log_lines("SSVEP calibration starts")).await,
        1
    );
    click(&b, "#stop").await;
    b.wait_for(
        "the SSVEP calibration's end in the log",
        &format!(
            "return ({}) > 0",
            count_log_lines("SSVEP calibration ended").trim_start_matches("return ")
        ),
        Duration::from_secs(10),
    )
    .await
    .unwrap();

    // The task field says WipeSpill unless changed: Start session starts it on the server,
    // which calibrates this new participant first (EMG: "Get ready", "Rest", ...).
    assert_eq!(
        b.eval("return document.getElementById('session-task-input').value")
            .await
            .unwrap(),
        "WipeSpill"
    );
    click(&b, "#start-session").await;
    b.wait_for(
        "the session's start in the log",
        &format!(
            "return ({}) > 0",
            count_log_lines("session of task WipeSpill starts").trim_start_matches("return ")
        ),
        Duration::from_secs(10),
    )
    .await
    .unwrap();
    b.wait_for(
        "the calibration's screens in the mirror",
        "const t = document.getElementById('mirror-text'); \
         return t && (t.textContent === 'Get ready' || t.textContent === 'Rest')",
        Duration::from_secs(10),
    )
    .await
    .unwrap();

    // The emergency stop in the header ends it, and the participant sees "Stopped".
    click(&b, "#stop").await;
    b.wait_for(
        "the session's end in the log",
        &format!(
            "return ({}) > 0",
            count_log_lines("session ended").trim_start_matches("return ")
        ),
        Duration::from_secs(10),
    )
    .await
    .unwrap();
    b.wait_for(
        "the mirror of the stop",
        "return document.querySelector('#mirror[data-screen=\"stopped\"]') !== null",
        Duration::from_secs(5),
    )
    .await
    .unwrap();

    b.quit().await.unwrap();
    server.shutdown().await.unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}

/// Text of `css`, or "" when it is not there.
async fn text_or_empty(b: &Browser, css: &str) -> String {
    b.eval(&format!(
        "const e = document.querySelector('{css}'); return e ? e.textContent : ''"
    ))
    .await
    .unwrap()
    .as_str()
    .unwrap_or_default()
    .to_owned()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_override_by_label_decides_the_object_the_session_goes_on_with() {
    require_frontend_bundle().unwrap();
    let _one = ONE_BROWSER.lock().await;
    init_test_logging();
    let dir = std::env::temp_dir().join(format!("noir-e2e-override-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let models = dir.join("models");
    let recordings = dir.join("recordings");
    // Short windows and calibration (as the demo e2e), and a confirmation long enough to click
    // in. The participant's models are fitted beforehand, offline on the simulator's clock, and
    // stored where the session looks for them: it skips the calibration.
    let server = TestServer::start_with(|c| {
        c.session.tasks_dir = workspace_root().join("config/tasks");
        c.session.models_dir = models.clone();
        c.recording.dir = recordings.clone();
        let s = &mut c.session;
        s.ssvep_window_s = 3.0;
        s.mi_instruction_s = 0.5;
        s.mi_window_s = 2.0;
        s.confirm_countdown_s = 4;
        s.calibration_blocks = 1;
        s.calibration_trials_per_class = 4;
        s.mi2_calibration_blocks = 1;
        s.mi2_calibration_trials_per_class = 4;
        s.calibration_cue_s = 2.5;
        s.calibration_record_s = 2.0;
        let mut fitted = noir_server::session::offline::calibrate(c).unwrap();
        // EMG (the shortest calibration) is left to the session: it runs through the page,
        // and the session waits for the experimenter to accept it.
        fitted.emg = None;
        fitted.save(&models, &c.session.participant).unwrap();
    })
    .await
    .unwrap();
    let b = Browser::launch().await.unwrap();
    b.client
        .goto(&server.handle().experimenter_url())
        .await
        .unwrap();
    b.wait_for("experimenter page connected", PAGE_CONNECTED, READY)
        .await
        .unwrap();
    // The participant's page in a headless Chromium of its own (as `noir demo` opens it): it
    // measures its refresh and shows the flicker.
    let _participant =
        noir_server::session::demo::open_headless(&server.handle().participant_url()).unwrap();
    let hub = std::sync::Arc::clone(server.handle().hub());
    let deadline = Instant::now() + Duration::from_secs(30);
    while hub.participant_ids().is_empty() {
        assert!(
            Instant::now() < deadline,
            "the participant page never joined"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    click(&b, "#ack-photosensitivity").await;

    // PourTea: the simulated participant wants the teapot first; both it and the cup are
    // offered.
    b.eval(
        "const i = document.getElementById('session-task-input'); \
            i.value = 'PourTea'; i.dispatchEvent(new Event('input'))",
    )
    .await
    .unwrap();
    click(&b, "#start-session").await;
    // The EMG calibration, then its review: the margin is the dashboard's proposal, and
    // nothing goes on until Accept.
    b.wait_for(
        "the calibration review's Accept",
        "const a = document.getElementById('accept'); \
         return a !== null && a.title.startsWith('accept: calibration: EMG margin ')",
        Duration::from_secs(60),
    )
    .await
    .unwrap();
    tokio::time::sleep(Duration::from_millis(500)).await;
    let screen = b
        .eval("return document.querySelector('#mirror')?.dataset.screen ?? ''")
        .await
        .unwrap();
    assert_ne!(
        screen, "flicker",
        "the session went on before the review was accepted"
    );
    click(&b, "#accept").await;
    // No MI calibration (the stored models): the flicker of the "what" decision.
    b.wait_for(
        "override buttons of the what decision, by object",
        "return [...document.querySelectorAll('.overrides[data-stage=\"what\"] button.override')] \
         .map(b => b.textContent).join(',') === 'teapot,cup'",
        Duration::from_secs(60),
    )
    .await
    .unwrap();
    let calibrations = count_log_lines("MI calibration");
    assert_eq!(int(&b, &calibrations).await, 0, "the session calibrated MI");
    let accepted = count_log_lines("calibration review: accepted");
    assert_eq!(int(&b, &accepted).await, 1, "the review's accept");
    // The mirror names the flickering objects by their scene ids.
    b.wait_for(
        "the mirror of the flicker, its targets by object",
        "const t = [...document.querySelectorAll('#mirror-targets li')].map(l => l.textContent); \
         return t.length === 2 && t.some(x => x.startsWith('teapot.n.01_1 · ')) \
                && t.some(x => x.startsWith('cup.n.01_1 · '))",
        Duration::from_secs(10),
    )
    .await
    .unwrap();
    let index = b
        .eval("return [...document.querySelectorAll('button.override')].find(b => b.textContent === 'cup').dataset.index")
        .await
        .unwrap();
    assert_eq!(index, "1", "the server lists the cup second");
    click(&b, "button.override[data-index=\"1\"]").await;

    // The override ends the flicker, and the experimenter's cup (not the attended teapot) is
    // their accept: no confirmation window, the session goes straight on with the cup.
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let detail = text_or_empty(&b, "#session-detail").await;
        if detail.starts_with("What to do with the cup?") {
            eprintln!("the session goes on: {detail}");
            break;
        }
        assert!(
            Instant::now() < deadline,
            "the session did not go on with the cup: stage {}, detail {detail:?}",
            text_or_empty(&b, "#session-stage").await
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let ended = count_log_lines("ends early");
    assert_eq!(int(&b, &ended).await, 1, "the flicker was not ended early");
    let confirms = count_log_lines("session confirm:");
    assert_eq!(
        int(&b, &confirms).await,
        0,
        "a confirmation window ran after the override"
    );
    let accepted = count_log_lines("accepted by them (no confirmation window)");
    assert_eq!(
        int(&b, &accepted).await,
        1,
        "the override's accept is not in the log"
    );
    // The how decision's options are the cup's skills, by their shown names.
    let skills = b
        .eval("return [...document.querySelectorAll('.overrides[data-stage=\"how\"] button.override')].map(b => b.textContent)")
        .await
        .unwrap();
    eprintln!("skills offered for the cup: {skills}");
    assert!(skills.as_array().is_some_and(|s| !s.is_empty()), "{skills}");
    let decided = count_log_lines("the experimenter decided option 1");
    assert!(
        int(&b, &decided).await >= 1,
        "the override is not in the log"
    );

    // An override while the MI screen of the how decision runs ends that screen at once: the
    // session goes on with the experimenter's skill, nothing is decoded.
    click(
        &b,
        ".overrides[data-stage=\"how\"] button.override[data-index=\"0\"]",
    )
    .await;
    let clicked = Instant::now();
    loop {
        let stage = text_or_empty(&b, "#session-stage").await;
        if stage != "how" {
            eprintln!(
                "after the how override, {:?} later: stage {stage}",
                clicked.elapsed()
            );
            break;
        }
        // A liveness bound: that the screen was ended, not run out, is the log line below.
        assert!(
            clicked.elapsed() < Duration::from_secs(20),
            "the stage never moved on after the override"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let screen_ended = count_log_lines("ended early: the experimenter decided");
    assert_eq!(
        int(&b, &screen_ended).await,
        1,
        "the MI screen was not ended"
    );
    let ranked = count_log_lines("session how: MI ranks");
    assert_eq!(
        int(&b, &ranked).await,
        0,
        "the how stage was decoded anyway"
    );
    assert_eq!(int(&b, &accepted).await, 2);

    click(&b, "#stop").await;
    b.wait_for(
        "the session's end in the log",
        &format!(
            "return ({}) > 0",
            count_log_lines("session ended").trim_start_matches("return ")
        ),
        Duration::from_secs(20),
    )
    .await
    .unwrap();
    b.quit().await.unwrap();
    server.shutdown().await.unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}
