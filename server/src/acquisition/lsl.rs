//! A thin, safe binding to liblsl (Lab Streaming Layer), loaded at run time.
//!
//! The crates.io `lsl` crate builds a bundled liblsl that does not compile on Debian 12, so the
//! server opens the liblsl 1.18 that ships inside PyPI's `pylsl` wheel (`scripts/setup` installs it
//! into `build/lsl-venv` and writes its path to `build/lsl.env`) with `libloading`. Nothing links
//! against liblsl at build time: the workspace builds, and every other feature runs, without it.
//!
//! Only what acquisition needs is wrapped: the clock, resolving by property, stream metadata with
//! channel labels, a float inlet with clock sync and dejittering, a string marker outlet and a float
//! outlet (for tests and benchmarks). The C signatures are those of liblsl 1.18's `lsl_c.h`.
//!
//! Threads: an [`Inlet`] or outlet is `Send`, not `Sync`: move it to one blocking thread
//! (`tokio::task::spawn_blocking` or a `std::thread`) and pull there; pulls block up to their
//! timeout. Different inlets and outlets may be used from different threads at once.

// This is the one module of the workspace that needs `unsafe`: calling a C library through
// function pointers resolved at run time. Every unsafe block says which invariant makes it sound;
// nothing unsafe leaves this module.
#![allow(unsafe_code)]

use std::ffi::{CStr, CString, c_char, c_double, c_ulong, c_void};
use std::fmt;
use std::path::{Path, PathBuf};
use std::ptr::{self, NonNull};
use std::sync::Arc;

use thiserror::Error;

/// Environment variable naming the liblsl shared library (overrides `build/lsl.env`).
pub const ENV_LIBLSL: &str = "NOIR_LIBLSL";
/// The file `scripts/setup` writes, relative to the repository root: `NOIR_LIBLSL=/abs/liblsl.so...`.
pub const LSL_ENV_FILE: &str = "build/lsl.env";

// lsl_error_code_t
const LSL_NO_ERROR: i32 = 0;
const LSL_TIMEOUT_ERROR: i32 = -1;
const LSL_LOST_ERROR: i32 = -2;
const LSL_ARGUMENT_ERROR: i32 = -3;
// lsl_processing_options_t
const PROC_CLOCKSYNC: u32 = 1;
const PROC_DEJITTER: u32 = 2;
/// At most this many streams come back from one resolve.
const MAX_RESOLVED: usize = 64;

/// Why an LSL call failed.
#[derive(Debug, Error)]
pub enum LslError {
    #[error("liblsl not found: {looked}")]
    NotFound { looked: String },
    #[error("cannot load liblsl from {path}: {source}")]
    Load {
        path: PathBuf,
        source: libloading::Error,
    },
    #[error("liblsl at {path} has no symbol `{symbol}` (not liblsl 1.14 or later?): {source}")]
    Symbol {
        path: PathBuf,
        symbol: &'static str,
        source: libloading::Error,
    },
    #[error("liblsl at {path} is version {version}, this binding needs 1.x")]
    Version { path: PathBuf, version: i32 },
    #[error("the LSL stream {stream:?} was lost (its outlet went away)")]
    Lost { stream: String },
    #[error("LSL {operation} on stream {stream:?} timed out after {timeout_s} s")]
    Timeout {
        operation: &'static str,
        stream: String,
        timeout_s: f64,
    },
    #[error("LSL {operation}: invalid argument ({detail})")]
    Argument {
        operation: &'static str,
        detail: String,
    },
    #[error("LSL {operation} failed with error code {code}: {detail}")]
    Internal {
        operation: &'static str,
        code: i32,
        detail: String,
    },
    #[error("stream {stream:?} has channel format {format:?}; {operation} needs a numeric format")]
    Format {
        operation: &'static str,
        stream: String,
        format: ChannelFormat,
    },
}

/// The value type of every channel of a stream (`lsl_channel_format_t`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ChannelFormat {
    Float32,
    Double64,
    String,
    Int32,
    Int16,
    Int8,
    Int64,
    Undefined,
}

impl ChannelFormat {
    fn from_c(v: i32) -> Self {
        match v {
            1 => Self::Float32,
            2 => Self::Double64,
            3 => Self::String,
            4 => Self::Int32,
            5 => Self::Int16,
            6 => Self::Int8,
            7 => Self::Int64,
            _ => Self::Undefined,
        }
    }

    fn to_c(self) -> i32 {
        match self {
            Self::Float32 => 1,
            Self::Double64 => 2,
            Self::String => 3,
            Self::Int32 => 4,
            Self::Int16 => 5,
            Self::Int8 => 6,
            Self::Int64 => 7,
            Self::Undefined => 0,
        }
    }

    /// Whether samples can be read as numbers (everything but strings and undefined).
    pub fn is_numeric(self) -> bool {
        !matches!(self, Self::String | Self::Undefined)
    }
}

type Handle = *mut c_void;

/// The liblsl entry points, resolved once at load. The pointers stay valid while `_lib` is loaded,
/// and `_lib` lives exactly as long as this struct.
struct Api {
    path: PathBuf,
    library_version: unsafe extern "C" fn() -> i32,
    library_info: unsafe extern "C" fn() -> *const c_char,
    last_error: unsafe extern "C" fn() -> *const c_char,
    local_clock: unsafe extern "C" fn() -> c_double,
    resolve_byprop:
        unsafe extern "C" fn(*mut Handle, u32, *const c_char, *const c_char, i32, c_double) -> i32,
    create_streaminfo: unsafe extern "C" fn(
        *const c_char,
        *const c_char,
        i32,
        c_double,
        i32,
        *const c_char,
    ) -> Handle,
    destroy_streaminfo: unsafe extern "C" fn(Handle),
    get_name: unsafe extern "C" fn(Handle) -> *const c_char,
    get_type: unsafe extern "C" fn(Handle) -> *const c_char,
    get_channel_count: unsafe extern "C" fn(Handle) -> i32,
    get_nominal_srate: unsafe extern "C" fn(Handle) -> c_double,
    get_channel_format: unsafe extern "C" fn(Handle) -> i32,
    get_source_id: unsafe extern "C" fn(Handle) -> *const c_char,
    get_uid: unsafe extern "C" fn(Handle) -> *const c_char,
    get_hostname: unsafe extern "C" fn(Handle) -> *const c_char,
    get_desc: unsafe extern "C" fn(Handle) -> Handle,
    child: unsafe extern "C" fn(Handle, *const c_char) -> Handle,
    next_sibling_n: unsafe extern "C" fn(Handle, *const c_char) -> Handle,
    child_value_n: unsafe extern "C" fn(Handle, *const c_char) -> *const c_char,
    append_child: unsafe extern "C" fn(Handle, *const c_char) -> Handle,
    append_child_value: unsafe extern "C" fn(Handle, *const c_char, *const c_char) -> Handle,
    create_inlet: unsafe extern "C" fn(Handle, i32, i32, i32) -> Handle,
    destroy_inlet: unsafe extern "C" fn(Handle),
    get_fullinfo: unsafe extern "C" fn(Handle, c_double, *mut i32) -> Handle,
    open_stream: unsafe extern "C" fn(Handle, c_double, *mut i32),
    set_postprocessing: unsafe extern "C" fn(Handle, u32) -> i32,
    time_correction: unsafe extern "C" fn(Handle, c_double, *mut i32) -> c_double,
    pull_chunk_f: unsafe extern "C" fn(
        Handle,
        *mut f32,
        *mut c_double,
        c_ulong,
        c_ulong,
        c_double,
        *mut i32,
    ) -> c_ulong,
    samples_available: unsafe extern "C" fn(Handle) -> u32,
    create_outlet: unsafe extern "C" fn(Handle, i32, i32) -> Handle,
    destroy_outlet: unsafe extern "C" fn(Handle),
    wait_for_consumers: unsafe extern "C" fn(Handle, c_double) -> i32,
    have_consumers: unsafe extern "C" fn(Handle) -> i32,
    push_sample_str: unsafe extern "C" fn(Handle, *const *const c_char) -> i32,
    push_sample_strt: unsafe extern "C" fn(Handle, *const *const c_char, c_double) -> i32,
    push_chunk_ft: unsafe extern "C" fn(Handle, *const f32, c_ulong, c_double) -> i32,
    _lib: libloading::Library,
}

/// A loaded liblsl. Cheap to clone (one `Arc`); every stream object holds one, so the library
/// stays loaded while any of them lives.
#[derive(Clone)]
pub struct Lsl {
    api: Arc<Api>,
}

impl fmt::Debug for Lsl {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Lsl")
            .field("path", &self.api.path)
            .finish_non_exhaustive()
    }
}

/// Copies a C string owned by liblsl; null reads as empty.
fn c_string(p: *const c_char) -> String {
    if p.is_null() {
        return String::new();
    }
    // SAFETY: liblsl returns NUL-terminated strings that stay valid at least until the object
    // they came from is changed or destroyed; we copy before returning to the caller.
    unsafe { CStr::from_ptr(p) }.to_string_lossy().into_owned()
}

fn c_arg(operation: &'static str, what: &str, s: &str) -> Result<CString, LslError> {
    CString::new(s).map_err(|_| LslError::Argument {
        operation,
        detail: format!("{what} {s:?} contains a NUL byte"),
    })
}

impl Lsl {
    /// Where [`Lsl::load_default`] looks, in order: `$NOIR_LIBLSL`, then `NOIR_LIBLSL=` in
    /// `build/lsl.env` under the current directory, then under this crate's repository.
    pub fn locate() -> Result<PathBuf, LslError> {
        let mut looked = Vec::new();
        match std::env::var_os(ENV_LIBLSL) {
            Some(p) if !p.is_empty() => {
                let p = PathBuf::from(p);
                if p.is_file() {
                    return Ok(p);
                }
                looked.push(format!("${ENV_LIBLSL}={} (no such file)", p.display()));
            }
            _ => looked.push(format!("${ENV_LIBLSL} (unset)")),
        }
        let crate_dir = Path::new(env!("CARGO_MANIFEST_DIR"));
        let repo = crate_dir.parent().unwrap_or(crate_dir).to_path_buf();
        for base in [PathBuf::from("."), repo] {
            let file = base.join(LSL_ENV_FILE);
            let file = std::path::absolute(&file).unwrap_or(file);
            match std::fs::read_to_string(&file) {
                Ok(text) => match env_value(&text, ENV_LIBLSL) {
                    Some(p) if Path::new(&p).is_file() => return Ok(PathBuf::from(p)),
                    Some(p) => looked.push(format!("{} names {p} (no such file)", file.display())),
                    None => looked.push(format!("{} has no {ENV_LIBLSL}=", file.display())),
                },
                Err(_) => looked.push(format!("{} (missing; run scripts/setup)", file.display())),
            }
        }
        Err(LslError::NotFound {
            looked: looked.join("; "),
        })
    }

    /// [`Lsl::locate`], then [`Lsl::load`].
    pub fn load_default() -> Result<Self, LslError> {
        Self::load(&Self::locate()?)
    }

    /// Opens the liblsl shared library at `path` and resolves every entry point this binding uses.
    pub fn load(path: &Path) -> Result<Self, LslError> {
        let path = path.to_path_buf();
        // SAFETY: loading a library runs its initialisers. liblsl's only set up its own globals
        // (logging, config defaults); it is the library this binding is written for.
        let lib = unsafe { libloading::Library::new(&path) }.map_err(|source| LslError::Load {
            path: path.clone(),
            source,
        })?;
        let api = Api {
            library_version: resolve_symbol(&lib, &path, "lsl_library_version")?,
            library_info: resolve_symbol(&lib, &path, "lsl_library_info")?,
            last_error: resolve_symbol(&lib, &path, "lsl_last_error")?,
            local_clock: resolve_symbol(&lib, &path, "lsl_local_clock")?,
            resolve_byprop: resolve_symbol(&lib, &path, "lsl_resolve_byprop")?,
            create_streaminfo: resolve_symbol(&lib, &path, "lsl_create_streaminfo")?,
            destroy_streaminfo: resolve_symbol(&lib, &path, "lsl_destroy_streaminfo")?,
            get_name: resolve_symbol(&lib, &path, "lsl_get_name")?,
            get_type: resolve_symbol(&lib, &path, "lsl_get_type")?,
            get_channel_count: resolve_symbol(&lib, &path, "lsl_get_channel_count")?,
            get_nominal_srate: resolve_symbol(&lib, &path, "lsl_get_nominal_srate")?,
            get_channel_format: resolve_symbol(&lib, &path, "lsl_get_channel_format")?,
            get_source_id: resolve_symbol(&lib, &path, "lsl_get_source_id")?,
            get_uid: resolve_symbol(&lib, &path, "lsl_get_uid")?,
            get_hostname: resolve_symbol(&lib, &path, "lsl_get_hostname")?,
            get_desc: resolve_symbol(&lib, &path, "lsl_get_desc")?,
            child: resolve_symbol(&lib, &path, "lsl_child")?,
            next_sibling_n: resolve_symbol(&lib, &path, "lsl_next_sibling_n")?,
            child_value_n: resolve_symbol(&lib, &path, "lsl_child_value_n")?,
            append_child: resolve_symbol(&lib, &path, "lsl_append_child")?,
            append_child_value: resolve_symbol(&lib, &path, "lsl_append_child_value")?,
            create_inlet: resolve_symbol(&lib, &path, "lsl_create_inlet")?,
            destroy_inlet: resolve_symbol(&lib, &path, "lsl_destroy_inlet")?,
            get_fullinfo: resolve_symbol(&lib, &path, "lsl_get_fullinfo")?,
            open_stream: resolve_symbol(&lib, &path, "lsl_open_stream")?,
            set_postprocessing: resolve_symbol(&lib, &path, "lsl_set_postprocessing")?,
            time_correction: resolve_symbol(&lib, &path, "lsl_time_correction")?,
            pull_chunk_f: resolve_symbol(&lib, &path, "lsl_pull_chunk_f")?,
            samples_available: resolve_symbol(&lib, &path, "lsl_samples_available")?,
            create_outlet: resolve_symbol(&lib, &path, "lsl_create_outlet")?,
            destroy_outlet: resolve_symbol(&lib, &path, "lsl_destroy_outlet")?,
            wait_for_consumers: resolve_symbol(&lib, &path, "lsl_wait_for_consumers")?,
            have_consumers: resolve_symbol(&lib, &path, "lsl_have_consumers")?,
            push_sample_str: resolve_symbol(&lib, &path, "lsl_push_sample_str")?,
            push_sample_strt: resolve_symbol(&lib, &path, "lsl_push_sample_strt")?,
            push_chunk_ft: resolve_symbol(&lib, &path, "lsl_push_chunk_ft")?,
            path: path.clone(),
            _lib: lib,
        };
        let lsl = Self { api: Arc::new(api) };
        let version = lsl.library_version();
        if version / 100 != 1 {
            return Err(LslError::Version { path, version });
        }
        Ok(lsl)
    }

    /// The file this library was loaded from.
    pub fn path(&self) -> &Path {
        &self.api.path
    }

    /// liblsl's version as major * 100 + minor (118 for 1.18).
    pub fn library_version(&self) -> i32 {
        // SAFETY: no arguments, returns a plain integer.
        unsafe { (self.api.library_version)() }
    }

    /// liblsl's build description (git tag, compiler), for logs.
    pub fn library_info(&self) -> String {
        // SAFETY: returns a pointer to a static NUL-terminated string.
        c_string(unsafe { (self.api.library_info)() })
    }

    fn last_error(&self) -> String {
        // SAFETY: returns a pointer to a thread-local NUL-terminated message (possibly empty).
        c_string(unsafe { (self.api.last_error)() })
    }

    /// LSL's local clock in seconds (monotonic, the time base of every LSL timestamp here).
    pub fn local_clock(&self) -> f64 {
        // SAFETY: no arguments, returns a plain double.
        unsafe { (self.api.local_clock)() }
    }

    /// Streams on the network whose `prop` (`name`, `type`, `source_id`, `desc/...`) equals `value`.
    /// Returns as soon as at least one is found, or empty after `timeout_s`.
    pub fn resolve(
        &self,
        prop: &str,
        value: &str,
        timeout_s: f64,
    ) -> Result<Vec<StreamInfo>, LslError> {
        const OP: &str = "resolve";
        let c_prop = c_arg(OP, "property", prop)?;
        let c_value = c_arg(OP, "value", value)?;
        let mut handles: [Handle; MAX_RESOLVED] = [ptr::null_mut(); MAX_RESOLVED];
        // SAFETY: the buffer holds MAX_RESOLVED slots and we pass that length; both strings are
        // NUL-terminated and outlive the call.
        let n = unsafe {
            (self.api.resolve_byprop)(
                handles.as_mut_ptr(),
                MAX_RESOLVED as u32,
                c_prop.as_ptr(),
                c_value.as_ptr(),
                1,
                timeout_s,
            )
        };
        if n < 0 {
            return Err(self.error(OP, value, n, timeout_s));
        }
        let n = (n as usize).min(MAX_RESOLVED);
        Ok(handles[..n]
            .iter()
            .filter_map(|&h| NonNull::new(h))
            // Each handle returned is ours to destroy: StreamInfo takes that over.
            .map(|h| StreamInfo::from_owned(self.clone(), h))
            .collect())
    }

    fn error(&self, operation: &'static str, stream: &str, code: i32, timeout_s: f64) -> LslError {
        match code {
            LSL_LOST_ERROR => LslError::Lost {
                stream: stream.to_owned(),
            },
            LSL_TIMEOUT_ERROR => LslError::Timeout {
                operation,
                stream: stream.to_owned(),
                timeout_s,
            },
            LSL_ARGUMENT_ERROR => LslError::Argument {
                operation,
                detail: self.last_error(),
            },
            code => LslError::Internal {
                operation,
                code,
                detail: self.last_error(),
            },
        }
    }
}

/// One entry point, copied out of `lib`.
fn resolve_symbol<T: Copy>(
    lib: &libloading::Library,
    path: &Path,
    symbol: &'static str,
) -> Result<T, LslError> {
    // SAFETY: every caller's `T` is the exact C signature of `symbol` in liblsl 1.18's lsl_c.h;
    // the copied pointer is only called while `lib` is loaded, as both live in the same `Api`.
    match unsafe { lib.get::<T>(symbol.as_bytes()) } {
        Ok(s) => Ok(*s),
        Err(source) => Err(LslError::Symbol {
            path: path.to_path_buf(),
            symbol,
            source,
        }),
    }
}

/// `KEY=value` from a shell-style env file (no quoting).
fn env_value(text: &str, key: &str) -> Option<String> {
    text.lines()
        .filter_map(|l| l.trim().strip_prefix(key)?.strip_prefix('='))
        .map(|v| v.trim().to_owned())
        .find(|v| !v.is_empty())
}

/// One stream's metadata, read once from liblsl, plus the handle an inlet is created from.
pub struct StreamInfo {
    lsl: Lsl,
    handle: NonNull<c_void>,
    name: String,
    stream_type: String,
    n_channels: usize,
    nominal_srate_hz: f64,
    channel_format: ChannelFormat,
    source_id: String,
    uid: String,
    hostname: String,
    channel_labels: Vec<String>,
    channel_units: Vec<String>,
}

// SAFETY: the streaminfo handle is owned by this value alone (never aliased) and liblsl's
// streaminfo objects have no thread affinity, so moving one to another thread is fine.
unsafe impl Send for StreamInfo {}

impl fmt::Debug for StreamInfo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("StreamInfo")
            .field("name", &self.name)
            .field("type", &self.stream_type)
            .field("n_channels", &self.n_channels)
            .field("nominal_srate_hz", &self.nominal_srate_hz)
            .field("channel_format", &self.channel_format)
            .field("source_id", &self.source_id)
            .field("uid", &self.uid)
            .field("hostname", &self.hostname)
            .field("channel_labels", &self.channel_labels)
            .field("channel_units", &self.channel_units)
            .finish_non_exhaustive()
    }
}

impl StreamInfo {
    /// Takes ownership of `handle` (destroyed on drop) and copies its metadata out.
    fn from_owned(lsl: Lsl, handle: NonNull<c_void>) -> Self {
        let api = &lsl.api;
        let h = handle.as_ptr();
        // SAFETY (all reads below): `h` is a live streaminfo we own; the getters only read it and
        // return plain values or strings owned by it, copied by `c_string` at once.
        let (name, stream_type, n_channels, nominal_srate_hz, format, source_id, uid, hostname) = unsafe {
            (
                c_string((api.get_name)(h)),
                c_string((api.get_type)(h)),
                (api.get_channel_count)(h),
                (api.get_nominal_srate)(h),
                (api.get_channel_format)(h),
                c_string((api.get_source_id)(h)),
                c_string((api.get_uid)(h)),
                c_string((api.get_hostname)(h)),
            )
        };
        let (channel_labels, channel_units) = read_channels(api, h);
        Self {
            handle,
            name,
            stream_type,
            n_channels: usize::try_from(n_channels).unwrap_or(0),
            nominal_srate_hz,
            channel_format: ChannelFormat::from_c(format),
            source_id,
            uid,
            hostname,
            channel_labels,
            channel_units,
            lsl,
        }
    }

    pub fn name(&self) -> &str {
        &self.name
    }
    /// Content type, e.g. `EEG` or `Markers`.
    pub fn stream_type(&self) -> &str {
        &self.stream_type
    }
    pub fn n_channels(&self) -> usize {
        self.n_channels
    }
    /// 0.0 for irregular streams (markers).
    pub fn nominal_srate_hz(&self) -> f64 {
        self.nominal_srate_hz
    }
    pub fn channel_format(&self) -> ChannelFormat {
        self.channel_format
    }
    pub fn source_id(&self) -> &str {
        &self.source_id
    }
    /// Unique per outlet instance: differs after the source restarts.
    pub fn uid(&self) -> &str {
        &self.uid
    }
    pub fn hostname(&self) -> &str {
        &self.hostname
    }
    /// `desc/channels/channel/label`, in channel order; empty when the stream has none, and always
    /// empty on a resolved info (resolves carry no desc): use [`Inlet::info`] for the full one.
    pub fn channel_labels(&self) -> &[String] {
        &self.channel_labels
    }
    /// `desc/channels/channel/unit`, one per `<channel>` like [`StreamInfo::channel_labels`]
    /// (`""` for a channel that states none), as the outlet declared it (e.g. `microvolts`).
    pub fn channel_units(&self) -> &[String] {
        &self.channel_units
    }
}

impl Drop for StreamInfo {
    fn drop(&mut self) {
        // SAFETY: we own the handle and nothing else refers to it; it is destroyed once.
        unsafe { (self.lsl.api.destroy_streaminfo)(self.handle.as_ptr()) }
    }
}

/// Labels and units under `desc/channels/channel/{label,unit}`, one of each per `<channel>`; a
/// channel without one reads as "".
fn read_channels(api: &Api, info: Handle) -> (Vec<String>, Vec<String>) {
    let (mut labels, mut units) = (Vec::new(), Vec::new());
    // SAFETY: `info` is a live streaminfo; the XML nodes are borrowed from it and every one is
    // checked for null (pugixml's empty node) before use; names are static NUL-terminated.
    unsafe {
        let desc = (api.get_desc)(info);
        if desc.is_null() {
            return (labels, units);
        }
        let channels = (api.child)(desc, c"channels".as_ptr());
        if channels.is_null() {
            return (labels, units);
        }
        let mut ch = (api.child)(channels, c"channel".as_ptr());
        while !ch.is_null() {
            labels.push(c_string((api.child_value_n)(ch, c"label".as_ptr())));
            units.push(c_string((api.child_value_n)(ch, c"unit".as_ptr())));
            ch = (api.next_sibling_n)(ch, c"channel".as_ptr());
        }
    }
    (labels, units)
}

/// A subscription to one stream, with LSL's clock synchronisation and dejittering on: every
/// timestamp pulled is already on this machine's [`Lsl::local_clock`], smoothed.
///
/// Automatic recovery is off, so a vanished outlet surfaces as [`LslError::Lost`] and the caller
/// decides (flag a gap, re-resolve).
pub struct Inlet {
    lsl: Lsl,
    handle: NonNull<c_void>,
    info: StreamInfo,
}

// SAFETY: the inlet handle is owned by this value alone; liblsl inlets may be used from any
// thread, one at a time (`&mut self` on every pull ensures that; not Sync).
unsafe impl Send for Inlet {}

impl fmt::Debug for Inlet {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Inlet")
            .field("info", &self.info)
            .finish_non_exhaustive()
    }
}

impl Inlet {
    /// Connects to `info`'s stream, buffering up to `max_buflen_s` seconds (rounded up) of
    /// samples that are not pulled in time; waits up to `timeout_s` for the connection and the
    /// full metadata (with channel labels).
    pub fn open(
        lsl: &Lsl,
        info: &StreamInfo,
        max_buflen_s: f64,
        timeout_s: f64,
    ) -> Result<Self, LslError> {
        const OP: &str = "open inlet";
        let api = &lsl.api;
        let max_buflen = max_buflen_s.ceil().clamp(1.0, f64::from(i32::MAX)) as i32;
        // SAFETY: `info.handle` is a live streaminfo; liblsl copies it. Chunking is left to the
        // sender (0), recovery off (0).
        let raw = unsafe { (api.create_inlet)(info.handle.as_ptr(), max_buflen, 0, 0) };
        let Some(handle) = NonNull::new(raw) else {
            return Err(LslError::Internal {
                operation: OP,
                code: 0,
                detail: lsl.last_error(),
            });
        };
        // From here the handle is destroyed by `Partial`'s drop on every error path.
        struct Partial<'a>(&'a Api, NonNull<c_void>);
        impl Drop for Partial<'_> {
            fn drop(&mut self) {
                // SAFETY: the inlet was created above and is destroyed only here.
                unsafe { (self.0.destroy_inlet)(self.1.as_ptr()) }
            }
        }
        let partial = Partial(api, handle);
        let h = handle.as_ptr();
        let mut ec = LSL_NO_ERROR;
        // SAFETY: `h` is a live inlet; `ec` is a valid out-pointer for the call's duration.
        let full = unsafe { (api.get_fullinfo)(h, timeout_s, &mut ec) };
        let full = match NonNull::new(full) {
            Some(full) if ec == LSL_NO_ERROR => StreamInfo::from_owned(lsl.clone(), full),
            other => {
                if let Some(full) = other {
                    // SAFETY: a returned info is ours even on error; destroyed once.
                    unsafe { (api.destroy_streaminfo)(full.as_ptr()) }
                }
                let code = if ec == LSL_NO_ERROR { -4 } else { ec };
                return Err(lsl.error(OP, &info.name, code, timeout_s));
            }
        };
        // SAFETY: live inlet; the flags are known post-processing options.
        let code = unsafe { (api.set_postprocessing)(h, PROC_CLOCKSYNC | PROC_DEJITTER) };
        if code != LSL_NO_ERROR {
            return Err(lsl.error(OP, &info.name, code, timeout_s));
        }
        // SAFETY: as for get_fullinfo.
        unsafe { (api.open_stream)(h, timeout_s, &mut ec) };
        if ec != LSL_NO_ERROR {
            return Err(lsl.error(OP, &info.name, ec, timeout_s));
        }
        std::mem::forget(partial);
        Ok(Self {
            lsl: lsl.clone(),
            handle,
            info: full,
        })
    }

    /// The stream's full metadata, read when the inlet opened (with channel labels).
    pub fn info(&self) -> &StreamInfo {
        &self.info
    }

    /// Appends up to `max_samples` samples to `samples` (row-major, `n_channels` values each)
    /// and their timestamps (s, local clock, dejittered) to `timestamps`, waiting up to
    /// `timeout_s` for the first; returns how many samples were appended (0 on timeout).
    /// Values of non-float32 numeric streams are converted by liblsl.
    pub fn pull_chunk(
        &mut self,
        samples: &mut Vec<f32>,
        timestamps: &mut Vec<f64>,
        max_samples: usize,
        timeout_s: f64,
    ) -> Result<usize, LslError> {
        const OP: &str = "pull_chunk";
        if !self.info.channel_format.is_numeric() {
            return Err(LslError::Format {
                operation: OP,
                stream: self.info.name.clone(),
                format: self.info.channel_format,
            });
        }
        let n_ch = self.info.n_channels.max(1);
        let max_samples = max_samples.max(1);
        let n_values = max_samples * n_ch;
        samples.reserve(n_values);
        timestamps.reserve(max_samples);
        let (s0, t0) = (samples.len(), timestamps.len());
        let mut ec = LSL_NO_ERROR;
        // SAFETY: both vectors have at least `n_values` / `max_samples` spare elements after
        // their current length (reserved above), and we pass exactly those sizes, so liblsl
        // writes only into spare capacity; `ec` is a valid out-pointer.
        let written = unsafe {
            (self.lsl.api.pull_chunk_f)(
                self.handle.as_ptr(),
                samples.as_mut_ptr().add(s0),
                timestamps.as_mut_ptr().add(t0),
                n_values as c_ulong,
                max_samples as c_ulong,
                timeout_s,
                &mut ec,
            )
        } as usize;
        if ec != LSL_NO_ERROR {
            return Err(self.lsl.error(OP, &self.info.name, ec, timeout_s));
        }
        let written = written.min(n_values);
        let n = written / n_ch;
        // SAFETY: liblsl initialised `written` values and one timestamp per sample written
        // (written is a whole number of samples by the API's contract; we round down anyway),
        // all within the reserved capacity.
        unsafe {
            samples.set_len(s0 + n * n_ch);
            timestamps.set_len(t0 + n);
        }
        Ok(n)
    }

    /// Samples buffered and ready to pull now (liblsl may report only 0 or 1).
    pub fn samples_available(&mut self) -> u32 {
        // SAFETY: live inlet.
        unsafe { (self.lsl.api.samples_available)(self.handle.as_ptr()) }
    }

    /// The offset (s) to add to the remote outlet's clock to get this machine's local clock;
    /// the first call waits up to `timeout_s` for an estimate, later calls return at once.
    /// Pulled timestamps already include it.
    pub fn time_correction(&mut self, timeout_s: f64) -> Result<f64, LslError> {
        let mut ec = LSL_NO_ERROR;
        // SAFETY: live inlet; `ec` is a valid out-pointer.
        let offset =
            unsafe { (self.lsl.api.time_correction)(self.handle.as_ptr(), timeout_s, &mut ec) };
        if ec != LSL_NO_ERROR {
            return Err(self
                .lsl
                .error("time_correction", &self.info.name, ec, timeout_s));
        }
        Ok(offset)
    }
}

impl Drop for Inlet {
    fn drop(&mut self) {
        // SAFETY: we own the inlet; destroyed once (disconnects).
        unsafe { (self.lsl.api.destroy_inlet)(self.handle.as_ptr()) }
    }
}

/// An owned outlet handle, shared by the marker and float outlets.
struct Outlet {
    lsl: Lsl,
    handle: NonNull<c_void>,
    name: String,
}

impl Outlet {
    fn new(
        lsl: &Lsl,
        name: &str,
        stream_type: &str,
        channel_labels: &[&str],
        nominal_srate_hz: f64,
        format: ChannelFormat,
        source_id: &str,
    ) -> Result<Self, LslError> {
        const OP: &str = "create outlet";
        let api = &lsl.api;
        let c_name = c_arg(OP, "name", name)?;
        let c_type = c_arg(OP, "type", stream_type)?;
        let c_source = c_arg(OP, "source_id", source_id)?;
        let c_labels = channel_labels
            .iter()
            .map(|l| c_arg(OP, "channel label", l))
            .collect::<Result<Vec<_>, _>>()?;
        // One channel per label; a marker stream has no labels and one channel.
        let n_channels = channel_labels.len().max(1);
        let n_ch = i32::try_from(n_channels).map_err(|_| LslError::Argument {
            operation: OP,
            detail: format!("{n_channels} channels"),
        })?;
        // SAFETY: all strings are NUL-terminated and outlive the call; liblsl validates the rest
        // and returns null on bad values.
        let info = unsafe {
            (api.create_streaminfo)(
                c_name.as_ptr(),
                c_type.as_ptr(),
                n_ch,
                nominal_srate_hz,
                format.to_c(),
                c_source.as_ptr(),
            )
        };
        if info.is_null() {
            return Err(LslError::Argument {
                operation: OP,
                detail: format!("stream {name:?}: {}", lsl.last_error()),
            });
        }
        // SAFETY: `info` is the live streaminfo created above; the desc nodes are borrowed from
        // it and checked for null; the outlet copies the info, which we then destroy once.
        let outlet = unsafe {
            if !c_labels.is_empty() {
                let desc = (api.get_desc)(info);
                let channels = if desc.is_null() {
                    ptr::null_mut()
                } else {
                    (api.append_child)(desc, c"channels".as_ptr())
                };
                if !channels.is_null() {
                    for label in &c_labels {
                        let ch = (api.append_child)(channels, c"channel".as_ptr());
                        if !ch.is_null() {
                            (api.append_child_value)(ch, c"label".as_ptr(), label.as_ptr());
                        }
                    }
                }
            }
            let outlet = (api.create_outlet)(info, 0, 360);
            (api.destroy_streaminfo)(info);
            outlet
        };
        let handle = NonNull::new(outlet).ok_or_else(|| LslError::Internal {
            operation: OP,
            code: 0,
            detail: format!("stream {name:?}: {}", lsl.last_error()),
        })?;
        Ok(Self {
            lsl: lsl.clone(),
            handle,
            name: name.to_owned(),
        })
    }

    fn wait_for_consumers(&self, timeout_s: f64) -> bool {
        // SAFETY: live outlet.
        unsafe { (self.lsl.api.wait_for_consumers)(self.handle.as_ptr(), timeout_s) != 0 }
    }

    fn have_consumers(&self) -> bool {
        // SAFETY: live outlet.
        unsafe { (self.lsl.api.have_consumers)(self.handle.as_ptr()) != 0 }
    }

    fn check(&self, operation: &'static str, code: i32) -> Result<(), LslError> {
        if code == LSL_NO_ERROR {
            Ok(())
        } else {
            Err(self.lsl.error(operation, &self.name, code, 0.0))
        }
    }
}

impl Drop for Outlet {
    fn drop(&mut self) {
        // SAFETY: we own the outlet; destroyed once (inlets see the stream end).
        unsafe { (self.lsl.api.destroy_outlet)(self.handle.as_ptr()) }
    }
}

// SAFETY: the outlet handle is owned by this value alone; liblsl outlets may be pushed to from any
// thread (not Sync: one pusher at a time through `&mut self`).
unsafe impl Send for Outlet {}

/// A one-channel string stream of type `Markers` at irregular rate, for NOIR's events: LabRecorder
/// and other LSL tools record it next to the EEG.
pub struct MarkerOutlet {
    outlet: Outlet,
}

impl fmt::Debug for MarkerOutlet {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("MarkerOutlet")
            .field("name", &self.outlet.name)
            .finish_non_exhaustive()
    }
}

impl MarkerOutlet {
    /// Makes the stream discoverable as `name`; a stable `source_id` lets recorders reconnect.
    pub fn new(lsl: &Lsl, name: &str, source_id: &str) -> Result<Self, LslError> {
        let outlet = Outlet::new(
            lsl,
            name,
            "Markers",
            &[],
            0.0,
            ChannelFormat::String,
            source_id,
        )?;
        Ok(Self { outlet })
    }

    /// Sends `marker` stamped `t_lsl_s` (seconds on [`Lsl::local_clock`]).
    pub fn push(&mut self, marker: &str, t_lsl_s: f64) -> Result<(), LslError> {
        const OP: &str = "push marker";
        let c = c_arg(OP, "marker", marker)?;
        let data = [c.as_ptr()];
        // SAFETY: one channel, one NUL-terminated string that outlives the call (liblsl copies).
        let code = unsafe {
            (self.outlet.lsl.api.push_sample_strt)(
                self.outlet.handle.as_ptr(),
                data.as_ptr(),
                t_lsl_s,
            )
        };
        self.outlet.check(OP, code)
    }

    /// Sends `marker` stamped now.
    pub fn push_now(&mut self, marker: &str) -> Result<(), LslError> {
        const OP: &str = "push marker";
        let c = c_arg(OP, "marker", marker)?;
        let data = [c.as_ptr()];
        // SAFETY: as in `push`.
        let code = unsafe {
            (self.outlet.lsl.api.push_sample_str)(self.outlet.handle.as_ptr(), data.as_ptr())
        };
        self.outlet.check(OP, code)
    }

    /// Waits up to `timeout_s` for an inlet to connect; true when one has.
    pub fn wait_for_consumers(&self, timeout_s: f64) -> bool {
        self.outlet.wait_for_consumers(timeout_s)
    }

    /// Whether any inlet is connected now.
    pub fn have_consumers(&self) -> bool {
        self.outlet.have_consumers()
    }
}

/// A float32 stream at a regular rate (test and benchmark source; a simulated amplifier).
pub struct FloatOutlet {
    outlet: Outlet,
    n_channels: usize,
}

impl fmt::Debug for FloatOutlet {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("FloatOutlet")
            .field("name", &self.outlet.name)
            .field("n_channels", &self.n_channels)
            .finish_non_exhaustive()
    }
}

impl FloatOutlet {
    /// One channel per label (written to `desc/channels/channel/label`).
    pub fn new(
        lsl: &Lsl,
        name: &str,
        stream_type: &str,
        channel_labels: &[&str],
        sfreq_hz: f64,
        source_id: &str,
    ) -> Result<Self, LslError> {
        let n_channels = channel_labels.len();
        if n_channels == 0 {
            return Err(LslError::Argument {
                operation: "create outlet",
                detail: format!("float stream {name:?} needs at least one channel label"),
            });
        }
        let outlet = Outlet::new(
            lsl,
            name,
            stream_type,
            channel_labels,
            sfreq_hz,
            ChannelFormat::Float32,
            source_id,
        )?;
        Ok(Self { outlet, n_channels })
    }

    /// Sends whole samples (row-major, `n_channels` values each); the last is stamped `t_last_s`
    /// (local clock) and earlier ones are spaced by the nominal rate.
    pub fn push_chunk(&mut self, samples: &[f32], t_last_s: f64) -> Result<(), LslError> {
        const OP: &str = "push_chunk";
        if !samples.len().is_multiple_of(self.n_channels.max(1)) {
            return Err(LslError::Argument {
                operation: OP,
                detail: format!(
                    "{} values is not a whole number of {}-channel samples",
                    samples.len(),
                    self.n_channels
                ),
            });
        }
        if samples.is_empty() {
            return Ok(());
        }
        // SAFETY: the pointer and length describe `samples`, which liblsl only reads (copies).
        let code = unsafe {
            (self.outlet.lsl.api.push_chunk_ft)(
                self.outlet.handle.as_ptr(),
                samples.as_ptr(),
                samples.len() as c_ulong,
                t_last_s,
            )
        };
        self.outlet.check(OP, code)
    }

    /// Waits up to `timeout_s` for an inlet to connect; true when one has.
    pub fn wait_for_consumers(&self, timeout_s: f64) -> bool {
        self.outlet.wait_for_consumers(timeout_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn env_file_values() {
        let text = "NOIR_LIBLSL=/a/liblsl.so.1.18.0\nNOIR_LSL_PYTHON=/a/python\n";
        assert_eq!(
            env_value(text, ENV_LIBLSL).as_deref(),
            Some("/a/liblsl.so.1.18.0")
        );
        assert_eq!(env_value("NOIR_LIBLSL=\n", ENV_LIBLSL), None);
        assert_eq!(env_value("NOIR_LIBLSLX=/b\n", ENV_LIBLSL), None);
    }

    #[test]
    fn a_missing_library_names_the_path() {
        let err = Lsl::load(Path::new("/nonexistent/liblsl.so")).unwrap_err();
        assert!(err.to_string().contains("/nonexistent/liblsl.so"), "{err}");
    }

    #[test]
    fn channel_formats_round_trip() {
        for v in 0..8 {
            assert_eq!(ChannelFormat::from_c(v).to_c(), v);
        }
    }
}
