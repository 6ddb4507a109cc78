//! Each error kind, with the exact line and column it names.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code

use noir_bddl::{ErrorKind, ParseError, parse_problem};

/// A problem with the given sections. Line 3 is `    (:objects ` (content from column 15),
/// line 4 `    (:init ` and line 5 `    (:goal ` (content from column 12).
fn problem(objects: &str, init: &str, goal: &str) -> String {
    format!(
        "(define (problem p-0)\n    (:domain omnigibson)\n    (:objects {objects})\n    \
         (:init {init})\n    (:goal {goal})\n)\n"
    )
}

const OBJECTS: &str = "mug.n.04_1 mug.n.04_2 - mug.n.04 table.n.02_1 - table.n.02";
const INIT: &str = "(ontop mug.n.04_1 table.n.02_1)";

fn error(text: &str) -> ParseError {
    parse_problem("task.bddl", text).unwrap_err()
}

fn at(e: &ParseError) -> (u32, u32) {
    (e.line, e.column)
}

#[test]
fn the_base_problem_parses() {
    let p = parse_problem(
        "task.bddl",
        &problem(OBJECTS, INIT, "(ontop ?mug.n.04_1 ?table.n.02_1)"),
    );
    assert_eq!(p.unwrap().n_objects(), 3);
}

#[test]
fn unclosed_paren_points_at_the_innermost_open_one() {
    let e = error("(define (problem p-0)\n  (:domain omnigibson\n");
    assert_eq!(at(&e), (2, 3));
    assert_eq!(
        e.kind,
        ErrorKind::UnbalancedParens {
            expected: "`)` closing this `(`".into(),
            found: "end of input".into()
        }
    );
    assert_eq!(
        e.to_string(),
        "task.bddl:2:3: unbalanced parentheses: expected `)` closing this `(`, found end of input"
    );
}

#[test]
fn extra_close_paren_points_at_itself() {
    let text = problem(OBJECTS, INIT, "(ontop ?mug.n.04_1 ?table.n.02_1))");
    let e = error(&text);
    // `    (:goal (ontop ?mug.n.04_1 ?table.n.02_1))` closes :goal at 45, then `)` closes define
    // at 46; the `)` on line 6 has nothing left to close.
    assert_eq!(at(&e), (6, 1));
    assert!(matches!(e.kind, ErrorKind::UnbalancedParens { ref found, .. } if found == "`)`"));
}

#[test]
fn unknown_section() {
    let text = "(define (problem p-0)\n    (:constraints (x))\n)";
    let e = error(text);
    assert_eq!(at(&e), (2, 6));
    assert_eq!(
        e.kind,
        ErrorKind::UnknownSection {
            found: ":constraints".into()
        }
    );
}

#[test]
fn duplicate_section() {
    let text = format!(
        "{}(:init))",
        problem(OBJECTS, INIT, "(and)")
            .trim_end()
            .trim_end_matches(')')
    );
    let e = error(&text);
    assert_eq!(at(&e), (6, 2));
    assert_eq!(
        e.kind,
        ErrorKind::DuplicateSection {
            section: ":init".into()
        }
    );
}

#[test]
fn missing_section_points_at_the_end_of_define() {
    let text = "(define (problem p-0)\n    (:domain omnigibson)\n    (:objects)\n    (:init)\n)";
    let e = error(text);
    assert_eq!(at(&e), (5, 1));
    assert_eq!(
        e.kind,
        ErrorKind::MissingSection {
            section: ":goal".into()
        }
    );
}

#[test]
fn unknown_connective() {
    let e = error(&problem(
        OBJECTS,
        INIT,
        "(and\n    (xor (open ?mug.n.04_1) (open ?mug.n.04_2)))",
    ));
    assert_eq!(at(&e), (6, 6));
    assert_eq!(
        e.kind,
        ErrorKind::UnknownConnective {
            found: "xor".into()
        }
    );
}

#[test]
fn wrong_number_of_operands() {
    let e = error(&problem(
        OBJECTS,
        INIT,
        "(not (open ?mug.n.04_1) (open ?mug.n.04_2))",
    ));
    assert_eq!(at(&e), (5, 13));
    assert_eq!(
        e.kind,
        ErrorKind::Arity {
            connective: "not".into(),
            expected: "1 formula".into(),
            found: "2 operands".into()
        }
    );
    let e = error(&problem(OBJECTS, "(not)", "(and)"));
    assert_eq!(at(&e), (4, 13));
    assert!(matches!(e.kind, ErrorKind::Arity { ref found, .. } if found == "0 operands"));
}

#[test]
fn variable_outside_its_quantifier() {
    // `?mug.n.04` is bound inside the forall only; the second use is free.
    let goal = "(and (forall (?mug.n.04 - mug.n.04) (open ?mug.n.04))\n    (open ?mug.n.04))";
    let e = error(&problem(OBJECTS, INIT, goal));
    assert_eq!(at(&e), (6, 11));
    assert_eq!(
        e.kind,
        ErrorKind::UnboundVariable {
            variable: "mug.n.04".into(),
            section: ":goal".into()
        }
    );
}

#[test]
fn variables_are_not_allowed_in_init() {
    let e = error(&problem(
        OBJECTS,
        "(ontop ?mug.n.04_1 table.n.02_1)",
        "(and)",
    ));
    assert_eq!(at(&e), (4, 19));
    assert_eq!(
        e.kind,
        ErrorKind::UnboundVariable {
            variable: "mug.n.04_1".into(),
            section: ":init".into()
        }
    );
}

#[test]
fn undeclared_object_in_init_and_goal() {
    let e = error(&problem(
        OBJECTS,
        "(ontop mug.n.04_1 shelf.n.01_1)",
        "(and)",
    ));
    assert_eq!(at(&e), (4, 30));
    assert_eq!(
        e.kind,
        ErrorKind::UndeclaredObject {
            object: "shelf.n.01_1".into(),
            section: ":init".into()
        }
    );
    // In a goal `?name` is an object only if declared; else it is a free variable.
    let e = error(&problem(OBJECTS, INIT, "(ontop ?mug.n.04_3 ?table.n.02_1)"));
    assert_eq!(at(&e), (5, 19));
    assert!(
        matches!(e.kind, ErrorKind::UnboundVariable { ref variable, .. } if variable == "mug.n.04_3")
    );
    let e = error(&problem(OBJECTS, INIT, "(ontop mug.n.04_3 ?table.n.02_1)"));
    assert_eq!(at(&e), (5, 19));
    assert_eq!(
        e.kind,
        ErrorKind::UndeclaredObject {
            object: "mug.n.04_3".into(),
            section: ":goal".into()
        }
    );
}

#[test]
fn inroom_takes_a_room_only_as_its_second_argument() {
    assert!(
        parse_problem(
            "t",
            &problem(OBJECTS, "(inroom table.n.02_1 kitchen)", "(and)")
        )
        .is_ok()
    );
    let e = error(&problem(OBJECTS, "(inroom kitchen table.n.02_1)", "(and)"));
    assert_eq!(at(&e), (4, 20));
    assert!(
        matches!(e.kind, ErrorKind::UndeclaredObject { ref object, .. } if object == "kitchen")
    );
}

#[test]
fn quantifier_over_an_undeclared_synset() {
    let e = error(&problem(
        OBJECTS,
        INIT,
        "(exists (?cup.n.01 - cup.n.01) (open ?cup.n.01))",
    ));
    assert_eq!(at(&e), (5, 33));
    assert_eq!(
        e.kind,
        ErrorKind::UndeclaredSynset {
            synset: "cup.n.01".into()
        }
    );
}

#[test]
fn quantifier_variable_named_like_an_object() {
    let e = error(&problem(
        OBJECTS,
        INIT,
        "(exists (?mug.n.04_1 - mug.n.04) (open ?mug.n.04_1))",
    ));
    assert_eq!(at(&e), (5, 21));
    assert_eq!(
        e.kind,
        ErrorKind::VariableShadowsObject {
            variable: "mug.n.04_1".into()
        }
    );
}

#[test]
fn conflicting_declaration() {
    let e = error(&problem(
        "mug.n.04_1 - mug.n.04 mug.n.04_1 - cup.n.01",
        "",
        "(and)",
    ));
    assert_eq!(at(&e), (3, 37));
    assert_eq!(
        e.kind,
        ErrorKind::ConflictingDeclaration {
            object: "mug.n.04_1".into(),
            first: "mug.n.04".into(),
            second: "cup.n.01".into()
        }
    );
}

type Case<'a> = (&'a str, &'a str, &'a str, (u32, u32), &'a str, &'a str);

#[test]
fn syntax_errors_say_what_was_expected_and_found() {
    // (objects, init, goal, (line, column), expected starts with, found)
    let cases: [Case<'_>; 6] = [
        (
            "mug.n.04_1",
            "",
            "(and)",
            (3, 25),
            "`- synset` after `mug.n.04_1`",
            "`)`",
        ),
        (
            "- mug.n.04",
            "",
            "(and)",
            (3, 15),
            "an object name before `-`",
            "`-`",
        ),
        (
            OBJECTS,
            "(and (open mug.n.04_1))",
            "(and)",
            (4, 13),
            "a ground atom",
            "`and`",
        ),
        (
            OBJECTS,
            INIT,
            "(forn (0) (?mug.n.04 - mug.n.04) (open ?mug.n.04))",
            (5, 18),
            "a count",
            "a list `(0 ...)`",
        ),
        (
            OBJECTS,
            INIT,
            "(forall (?mug.n.04 mug.n.04) (open ?mug.n.04))",
            (5, 20),
            "a variable declaration",
            "a list `(?mug.n.04 ...)`",
        ),
        (
            OBJECTS,
            INIT,
            "(forpairs (?mug.n.04 - mug.n.04) (?t : table.n.02) (open ?mug.n.04))",
            (5, 49),
            "`-`",
            "`:`",
        ),
    ];
    for (objects, init, goal, position, expected, found) in cases {
        let e = error(&problem(objects, init, goal));
        assert_eq!(at(&e), position, "{e}");
        let ErrorKind::Unexpected {
            expected: e_expected,
            found: e_found,
        } = &e.kind
        else {
            panic!("not a syntax error: {e}")
        };
        assert!(e_expected.starts_with(expected), "{e}");
        assert_eq!(e_found, found, "{e}");
    }
}

#[test]
fn comments_are_skipped_and_do_not_shift_positions() {
    let text = "; header (unbalanced ( in a comment\n(define (problem p-0) ; (:bogus)\n  \
                (:domain omnigibson)\n  (:objects mug.n.04_1 - mug.n.04) ; trailing\n  \
                (:init (open mug.n.04_1 ; inside an atom\n  ))\n  (:goal (open ?mug.n.04_9)))";
    let e = error(text);
    assert_eq!(at(&e), (7, 16));
    assert!(matches!(e.kind, ErrorKind::UnboundVariable { .. }));
    let fixed = text.replace("?mug.n.04_9", "?mug.n.04_1");
    let p = parse_problem("t", &fixed).unwrap();
    assert_eq!(
        (p.n_objects(), p.n_init_atoms(), p.n_goal_atoms()),
        (1, 1, 1)
    );
}

#[test]
fn empty_input_and_trailing_input() {
    let e = error("  ; nothing\n");
    assert_eq!(at(&e), (1, 1));
    assert!(matches!(e.kind, ErrorKind::Unexpected { ref found, .. } if found == "end of input"));
    let e = error(&format!("{}\n(define)", problem(OBJECTS, INIT, "(and)")));
    assert_eq!(at(&e), (8, 1));
}

#[test]
fn nesting_deeper_than_the_limit_is_an_error_not_a_stack_overflow() {
    let goal = format!(
        "{}(open ?mug.n.04_1){}",
        "(not ".repeat(300),
        ")".repeat(300)
    );
    let e = error(&problem(OBJECTS, INIT, &goal));
    // define, :goal and 254 `(not ` are open when the 257th `(` comes: 12 + 254 * 5 = 1282.
    assert_eq!(at(&e), (5, 1282));
    let shallow = format!(
        "{}(open ?mug.n.04_1){}",
        "(not ".repeat(100),
        ")".repeat(100)
    );
    assert_eq!(
        parse_problem("t", &problem(OBJECTS, INIT, &shallow))
            .unwrap()
            .n_goal_atoms(),
        1
    );
}

#[test]
fn every_truncation_and_every_dropped_paren_of_a_real_file_is_an_error() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/definitions");
    for task in ["setting_mousetraps", "picking_fruit_and_vegetables"] {
        let text = std::fs::read_to_string(format!("{path}/{task}/problem0.bddl")).unwrap();
        assert!(parse_problem(task, &text).is_ok());
        let end = text.trim_end().len();
        for cut in (0..end).filter(|&i| text.is_char_boundary(i)) {
            assert!(
                parse_problem(task, &text[..cut]).is_err(),
                "{task} cut at byte {cut} parsed"
            );
        }
        for (i, c) in text.char_indices().filter(|&(_, c)| c == '(' || c == ')') {
            let dropped = format!("{}{}", &text[..i], &text[i + c.len_utf8()..]);
            let e = parse_problem(task, &dropped).unwrap_err();
            assert!(
                matches!(e.kind, ErrorKind::UnbalancedParens { .. }),
                "{task} without byte {i}: {e}"
            );
        }
    }
}
