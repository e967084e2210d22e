//! The delayed-reward (sparse) variant of any environment (Decision Transformer's `delayed`
//! mode): no reward until the episode ends, then the episode's whole return at once.

use crate::env::{BoxSpace, Env, EnvError, Step};

/// Suffix that turns a registry id into its delayed-reward variant.
pub const DELAYED_SUFFIX: &str = "-delayed";

/// Wraps an environment so that every step but the last reports reward 0 and the last one
/// (terminated or truncated) reports the sum of the episode's rewards.
pub struct DelayedReward<E: Env + ?Sized> {
    id: String,
    accumulated: f64,
    inner: Box<E>,
}

impl<E: Env + ?Sized> DelayedReward<E> {
    pub fn new(inner: Box<E>) -> Self {
        Self {
            id: format!("{}{DELAYED_SUFFIX}", inner.id()),
            accumulated: 0.0,
            inner,
        }
    }

    pub fn inner(&self) -> &E {
        &self.inner
    }
}

impl<E: Env + ?Sized> Env for DelayedReward<E> {
    fn id(&self) -> &str {
        &self.id
    }

    fn observation_dim(&self) -> usize {
        self.inner.observation_dim()
    }

    fn action_space(&self) -> BoxSpace {
        self.inner.action_space()
    }

    fn max_episode_steps(&self) -> usize {
        self.inner.max_episode_steps()
    }

    fn reset(&mut self, seed: Option<u64>) -> Vec<f32> {
        self.accumulated = 0.0;
        self.inner.reset(seed)
    }

    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        let mut step = self.inner.step(action)?;
        // Accumulate in f64 so that the delayed total equals the dense sum to f32 precision.
        self.accumulated += f64::from(step.reward);
        step.reward = if step.terminated || step.truncated {
            let total = self.accumulated as f32;
            self.accumulated = 0.0;
            total
        } else {
            0.0
        };
        Ok(step)
    }
}
