//! The main job on real EEG: `noir demo --participant replay` with a headless participant page
//! in Chromium. Recorded trials answer the scripted participant's intent (PhysioNet EEGMMIDB
//! S001's motor imagery and rest, Kalunga's 13 / 17 / 21 Hz SSVEP on the occipital channels
//! while the looked-at object flickers at that rate on the page; synthetic EMG for a clench):
//! it is calibrated (EMG, 4-class MI) on those trials, then solves WipeSpill and the Tiago's
//! TrashDisposal through the real page, decoders and simulated robots. The goals hold, every
//! stage is in the recording, the replayed trials are marked in it, and the reports are complete.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)] // test code

use std::time::Duration;

use noir_e2e::{TEST_TOKEN, init_test_logging, workspace_root};
use noir_server::Config;
use noir_server::recording::xdf::{XdfFile, XdfValues, read_xdf};
use noir_server::session::demo::{DemoOptions, DemoParticipant, run_demo};

/// The recorded sets, from the team folder beside the checkout (too large to vendor whole).
fn sets() -> Option<(std::path::PathBuf, std::path::PathBuf)> {
    let npz = workspace_root().join("../shared/data/eeg/npz");
    let mi = npz.join("physionet_S001_4class.npz");
    let ssvep = npz.join("kalunga_s01_k1.npz");
    (mi.is_file() && ssvep.is_file()).then_some((mi, ssvep))
}

/// Windows fitted to the recordings (5 s SSVEP trials, 3 s MI epochs), a short calibration.
fn replay_config(
    models_dir: &std::path::Path,
    mi: &std::path::Path,
    ssvep: &std::path::Path,
) -> Config {
    let mut config = Config::embedded().unwrap();
    config.server.port = 0;
    config.server.static_dir = workspace_root().join("static");
    config.server.experimenter_token = TEST_TOKEN.into();
    config.lsl.marker_outlet = false;
    config.replay.mi_trials = mi.to_owned();
    config.replay.ssvep_trials = ssvep.to_owned();
    let s = &mut config.session;
    s.ssvep_window_s = 4.0;
    s.mi_instruction_s = 0.5;
    s.mi_window_s = 2.0;
    s.confirm_countdown_s = 1;
    s.cursor_window_s = 1.0;
    s.calibration_blocks = 2;
    s.calibration_trials_per_class = 4;
    s.calibration_cue_s = 2.5;
    s.calibration_record_s = 2.0;
    s.models_dir = models_dir.to_owned();
    config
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
    init_test_logging();
    if !std::path::Path::new("/usr/bin/chromium").exists() {
        eprintln!(
            "SKIPPED: the replay session e2e, because /usr/bin/chromium is not installed (scripts/setup installs it)"
        );
        return;
    }
    let Some((mi, ssvep)) = sets() else {
        eprintln!(
            "SKIPPED: the replay session e2e, because ../shared/data/eeg/npz (physionet_S001_4class.npz, kalunga_s01_k1.npz) is not beside the checkout"
        );
        return;
    };
    let dir = std::env::temp_dir().join(format!("noir-e2e-replay-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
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
    for (task, horizon, stages) in [
        ("WipeSpill", 3, &all[..]),
        ("TrashDisposal", 4, &[&all[..2], &all[3..]].concat()[..]),
    ] {
        let opts = DemoOptions {
            task: task.into(),
            report_dir: dir.join(task),
            // The second task reuses the models fitted on the first one's calibration.
            recalibrate: task == "WipeSpill",
            ..opts.clone()
        };
        let outcome = run_demo(config.clone(), &opts, |p, e| {
            eprintln!("{task}: participant page {p}, experimenter page {e}");
        })
        .await
        .unwrap();
        let md = std::fs::read_to_string(&outcome.report_md).unwrap();
        eprintln!("{md}");
        assert!(outcome.solved, "{task} not solved: {:?}", outcome.failure);
        assert!(
            md.contains(&format!("| {task} | yes | {horizon} |")),
            "task row"
        );
        for section in [
            "## Calibration",
            "## Decoding per stage",
            "## Skills",
            "## Goal",
            "## Timeline",
        ] {
            assert!(md.contains(section), "{section} missing");
        }
        for stage in ["| what |", "| confirm |"] {
            assert!(md.contains(stage), "no decoding row {stage}");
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
