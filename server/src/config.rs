//! Configuration: the embedded `config/default.toml`, then an optional file, then `NOIR_*`
//! environment variables. Every error names the key, where the bad value came from, and why.

use std::net::IpAddr;
use std::path::{Path, PathBuf};

use figment::Figment;
use figment::providers::{Format, Toml};
use noir_protocol::stimulus::StimulusStyle;
use serde::Deserialize;
use thiserror::Error;

/// The embedded default, compiled into the binary.
pub const DEFAULT_TOML: &str = include_str!("../../config/default.toml");

#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub server: ServerConfig,
    pub clock: ClockConfig,
    pub eeg: EegConfig,
    pub stimulus: StimulusConfig,
    pub sim: SimSection,
    pub replay: ReplaySection,
    pub recording: RecordingConfig,
    pub lsl: LslConfig,
    pub log: LogConfig,
    /// The `[perception]` table (detector, model, thresholds); every key optional.
    #[serde(default)]
    pub perception: crate::perception::PerceptionConfig,
    /// The what / how / where / confirm loop and its calibration.
    pub session: SessionConfig,
    /// `[robot]`: what runs the session's skills.
    #[serde(default)]
    pub robot: RobotSection,
    /// `[learn]`: the image encoder (and the retrieval model of `noir learn`).
    #[serde(default)]
    pub learn: noir_learn::LearnConfig,
}

/// `[robot]`: the task's simulator, or a lab's robot through ROS with the simulator as its
/// twin (the world model: where the objects are, what the camera view shows, whether the goal
/// holds).
#[derive(Debug, Clone, Default, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct RobotSection {
    /// `sim` or `ros`.
    pub backend: RobotBackendKind,
    /// `[robot.ros]`: the lab's robot (docs/robot-bridge.md); read when `backend = "ros"`.
    pub ros: noir_ros::RosConfig,
}

/// `robot.backend`.
#[derive(Debug, Clone, Copy, Default, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum RobotBackendKind {
    /// The task's simulator runs the skills.
    #[default]
    Sim,
    /// `[robot.ros]`'s robot runs them; the simulator mirrors every command.
    Ros,
}

/// `[session]`: windows and steps of the decision loop (the paper's by default).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SessionConfig {
    /// Flicker frequencies given to the selectable objects, in order, Hz.
    pub freqs_hz: Vec<f64>,
    /// `square` or `sine`.
    pub flicker_mode: noir_protocol::stimulus::FlickerMode,
    /// SSVEP decision window (the flicker's length), s.
    pub ssvep_window_s: f64,
    /// How the "what" stage ranks the flickering objects: `cca` (the paper, no calibration),
    /// `trca` or `etrca` (ensemble TRCA; both need the SSVEP calibration).
    pub ssvep_method: SsvepMethod,
    /// SSVEP calibration: flickers per frequency (blocks of one flicker per frequency).
    pub ssvep_calibration_trials_per_freq: u32,
    /// Each calibration flicker's length, s (absent: `ssvep_window_s`).
    #[serde(default)]
    pub ssvep_calibration_window_s: Option<f64>,
    /// Task-time MI: instruction shown first, s; then the window (after the fixed 2 s delay), s.
    pub mi_instruction_s: f64,
    pub mi_window_s: f64,
    /// Seconds of "clench if incorrect" countdown before the 500 ms EMG window.
    pub confirm_countdown_s: u32,
    /// How the cursor moves: `axes` (NOIR: x, then y, then z) or `planar` (NOIR 2.0: in the
    /// image plane at once, then z).
    pub cursor_mode: CursorMode,
    /// Cursor: one MI decision per window, s; the step it moves, as a fraction of the image
    /// (x, y) or of the workspace height (z); most steps along one axis (twice as many in the
    /// plane).
    pub cursor_window_s: f64,
    pub cursor_step: f64,
    pub cursor_max_steps: u32,
    /// During execution the EMG is checked over windows of this length, s.
    pub execution_emg_window_s: f64,
    /// After a rejection, how many next-ranked candidates are proposed before decoding again.
    pub max_alternatives: usize,
    /// MI calibration: blocks, trials per class and block... as the paper (4 x 5 per class).
    pub calibration_blocks: u32,
    pub calibration_trials_per_class: u32,
    /// The cursor's 2-class MI calibration (left vs right hand): blocks, trials per class and
    /// block (the paper's 4 x 5); same cue and recording lengths.
    pub mi2_calibration_blocks: u32,
    pub mi2_calibration_trials_per_class: u32,
    /// Cue length and the recorded part of it, s.
    pub calibration_cue_s: f64,
    pub calibration_record_s: f64,
    /// MI decoder: `csp-qda` (the paper), `csp-lda`, `fbcsp`, `ts-lr`.
    pub mi_method: String,
    /// Folder of fitted models, one subfolder per participant.
    pub models_dir: PathBuf,
    /// The task folder sessions started from the dashboard load from.
    pub tasks_dir: PathBuf,
    /// Whose models are used and stored (`models_dir/PARTICIPANT`).
    pub participant: String,
    /// Pause the loop while no experimenter dashboard is connected (a lab's safety rule; the
    /// unattended `noir demo` turns it off).
    pub pause_without_experimenter: bool,
    /// A calibration fitted in a dashboard session waits for the experimenter's accept (or a
    /// reject, which calibrates again) before the session goes on.
    pub review_calibration: bool,
    /// `[session.dynamic_stopping]`: end the "what" flicker once its decision is confident.
    pub dynamic_stopping: DynamicStoppingConfig,
    /// `[session.learning]`: remember the participant's choices and propose them.
    pub learning: LearningConfig,
}

/// `[session.learning]`: the session remembers each skill the participant runs (the scene's
/// image features, the object, the skill, the chosen positions; `models_dir/PARTICIPANT/habits/`)
/// and, when a new scene is clearly nearest to one they chose in, proposes that object and
/// skill at once for them only to confirm, with the cursor starting where they put it.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LearningConfig {
    pub enabled: bool,
    /// Propose only at or above this confidence, in [0, 1].
    pub min_confidence: f64,
    /// The confidence is (distance to the nearest other choice − to the nearest) / `margin`,
    /// in cosine distance of the encoder's features, clamped to [0, 1].
    pub margin: f64,
    /// A scene farther than this from every remembered one is new: nothing is proposed (it
    /// also caps the "nearest other choice" when there is only one).
    pub max_distance: f64,
    /// The cursor starts at the remembered point found on this scene only when the match's
    /// mean cosine similarity is at least this; a weaker match (bare table, where every cell
    /// looks alike) keeps the remembered point as it was.
    pub min_point_match: f64,
}

/// SSVEP dynamic stopping of the "what" flicker: decoded every `step_s` once `min_window_s`
/// of it are in, and ended when the best object's correlation (by `ssvep_method`'s decoder) beats
/// the runner-up's by `margin` (a fraction of the best) and is above `min_rho`; else it runs
/// `ssvep_window_s`.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DynamicStoppingConfig {
    pub enabled: bool,
    pub min_window_s: f64,
    pub step_s: f64,
    pub margin: f64,
    pub min_rho: f64,
}

/// `[session] ssvep_method`: the what-stage's SSVEP decoder.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq, Default)]
#[serde(rename_all = "lowercase")]
pub enum SsvepMethod {
    /// Canonical correlation with sin/cos references (the NOIR paper's).
    #[default]
    Cca,
    /// TRCA, each class's own spatial filter, from the participant's SSVEP calibration.
    Trca,
    /// Ensemble TRCA: every class's filter at once.
    Etrca,
}

impl SsvepMethod {
    pub fn name(self) -> &'static str {
        match self {
            Self::Cca => "cca",
            Self::Trca => "trca",
            Self::Etrca => "etrca",
        }
    }

    /// Needs the SSVEP calibration's fitted model.
    pub fn is_calibrated(self) -> bool {
        matches!(self, Self::Trca | Self::Etrca)
    }
}

/// Fewest SSVEP calibration trials per frequency: one per cross-validation fold.
pub const MIN_SSVEP_CALIBRATION_TRIALS: u32 = 4;

/// `[session] cursor_mode`: how positions are chosen.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum CursorMode {
    /// NOIR: x, then y, then z, one 2-way MI decision per step (left hand -, right hand +).
    #[default]
    Axes,
    /// NOIR 2.0: x and y together by 4-class MI, each step the probability-weighted sum of the
    /// classes' directions (`noir_stimulus::cursor::plane_step`), then z as in `axes`.
    Planar,
}

#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ServerConfig {
    pub bind: IpAddr,
    /// 0 picks a free port (tests do this).
    pub port: u16,
    pub static_dir: PathBuf,
    pub allowed_origins: Vec<String>,
    pub experimenter_token: String,
    /// Whether a participant's hello must carry the pairing code of the participant URL.
    pub participant_pairing: bool,
    /// The pairing code; empty = random at every start.
    pub participant_pairing_code: String,
}

#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ClockConfig {
    pub ping_interval_ms: u32,
}

#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct EegConfig {
    /// `sim`, `file:PATH` or `lsl:PROP=VALUE` (see config/default.toml).
    pub source: String,
    /// Mains frequency of the lab, Hz: 50 or 60.
    pub line_hz: f64,
    /// The amplifier's sampling rate, Hz; a stream at another rate is refused. 0: any.
    pub sfreq_hz: f64,
    /// Channel sets by name (10-10 sites or HydroCel `E` labels).
    pub ssvep_channels: Vec<String>,
    pub mi_channels: Vec<String>,
}

/// The participant page's stimuli: flicker depth, colours, the scene at startup.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct StimulusConfig {
    /// Peak modulation depth of a flickering mask, in [0, 1].
    pub contrast: f64,
    /// Colours as "#rrggbb" (see [`StimulusStyle`]).
    pub background: RgbHex,
    pub text: RgbHex,
    pub flicker: RgbHex,
    pub cursor: RgbHex,
    /// The scene current at startup: `tabletop` (the drawn stand-in, scene 1) or `none`.
    pub startup_scene: String,
}

impl StimulusConfig {
    /// The colours as the page receives them in `set_style`.
    pub fn style(&self) -> StimulusStyle {
        StimulusStyle {
            background_rgb: self.background.0,
            text_rgb: self.text.0,
            flicker_rgb: self.flicker.0,
            cursor_rgb: self.cursor.0,
        }
    }
}

/// An sRGB colour written "#rrggbb" in the config.
#[derive(Clone, Copy, Deserialize, PartialEq, Eq)]
#[serde(try_from = "String")]
pub struct RgbHex(pub [u8; 3]);

impl TryFrom<String> for RgbHex {
    type Error = String;

    fn try_from(text: String) -> Result<Self, String> {
        let bad = || format!("{text:?} is not a colour written \"#rrggbb\" (e.g. \"#ffd600\")");
        let hex = text.strip_prefix('#').ok_or_else(bad)?;
        if hex.len() != 6 || !hex.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Err(bad());
        }
        let byte = |i: usize| u8::from_str_radix(&hex[i..i + 2], 16).map_err(|_| bad());
        Ok(RgbHex([byte(0)?, byte(2)?, byte(4)?]))
    }
}

impl std::fmt::Debug for RgbHex {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let [r, g, b] = self.0;
        write!(f, "\"#{r:02x}{g:02x}{b:02x}\"")
    }
}

/// The simulated participant of `eeg.source = "sim"`.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SimSection {
    /// Seed of every random stream of the simulation (same seed, same EEG for the same intent).
    pub seed: u64,
    /// What the participant looks at.
    pub look_at: LookAt,
    /// The movement imagined.
    pub imagine: Imagine,
    /// Whether the jaw is clenched.
    pub clench: bool,
    /// SSVEP amplitude at occipital sites, µV, in 0..=100.
    pub ssvep_uv: f64,
}

/// The replay participant of `eeg.source = "replay"`: recorded trials answer its intent.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ReplaySection {
    /// Labelled motor-imagery trials with a `rest` class (`.npz`): the stream's channels and rate.
    pub mi_trials: PathBuf,
    /// Labelled SSVEP trials (`.npz`) whose channels the MI set also has.
    pub ssvep_trials: PathBuf,
    /// Seed of the synthetic EMG of a clench.
    pub seed: u64,
    /// EMG amplitude of a clench at temporal sites, µV.
    pub emg_uv: f64,
}

/// `sim.look_at`: `"none"`, `"target:N"` (target N of whatever flicker runs, as the participant
/// page presents it) or `"object:ID"` (that object of the startup scene, while it flickers).
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(try_from = "String")]
pub enum LookAt {
    Nothing,
    Target(usize),
    Object(String),
}

impl TryFrom<String> for LookAt {
    type Error = String;

    fn try_from(text: String) -> Result<Self, String> {
        let bad = || {
            format!(
                "{text:?} is not \"none\", \"target:N\" (e.g. \"target:0\") or \"object:ID\" (e.g. \"object:mug\")"
            )
        };
        if text == "none" {
            return Ok(Self::Nothing);
        }
        if let Some(n) = text.strip_prefix("target:") {
            return n.parse().map(Self::Target).map_err(|_| bad());
        }
        match text.strip_prefix("object:") {
            Some(id) if !id.is_empty() => Ok(Self::Object(id.to_owned())),
            _ => Err(bad()),
        }
    }
}

/// `sim.imagine`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Imagine {
    None,
    LeftHand,
    RightHand,
    Feet,
}

/// The session's XDF file.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RecordingConfig {
    /// Folder of the session files (created if missing; relative: to the working directory);
    /// empty: no recording.
    pub dir: PathBuf,
}

/// Lab Streaming Layer output.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LslConfig {
    /// Publish every protocol event on the LSL marker outlet `noir-events` when liblsl loads.
    pub marker_outlet: bool,
}

/// Scene sources that can be current at startup.
pub const STARTUP_SCENES: &[&str] = &["tabletop", "sim", "none"];

#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LogConfig {
    pub filter: String,
}

impl SessionConfig {
    /// The first bad key (`session.KEY`) and why.
    fn validate(&self) -> Result<(), (String, String)> {
        let key = |k: &str| format!("session.{k}");
        if self.freqs_hz.len() < 2 || self.freqs_hz.len() > 4 {
            return Err((
                key("freqs_hz"),
                format!("{} frequencies: give 2 to 4", self.freqs_hz.len()),
            ));
        }
        for (i, f) in self.freqs_hz.iter().enumerate() {
            if !(f.is_finite() && (1.0..=40.0).contains(f)) || self.freqs_hz[..i].contains(f) {
                return Err((
                    format!("session.freqs_hz[{i}]"),
                    format!("{f} Hz is repeated or outside 1..=40 Hz"),
                ));
            }
        }
        for (k, v, min) in [
            ("ssvep_window_s", self.ssvep_window_s, 1.2),
            ("mi_instruction_s", self.mi_instruction_s, 0.1),
            ("mi_window_s", self.mi_window_s, 0.5),
            ("cursor_window_s", self.cursor_window_s, 0.5),
            ("execution_emg_window_s", self.execution_emg_window_s, 0.2),
            ("calibration_cue_s", self.calibration_cue_s, 0.5),
            ("calibration_record_s", self.calibration_record_s, 0.5),
        ] {
            if !(v.is_finite() && v >= min && v <= 60.0) {
                return Err((key(k), format!("{v} s is outside {min}..=60 s")));
            }
        }
        if let Some(v) = self.ssvep_calibration_window_s
            && !(v.is_finite() && (1.2..=60.0).contains(&v))
        {
            return Err((
                key("ssvep_calibration_window_s"),
                format!("{v} s is outside 1.2..=60 s"),
            ));
        }
        if self.ssvep_calibration_trials_per_freq < MIN_SSVEP_CALIBRATION_TRIALS {
            return Err((
                key("ssvep_calibration_trials_per_freq"),
                format!(
                    "{} trials: at least {MIN_SSVEP_CALIBRATION_TRIALS} are needed (one per fold \
                     of the 4-fold cross-validation)",
                    self.ssvep_calibration_trials_per_freq
                ),
            ));
        }
        if self.calibration_record_s > self.calibration_cue_s {
            return Err((
                key("calibration_record_s"),
                "is longer than calibration_cue_s".into(),
            ));
        }
        if !(self.cursor_step > 0.0 && self.cursor_step <= 0.5) {
            return Err((
                key("cursor_step"),
                format!("{} is outside (0, 0.5]", self.cursor_step),
            ));
        }
        for (k, v) in [
            ("cursor_max_steps", self.cursor_max_steps),
            ("calibration_blocks", self.calibration_blocks),
            (
                "calibration_trials_per_class",
                self.calibration_trials_per_class,
            ),
            ("mi2_calibration_blocks", self.mi2_calibration_blocks),
            (
                "mi2_calibration_trials_per_class",
                self.mi2_calibration_trials_per_class,
            ),
        ] {
            if v == 0 {
                return Err((key(k), "must be at least 1".into()));
            }
        }
        let p = &self.participant;
        if p.is_empty() || p.starts_with('.') || p.contains(['/', '\\']) {
            return Err((
                key("participant"),
                format!("{p:?} must be a plain folder name (no slashes, not starting with a dot)"),
            ));
        }
        if self.max_alternatives == 0 {
            return Err((key("max_alternatives"), "must be at least 1".into()));
        }
        if let Err(e) = self.mi_method.parse::<noir_decode::mi::MiMethod>() {
            return Err((key("mi_method"), e.to_string()));
        }
        let d = &self.dynamic_stopping;
        let key = |k: &str| format!("session.dynamic_stopping.{k}");
        for (k, v, range) in [
            ("min_window_s", d.min_window_s, 1.0..=60.0),
            ("step_s", d.step_s, 0.05..=10.0),
            ("margin", d.margin, 0.0..=1.0),
            ("min_rho", d.min_rho, 0.0..=1.0),
        ] {
            if !range.contains(&v) {
                return Err((
                    key(k),
                    format!("{v} is outside {}..={}", range.start(), range.end()),
                ));
            }
        }
        let l = &self.learning;
        let key = |k: &str| format!("session.learning.{k}");
        for (k, v, range) in [
            ("min_confidence", l.min_confidence, 0.0..=1.0),
            ("margin", l.margin, 1e-6..=2.0),
            ("max_distance", l.max_distance, 1e-6..=2.0),
            ("min_point_match", l.min_point_match, -1.0..=1.0),
        ] {
            if !range.contains(&v) {
                return Err((
                    key(k),
                    format!("{v} is outside {}..={}", range.start(), range.end()),
                ));
            }
        }
        Ok(())
    }
}

/// A configuration problem, printed as one line.
#[derive(Debug, Error, Clone, PartialEq, Eq)]
pub enum ConfigError {
    #[error("config file {path}: {problem}")]
    File { path: PathBuf, problem: String },
    #[error("config key `{key}`{source_desc}: {problem}")]
    Key {
        key: String,
        source_desc: String,
        problem: String,
    },
}

/// Minimum length of a configured experimenter token: anything shorter is guessable.
pub const MIN_TOKEN_CHARS: usize = 16;
/// Shortest participant pairing code a config may set (it goes in a URL: URL-safe only).
pub const MIN_PAIRING_CODE_CHARS: usize = 8;

impl Config {
    /// The embedded default alone.
    pub fn embedded() -> Result<Self, ConfigError> {
        Self::load(None, std::iter::empty())
    }

    /// Default, then `file` if given, then `env` pairs whose names start with `NOIR_`.
    /// `env` is passed in (not read here) so tests can supply it.
    pub fn load(
        file: Option<&Path>,
        env: impl IntoIterator<Item = (String, String)>,
    ) -> Result<Self, ConfigError> {
        let mut figment = Figment::from(Toml::string(DEFAULT_TOML));
        if let Some(path) = file {
            // figment skips missing files silently; a file the user named must exist.
            let text = std::fs::read_to_string(path).map_err(|e| ConfigError::File {
                path: path.to_owned(),
                problem: e.to_string(),
            })?;
            // Parse it ourselves first so a syntax error names the file, line and column.
            if let Err(e) = text.parse::<toml::Table>() {
                let at = e.span().map_or(0, |s| s.start).min(text.len());
                let before = &text[..at];
                let line = before.matches('\n').count() + 1;
                let column = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
                let message = e.message().split_whitespace().collect::<Vec<_>>().join(" ");
                return Err(ConfigError::File {
                    path: path.to_owned(),
                    problem: format!("line {line}, column {column}: {message}"),
                });
            }
            figment = figment.merge(Toml::file_exact(path));
        }
        for (name, value) in env {
            let Some(rest) = name.strip_prefix(ENV_PREFIX) else {
                continue;
            };
            let key = rest.to_ascii_lowercase().replace("__", ".");
            figment = figment.merge(EnvVar { name, key, value });
        }
        let config: Config = figment.extract().map_err(|e| key_error(&e))?;
        config.validate()?;
        Ok(config)
    }

    /// Load from the process environment (the binary's path).
    pub fn from_process(file: Option<&Path>) -> Result<Self, ConfigError> {
        Self::load(file, std::env::vars())
    }

    fn validate(&self) -> Result<(), ConfigError> {
        let bad = |key: &str, problem: String| ConfigError::Key {
            key: key.to_owned(),
            source_desc: String::new(),
            problem,
        };
        if let Err(crate::perception::PerceptionError::Config { key, problem }) =
            self.perception.validate()
        {
            return Err(bad(&key, problem));
        }
        self.session
            .validate()
            .map_err(|(key, problem)| bad(&key, problem))?;
        match self.learn.validate() {
            Err(noir_learn::LearnError::Config { key, problem }) => return Err(bad(&key, problem)),
            Err(e) => return Err(bad("learn", e.to_string())),
            Ok(()) => {}
        }
        if self.robot.backend == RobotBackendKind::Ros {
            match self.robot.ros.check() {
                Err(noir_ros::RosError::Config { field, reason }) => {
                    return Err(bad(&format!("robot.ros.{field}"), reason));
                }
                Err(e) => return Err(bad("robot.ros", e.to_string())),
                Ok(_) => {}
            }
        }
        let token = &self.server.experimenter_token;
        if !token.is_empty() && token.chars().count() < MIN_TOKEN_CHARS {
            return Err(bad(
                "server.experimenter_token",
                format!("must be empty (random) or at least {MIN_TOKEN_CHARS} characters"),
            ));
        }
        if token.chars().any(|c| !c.is_ascii_graphic()) {
            return Err(bad(
                "server.experimenter_token",
                "may hold only printable ASCII without spaces".into(),
            ));
        }
        let code = &self.server.participant_pairing_code;
        let url_safe = |c: char| c.is_ascii_alphanumeric() || c == '-' || c == '_';
        if !code.is_empty() && (code.len() < MIN_PAIRING_CODE_CHARS || !code.chars().all(url_safe))
        {
            return Err(bad(
                "server.participant_pairing_code",
                format!(
                    "must be empty (random) or at least {MIN_PAIRING_CODE_CHARS} letters, digits, \
                     '-' or '_'"
                ),
            ));
        }
        for (i, origin) in self.server.allowed_origins.iter().enumerate() {
            if let Err(problem) = check_origin(origin) {
                return Err(bad(&format!("server.allowed_origins[{i}]"), problem));
            }
        }
        if !(100..=60_000).contains(&self.clock.ping_interval_ms) {
            return Err(bad(
                "clock.ping_interval_ms",
                format!("{} is outside 100..=60000", self.clock.ping_interval_ms),
            ));
        }
        let source = &self.eeg.source;
        let known_source = source == "sim"
            || source.strip_prefix("file:").is_some_and(|p| !p.is_empty())
            || source
                .strip_prefix("lsl:")
                .and_then(|q| q.split_once('='))
                .is_some_and(|(k, v)| !k.is_empty() && !v.is_empty());
        if !known_source {
            return Err(bad(
                "eeg.source",
                format!(
                    "{source:?} is not `sim`, `file:PATH` or `lsl:PROP=VALUE` (e.g. lsl:type=EEG)"
                ),
            ));
        }
        if !(self.eeg.sfreq_hz == 0.0 || (1.0..=100_000.0).contains(&self.eeg.sfreq_hz)) {
            return Err(bad(
                "eeg.sfreq_hz",
                format!("{} is neither 0 (any) nor 1..=100000 Hz", self.eeg.sfreq_hz),
            ));
        }
        if self.eeg.line_hz != 50.0 && self.eeg.line_hz != 60.0 {
            return Err(bad(
                "eeg.line_hz",
                format!("{} is neither 50 nor 60", self.eeg.line_hz),
            ));
        }
        for (key, set) in [
            ("eeg.ssvep_channels", &self.eeg.ssvep_channels),
            ("eeg.mi_channels", &self.eeg.mi_channels),
        ] {
            if set.is_empty() {
                return Err(bad(key, "names no channel".into()));
            }
            for (i, label) in set.iter().enumerate() {
                if let Err(e) = crate::acquisition::montage::check_label(key, label) {
                    return Err(bad(&format!("{key}[{i}]"), e.to_string()));
                }
            }
        }
        let contrast = self.stimulus.contrast;
        if !(0.0..=1.0).contains(&contrast) {
            return Err(bad(
                "stimulus.contrast",
                format!("{contrast} is outside 0..=1"),
            ));
        }
        if !STARTUP_SCENES.contains(&self.stimulus.startup_scene.as_str()) {
            return Err(bad(
                "stimulus.startup_scene",
                format!(
                    "{:?} is not one of {STARTUP_SCENES:?}",
                    self.stimulus.startup_scene
                ),
            ));
        }
        if !(self.sim.ssvep_uv.is_finite() && (0.0..=100.0).contains(&self.sim.ssvep_uv)) {
            return Err(bad(
                "sim.ssvep_uv",
                format!("{} is outside 0..=100 µV", self.sim.ssvep_uv),
            ));
        }
        if !(self.replay.emg_uv.is_finite() && (0.0..=1000.0).contains(&self.replay.emg_uv)) {
            return Err(bad(
                "replay.emg_uv",
                format!("{} is outside 0..=1000 µV", self.replay.emg_uv),
            ));
        }
        if let Err(e) = tracing_subscriber::EnvFilter::try_new(&self.log.filter) {
            return Err(bad("log.filter", e.to_string()));
        }
        Ok(())
    }
}

const ENV_PREFIX: &str = "NOIR_";

/// One `NOIR_SECTION__KEY=value` variable as a figment provider, so an error about its value
/// names the variable. (figment's own `Env` reads the process environment; tests pass pairs.)
struct EnvVar {
    name: String,
    key: String,
    value: String,
}

impl figment::Provider for EnvVar {
    fn metadata(&self) -> figment::Metadata {
        figment::Metadata::named(format!("environment variable {}", self.name))
    }

    fn data(
        &self,
    ) -> Result<figment::value::Map<figment::Profile, figment::value::Dict>, figment::Error> {
        let value = env_value(&self.value);
        let dict = figment::util::nest(&self.key, value)
            .into_dict()
            .unwrap_or_default();
        Ok(figment::Profile::Default.collect(dict))
    }
}

/// Environment values are TOML values when they parse as one (`9000`, `true`, `["a"]`),
/// otherwise plain strings (`127.0.0.1`, `static`).
fn env_value(value: &str) -> figment::value::Value {
    let parsed = format!("v = {value}")
        .parse::<toml::Table>()
        .ok()
        .and_then(|mut t| t.remove("v"));
    parsed
        .and_then(|v| figment::value::Value::serialize(v).ok())
        .unwrap_or_else(|| value.into())
}

/// An origin is `scheme://host[:port]`, nothing after.
fn check_origin(origin: &str) -> Result<(), String> {
    let Some((scheme, rest)) = origin.split_once("://") else {
        return Err(format!(
            "{origin:?} is not an origin like \"http://host:port\""
        ));
    };
    if scheme != "http" && scheme != "https" {
        return Err(format!("{origin:?}: scheme must be http or https"));
    }
    if rest.is_empty() || rest.contains('/') {
        return Err(format!(
            "{origin:?}: an origin has a host and an optional port, no path"
        ));
    }
    Ok(())
}

fn key_error(e: &figment::Error) -> ConfigError {
    let key = if e.path.is_empty() {
        "(top level)".to_owned()
    } else {
        e.path.join(".")
    };
    let source_desc = match &e.metadata {
        Some(meta) => match &meta.source {
            Some(figment::Source::File(path)) => format!(" (in {})", path.display()),
            _ => format!(" (from {})", meta.name),
        },
        None => String::new(),
    };
    ConfigError::Key {
        key,
        source_desc,
        problem: e.kind.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env(pairs: &[(&str, &str)]) -> Vec<(String, String)> {
        pairs
            .iter()
            .map(|(k, v)| ((*k).to_owned(), (*v).to_owned()))
            .collect()
    }

    #[test]
    fn embedded_default_is_valid_and_loopback() {
        let c = Config::embedded().unwrap();
        assert!(c.server.bind.is_loopback());
        assert_eq!(c.server.port, 8080);
        assert!(c.server.experimenter_token.is_empty());
    }

    #[test]
    fn env_overrides_file_overrides_default() {
        let dir = std::env::temp_dir().join(format!("noir-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("a.toml");
        std::fs::write(&file, "[server]\nport = 9001\nbind = \"0.0.0.0\"\n").unwrap();
        let c = Config::load(
            Some(&file),
            env(&[("NOIR_SERVER__PORT", "9002"), ("HOME", "/x")]),
        )
        .unwrap();
        assert_eq!(c.server.port, 9002);
        assert_eq!(c.server.bind.to_string(), "0.0.0.0");
        let c = Config::load(
            None,
            env(&[("NOIR_SERVER__ALLOWED_ORIGINS", "[\"http://a:1\"]")]),
        )
        .unwrap();
        assert_eq!(c.server.allowed_origins, vec!["http://a:1".to_owned()]);
    }

    #[test]
    fn eeg_section_is_checked() {
        let c = Config::embedded().unwrap();
        assert_eq!((c.eeg.source.as_str(), c.eeg.line_hz), ("sim", 50.0));
        let ok = Config::load(None, env(&[("NOIR_EEG__SOURCE", "lsl:type=EEG")])).unwrap();
        assert_eq!(ok.eeg.source, "lsl:type=EEG");
        for (var, value, key) in [
            ("NOIR_EEG__SOURCE", "usb", "`eeg.source`"),
            ("NOIR_EEG__SOURCE", "lsl:type", "`eeg.source`"),
            ("NOIR_EEG__LINE_HZ", "55", "`eeg.line_hz`"),
            (
                "NOIR_EEG__MI_CHANNELS",
                "[\"C3\", \"C9\"]",
                "`eeg.mi_channels[1]`",
            ),
        ] {
            let line = Config::load(None, env(&[(var, value)]))
                .unwrap_err()
                .to_string();
            assert!(line.contains(key), "{var}={value}: {line}");
        }
    }

    #[test]
    fn stimulus_section_is_checked() {
        let c = Config::embedded().unwrap();
        assert_eq!(c.stimulus.style(), StimulusStyle::default());
        assert_eq!(c.stimulus.contrast, 0.8);
        assert_eq!(c.stimulus.startup_scene, "tabletop");
        let ok = Config::load(None, env(&[("NOIR_STIMULUS__CURSOR", "#0A0b0C")])).unwrap();
        assert_eq!(ok.stimulus.style().cursor_rgb, [10, 11, 12]);
        for (var, value, key) in [
            (
                "NOIR_STIMULUS__BACKGROUND",
                "#12345",
                "`stimulus.background`",
            ),
            (
                "NOIR_STIMULUS__BACKGROUND",
                "black",
                "`stimulus.background`",
            ),
            ("NOIR_STIMULUS__TEXT", "#gg0000", "`stimulus.text`"),
            ("NOIR_STIMULUS__CONTRAST", "1.5", "`stimulus.contrast`"),
            (
                "NOIR_STIMULUS__STARTUP_SCENE",
                "camera",
                "`stimulus.startup_scene`",
            ),
        ] {
            let line = Config::load(None, env(&[(var, value)]))
                .unwrap_err()
                .to_string();
            assert!(line.contains(key), "{var}={value}: {line}");
            assert!(line.contains(value), "{var}={value}: {line}");
            assert!(!line.contains('\n'), "{line}");
        }
        // From a file too: the key, the value and the file are named.
        let dir = std::env::temp_dir().join(format!("noir-config-st-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("d.toml");
        std::fs::write(&file, "[stimulus]\nbackground = \"#00000\"\n").unwrap();
        let line = Config::load(Some(&file), env(&[])).unwrap_err().to_string();
        assert!(
            line.contains("`stimulus.background`")
                && line.contains("#00000")
                && line.contains("d.toml"),
            "{line}"
        );
    }

    #[test]
    fn sim_recording_and_lsl_sections_are_checked() {
        let c = Config::embedded().unwrap();
        assert_eq!(c.sim.look_at, LookAt::Target(0));
        assert_eq!((c.sim.imagine, c.sim.clench), (Imagine::None, false));
        assert_eq!(c.recording.dir, PathBuf::from("recordings"));
        assert!(c.lsl.marker_outlet);
        let ok = Config::load(
            None,
            env(&[
                ("NOIR_SIM__LOOK_AT", "object:mug"),
                ("NOIR_SIM__IMAGINE", "right_hand"),
                ("NOIR_RECORDING__DIR", "\"\""),
            ]),
        )
        .unwrap();
        assert_eq!(ok.sim.look_at, LookAt::Object("mug".into()));
        assert_eq!(ok.sim.imagine, Imagine::RightHand);
        assert_eq!(ok.recording.dir, PathBuf::new());
        let none = Config::load(None, env(&[("NOIR_SIM__LOOK_AT", "none")])).unwrap();
        assert_eq!(none.sim.look_at, LookAt::Nothing);
        for (var, value, key) in [
            ("NOIR_SIM__LOOK_AT", "target:x", "`sim.look_at`"),
            ("NOIR_SIM__LOOK_AT", "mug", "`sim.look_at`"),
            ("NOIR_SIM__LOOK_AT", "object:", "`sim.look_at`"),
            ("NOIR_SIM__IMAGINE", "tongue", "`sim.imagine`"),
            ("NOIR_SIM__SSVEP_UV", "-1", "`sim.ssvep_uv`"),
            ("NOIR_SIM__SEED", "-3", "`sim.seed`"),
            ("NOIR_LSL__MARKER_OUTLET", "maybe", "`lsl.marker_outlet`"),
        ] {
            let line = Config::load(None, env(&[(var, value)]))
                .unwrap_err()
                .to_string();
            assert!(line.contains(key), "{var}={value}: {line}");
            assert!(!line.contains('\n'), "{line}");
        }
    }

    #[test]
    fn ssvep_method_and_its_calibration_are_checked() {
        let c = Config::embedded().unwrap();
        assert_eq!(c.session.ssvep_method, SsvepMethod::Cca);
        assert_eq!(c.session.ssvep_calibration_trials_per_freq, 6);
        assert_eq!(c.session.ssvep_calibration_window_s, None);
        let trca = Config::load(
            None,
            env(&[
                ("NOIR_SESSION__SSVEP_METHOD", "etrca"),
                ("NOIR_SESSION__SSVEP_CALIBRATION_WINDOW_S", "4.5"),
            ]),
        )
        .unwrap();
        assert_eq!(trca.session.ssvep_method, SsvepMethod::Etrca);
        assert!(trca.session.ssvep_method.is_calibrated());
        assert_eq!(trca.session.ssvep_calibration_window_s, Some(4.5));
        for (var, value, key, why) in [
            (
                "NOIR_SESSION__SSVEP_METHOD",
                "fbcca",
                "`session.ssvep_method`",
                "trca",
            ),
            (
                "NOIR_SESSION__SSVEP_CALIBRATION_TRIALS_PER_FREQ",
                "3",
                "`session.ssvep_calibration_trials_per_freq`",
                "at least 4",
            ),
            (
                "NOIR_SESSION__SSVEP_CALIBRATION_WINDOW_S",
                "0.8",
                "`session.ssvep_calibration_window_s`",
                "outside 1.2..=60 s",
            ),
        ] {
            let e = Config::load(None, env(&[(var, value)]))
                .unwrap_err()
                .to_string();
            assert!(e.contains(key) && e.contains(why), "{var}={value}: {e}");
        }
    }

    #[test]
    fn session_section_is_checked() {
        let c = Config::embedded().unwrap();
        assert_eq!(c.session.freqs_hz, [6.0, 7.5, 8.57, 10.0]);
        assert_eq!(
            (c.session.ssvep_window_s, c.session.mi_window_s),
            (10.0, 5.0)
        );
        assert!(c.session.pause_without_experimenter);
        assert_eq!(c.session.cursor_mode, CursorMode::Axes);
        let planar = Config::load(None, env(&[("NOIR_SESSION__CURSOR_MODE", "planar")])).unwrap();
        assert_eq!(planar.session.cursor_mode, CursorMode::Planar);
        assert!(!c.session.dynamic_stopping.enabled, "off unless asked for");
        let on = Config::load(
            None,
            env(&[("NOIR_SESSION__DYNAMIC_STOPPING__ENABLED", "true")]),
        )
        .unwrap();
        assert!(on.session.dynamic_stopping.enabled);
        for (var, value, key) in [
            (
                "NOIR_SESSION__CURSOR_MODE",
                "diagonal",
                "`session.cursor_mode`",
            ),
            (
                "NOIR_SESSION__MI2_CALIBRATION_TRIALS_PER_CLASS",
                "0",
                "`session.mi2_calibration_trials_per_class`",
            ),
            (
                "NOIR_SESSION__DYNAMIC_STOPPING__MARGIN",
                "1.5",
                "`session.dynamic_stopping.margin`",
            ),
            (
                "NOIR_SESSION__DYNAMIC_STOPPING__MIN_WINDOW_S",
                "0.2",
                "`session.dynamic_stopping.min_window_s`",
            ),
            ("NOIR_SESSION__FREQS_HZ", "[6.0]", "`session.freqs_hz`"),
            (
                "NOIR_SESSION__FREQS_HZ",
                "[6.0, 6.0]",
                "`session.freqs_hz[1]`",
            ),
            (
                "NOIR_SESSION__SSVEP_WINDOW_S",
                "0.5",
                "`session.ssvep_window_s`",
            ),
            ("NOIR_SESSION__CURSOR_STEP", "0", "`session.cursor_step`"),
            (
                "NOIR_SESSION__CALIBRATION_RECORD_S",
                "9",
                "`session.calibration_record_s`",
            ),
            ("NOIR_SESSION__MI_METHOD", "svm", "`session.mi_method`"),
            ("NOIR_SESSION__PARTICIPANT", "../x", "`session.participant`"),
            (
                "NOIR_SESSION__MAX_ALTERNATIVES",
                "0",
                "`session.max_alternatives`",
            ),
            (
                "NOIR_SESSION__FLICKER_MODE",
                "strobe",
                "`session.flicker_mode`",
            ),
        ] {
            let line = Config::load(None, env(&[(var, value)]))
                .unwrap_err()
                .to_string();
            assert!(line.contains(key), "{var}={value}: {line}");
        }
    }

    #[test]
    fn the_robot_section_takes_a_ros_robot_and_names_a_bad_key() {
        assert_eq!(
            Config::embedded().unwrap().robot.backend,
            RobotBackendKind::Sim
        );
        let c = Config::load(
            None,
            env(&[
                ("NOIR_ROBOT__BACKEND", "ros"),
                ("NOIR_ROBOT__ROS__ROBOT", "tiago"),
                ("NOIR_ROBOT__ROS__MASTER_URI", "http://franka-pc:11311"),
            ]),
        )
        .unwrap();
        assert_eq!(c.robot.backend, RobotBackendKind::Ros);
        assert_eq!(c.robot.ros.robot, noir_robot::skills::RobotKind::Tiago);
        assert_eq!(c.robot.ros.master_uri, "http://franka-pc:11311");
        let line = Config::load(
            None,
            env(&[
                ("NOIR_ROBOT__BACKEND", "ros"),
                ("NOIR_ROBOT__ROS__TOPICS__STOP", "9stop"),
            ]),
        )
        .unwrap_err()
        .to_string();
        assert!(line.contains("`robot.ros.topics.stop`"), "{line}");
        // Not read with the simulator: a lab may keep its robot's settings in the file.
        assert!(Config::load(None, env(&[("NOIR_ROBOT__ROS__TOPICS__STOP", "9stop")])).is_ok());
        let line = Config::load(None, env(&[("NOIR_ROBOT__BACKEND", "gazebo")]))
            .unwrap_err()
            .to_string();
        assert!(line.contains("robot.backend"), "{line}");
    }

    #[test]
    fn bad_env_value_names_key_and_variable() {
        let e = Config::load(None, env(&[("NOIR_SERVER__PORT", "eighty")])).unwrap_err();
        let line = e.to_string();
        assert!(line.contains("`server.port`"), "{line}");
        assert!(line.contains("NOIR_SERVER__PORT"), "{line}");
        assert!(!line.contains('\n'), "{line}");
    }

    #[test]
    fn unknown_key_in_file_names_key_and_file() {
        let dir = std::env::temp_dir().join(format!("noir-config-u-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("b.toml");
        std::fs::write(&file, "[server]\nprot = 1\n").unwrap();
        let line = Config::load(Some(&file), env(&[])).unwrap_err().to_string();
        assert!(line.contains("prot"), "{line}");
        assert!(line.contains("b.toml"), "{line}");
    }

    #[test]
    fn syntax_error_names_file_and_line() {
        let dir = std::env::temp_dir().join(format!("noir-config-s-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("c.toml");
        std::fs::write(&file, "[server]\nport = = 3\n").unwrap();
        let line = Config::load(Some(&file), env(&[])).unwrap_err().to_string();
        assert!(line.contains("c.toml") && line.contains("line 2"), "{line}");
    }

    #[test]
    fn semantic_checks() {
        let short = Config::load(None, env(&[("NOIR_SERVER__EXPERIMENTER_TOKEN", "abc")]));
        assert!(
            short
                .unwrap_err()
                .to_string()
                .contains("server.experimenter_token")
        );
        let origin = Config::load(
            None,
            env(&[("NOIR_SERVER__ALLOWED_ORIGINS", "[\"http://a/b\"]")]),
        );
        assert!(
            origin
                .unwrap_err()
                .to_string()
                .contains("server.allowed_origins[0]")
        );
        let ping = Config::load(None, env(&[("NOIR_CLOCK__PING_INTERVAL_MS", "5")]));
        assert!(
            ping.unwrap_err()
                .to_string()
                .contains("clock.ping_interval_ms")
        );
        let missing = Config::load(Some(Path::new("/nonexistent/noir.toml")), env(&[]));
        assert!(
            missing
                .unwrap_err()
                .to_string()
                .contains("/nonexistent/noir.toml")
        );
    }

    #[test]
    fn perception_is_part_of_the_config_and_checked_by_key() {
        let c = Config::load(None, env(&[])).unwrap();
        assert_eq!(c.perception, crate::perception::PerceptionConfig::default());
        let e = Config::load(None, env(&[("NOIR_PERCEPTION__SCORE_MIN", "2")]))
            .unwrap_err()
            .to_string();
        assert!(e.contains("perception.score_min"), "{e}");
    }
}
