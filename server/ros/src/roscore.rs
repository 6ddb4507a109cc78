//! A roscore of its own, for demos and tests: Debian's `roscore` (scripts/setup installs
//! ros-core) on a free loopback port, in its own process group with its own `ROS_HOME`, ended
//! with it (SIGINT to the group, then SIGKILL) when dropped.

use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use crate::error::RosError;

/// Whether `tool` is an executable file on `PATH`.
pub fn on_path(tool: &str) -> Option<PathBuf> {
    std::env::var_os("PATH").and_then(|paths| {
        std::env::split_paths(&paths)
            .map(|d| d.join(tool))
            .find(|p| p.is_file())
    })
}

/// A running roscore (rosmaster and rosout).
#[derive(Debug)]
pub struct Roscore {
    child: Child,
    home: PathBuf,
    master_uri: String,
}

impl Roscore {
    /// Starts roscore on a free port of 127.0.0.1 and waits (up to `timeout`) until its master
    /// accepts connections.
    pub fn start(timeout: Duration) -> Result<Roscore, RosError> {
        use std::os::unix::process::CommandExt;
        let fail = |message: String| RosError::Roscore { message };
        if on_path("roscore").is_none() {
            return Err(fail(
                "roscore is not on PATH (scripts/setup installs Debian's ros-core)".into(),
            ));
        }
        let port = TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .map_err(|e| fail(format!("no free loopback port: {e}")))?
            .port();
        let master_uri = format!("http://127.0.0.1:{port}");
        let home = std::env::temp_dir().join(format!("noir-roscore-{}-{port}", std::process::id()));
        std::fs::create_dir_all(&home)
            .map_err(|e| fail(format!("cannot create {}: {e}", home.display())))?;
        let mut cmd = Command::new("roscore");
        cmd.args(["-p", &port.to_string()])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .process_group(0);
        env(&mut cmd, &master_uri, &home);
        let child = cmd
            .spawn()
            .map_err(|e| fail(format!("cannot start roscore: {e}")))?;
        let mut core = Roscore {
            child,
            home,
            master_uri,
        };
        let t0 = Instant::now();
        while TcpStream::connect(("127.0.0.1", port)).is_err() {
            if let Ok(Some(status)) = core.child.try_wait() {
                return Err(fail(format!(
                    "roscore exited ({status}) before its master was up; logs in {}",
                    core.home.join("log").display()
                )));
            }
            if t0.elapsed() > timeout {
                return Err(fail(format!(
                    "its master did not open port {port} within {:.0} s",
                    timeout.as_secs_f64()
                )));
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        Ok(core)
    }

    /// `http://127.0.0.1:PORT`.
    pub fn master_uri(&self) -> &str {
        &self.master_uri
    }

    /// Its `ROS_HOME` (logs under `log/`), removed when it ends.
    pub fn home(&self) -> &Path {
        &self.home
    }

    /// Sets a ROS tool's environment for this master (`rostopic`, `rosmsg`, ...).
    pub fn env(&self, cmd: &mut Command) {
        env(cmd, &self.master_uri, &self.home);
    }
}

fn env(cmd: &mut Command, master_uri: &str, home: &Path) {
    cmd.env("ROS_MASTER_URI", master_uri)
        .env("ROS_HOSTNAME", "127.0.0.1")
        .env("ROS_HOME", home)
        .env("ROS_LOG_DIR", home.join("log"));
}

impl Drop for Roscore {
    fn drop(&mut self) {
        let pgid = format!("-{}", self.child.id());
        let _ = Command::new("kill").args(["-INT", "--", &pgid]).status();
        let t0 = Instant::now();
        let mut ended = false;
        while t0.elapsed() < Duration::from_secs(5) {
            if matches!(self.child.try_wait(), Ok(Some(_))) {
                ended = true;
                break;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        if !ended {
            let _ = Command::new("kill").args(["-KILL", "--", &pgid]).status();
            let _ = self.child.wait();
        }
        let _ = std::fs::remove_dir_all(&self.home);
    }
}
