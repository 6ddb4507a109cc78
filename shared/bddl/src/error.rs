//! Parse errors: where (caller-supplied file name, 1-based line and column) and what was expected
//! versus what was found.

/// A BDDL problem that could not be parsed or does not make sense (syntax or semantic error).
///
/// `line` and `column` are 1-based; `column` counts characters (Unicode scalar values), so a tab
/// is one column. They point at the offending token: the unmatched parenthesis, the unknown
/// section or connective, the free variable, the undeclared object.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{file}:{line}:{column}: {kind}")]
pub struct ParseError {
    /// The name the caller gave the input (usually its path).
    pub file: String,
    /// 1-based line of the offending token.
    pub line: u32,
    /// 1-based column (in characters) of the offending token.
    pub column: u32,
    /// What was wrong.
    pub kind: ErrorKind,
}

/// What was wrong with a BDDL problem. Every message says what was expected and what was found.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ErrorKind {
    /// A `(` never closed, or a `)` with nothing open.
    #[error("unbalanced parentheses: expected {expected}, found {found}")]
    UnbalancedParens {
        /// e.g. "`)` closing this `(`".
        expected: String,
        /// e.g. "end of input".
        found: String,
    },
    /// Any other syntax error: a token that does not fit the grammar where it stands.
    #[error("expected {expected}, found {found}")]
    Unexpected {
        /// What the grammar allows here.
        expected: String,
        /// The token that stands here instead.
        found: String,
    },
    /// A `(:name ...)` section of `define` that BDDL problems do not have.
    #[error(
        "expected a section (`problem`, `:domain`, `:objects`, `:init` or `:goal`), \
         found unknown section `{found}`"
    )]
    UnknownSection {
        /// The section keyword as written.
        found: String,
    },
    /// A section given twice.
    #[error("expected one `{section}` section, found a second one")]
    DuplicateSection {
        /// The section keyword, e.g. `:init`.
        section: String,
    },
    /// A required section is absent; the position is the `)` closing `define`.
    #[error("expected a `{section}` section, found the end of `define` without one")]
    MissingSection {
        /// The section keyword, e.g. `:goal`.
        section: String,
    },
    /// A formula whose operands are formulas but whose head is no BDDL connective.
    #[error(
        "expected a connective (and, or, not, imply, forall, exists, forn, forpairs, \
         fornpairs) before nested formulas, found `{found}`"
    )]
    UnknownConnective {
        /// The head symbol as written.
        found: String,
    },
    /// A connective with the wrong number of operands.
    #[error("expected `{connective}` to have {expected}, found {found}")]
    Arity {
        /// The connective, e.g. `not`.
        connective: String,
        /// e.g. "1 formula".
        expected: String,
        /// e.g. "2 operands".
        found: String,
    },
    /// A `?variable` that no enclosing quantifier binds and that names no declared object
    /// (in `:init`, where nothing is quantified, every `?` term is this).
    #[error(
        "expected `?{variable}` in {section} to be bound by an enclosing quantifier or to name \
         a declared object, found it free"
    )]
    UnboundVariable {
        /// The variable without its `?`.
        variable: String,
        /// `:init` or `:goal`.
        section: String,
    },
    /// An object used in `:init` or `:goal` but not declared in `:objects`.
    #[error(
        "expected `{object}` (used in {section}) to be declared in :objects, found no declaration"
    )]
    UndeclaredObject {
        /// The object name as written.
        object: String,
        /// `:init` or `:goal`.
        section: String,
    },
    /// A quantifier ranging over a synset that no declared object has.
    #[error(
        "expected the quantified synset `{synset}` to be the type of a declared object, found none"
    )]
    UndeclaredSynset {
        /// The synset as written.
        synset: String,
    },
    /// The same object declared twice with different synsets.
    #[error(
        "expected `{object}` to keep its synset `{first}`, found it declared again as `{second}`"
    )]
    ConflictingDeclaration {
        /// The object name.
        object: String,
        /// Synset of the first declaration.
        first: String,
        /// Synset of the later declaration.
        second: String,
    },
    /// A quantifier variable named like a declared object: `?name` would be ambiguous.
    #[error(
        "expected quantifier variable `?{variable}` to differ from every declared object, found \
         an object of that name"
    )]
    VariableShadowsObject {
        /// The variable without its `?`.
        variable: String,
    },
}
