//! How an action is picked among the candidates' actions at inference: each candidate
//! return-to-go proposes one, and the critic chooses.

use serde::{Deserialize, Serialize};

/// How the action is picked among the candidates' actions at inference.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Selection {
    /// The candidate with the highest min-Q (the paper).
    Argmax,
    /// Sample from softmax(min-Q) (the official code).
    Softmax,
}
