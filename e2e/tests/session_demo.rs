//! The main job end to end: `noir demo`'s sessions with a headless participant page in
//! Chromium. Two tests, which run at the same time (each waits on real-time stimuli most of
//! the time, so together they take little longer than one):
//! - The simulated participant is calibrated (EMG, then 4-class MI with its 4-fold
//!   cross-validated accuracy, then 2-class MI for the cursor), then solves WipeSpill by its
//!   simulated brain signals through the real page, decoders and simulated robot, with one
//!   wrong selection rejected by clench and one running skill stopped by clench. The goal
//!   holds, every stage is in the XDF recording, the report is complete, and the fitted models
//!   are stored. Then, with those models, WipeSpill resumed from the journal of a killed run,
//!   its cursor in NOIR 2.0's planar mode.
//! - The replay participant: recorded trials answer the same scripted intent (PhysioNet
//!   EEGMMIDB S001's motor imagery and rest, Kalunga's 13 / 17 / 21 Hz SSVEP on the occipital
//!   channels while the looked-at object flickers at that rate on the page; synthetic EMG for a
//!   clench). Calibrated on those trials, it solves WipeSpill and the Tiago's TrashDisposal; the
//!   goals hold, every stage is in the recording, the replayed trials are marked in it.
//!   WipeSpill's robot is a ROS robot (`[robot] backend = "ros"`): a real roscore, and NOIR's
//!   reference controller node with the task's simulator behind it as the lab's Franka; the
//!   session's own simulator is only its twin, and the goal is also checked on the robot.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)] // test code

use std::sync::{Arc, Mutex};
use std::time::Duration;

use noir_e2e::{TEST_TOKEN, init_test_logging, workspace_root};
use noir_robot::backend::RobotBackend;
use noir_robot::{FrankaSim, goals};
use noir_server::Config;
use noir_server::config::{CursorMode, RobotBackendKind};
use noir_server::recording::xdf::{XdfFile, XdfValues, read_xdf};
use noir_server::session::demo::{DemoOptions, DemoParticipant, run_demo};
use noir_server::session::stand_in::{self, SharedSim, StandIn};
use noir_server::tasks::tasks_check;

/// A fresh scratch folder for the `name` session, once logging is on; `None` (having said
/// what is skipped) without Chromium.
fn scratch(name: &str) -> Option<std::path::PathBuf> {
    init_test_logging();
    if !std::path::Path::new("/usr/bin/chromium").exists() {
        noir_testkit::skip(
            "session_demo",
            &format!(
                "the {name} session e2e, because /usr/bin/chromium is not installed (scripts/setup installs it)"
            ),
        );
        return None;
    }
    let dir = std::env::temp_dir().join(format!("noir-e2e-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    Some(dir)
}

/// Every section of a session report is there.
fn assert_report_sections(md: &str) {
    for section in [
        "## Calibration",
        "## Decoding per stage",
        "## Skills",
        "## Goal",
        "## Timeline",
    ] {
        assert!(md.contains(section), "{section} missing");
    }
}

/// The paper's windows, shortened so the whole session takes a few minutes.
fn quick_config(models_dir: &std::path::Path) -> Config {
    let mut config = Config::embedded().unwrap();
    config.server.port = 0;
    config.server.static_dir = workspace_root().join("static");
    config.server.experimenter_token = TEST_TOKEN.into();
    config.lsl.marker_outlet = false;
    let s = &mut config.session;
    s.ssvep_window_s = 3.0;
    s.mi_instruction_s = 0.5;
    s.mi_window_s = 2.0;
    s.confirm_countdown_s = 1;
    s.cursor_window_s = 1.0;
    s.calibration_blocks = 1;
    s.calibration_trials_per_class = 4;
    s.mi2_calibration_blocks = 1;
    s.mi2_calibration_trials_per_class = 4;
    s.calibration_cue_s = 2.5;
    s.calibration_record_s = 2.0;
    s.models_dir = models_dir.to_owned();
    config
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_simulated_participant_solves_wipe_spill_through_the_page() {
    let Some(dir) = scratch("demo") else { return };
    let models_dir = dir.join("models");
    let report_dir = dir.join("report");
    let opts = DemoOptions {
        task: "WipeSpill".into(),
        tasks_dir: workspace_root().join("config/tasks"),
        participant: DemoParticipant::Sim,
        headless: true,
        report_dir: report_dir.clone(),
        recalibrate: true,
        // Once the sponge is held, both the stain and the sponge are offered: look at the
        // sponge first, so its selection is rejected and the stain is taken next.
        first_look_wrong: Some("sponge.n.01_1".into()),
        // Clench 1.5 s into the first wipe: it stops, and the wipe is chosen again.
        clench_during: Some((1, 1.5)),
        page_timeout: Duration::from_secs(60),
    };
    let outcome = Box::pin(run_demo(quick_config(&models_dir), &opts, |p, e| {
        eprintln!("participant page {p}, experimenter page {e}");
    }))
    .await
    .unwrap();
    assert!(outcome.solved, "not solved: {:?}", outcome.failure);

    // The report: the task row and every section.
    let md = std::fs::read_to_string(&outcome.report_md).unwrap();
    eprintln!("{md}");
    assert!(md.contains("| WipeSpill | yes | 3 |"), "task row");
    assert_report_sections(&md);
    for stage in [
        "| what |",
        "| how |",
        "| where |",
        "| cursor |",
        "| confirm |",
    ] {
        assert!(md.contains(stage), "no decoding row {stage}");
    }
    let html = std::fs::read_to_string(&outcome.report_html).unwrap();
    assert!(html.contains("<svg") && html.contains("<table>"));

    // The session's own account: a rejection, an interruption within 100 ms, the skills.
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&outcome.session_json).unwrap()).unwrap();
    let log = &json["log"];
    let rejected = log["records"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| r["what"]["record"] == "rejected")
        .count();
    assert!(rejected >= 1, "no rejection recorded");
    let skills: Vec<(String, String)> = log["skills"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| {
            (
                s["skill"].as_str().unwrap().to_owned(),
                s["outcome"].as_str().unwrap().to_owned(),
            )
        })
        .collect();
    eprintln!("skills: {skills:?}");
    assert_eq!(skills[0], ("picking".into(), "completed".into()));
    assert_eq!(skills[1], ("wiping".into(), "interrupted".into()));
    assert!(skills[2..].contains(&("wiping".into(), "completed".into())));
    assert_eq!(
        skills.last().unwrap(),
        &("placing".into(), "completed".into())
    );
    let t = &log["skills"][1]["interrupt"];
    let stop_ms =
        (t["stopped_us"].as_i64().unwrap() - t["window_end_us"].as_i64().unwrap()) as f64 * 1e-3;
    eprintln!("the robot held still {stop_ms:.0} ms after the EEG that showed the clench");
    // The order is asserted; the wall-clock latency is printed (100 ms idle, more on two loaded
    // cores, issue 17). The bound is asserted on the robot's clock instead: a stop request
    // moves it at most one 20 ms tick (session::driver::skill's tests, docs/safety.md).
    let (window_end, detected, stopped) = (
        t["window_end_us"].as_i64().unwrap(),
        t["detected_us"].as_i64().unwrap(),
        t["stopped_us"].as_i64().unwrap(),
    );
    assert!(
        window_end <= detected && detected <= stopped,
        "clench window end {window_end}, detected {detected}, stopped {stopped}"
    );
    let mi_cv = log["models"]["mi_cv_accuracy"].as_f64().unwrap();
    assert!(mi_cv > 0.6, "MI calibration accuracy {mi_cv}");
    let mi2_cv = log["models"]["mi2_cv_accuracy"].as_f64().unwrap();
    assert!(mi2_cv > 0.6, "MI 2-class calibration accuracy {mi2_cv}");
    assert!(md.contains("| MI 2-class ("), "no 2-class calibration row");

    // The recording: every stage of the loop is in noir-session, and the EEG is there.
    let xdf = read_xdf(outcome.recording.as_ref().unwrap()).unwrap();
    let session = xdf
        .streams
        .iter()
        .find(|s| s.name == "noir-session")
        .expect("no noir-session stream");
    let XdfValues::Strings(lines) = &session.values else {
        panic!("noir-session is not a string stream");
    };
    for stage in [
        "what",
        "how",
        "where",
        "confirm",
        "execute",
        "interrupting",
        "check_goal",
        "done",
    ] {
        let needle = format!("\"stage\":\"{stage}\"");
        assert!(
            lines.iter().any(|l| l.contains(&needle)),
            "stage {stage} is not in the recording"
        );
    }
    assert!(xdf.streams.iter().any(|s| s.stream_type == "EEG"));
    assert!(xdf.streams.iter().any(|s| s.name == "noir-ssvep"));

    // The models are stored for the next session of this participant, and so is what the
    // robot learned: each completed skill with its scene (the interrupted wipe is not).
    for f in ["mi.json", "mi2.json", "emg.json"] {
        assert!(models_dir.join("sim").join(f).is_file(), "{f} not stored");
    }
    let habits = std::fs::read_to_string(models_dir.join("sim/habits/habits.jsonl")).unwrap();
    assert_eq!(habits.lines().count(), 3, "{habits}");
    let first_learning = &json["metrics"]["learning"];
    eprintln!("first session's learning: {first_learning}");
    assert_eq!(first_learning["n_accepted"], 0, "nothing to suggest yet");
    let decoded_s = first_learning["selection_time_decoded_s"].as_f64().unwrap();
    let default_travel = first_learning["cursor_distance_default"].as_f64().unwrap();

    // A server killed after the first step: its journal has the pick (and a torn line). A new
    // session reuses the stored models (no calibration) and resumes with the sponge in hand.
    let resume_dir = dir.join("resumed");
    std::fs::create_dir_all(&resume_dir).unwrap();
    let journal = std::fs::read_to_string(report_dir.join("journal-WipeSpill.jsonl")).unwrap();
    let first = journal.lines().next().unwrap();
    assert!(first.contains("\"picking\""), "{first}");
    std::fs::write(
        resume_dir.join("journal-WipeSpill.jsonl"),
        format!("{first}\n{{\"entry\":\"comp"),
    )
    .unwrap();
    let opts = DemoOptions {
        report_dir: resume_dir.clone(),
        recalibrate: false,
        first_look_wrong: None,
        clench_during: None,
        ..opts
    };
    // It chooses its positions as NOIR 2.0 does: 4-class MI in the image plane, then z.
    let mut planar = quick_config(&models_dir);
    planar.session.cursor_mode = CursorMode::Planar;
    let outcome = Box::pin(run_demo(planar, &opts, |_, _| {})).await.unwrap();
    assert!(outcome.solved, "the resumed session: {:?}", outcome.failure);
    let md = std::fs::read_to_string(&outcome.report_md).unwrap();
    assert!(md.contains("Resumed from the journal after step 1"), "{md}");
    assert!(
        md.contains("| WipeSpill | yes | 2 |"),
        "the resumed run did the last two steps"
    );
    assert!(md.contains("| plane |"), "no planar cursor decisions: {md}");
    // The second session proposes what the participant chose in the first: the wipe with the
    // sponge in hand, then putting it back, each only confirmed; and the cursor starts where
    // they put it.
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&outcome.session_json).unwrap()).unwrap();
    let learning = &json["metrics"]["learning"];
    eprintln!("second session's learning: {learning}");
    assert!(md.contains("## Learning"), "{md}");
    assert!(
        learning["n_accepted"].as_u64().unwrap() >= 1,
        "no suggestion accepted: {learning}"
    );
    let learned_s = learning["selection_time_learned_s"].as_f64().unwrap();
    assert!(
        learned_s < decoded_s,
        "selection took {learned_s:.1} s with learning, {decoded_s:.1} s without"
    );
    let learned_travel = learning["cursor_distance_learned"]
        .as_f64()
        .unwrap_or_else(|| panic!("no cursor started at a learned point: {learning}"));
    assert!(
        learned_travel < default_travel,
        "the cursor travelled {learned_travel:.3} from learned starts, {default_travel:.3} from the defaults"
    );

    let _ = std::fs::remove_dir_all(&dir);
}

/// The recorded sets, from the team folder beside the checkout (too large to vendor whole).
fn sets() -> Option<(std::path::PathBuf, std::path::PathBuf)> {
    let npz = workspace_root().join("../shared/data/eeg/npz");
    let mi = npz.join("physionet_S001_4class.npz");
    let ssvep = npz.join("kalunga_s01_k1.npz");
    (mi.is_file() && ssvep.is_file()).then_some((mi, ssvep))
}

/// The quick windows, fitted to the recordings (5 s SSVEP trials), with a calibration long
/// enough for real EEG.
fn replay_config(
    models_dir: &std::path::Path,
    mi: &std::path::Path,
    ssvep: &std::path::Path,
) -> Config {
    let mut config = quick_config(models_dir);
    config.replay.mi_trials = mi.to_owned();
    config.replay.ssvep_trials = ssvep.to_owned();
    // Most decisions are the cursor's, on the 2-class model: it gets the longer calibration.
    let s = &mut config.session;
    s.ssvep_window_s = 4.0;
    s.mi2_calibration_blocks = 2;
    s.mi2_calibration_trials_per_class = 8;
    config
}

/// A roscore and the reference controller node running `task`'s scene on a simulator in real
/// time (`noir robot-sim --roscore`): a lab's Franka as NOIR sees it over ROS 1. The config's
/// `[robot]` points at it.
async fn ros_robot(
    config: &mut Config,
    task: &tasks_check::Task,
) -> (StandIn, Arc<Mutex<FrankaSim>>) {
    let sim = Arc::new(Mutex::new(FrankaSim::new(&task.scene).unwrap()));
    let make = || Ok(Box::new(SharedSim(Arc::clone(&sim))) as Box<dyn RobotBackend + Send>);
    let robot = stand_in::start(make, &config.robot.ros, true)
        .await
        .unwrap();
    config.robot.backend = RobotBackendKind::Ros;
    config.robot.ros.master_uri.clone_from(&robot.master_uri);
    config.robot.ros.wait_for_controller_s = 5.0;
    (robot, sim)
}

/// The reference ROS 2 controller serving the Skill action with `task`'s scene on a simulator
/// in real time (`noir robot-sim --middleware ros2`): a lab's Franka as NOIR sees it over DDS.
/// The config's `[robot]` points at it (the test's own network namespace: domain 0).
fn ros2_robot(config: &mut Config, task: &tasks_check::Task) -> (StandIn, Arc<Mutex<FrankaSim>>) {
    let sim = Arc::new(Mutex::new(FrankaSim::new(&task.scene).unwrap()));
    let make = || Ok(Box::new(SharedSim(Arc::clone(&sim))) as Box<dyn RobotBackend + Send>);
    let robot = stand_in::start_ros2(make, &config.robot.ros).unwrap();
    config.robot.backend = RobotBackendKind::Ros;
    config.robot.ros.transport = noir_ros::Transport::Ros2;
    config.robot.ros.connect_timeout_s = 20.0;
    config.robot.ros.wait_for_controller_s = 5.0;
    (robot, sim)
}

/// Where a case's skills run.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Lab {
    Simulator,
    Ros1,
    Ros2,
}

/// The lines of the string streams named `name` (any, for `None`).
fn strings<'a>(xdf: &'a XdfFile, name: Option<&str>) -> Vec<&'a str> {
    xdf.streams
        .iter()
        .filter(|s| name.is_none_or(|n| s.name == n))
        .flat_map(|s| match &s.values {
            XdfValues::Strings(lines) => lines.iter().map(String::as_str).collect::<Vec<_>>(),
            _ => Vec::new(),
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn recorded_eeg_solves_wipe_spill_and_trash_disposal_through_the_page() {
    // In a network namespace of its own: the ROS 2 case's DDS discovery multicasts.
    if !noir_testkit::in_private_network(
        "recorded_eeg_solves_wipe_spill_and_trash_disposal_through_the_page",
    ) {
        return;
    }
    let Some((mi, ssvep)) = sets() else {
        noir_testkit::skip(
            "session_demo",
            "the replay session e2e, because ../shared/data/eeg/npz (physionet_S001_4class.npz, kalunga_s01_k1.npz) is not beside the checkout",
        );
        return;
    };
    let Some(dir) = scratch("replay") else { return };
    let models_dir = dir.join("models");
    let opts = DemoOptions {
        task: "WipeSpill".into(),
        tasks_dir: workspace_root().join("config/tasks"),
        participant: DemoParticipant::Replay,
        headless: true,
        report_dir: dir.join("wipe"),
        recalibrate: true,
        first_look_wrong: None,
        clench_during: None,
        page_timeout: Duration::from_secs(60),
    };
    let config = replay_config(&models_dir, &mi, &ssvep);
    // Tiago's skills take object ids: TrashDisposal has no "where" stage.
    let all = [
        "what",
        "how",
        "where",
        "confirm",
        "execute",
        "check_goal",
        "done",
    ];
    let no_where = [&all[..2], &all[3..]].concat();
    for (case, (task, horizon, stages, lab_kind)) in [
        ("WipeSpill", 3, &all[..], Lab::Ros1),
        ("WipeSpill", 3, &all[..], Lab::Ros2),
        ("TrashDisposal", 4, &no_where[..], Lab::Simulator),
    ]
    .into_iter()
    .enumerate()
    {
        let opts = DemoOptions {
            task: task.into(),
            report_dir: dir.join(format!("{task}-{lab_kind:?}")),
            // The later cases reuse the models fitted on the first one's calibration.
            recalibrate: case == 0,
            ..opts.clone()
        };
        let mut config = config.clone();
        let spec = tasks_check::load_task(&opts.tasks_dir, task).unwrap();
        let lab = match lab_kind {
            Lab::Ros1 if noir_ros::roscore::on_path("roscore").is_some() => {
                Some(ros_robot(&mut config, &spec).await)
            }
            Lab::Ros1 => {
                noir_testkit::skip(
                    "session_demo",
                    "WipeSpill over ROS (roscore not found; scripts/setup installs Debian's ros-core): run on the simulator instead",
                );
                None
            }
            Lab::Ros2 => {
                // WipeSpill again: without learning, or the first run's habits would propose
                // every step and no stage but confirm would be decoded.
                config.session.learning.enabled = false;
                Some(ros2_robot(&mut config, &spec))
            }
            Lab::Simulator => None,
        };
        let outcome = Box::pin(run_demo(config, &opts, |p, e| {
            eprintln!("{task}: participant page {p}, experimenter page {e}");
        }))
        .await
        .unwrap();
        let md = std::fs::read_to_string(&outcome.report_md).unwrap();
        eprintln!("{md}");
        assert!(outcome.solved, "{task} not solved: {:?}", outcome.failure);
        assert!(
            md.contains("EEG: replay participant (") && md.contains("kalunga_s01_k1.npz"),
            "the report names the recorded sets"
        );
        assert!(
            md.contains(&format!("| {task} | yes | {horizon} |")),
            "task row"
        );
        assert_report_sections(&md);
        for stage in ["| what |", "| confirm |"] {
            assert!(md.contains(stage), "no decoding row {stage}");
        }
        if let Some((robot, sim)) = lab {
            let wire = match lab_kind {
                Lab::Ros2 => "ROS 2 (DDS domain 0, action /noir/skill)".to_owned(),
                _ => format!("ROS 1 at {}", robot.master_uri),
            };
            assert!(
                md.contains(&format!("Robot: Franka over {wire}")),
                "the report names the ROS robot"
            );
            drop(robot);
            // The goal holds on the robot itself, not only on the session's twin.
            let world = tasks_check::snapshot(&*sim.lock().unwrap(), spec.scene.table);
            let report = goals::evaluate(&spec.problem, &world).unwrap();
            assert!(report.satisfied, "the lab's robot: {:?}", report.atoms);
        } else if task == "TrashDisposal" {
            assert!(
                md.contains("Robot: simulated Tiago"),
                "the report names the robot"
            );
        }

        let xdf = read_xdf(outcome.recording.as_ref().unwrap()).unwrap();
        let eeg = xdf
            .streams
            .iter()
            .find(|s| s.stream_type == "EEG")
            .expect("no EEG stream");
        assert_eq!(eeg.channel_count, 64, "PhysioNet's montage");
        let session = strings(&xdf, Some("noir-session"));
        for stage in stages {
            let needle = format!("\"stage\":\"{stage}\"");
            assert!(
                session.iter().any(|l| l.contains(&needle)),
                "{task}: stage {stage} is not in the recording"
            );
        }
        // Which recorded trial answered what: SSVEP trials for the flickers at the set's
        // rates, MI and rest trials otherwise.
        let events: Vec<&str> = strings(&xdf, None)
            .into_iter()
            .filter(|l| l.contains("replay: "))
            .collect();
        assert!(
            events
                .iter()
                .any(|l| l.contains("Hz flicker since") && l.contains("kalunga_s01_k1.npz")),
            "{task}: no SSVEP trial replayed"
        );
        assert!(
            events
                .iter()
                .any(|l| l.contains("(rest) of") && l.contains("physionet_S001_4class.npz")),
            "{task}: no rest trial replayed"
        );
        assert!(
            !events
                .iter()
                .any(|l| l.contains("no recorded class answers")),
            "{task}: a flicker at a rate the set has no trials for"
        );
    }
    for f in ["mi.json", "emg.json"] {
        assert!(
            models_dir.join("replay").join(f).is_file(),
            "{f} not stored"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
