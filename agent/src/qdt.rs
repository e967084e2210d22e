//! Q-learning Decision Transformer (Yamagata et al. 2023): returns-to-go relabelled with a CQL
//! value, then DT on the relabelled windows
//! ([`crate::WindowSampler::with_relabelled_returns`]).

use std::ops::Range;

use burn::tensor::{Device, Tensor, TensorData};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::critic::TwinCritic;
use crate::tanh_gaussian::TanhGaussianActor;

/// States per batched pass when estimating values (bounds the pass's memory).
const VALUE_CHUNK: usize = 4096;

/// V(s) = mean over `samples` actions a ~ π(s) of min(Q1, Q2)(s, a), for every row of the
/// normalised `states` `[N, S]`; the noise comes from `seed`.
pub fn state_values(
    actor: &TanhGaussianActor,
    critic: &TwinCritic,
    states: &[f32],
    state_dim: usize,
    samples: usize,
    seed: u64,
    device: &Device,
) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut values = Vec::with_capacity(states.len() / state_dim);
    for chunk in states.chunks(VALUE_CHUNK * state_dim) {
        let n = chunk.len() / state_dim;
        let s = Tensor::<2>::from_data(TensorData::new(chunk.to_vec(), [n, state_dim]), device);
        let (mean, log_std) = actor.distribution(s.clone());
        let a = mean.dims()[1];
        let noise: Vec<f32> = (0..n * samples * a)
            .map(|_| rng.sample(StandardNormal))
            .collect();
        let noise = Tensor::<2>::from_data(TensorData::new(noise, [n * samples, a]), device);
        let (actions, _) = actor.sample_repeated(mean, log_std, noise, samples);
        let repeated = s
            .unsqueeze_dim::<3>(1)
            .repeat_dim(1, samples)
            .reshape([n * samples, state_dim]);
        let q = critic
            .min_q(repeated, actions)
            .reshape([n, samples])
            .mean_dim(1)
            .into_data()
            .try_to_vec::<f32>()
            .expect("f32 values");
        values.extend(q);
    }
    values
}

/// QDT's relabelling, backwards through each trajectory: the last step keeps its reward and
/// rtg_t = r_t + max(rtg_{t+1}, V(s_{t+1})), with `values[t + 1]` the value of the state that
/// follows step t. By induction never below the true return-to-go.
pub fn relabel_returns(rewards: &[f32], trajectories: &[Range<usize>], values: &[f32]) -> Vec<f32> {
    assert_eq!(rewards.len(), values.len(), "one value per transition");
    let mut rtg = vec![0.0f32; rewards.len()];
    for range in trajectories {
        let last = range.end - 1;
        rtg[last] = rewards[last];
        for t in (range.start..last).rev() {
            rtg[t] = rewards[t] + rtg[t + 1].max(values[t + 1]);
        }
    }
    rtg
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn relabelling_matches_a_hand_computation_and_never_lowers_a_return() {
        // Two trajectories: rewards 1, 0, 2 | 0, 0, 5, 1.
        let rewards = [1.0, 0.0, 2.0, 0.0, 0.0, 5.0, 1.0];
        let values = [9.0, 4.0, 1.0, 3.0, 10.0, 0.5, 7.0];
        let rtg = relabel_returns(&rewards, &[0..3, 3..7], &values);
        // Trajectory 1: rtg2 = 2; rtg1 = 0 + max(2, V(s2) = 1) = 2; rtg0 = 1 + max(2, 4) = 5.
        // Trajectory 2: rtg6 = 1; rtg5 = 5 + max(1, 7) = 12; rtg4 = 0 + max(12, 0.5) = 12;
        // rtg3 = 0 + max(12, 10) = 12.
        assert_eq!(rtg, vec![5.0, 2.0, 2.0, 12.0, 12.0, 12.0, 1.0]);
        let true_rtg = [3.0, 2.0, 2.0, 6.0, 6.0, 6.0, 1.0];
        assert!(rtg.iter().zip(true_rtg).all(|(r, t)| *r >= t));
        // A trajectory's first state is never bootstrapped from (nothing precedes it there).
        let mut other = values;
        other[3] = 1e6;
        assert_eq!(relabel_returns(&rewards, &[0..3, 3..7], &other), rtg);
    }
}
