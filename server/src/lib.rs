//! NOIR server: serves the participant and experimenter pages, hosts the websocket protocol and
//! keeps the one server clock every event is stamped with.
//!
//! `main.rs` is thin: it parses the CLI, loads [`Config`], and calls [`start`]. Tests call
//! [`start`] with port 0, or [`app`] for a `Router` without a socket.

pub mod acquisition;
pub mod camera;
pub mod config;
pub mod eval;
pub mod hub;
pub mod learning;
pub mod live;
pub mod perception;
pub mod recording;
pub mod session;
pub mod stimulus;
pub mod tasks;
pub mod ws;

use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use axum::extract::ws::WebSocketUpgrade;
use axum::extract::{ConnectInfo, Path as UrlPath, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use futures_util::StreamExt;
use noir_protocol::{LogLevel, MAX_MESSAGE_BYTES, PROTOCOL_VERSION, WS_PATH};
use thiserror::Error;
use tower_http::services::{ServeDir, ServeFile};
use tower_http::set_header::SetResponseHeaderLayer;

pub use config::{Config, ConfigError};
pub use hub::Hub;
pub use live::Live;
pub use stimulus::Stimulus;

/// Frames up to this size are read and then refused with an `oversized` error, keeping the
/// connection; only beyond it does the transport itself close the socket (code 1009).
const TRANSPORT_MAX_BYTES: usize = 16 * MAX_MESSAGE_BYTES;
/// How long shutdown waits for websocket tasks to send their goodbyes.
const SHUTDOWN_GRACE: Duration = Duration::from_secs(3);
/// Page paths that all serve `index.html`; the wasm app picks the page from the path.
pub const PAGE_PATHS: &[&str] = &["/", PARTICIPANT_PATH, "/experimenter"];
/// The participant page's path; its URL carries the pairing code as `#pair=CODE`.
pub const PARTICIPANT_PATH: &str = "/participant";

/// Shared by every request handler.
#[derive(Debug, Clone)]
pub struct AppState {
    pub hub: Arc<Hub>,
    /// Scenes, screens and the stimulus log.
    pub stimulus: Arc<Stimulus>,
    /// Exact `Origin` header values allowed to open the websocket.
    pub allowed_origins: Arc<Vec<String>>,
}

impl AppState {
    fn origin_allowed(&self, origin: &HeaderValue) -> bool {
        origin
            .to_str()
            .is_ok_and(|o| self.allowed_origins.iter().any(|a| a == o))
    }
}

/// Why the server could not start.
#[derive(Debug, Error)]
pub enum StartError {
    #[error(
        "config key `server.static_dir`: {path} has no index.html (run from the repository root, or set the key)"
    )]
    StaticDir { path: PathBuf },
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error("cannot create the experimenter token: {0}")]
    Random(String),
    #[error("config key `stimulus.startup_scene`: cannot make the {name} scene: {source}")]
    Scene {
        name: String,
        source: stimulus::SceneError,
    },
    #[error(transparent)]
    Session(#[from] live::SessionError),
}

/// The HTTP routes: pages, static files, the websocket, scene images, and a small status
/// endpoint.
pub fn app(state: AppState, static_dir: &Path) -> Router {
    let index = ServeFile::new(static_dir.join("index.html"));
    let mut router = Router::new()
        .route(WS_PATH, get(ws_handler))
        .route("/api/status", get(status_handler))
        .route("/scenes/{file}", get(scene_handler));
    for path in PAGE_PATHS {
        router = router.route_service(path, index.clone());
    }
    router
        .fallback_service(ServeDir::new(static_dir))
        // Cross-origin isolation gives the pages a 5 µs performance.now() instead of 100 µs.
        .layer(SetResponseHeaderLayer::overriding(
            header::HeaderName::from_static("cross-origin-opener-policy"),
            HeaderValue::from_static("same-origin"),
        ))
        .layer(SetResponseHeaderLayer::overriding(
            header::HeaderName::from_static("cross-origin-embedder-policy"),
            HeaderValue::from_static("require-corp"),
        ))
        .layer(SetResponseHeaderLayer::if_not_present(
            header::CACHE_CONTROL,
            HeaderValue::from_static("no-cache"),
        ))
        .with_state(state)
}

async fn status_handler(State(state): State<AppState>) -> impl IntoResponse {
    let rows = state.hub.snapshot();
    axum::Json(serde_json::json!({
        "protocol_version": PROTOCOL_VERSION,
        "server_run_id": state.hub.run_id(),
        "t_server_us": state.hub.now_us(),
        "n_clients": rows.iter().filter(|r| r.state == noir_protocol::ConnectionState::Connected).count(),
    }))
}

/// `GET /scenes/{id}.png`: a stored scene's image (the URL in its `SceneInfo`).
async fn scene_handler(State(state): State<AppState>, UrlPath(file): UrlPath<String>) -> Response {
    let png = stimulus::scene::parse_scene_file(&file).and_then(|id| state.stimulus.scene_png(id));
    match png {
        Some(bytes) => (
            [(header::CONTENT_TYPE, HeaderValue::from_static("image/png"))],
            bytes,
        )
            .into_response(),
        None => (
            StatusCode::NOT_FOUND,
            format!(
                "no scene {file:?} on this server: scene images are /scenes/ID.png for the ids \
                 sent in load_scene\n"
            ),
        )
            .into_response(),
    }
}

async fn ws_handler(
    ws: WebSocketUpgrade,
    State(state): State<AppState>,
    ConnectInfo(peer): ConnectInfo<SocketAddr>,
    headers: HeaderMap,
) -> Response {
    // Browsers always send Origin; tools without one (tests, scripts) are not a CSRF vector.
    if let Some(origin) = headers.get(header::ORIGIN)
        && !state.origin_allowed(origin)
    {
        let shown = String::from_utf8_lossy(origin.as_bytes()).into_owned();
        // The address only in the server's debug log (privacy), never the dashboard's.
        tracing::debug!(%peer, "origin refused");
        state.hub.log(
            LogLevel::Warn,
            format!(
                "refused a websocket: origin {:?} is not allowed",
                ws::clip_client_text(&shown)
            ),
        );
        let body = format!(
            "origin {shown:?} may not open the NOIR websocket; add it to server.allowed_origins\n"
        );
        return (StatusCode::FORBIDDEN, body).into_response();
    }
    // A flood of connections must not starve the participant's and the experimenter's.
    let open = state.hub.active_connections();
    if open >= ws::MAX_CONNECTIONS {
        tracing::warn!(%peer, open, "refused a websocket: at the connection cap");
        let body = format!(
            "the server already holds {open} websockets (at most {}); close one first\n",
            ws::MAX_CONNECTIONS
        );
        return (StatusCode::SERVICE_UNAVAILABLE, body).into_response();
    }
    let stimulus = Arc::clone(&state.stimulus);
    ws.max_message_size(TRANSPORT_MAX_BYTES)
        .max_frame_size(TRANSPORT_MAX_BYTES)
        .on_upgrade(move |socket| async move {
            let (sink, stream) = socket.split();
            ws::run_connection(stimulus, sink, stream, peer.to_string()).await;
        })
}

/// A running server.
#[derive(Debug)]
pub struct ServerHandle {
    local_addr: SocketAddr,
    hub: Arc<Hub>,
    stimulus: Arc<Stimulus>,
    live: Arc<Live>,
    sessions: Arc<session::manager::SessionManager>,
    token: String,
    pairing_code: Option<String>,
    serve: tokio::task::JoinHandle<std::io::Result<()>>,
}

impl ServerHandle {
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    pub fn hub(&self) -> &Arc<Hub> {
        &self.hub
    }

    /// Scenes, the photosensitivity gate, runs and the stimulus log.
    pub fn stimulus(&self) -> &Arc<Stimulus> {
        &self.stimulus
    }

    /// The live session: the EEG ring (`live().eeg()`), the recording (`live().recorder()`),
    /// the simulated participant's intent.
    pub fn live(&self) -> &Arc<Live> {
        &self.live
    }

    /// The sessions the dashboard starts (`noir demo --participant person` starts one too).
    pub fn sessions(&self) -> &Arc<session::manager::SessionManager> {
        &self.sessions
    }

    pub fn experimenter_token(&self) -> &str {
        &self.token
    }

    /// Base URL a browser on this machine uses (loopback even when bound to all interfaces).
    pub fn base_url(&self) -> String {
        let ip = match self.local_addr.ip() {
            IpAddr::V4(ip) if ip.is_unspecified() => IpAddr::V4(Ipv4Addr::LOCALHOST),
            IpAddr::V6(ip) if ip.is_unspecified() => IpAddr::V6(Ipv6Addr::LOCALHOST),
            ip => ip,
        };
        format!("http://{}", SocketAddr::new(ip, self.local_addr.port()))
    }

    /// With the pairing code in the fragment (when pairing is on), which browsers never send
    /// to the server, so it stays out of HTTP logs and `Referer` headers like the token.
    pub fn participant_url(&self) -> String {
        match &self.pairing_code {
            Some(code) => format!("{}{PARTICIPANT_PATH}#pair={code}", self.base_url()),
            None => format!("{}{PARTICIPANT_PATH}", self.base_url()),
        }
    }

    /// The code a participant's hello must carry (`None`: pairing is off).
    pub fn pairing_code(&self) -> Option<&str> {
        self.pairing_code.as_deref()
    }

    /// Carries the token in the fragment, which browsers never send to the server or log.
    pub fn experimenter_url(&self) -> String {
        format!("{}/experimenter#token={}", self.base_url(), self.token)
    }

    /// Say goodbye to every client, stop accepting, and wait for the connections to close.
    pub async fn shutdown(self) -> std::io::Result<()> {
        self.hub.begin_shutdown();
        let served = self
            .serve
            .await
            .unwrap_or_else(|e| Err(std::io::Error::other(e)));
        let deadline = tokio::time::Instant::now() + SHUTDOWN_GRACE;
        while self.hub.active_connections() > 0 && tokio::time::Instant::now() < deadline {
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        // After the goodbyes, so they are in the recording; joins threads, so off the runtime.
        let live = Arc::clone(&self.live);
        if let Err(e) = tokio::task::spawn_blocking(move || live.shutdown()).await {
            tracing::error!("closing the session failed: {e}");
        }
        served
    }
}

fn random_hex(n_bytes: usize) -> Result<String, StartError> {
    let mut bytes = vec![0u8; n_bytes];
    getrandom::fill(&mut bytes).map_err(|e| StartError::Random(e.to_string()))?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

/// The origins a browser page served by this server presents.
fn own_origins(bind: IpAddr, port: u16) -> Vec<String> {
    let mut hosts = vec![
        "127.0.0.1".to_owned(),
        "localhost".to_owned(),
        "[::1]".to_owned(),
    ];
    if !bind.is_unspecified() && !bind.is_loopback() {
        hosts.push(match bind {
            IpAddr::V4(ip) => ip.to_string(),
            IpAddr::V6(ip) => format!("[{ip}]"),
        });
    }
    hosts
        .into_iter()
        .map(|h| format!("http://{h}:{port}"))
        .collect()
}

/// The simulator camera on the embedded default workspace.
fn sim_camera() -> Result<camera::robot_view::SimCamera, StartError> {
    let fail = |reason: String| StartError::Scene {
        name: "sim".into(),
        source: stimulus::SceneError::Capture {
            source_name: "sim camera".into(),
            reason,
        },
    };
    let scene = camera::robot_view::default_scene();
    let sim = noir_robot::FrankaSim::new(&scene).map_err(|e| fail(e.to_string()))?;
    let cam = camera::Camera::new(640, 480).map_err(|e| fail(e.to_string()))?;
    Ok(camera::robot_view::SimCamera::new(
        cam,
        Arc::new(std::sync::Mutex::new(sim)),
        scene.table,
    ))
}

/// Bind, then serve in the background until [`ServerHandle::shutdown`].
pub async fn start(config: &Config) -> Result<ServerHandle, StartError> {
    let static_dir = config.server.static_dir.clone();
    if !static_dir.join("index.html").is_file() {
        let path = std::path::absolute(&static_dir).unwrap_or(static_dir);
        return Err(StartError::StaticDir { path });
    }
    if !static_dir.join("pkg").join("noir_frontend.js").is_file() {
        tracing::warn!(
            "{} has no built frontend (pkg/noir_frontend.js): run scripts/build-web",
            static_dir.display()
        );
    }
    let addr = SocketAddr::new(config.server.bind, config.server.port);
    let listener = tokio::net::TcpListener::bind(addr)
        .await
        .map_err(|source| StartError::Bind { addr, source })?;
    let local_addr = listener
        .local_addr()
        .map_err(|source| StartError::Bind { addr, source })?;

    let token = match config.server.experimenter_token.as_str() {
        "" => random_hex(16)?,
        t => t.to_owned(),
    };
    let pairing_code = match (
        config.server.participant_pairing,
        config.server.participant_pairing_code.as_str(),
    ) {
        (false, _) => {
            tracing::warn!(
                "participant pairing is off: any socket may say it is the participant page"
            );
            None
        }
        (true, "") => Some(random_hex(8)?),
        (true, code) => Some(code.to_owned()),
    };
    let hub = Arc::new(
        Hub::new(token.clone(), config.clock.ping_interval_ms, random_hex(8)?)
            .with_pairing_code(pairing_code.clone()),
    );
    let stimulus = Stimulus::new(Arc::clone(&hub), &config.stimulus);
    let scene_error = |source| StartError::Scene {
        name: "tabletop".into(),
        source,
    };
    let startup_scene = match config.stimulus.startup_scene.as_str() {
        "tabletop" => Some(
            stimulus
                .add_scene(&stimulus::Tabletop)
                .map_err(scene_error)?,
        ),
        "sim" => Some(
            stimulus
                .add_scene(&sim_camera()?)
                .map_err(|source| StartError::Scene {
                    name: "sim".into(),
                    source,
                })?,
        ),
        _ => None,
    };
    // Before anything is logged or sent, so the recording has all of it.
    let live = Live::start(config, &hub, startup_scene.as_ref())?;
    if let Some(info) = &startup_scene {
        stimulus
            .set_current_scene(info.scene_id)
            .map_err(scene_error)?;
    }
    let mut allowed_origins = own_origins(config.server.bind, local_addr.port());
    allowed_origins.extend(config.server.allowed_origins.iter().cloned());
    let state = AppState {
        hub: Arc::clone(&hub),
        stimulus: Arc::clone(&stimulus),
        allowed_origins: Arc::new(allowed_origins),
    };
    let router = app(state, &static_dir);

    let manager = Arc::new(session::manager::SessionManager::new(
        Arc::clone(&hub),
        Arc::clone(&stimulus),
        Arc::clone(&live),
        config.clone(),
    ));
    hub.set_session_control(Arc::new(session::manager::Controls(Arc::clone(&manager))));
    tokio::spawn(live::preview::run(
        Arc::clone(&hub),
        Arc::clone(live.eeg()),
        config.eeg.clone(),
    ));
    let mut stop = hub.subscribe_shutdown();
    let serve = tokio::spawn(async move {
        axum::serve(
            listener,
            router.into_make_service_with_connect_info::<SocketAddr>(),
        )
        .with_graceful_shutdown(async move {
            let _ = stop.wait_for(|stop| *stop).await;
        })
        .await
    });
    tracing::info!(%local_addr, run_id = hub.run_id(), "NOIR server listening");
    Ok(ServerHandle {
        local_addr,
        hub,
        stimulus,
        live,
        sessions: manager,
        token,
        pairing_code,
        serve,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn own_origins_cover_loopback_names() {
        let o = own_origins("127.0.0.1".parse().unwrap(), 8080);
        assert!(o.contains(&"http://127.0.0.1:8080".to_owned()));
        assert!(o.contains(&"http://localhost:8080".to_owned()));
        let o = own_origins("192.168.1.5".parse().unwrap(), 80);
        assert!(o.contains(&"http://192.168.1.5:80".to_owned()));
    }

    #[test]
    fn tokens_are_random_hex() {
        let a = random_hex(16).unwrap();
        assert_eq!(a.len(), 32);
        assert!(a.chars().all(|c| c.is_ascii_hexdigit()));
        assert_ne!(a, random_hex(16).unwrap());
    }
}
