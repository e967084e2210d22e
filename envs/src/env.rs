//! The Gymnasium-shaped environment interface every qtbench environment implements.

use std::fmt;

/// What one call to [`Env::step`] returns.
///
/// `reward` is computed from the state *after* the step, like Gymnasium and unlike D4RL's maze2d
/// relabelling (D4RL#194).
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    pub observation: Vec<f32>,
    pub reward: f32,
    /// The task reached a terminal state (e.g. a body fell); bootstrapping must stop here.
    pub terminated: bool,
    /// The episode was cut by the time limit; the state is not terminal.
    pub truncated: bool,
}

/// Box bounds of a continuous space, one entry per dimension.
#[derive(Debug, Clone, PartialEq)]
pub struct BoxSpace {
    pub low: Vec<f32>,
    pub high: Vec<f32>,
}

impl BoxSpace {
    /// A box with the same bounds on each of `dim` dimensions.
    pub fn uniform(dim: usize, low: f32, high: f32) -> Self {
        Self {
            low: vec![low; dim],
            high: vec![high; dim],
        }
    }

    pub fn dim(&self) -> usize {
        self.low.len()
    }
}

/// Errors an environment reports instead of silently corrupting its state.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EnvError {
    #[error("unknown environment id `{id}`; known ids: {}", known.join(", "))]
    UnknownId { id: String, known: Vec<String> },
    #[error("action has {got} dimensions, `{env}` expects {expected}")]
    ActionShape {
        env: String,
        expected: usize,
        got: usize,
    },
    #[error("action {action:?} for `{env}` is not finite (NaN or infinite at index {index})")]
    NonFiniteAction {
        env: String,
        action: Vec<f32>,
        index: usize,
    },
    #[error("`{env}` was stepped before reset")]
    NotReset { env: String },
    #[error("`{env}`'s physics produced a non-finite state at step {step}; reset it")]
    Unstable { env: String, step: usize },
}

/// A Gymnasium-shaped environment: `reset(seed)` then `step(action)` until `terminated` or
/// `truncated`.
///
/// Environments know nothing about learning; agents see them only through this trait.
pub trait Env: Send {
    /// The registry id, e.g. `maze2d-umaze-v1`.
    fn id(&self) -> &str;
    fn observation_dim(&self) -> usize;
    fn action_space(&self) -> BoxSpace;
    /// The time limit after which `step` reports `truncated`.
    fn max_episode_steps(&self) -> usize;
    /// Starts a new episode. `Some(seed)` reseeds the environment's generator; `None` continues
    /// its stream, so a sequence of resets after one seeded reset is reproducible.
    fn reset(&mut self, seed: Option<u64>) -> Vec<f32>;
    /// Advances one control step. Actions outside the action box are clipped; actions of the
    /// wrong length or with non-finite entries are rejected and leave the state untouched.
    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError>;
}

impl fmt::Debug for dyn Env {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Env").field("id", &self.id()).finish()
    }
}

/// Checks an action's length and finiteness; shared by every environment.
pub fn validate_action(env: &str, action: &[f32], expected: usize) -> Result<(), EnvError> {
    if action.len() != expected {
        return Err(EnvError::ActionShape {
            env: env.to_string(),
            expected,
            got: action.len(),
        });
    }
    if let Some(index) = action.iter().position(|a| !a.is_finite()) {
        return Err(EnvError::NonFiniteAction {
            env: env.to_string(),
            action: action.to_vec(),
            index,
        });
    }
    Ok(())
}
