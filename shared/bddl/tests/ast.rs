//! The typed AST: counts, the BDDL writer's exact layout, round trips and the serde shape.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code

use noir_bddl::{Formula, Problem, Term, parse_problem};

const TEXT: &str = "(define (problem shelve-0) (:domain omnigibson)
  (:objects book.n.02_1 book.n.02_2 - book.n.02 shelf.n.01_1 - shelf.n.01
            book.n.02_3 - book.n.02 floor.n.01_1 - floor.n.01 agent.n.01_1 - agent.n.01)
  (:init (ontop book.n.02_1 floor.n.01_1) (not (open shelf.n.01_1))
         (inroom floor.n.01_1 living_room) (ontop agent.n.01_1 floor.n.01_1))
  (:goal (and
    (fornpairs (2) (?book.n.02 - book.n.02) (?shelf.n.01 - shelf.n.01)
      (ontop ?book.n.02 ?shelf.n.01))
    (imply (exists (?book.n.02 - book.n.02) (inside ?book.n.02 ?shelf.n.01_1))
           (not (open shelf.n.01_1)))
    (or))))";

fn parsed() -> Problem {
    parse_problem("shelve.bddl", TEXT).unwrap()
}

#[test]
fn counts_are_declarations_init_literals_and_goal_atom_occurrences() {
    let p = parsed();
    assert_eq!(p.n_objects(), 6);
    assert_eq!(p.n_init_atoms(), 4);
    // Under a quantifier an atom counts once, however many objects it ranges over.
    assert_eq!(p.n_goal_atoms(), 3);
    let predicates: Vec<&str> = p
        .goal
        .atoms()
        .iter()
        .map(|a| a.predicate.as_str())
        .collect();
    assert_eq!(predicates, ["ontop", "inside", "open"]);
    assert!(p.init[1].negated && !p.init[0].negated);
}

#[test]
fn writes_behavior_layout_and_reads_it_back() {
    let p = parsed();
    let written = p.to_string();
    let expected = "(define (problem shelve-0)
    (:domain omnigibson)

    (:objects
        book.n.02_1 book.n.02_2 - book.n.02
        shelf.n.01_1 - shelf.n.01
        book.n.02_3 - book.n.02
        floor.n.01_1 - floor.n.01
        agent.n.01_1 - agent.n.01
    )

    (:init
        (ontop book.n.02_1 floor.n.01_1)
        (not (open shelf.n.01_1))
        (inroom floor.n.01_1 living_room)
        (ontop agent.n.01_1 floor.n.01_1)
    )

    (:goal
        (and
            (fornpairs
                (2)
                (?book.n.02 - book.n.02)
                (?shelf.n.01 - shelf.n.01)
                (ontop ?book.n.02 ?shelf.n.01)
            )
            (imply
                (exists
                    (?book.n.02 - book.n.02)
                    (inside ?book.n.02 ?shelf.n.01_1)
                )
                (not
                    (open ?shelf.n.01_1)
                )
            )
            (or)
        )
    )
)
";
    assert_eq!(written, expected);
    assert_eq!(parse_problem("written", &written).unwrap(), p);
}

#[test]
fn one_line_formula_and_its_round_trip() {
    let p = parsed();
    let line = p.goal.to_string();
    assert_eq!(
        line,
        "(and (fornpairs (2) (?book.n.02 - book.n.02) (?shelf.n.01 - shelf.n.01) \
         (ontop ?book.n.02 ?shelf.n.01)) (imply (exists (?book.n.02 - book.n.02) \
         (inside ?book.n.02 ?shelf.n.01_1)) (not (open ?shelf.n.01_1))) (or))"
    );
    let objects =
        "(:objects book.n.02_1 book.n.02_2 book.n.02_3 - book.n.02 shelf.n.01_1 - shelf.n.01)";
    let again = format!("(define (problem x) (:domain d) {objects} (:init) (:goal {line}))");
    assert_eq!(parse_problem("again", &again).unwrap().goal, p.goal);
}

#[test]
fn terms_say_what_they_are() {
    let p = parsed();
    assert_eq!(p.init[2].atom.args[1], Term::Room("living_room".into()));
    let Formula::And(parts) = &p.goal else {
        panic!("not and")
    };
    let Formula::ForNPairs {
        n,
        first,
        second,
        body,
    } = &parts[0]
    else {
        panic!("not fornpairs")
    };
    assert_eq!(
        (*n, first.name.as_str(), second.synset.as_str()),
        (2, "book.n.02", "shelf.n.01")
    );
    let Formula::Atom(atom) = body.as_ref() else {
        panic!("not an atom")
    };
    assert_eq!(
        atom.args,
        [
            Term::Variable("book.n.02".into()),
            Term::Variable("shelf.n.01".into())
        ]
    );
    assert_eq!(atom.to_string(), "(ontop ?book.n.02 ?shelf.n.01)");
    assert_eq!(p.init[1].to_string(), "(not (open shelf.n.01_1))");
}

#[test]
fn keywords_match_in_any_case_names_keep_theirs() {
    let text = "(DEFINE (Problem Mixed-0) (:Domain omnigibson) (:OBJECTS Cup.n.01_1 - Cup.n.01)
        (:INIT (Open Cup.n.01_1)) (:GOAL (NOT (Open ?Cup.n.01_1))))";
    let p = parse_problem("mixed", text).unwrap();
    assert_eq!(
        (p.name.as_str(), p.objects[0].name.as_str()),
        ("Mixed-0", "Cup.n.01_1")
    );
    assert_eq!(p.goal.to_string(), "(not (Open ?Cup.n.01_1))");
}

#[test]
fn serializes_as_tagged_json() {
    let p = parsed();
    let json = serde_json::to_value(&p).unwrap();
    assert_eq!(
        json["objects"][0],
        serde_json::json!({"name": "book.n.02_1", "synset": "book.n.02"})
    );
    assert_eq!(
        json["init"][1],
        serde_json::json!({"negated": true, "atom": {"predicate": "open", "args": [{"object": "shelf.n.01_1"}]}})
    );
    assert_eq!(json["goal"]["and"][0]["fornpairs"]["n"], 2);
    assert_eq!(json["goal"]["and"][2], serde_json::json!({"or": []}));
    let back: Problem = serde_json::from_value(json).unwrap();
    assert_eq!(back, p);
}
