//! Test support for the workspace's suites: the one way a test skips.
//!
//! A test whose prerequisite is missing (a tool, a data set, a model, a browser) calls [`skip`]
//! and returns. Under CI (`CI` set), where `scripts/setup` has run and `../shared` is beside the
//! checkout, that is a failure naming what is missing; locally it is a skip that says so on
//! stderr and is appended to the run's skip list (`$TESTKIT_SKIP_LOG`: not `NOIR_`-prefixed,
//! which the server would read as config), which `scripts/test` counts and prints at the end
//! (`cargo test` hides a passing test's output).

#![allow(clippy::print_stderr)] // a skip says so on stderr

use std::io::Write as _;

/// The environment variable naming the file skips are listed in.
pub const SKIP_LOG_ENV: &str = "TESTKIT_SKIP_LOG";

/// `test` cannot run because `missing` (what, and the command that brings it). Panics under
/// CI; otherwise prints and lists the skip. The caller returns after it.
#[track_caller]
pub fn skip(test: &str, missing: &str) {
    let missing = missing.replace('\n', " ");
    assert!(
        std::env::var_os("CI").is_none(),
        "CI must run {test}, but {missing}"
    );
    record(test, &missing);
}

/// Set (to `1`) in a test process that [`in_private_network`] started inside its namespace.
pub const NETNS_ENV: &str = "TESTKIT_NETNS";

/// Multicast discovery (DDS) must never leave this machine: a test that needs it runs inside a
/// private network namespace of its own, with only `lo` (up, multicast on, 224.0.0.0/4 routed
/// to it). Call at the top of the test with its name: outside the namespace this re-runs the
/// one test there (`unshare -n`, needs root or user namespaces) and panics if it failed; it
/// returns true only inside, where the test's body then runs. A machine where `unshare` cannot
/// make the namespace is a [`skip`] (a failure under CI).
#[track_caller]
pub fn in_private_network(test: &str) -> bool {
    if std::env::var_os(NETNS_ENV).is_some() {
        return true;
    }
    let exe = match std::env::current_exe() {
        Ok(e) => e,
        Err(e) => {
            skip(test, &format!("the test binary's path is unknown: {e}"));
            return false;
        }
    };
    // Probe first, so a machine without the rights is a skip and not a failed test.
    let probe = std::process::Command::new("unshare")
        .args(["-n", "true"])
        .status();
    if !probe.is_ok_and(|s| s.success()) {
        skip(
            test,
            "`unshare -n` cannot make a network namespace here (needs root, or user namespaces, and util-linux)",
        );
        return false;
    }
    let script = "ip link set lo up multicast on && ip route add 224.0.0.0/4 dev lo && exec \"$@\"";
    let status = std::process::Command::new("unshare")
        .args(["-n", "sh", "-c", script, "sh"])
        .arg(&exe)
        .args([test, "--exact", "--nocapture", "--test-threads=1"])
        .env(NETNS_ENV, "1")
        .status();
    match status {
        Ok(s) => assert!(
            s.success(),
            "{test} failed inside its network namespace ({s})"
        ),
        Err(e) => panic!("{test}: cannot run unshare: {e}"),
    }
    false
}

fn record(test: &str, missing: &str) {
    eprintln!("SKIPPED: {test}: {missing}");
    if let Some(path) = std::env::var_os(SKIP_LOG_ENV) {
        list(std::path::Path::new(&path), test, missing);
    }
}

/// Append the skip to the list at `path`, one write per line (parallel tests append whole
/// lines); a list that cannot be written is said, not fatal.
fn list(path: &std::path::Path, test: &str, why: &str) {
    let line = format!("{test}\t{why}\n");
    let written = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .and_then(|mut f| f.write_all(line.as_bytes()));
    if let Err(e) = written {
        eprintln!(
            "noir-testkit: cannot list the skip in {}: {e}",
            path.display()
        );
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn skips_are_listed_one_line_each() {
        let path = std::env::temp_dir().join(format!("noir-skips-{}.txt", std::process::id()));
        let _ = std::fs::remove_file(&path);
        list(&path, "a", "no roscore");
        list(&path, "b", "no model");
        assert_eq!(
            std::fs::read_to_string(&path).unwrap(),
            "a\tno roscore\nb\tno model\n"
        );
        let _ = std::fs::remove_file(&path);
    }
}
