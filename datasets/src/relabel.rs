//! Reward relabellings applied to collected data, recorded in the manifest.

use serde::{Deserialize, Serialize};

use crate::format::{TrajectorySplit, Transitions};

/// How the stored rewards relate to the environment's.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RewardRelabel {
    /// As the environment gave them.
    #[default]
    None,
    /// Decision Transformer's delayed mode: per episode (split at terminals and timeouts) the
    /// last reward is the episode's total and the others are 0.
    Delayed,
}

/// Moves each episode's whole return onto its last transition.
pub fn relabel_delayed(data: &mut Transitions) {
    for range in data.trajectories(TrajectorySplit::Timeouts) {
        // Summed in f64 so the stored total is the dense sum rounded once.
        let total: f64 = data.rewards[range.clone()]
            .iter()
            .map(|&r| f64::from(r))
            .sum();
        let last = range.end - 1;
        for r in &mut data.rewards[range] {
            *r = 0.0;
        }
        data.rewards[last] = total as f32;
    }
}
