//! BEHAVIOR BDDL task definitions: a parser for problem files, a typed AST and a writer back
//! to BDDL text. Pure and synchronous (no I/O), so it builds for wasm32.
//!
//! ```
//! let text = "(define (problem tidy-0) (:domain omnigibson)
//!     (:objects mug.n.04_1 - mug.n.04 table.n.02_1 - table.n.02)
//!     (:init (ontop mug.n.04_1 table.n.02_1))
//!     (:goal (forall (?mug.n.04 - mug.n.04) (not (ontop ?mug.n.04 ?table.n.02_1)))))";
//! let problem = noir_bddl::parse_problem("tidy.bddl", text).unwrap();
//! assert_eq!((problem.n_objects(), problem.n_init_atoms(), problem.n_goal_atoms()), (2, 1, 1));
//! assert_eq!(noir_bddl::parse_problem("again", &problem.to_string()).unwrap(), problem);
//! ```

mod ast;
mod error;
mod parse;
mod sexp;

pub use ast::{Atom, Formula, Literal, ObjectDecl, Problem, Term, VarDecl};
pub use error::{ErrorKind, ParseError};
pub use parse::parse_problem;
