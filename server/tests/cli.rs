//! The `noir` binary as a user runs it: help, bad configuration, serving, SIGTERM.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)] // test code

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn noir() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_noir"));
    c.current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."));
    // The tests' own environment must not leak NOIR_* overrides in.
    for (k, _) in std::env::vars() {
        if k.starts_with("NOIR_") {
            c.env_remove(k);
        }
    }
    // `noir serve` records every run; these tests check serving, not recording, and must not
    // leave files in the repository.
    c.env("NOIR_RECORDING__DIR", "");
    c
}

#[test]
fn help_documents_every_subcommand() {
    let out = noir().arg("--help").output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    for sub in ["serve", "check-config"] {
        assert!(text.contains(sub), "{text}");
    }
    let out = noir().args(["serve", "--help"]).output().unwrap();
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.contains("--config") && text.contains("SIGTERM"),
        "{text}"
    );
}

/// Run `noir serve` with a bad config; it must fail at once with one line on stderr.
fn fails_with(cmd: &mut Command, needles: &[&str]) {
    let out = cmd.output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8(out.stderr).unwrap();
    assert_eq!(err.trim_end().lines().count(), 1, "not one line: {err}");
    for n in needles {
        assert!(err.contains(n), "{n:?} not in {err:?}");
    }
}

#[test]
fn bad_config_fails_at_start_naming_the_key() {
    let dir = std::env::temp_dir().join(format!("noir-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let unknown = dir.join("unknown.toml");
    std::fs::write(&unknown, "[server]\nprot = 80\n").unwrap();
    fails_with(
        noir().args(["serve", "--config"]).arg(&unknown),
        &["prot", "unknown.toml"],
    );

    let typed = dir.join("typed.toml");
    std::fs::write(&typed, "[server]\nport = \"eighty\"\n").unwrap();
    fails_with(
        noir().args(["serve", "--config"]).arg(&typed),
        &["server.port", "typed.toml"],
    );

    let syntax = dir.join("syntax.toml");
    std::fs::write(&syntax, "[server\nport = 1\n").unwrap();
    fails_with(
        noir().args(["serve", "--config"]).arg(&syntax),
        &["syntax.toml", "line 1"],
    );

    fails_with(
        noir().args(["serve"]).env("NOIR_SERVER__BIND", "not-an-ip"),
        &["server.bind", "NOIR_SERVER__BIND"],
    );
    fails_with(
        noir()
            .args(["serve", "--port", "0"])
            .env("NOIR_SERVER__STATIC_DIR", "/nonexistent"),
        &["server.static_dir", "/nonexistent"],
    );
    fails_with(
        noir().args(["serve", "--config", "/nonexistent/x.toml"]),
        &["/nonexistent/x.toml"],
    );

    // A person decides on a real EEG source, and only a person decides.
    let report = dir.join("report");
    fails_with(
        noir()
            .args([
                "demo",
                "--task",
                "WipeSpill",
                "--participant",
                "person",
                "--report",
            ])
            .arg(&report),
        &[
            "--participant person",
            "eeg.source",
            "\"sim\"",
            "lsl:type=EEG",
        ],
    );
    fails_with(
        noir()
            .args(["demo", "--task", "WipeSpill", "--participant", "person"])
            .args(["--look-wrong-first", "sponge.n.01_1", "--report"])
            .arg(&report)
            .env("NOIR_EEG__SOURCE", "lsl:type=EEG"),
        &["--look-wrong-first", "a person decides"],
    );
    // A ROS robot for the Tiago's task is refused before anything starts, naming the key.
    fails_with(
        noir()
            .args(["demo", "--task", "TrashDisposal", "--report"])
            .arg(&report)
            .env("NOIR_ROBOT__BACKEND", "ros"),
        &["TrashDisposal", "robot.ros.robot is Franka"],
    );
    assert!(
        !report.exists(),
        "a refused demo wrote {}",
        report.display()
    );
}

#[test]
fn serve_prints_urls_and_stops_cleanly_on_sigterm() {
    let mut child = noir()
        .args(["serve", "--port", "0"])
        .env("NOIR_LOG__FILTER", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let mut printed = Vec::new();
    for _ in 0..4 {
        printed.push(lines.next().unwrap().unwrap());
    }
    let text = printed.join("\n");
    assert!(text.contains("/participant"), "{text}");
    assert!(text.contains("/experimenter#token="), "{text}");
    let token_line = printed
        .iter()
        .find(|l| l.contains("experimenter token:"))
        .unwrap();
    let token = token_line.rsplit(' ').next().unwrap();
    assert_eq!(token.len(), 32, "{token_line}");
    assert!(text.contains(&format!("#token={token}")));

    Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    exits_cleanly(&mut child, Duration::from_secs(10), "SIGTERM");
}

/// The child ends with success within `timeout` of `signal`.
fn exits_cleanly(child: &mut std::process::Child, timeout: Duration, signal: &str) {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            assert!(status.success(), "{status}");
            return;
        }
        assert!(
            Instant::now() < deadline,
            "noir did not stop within {timeout:?} of {signal}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// `noir robot-sim --roscore`: a roscore of its own, the controller node registered on it with
/// NOIR's topics (the heartbeat's too), and both gone after SIGINT.
#[test]
fn robot_sim_stands_in_for_a_ros_robot_and_stops_on_sigint() {
    if noir_ros::roscore::on_path("rostopic").is_none() {
        noir_testkit::skip(
            "the CLI tests",
            "robot_sim_stands_in_for_a_ros_robot_and_stops_on_sigint, because rostopic is not on PATH (scripts/setup installs Debian's ros-core)",
        );
        return;
    }
    let mut child = noir()
        .args(["robot-sim", "--task", "WipeSpill", "--roscore"])
        .env("NOIR_LOG__FILTER", "warn")
        .env("ROS_HOSTNAME", "127.0.0.1")
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let first = lines.next().unwrap().unwrap();
    let uri = first
        .split_once("on ROS master ")
        .and_then(|(_, rest)| rest.split(' ').next())
        .unwrap_or_else(|| panic!("no master in {first:?}"))
        .to_owned();
    assert!(
        first.starts_with("robot-sim: WipeSpill (Franka)"),
        "{first}"
    );
    let hint = lines.next().unwrap().unwrap();
    assert!(
        hint.contains(&format!("NOIR_ROBOT__ROS__MASTER_URI={uri}")),
        "{hint}"
    );
    let home = std::env::temp_dir().join(format!("noir-cli-ros-{}", std::process::id()));
    let topics = Command::new("rostopic")
        .arg("list")
        .env("ROS_MASTER_URI", &uri)
        .env("ROS_HOME", &home)
        .output()
        .unwrap();
    let topics = String::from_utf8_lossy(&topics.stdout);
    for t in [
        "/noir/skill/command",
        "/noir/skill/status",
        "/noir/skill/stop",
        // The deadman's: the node subscribes to NOIR's heartbeat.
        "/noir/heartbeat",
    ] {
        assert!(topics.lines().any(|l| l == t), "{t} not in {topics}");
    }
    Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    exits_cleanly(&mut child, Duration::from_secs(15), "SIGINT");
    // Its roscore went with it.
    let port = uri.rsplit(':').next().unwrap();
    assert!(
        std::net::TcpStream::connect(format!("127.0.0.1:{port}")).is_err(),
        "the master still listens"
    );
    let _ = std::fs::remove_dir_all(&home);
}

/// `noir learn train`: a participant with too few remembered choices is refused with what is
/// missing; with two choices of each of two (object, skill) labels it trains, keeps the model
/// beside the habits, and says so.
#[test]
fn learn_train_trains_on_a_participants_habits() {
    let model = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/models"))
        .join("efficientnet_lite0.onnx");
    let fetched = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../build/models"))
        .join("efficientnet_lite0.onnx");
    if !model.is_file() && !fetched.is_file() {
        assert!(std::env::var_os("CI").is_none(), "CI must have the encoder");
        noir_testkit::skip(
            "the CLI tests",
            "no efficientnet_lite0.onnx (scripts/fetch-models)",
        );
        return;
    }
    let dir = std::env::temp_dir().join(format!("noir-learn-train-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let habits = dir.join("models/P7/habits");
    std::fs::create_dir_all(&habits).unwrap();
    let config = dir.join("lab.toml");
    std::fs::write(
        &config,
        format!(
            "[session]\nmodels_dir = \"{}\"\n[learn.retrieval]\nhidden = [32]\noutput = 16\nepochs = 20\n",
            dir.join("models").display()
        ),
    )
    .unwrap();
    let line = |object: &str, skill: &str, hot: usize| {
        let mut features = vec![0.0f32; 1280];
        features[hot] = 1.0;
        serde_json::json!({
            "t_server_us": 0, "task": "T", "object_id": object, "skill": skill,
            "positions": [], "image": "0001.png",
            "encoder": "efficientnet_lite0.onnx:features", "features": features,
        })
        .to_string()
    };
    let train = || {
        noir()
            .args(["learn", "train", "--participant", "P7", "--config"])
            .arg(&config)
            .output()
            .unwrap()
    };
    std::fs::write(habits.join("habits.jsonl"), line("mug", "pick", 0) + "\n").unwrap();
    let out = train();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("1 remembered choices of participant P7") && err.contains("training set"),
        "{err}"
    );
    let lines = [
        line("mug", "pick", 0),
        line("mug", "pick", 1),
        line("sponge", "wipe", 2),
        line("sponge", "wipe", 3),
    ];
    std::fs::write(habits.join("habits.jsonl"), lines.join("\n") + "\n").unwrap();
    let out = train();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        text.contains("trained on 4 choices of P7 (2 object-skill labels)"),
        "{text}"
    );
    assert!(habits.join("retrieval/retrieval.json").is_file());
    let _ = std::fs::remove_dir_all(&dir);
}
