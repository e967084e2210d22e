//! Evaluation: batched rollouts of every episode and candidate return-to-go, how an action is
//! picked among candidates, and the critic probe against the data. Built on [`crate::data`],
//! [`crate::nets`] and the layers below; the trainers ([`crate::methods`]) sit above it.

pub mod diagnostics;
pub mod rollout;
pub mod selection;

pub use rollout::{evaluate, evaluate_actor, mean_stderr, EvalConfig, EvalResult};
pub use selection::Selection;
