//! Evaluation rollouts: all episodes and all candidate returns-to-go advance together, so
//! every environment step costs one batched policy pass and one batched critic pass.

use burn::tensor::{Bool, Device, Int, Tensor, TensorData};
use qtbench_datasets::ReferenceScores;
use qtbench_envs::{make, Env, EnvError};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::data::sampler::StateNormalizer;
use crate::eval::selection::Selection;
use crate::nets::critic::TwinCritic;
use crate::nets::ctp::Ctp;
use crate::nets::deterministic_actor::StatePolicy;

/// The evaluation protocol, identical for every method.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalConfig {
    pub env_id: String,
    pub episodes: usize,
    /// Episode e starts from `reset(seed + e)`.
    pub seed: u64,
    pub context: usize,
    pub max_timestep: usize,
    /// Candidate initial returns-to-go (unscaled).
    pub rtg_targets: Vec<f32>,
    pub rtg_scale: f32,
    pub selection: Selection,
    /// Do not decrement the RTG by rewards (delayed-reward tasks).
    pub delayed_reward: bool,
}

/// Returns and normalised scores of one evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalResult {
    pub returns: Vec<f64>,
    pub normalized: Vec<f64>,
    pub mean_return: f64,
    pub mean_normalized: f64,
    /// Standard error of the normalised mean over episodes.
    pub stderr_normalized: f64,
    pub episode_lengths: Vec<usize>,
    /// How many steps (over all episodes) each candidate RTG's action was executed, in the
    /// order of the candidates (one entry when no critic chooses).
    #[serde(default)]
    pub chosen_candidates: Vec<usize>,
}

impl EvalResult {
    /// The result of episodes with these returns and lengths.
    pub fn from_episodes(
        returns: Vec<f64>,
        lengths: Vec<usize>,
        reference: &ReferenceScores,
        chosen_candidates: Vec<usize>,
    ) -> Self {
        let normalized: Vec<f64> = returns.iter().map(|&r| reference.normalize(r)).collect();
        let (mean_normalized, stderr_normalized) = mean_stderr(&normalized);
        Self {
            mean_return: mean_stderr(&returns).0,
            returns,
            normalized,
            mean_normalized,
            stderr_normalized,
            episode_lengths: lengths,
            chosen_candidates,
        }
    }
}

/// Mean and standard error of a sample.
pub fn mean_stderr(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    if values.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let mean = values.iter().sum::<f64>() / n;
    if values.len() < 2 {
        return (mean, 0.0);
    }
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, (var / n).sqrt())
}

/// Environments and their first observations.
type Episodes = (Vec<Box<dyn Env>>, Vec<Vec<f32>>);

/// The protocol's episodes: `config.episodes` environments of `config.env_id`, episode e reset
/// from seed `config.seed + e`, with their first observations.
fn start_episodes(config: &EvalConfig) -> Result<Episodes, EnvError> {
    let mut envs = (0..config.episodes)
        .map(|_| make(&config.env_id))
        .collect::<Result<Vec<_>, _>>()?;
    let first = envs
        .iter_mut()
        .enumerate()
        .map(|(e, env)| env.reset(Some(config.seed + e as u64)))
        .collect();
    Ok((envs, first))
}

/// Runs `config.episodes` episodes of `policy` in `config.env_id`. With `critic`, each step
/// the policy proposes one action per candidate RTG and the critic's min-Q picks one; without,
/// the first candidate is followed.
pub fn evaluate(
    policy: &Ctp,
    critic: Option<&TwinCritic>,
    normalizer: &StateNormalizer,
    reference: &ReferenceScores,
    config: &EvalConfig,
    device: &Device,
    mut on_step: impl FnMut(usize, &[Vec<f32>]),
) -> Result<EvalResult, EnvError> {
    let e_count = config.episodes;
    let m = if critic.is_some() {
        config.rtg_targets.len()
    } else {
        1
    };
    let k = config.context;
    let (mut envs, first) = start_episodes(config)?;
    let s = envs[0].observation_dim();
    let a = envs[0].action_space().dim();
    let horizon = envs[0].max_episode_steps();
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed ^ 0xe7a1);

    // Per-episode histories (normalised states, executed actions), per-row RTGs.
    let mut states: Vec<Vec<f32>> = vec![Vec::new(); e_count];
    let mut actions: Vec<Vec<f32>> = vec![Vec::new(); e_count];
    let mut rtg: Vec<Vec<f32>> = vec![Vec::new(); e_count * m];
    let mut raw_obs: Vec<Vec<f32>> = Vec::with_capacity(e_count);
    for (e, obs) in first.into_iter().enumerate() {
        let mut norm = vec![0.0; s];
        normalizer.normalize_into(&obs, &mut norm);
        states[e].extend(norm);
        raw_obs.push(obs);
        for c in 0..m {
            rtg[e * m + c].push(config.rtg_targets[c] / config.rtg_scale);
        }
    }
    let mut returns = vec![0.0f64; e_count];
    let mut lengths = vec![0usize; e_count];
    let mut active = vec![true; e_count];
    let mut chosen_candidates = vec![0usize; m];

    for t in 0..horizon {
        if !active.iter().any(|&x| x) {
            break;
        }
        // Only running episodes take rows: finished ones (early terminations) cost nothing.
        let running: Vec<usize> = (0..e_count).filter(|&e| active[e]).collect();
        let rows = running.len() * m;
        // Window of the last min(t+1, K) steps, left-padded; the current action is zero.
        let len = (t + 1).min(k);
        let pad = k - len;
        let first = t + 1 - len;
        let mut w_states = vec![0.0f32; rows * k * s];
        let mut w_actions = vec![0.0f32; rows * k * a];
        let mut w_rtg = vec![0.0f32; rows * k];
        let mut w_time = vec![0i64; rows * k];
        let mut w_pad = vec![true; rows * k];
        for (r, &e) in running.iter().enumerate() {
            for c in 0..m {
                let row = r * m + c;
                for j in 0..len {
                    let step = first + j;
                    let pos = row * k + pad + j;
                    w_states[pos * s..(pos + 1) * s]
                        .copy_from_slice(&states[e][step * s..(step + 1) * s]);
                    if step < t {
                        w_actions[pos * a..(pos + 1) * a]
                            .copy_from_slice(&actions[e][step * a..(step + 1) * a]);
                    }
                    w_rtg[pos] = rtg[e * m + c][step];
                    w_time[pos] = step.min(config.max_timestep - 1) as i64;
                    w_pad[pos] = false;
                }
            }
        }
        let last = policy.act(
            Tensor::from_data(TensorData::new(w_rtg, [rows, k, 1]), device),
            Tensor::from_data(TensorData::new(w_states, [rows, k, s]), device),
            Tensor::from_data(TensorData::new(w_actions, [rows, k, a]), device),
            Tensor::<2, Int>::from_data(TensorData::new(w_time, [rows, k]), device),
            Tensor::<2, Bool>::from_data(TensorData::new(w_pad, [rows, k]), device),
        );
        let proposals = last
            .clone()
            .into_data()
            .try_to_vec::<f32>()
            .expect("f32 actions");
        // The chosen candidate of each running episode.
        let chosen: Vec<usize> = match critic {
            Some(critic) if m > 1 => {
                let mut current = Vec::with_capacity(rows * s);
                for &e in &running {
                    for _ in 0..m {
                        current.extend_from_slice(&states[e][t * s..(t + 1) * s]);
                    }
                }
                let q = critic
                    .min_q(
                        Tensor::from_data(TensorData::new(current, [rows, s]), device),
                        last,
                    )
                    .into_data()
                    .try_to_vec::<f32>()
                    .expect("f32 values");
                (0..running.len())
                    .map(|r| select(&q[r * m..(r + 1) * m], config.selection, &mut rng))
                    .collect()
            }
            _ => vec![0; running.len()],
        };

        for &c in &chosen {
            chosen_candidates[c] += 1;
        }
        let mut executed = Vec::with_capacity(e_count);
        let mut next_running = 0;
        for e in 0..e_count {
            // A finished episode repeats its last action in its (never read) history.
            let action = if active[e] {
                let row = next_running * m + chosen[next_running];
                next_running += 1;
                proposals[row * a..(row + 1) * a].to_vec()
            } else {
                actions[e][(t - 1) * a..t * a].to_vec()
            };
            if active[e] {
                let step = envs[e].step(&action)?;
                returns[e] += step.reward as f64;
                lengths[e] += 1;
                if step.terminated || step.truncated {
                    active[e] = false;
                }
                raw_obs[e] = step.observation;
                for c in 0..m {
                    let prev = rtg[e * m + c][t];
                    let next = if config.delayed_reward {
                        prev
                    } else {
                        prev - step.reward / config.rtg_scale
                    };
                    rtg[e * m + c].push(next);
                }
            } else {
                for c in 0..m {
                    let prev = rtg[e * m + c][t];
                    rtg[e * m + c].push(prev);
                }
            }
            actions[e].extend_from_slice(&action);
            let mut norm = vec![0.0; s];
            normalizer.normalize_into(&raw_obs[e], &mut norm);
            states[e].extend(norm);
            executed.push(raw_obs[e].clone());
        }
        on_step(t, &executed);
    }

    Ok(EvalResult::from_episodes(
        returns,
        lengths,
        reference,
        chosen_candidates,
    ))
}

/// Runs `config.episodes` episodes of a Markovian `actor` (CQL, TD3+BC) in `config.env_id`
/// under the same protocol as [`evaluate`] (the same reset seeds, horizon and normalisation),
/// acting with its evaluation action ([`StatePolicy::act`]). `config`'s context and RTG fields are
/// not used.
pub fn evaluate_actor(
    actor: &impl StatePolicy,
    normalizer: &StateNormalizer,
    reference: &ReferenceScores,
    config: &EvalConfig,
    device: &Device,
    mut on_step: impl FnMut(usize, &[Vec<f32>]),
) -> Result<EvalResult, EnvError> {
    let e_count = config.episodes;
    let (mut envs, mut observations) = start_episodes(config)?;
    let s = envs[0].observation_dim();
    let a = envs[0].action_space().dim();
    let horizon = envs[0].max_episode_steps();
    let mut returns = vec![0.0f64; e_count];
    let mut lengths = vec![0usize; e_count];
    let mut active = vec![true; e_count];
    for t in 0..horizon {
        let running: Vec<usize> = (0..e_count).filter(|&e| active[e]).collect();
        if running.is_empty() {
            break;
        }
        let mut states = vec![0.0f32; running.len() * s];
        for (r, &e) in running.iter().enumerate() {
            normalizer.normalize_into(&observations[e], &mut states[r * s..(r + 1) * s]);
        }
        let actions = actor
            .act(Tensor::from_data(
                TensorData::new(states, [running.len(), s]),
                device,
            ))
            .into_data()
            .try_to_vec::<f32>()
            .expect("f32 actions");
        for (r, &e) in running.iter().enumerate() {
            let step = envs[e].step(&actions[r * a..(r + 1) * a])?;
            returns[e] += step.reward as f64;
            lengths[e] += 1;
            active[e] = !(step.terminated || step.truncated);
            observations[e] = step.observation;
        }
        on_step(t, &observations);
    }
    // One "candidate": the actor's own action.
    let steps = lengths.iter().sum();
    Ok(EvalResult::from_episodes(
        returns,
        lengths,
        reference,
        vec![steps],
    ))
}

fn select(q: &[f32], selection: Selection, rng: &mut impl Rng) -> usize {
    match selection {
        Selection::Argmax => {
            q.iter()
                .enumerate()
                .fold((0, f32::NEG_INFINITY), |best, (i, &v)| {
                    if v > best.1 {
                        (i, v)
                    } else {
                        best
                    }
                })
                .0
        }
        Selection::Softmax => {
            let max = q.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
            // exp(q − max) stays finite at any Q scale; a NaN Q (a diverged critic) weighs 0.
            let weights: Vec<f64> = q
                .iter()
                .map(|&v| ((v - max) as f64).exp())
                .map(|w| if w.is_nan() { 0.0 } else { w })
                .collect();
            let total: f64 = weights.iter().sum();
            let mut x = rng.random::<f64>() * total;
            for (i, w) in weights.iter().enumerate() {
                x -= w;
                if x <= 0.0 {
                    return i;
                }
            }
            q.len() - 1
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn argmax_takes_the_highest_q_and_softmax_samples_in_proportion_to_exp_q() {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        assert_eq!(
            select(&[0.5, 2.0, -1.0, 1.9], Selection::Argmax, &mut rng),
            1
        );
        assert_eq!(select(&[-3.0, -2.0, -5.0], Selection::Argmax, &mut rng), 1);
        // Ties go to the first candidate (the first RTG target), as torch.argmax does.
        assert_eq!(select(&[1.0, 2.0, 2.0], Selection::Argmax, &mut rng), 1);
        // exp(q − max) weights: ln 3 apart, so the second is picked 3 times as often, at small
        // Q and at the hundreds critics reach (where exp(q) alone overflows), and a NaN
        // candidate never.
        for offset in [0.0, 800.0] {
            let q = [offset, offset + 3.0f32.ln(), f32::NEG_INFINITY, f32::NAN];
            let mut counts = [0usize; 4];
            for _ in 0..20_000 {
                counts[select(&q, Selection::Softmax, &mut rng)] += 1;
            }
            assert_eq!(counts[2] + counts[3], 0, "offset {offset}: {counts:?}");
            let ratio = counts[1] as f64 / counts[0] as f64;
            assert!((ratio - 3.0).abs() < 0.2, "offset {offset}: {counts:?}");
        }
    }
}
