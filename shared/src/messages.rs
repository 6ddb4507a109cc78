//! The message types. Internally tagged (`"type": "clock_ping"`), snake_case, integer microseconds.

use serde::{Deserialize, Serialize};

use crate::PROTOCOL_VERSION;
use crate::clock::ClockEstimate;
use crate::stimulus::{
    CursorAxis, CursorPosition, FlickerMode, FrameRecord, MiCue, RefreshReport, Rle, SceneObject,
    Screen, StimulusStyle,
};

/// Server-assigned id of one websocket connection; unique for the server's lifetime.
pub type ClientId = u64;

/// What a connection may do. Chosen in [`ClientMessage::Hello`].
#[derive(Serialize, Deserialize, Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// The person wearing the cap: receives stimuli, reports frames and acks, cannot control.
    Participant,
    /// The lab operator: controls the session, sees every client. Needs the experimenter token.
    Experimenter,
}

/// Every frame the server sends.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq)]
pub struct ServerEvent {
    /// Protocol version, [`PROTOCOL_VERSION`].
    pub v: u32,
    /// When the server sent this, on its one monotonic clock (µs since server start).
    pub t_server_us: i64,
    #[serde(flatten)]
    pub msg: ServerMessage,
}

impl ServerEvent {
    pub fn new(t_server_us: i64, msg: ServerMessage) -> Self {
        Self {
            v: PROTOCOL_VERSION,
            t_server_us,
            msg,
        }
    }
}

/// Every frame a client sends.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq)]
pub struct ClientEnvelope {
    /// Protocol version, [`PROTOCOL_VERSION`].
    pub v: u32,
    #[serde(flatten)]
    pub msg: ClientMessage,
}

impl ClientEnvelope {
    pub fn new(msg: ClientMessage) -> Self {
        Self {
            v: PROTOCOL_VERSION,
            msg,
        }
    }
}

/// Server to client.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ServerMessage {
    /// Answer to a valid `hello`: the connection is now joined with this role.
    Welcome {
        client_id: ClientId,
        role: Role,
        /// Random id of this server run; a client seeing a new one knows the server restarted.
        server_run_id: String,
        /// How often the client should repeat its clock ping once synchronised.
        clock_ping_interval_ms: u32,
    },
    /// Answer to a `clock_ping`: the NTP-style t1 (receive) and t2 (transmit) server stamps.
    ClockPong {
        seq: u32,
        /// t0, echoed from the ping.
        t_client_tx_us: i64,
        /// t1: when the server read the ping.
        t_server_rx_us: i64,
        /// t2: when the server wrote this pong (equal to the envelope's `t_server_us`).
        t_server_tx_us: i64,
    },
    /// Participant: show this text in the status line, then `ack` with the time it was shown.
    ShowStatus { seq: u32, text: String },
    /// Participant: the page's colours (on join, and whenever they change).
    SetStyle { style: StimulusStyle },
    /// Participant: fetch this scene's image and decode its masks, then `scene_loaded`.
    LoadScene { scene: SceneInfo },
    /// Participant: show `screen` on the first frame presented at or after `at_server_us` (at
    /// once when absent), then `screen_shown` with that frame's time.
    ShowScreen {
        seq: u32,
        screen: Screen,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        at_server_us: Option<i64>,
    },
    /// Participant: measure the refresh rate over `duration_ms` of frames, then
    /// `refresh_measured`.
    MeasureRefresh { seq: u32, duration_ms: u32 },
    /// Experimenter: the state of every client the server knows.
    Dashboard { clients: Vec<ClientSummary> },
    /// Experimenter: one line for the log pane. A dashboard that joins first gets the recent
    /// backlog, so `t_logged_us` (when it happened) can be well before `t_server_us` (when sent).
    Log {
        level: LogLevel,
        text: String,
        t_logged_us: i64,
    },
    /// Something the client sent was refused. The connection stays open unless noted.
    Error { code: ErrorCode, message: String },
    /// The server is shutting down; the client should reconnect with backoff.
    Goodbye { reason: String },
    /// Experimenter: the running session (stage, countdown, decoders, skills, goal), on change.
    SessionStatus {
        /// Boxed: the largest message by far, sent at most 10 times a second.
        status: Box<crate::session::SessionStatus>,
    },
    /// Experimenter: a copy of every `show_screen` sent to the participants (the dashboard's
    /// mirror of the participant's screen), with the current scene's image (the camera view).
    ScreenMirror {
        seq: u32,
        screen: Screen,
        at_server_us: Option<i64>,
        scene_image_url: Option<String>,
        /// A flicker screen's scene objects by id, in scene order: what each target's
        /// `object_index` points at (empty for other screens).
        #[serde(default)]
        scene_object_ids: Vec<String>,
    },
    /// Experimenter: new EEG samples for the live traces, several times a second.
    EegPreview { preview: crate::session::EegPreview },
}

/// Client to server.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ClientMessage {
    /// First message of every connection.
    Hello {
        role: Role,
        /// Experimenter token; ignored for participants.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        token: Option<String>,
        /// Free text shown on the dashboard (e.g. "participant page").
        client_name: String,
    },
    /// NTP-style request, repeated by each client; answered by `clock_pong`.
    ClockPing { seq: u32, t_client_tx_us: i64 },
    /// The client's current clock estimate, sent after each update; shown on the dashboard.
    ClockReport { estimate: ClockEstimate },
    /// Which graphics path the page renders with.
    RendererInfo { info: RendererInfo },
    /// Frames presented since the previous report, stamped in server time.
    FrameReport { stats: FrameStats },
    /// A `show_status` (or later a cue) became visible at `t_shown_server_us`.
    Ack { seq: u32, t_shown_server_us: i64 },
    /// A key went down on the page.
    KeyPressed { key: String, t_server_us: i64 },
    /// The page became hidden or visible (tab switch, minimise): stimuli were not seen meanwhile.
    VisibilityChanged { hidden: bool, t_server_us: i64 },
    /// The scene `scene_id` is ready to show, or could not be loaded (`error`).
    SceneLoaded {
        scene_id: u64,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        error: Option<String>,
    },
    /// A `show_screen` became visible on frame `frame_index`, presented at `t_shown_server_us`.
    ScreenShown {
        seq: u32,
        frame_index: u64,
        t_shown_server_us: i64,
    },
    /// The page's refresh measurement: answer to `measure_refresh` (its `seq`), or unasked at
    /// page start and after a change of display (`seq` absent).
    RefreshMeasured {
        #[serde(default, skip_serializing_if = "Option::is_none")]
        seq: Option<u32>,
        report: RefreshReport,
    },
    /// Frames presented while the screen `screen_seq` was up, oldest first, batched.
    FrameLog {
        screen_seq: u32,
        frames: Vec<FrameRecord>,
    },
    /// The trial on screen `screen_seq` is void: the participant may not have seen it.
    TrialInvalidated {
        screen_seq: u32,
        reason: String,
        t_server_us: i64,
    },
    /// Experimenter only: control the session.
    Control { command: ControlCommand },
}

/// A scene as the participant page needs it: the image to fetch and one mask per object.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq)]
pub struct SceneInfo {
    pub scene_id: u64,
    /// Same-origin URL of the PNG image.
    pub image_url: String,
    pub width_px: u32,
    pub height_px: u32,
    pub objects: Vec<SceneObject>,
}

impl SceneInfo {
    /// Check every mask fits the image.
    pub fn validate(&self) -> Result<(), crate::stimulus::RleError> {
        for object in &self.objects {
            let Rle {
                width_px,
                height_px,
                ..
            } = object.mask;
            if (width_px, height_px) != (self.width_px, self.height_px) {
                return Err(crate::stimulus::RleError::WrongSize {
                    width_px,
                    height_px,
                    image_width_px: self.width_px,
                    image_height_px: self.height_px,
                });
            }
            object.mask.validate()?;
        }
        Ok(())
    }
}

/// What an experimenter may ask of the session.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq)]
#[serde(tag = "command", rename_all = "snake_case")]
pub enum ControlCommand {
    /// Show text in every participant page's status line.
    SetParticipantStatus {
        text: String,
    },
    /// The experimenter has told the participant about flicker and photosensitivity; flicker is
    /// allowed from now on in this server run.
    AcknowledgePhotosensitivity,
    /// Flicker the current scene's first `freqs_hz.len()` objects for `duration_s`, after a fresh
    /// refresh measurement; refused when the display cannot show the set.
    StartFlicker {
        freqs_hz: Vec<f64>,
        mode: FlickerMode,
        duration_s: f64,
    },
    /// The MI calibration sequence: `n_blocks` blocks of `trials_per_class` trials per class in
    /// random order (seeded).
    RunMiCalibration {
        classes: Vec<MiCue>,
        n_blocks: u32,
        trials_per_class: u32,
        seed: u64,
    },
    /// The EMG calibration: three "Rest" and three "Clench" windows of 500 ms.
    RunEmgCalibration,
    /// The session's SSVEP calibration (cued flickers of the tabletop scene's objects at the
    /// session's frequencies), its TRCA model fitted and stored for the participant; refused
    /// while a session runs.
    CalibrateSsvep,
    /// Show the cursor over the current scene at `position`, moving along `axis`.
    ShowCursor {
        position: CursorPosition,
        axis: CursorAxis,
    },
    /// Move the shown cursor by this much (fractions; clamped to the workspace).
    MoveCursor {
        dx: f64,
        dy: f64,
        dz: f64,
    },
    /// Stop every stimulus and sequence now (and the session and the robot with them).
    Stop,
    /// Run a session of the task `task` (a name in the server's tasks folder): calibrate what
    /// the participant has no stored model for, then the what / how / where / confirm loop.
    StartSession {
        task: String,
    },
    /// Pause the session before its next decision (a running skill finishes), or resume it.
    PauseSession,
    ResumeSession,
    /// Decide the current decision instead of the decoder: the option's index as the
    /// dashboard lists it; while a proposal waits for confirmation, 0 accepts it and 1
    /// rejects it.
    Override {
        index: usize,
    },
}

impl ClientMessage {
    /// Whether only an experimenter may send this.
    pub fn is_control(&self) -> bool {
        matches!(self, ClientMessage::Control { .. })
    }

    /// The wire tag, for logs and error messages.
    pub fn kind(&self) -> &'static str {
        match self {
            ClientMessage::Hello { .. } => "hello",
            ClientMessage::ClockPing { .. } => "clock_ping",
            ClientMessage::ClockReport { .. } => "clock_report",
            ClientMessage::RendererInfo { .. } => "renderer_info",
            ClientMessage::FrameReport { .. } => "frame_report",
            ClientMessage::Ack { .. } => "ack",
            ClientMessage::KeyPressed { .. } => "key_pressed",
            ClientMessage::VisibilityChanged { .. } => "visibility_changed",
            ClientMessage::SceneLoaded { .. } => "scene_loaded",
            ClientMessage::ScreenShown { .. } => "screen_shown",
            ClientMessage::RefreshMeasured { .. } => "refresh_measured",
            ClientMessage::FrameLog { .. } => "frame_log",
            ClientMessage::TrialInvalidated { .. } => "trial_invalidated",
            ClientMessage::Control { .. } => "control",
        }
    }
}

impl ServerMessage {
    /// The wire tag, for logs.
    pub fn kind(&self) -> &'static str {
        match self {
            ServerMessage::Welcome { .. } => "welcome",
            ServerMessage::ClockPong { .. } => "clock_pong",
            ServerMessage::ShowStatus { .. } => "show_status",
            ServerMessage::SetStyle { .. } => "set_style",
            ServerMessage::LoadScene { .. } => "load_scene",
            ServerMessage::ShowScreen { .. } => "show_screen",
            ServerMessage::MeasureRefresh { .. } => "measure_refresh",
            ServerMessage::Dashboard { .. } => "dashboard",
            ServerMessage::Log { .. } => "log",
            ServerMessage::Error { .. } => "error",
            ServerMessage::Goodbye { .. } => "goodbye",
            ServerMessage::SessionStatus { .. } => "session_status",
            ServerMessage::ScreenMirror { .. } => "screen_mirror",
            ServerMessage::EegPreview { .. } => "eeg_preview",
        }
    }
}

/// Why a client frame was refused.
#[derive(Serialize, Deserialize, Debug, Clone, Copy, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum ErrorCode {
    /// Not JSON, or not a JSON object.
    Malformed,
    /// Larger than [`crate::MAX_MESSAGE_BYTES`].
    Oversized,
    /// A `type` this server does not know.
    UnknownType,
    /// A known `type` with missing or ill-typed fields.
    InvalidMessage,
    /// `v` differs from the server's [`crate::PROTOCOL_VERSION`].
    UnsupportedVersion,
    /// Binary frames are not part of the protocol.
    BinaryUnsupported,
    /// Anything but `hello` before the connection has joined.
    NotJoined,
    /// A second `hello` on a joined connection.
    AlreadyJoined,
    /// Experimenter `hello` with a missing or wrong token, or (when the server pairs its
    /// participant page) a participant `hello` with a missing or wrong pairing code; the
    /// connection is then closed.
    Unauthorized,
    /// A participant sent a control message.
    PermissionDenied,
    /// More frames than a connection may send (`ws::MAX_FRAMES_PER_S`); the frame was dropped.
    RateLimited,
    /// A report only the participant page presenting the stimuli may send (Escape, a voided
    /// trial, a refresh measurement, a screen shown, a frame log) came from a second
    /// participant page; it was ignored.
    NotPresenting,
}

/// Severity of a dashboard log line.
#[derive(Serialize, Deserialize, Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
#[serde(rename_all = "snake_case")]
pub enum LogLevel {
    Info,
    Warn,
    Error,
}

/// Whether a known client is connected now.
#[derive(Serialize, Deserialize, Debug, Clone, Copy, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum ConnectionState {
    Connected,
    Disconnected,
}

/// One row of the experimenter dashboard.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq)]
pub struct ClientSummary {
    pub client_id: ClientId,
    pub role: Role,
    pub client_name: String,
    pub state: ConnectionState,
    pub connected_at_us: i64,
    /// Server time of the last frame received from this client.
    pub last_seen_us: i64,
    /// The client's latest clock report, if any yet.
    pub clock: Option<ClockEstimate>,
    pub renderer: Option<RendererInfo>,
    /// The latest frame report, if any yet.
    pub frames: Option<FrameStats>,
    /// The page's latest refresh measurement, if any yet.
    #[serde(default)]
    pub refresh: Option<RefreshReport>,
    pub hidden: bool,
}

/// The graphics path a page renders with.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq)]
pub struct RendererInfo {
    /// "webgpu" or "webgl2".
    pub backend: String,
    /// Adapter name as the browser reports it.
    pub adapter: String,
    pub width_px: u32,
    pub height_px: u32,
    pub device_pixel_ratio: f64,
}

/// Frames presented during one report period, stamped in server time.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq)]
pub struct FrameStats {
    /// Index of the first frame in this period; frame indices count from page load.
    pub first_frame: u64,
    pub n_frames: u32,
    /// Frames that came later than 1.5 refresh intervals after their predecessor.
    pub n_late: u32,
    pub t_first_server_us: i64,
    pub t_last_server_us: i64,
    /// Median and largest frame interval in the period.
    pub median_interval_us: i64,
    pub max_interval_us: i64,
}
