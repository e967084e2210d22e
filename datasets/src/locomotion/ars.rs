//! Augmented Random Search (Mania, Guy & Recht 2018), version V2-t: linear policies on
//! observations normalised by running statistics, updates from the top-b of N antithetic
//! directions scaled by the standard deviation of their returns.
//!
//! Runs are deterministic for a seed whatever the thread count: directions are drawn on one
//! stream, every rollout resets from its own seed, and results are merged in direction order.

use std::time::Instant;

use qtbench_envs::{make, Env, EnvError};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use super::policy::{LinearPolicy, RunningStat};
use crate::format::Transitions;

/// Smallest observation standard deviation used for normalisation.
const STD_FLOOR: f64 = 1e-2;

/// Every hyper-parameter of an ARS run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArsConfig {
    /// α, the step size.
    pub step_size: f32,
    /// N, antithetic directions per iteration.
    pub directions: usize,
    /// b, the best directions (by max(r+, r−)) used in the update.
    pub top_directions: usize,
    /// ν, the exploration noise on the weights.
    pub exploration_noise: f32,
    pub iterations: usize,
    /// Train on `reward − healthy bonus` (the paper does so for hopper and walker: the bonus
    /// otherwise rewards standing still).
    pub subtract_survival_bonus: bool,
    /// Evaluate (and checkpoint) the central policy every this many iterations.
    pub eval_every: usize,
    pub eval_episodes: usize,
    pub seed: u64,
}

impl ArsConfig {
    /// Defaults per body. Hopper and walker2d use the paper's walker2d values (Table 9, V2-t:
    /// α 0.025, ν 0.01, N 40, b 30; with the hopper's own values, α 0.01, ν 0.025, N 8, b 4,
    /// our hopper-like body learned nothing in 300 iterations); the cheetah uses N 8, b 4
    /// instead of 32 / 4 (four times cheaper, and it learns steadily). Iterations are sized
    /// so that a run takes minutes on two cores.
    pub fn for_env(env_id: &str) -> Self {
        let legged = Self {
            step_size: 0.025,
            directions: 40,
            top_directions: 30,
            exploration_noise: 0.01,
            iterations: 200,
            subtract_survival_bonus: true,
            eval_every: 10,
            eval_episodes: 5,
            seed: 0,
        };
        if env_id.starts_with("walker2d") {
            Self {
                iterations: 300,
                ..legged
            }
        } else if env_id.starts_with("halfcheetah") {
            Self {
                step_size: 0.02,
                directions: 8,
                top_directions: 4,
                exploration_noise: 0.03,
                iterations: 300,
                subtract_survival_bonus: false,
                ..legged
            }
        } else {
            legged
        }
    }
}

/// The central policy at an evaluation point.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArsCheckpoint {
    pub iteration: usize,
    /// Env steps spent on training rollouts so far.
    pub env_steps: u64,
    /// Mean undiscounted (true) return of the central policy over `eval_episodes`.
    pub eval_return: f64,
    pub policy: LinearPolicy,
}

/// A finished run: checkpoints from iteration 0 (the zero policy) to the last.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArsRun {
    pub env_id: String,
    pub config: ArsConfig,
    pub checkpoints: Vec<ArsCheckpoint>,
    pub env_steps: u64,
    pub seconds: f64,
}

impl ArsRun {
    pub fn last(&self) -> &ArsCheckpoint {
        self.checkpoints.last().expect("a run has checkpoint 0")
    }
}

/// What the progress callback sees after each iteration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArsProgress {
    pub iteration: usize,
    pub env_steps: u64,
    /// Mean true return of this iteration's perturbed rollouts.
    pub rollout_return: f64,
    pub last_eval_return: f64,
}

/// One episode of a policy.
struct Rollout {
    /// Return the update uses (true return, minus the survival bonus if configured).
    training_return: f64,
    steps: u64,
    states: RunningStat,
    transitions: Option<Transitions>,
}

fn rollout_seed(seed: u64, iteration: usize, index: usize) -> u64 {
    // splitmix64 of a unique counter: independent reset streams for every rollout.
    let mut z = seed
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add(((iteration as u64) << 24) | index as u64);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn run_episode(
    env: &mut dyn Env,
    policy: &LinearPolicy,
    seed: u64,
    bonus: f64,
    record: bool,
) -> Result<Rollout, EnvError> {
    let mut obs = env.reset(Some(seed));
    let mut states = RunningStat::new(obs.len());
    let mut transitions = record.then(|| Transitions::new(obs.len(), env.action_space().dim()));
    let (mut total, mut steps) = (0.0f64, 0u64);
    loop {
        states.push(&obs);
        let action = policy.act(&obs);
        let step = env.step(&action)?;
        total += f64::from(step.reward) - bonus;
        steps += 1;
        if let Some(t) = transitions.as_mut() {
            t.observations.extend_from_slice(&obs);
            t.actions.extend_from_slice(&action);
            t.rewards.push(step.reward);
            t.next_observations.extend_from_slice(&step.observation);
            t.terminals.push(step.terminated);
            t.timeouts.push(step.truncated);
            t.goal_switches.push(false);
        }
        if step.terminated || step.truncated {
            break;
        }
        obs = step.observation;
    }
    Ok(Rollout {
        training_return: total,
        steps,
        states,
        transitions,
    })
}

/// Healthy bonus per step of an env id, subtracted from training returns when configured.
fn survival_bonus(env_id: &str) -> f64 {
    let base = env_id.strip_suffix("-delayed").unwrap_or(env_id);
    qtbench_envs::locomotion::task(base)
        .and_then(|t| t.healthy)
        .map_or(0.0, |h| f64::from(h.reward))
}

/// Mean true return of `policy` over `episodes` episodes from seeds `seed, seed + 1, …`.
pub fn evaluate(
    env: &mut dyn Env,
    policy: &LinearPolicy,
    episodes: usize,
    seed: u64,
) -> Result<f64, EnvError> {
    let mut sum = 0.0;
    for k in 0..episodes {
        sum += run_episode(env, policy, seed + k as u64, 0.0, false)?.training_return;
    }
    Ok(sum / episodes.max(1) as f64)
}

/// Trains ARS on `env_id`.
///
/// `stop_after` ends the run after that many iterations (used to replay a run up to a level);
/// `on_rollouts` receives every training rollout's transitions in a fixed order, which costs
/// memory and is only enabled when given.
pub fn train_ars(
    env_id: &str,
    config: &ArsConfig,
    threads: usize,
    stop_after: Option<usize>,
    mut on_rollouts: Option<&mut dyn FnMut(&Transitions)>,
    progress: &mut dyn FnMut(&ArsProgress),
) -> Result<ArsRun, EnvError> {
    assert!(config.top_directions >= 1 && config.top_directions <= config.directions);
    let started = Instant::now();
    let threads = threads.clamp(1, 2 * config.directions);
    let mut envs: Vec<Box<dyn Env>> = (0..threads)
        .map(|_| make(env_id))
        .collect::<Result<_, _>>()?;
    let mut eval_env = make(env_id)?;
    let obs_dim = envs[0].observation_dim();
    let act_dim = envs[0].action_space().dim();
    let bonus = if config.subtract_survival_bonus {
        survival_bonus(env_id)
    } else {
        0.0
    };
    let eval_seed = rollout_seed(config.seed ^ 0xE7A1, 0, 0);
    let mut policy = LinearPolicy::zeros(obs_dim, act_dim);
    let mut stats = RunningStat::new(obs_dim);
    let mut direction_rng = ChaCha8Rng::seed_from_u64(config.seed);
    let mut env_steps = 0u64;
    let mut checkpoints = vec![ArsCheckpoint {
        iteration: 0,
        env_steps: 0,
        eval_return: evaluate(eval_env.as_mut(), &policy, config.eval_episodes, eval_seed)?,
        policy: policy.clone(),
    }];
    let iterations = stop_after
        .unwrap_or(config.iterations)
        .min(config.iterations);
    let record = on_rollouts.is_some();
    for iteration in 1..=iterations {
        let n = policy.weights.len();
        let deltas: Vec<Vec<f32>> = (0..config.directions)
            .map(|_| {
                (0..n)
                    .map(|_| StandardNormal.sample(&mut direction_rng))
                    .collect()
            })
            .collect();
        // Rollout 2k is θ + νδ_k, rollout 2k + 1 is θ − νδ_k.
        let candidates: Vec<LinearPolicy> = deltas
            .iter()
            .flat_map(|delta| {
                [1.0f32, -1.0].map(|sign| {
                    policy.with_weights(
                        policy
                            .weights
                            .iter()
                            .zip(delta)
                            .map(|(w, d)| w + sign * config.exploration_noise * d)
                            .collect(),
                    )
                })
            })
            .collect();
        let mut results: Vec<Option<Result<Rollout, EnvError>>> =
            (0..candidates.len()).map(|_| None).collect();
        std::thread::scope(|scope| {
            let chunk = candidates.len().div_ceil(threads);
            for (w, (env, slots)) in envs.iter_mut().zip(results.chunks_mut(chunk)).enumerate() {
                let first = w * chunk;
                let cands = &candidates[first..first + slots.len()];
                scope.spawn(move || {
                    for (j, (cand, slot)) in cands.iter().zip(slots).enumerate() {
                        let seed = rollout_seed(config.seed, iteration, first + j);
                        *slot = Some(run_episode(env.as_mut(), cand, seed, bonus, record));
                    }
                });
            }
        });
        let rollouts: Vec<Rollout> = results
            .into_iter()
            .map(|r| r.expect("every rollout ran"))
            .collect::<Result<_, _>>()?;
        let returns: Vec<f64> = rollouts.iter().map(|r| r.training_return).collect();
        // Top-b directions by max(r+, r−); ties keep direction order.
        let mut order: Vec<usize> = (0..config.directions).collect();
        order.sort_by(|&a, &b| {
            let ka = returns[2 * a].max(returns[2 * a + 1]);
            let kb = returns[2 * b].max(returns[2 * b + 1]);
            kb.total_cmp(&ka)
        });
        let top = &order[..config.top_directions];
        let used: Vec<f64> = top
            .iter()
            .flat_map(|&k| [returns[2 * k], returns[2 * k + 1]])
            .collect();
        let mean = used.iter().sum::<f64>() / used.len() as f64;
        let sigma = (used.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / used.len() as f64)
            .sqrt()
            .max(1e-8);
        let scale = f64::from(config.step_size) / (config.top_directions as f64 * sigma);
        let mut weights = policy.weights.clone();
        for &k in top {
            let diff = returns[2 * k] - returns[2 * k + 1];
            for (w, d) in weights.iter_mut().zip(&deltas[k]) {
                *w += (scale * diff * f64::from(*d)) as f32;
            }
        }
        // V2: the normaliser learns from every state visited in this iteration.
        for r in &rollouts {
            stats.merge(&r.states);
            env_steps += r.steps;
            if let (Some(cb), Some(t)) = (on_rollouts.as_mut(), r.transitions.as_ref()) {
                cb(t);
            }
        }
        policy = LinearPolicy {
            weights,
            obs_mean: stats.mean.iter().map(|&m| m as f32).collect(),
            obs_std: stats.std(STD_FLOOR).iter().map(|&s| s as f32).collect(),
            ..policy
        };
        if iteration % config.eval_every == 0 || iteration == iterations {
            checkpoints.push(ArsCheckpoint {
                iteration,
                env_steps,
                eval_return: evaluate(eval_env.as_mut(), &policy, config.eval_episodes, eval_seed)?,
                policy: policy.clone(),
            });
        }
        // Report true returns: add the subtracted bonus back, once per step.
        let mean_steps =
            rollouts.iter().map(|r| r.steps as f64).sum::<f64>() / rollouts.len() as f64;
        let rollout_return =
            returns.iter().sum::<f64>() / returns.len() as f64 + bonus * mean_steps;
        progress(&ArsProgress {
            iteration,
            env_steps,
            rollout_return,
            last_eval_return: checkpoints.last().expect("checkpoint 0").eval_return,
        });
    }
    Ok(ArsRun {
        env_id: env_id.to_string(),
        config: config.clone(),
        checkpoints,
        env_steps,
        seconds: started.elapsed().as_secs_f64(),
    })
}
