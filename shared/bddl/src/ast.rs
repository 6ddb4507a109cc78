//! The typed BDDL problem and its writer back to BDDL text.

use std::fmt::{self, Display, Formatter, Write};

use serde::{Deserialize, Serialize};

/// One BDDL problem: a BEHAVIOR activity definition.
///
/// Invariants after [`crate::parse_problem`]: object names are unique; every object in `init`
/// and `goal` is declared; every variable is bound by an enclosing quantifier, ranges over a
/// declared synset and is named unlike any object.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Problem {
    /// `(problem NAME)`, as written (BEHAVIOR: `<activity>-<n>`).
    pub name: String,
    /// `(:domain D)` (BEHAVIOR: `omnigibson`).
    pub domain: String,
    /// `(:objects ...)`, in declaration order, each object once.
    pub objects: Vec<ObjectDecl>,
    /// `(:init ...)`: the ground literals that hold at the start, in order.
    pub init: Vec<Literal>,
    /// `(:goal ...)`: the condition that ends the activity.
    pub goal: Formula,
}

/// A declared object: `mug.n.04_1 - mug.n.04`.
///
/// BEHAVIOR names instances `<synset>_<k>`; a few definitions also declare `<synset>_*`
/// ("any further instances", e.g. `cabinet.n.01_*`), which is kept as an ordinary name.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ObjectDecl {
    /// Instance name, e.g. `mug.n.04_1`.
    pub name: String,
    /// Its type, a WordNet-style synset, e.g. `mug.n.04`.
    pub synset: String,
}

/// An argument of an atom.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Term {
    /// A declared object (written `obj` or `?obj`; BEHAVIOR goals use `?obj`).
    Object(String),
    /// A quantifier variable, without its `?` (BEHAVIOR names them after their synset:
    /// `?mug.n.04`).
    Variable(String),
    /// A room type, allowed only as the second argument of `inroom` (`(inroom floor.n.01_1
    /// kitchen)`): BEHAVIOR never declares rooms as objects.
    Room(String),
}

/// `(predicate arg ...)`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Atom {
    /// Predicate name as written, e.g. `ontop`.
    pub predicate: String,
    /// Arguments in order.
    pub args: Vec<Term>,
}

/// An `:init` entry: a ground atom or its negation `(not (atom))`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Literal {
    /// True for `(not (atom))`.
    pub negated: bool,
    /// The atom; its terms are objects or rooms, never variables.
    pub atom: Atom,
}

/// `(?name - synset)`: a quantifier's variable and the synset it ranges over.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct VarDecl {
    /// Variable name without its `?`.
    pub name: String,
    /// The synset whose declared objects it ranges over.
    pub synset: String,
}

/// A goal formula. Quantifiers range over the declared objects of their synset.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Formula {
    /// `(predicate args...)`.
    Atom(Atom),
    /// `(not F)`.
    Not(Box<Formula>),
    /// `(and F...)`; may be empty (true).
    And(Vec<Formula>),
    /// `(or F...)`; may be empty (false).
    Or(Vec<Formula>),
    /// `(imply A C)`.
    Imply {
        /// A.
        antecedent: Box<Formula>,
        /// C.
        consequent: Box<Formula>,
    },
    /// `(forall (?x - t) F)`.
    ForAll {
        /// `?x - t`.
        variable: VarDecl,
        /// F.
        body: Box<Formula>,
    },
    /// `(exists (?x - t) F)`.
    Exists {
        /// `?x - t`.
        variable: VarDecl,
        /// F.
        body: Box<Formula>,
    },
    /// `(forn (n) (?x - t) F)`: F holds for exactly `n` objects of synset t (BEHAVIOR reads
    /// "for n of them"; `n >= 1`).
    ForN {
        /// Number of objects, `>= 1`.
        n: u32,
        /// `?x - t`.
        variable: VarDecl,
        /// F.
        body: Box<Formula>,
    },
    /// `(forpairs (?a - t1) (?b - t2) F)`: every `a` is paired with a distinct `b`.
    ForPairs {
        /// `?a - t1`.
        first: VarDecl,
        /// `?b - t2`.
        second: VarDecl,
        /// F.
        body: Box<Formula>,
    },
    /// `(fornpairs (n) (?a - t1) (?b - t2) F)`: `n` such pairs (`n >= 1`).
    ForNPairs {
        /// Number of pairs, `>= 1`.
        n: u32,
        /// `?a - t1`.
        first: VarDecl,
        /// `?b - t2`.
        second: VarDecl,
        /// F.
        body: Box<Formula>,
    },
}

impl Problem {
    /// Number of declared objects (each name once).
    pub fn n_objects(&self) -> usize {
        self.objects.len()
    }

    /// Number of `:init` literals (a negated atom counts as one).
    pub fn n_init_atoms(&self) -> usize {
        self.init.len()
    }

    /// Number of atom occurrences in the goal formula, as written: an atom under a quantifier
    /// counts once, not once per object it ranges over.
    pub fn n_goal_atoms(&self) -> usize {
        self.goal.n_atoms()
    }
}

impl Formula {
    /// Every atom occurrence, depth first, left to right.
    pub fn atoms(&self) -> Vec<&Atom> {
        let mut out = Vec::new();
        self.collect_atoms(&mut out);
        out
    }

    /// Number of atom occurrences (`self.atoms().len()` without the allocation).
    pub fn n_atoms(&self) -> usize {
        match self {
            Formula::Atom(_) => 1,
            Formula::And(fs) | Formula::Or(fs) => fs.iter().map(Formula::n_atoms).sum(),
            Formula::Imply {
                antecedent,
                consequent,
            } => antecedent.n_atoms() + consequent.n_atoms(),
            Formula::Not(body)
            | Formula::ForAll { body, .. }
            | Formula::Exists { body, .. }
            | Formula::ForN { body, .. }
            | Formula::ForPairs { body, .. }
            | Formula::ForNPairs { body, .. } => body.n_atoms(),
        }
    }

    fn collect_atoms<'a>(&'a self, out: &mut Vec<&'a Atom>) {
        match self {
            Formula::Atom(atom) => out.push(atom),
            Formula::And(fs) | Formula::Or(fs) => fs.iter().for_each(|f| f.collect_atoms(out)),
            Formula::Imply {
                antecedent,
                consequent,
            } => {
                antecedent.collect_atoms(out);
                consequent.collect_atoms(out);
            }
            Formula::Not(body)
            | Formula::ForAll { body, .. }
            | Formula::Exists { body, .. }
            | Formula::ForN { body, .. }
            | Formula::ForPairs { body, .. }
            | Formula::ForNPairs { body, .. } => body.collect_atoms(out),
        }
    }
}

/// How objects are spelled: bare in `:init`, `?obj` in goals (BEHAVIOR's convention).
#[derive(Clone, Copy)]
enum Style {
    Init,
    Goal,
}

fn write_term(out: &mut impl Write, term: &Term, style: Style) -> fmt::Result {
    match (term, style) {
        (Term::Object(name), Style::Goal) | (Term::Variable(name), _) => write!(out, "?{name}"),
        (Term::Object(name), Style::Init) | (Term::Room(name), _) => out.write_str(name),
    }
}

fn write_atom(out: &mut impl Write, atom: &Atom, style: Style) -> fmt::Result {
    out.write_char('(')?;
    out.write_str(&atom.predicate)?;
    for arg in &atom.args {
        out.write_char(' ')?;
        write_term(out, arg, style)?;
    }
    out.write_char(')')
}

impl Display for Term {
    /// Objects bare, variables with `?`, rooms bare.
    fn fmt(&self, f: &mut Formatter<'_>) -> fmt::Result {
        write_term(f, self, Style::Init)
    }
}

impl Display for Atom {
    /// `(predicate arg ...)` with objects bare and variables as `?x`.
    fn fmt(&self, f: &mut Formatter<'_>) -> fmt::Result {
        write_atom(f, self, Style::Init)
    }
}

impl Display for Literal {
    /// `(atom)` or `(not (atom))`.
    fn fmt(&self, f: &mut Formatter<'_>) -> fmt::Result {
        if self.negated {
            write!(f, "(not {})", self.atom)
        } else {
            write!(f, "{}", self.atom)
        }
    }
}

impl Display for VarDecl {
    /// `(?name - synset)`.
    fn fmt(&self, f: &mut Formatter<'_>) -> fmt::Result {
        write!(f, "(?{} - {})", self.name, self.synset)
    }
}

/// The head keyword and the non-formula operands of a connective.
fn head(formula: &Formula) -> (&'static str, Option<u32>, [Option<&VarDecl>; 2]) {
    match formula {
        Formula::Atom(_) => ("", None, [None, None]),
        Formula::Not(_) => ("not", None, [None, None]),
        Formula::And(_) => ("and", None, [None, None]),
        Formula::Or(_) => ("or", None, [None, None]),
        Formula::Imply { .. } => ("imply", None, [None, None]),
        Formula::ForAll { variable, .. } => ("forall", None, [Some(variable), None]),
        Formula::Exists { variable, .. } => ("exists", None, [Some(variable), None]),
        Formula::ForN { n, variable, .. } => ("forn", Some(*n), [Some(variable), None]),
        Formula::ForPairs { first, second, .. } => ("forpairs", None, [Some(first), Some(second)]),
        Formula::ForNPairs {
            n, first, second, ..
        } => ("fornpairs", Some(*n), [Some(first), Some(second)]),
    }
}

/// The sub-formulas of a connective, in order.
fn operands(formula: &Formula) -> Vec<&Formula> {
    match formula {
        Formula::Atom(_) => Vec::new(),
        Formula::And(fs) | Formula::Or(fs) => fs.iter().collect(),
        Formula::Imply {
            antecedent,
            consequent,
        } => vec![antecedent, consequent],
        Formula::Not(body)
        | Formula::ForAll { body, .. }
        | Formula::Exists { body, .. }
        | Formula::ForN { body, .. }
        | Formula::ForPairs { body, .. }
        | Formula::ForNPairs { body, .. } => vec![body],
    }
}

/// Before an operand: a newline and indentation to `depth`, or one space on one line.
fn sep(out: &mut impl Write, depth: Option<usize>) -> fmt::Result {
    match depth {
        Some(d) => write!(out, "\n{:width$}", "", width = 4 * d),
        None => out.write_char(' '),
    }
}

/// Writes a formula; `indent` is `Some(depth)` for BEHAVIOR's layout (one operand per line,
/// four spaces per level, `)` on its own line) and `None` for one line.
fn write_formula(out: &mut impl Write, formula: &Formula, indent: Option<usize>) -> fmt::Result {
    if let Formula::Atom(atom) = formula {
        return write_atom(out, atom, Style::Goal);
    }
    let (keyword, n, decls) = head(formula);
    let operands = operands(formula);
    if operands.is_empty() {
        // `(and)` / `(or)`: nothing to lay out.
        return write!(out, "({keyword})");
    }
    let inner = indent.map(|d| d + 1);
    write!(out, "({keyword}")?;
    if let Some(n) = n {
        sep(out, inner)?;
        write!(out, "({n})")?;
    }
    for decl in decls.into_iter().flatten() {
        sep(out, inner)?;
        write!(out, "{decl}")?;
    }
    for operand in operands {
        sep(out, inner)?;
        write_formula(out, operand, inner)?;
    }
    if let Some(d) = indent {
        write!(out, "\n{:width$}", "", width = 4 * d)?;
    }
    out.write_char(')')
}

impl Display for Formula {
    /// One-line BDDL, objects as `?obj` (the goal convention). `{:#}` writes BEHAVIOR's
    /// multi-line layout instead.
    fn fmt(&self, f: &mut Formatter<'_>) -> fmt::Result {
        let indent = if f.alternate() { Some(0) } else { None };
        write_formula(f, self, indent)
    }
}

impl Display for Problem {
    /// The whole problem as BDDL in BEHAVIOR's layout; consecutive objects of one synset share
    /// a line. Parsing the output gives back an equal `Problem`.
    fn fmt(&self, f: &mut Formatter<'_>) -> fmt::Result {
        writeln!(f, "(define (problem {})", self.name)?;
        writeln!(f, "    (:domain {})", self.domain)?;
        writeln!(f)?;
        writeln!(f, "    (:objects")?;
        let mut rest = self.objects.as_slice();
        while let Some(first) = rest.first() {
            let run = rest.iter().take_while(|o| o.synset == first.synset).count();
            f.write_str("       ")?;
            for object in &rest[..run] {
                write!(f, " {}", object.name)?;
            }
            writeln!(f, " - {}", first.synset)?;
            rest = &rest[run..];
        }
        writeln!(f, "    )")?;
        writeln!(f)?;
        writeln!(f, "    (:init")?;
        for literal in &self.init {
            writeln!(f, "        {literal}")?;
        }
        writeln!(f, "    )")?;
        writeln!(f)?;
        f.write_str("    (:goal\n        ")?;
        write_formula(f, &self.goal, Some(2))?;
        writeln!(f, "\n    )")?;
        writeln!(f, ")")
    }
}
