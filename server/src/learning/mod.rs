//! Robot learning measured on the simulator (paper NOIR, Sec. 3.3 and App. 7.1): a few-shot
//! dataset rendered by the simulator camera from a task's reference solution, with its
//! generalisation splits ([`dataset`]), and `noir learn eval` ([`eval`]), the retrieval model of
//! `noir-learn` against a random and a plain classifier baseline on it.

pub mod dataset;
pub mod eval;
