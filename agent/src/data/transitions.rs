//! Single transitions (s, a, r, s′, done) for the Markovian learners (CQL), drawn uniformly as
//! CORL's replay buffer draws them.

use qtbench_datasets::Transitions;
use rand::Rng;

use crate::data::sampler::StateNormalizer;

/// A batch of transitions, flat and row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct TransitionBatch {
    pub batch: usize,
    pub state_dim: usize,
    pub action_dim: usize,
    /// Normalised states `[B, S]`.
    pub states: Vec<f32>,
    pub actions: Vec<f32>,
    pub rewards: Vec<f32>,
    /// Normalised next states `[B, S]`.
    pub next_states: Vec<f32>,
    /// 1 where no value follows the transition `[B]`.
    pub dones: Vec<f32>,
}

/// Every transition of a dataset, states normalised once.
#[derive(Debug, Clone)]
pub struct TransitionSampler {
    normalizer: StateNormalizer,
    states: Vec<f32>,
    next_states: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    dones: Vec<f32>,
    state_dim: usize,
    action_dim: usize,
}

impl TransitionSampler {
    /// `done` is a true terminal; a time limit is not, except with `timeouts_are_terminal`
    /// (delayed-reward data: the episode's return sits on its last step and nothing follows).
    /// The state after a time limit is the dataset's recorded next observation, so that
    /// transition is kept and bootstraps (D4RL's `qlearning_dataset` drops it).
    pub fn new(data: &Transitions, timeouts_are_terminal: bool) -> Self {
        let normalizer = StateNormalizer::from_transitions(data);
        let s = data.observation_dim;
        let normalize = |rows: &[f32]| {
            let mut out = vec![0.0; rows.len()];
            for (row, dst) in rows.chunks(s).zip(out.chunks_mut(s)) {
                normalizer.normalize_into(row, dst);
            }
            out
        };
        Self {
            states: normalize(&data.observations),
            next_states: normalize(&data.next_observations),
            actions: data.actions.clone(),
            rewards: data.rewards.clone(),
            dones: (0..data.len())
                .map(|t| {
                    let done = data.terminals[t] || (timeouts_are_terminal && data.timeouts[t]);
                    f32::from(u8::from(done))
                })
                .collect(),
            normalizer,
            state_dim: s,
            action_dim: data.action_dim,
        }
    }

    /// Every reward times `factor` (CORL's reward normalisation for IQL on the hopper data).
    pub fn scale_rewards(&mut self, factor: f32) {
        self.rewards.iter_mut().for_each(|r| *r *= factor);
    }

    pub fn normalizer(&self) -> &StateNormalizer {
        &self.normalizer
    }

    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// Normalised states of every transition `[N, S]`.
    pub fn states(&self) -> &[f32] {
        &self.states
    }

    /// `batch` transitions drawn uniformly with replacement.
    pub fn sample(&self, rng: &mut impl Rng, batch: usize) -> TransitionBatch {
        let picks: Vec<usize> = (0..batch)
            .map(|_| rng.random_range(0..self.len()))
            .collect();
        self.batch(&picks)
    }

    /// The transitions at `indices`, in that order.
    pub fn batch(&self, indices: &[usize]) -> TransitionBatch {
        let (s, a) = (self.state_dim, self.action_dim);
        let rows = |v: &[f32], w: usize| -> Vec<f32> {
            indices
                .iter()
                .flat_map(|&i| v[i * w..(i + 1) * w].iter().copied())
                .collect()
        };
        TransitionBatch {
            batch: indices.len(),
            state_dim: s,
            action_dim: a,
            states: rows(&self.states, s),
            actions: rows(&self.actions, a),
            rewards: rows(&self.rewards, 1),
            next_states: rows(&self.next_states, s),
            dones: rows(&self.dones, 1),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dones_are_terminals_and_in_delayed_data_time_limits_too() {
        let mut data = Transitions::new(1, 1);
        for t in 0..4 {
            data.observations.push(t as f32);
            data.next_observations.push(t as f32 + 1.0);
            data.actions.push(0.0);
            data.rewards.push(t as f32);
            data.terminals.push(t == 3);
            data.timeouts.push(t == 1);
            data.goal_switches.push(false);
        }
        let dense = TransitionSampler::new(&data, false);
        assert_eq!(dense.batch(&[0, 1, 2, 3]).dones, vec![0.0, 0.0, 0.0, 1.0]);
        let delayed = TransitionSampler::new(&data, true);
        let b = delayed.batch(&[1, 3]);
        assert_eq!(b.dones, vec![1.0, 1.0]);
        assert_eq!(b.rewards, vec![1.0, 3.0]);
        // Next states go through the same normalisation as states: s′ of step 1 is s of 2.
        assert_eq!(delayed.batch(&[1]).next_states, delayed.batch(&[2]).states);
    }
}
