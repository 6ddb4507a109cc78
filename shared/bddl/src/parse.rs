//! From S-expressions to a checked [`Problem`].

use std::collections::{HashMap, HashSet};

use crate::ast::{Atom, Formula, Literal, ObjectDecl, Problem, Term, VarDecl};
use crate::error::{ErrorKind, ParseError};
use crate::sexp::{self, Located, Pos, Sexp};

type R<T> = Result<T, Located>;

/// Parses one BDDL problem (`(define (problem ...) (:domain ...) (:objects ...) (:init ...)
/// (:goal ...))`) and checks it: every object used is declared, every variable is bound.
///
/// `file` only names the input in errors. Keywords and connectives match case-insensitively
/// (as in the reference parser, which lowercases everything); names are kept as written.
///
/// Allowances for the real BEHAVIOR definitions, each documented in the crate README:
/// the second argument of `inroom` may be a room type (`kitchen`) rather than an object; goal
/// objects may be written bare (`car.n.01_1`) as well as `?car.n.01_1`; repeating a declaration
/// with the same synset is merged; several formulas in `:goal` are their conjunction; a lone `\`
/// between sections is skipped; an inner quantifier may rebind an outer variable's name.
pub fn parse_problem(file: &str, text: &str) -> Result<Problem, ParseError> {
    let located = sexp::read(text).and_then(|tree| problem(&tree));
    located.map_err(|(at, kind)| ParseError {
        file: file.to_owned(),
        line: at.line,
        column: at.column,
        kind,
    })
}

fn unexpected(at: Pos, expected: &str, found: String) -> Located {
    (
        at,
        ErrorKind::Unexpected {
            expected: expected.to_owned(),
            found,
        },
    )
}

fn is_keyword(symbol: &str, keyword: &str) -> bool {
    symbol.eq_ignore_ascii_case(keyword)
}

/// The sections of `define`, borrowed until all are present.
#[derive(Default)]
struct Sections<'s, 'a> {
    name: Option<&'a str>,
    domain: Option<&'a str>,
    /// `(:objects ...)`: the items after the keyword and the `)` position.
    objects: Option<(&'s [Sexp<'a>], Pos)>,
    init: Option<(&'s [Sexp<'a>], Pos)>,
    goal: Option<(&'s [Sexp<'a>], Pos)>,
}

fn problem(tree: &[Sexp<'_>]) -> R<Problem> {
    let expected_define = "`(define (problem NAME) ...)`";
    let Some(first) = tree.first() else {
        return Err(unexpected(
            Pos { line: 1, column: 1 },
            expected_define,
            "end of input".into(),
        ));
    };
    if let Some(extra) = tree.get(1) {
        return Err(unexpected(
            extra.pos(),
            "end of input after `(define ...)`",
            extra.describe(),
        ));
    }
    let Sexp::List { items, close, .. } = first else {
        return Err(unexpected(first.pos(), expected_define, first.describe()));
    };
    match items.first() {
        Some(head) if head.symbol().is_some_and(|s| is_keyword(s, "define")) => {}
        Some(head) => return Err(unexpected(head.pos(), "`define`", head.describe())),
        None => return Err(unexpected(*close, "`define`", "`)`".into())),
    }
    let mut sections = Sections::default();
    for item in &items[1..] {
        section(item, &mut sections)?;
    }
    let missing = |section: &str| {
        (
            *close,
            ErrorKind::MissingSection {
                section: section.into(),
            },
        )
    };
    let name = sections.name.ok_or_else(|| missing("problem"))?;
    let domain = sections.domain.ok_or_else(|| missing(":domain"))?;
    let (object_items, objects_close) = sections.objects.ok_or_else(|| missing(":objects"))?;
    let (init_items, _) = sections.init.ok_or_else(|| missing(":init"))?;
    let (goal_items, goal_close) = sections.goal.ok_or_else(|| missing(":goal"))?;

    let declared = objects(object_items, objects_close)?;
    let init = init_items
        .iter()
        .map(|item| literal(item, &declared))
        .collect::<R<Vec<_>>>()?;
    let mut bound = Vec::new();
    let goal = match goal_items {
        [] => return Err(unexpected(goal_close, "a goal formula", "`)`".into())),
        [only] => formula(only, &declared, &mut bound)?,
        // One real definition (loading_the_car) lists two formulas; the reference parser keeps
        // only the first, we keep both as a conjunction.
        many => Formula::And(
            many.iter()
                .map(|f| formula(f, &declared, &mut bound))
                .collect::<R<Vec<_>>>()?,
        ),
    };
    Ok(Problem {
        name: name.to_owned(),
        domain: domain.to_owned(),
        objects: declared.decls,
        init,
        goal,
    })
}

fn section<'s, 'a>(item: &'s Sexp<'a>, sections: &mut Sections<'s, 'a>) -> R<()> {
    let (items, close) = match item {
        // wash_a_baseball_cap has `)\` closing :init; the reference ignores the stray token.
        Sexp::Symbol { text: "\\", .. } => return Ok(()),
        Sexp::Symbol { .. } => {
            return Err(unexpected(item.pos(), "a section `(...)`", item.describe()));
        }
        Sexp::List { items, close, .. } => (items.as_slice(), *close),
    };
    let Some(head) = items.first() else {
        return Err(unexpected(item.pos(), "a section keyword", item.describe()));
    };
    let Some(keyword) = head.symbol() else {
        return Err(unexpected(head.pos(), "a section keyword", head.describe()));
    };
    let single_symbol = |what: &str| match &items[1..] {
        [Sexp::Symbol { text, .. }] => Ok(*text),
        [] => Err(unexpected(close, what, "`)`".into())),
        [one] => Err(unexpected(one.pos(), what, one.describe())),
        [_, extra, ..] => Err(unexpected(extra.pos(), "`)`", extra.describe())),
    };
    let rest = Some((&items[1..], close));
    let lower = keyword.to_ascii_lowercase();
    let slot_taken = match lower.as_str() {
        "problem" => sections.name.is_some(),
        ":domain" => sections.domain.is_some(),
        ":objects" => sections.objects.is_some(),
        ":init" => sections.init.is_some(),
        ":goal" => sections.goal.is_some(),
        _ => {
            return Err((
                head.pos(),
                ErrorKind::UnknownSection {
                    found: keyword.into(),
                },
            ));
        }
    };
    if slot_taken {
        return Err((head.pos(), ErrorKind::DuplicateSection { section: lower }));
    }
    match lower.as_str() {
        "problem" => sections.name = Some(single_symbol("a problem name")?),
        ":domain" => sections.domain = Some(single_symbol("a domain name")?),
        ":objects" => sections.objects = rest,
        ":init" => sections.init = rest,
        _ => sections.goal = rest,
    }
    Ok(())
}

/// The declared objects, in order, and what `:init` and `:goal` may refer to.
struct Declared<'a> {
    decls: Vec<ObjectDecl>,
    /// Object name -> index into `decls`.
    by_name: HashMap<&'a str, usize>,
    synsets: HashSet<&'a str>,
}

fn objects<'a>(items: &[Sexp<'a>], close: Pos) -> R<Declared<'a>> {
    let mut declared = Declared {
        decls: Vec::new(),
        by_name: HashMap::new(),
        synsets: HashSet::new(),
    };
    // Names read since the last `- synset`.
    let mut pending: Vec<(&'a str, Pos)> = Vec::new();
    let mut iter = items.iter();
    while let Some(item) = iter.next() {
        let Some(symbol) = item.symbol() else {
            return Err(unexpected(
                item.pos(),
                "an object name or `-`",
                item.describe(),
            ));
        };
        if symbol != "-" {
            if symbol.starts_with('?') {
                return Err(unexpected(
                    item.pos(),
                    "an object name (no `?`)",
                    item.describe(),
                ));
            }
            pending.push((symbol, item.pos()));
            continue;
        }
        if pending.is_empty() {
            return Err(unexpected(
                item.pos(),
                "an object name before `-`",
                item.describe(),
            ));
        }
        let synset = match iter.next() {
            None => return Err(unexpected(close, "a synset after `-`", "`)`".into())),
            Some(Sexp::Symbol { text, .. }) if *text != "-" && !text.starts_with('?') => *text,
            Some(other) => {
                return Err(unexpected(
                    other.pos(),
                    "a synset after `-`",
                    other.describe(),
                ));
            }
        };
        declared.synsets.insert(synset);
        for (name, at) in pending.drain(..) {
            match declared.by_name.get(name) {
                // passing_out_drinks declares `beer_bottle.n.01_1 beer_bottle.n.01_1`: one object.
                Some(&i) if declared.decls[i].synset == synset => {}
                Some(&i) => {
                    return Err((
                        at,
                        ErrorKind::ConflictingDeclaration {
                            object: name.into(),
                            first: declared.decls[i].synset.clone(),
                            second: synset.into(),
                        },
                    ));
                }
                None => {
                    declared.by_name.insert(name, declared.decls.len());
                    declared.decls.push(ObjectDecl {
                        name: name.into(),
                        synset: synset.into(),
                    });
                }
            }
        }
    }
    if let Some((name, _)) = pending.last() {
        return Err(unexpected(
            close,
            &format!("`- synset` after `{name}`"),
            "`)`".into(),
        ));
    }
    Ok(declared)
}

/// `:init` or `:goal`, for messages and for how terms resolve.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Section {
    Init,
    Goal,
}

impl Section {
    fn name(self) -> String {
        match self {
            Section::Init => ":init".into(),
            Section::Goal => ":goal".into(),
        }
    }
}

const CONNECTIVES: [&str; 9] = [
    "and",
    "or",
    "not",
    "imply",
    "forall",
    "exists",
    "forn",
    "forpairs",
    "fornpairs",
];

fn literal(item: &Sexp<'_>, declared: &Declared<'_>) -> R<Literal> {
    let expected = "a ground atom `(predicate ...)` or `(not (predicate ...))`";
    let Sexp::List { items, .. } = item else {
        return Err(unexpected(item.pos(), expected, item.describe()));
    };
    let Some(head) = items.first().and_then(Sexp::symbol) else {
        return Err(unexpected(item.pos(), expected, item.describe()));
    };
    if is_keyword(head, "not") {
        return match &items[1..] {
            [Sexp::List { items: inner, .. }] if !inner.is_empty() => Ok(Literal {
                negated: true,
                atom: atom(&inner[0], &inner[1..], declared, Section::Init, &[])?,
            }),
            [other] => Err(unexpected(
                other.pos(),
                "an atom `(predicate ...)`",
                other.describe(),
            )),
            operands => Err(arity(&items[0], "1 atom", operands.len())),
        };
    }
    if CONNECTIVES.iter().any(|c| is_keyword(head, c)) {
        return Err(unexpected(items[0].pos(), expected, items[0].describe()));
    }
    Ok(Literal {
        negated: false,
        atom: atom(&items[0], &items[1..], declared, Section::Init, &[])?,
    })
}

fn arity(head: &Sexp<'_>, expected: &str, n_operands: usize) -> Located {
    let plural = if n_operands == 1 { "" } else { "s" };
    (
        head.pos(),
        ErrorKind::Arity {
            connective: head.symbol().unwrap_or_default().to_ascii_lowercase(),
            expected: expected.into(),
            found: format!("{n_operands} operand{plural}"),
        },
    )
}

/// `(predicate arg ...)` split into its head and arguments; `bound` holds the variables in
/// scope, innermost last.
fn atom(
    head: &Sexp<'_>,
    arg_items: &[Sexp<'_>],
    declared: &Declared<'_>,
    section: Section,
    bound: &[&str],
) -> R<Atom> {
    let predicate = match head {
        Sexp::Symbol { text, .. } if !text.starts_with('?') && *text != "-" => *text,
        _ => return Err(unexpected(head.pos(), "a predicate name", head.describe())),
    };
    let mut args = Vec::with_capacity(arg_items.len());
    for (k, item) in arg_items.iter().enumerate() {
        let Sexp::Symbol { text, at } = item else {
            return Err(unexpected(
                item.pos(),
                "an argument (object or `?variable`)",
                item.describe(),
            ));
        };
        args.push(term(text, *at, k, predicate, declared, section, bound)?);
    }
    Ok(Atom {
        predicate: predicate.to_owned(),
        args,
    })
}

fn term(
    text: &str,
    at: Pos,
    index: usize,
    predicate: &str,
    declared: &Declared<'_>,
    section: Section,
    bound: &[&str],
) -> R<Term> {
    if let Some(name) = text.strip_prefix('?') {
        if name.is_empty() {
            return Err(unexpected(at, "a variable name after `?`", "`?`".into()));
        }
        // :init is ground: BEHAVIOR's own checks reject any `?` there.
        if section == Section::Goal {
            if bound.contains(&name) {
                return Ok(Term::Variable(name.to_owned()));
            }
            if declared.by_name.contains_key(name) {
                return Ok(Term::Object(name.to_owned()));
            }
        }
        return Err((
            at,
            ErrorKind::UnboundVariable {
                variable: name.to_owned(),
                section: section.name(),
            },
        ));
    }
    if declared.by_name.contains_key(text) {
        return Ok(Term::Object(text.to_owned()));
    }
    if index == 1 && is_keyword(predicate, "inroom") {
        return Ok(Term::Room(text.to_owned()));
    }
    Err((
        at,
        ErrorKind::UndeclaredObject {
            object: text.to_owned(),
            section: section.name(),
        },
    ))
}

/// `bound` holds the variables of the enclosing quantifiers, innermost last; it is restored
/// before returning.
fn formula<'a>(item: &Sexp<'a>, declared: &Declared<'_>, bound: &mut Vec<&'a str>) -> R<Formula> {
    let Sexp::List { items, .. } = item else {
        return Err(unexpected(item.pos(), "a formula `(...)`", item.describe()));
    };
    let Some(head_item) = items.first() else {
        return Err(unexpected(
            item.pos(),
            "a connective or predicate",
            item.describe(),
        ));
    };
    let Some(head) = head_item.symbol() else {
        return Err(unexpected(
            head_item.pos(),
            "a connective or predicate name",
            head_item.describe(),
        ));
    };
    let operands = &items[1..];
    let lower = head.to_ascii_lowercase();
    let boxed = |f: &Sexp<'a>, bound: &mut Vec<&'a str>| formula(f, declared, bound).map(Box::new);
    Ok(match (lower.as_str(), operands) {
        ("and", fs) => Formula::And(
            fs.iter()
                .map(|f| formula(f, declared, bound))
                .collect::<R<_>>()?,
        ),
        ("or", fs) => Formula::Or(
            fs.iter()
                .map(|f| formula(f, declared, bound))
                .collect::<R<_>>()?,
        ),
        ("not", [body]) => Formula::Not(boxed(body, bound)?),
        ("not", fs) => return Err(arity(head_item, "1 formula", fs.len())),
        ("imply", [a, c]) => Formula::Imply {
            antecedent: boxed(a, bound)?,
            consequent: boxed(c, bound)?,
        },
        ("imply", fs) => return Err(arity(head_item, "2 formulas", fs.len())),
        ("forall" | "exists", [decl, body]) => {
            let variable = var_decl(decl, declared)?;
            let body = quantified(&[decl], body, declared, bound)?;
            if lower == "forall" {
                Formula::ForAll { variable, body }
            } else {
                Formula::Exists { variable, body }
            }
        }
        ("forall" | "exists", fs) => {
            return Err(arity(head_item, "`(?x - synset)` and 1 formula", fs.len()));
        }
        ("forn", [n, decl, body]) => {
            let n = count(n)?;
            let variable = var_decl(decl, declared)?;
            Formula::ForN {
                n,
                variable,
                body: quantified(&[decl], body, declared, bound)?,
            }
        }
        ("forn", fs) => {
            return Err(arity(
                head_item,
                "`(n)`, `(?x - synset)` and 1 formula",
                fs.len(),
            ));
        }
        ("forpairs", [a, b, body]) => {
            let (first, second) = (var_decl(a, declared)?, var_decl(b, declared)?);
            Formula::ForPairs {
                first,
                second,
                body: quantified(&[a, b], body, declared, bound)?,
            }
        }
        ("forpairs", fs) => {
            return Err(arity(
                head_item,
                "`(?a - synset)`, `(?b - synset)` and 1 formula",
                fs.len(),
            ));
        }
        ("fornpairs", [n, a, b, body]) => {
            let n = count(n)?;
            let (first, second) = (var_decl(a, declared)?, var_decl(b, declared)?);
            let body = quantified(&[a, b], body, declared, bound)?;
            Formula::ForNPairs {
                n,
                first,
                second,
                body,
            }
        }
        ("fornpairs", fs) => {
            let expected = "`(n)`, `(?a - synset)`, `(?b - synset)` and 1 formula";
            return Err(arity(head_item, expected, fs.len()));
        }
        // Operands that are lists mean a connective was meant; atoms take symbols only.
        (_, [Sexp::List { .. }, ..]) => {
            return Err((
                head_item.pos(),
                ErrorKind::UnknownConnective { found: head.into() },
            ));
        }
        _ => Formula::Atom(atom(head_item, operands, declared, Section::Goal, bound)?),
    })
}

/// Parses `body` with the variables of `decls` (already checked by [`var_decl`]) in scope.
fn quantified<'a>(
    decls: &[&Sexp<'a>],
    body: &Sexp<'a>,
    declared: &Declared<'_>,
    bound: &mut Vec<&'a str>,
) -> R<Box<Formula>> {
    let depth = bound.len();
    for decl in decls {
        let name = match decl {
            Sexp::List { items, .. } => items.first().and_then(Sexp::symbol),
            Sexp::Symbol { .. } => None,
        };
        bound.extend(name.and_then(|s| s.strip_prefix('?')));
    }
    let body = formula(body, declared, bound);
    bound.truncate(depth);
    body.map(Box::new)
}

/// `(?name - synset)`.
fn var_decl(item: &Sexp<'_>, declared: &Declared<'_>) -> R<VarDecl> {
    let expected = "a variable declaration `(?x - synset)`";
    let Sexp::List { items, .. } = item else {
        return Err(unexpected(item.pos(), expected, item.describe()));
    };
    let [var, dash, synset] = items.as_slice() else {
        return Err(unexpected(item.pos(), expected, item.describe()));
    };
    let name = match var.symbol().and_then(|s| s.strip_prefix('?')) {
        Some(name) if !name.is_empty() => name,
        _ => return Err(unexpected(var.pos(), "a `?variable`", var.describe())),
    };
    if dash.symbol() != Some("-") {
        return Err(unexpected(dash.pos(), "`-`", dash.describe()));
    }
    let synset_name = match synset.symbol() {
        Some(s) if s != "-" && !s.starts_with('?') => s,
        _ => return Err(unexpected(synset.pos(), "a synset", synset.describe())),
    };
    if declared.by_name.contains_key(name) {
        return Err((
            var.pos(),
            ErrorKind::VariableShadowsObject {
                variable: name.into(),
            },
        ));
    }
    if !declared.synsets.contains(synset_name) {
        return Err((
            synset.pos(),
            ErrorKind::UndeclaredSynset {
                synset: synset_name.into(),
            },
        ));
    }
    Ok(VarDecl {
        name: name.into(),
        synset: synset_name.into(),
    })
}

/// `(n)` with `n >= 1`.
fn count(item: &Sexp<'_>) -> R<u32> {
    let n = match item {
        Sexp::List { items, .. } => match items.as_slice() {
            [Sexp::Symbol { text, .. }] => text.parse::<u32>().ok(),
            _ => None,
        },
        Sexp::Symbol { .. } => None,
    };
    n.filter(|&n| n >= 1)
        .ok_or_else(|| unexpected(item.pos(), "a count `(n)` with n >= 1", item.describe()))
}
