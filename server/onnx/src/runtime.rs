//! Finding and loading ONNX Runtime.
//!
//! The `ort` crate is built with `load-dynamic`: nothing is downloaded or linked at build time,
//! and the shared library is opened when the first model (a detector, an encoder) is.
//! `scripts/setup` installs PyPI's `onnxruntime` wheel into `build/onnxruntime-venv` and writes
//! the path of the `libonnxruntime.so.*` inside it to `build/onnxruntime.env`.
//!
//! `ort` loads one library per process and panics when that library cannot be loaded or is older
//! than the API it speaks (1.22); [`init`] checks the file first and turns any such panic into a
//! [`OnnxError::RuntimeLoad`] naming the path, so a bad library never takes the server down.

use std::ffi::OsString;
use std::io::Read as _;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use crate::OnnxError;
use crate::workspace_root;

/// Environment variable naming `libonnxruntime.so` (overrides `build/onnxruntime.env`).
pub const ENV_ONNXRUNTIME: &str = "NOIR_ONNXRUNTIME";
/// The file `scripts/setup` writes, relative to the repository root:
/// `NOIR_ONNXRUNTIME=/abs/libonnxruntime.so.1.22.1`.
pub const ONNXRUNTIME_ENV_FILE: &str = "build/onnxruntime.env";

/// The library handed to `ort` in this process, and whether it loaded. `ort` keeps the first
/// path it is given for the life of the process, even when loading it failed.
static LOADED: Mutex<Option<(PathBuf, bool)>> = Mutex::new(None);

/// Where the ONNX Runtime library is, in order: `$NOIR_ONNXRUNTIME`, then `NOIR_ONNXRUNTIME=` in
/// `build/onnxruntime.env` under the working directory and under the workspace root, then
/// `configured` (the `onnxruntime` key of `[perception]` or of an encoder config).
pub fn locate(configured: Option<&Path>) -> Result<PathBuf, OnnxError> {
    let bases = [PathBuf::from("."), workspace_root()];
    locate_in(std::env::var_os(ENV_ONNXRUNTIME), &bases, configured)
}

/// [`locate`] with the environment value and the folders holding `build/` passed in.
pub fn locate_in(
    env_value: Option<OsString>,
    bases: &[PathBuf],
    configured: Option<&Path>,
) -> Result<PathBuf, OnnxError> {
    let mut looked = Vec::new();
    match env_value {
        Some(p) if !p.is_empty() => {
            let p = PathBuf::from(p);
            if p.is_file() {
                return Ok(p);
            }
            looked.push(format!("${ENV_ONNXRUNTIME}={} (no such file)", p.display()));
        }
        _ => looked.push(format!("${ENV_ONNXRUNTIME} (unset)")),
    }
    for base in bases {
        let file = base.join(ONNXRUNTIME_ENV_FILE);
        let file = std::path::absolute(&file).unwrap_or(file);
        match std::fs::read_to_string(&file) {
            Ok(text) => match env_value_in(&text, ENV_ONNXRUNTIME) {
                Some(p) if Path::new(&p).is_file() => return Ok(PathBuf::from(p)),
                Some(p) => looked.push(format!("{} names {p} (no such file)", file.display())),
                None => looked.push(format!("{} has no {ENV_ONNXRUNTIME}=", file.display())),
            },
            Err(_) => looked.push(format!("{} (missing)", file.display())),
        }
    }
    match configured {
        Some(p) if p.is_file() => return Ok(p.to_path_buf()),
        Some(p) => looked.push(format!(
            "the configured onnxruntime = {} (no such file)",
            p.display()
        )),
        None => looked.push("the configured onnxruntime (unset)".into()),
    }
    Err(OnnxError::RuntimeNotFound {
        looked: looked.join("; "),
    })
}

/// The value of `KEY=value` in an env file's lines.
fn env_value_in(text: &str, key: &str) -> Option<String> {
    text.lines().find_map(|line| {
        let value = line.trim().strip_prefix(key)?.strip_prefix('=')?;
        Some(value.trim().to_owned()).filter(|v| !v.is_empty())
    })
}

/// Load ONNX Runtime from `path` for this process (a second call with the same path does
/// nothing; another path is a [`OnnxError::RuntimeConflict`]).
pub fn init(path: &Path) -> Result<(), OnnxError> {
    let mut state = LOADED
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner());
    match state.as_ref() {
        Some((tried, true)) if same_file(tried, path) => return Ok(()),
        Some((tried, _)) if !same_file(tried, path) => {
            return Err(OnnxError::RuntimeConflict {
                loaded: tried.clone(),
                wanted: path.to_path_buf(),
            });
        }
        _ => {}
    }
    let load_error = |detail: String| OnnxError::RuntimeLoad {
        path: path.to_path_buf(),
        detail,
    };
    check_shared_library(path).map_err(load_error)?;
    let path_text = path
        .to_str()
        .ok_or_else(|| load_error("the path is not valid UTF-8".into()))?
        .to_owned();
    *state = Some((path.to_path_buf(), false));
    // `ort` panics (instead of returning an error) when dlopen fails or the library's version is
    // older than its API; catch that here so it becomes an error naming the library.
    let committed =
        std::panic::catch_unwind(move || ort::init_from(path_text).with_name("noir").commit());
    match committed {
        Ok(Ok(_)) => {
            *state = Some((path.to_path_buf(), true));
            Ok(())
        }
        Ok(Err(e)) => Err(load_error(e.to_string())),
        Err(panic) => {
            let detail = panic
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| panic.downcast_ref::<&str>().map(|s| (*s).to_owned()))
                .unwrap_or_else(|| "ONNX Runtime panicked while loading".into());
            Err(load_error(detail))
        }
    }
}

/// The version and build of the loaded ONNX Runtime (e.g. "ORT Build Info: git-branch=rel-1.22.1,
/// ..."), once [`init`] succeeded.
pub fn build_info() -> Option<String> {
    let state = LOADED
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner());
    match state.as_ref() {
        Some((_, true)) => Some(ort::info().to_owned()),
        _ => None,
    }
}

fn same_file(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => a == b,
    }
}

/// A regular file that looks like ONNX Runtime's library, so the common mistakes (a folder, a
/// text file, another library, a release older than `ort`'s API) are told apart before `ort`'s
/// loader sees them (it would panic, and print a backtrace before [`init`] catches it).
fn check_shared_library(path: &Path) -> Result<(), String> {
    let meta = std::fs::metadata(path).map_err(|e| format!("{e} (run scripts/setup)"))?;
    if !meta.is_file() {
        return Err("not a file".into());
    }
    if let Some(minor) = version_in_name(path).filter(|&m| m < ort::MINOR_VERSION) {
        return Err(format!(
            "its name says ONNX Runtime 1.{minor}; this build speaks the 1.{api} API and needs \
             that release or a newer one (scripts/setup installs it)",
            api = ort::MINOR_VERSION
        ));
    }
    if cfg!(target_os = "linux") {
        let mut bytes = Vec::new();
        std::fs::File::open(path)
            .and_then(|mut f| f.read_to_end(&mut bytes))
            .map_err(|e| format!("cannot read it: {e}"))?;
        if !bytes.starts_with(b"\x7fELF") {
            return Err("not a shared library (no ELF header)".into());
        }
        // The entry point `ort` resolves first; its name is in the dynamic string table of
        // every ONNX Runtime build and of nothing else.
        if !contains(&bytes, b"OrtGetApiBase\0") {
            return Err("a shared library, but not ONNX Runtime (no OrtGetApiBase)".into());
        }
    }
    Ok(())
}

/// The minor version in a name like `libonnxruntime.so.1.22.1` (None without one, or for
/// another library's name).
fn version_in_name(path: &Path) -> Option<u32> {
    let name = path.file_name()?.to_str()?;
    let version = name.strip_prefix("libonnxruntime.so.")?;
    let mut parts = version.split('.');
    (parts.next()? == "1").then_some(())?;
    parts.next()?.parse().ok()
}

fn contains(haystack: &[u8], needle: &[u8]) -> bool {
    let Some((&first, rest)) = needle.split_first() else {
        return true;
    };
    let mut at = 0;
    while let Some(i) = haystack[at..].iter().position(|&b| b == first) {
        let start = at + i;
        if haystack[start + 1..].starts_with(rest) {
            return true;
        }
        at = start + 1;
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp_dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("noir-ort-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(dir.join("build")).unwrap();
        dir
    }

    #[test]
    fn env_then_file_then_config() {
        let dir = temp_dir("locate");
        let lib = dir.join("libonnxruntime.so.1.22.1");
        std::fs::write(&lib, b"\x7fELF").unwrap();
        let other = dir.join("other.so");
        std::fs::write(&other, b"\x7fELF").unwrap();
        let bases = [dir.clone()];
        // Nothing anywhere: every place is named, with the way out.
        let err = locate_in(None, &bases, None).unwrap_err().to_string();
        assert!(err.contains("NOIR_ONNXRUNTIME (unset)"), "{err}");
        assert!(err.contains("onnxruntime.env (missing)"), "{err}");
        assert!(err.contains("scripts/setup"), "{err}");
        // Config alone.
        assert_eq!(locate_in(None, &bases, Some(&other)).unwrap(), other);
        // The env file beats the config.
        let env_file = dir.join(ONNXRUNTIME_ENV_FILE);
        std::fs::write(&env_file, format!("NOIR_ONNXRUNTIME={}\n", lib.display())).unwrap();
        assert_eq!(locate_in(None, &bases, Some(&other)).unwrap(), lib);
        // The variable beats both; a variable naming nothing falls through, saying so.
        let env = Some(other.clone().into_os_string());
        assert_eq!(locate_in(env, &bases, None).unwrap(), other);
        let missing = Some(OsString::from(dir.join("nope.so")));
        assert_eq!(locate_in(missing, &bases, None).unwrap(), lib);
        std::fs::write(&env_file, "NOIR_ONNXRUNTIME=/nonexistent/lib.so\n").unwrap();
        let err = locate_in(None, &bases, None).unwrap_err().to_string();
        assert!(
            err.contains("names /nonexistent/lib.so (no such file)"),
            "{err}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn versions_in_names_and_byte_search() {
        assert_eq!(
            version_in_name(Path::new("/x/libonnxruntime.so.1.22.1")),
            Some(22)
        );
        assert_eq!(version_in_name(Path::new("libonnxruntime.so")), None);
        assert_eq!(version_in_name(Path::new("liblsl.so.1.18.0")), None);
        assert_eq!(version_in_name(Path::new("libonnxruntime.so.2.0")), None);
        assert!(contains(b"xxOrtGetApiBase\0yy", b"OrtGetApiBase\0"));
        assert!(!contains(b"OrtGetApiBas", b"OrtGetApiBase"));
        assert!(!contains(b"", b"O"));
        assert!(contains(b"OOrt", b"Ort"));
    }

    #[test]
    fn non_libraries_are_refused_before_loading() {
        let dir = temp_dir("check");
        let text = dir.join("onnxruntime.env");
        std::fs::write(&text, "NOIR_ONNXRUNTIME=x").unwrap();
        assert!(check_shared_library(&text).unwrap_err().contains("ELF"));
        let elf = dir.join("liblsl.so");
        std::fs::write(&elf, b"\x7fELF\x02\x01 lsl_create_inlet\0").unwrap();
        let err = check_shared_library(&elf).unwrap_err();
        assert!(err.contains("not ONNX Runtime"), "{err}");
        let old = dir.join("libonnxruntime.so.1.16.3");
        std::fs::write(&old, b"\x7fELF OrtGetApiBase\0").unwrap();
        let err = check_shared_library(&old).unwrap_err();
        assert!(err.contains("1.16") && err.contains("1.22"), "{err}");
        let good = dir.join("libonnxruntime.so.1.22.1");
        std::fs::write(&good, b"\x7fELF OrtGetApiBase\0").unwrap();
        assert_eq!(check_shared_library(&good), Ok(()));
        assert!(
            check_shared_library(&dir)
                .unwrap_err()
                .contains("not a file")
        );
        assert!(check_shared_library(&dir.join("none.so")).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
