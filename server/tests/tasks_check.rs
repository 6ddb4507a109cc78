//! The tasks in config/tasks: every reference solution solves its BDDL goal in the simulator,
//! wrong sequences do not, and a bad task is refused with its file, line and column before
//! anything runs.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code

use std::path::{Path, PathBuf};

use noir_robot::SkillCommand;
use noir_server::tasks::tasks_check::{TaskError, check_dir, load_task, load_tasks, run_task};

fn tasks_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/tasks")
}

/// A fresh folder under the system temp dir holding copies of the named tasks.
fn scratch(name: &str, tasks: &[&str]) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("noir-tasks-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    for t in tasks {
        for ext in ["bddl", "toml"] {
            std::fs::copy(
                tasks_dir().join(format!("{t}.{ext}")),
                dir.join(format!("{t}.{ext}")),
            )
            .unwrap();
        }
    }
    dir
}

#[test]
fn every_reference_solution_solves_its_task_and_the_json_has_the_keys() {
    let results = check_dir(&tasks_dir()).unwrap();
    assert!(results.len() >= 3, "{results:?}");
    for r in &results {
        assert!(r.solved, "{} unsolved: {:?}", r.task, r.failed_atoms);
        assert!(r.steps >= 2 && r.sim_time_s > 1.0, "{r:?}");
    }
    // The binary prints the same, with exactly the documented keys, and exits 0.
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_noir"))
        .args(["tasks", "check", "--json", "--dir"])
        .arg(tasks_dir())
        .output()
        .unwrap();
    assert!(out.status.success(), "{out:?}");
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let rows = json.as_array().unwrap();
    assert_eq!(rows.len(), results.len());
    for row in rows {
        let mut keys: Vec<&str> = row
            .as_object()
            .unwrap()
            .keys()
            .map(|k| k.as_str())
            .collect();
        keys.sort_unstable();
        assert_eq!(keys, ["sim_time_s", "solved", "steps", "task"]);
    }
}

/// Replaces one field of the solution's step `i` and runs it.
fn run_with(task: &str, edit: impl FnOnce(&mut Vec<SkillCommand>)) -> (bool, Vec<String>) {
    let t = load_task(&tasks_dir(), task).unwrap();
    let mut solution = t.solution.clone();
    edit(&mut solution);
    let r = run_task(&t, &solution).unwrap();
    (r.solved, r.failed_atoms.unwrap_or_default())
}

#[test]
fn wiping_elsewhere_leaves_the_spill() {
    let (solved, atoms) = run_with("WipeSpill", |s| {
        s[1] = SkillCommand::Wiping {
            start_m: [0.5, 0.3, 0.0],
        };
    });
    assert!(!solved);
    assert!(
        atoms.contains(&"(covered table.n.02_1 stain.n.01_1) = true".to_string()),
        "{atoms:?}"
    );
}

#[test]
fn the_spill_wiped_with_the_sponge_still_in_hand_is_not_done() {
    // A wipe stopped with the sponge pressed onto the table has it "on" the table: only
    // letting go of it finishes the task.
    let (solved, atoms) = run_with("WipeSpill", |s| {
        s.pop();
    });
    assert!(!solved);
    assert!(
        atoms.contains(&"(grasped agent.n.01_1 sponge.n.01_1) = true".to_string()),
        "{atoms:?}"
    );
}

#[test]
fn pouring_beside_the_cup_leaves_it_empty() {
    let (solved, atoms) = run_with("PourTea", |s| {
        s[1] = SkillCommand::Pouring {
            position_m: [0.5, 0.3, 0.06],
            orientation: noir_robot::skills::PourOrientation::Left,
        };
    });
    assert!(!solved);
    assert!(
        atoms.contains(&"(filled cup.n.01_1) = false".to_string()),
        "{atoms:?}"
    );
}

#[test]
fn the_solution_without_its_last_step_does_not_solve_it() {
    // The grater is still held, so it is not on the table.
    let (solved, atoms) = run_with("GrateCheese", |s| {
        s.pop();
    });
    assert!(!solved);
    assert!(
        atoms.contains(&"(ontop grater.n.01_1 table.n.02_1) = false".to_string()),
        "{atoms:?}"
    );
}

#[test]
fn a_bddl_object_missing_from_the_scene_is_refused_with_its_place() {
    let dir = scratch("unknown", &["WipeSpill", "PourTea"]);
    let bddl = dir.join("WipeSpill.bddl");
    let text = std::fs::read_to_string(&bddl).unwrap();
    let text = text.replace(
        "        stain.n.01_1 - stain.n.01\n",
        "        stain.n.01_1 - stain.n.01\n        bucket.n.01_1 - bucket.n.01\n",
    );
    std::fs::write(&bddl, text).unwrap();
    // The whole folder is refused: nothing runs, not even the good task.
    let err = check_dir(&dir).unwrap_err();
    match &err {
        TaskError::UnknownObject {
            file,
            line,
            column,
            name,
        } => {
            assert!(file.ends_with("WipeSpill.bddl"), "{file}");
            assert_eq!((*line, *column, name.as_str()), (7, 9, "bucket.n.01_1"));
        }
        other => panic!("{other}"),
    }
    assert!(err.to_string().contains("WipeSpill.bddl:7:9"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_malformed_bddl_file_is_refused_with_file_line_and_column() {
    let dir = scratch("malformed", &["PourTea"]);
    let bddl = dir.join("PourTea.bddl");
    let text = std::fs::read_to_string(&bddl).unwrap();
    // A stray token where a goal formula belongs.
    let text = text.replace("(filled ?cup.n.01_1)", "(filled ?cup.n.01_1) 42");
    let line = text.lines().position(|l| l.contains(" 42")).unwrap() + 1;
    std::fs::write(&bddl, text).unwrap();
    let err = load_tasks(&dir).unwrap_err();
    let TaskError::Bddl(e) = &err else {
        panic!("{err}")
    };
    assert!(e.file.ends_with("PourTea.bddl"), "{}", e.file);
    assert_eq!(e.line as usize, line, "{err}");
    assert!(e.column > 1, "{err}");
    // An object in the scene that the BDDL does not declare is refused too.
    let dir2 = scratch("undeclared", &["PourTea"]);
    let toml = dir2.join("PourTea.toml");
    let text = std::fs::read_to_string(&toml).unwrap();
    std::fs::write(&toml, text.replace("\"cup.n.01_1\"", "\"mug.n.04_1\"")).unwrap();
    let err = load_tasks(&dir2).unwrap_err();
    assert!(
        matches!(&err, TaskError::UnknownObject { name, .. } | TaskError::Undeclared { id: name, .. } if name == "cup.n.01_1" || name == "mug.n.04_1"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
    std::fs::remove_dir_all(&dir2).unwrap();
}

#[test]
fn one_push_short_leaves_the_puck_outside_the_goal() {
    let (solved, atoms) = run_with("Hockey", |s| {
        s.pop();
    });
    assert!(!solved);
    assert_eq!(atoms, ["(ontop puck.n.02_1 goal.n.03_1) = false"]);
}

#[test]
fn the_ham_on_the_wrong_slice_is_not_a_sandwich() {
    // The ham goes onto the other slice (the one meant to cover it).
    let (solved, atoms) = run_with("Sandwich", |s| {
        s[1] = SkillCommand::Placing {
            position_m: [0.4, 0.25, 0.03],
            orientation: noir_robot::skills::PlaceOrientation::AsHeld,
        };
        s.truncate(2);
    });
    assert!(!solved);
    assert!(
        atoms.contains(&"(ontop ham.n.01_1 bread.n.01_1) = false".to_string()),
        "{atoms:?}"
    );
}

#[test]
fn tiago_still_holding_the_can_has_not_disposed_of_it() {
    let (solved, atoms) = run_with("TrashDisposal", |s| {
        s.pop();
    });
    assert!(!solved);
    assert_eq!(
        atoms,
        [
            "(inside can.n.01_1 ashcan.n.01_1) = false",
            "(grasped agent.n.01_1 can.n.01_1) = true"
        ]
    );
}

#[test]
fn a_toy_put_beside_the_basket_is_not_collected() {
    // The last toy goes on the table next to the basket instead of into it.
    let (solved, atoms) = run_with("CollectToy", |s| {
        s[5] = SkillCommand::Placing {
            position_m: [0.75, 0.22, 0.0],
            orientation: noir_robot::skills::PlaceOrientation::AsHeld,
        };
    });
    assert!(!solved);
    assert!(
        atoms.contains(&"(inside toy_figure.n.01_1 basket.n.01_1) = false".to_string()),
        "{atoms:?}"
    );
    assert!(
        atoms.contains(&"(inside die.n.01_1 basket.n.01_1) = true".to_string()),
        "{atoms:?}"
    );
}

#[test]
fn sukiyaki_without_the_mushroom_is_not_done() {
    // The mushroom is put down beside the pot; the sauce still fills the pot.
    let (solved, atoms) = run_with("Sukiyaki", |s| {
        s[5] = SkillCommand::Placing {
            position_m: [0.7, 0.05, 0.0],
            orientation: noir_robot::skills::PlaceOrientation::AsHeld,
        };
    });
    assert!(!solved);
    assert!(
        atoms.contains(&"(inside mushroom.n.05_1 pot.n.01_1) = false".to_string()),
        "{atoms:?}"
    );
    assert!(
        atoms.contains(&"(filled pot.n.01_1) = true".to_string()),
        "{atoms:?}"
    );
}

#[test]
fn a_lid_put_back_on_the_basket_leaves_it_closed() {
    // The lid is picked up and placed back on the rim: open reads its pose, not the skill.
    let (solved, atoms) = run_with("OpenBasket", |s| {
        s[1] = SkillCommand::Placing {
            position_m: [0.55, 0.1, 0.08],
            orientation: noir_robot::skills::PlaceOrientation::AsHeld,
        };
    });
    assert!(!solved);
    assert!(
        atoms.contains(&"(open basket.n.01_1) = false".to_string()),
        "{atoms:?}"
    );
}

#[test]
fn the_lid_pushed_off_with_the_teddy_still_in_the_box_is_not_done() {
    let (solved, atoms) = run_with("OpenGift", |s| {
        s.truncate(1);
    });
    assert!(!solved);
    assert!(
        atoms.contains(&"(open box.n.01_1) = true".to_string()),
        "{atoms:?}"
    );
    assert!(
        atoms.contains(&"(inside teddy.n.01_1 box.n.01_1) = true".to_string()),
        "{atoms:?}"
    );
}

#[test]
fn the_iron_put_down_without_ironing_leaves_the_wrinkles() {
    let (solved, atoms) = run_with("IronCloth", |s| {
        s.remove(1);
    });
    assert!(!solved);
    assert!(
        atoms.contains(&"(covered dishtowel.n.01_1 wrinkle.n.01_1) = true".to_string()),
        "{atoms:?}"
    );
}

#[test]
fn pasta_in_water_on_a_stove_never_switched_on_does_not_cook() {
    // The first push (the knob on) is left out: pot, water and pasta are all where they belong.
    let (solved, atoms) = run_with("CookPasta", |s| {
        s.remove(0);
    });
    assert!(!solved);
    assert!(
        atoms.contains(&"(cooked pasta.n.02_1) = false".to_string()),
        "{atoms:?}"
    );
    assert!(
        atoms.contains(&"(inside pasta.n.02_1 pot.n.01_1) = true".to_string()),
        "{atoms:?}"
    );
}

#[test]
fn tiago_bringing_the_sanitiser_without_pouring_leaves_the_hand_uncovered() {
    let (solved, atoms) = run_with("CovidCare", |s| {
        s.remove(3);
    });
    assert!(!solved);
    assert_eq!(
        atoms,
        [
            "(covered hand.n.01_1 hand_sanitizer.n.01_1) = false",
            "(ontop hand_sanitizer.n.01_1 console_table.n.01_1) = true",
            "(grasped agent.n.01_1 hand_sanitizer.n.01_1) = false"
        ]
    );
}

#[test]
fn tiago_holding_the_brush_by_the_dog_has_not_brushed_it() {
    // The brush is never lowered onto the dog's back.
    let (solved, atoms) = run_with("PetDog", |s| {
        s.truncate(3);
    });
    assert!(!solved);
    assert!(
        atoms.contains(&"(covered dog.n.01_1 dander.n.01_1) = true".to_string()),
        "{atoms:?}"
    );
}
