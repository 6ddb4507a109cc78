use std::path::Path;

use noir_robot::backend::{RobotBackend, SkillStatus};
use noir_robot::skills::Workspace;
use noir_robot::{FrankaSim, SkillName};
use noir_session::{ParamKind, ParamValue, Proposal, SkillCatalog};

use super::catalog::{self, FrankaCatalog};
use super::participant::Script;
use crate::camera::robot_view::franka_view;
use crate::tasks::tasks_check::{Task, load_task};

fn task(name: &str) -> Task {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/tasks");
    load_task(&dir, name).unwrap()
}

#[test]
fn the_offer_follows_the_gripper() {
    let t = task("WipeSpill");
    let mut sim = FrankaSim::new(&t.scene).unwrap();
    let offer = FrankaCatalog::new(sim.state());
    assert_eq!(
        offer.skill_names("sponge.n.01_1"),
        [SkillName::Picking, SkillName::Pushing, SkillName::Pulling]
    );
    // A stain cannot be grasped or pushed: nothing is offered for it with an empty hand.
    assert!(offer.skill_names("stain.n.01_1").is_empty());
    assert!(offer.skill_names("no such object").is_empty());
    let status = sim.run_skill(&t.solution[0], 30.0).unwrap();
    assert!(matches!(status, SkillStatus::Done { .. }), "{status:?}");
    let offer = FrankaCatalog::new(sim.state());
    // Holding the sponge (a wiper): wipe the stain; the sponge itself can be put down.
    assert_eq!(offer.skill_names("stain.n.01_1"), [SkillName::Wiping]);
    assert_eq!(offer.skill_names("sponge.n.01_1"), [SkillName::Placing]);
    let choices = offer.skills_for("sponge.n.01_1");
    assert_eq!(choices[0].skill, "placing");
    let kinds: Vec<&ParamKind> = choices[0].params.iter().map(|p| &p.kind).collect();
    assert!(matches!(kinds[0], ParamKind::Position { .. }));
    assert!(matches!(kinds[1], ParamKind::Choice { labels } if labels.len() == 3));
}

#[test]
fn a_reference_step_is_the_objects_skill_and_values_the_loop_would_choose() {
    for name in ["WipeSpill", "PourTea", "SetTable"] {
        let t = task(name);
        let mut sim = FrankaSim::new(&t.scene).unwrap();
        for (i, command) in t.solution.iter().enumerate() {
            let state = sim.state();
            let object = catalog::object_of(command, &state, &t.poses)
                .unwrap_or_else(|| panic!("{name} step {i}: no object"));
            let offer = FrankaCatalog::new(state);
            assert!(
                offer.skill_names(&object).contains(&command.skill()),
                "{name} step {i}: {} is not offered for {object}",
                command.skill()
            );
            let values = catalog::values_of(command, &Workspace::FRANKA);
            let rebuilt = catalog::to_command(
                command.skill().as_str(),
                &object,
                &values,
                &Workspace::FRANKA,
                &t.poses,
                &sim.state(),
            )
            .unwrap();
            assert_eq!(&rebuilt, command, "{name} step {i}");
            let status = sim.run_skill(command, 30.0).unwrap();
            assert!(
                matches!(status, SkillStatus::Done { .. }),
                "{name} step {i}"
            );
        }
    }
}

#[test]
fn wrong_values_are_refused_by_name() {
    let bad = catalog::to_command(
        "placing",
        "sponge.n.01_1",
        &[
            ("position_m".into(), ParamValue::Position([0.5, 0.0, 0.0])),
            ("orientation".into(), ParamValue::Choice(7)),
        ],
        &Workspace::FRANKA,
        &[],
        &FrankaSim::new(&task("WipeSpill").scene).unwrap().state(),
    )
    .unwrap_err();
    assert!(bad.to_string().contains("orientation"), "{bad}");
    let outside = catalog::to_command(
        "wiping",
        "stain.n.01_1",
        &[("start_m".into(), ParamValue::Position([5.0, 0.0, 0.0]))],
        &Workspace::FRANKA,
        &[],
        &FrankaSim::new(&task("WipeSpill").scene).unwrap().state(),
    )
    .unwrap_err();
    assert!(outside.to_string().contains("start_m"), "{outside}");
    let state = FrankaSim::new(&task("WipeSpill").scene).unwrap().state();
    assert!(catalog::to_command("flying", "x", &[], &Workspace::FRANKA, &[], &state).is_err());
}

#[test]
fn the_cursor_maps_image_and_table_both_ways() {
    let view = franka_view();
    let aspect = 640.0 / 480.0;
    for p in [[0.45, -0.2, 0.02], [0.6, 0.3, 0.0], [0.3, 0.0, 0.15]] {
        let frac = view.project(aspect, p).unwrap();
        assert!((0.0..=1.0).contains(&frac[0]) && (0.0..=1.0).contains(&frac[1]));
        let back = view.unproject_at_height(aspect, frac, p[2]).unwrap();
        for k in 0..3 {
            assert!(
                (back[k] - p[k]).abs() < 1e-3,
                "{p:?} -> {frac:?} -> {back:?}"
            );
        }
    }
    // Nearer the robot (smaller x) is higher up in the image, seen from the participant's side.
    let near = view.project(aspect, [0.3, 0.0, 0.0]).unwrap();
    let far = view.project(aspect, [0.7, 0.0, 0.0]).unwrap();
    assert!(near[1] < far[1], "{near:?} {far:?}");
}

#[test]
fn the_scripted_participant_rejects_what_it_does_not_want() {
    let t = task("WipeSpill");
    let sim = FrankaSim::new(&t.scene).unwrap();
    let script = Script::new(t.solution.clone());
    let want = script.want(0, &sim.state()).unwrap();
    assert_eq!(want.object_id, "sponge.n.01_1");
    assert_eq!(want.skill, "picking");
    let object = |id: &str| Proposal::Object {
        object_id: id.into(),
    };
    assert!(Script::accepts(&want, &object("sponge.n.01_1"), 0.03));
    assert!(!Script::accepts(&want, &object("stain.n.01_1"), 0.03));
    let at = |p: [f64; 3]| Proposal::Param {
        name: "position_m".into(),
        value: ParamValue::Position(p),
    };
    assert!(Script::accepts(&want, &at([0.46, -0.2, 0.02]), 0.03));
    assert!(!Script::accepts(&want, &at([0.55, -0.2, 0.02]), 0.03));
    assert!(script.want(t.solution.len(), &sim.state()).is_none());
}

#[test]
fn a_tiago_step_is_the_object_the_participant_points_at() {
    use noir_robot::TiagoSim;
    use noir_robot::tiago::TiagoConfig;

    use super::catalog::TiagoCatalog;
    for name in ["TrashDisposal", "WaterPlant"] {
        let t = task(name);
        let cfg = TiagoConfig {
            poses: t.poses.clone(),
            start: t.start,
            ..TiagoConfig::default()
        };
        let reach_m = cfg.reach_m;
        let mut sim = TiagoSim::new(&t.scene, cfg).unwrap();
        for (i, command) in t.solution.iter().enumerate() {
            let state = sim.state();
            let object = catalog::object_of(command, &state, &t.poses)
                .unwrap_or_else(|| panic!("{name} step {i}: no object"));
            let offer = TiagoCatalog {
                state: state.clone(),
                poses: t.poses.clone(),
                reach_m,
            };
            assert!(
                offer.skill_names(&object).contains(&command.skill()),
                "{name} step {i}: {} is not offered for {object}: {:?}",
                command.skill(),
                offer.skill_names(&object)
            );
            // Nothing to choose but the object and the skill.
            assert!(
                offer
                    .skills_for(&object)
                    .iter()
                    .all(|s| s.params.is_empty())
            );
            let rebuilt = catalog::to_command(
                command.skill().as_str(),
                &object,
                &[],
                &Workspace::FRANKA,
                &t.poses,
                &state,
            )
            .unwrap();
            assert_eq!(&rebuilt, command, "{name} step {i}");
            let status = sim.run_skill(command, 60.0).unwrap();
            assert!(
                matches!(status, SkillStatus::Done { .. }),
                "{name} step {i}"
            );
        }
    }
}

/// Left / right hand imagery from the simulated participant, as calibration trials: `n_per_class`
/// of each, alternating, `trial_s` each with a second of rest between them.
fn hand_trials(n_per_class: usize, trial_s: f64) -> Vec<super::models::Trial> {
    use crate::acquisition::replay::Source;
    use crate::acquisition::sim::{Imagery, Intent, ScriptStep, SimConfig, Simulator};
    use crate::live::EegWindow;
    use crate::stimulus::TrialWindow;
    use noir_protocol::stimulus::MiCue;

    let period_s = trial_s + 1.0;
    let cues: Vec<MiCue> = (0..2 * n_per_class)
        .map(|i| [MiCue::Left, MiCue::Right][i % 2])
        .collect();
    let mut script = Vec::new();
    for (i, cue) in cues.iter().enumerate() {
        let imagine = match cue {
            MiCue::Left => Imagery::LeftHand,
            _ => Imagery::RightHand,
        };
        script.push(ScriptStep {
            start_s: i as f64 * period_s,
            intent: Intent {
                imagine: Some(imagine),
                ..Intent::default()
            },
        });
        script.push(ScriptStep {
            start_s: i as f64 * period_s + trial_s,
            intent: Intent::default(),
        });
    }
    let config = SimConfig::default();
    let (fs, names) = (config.sfreq_hz, config.ch_names.clone());
    let mut sim = Simulator::new(config, script, Some(cues.len() as f64 * period_s), 0);
    let mut frames: Vec<f32> = Vec::new();
    while let Some(chunk) = sim.next_chunk().unwrap() {
        frames.extend(chunk.frames);
    }
    let n_ch = names.len();
    let n = (trial_s * fs) as usize;
    cues.iter()
        .enumerate()
        .map(|(i, cue)| {
            let first = (i as f64 * period_s * fs) as usize;
            // The ring gives channel-major windows; the simulator frame-major chunks.
            let data = (0..n_ch)
                .flat_map(|c| (first..first + n).map(move |f| (f, c)))
                .map(|(f, c)| f64::from(frames[f * n_ch + c]))
                .collect();
            let start_us = (i as f64 * period_s * 1e6) as i64;
            let window = TrialWindow {
                label: cue.label().into(),
                cue_seq: i as u32,
                start_server_us: start_us,
                end_server_us: start_us + (trial_s * 1e6) as i64,
                invalidated: None,
            };
            let eeg = EegWindow {
                start_us,
                sfreq_hz: fs,
                ch_units: vec!["volts".into(); names.len()],
                ch_names: names.clone(),
                data,
            };
            (window, Ok(eeg))
        })
        .collect()
}

#[test]
fn the_cursors_two_class_calibration_is_fitted_reported_stored_and_reused() {
    use noir_protocol::stimulus::MiCue;

    use super::driver::{ModelSummary, SessionLog};
    use super::models::{Models, fit_mi};
    use super::report;

    let config = crate::Config::embedded().unwrap();
    let cfg = &config.session;
    assert_eq!(
        (
            cfg.mi2_calibration_blocks,
            cfg.mi2_calibration_trials_per_class
        ),
        (4, 5),
        "the paper's 20 trials per class in 4 blocks"
    );
    let plan = super::MiPlan::two_class(cfg);
    assert_eq!(plan.classes, [MiCue::Left, MiCue::Right]);

    let trials = hand_trials(12, 2.0);
    let method = cfg.mi_method.parse().unwrap();
    let mi2 = fit_mi(&trials, &plan.classes, &config.eeg.mi_channels, method).unwrap();
    assert_eq!(mi2.n_trials, 24);
    assert_eq!(mi2.classes, [MiCue::Left, MiCue::Right]);
    // Lateralised mu/beta loss separates the hands well above chance (0.5).
    assert!(
        mi2.cv_accuracy > 0.8,
        "2-class CV accuracy {}",
        mi2.cv_accuracy
    );

    // Stored next to the other models, and read back as it was.
    let dir = std::env::temp_dir().join(format!("noir-mi2-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let models = Models {
        mi2: Some(mi2.clone()),
        ..Models::default()
    };
    models.save(&dir, "P07").unwrap();
    assert!(dir.join("P07/mi2.json").is_file());
    assert!(
        !dir.join("P07/mi.json").exists(),
        "no 4-class model was fitted"
    );
    let back = Models::load(&dir, "P07").unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    assert!(back.mi.is_none() && back.emg.is_none());
    let reused = back.mi2.as_ref().unwrap();
    assert_eq!(
        (
            &reused.classes,
            &reused.channels,
            reused.n_trials,
            reused.cv_accuracy
        ),
        (&mi2.classes, &mi2.channels, mi2.n_trials, mi2.cv_accuracy)
    );
    // It decides as it did before storing (JSON keeps the numbers to their last digit or so).
    for (w, eeg) in &trials[..4] {
        let eeg = eeg.as_ref().unwrap();
        let picked = noir_decode::channels::pick(
            &eeg.ch_names,
            &mi2.channels.iter().map(String::as_str).collect::<Vec<_>>(),
        )
        .unwrap();
        let x = super::models::pick_rows(eeg, &picked);
        let (a, b) = (
            mi2.model.predict_proba(&x).unwrap(),
            reused.model.predict_proba(&x).unwrap(),
        );
        assert!(
            a.iter().zip(&b).all(|(p, q)| (p - q).abs() < 1e-9),
            "{}: {a:?} then {b:?}",
            w.label
        );
    }

    // The report's calibration table has its row, with its accuracy.
    let summary = ModelSummary::of(&back);
    assert_eq!(summary.mi2_cv_accuracy, Some(mi2.cv_accuracy));
    assert_eq!(summary.mi_cv_accuracy, None);
    let log = SessionLog::new("WipeSpill", 0, summary);
    let md = report::markdown(&log, &report::metrics(&log));
    let row = format!(
        "| MI 2-class ({}) | 4-fold CV accuracy over 24 trials | {:.0}% |",
        cfg.mi_method,
        mi2.cv_accuracy * 100.0
    );
    assert!(md.contains(&row), "{md}");
}

#[test]
fn the_simulated_participant_steers_the_cursor_to_its_target() {
    use noir_protocol::stimulus::MiCue;

    use super::participant::{axis_cue, plane_cue};

    assert_eq!(axis_cue(0.30, 0.50, 0.01), Some(MiCue::Right));
    assert_eq!(axis_cue(0.50, 0.30, 0.01), Some(MiCue::Left));
    assert_eq!(axis_cue(0.505, 0.50, 0.01), None, "close enough: clench");
    // The larger gap first; y grows down the image (legs), shrinks by rest.
    assert_eq!(plane_cue([0.5, 0.5], [0.6, 0.55], 0.01), Some(MiCue::Right));
    assert_eq!(plane_cue([0.5, 0.5], [0.52, 0.7], 0.01), Some(MiCue::Legs));
    assert_eq!(plane_cue([0.5, 0.5], [0.52, 0.3], 0.01), Some(MiCue::Rest));
    assert_eq!(plane_cue([0.5, 0.5], [0.505, 0.495], 0.01), None);
    // Walking the plane by what it imagines (each a sure step) ends at the target.
    let (step, target) = (0.02, [0.23, 0.71]);
    let mut at = [0.5, 0.5];
    let mut n = 0;
    while let Some(cue) = plane_cue(at, target, step * 0.5) {
        let (dx, dy) = noir_stimulus::cursor::plane_step(&[(cue, 1.0)], step);
        at = [at[0] + dx, at[1] + dy];
        n += 1;
        assert!(n < 100, "does not converge: {at:?}");
    }
    assert!((at[0] - target[0]).abs() <= 0.01 && (at[1] - target[1]).abs() <= 0.01);
    // 0.27 across and 0.21 down, each walked to within half a step.
    assert_eq!(n, 13 + 10);
}

/// The Kalunga fixture's trials (13 / 17 / 21 Hz, 4 each) as SSVEP calibration windows: 2 s from
/// 0.5 s into each trial on the occipital channels.
fn kalunga_trials() -> (
    crate::recording::TrialSet,
    Vec<(usize, crate::live::ssvep::FlickerEeg)>,
) {
    use noir_decode::channels::{OCCIPITAL, pick_any};

    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/kalunga_s01_k1_12trials.npz");
    let set = crate::recording::npz::read_trials(&path).unwrap();
    let picked = pick_any(&set.ch_names, OCCIPITAL).unwrap();
    let (start, len) = (128, 512);
    let trials = (0..set.n_trials)
        .map(|t| {
            let x = crate::live::ssvep::FlickerEeg {
                start_us: t as i64 * 10_000_000,
                window_s: 2.0,
                sfreq_hz: set.sfreq_hz,
                channels: picked.iter().map(|&c| set.ch_names[c].clone()).collect(),
                n_samples: len,
                data: set.window(t, &picked, start, len),
            };
            (set.labels[t], x)
        })
        .collect();
    (set, trials)
}

#[test]
fn the_ssvep_calibration_is_fitted_cross_validated_stored_and_reused() {
    use super::driver::{ModelSummary, SessionLog};
    use super::models::{Models, fit_ssvep};
    use super::report;
    use crate::config::SsvepMethod;
    use crate::eval::ssvep::{SsvepEvalOptions, SsvepMethod as EvalMethod};

    let (set, trials) = kalunga_trials();
    let line_hz = set.line_freq_hz();
    // The page presents 17 Hz a little off (a refresh's rounding): the model keeps both.
    let presented = [13.0, 17.02, 21.0];
    let model = fit_ssvep(&trials, &set.freqs_hz, &presented, line_hz).unwrap();
    assert_eq!((model.n_trials, model.window_s), (12, 2.0));
    // The same folds and windows as `noir eval ssvep --method trca|etrca --window 2`.
    for (method, got) in [
        (EvalMethod::Trca, model.cv_accuracy_trca),
        (EvalMethod::Etrca, model.cv_accuracy_etrca),
    ] {
        let eval =
            crate::eval::ssvep(&set, &SsvepEvalOptions::new(method, 2.0), &|_, _| {}).unwrap();
        assert_eq!(got, eval.accuracy, "{method}");
    }
    assert!(
        model.cv_accuracy_etrca > 0.5,
        "ensemble TRCA {} is near chance (1/3)",
        model.cv_accuracy_etrca
    );
    // Too few trials of a class for 4 folds is an error naming the cross-validation.
    let e = fit_ssvep(&trials[..9], &set.freqs_hz, &presented, line_hz)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("SSVEP cross-validation") && e.contains("4 folds"),
        "{e}"
    );

    // Stored as ssvep.json next to the others and read back as it was; it decides as before,
    // per presented frequency in the flicker's order, also on a shorter window.
    let dir = std::env::temp_dir().join(format!("noir-ssvep-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let models = Models {
        ssvep: Some(model.clone()),
        ..Models::default()
    };
    models.save(&dir, "P07").unwrap();
    assert!(dir.join("P07/ssvep.json").is_file());
    let back = Models::load(&dir, "P07").unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    let reused = back.ssvep.as_ref().unwrap();
    assert!(reused.fits(&[13.0, 17.0, 21.0]) && !reused.fits(&[13.0, 21.0, 17.0]));
    assert!(model.decoder(SsvepMethod::Cca).is_none());
    let (fresh, stored) = (
        model.decoder(SsvepMethod::Etrca).unwrap(),
        reused.decoder(SsvepMethod::Etrca).unwrap(),
    );
    let (class, x) = &trials[5];
    let flicker = [21.0, 13.0, 17.02];
    let a = fresh.scores(x, &flicker).unwrap();
    let b = stored.scores(x, &flicker).unwrap();
    assert!(
        a.iter().zip(&b).all(|(p, q)| (p - q).abs() < 1e-9),
        "{a:?} then {b:?}"
    );
    let full = fresh.scores(x, &presented).unwrap();
    assert_eq!([a[1], a[2], a[0]], [full[0], full[1], full[2]]);
    let mut short = x.clone();
    short.n_samples = 384;
    short.data = x.data.chunks(512).flat_map(|c| c[..384].to_vec()).collect();
    assert_eq!(fresh.scores(&short, &presented).unwrap().len(), 3);
    let best = (0..3).max_by(|&i, &j| full[i].total_cmp(&full[j])).unwrap();
    assert_eq!(best, *class, "{full:?}");
    let e = fresh.scores(x, &[13.0, 15.0]).unwrap_err().to_string();
    assert!(e.contains("15 Hz was not calibrated"), "{e}");

    // The report's calibration table has its row when the session decoded by it, not for CCA.
    let summary = ModelSummary::of(&back).with_ssvep(&back, SsvepMethod::Trca);
    let log = SessionLog::new("WipeSpill", 0, summary);
    let md = report::markdown(&log, &report::metrics(&log));
    let row = format!(
        "| SSVEP (trca) | 4-fold CV accuracy over 12 trials | {:.0}% |",
        model.cv_accuracy_trca * 100.0
    );
    assert!(md.contains(&row), "{md}");
    let cca = ModelSummary::of(&back).with_ssvep(&back, SsvepMethod::Cca);
    let log = SessionLog::new("WipeSpill", 0, cca);
    assert!(!report::markdown(&log, &report::metrics(&log)).contains("| SSVEP"));
}

#[test]
fn trca_calibrates_on_the_simulated_participants_phase_locked_flicker() {
    use crate::acquisition::replay::Source;
    use crate::acquisition::sim::{Intent, ScriptStep, SimConfig, Simulator};
    use crate::live::ssvep::FlickerEeg;

    // Trials every 4 s, so every frequency starts each trial at the same phase (an idealised
    // display: the simulator's own luminance); 3 s of looking, 1 s of rest.
    let freqs = [6.0, 7.5, 10.0, 12.0];
    let (period_s, trial_s, per_freq) = (4.0, 3.0, 6);
    let classes: Vec<usize> = (0..freqs.len() * per_freq)
        .map(|i| (i % 4 + i / 4) % 4)
        .collect();
    let mut script = Vec::new();
    for (i, &c) in classes.iter().enumerate() {
        let start_s = i as f64 * period_s;
        script.push(ScriptStep {
            start_s,
            intent: Intent {
                look_at_hz: Some(freqs[c]),
                ..Intent::default()
            },
        });
        script.push(ScriptStep {
            start_s: start_s + trial_s,
            intent: Intent::default(),
        });
    }
    let config = SimConfig::default();
    let (fs, names) = (config.sfreq_hz, config.ch_names.clone());
    let mut sim = Simulator::new(config, script, Some(classes.len() as f64 * period_s), 7);
    let mut frames: Vec<f32> = Vec::new();
    while let Some(chunk) = sim.next_chunk().unwrap() {
        frames.extend(chunk.frames);
    }
    let cfg = crate::Config::embedded().unwrap();
    let picked = noir_decode::channels::pick_any(
        &names,
        &cfg.eeg
            .ssvep_channels
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>(),
    )
    .unwrap();
    let n_ch = names.len();
    let latency = (crate::live::ssvep::LATENCY_S * fs) as usize;
    let n = ((trial_s - crate::live::ssvep::LATENCY_S) * fs) as usize;
    let trials: Vec<(usize, FlickerEeg)> = classes
        .iter()
        .enumerate()
        .map(|(i, &c)| {
            let first = (i as f64 * period_s * fs) as usize + latency;
            let data = picked
                .iter()
                .flat_map(|&ch| (first..first + n).map(move |f| (f, ch)))
                .map(|(f, ch)| f64::from(frames[f * n_ch + ch]))
                .collect();
            let x = FlickerEeg {
                start_us: (first as f64 / fs * 1e6) as i64,
                window_s: n as f64 / fs,
                sfreq_hz: fs,
                channels: picked.iter().map(|&ch| names[ch].clone()).collect(),
                n_samples: n,
                data,
            };
            (c, x)
        })
        .collect();
    let model = super::models::fit_ssvep(&trials, &freqs, &freqs, Some(cfg.eeg.line_hz)).unwrap();
    let plan = noir_decode::CcaPlan::new(
        noir_decode::CcaConfig {
            freqs_hz: freqs.to_vec(),
            n_harmonics: 2,
            sfreq_hz: fs,
            line_hz: Some(cfg.eeg.line_hz),
            notch_q: 30.0,
        },
        n,
    )
    .unwrap();
    let cca_right = trials
        .iter()
        .filter(|(c, x)| plan.rank(&x.data, picked.len()).unwrap()[0].0 == *c)
        .count();
    eprintln!(
        "simulated SSVEP calibration, {} trials of {:.2} s: TRCA {:.2}, ensemble TRCA {:.2}, CCA {:.2}",
        trials.len(),
        n as f64 / fs,
        model.cv_accuracy_trca,
        model.cv_accuracy_etrca,
        cca_right as f64 / trials.len() as f64
    );
    // Deterministic (seed 7); chance is 0.25. The simulated SSVEP is weak at 3 s (CCA 0.71),
    // and 5 training trials per class make noisy templates.
    assert!(
        model.cv_accuracy_etrca >= 0.5,
        "{}",
        model.cv_accuracy_etrca
    );
}

#[test]
fn a_ros_robot_is_checked_against_the_task() {
    use noir_robot::skills::RobotKind;
    use noir_ros::{NamedPose, RosConfig};
    let franka = RosConfig::default();
    assert!(super::driver::ros_config_for(&task("WipeSpill"), &franka).is_ok());
    let tiago_task = task("TrashDisposal");
    let err = super::driver::ros_config_for(&tiago_task, &franka).unwrap_err();
    assert_eq!(
        err,
        "the task is for the Tiago, and robot.ros.robot is Franka"
    );
    // A Tiago without named poses is sent the task's own.
    let tiago = RosConfig {
        robot: RobotKind::Tiago,
        ..RosConfig::default()
    };
    let filled = super::driver::ros_config_for(&tiago_task, &tiago).unwrap();
    assert!(!tiago_task.poses.is_empty());
    for p in &tiago_task.poses {
        let named = filled.named_poses[&p.id];
        assert_eq!(named.position_m, [p.x_m, p.y_m, 0.0]);
        assert_eq!(named.yaw_rad, p.yaw_rad);
    }
    // A lab's poses must name every pose the task drives to.
    let mut partial = tiago.clone();
    partial.named_poses.insert(
        tiago_task.poses[0].id.clone(),
        NamedPose {
            position_m: [1.0, 2.0, 0.0],
            yaw_rad: 0.5,
        },
    );
    let err = super::driver::ros_config_for(&tiago_task, &partial).unwrap_err();
    assert!(
        err.starts_with("robot.ros.named_poses lacks the task's poses")
            && err.contains(&tiago_task.poses[1].id),
        "{err}"
    );
}
