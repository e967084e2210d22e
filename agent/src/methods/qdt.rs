//! Q-learning Decision Transformer (Yamagata et al. 2023): returns-to-go relabelled with a CQL
//! value, then DT on the relabelled windows
//! ([`crate::WindowSampler::with_relabelled_returns`]).

use std::ops::Range;

use burn::tensor::{Device, Tensor, TensorData};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::nets::critic::TwinCritic;
use crate::nets::tanh_gaussian::TanhGaussianActor;

/// States per batched pass when estimating values (bounds the pass's memory).
const VALUE_CHUNK: usize = 4096;

/// V(s) = mean over `samples` actions a ~ π(s) of ½(Q1 + Q2)(s, a), for every row of the
/// normalised `states` `[N, S]`; the noise comes from `seed`.
///
/// As the QDT authors' d3rlpy reproduction computes it: `predict_value` at 10 actions from
/// `sample_action`, which reduces d3rlpy's critic ensemble by its mean (not the min that the
/// TD target takes), with no discounting beyond the critic's own.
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
        let (q1, q2) = critic.forward(repeated, actions);
        let q = ((q1 + q2) / 2.0)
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

/// How many relabelled returns-to-go exceed the true (undiscounted) ones by more than a 0.1 %
/// tolerance, and the mean raise of those: a relabelling that raised none gives DT DT's
/// batches up to that tolerance (exactly, only where no value came within it).
pub fn raised_returns(
    rewards: &[f32],
    trajectories: &[Range<usize>],
    relabelled: &[f32],
) -> (usize, f64) {
    let (mut count, mut total) = (0usize, 0.0f64);
    for range in trajectories {
        let mut true_rtg = 0.0f64;
        for t in range.clone().rev() {
            true_rtg += rewards[t] as f64;
            let raise = relabelled[t] as f64 - true_rtg;
            if raise > 1e-3 * (1.0 + true_rtg.abs()) {
                count += 1;
                total += raise;
            }
        }
    }
    (count, if count > 0 { total / count as f64 } else { 0.0 })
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

    #[test]
    fn the_raised_count_is_the_steps_a_known_value_lifted_above_the_true_return() {
        let rewards = [1.0, 0.0, 2.0, 0.0, 0.0, 5.0, 1.0];
        let trajectories = [0..3, 3..7];
        // True returns-to-go 3, 2, 2 | 6, 6, 6, 1.
        // A value below every true return raises nothing: DT's batches.
        let low = [0.5; 7];
        let rtg = relabel_returns(&rewards, &trajectories, &low);
        assert_eq!(raised_returns(&rewards, &trajectories, &rtg), (0, 0.0));
        // V(s1) = 4 > 2 lifts step 0 (1 + 4 = 5, by 2); V(s6) = 7 > 1 lifts step 5 to 12 and,
        // through the recursion, steps 4 and 3 to 12 (by 6 each). Four of seven, mean 5.
        let known = [9.0, 4.0, 1.0, 3.0, 10.0, 0.5, 7.0];
        let rtg = relabel_returns(&rewards, &trajectories, &known);
        let (count, mean) = raised_returns(&rewards, &trajectories, &rtg);
        assert_eq!(count, 4);
        assert!((mean - (2.0 + 6.0 * 3.0) / 4.0).abs() < 1e-12, "{mean}");
    }
}
