//! Whole episodes under a policy and the random policy's mean return: what the reference scores
//! and the body collectors both measure.

use qtbench_envs::{Env, EnvError};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Episodes averaged for each reference mean by default.
pub const REFERENCE_EPISODES: usize = 200;
/// Seed of the first reference episode; far from the small seeds used for evaluation.
pub const REFERENCE_SEED: u64 = 1_000_003;

/// Runs one episode from `reset(seed)` to truncation or termination; returns its return.
pub fn run_episode(
    env: &mut dyn Env,
    seed: u64,
    policy: &mut dyn FnMut(&[f32]) -> Vec<f32>,
) -> Result<f64, EnvError> {
    let mut obs = env.reset(Some(seed));
    let mut total = 0.0f64;
    loop {
        let step = env.step(&policy(&obs))?;
        total += step.reward as f64;
        if step.terminated || step.truncated {
            return Ok(total);
        }
        obs = step.observation;
    }
}

/// Mean return of the uniform-random policy over `episodes` episodes seeded `seed, seed+1, …`.
pub fn random_policy_return(
    env: &mut dyn Env,
    episodes: usize,
    seed: u64,
) -> Result<f64, EnvError> {
    let space = env.action_space();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut policy = |_: &[f32]| -> Vec<f32> {
        (0..space.dim())
            .map(|i| rng.random_range(space.low[i]..=space.high[i]))
            .collect()
    };
    mean_return(env, episodes, seed, &mut policy)
}

fn mean_return(
    env: &mut dyn Env,
    episodes: usize,
    seed: u64,
    policy: &mut dyn FnMut(&[f32]) -> Vec<f32>,
) -> Result<f64, EnvError> {
    let mut sum = 0.0;
    for i in 0..episodes {
        sum += run_episode(env, seed + i as u64, policy)?;
    }
    Ok(sum / episodes.max(1) as f64)
}
