//! Both pages in Debian's headless Chromium against the real server: they connect, the dashboard
//! lists the participant, the clocks agree, the canvas shows the fixation cross, control reaches
//! the participant, and pages reconnect on their own.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)] // test code

use std::time::{Duration, Instant};

use fantoccini::Locator;
use noir_e2e::{Browser, TestServer, init_test_logging, require_frontend_bundle, screenshot_stats};
use noir_protocol::{ConnectionState, ControlCommand, Role};

/// Browser tests share two cores; run them one at a time so the printed timings mean something.
/// What is asserted does not depend on the machine's speed (issue 17): waits are liveness
/// bounds many times what they take.
static ONE_BROWSER: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

const READY: Duration = Duration::from_secs(30);

const PAGE_CONNECTED: &str = "return document.body.dataset.noirReady === '1' \
    && document.body.dataset.connection === 'connected' && document.body.dataset.clientId";

fn row_js(client_id: &str, extra: &str) -> String {
    format!(
        "return document.querySelector('tr.client[data-client-id=\"{client_id}\"]{extra}') !== null"
    )
}

fn acknowledge_photosensitivity(server: &TestServer) {
    server
        .handle()
        .stimulus()
        .control("e2e", ControlCommand::AcknowledgePhotosensitivity);
}

fn as_str(v: &serde_json::Value) -> String {
    v.as_str()
        .map(str::to_owned)
        .unwrap_or_else(|| v.to_string())
}

/// Open `url` in the current window and wait until the page is connected; its client id.
async fn open_connected(b: &Browser, what: &str, url: &str) -> String {
    b.client.goto(url).await.unwrap();
    as_str(&b.wait_for(what, PAGE_CONNECTED, READY).await.unwrap())
}

/// Frames the current page renders in one second, by its `framesRendered` hook.
/// The page keeps drawing: wait until it has rendered at least `n` more frames (within a
/// liveness bound) and print the rate it did it at, which is the machine's speed, not the page's.
async fn keeps_drawing(b: &Browser, n: u64, what: &str) {
    let read = || async {
        let v = b
            .eval("return document.body.dataset.framesRendered")
            .await
            .unwrap();
        as_str(&v).parse::<u64>().unwrap_or(0)
    };
    let f0 = read().await;
    let t0 = Instant::now();
    loop {
        tokio::time::sleep(Duration::from_millis(200)).await;
        let f = read().await;
        if f >= f0 + n {
            let fps = (f - f0) as f64 / t0.elapsed().as_secs_f64();
            eprintln!(
                "{what}: {} frames in {:?} ({fps:.1} fps)",
                f - f0,
                t0.elapsed()
            );
            return;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "{what}: only {} frames in 30 s",
            f - f0
        );
    }
}

/// A loopback clock estimate this uncertain means the sync is broken, not slow (it is a few
/// hundred µs idle, milliseconds on loaded cores; printed).
const MAX_UNCERTAINTY_US: i64 = 1_000_000;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pages_connect_sync_render_and_reconnect() {
    require_frontend_bundle().unwrap();
    let _one = ONE_BROWSER.lock().await;
    init_test_logging();
    let server = TestServer::start().await.unwrap();
    // Past the photosensitivity warning: the participant rests on the fixation cross.
    acknowledge_photosensitivity(&server);
    let hub = std::sync::Arc::clone(server.handle().hub());
    let b = Browser::launch().await.unwrap();

    // Participant in the first window.
    let pid = open_connected(
        &b,
        "participant page connected",
        &server.handle().participant_url(),
    )
    .await;
    let participant_win = b.client.window().await.unwrap();
    assert_eq!(
        b.eval("return document.body.dataset.page").await.unwrap(),
        "participant"
    );
    // The server's COOP/COEP headers make the page cross-origin isolated (5 µs timers).
    assert_eq!(
        b.eval("return window.crossOriginIsolated").await.unwrap(),
        true
    );
    // No WebGPU flags were given, so no adapter: the WebGL2 fallback must be in use.
    assert_eq!(
        b.eval("return document.body.dataset.backend")
            .await
            .unwrap(),
        "webgl2"
    );

    // Experimenter in a second window.
    let win = b.client.new_window(false).await.unwrap();
    b.client.switch_to_window(win.handle.clone()).await.unwrap();
    let experimenter_win = win.handle;
    open_connected(
        &b,
        "experimenter page connected",
        &server.handle().experimenter_url(),
    )
    .await;
    assert_eq!(
        b.eval("return document.body.dataset.page").await.unwrap(),
        "experimenter"
    );

    // The dashboard lists the participant, connected, with a clock report.
    b.wait_for(
        "dashboard row of the participant",
        &row_js(
            &pid,
            "[data-role=\"participant\"][data-state=\"connected\"]",
        ),
        Duration::from_secs(5),
    )
    .await
    .unwrap();
    // Let the initial burst of pings finish, then read the participant's uncertainty there.
    tokio::time::sleep(Duration::from_secs(2)).await;
    let unc = b
        .wait_for(
            "participant clock uncertainty on the dashboard",
            &format!(
                "const r = document.querySelector('tr.client[data-client-id=\"{pid}\"]'); \
                 return r && r.dataset.uncertaintyUs"
            ),
            Duration::from_secs(5),
        )
        .await
        .unwrap();
    let unc_us: i64 = as_str(&unc).parse().unwrap();
    eprintln!("participant clock offset uncertainty on loopback: {unc_us} µs");
    assert!(
        unc_us > 0 && unc_us < MAX_UNCERTAINTY_US,
        "uncertainty {unc_us} µs"
    );
    let own: i64 = as_str(
        &b.eval("return document.body.dataset.clockUncertaintyUs")
            .await
            .unwrap(),
    )
    .parse()
    .unwrap();
    eprintln!("experimenter clock offset uncertainty on loopback: {own} µs");
    assert!(
        own > 0 && own < MAX_UNCERTAINTY_US,
        "experimenter uncertainty {own} µs"
    );

    // The offset is right, not just confident: the page's clock mapped by it lands between two
    // server clock reads that bracket the read of the page's clock.
    b.client
        .switch_to_window(participant_win.clone())
        .await
        .unwrap();
    let pid_num: u64 = pid.parse().unwrap();
    let row = hub
        .snapshot()
        .into_iter()
        .find(|r| r.client_id == pid_num)
        .unwrap();
    let clock = row.clock.unwrap();
    let before_us = hub.now_us();
    let page_ms = b
        .eval("return performance.now()")
        .await
        .unwrap()
        .as_f64()
        .unwrap();
    let after_us = hub.now_us();
    let mapped_us = clock.server_from_client_us((page_ms * 1000.0).round() as i64);
    eprintln!(
        "page clock mapped to server time: {mapped_us} µs, bracket [{before_us}, {after_us}] µs ±{} µs",
        clock.uncertainty_us
    );
    assert!(
        mapped_us >= before_us - clock.uncertainty_us
            && mapped_us <= after_us + clock.uncertainty_us,
        "mapped {mapped_us} not in [{before_us}, {after_us}] ± {}",
        clock.uncertainty_us
    );

    // The canvas is not blank: a bright fixation cross at the centre on a darker background,
    // and frames keep coming, reported to the server with server-time stamps.
    let shot = screenshot_stats(&b.client.screenshot().await.unwrap()).unwrap();
    eprintln!("participant screenshot: {shot:?}");
    assert!(
        shot.centre_rgb.iter().all(|&c| c > 200),
        "centre not bright: {shot:?}"
    );
    assert!(
        shot.corner_rgb.iter().any(|&c| c < 160),
        "corner not background: {shot:?}"
    );
    assert!(shot.n_bright > 200, "cross too small: {shot:?}");
    assert!(
        shot.n_bright < (shot.width * shot.height / 10) as usize,
        "mostly bright: {shot:?}"
    );
    // It keeps drawing (not a speed test: a software renderer on a busy 2-core machine manages
    // 17 to 60 frames a second).
    keeps_drawing(&b, 30, "fixation cross").await;
    let frames = hub
        .snapshot()
        .into_iter()
        .find(|r| r.client_id == pid_num)
        .unwrap()
        .frames;
    let frames = frames.expect("participant sent no frame report");
    assert!(frames.n_frames > 0 && frames.t_last_server_us >= frames.t_first_server_us);

    // Control: the experimenter sets the participant's status line.
    b.client
        .switch_to_window(experimenter_win.clone())
        .await
        .unwrap();
    let input = b.client.find(Locator::Css("#status-text")).await.unwrap();
    input.send_keys("Look at the red cup").await.unwrap();
    b.client
        .find(Locator::Css("#send-status"))
        .await
        .unwrap()
        .click()
        .await
        .unwrap();
    b.client
        .switch_to_window(participant_win.clone())
        .await
        .unwrap();
    b.wait_for(
        "status line on the participant page",
        "return document.getElementById('status').textContent.includes('Look at the red cup')",
        Duration::from_secs(5),
    )
    .await
    .unwrap();

    // Kill the participant page; the dashboard marks it disconnected.
    b.client.close_window().await.unwrap();
    b.client
        .switch_to_window(experimenter_win.clone())
        .await
        .unwrap();
    b.wait_for(
        "dashboard marks the closed participant disconnected",
        &row_js(&pid, "[data-state=\"disconnected\"]"),
        Duration::from_secs(5),
    )
    .await
    .unwrap();

    // Restart it: a new participant page is connected and listed (a fresh page loads and
    // compiles the bundle, about a second idle; the bounds are liveness, the time is printed).
    let win = b.client.new_window(false).await.unwrap();
    b.client.switch_to_window(win.handle.clone()).await.unwrap();
    let t0 = Instant::now();
    b.client
        .goto(&server.handle().participant_url())
        .await
        .unwrap();
    let new_pid = loop {
        let row = hub.snapshot().into_iter().find(|r| {
            r.role == Role::Participant
                && r.state == ConnectionState::Connected
                && r.client_id != pid_num
        });
        if let Some(row) = row {
            break row.client_id;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "participant page not back within 30 s"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    eprintln!(
        "restarted participant page connected after {:?}",
        t0.elapsed()
    );
    b.client.switch_to_window(experimenter_win).await.unwrap();
    b.wait_for(
        "dashboard lists the restarted participant",
        &row_js(&new_pid.to_string(), "[data-state=\"connected\"]"),
        Duration::from_secs(30),
    )
    .await
    .unwrap();
    eprintln!(
        "restarted participant listed on the dashboard after {:?}",
        t0.elapsed()
    );

    b.quit().await.unwrap();
    server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pages_reconnect_after_a_server_restart() {
    require_frontend_bundle().unwrap();
    let _one = ONE_BROWSER.lock().await;
    init_test_logging();
    let server = TestServer::start().await.unwrap();
    // Past the photosensitivity warning: the participant rests on the fixation cross.
    acknowledge_photosensitivity(&server);
    let port = server.addr().port();
    let b = Browser::launch().await.unwrap();
    open_connected(
        &b,
        "participant page connected",
        &server.handle().participant_url(),
    )
    .await;
    let participant_win = b.client.window().await.unwrap();
    let win = b.client.new_window(false).await.unwrap();
    b.client.switch_to_window(win.handle.clone()).await.unwrap();
    open_connected(
        &b,
        "experimenter page connected",
        &server.handle().experimenter_url(),
    )
    .await;

    server.shutdown().await.unwrap();
    b.wait_for(
        "experimenter page shows it is reconnecting",
        "return document.body.dataset.connection === 'reconnecting' \
         && document.getElementById('connection').textContent.includes('reconnecting')",
        Duration::from_secs(5),
    )
    .await
    .unwrap();

    let server = TestServer::start_on(port).await.unwrap();
    let t0 = Instant::now();
    let hub = std::sync::Arc::clone(server.handle().hub());
    loop {
        let rows = hub.snapshot();
        let connected = |role| {
            rows.iter()
                .any(|r| r.role == role && r.state == ConnectionState::Connected)
        };
        if connected(Role::Participant) && connected(Role::Experimenter) {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "pages did not reconnect: {rows:?}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    eprintln!(
        "both pages reconnected {:?} after the server came back",
        t0.elapsed()
    );
    b.wait_for(
        "experimenter page connected again",
        PAGE_CONNECTED,
        Duration::from_secs(5),
    )
    .await
    .unwrap();
    b.client.switch_to_window(participant_win).await.unwrap();
    b.wait_for(
        "participant page connected again",
        PAGE_CONNECTED,
        Duration::from_secs(5),
    )
    .await
    .unwrap();
    b.quit().await.unwrap();
    server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn participant_takes_webgpu_when_offered_and_survives_losing_its_device() {
    require_frontend_bundle().unwrap();
    let _one = ONE_BROWSER.lock().await;
    init_test_logging();
    let server = TestServer::start().await.unwrap();
    // Past the photosensitivity warning: the participant rests on the fixation cross.
    acknowledge_photosensitivity(&server);
    let hub = std::sync::Arc::clone(server.handle().hub());
    let b = Browser::launch_with_webgpu().await.unwrap();
    let pid = open_connected(
        &b,
        "participant page connected",
        &server.handle().participant_url(),
    )
    .await;
    let pid: u64 = pid.parse().unwrap();
    // With an adapter on offer the page must have taken the WebGPU path first.
    let t0 = Instant::now();
    while !hub
        .subscribe_log()
        .0
        .iter()
        .any(|l| l.text.contains("renders with webgpu"))
    {
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "the page never reported a WebGPU renderer"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    // Headless Chromium's software WebGPU loses ("destroys") the device right after creation,
    // after which nothing drawn reaches the screen and no call fails. The page must notice,
    // say so, and go on drawing with WebGL2; where WebGPU works, it stays on WebGPU.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let lost = b
        .eval("return document.body.dataset.gpuDeviceLost || ''")
        .await
        .unwrap();
    let lost = as_str(&lost);
    eprintln!("WebGPU device lost: {lost:?}");
    let want = if lost.is_empty() { "webgpu" } else { "webgl2" };
    b.wait_for(
        "the renderer backend the page settles on",
        &format!("return document.body.dataset.backend === '{want}'"),
        Duration::from_secs(5),
    )
    .await
    .unwrap();
    // It keeps drawing, as above.
    keeps_drawing(&b, 30, want).await;
    let row = hub
        .snapshot()
        .into_iter()
        .find(|r| r.client_id == pid)
        .unwrap();
    assert_eq!(row.renderer.map(|r| r.backend).as_deref(), Some(want));
    if want == "webgl2" {
        // After the switch, pixels reach the screen again.
        let shot = screenshot_stats(&b.client.screenshot().await.unwrap()).unwrap();
        assert!(
            shot.centre_rgb.iter().all(|&c| c > 200),
            "no cross after recovery: {shot:?}"
        );
    }
    b.quit().await.unwrap();
    server.shutdown().await.unwrap();
}
