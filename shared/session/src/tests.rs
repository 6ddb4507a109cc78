#![allow(clippy::unwrap_used)]

use super::*;

/// Mug: Pick (orientation choice + position) or Push (position); sponge: Wipe (position);
/// table: nothing.
struct Catalog;

impl SkillCatalog for Catalog {
    fn skills_for(&self, object_id: &str) -> Vec<SkillChoice> {
        let position = |name: &str| Param {
            name: name.into(),
            kind: ParamKind::Position {
                start: [0.5, 0.0, 0.3],
            },
        };
        match object_id {
            "mug" => vec![
                SkillChoice {
                    skill: "pick".into(),
                    params: vec![
                        position("position"),
                        Param {
                            name: "orientation".into(),
                            kind: ParamKind::Choice {
                                labels: vec![
                                    "0°".into(),
                                    "45°".into(),
                                    "90°".into(),
                                    "135°".into(),
                                ],
                            },
                        },
                    ],
                },
                SkillChoice {
                    skill: "push".into(),
                    params: vec![position("start")],
                },
            ],
            "sponge" => vec![SkillChoice {
                skill: "wipe".into(),
                params: vec![position("start")],
            }],
            _ => Vec::new(),
        }
    }
}

fn objects() -> Vec<ObjectChoice> {
    ["mug", "sponge", "table"]
        .iter()
        .map(|id| ObjectChoice {
            object_id: (*id).into(),
            label: (*id).into(),
        })
        .collect()
}

fn session() -> Session {
    Session::new(LoopConfig::default()).unwrap()
}

fn run(s: &mut Session, t_us: i64, e: Event) -> Vec<Command> {
    s.handle(t_us, e, &Catalog)
}

fn accept(s: &mut Session, t: i64) -> Vec<Command> {
    run(s, t, Event::Confirmation { clenched: false })
}

#[test]
fn what_how_where_confirm_then_execute() {
    let mut s = session();
    assert_eq!(
        run(&mut s, 0, Event::Start { objects: objects() }),
        [Command::DecodeObject { objects: objects() }]
    );
    let c = run(
        &mut s,
        10,
        Event::ObjectsRanked {
            ranked: vec![0, 1, 2],
        },
    );
    assert_eq!(
        c,
        [Command::Confirm {
            proposal: Proposal::Object {
                object_id: "mug".into()
            }
        }]
    );
    assert_eq!(
        accept(&mut s, 20),
        [Command::DecodeSkill {
            object_id: "mug".into(),
            skills: vec!["pick".into(), "push".into()],
        }]
    );
    run(&mut s, 30, Event::SkillsRanked { ranked: vec![0, 1] });
    assert_eq!(
        accept(&mut s, 40),
        [Command::ChoosePosition {
            param: "position".into(),
            start: [0.5, 0.0, 0.3]
        }]
    );
    let c = run(
        &mut s,
        50,
        Event::PositionChosen {
            position: [0.4, 0.1, 0.25],
        },
    );
    assert!(
        matches!(&c[0], Command::Confirm { proposal: Proposal::Param { name, .. } } if name == "position")
    );
    assert_eq!(
        accept(&mut s, 60),
        [Command::DecodeOption {
            param: "orientation".into(),
            labels: vec!["0°".into(), "45°".into(), "90°".into(), "135°".into()],
        }]
    );
    run(&mut s, 70, Event::OptionsRanked { ranked: vec![2, 0] });
    let c = accept(&mut s, 80);
    assert_eq!(
        c,
        [Command::RunSkill {
            object_id: "mug".into(),
            skill: "pick".into(),
            params: vec![
                ("position".into(), ParamValue::Position([0.4, 0.1, 0.25])),
                ("orientation".into(), ParamValue::Choice(2)),
            ],
        }]
    );
    assert_eq!(s.stage(), Stage::Execute);
    assert_eq!(
        run(
            &mut s,
            90,
            Event::SkillFinished {
                outcome: SkillOutcome::Completed
            }
        ),
        [Command::CheckGoal]
    );
    assert_eq!(s.n_skills_run(), 1);
    // Not done yet: the loop starts over on the new scene.
    let c = run(
        &mut s,
        100,
        Event::GoalChecked {
            satisfied: false,
            objects: objects(),
        },
    );
    assert_eq!(c, [Command::DecodeObject { objects: objects() }]);
    // The records tell the story in order, with times.
    let records = s.take_records();
    let confirmed = records
        .iter()
        .filter(|r| matches!(r.what, RecordKind::Confirmed { .. }))
        .count();
    assert_eq!(confirmed, 4, "object, skill, two parameters");
    assert!(records.windows(2).all(|w| w[0].t_us <= w[1].t_us));
}

#[test]
fn a_rejection_proposes_the_next_ranked_then_decodes_again() {
    let mut s = session();
    run(&mut s, 0, Event::Start { objects: objects() });
    run(
        &mut s,
        1,
        Event::ObjectsRanked {
            ranked: vec![1, 0, 2],
        },
    );
    let c = run(&mut s, 2, Event::Confirmation { clenched: true });
    assert_eq!(
        c,
        [Command::Confirm {
            proposal: Proposal::Object {
                object_id: "mug".into()
            }
        }],
        "second-ranked after a rejection"
    );
    // Rejected again: max_alternatives (2) used up, so the objects are decoded again.
    let c = run(&mut s, 3, Event::Confirmation { clenched: true });
    assert_eq!(c, [Command::DecodeObject { objects: objects() }]);
    let rejected = s
        .take_records()
        .into_iter()
        .filter(|r| matches!(r.what, RecordKind::Rejected { .. }))
        .count();
    assert_eq!(rejected, 2);
}

#[test]
fn an_object_no_skill_can_act_on_is_chosen_again() {
    let mut s = session();
    run(&mut s, 0, Event::Start { objects: objects() });
    run(&mut s, 1, Event::ObjectsRanked { ranked: vec![2] });
    assert_eq!(
        accept(&mut s, 2),
        [Command::DecodeObject { objects: objects() }]
    );
}

#[test]
fn bad_rankings_are_filtered_and_empty_ones_decode_again() {
    let mut s = session();
    run(&mut s, 0, Event::Start { objects: objects() });
    // Out-of-range and repeated indices are dropped: 7, 1, 1 → [1].
    let c = run(
        &mut s,
        1,
        Event::ObjectsRanked {
            ranked: vec![7, 1, 1],
        },
    );
    assert_eq!(
        c,
        [Command::Confirm {
            proposal: Proposal::Object {
                object_id: "sponge".into()
            }
        }]
    );
    // Rejected with no alternative left: decode again.
    let c = run(&mut s, 2, Event::Confirmation { clenched: true });
    assert_eq!(c, [Command::DecodeObject { objects: objects() }]);
    let c = run(&mut s, 3, Event::ObjectsRanked { ranked: vec![] });
    assert_eq!(c, [Command::DecodeObject { objects: objects() }]);
}

#[test]
fn a_clench_during_execution_interrupts_and_the_loop_goes_on() {
    let mut s = session();
    run(&mut s, 0, Event::Start { objects: objects() });
    run(&mut s, 1, Event::ObjectsRanked { ranked: vec![1] });
    accept(&mut s, 2);
    run(&mut s, 3, Event::SkillsRanked { ranked: vec![0] });
    accept(&mut s, 4);
    run(
        &mut s,
        5,
        Event::PositionChosen {
            position: [0.3, 0.0, 0.2],
        },
    );
    assert!(matches!(&accept(&mut s, 6)[0], Command::RunSkill { skill, .. } if skill == "wipe"));
    assert_eq!(
        run(&mut s, 7, Event::ClenchDuringExecution),
        [Command::InterruptRobot]
    );
    assert_eq!(s.stage(), Stage::Interrupting);
    let c = run(
        &mut s,
        8,
        Event::SkillFinished {
            outcome: SkillOutcome::Interrupted,
        },
    );
    assert_eq!(c, [Command::CheckGoal]);
    assert_eq!(s.n_skills_run(), 0, "an interrupted skill does not count");
    assert!(
        s.take_records()
            .iter()
            .any(|r| r.what == RecordKind::Interrupted && r.t_us == 7)
    );
}

#[test]
fn the_experimenter_can_override_pause_and_stop() {
    let mut s = session();
    run(&mut s, 0, Event::Start { objects: objects() });
    s.take_records();
    // Override instead of the decoder: the experimenter's choice is their accept, so no
    // confirmation window opens; the loop goes on with the sponge.
    let wipe = Command::DecodeSkill {
        object_id: "sponge".into(),
        skills: vec!["wipe".into()],
    };
    let c = run(&mut s, 1, Event::Override { index: 1 });
    assert_eq!(c, std::slice::from_ref(&wipe));
    assert_eq!(s.stage(), Stage::How);
    let records = s.take_records();
    let sponge = Proposal::Object {
        object_id: "sponge".into(),
    };
    let kinds: Vec<&RecordKind> = records.iter().map(|r| &r.what).collect();
    assert_eq!(
        kinds,
        [
            &RecordKind::Decided {
                proposal: sponge.clone(),
                by_experimenter: true
            },
            &RecordKind::Confirmed {
                proposal: sponge,
                by_experimenter: true
            },
            &RecordKind::StageEntered,
        ],
        "decided and accepted by the experimenter, never in the confirm stage"
    );
    assert!(records.iter().all(|r| r.stage != Stage::Confirm));
    // An override naming no option decides again.
    assert_eq!(
        run(&mut s, 1, Event::Override { index: 5 }),
        std::slice::from_ref(&wipe)
    );
    // Pause: decoder results are ignored until resumed, then the stage decodes again.
    run(&mut s, 2, Event::Pause);
    assert_eq!(s.stage(), Stage::Paused);
    assert!(run(&mut s, 3, Event::Confirmation { clenched: false }).is_empty());
    let c = run(&mut s, 4, Event::Resume);
    assert_eq!(c, [wipe]);
    // Stop during execution stops the robot.
    run(&mut s, 7, Event::SkillsRanked { ranked: vec![0] });
    accept(&mut s, 8);
    run(
        &mut s,
        9,
        Event::PositionChosen {
            position: [0.3, 0.0, 0.2],
        },
    );
    accept(&mut s, 10);
    assert_eq!(run(&mut s, 11, Event::Stop), [Command::InterruptRobot]);
    assert_eq!(s.stage(), Stage::Stopped);
    assert!(run(&mut s, 12, Event::Start { objects: objects() }).is_empty());
}

#[test]
fn a_scene_with_more_objects_than_targets_is_offered_page_by_page() {
    let mut s = Session::new(LoopConfig {
        max_alternatives: 2,
        targets: 2,
        suggestions: false,
    })
    .unwrap();
    let ids = |c: &[Command]| match c {
        [Command::DecodeObject { objects }] => objects
            .iter()
            .map(|o| o.object_id.clone())
            .collect::<Vec<_>>(),
        other => panic!("{other:?}"),
    };
    // Five objects, two frequencies: pages (table, bowl), (cup, mug), (sponge).
    let scene: Vec<ObjectChoice> = ["table", "bowl", "cup", "mug", "sponge"]
        .iter()
        .map(|id| ObjectChoice {
            object_id: (*id).into(),
            label: (*id).into(),
        })
        .collect();
    let c = run(
        &mut s,
        0,
        Event::Start {
            objects: scene.clone(),
        },
    );
    assert_eq!(ids(&c), ["table", "bowl"]);
    assert_eq!(s.object_page(), (0, 3));
    // A decoder failure decodes the same page again.
    let c = run(&mut s, 1, Event::ObjectsRanked { ranked: Vec::new() });
    assert_eq!(ids(&c), ["table", "bowl"]);
    // Both rejected: the next page, indexed from its own first object.
    run(&mut s, 2, Event::ObjectsRanked { ranked: vec![1, 0] });
    let reject = |s: &mut Session, t| run(s, t, Event::Confirmation { clenched: true });
    reject(&mut s, 3);
    let c = reject(&mut s, 4);
    assert_eq!(ids(&c), ["cup", "mug"]);
    assert_eq!(s.object_page(), (1, 3));
    // One rejection of a one-candidate ranking also ends the round.
    run(&mut s, 5, Event::ObjectsRanked { ranked: vec![0] });
    let c = reject(&mut s, 6);
    assert_eq!(ids(&c), ["sponge"], "the last page holds the rest");
    run(&mut s, 7, Event::ObjectsRanked { ranked: vec![0] });
    let c = reject(&mut s, 8);
    assert_eq!(ids(&c), ["table", "bowl"], "after the last page, the first");
    // On page 2 the mug (index 1 there) is proposed and taken.
    run(&mut s, 9, Event::ObjectsRanked { ranked: vec![0, 1] });
    reject(&mut s, 10);
    reject(&mut s, 11);
    let c = run(&mut s, 12, Event::ObjectsRanked { ranked: vec![1] });
    assert_eq!(
        c,
        [Command::Confirm {
            proposal: Proposal::Object {
                object_id: "mug".into()
            }
        }]
    );
    let c = accept(&mut s, 13);
    assert!(
        matches!(&c[..], [Command::DecodeSkill { object_id, .. }] if object_id == "mug"),
        "{c:?}"
    );
    // A new round after the goal check starts from the first page.
    run(&mut s, 14, Event::Stop);
    let mut s = Session::new(LoopConfig {
        max_alternatives: 1,
        targets: 2,
        suggestions: false,
    })
    .unwrap();
    run(
        &mut s,
        0,
        Event::Start {
            objects: scene.clone(),
        },
    );
    run(&mut s, 1, Event::ObjectsRanked { ranked: vec![0] });
    reject(&mut s, 2);
    assert_eq!(s.object_page(), (1, 3));
    run(&mut s, 3, Event::ObjectsRanked { ranked: vec![1] });
    accept(&mut s, 4);
    run(&mut s, 5, Event::SkillsRanked { ranked: vec![1] });
    accept(&mut s, 6);
    run(
        &mut s,
        7,
        Event::PositionChosen {
            position: [0.3, 0.0, 0.2],
        },
    );
    accept(&mut s, 8);
    run(
        &mut s,
        9,
        Event::SkillFinished {
            outcome: SkillOutcome::Completed,
        },
    );
    let c = run(
        &mut s,
        10,
        Event::GoalChecked {
            satisfied: false,
            objects: scene,
        },
    );
    assert_eq!(ids(&c), ["table", "bowl"]);
    assert_eq!(s.object_page(), (0, 3));
}

#[test]
fn events_out_of_stage_are_recorded_as_ignored() {
    let mut s = session();
    assert!(run(&mut s, 0, Event::SkillsRanked { ranked: vec![0] }).is_empty());
    let records = s.take_records();
    assert!(matches!(&records[0].what, RecordKind::Ignored { event } if event == "SkillsRanked"));
    assert!(
        Session::new(LoopConfig {
            max_alternatives: 0,
            ..LoopConfig::default()
        })
        .is_err()
    );
    assert_eq!(
        Session::new(LoopConfig {
            targets: 0,
            ..LoopConfig::default()
        })
        .unwrap_err(),
        SessionError::NoTargets
    );
}

#[test]
fn the_task_finishes_when_the_goal_holds() {
    let mut s = session();
    run(&mut s, 0, Event::Start { objects: objects() });
    run(&mut s, 1, Event::ObjectsRanked { ranked: vec![1] });
    accept(&mut s, 2);
    run(&mut s, 3, Event::SkillsRanked { ranked: vec![0] });
    accept(&mut s, 4);
    run(
        &mut s,
        5,
        Event::PositionChosen {
            position: [0.3, 0.0, 0.2],
        },
    );
    accept(&mut s, 6);
    run(
        &mut s,
        7,
        Event::SkillFinished {
            outcome: SkillOutcome::Completed,
        },
    );
    let c = run(
        &mut s,
        8,
        Event::GoalChecked {
            satisfied: true,
            objects: objects(),
        },
    );
    assert_eq!(c, [Command::Finished]);
    assert_eq!(s.stage(), Stage::Done);
    // Records serialize for the recording.
    let json = serde_json::to_string(&s.take_records()).unwrap();
    assert!(json.contains("\"record\":\"goal_checked\""), "{json}");
}

fn suggesting(targets: usize) -> Session {
    Session::new(LoopConfig {
        targets,
        suggestions: true,
        ..LoopConfig::default()
    })
    .unwrap()
}

fn suggested(object_id: &str, skill: &str) -> Event {
    Event::Suggestion {
        suggested: Some(Suggested {
            object_id: object_id.into(),
            skill: skill.into(),
            confidence: 0.9,
        }),
    }
}

#[test]
fn an_accepted_suggestion_skips_the_what_and_how_decisions() {
    let mut s = suggesting(4);
    let c = run(&mut s, 0, Event::Start { objects: objects() });
    assert_eq!(c, [Command::Suggest { objects: objects() }]);
    assert_eq!(s.stage(), Stage::What);
    let proposal = Proposal::Suggestion {
        object_id: "mug".into(),
        skill: "push".into(),
    };
    let c = run(&mut s, 1, suggested("mug", "push"));
    assert_eq!(
        c,
        [Command::Confirm {
            proposal: proposal.clone()
        }]
    );
    // Confirmed: straight to push's parameter, then the skill.
    let c = accept(&mut s, 2);
    assert!(
        matches!(&c[..], [Command::ChoosePosition { param, .. }] if param == "start"),
        "{c:?}"
    );
    run(
        &mut s,
        3,
        Event::PositionChosen {
            position: [0.4, 0.1, 0.2],
        },
    );
    let c = accept(&mut s, 4);
    assert!(
        matches!(&c[..], [Command::RunSkill { object_id, skill, .. }] if object_id == "mug" && skill == "push"),
        "{c:?}"
    );
    let records = s.take_records();
    assert!(records.iter().any(|r| r.what
        == RecordKind::Confirmed {
            proposal: proposal.clone(),
            by_experimenter: false
        }));
    // The next round asks again.
    run(
        &mut s,
        5,
        Event::SkillFinished {
            outcome: SkillOutcome::Completed,
        },
    );
    let c = run(
        &mut s,
        6,
        Event::GoalChecked {
            satisfied: false,
            objects: objects(),
        },
    );
    assert!(matches!(&c[..], [Command::Suggest { .. }]), "{c:?}");
}

#[test]
fn a_rejected_or_unusable_suggestion_is_decoded_as_usual() {
    let decode = Command::DecodeObject { objects: objects() };
    // Rejected by a clench: decoded, and not suggested again this round.
    let mut s = suggesting(4);
    run(&mut s, 0, Event::Start { objects: objects() });
    run(&mut s, 1, suggested("sponge", "wipe"));
    let c = run(&mut s, 2, Event::Confirmation { clenched: true });
    assert_eq!(c, std::slice::from_ref(&decode));
    assert!(s.take_records().iter().any(|r| matches!(
        &r.what,
        RecordKind::Rejected {
            proposal: Proposal::Suggestion { .. },
            ..
        }
    )));
    run(&mut s, 3, Event::ObjectsRanked { ranked: vec![2] });
    // The table has no skill: chosen again, by decoding, not by asking the learner.
    let c = accept(&mut s, 4);
    assert_eq!(c, std::slice::from_ref(&decode));
    // No suggestion, an object not in the scene, a skill the object does not offer now: decoded.
    for answer in [
        Event::Suggestion { suggested: None },
        suggested("kettle", "pick"),
        suggested("sponge", "pick"),
    ] {
        let mut s = suggesting(4);
        run(&mut s, 0, Event::Start { objects: objects() });
        assert_eq!(run(&mut s, 1, answer), std::slice::from_ref(&decode));
    }
    // An answer nobody asked for is ignored.
    let mut s = suggesting(4);
    run(&mut s, 0, Event::Start { objects: objects() });
    run(&mut s, 1, Event::Suggestion { suggested: None });
    assert!(run(&mut s, 2, suggested("mug", "pick")).is_empty());
}

#[test]
fn a_suggestion_on_a_later_page_offers_that_page_and_a_pause_asks_again() {
    let mut s = suggesting(2);
    run(&mut s, 0, Event::Start { objects: objects() });
    let c = run(&mut s, 1, suggested("table", "none"));
    assert_eq!(
        c,
        [Command::DecodeObject {
            objects: objects()[..2].to_vec()
        }]
    );
    let mut s = suggesting(1);
    run(&mut s, 0, Event::Start { objects: objects() });
    run(&mut s, 1, suggested("sponge", "wipe"));
    assert_eq!(s.object_page(), (1, 3));
    // Paused while it waits for confirmation: never executed unconfirmed; asked again.
    run(&mut s, 2, Event::Pause);
    let c = run(&mut s, 3, Event::Resume);
    assert!(matches!(&c[..], [Command::Suggest { .. }]), "{c:?}");
    // The experimenter accepts it for the participant.
    run(&mut s, 4, suggested("sponge", "wipe"));
    let c = run(&mut s, 5, Event::Override { index: 0 });
    assert!(
        matches!(&c[..], [Command::ChoosePosition { param, .. }] if param == "start"),
        "{c:?}"
    );
}
