//! Reward relabellings applied to collected data, recorded in the manifest.

use crate::format::{TrajectorySplit, Transitions};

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
