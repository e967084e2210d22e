//! Collection of locomotion datasets from cached ARS behaviour policies.

use std::path::{Path, PathBuf};

use qtbench_envs::{make, Env, EnvError};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use super::ars::{evaluate, train_ars, ArsConfig, ArsProgress, ArsRun};
use super::levels::{Level, LocomotionDatasetId};
use super::policy::LinearPolicy;
use crate::format::{write_atomic, DatasetError, ReferenceScores, Transitions};
use crate::ids::CollectError;
use crate::rollouts::{random_policy_return, REFERENCE_EPISODES, REFERENCE_SEED};

/// Fraction of the way from the zero policy's return to the final return that makes "medium".
pub const MEDIUM_FRACTION: f64 = 0.4;

/// Everything that determines a locomotion dataset's bytes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LocomotionCollectConfig {
    pub level: Level,
    pub transitions: usize,
    /// Standard deviation of Gaussian noise added to the policy's actions (then clipped).
    pub action_noise: f32,
    pub seed: u64,
    /// The behaviour policies' training run.
    pub ars: ArsConfig,
    pub medium_fraction: f64,
}

impl LocomotionCollectConfig {
    pub fn new(id: &LocomotionDatasetId, seed: u64) -> Self {
        Self {
            level: id.level,
            transitions: id.level.default_transitions(),
            action_noise: id.level.default_action_noise(),
            seed,
            ars: ArsConfig::for_env(&id.base_env_id),
            medium_fraction: MEDIUM_FRACTION,
        }
    }
}

/// A trained ARS run with the reference scores its expert defines.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BehaviourPolicies {
    pub run: ArsRun,
    /// Random: uniform actions; expert: the final ARS policy without noise.
    pub reference: ReferenceScores,
    /// [`policy_fingerprint`] of what produced the run; a cache entry under another one (or
    /// none, from before fingerprints) is retrained.
    #[serde(default)]
    pub fingerprint: String,
}

/// What a cached ARS run depends on beyond its config: the crate version, the generator's
/// version and every body and physics parameter of the task (their exact `Debug` text).
pub fn policy_fingerprint(env_id: &str) -> String {
    let task = qtbench_envs::locomotion::task(env_id)
        .map_or_else(|| format!("unknown task {env_id}"), |t| format!("{t:?}"));
    let generator = crate::format::LOCOMOTION_GENERATOR;
    let version = crate::format::generator_version(generator).unwrap_or(0);
    crate::format::sha256_hex(
        format!(
            "qtbench-datasets {}; {generator} v{version}; {task}",
            env!("CARGO_PKG_VERSION")
        )
        .as_bytes(),
    )
}

impl BehaviourPolicies {
    /// Index of the medium checkpoint (see [`Level::Medium`]).
    pub fn medium_index(&self, fraction: f64) -> usize {
        let checkpoints = &self.run.checkpoints;
        let (start, end) = (checkpoints[0].eval_return, self.run.last().eval_return);
        let target = start + fraction * (end - start);
        checkpoints
            .iter()
            .position(|c| c.eval_return >= target)
            .unwrap_or(checkpoints.len() - 1)
    }

    pub fn expert(&self) -> &LinearPolicy {
        &self.run.last().policy
    }
}

/// The policy cache `collect` and [`crate::reference_scores`] use unless told otherwise.
pub const DEFAULT_POLICY_CACHE: &str = "data/policies";

/// Where a run's policies are cached: `<dir>/<env>/ars-seed<seed>.json`.
pub fn cache_path(dir: &Path, env_id: &str, config: &ArsConfig) -> PathBuf {
    dir.join(env_id)
        .join(format!("ars-seed{}.json", config.seed))
}

/// The behaviour policies of an env: read from the cache when it holds a run with exactly this
/// configuration, otherwise trained (and cached) — minutes per body.
pub fn behaviour_policies(
    env_id: &str,
    config: &ArsConfig,
    cache_dir: Option<&Path>,
    threads: usize,
    progress: &mut dyn FnMut(&ArsProgress),
) -> Result<BehaviourPolicies, CollectError> {
    let path = cache_dir.map(|d| cache_path(d, env_id, config));
    let fingerprint = policy_fingerprint(env_id);
    if let Some(path) = &path {
        if let Ok(text) = std::fs::read_to_string(path) {
            match serde_json::from_str::<BehaviourPolicies>(&text) {
                Ok(cached)
                    if cached.run.config == *config
                        && cached.run.env_id == env_id
                        && cached.fingerprint == fingerprint =>
                {
                    return Ok(cached)
                }
                // Another configuration, other physics, or a damaged file: retrain, replace.
                _ => {}
            }
        }
    }
    let run = train_ars(env_id, config, threads, None, None, progress)?;
    let mut env = make(env_id)?;
    let expert = evaluate(
        env.as_mut(),
        &run.last().policy,
        REFERENCE_EPISODES,
        REFERENCE_SEED,
    )?;
    let random = random_policy_return(env.as_mut(), REFERENCE_EPISODES, REFERENCE_SEED)?;
    let policies = BehaviourPolicies {
        run,
        reference: ReferenceScores {
            random,
            expert,
            episodes: REFERENCE_EPISODES,
            seed: REFERENCE_SEED,
        },
        fingerprint,
    };
    if let Some(path) = &path {
        let parent = path.parent().expect("cache path has a parent");
        std::fs::create_dir_all(parent).map_err(|source| DatasetError::Io {
            path: parent.to_path_buf(),
            source,
        })?;
        let json = serde_json::to_string(&policies).expect("policies serialise");
        write_atomic(path, json.as_bytes())?;
    }
    Ok(policies)
}

/// Appends episodes of `policy` (reset from seeds `seed, seed + 1, …`) until `data` holds
/// `target` transitions; the last transition is marked as a timeout (end of data).
fn run_until(
    env: &mut dyn Env,
    data: &mut Transitions,
    target: usize,
    seed: u64,
    policy: &mut dyn FnMut(&[f32]) -> Vec<f32>,
    progress: &mut dyn FnMut(usize),
) -> Result<(), EnvError> {
    let mut episode = 0u64;
    while data.len() < target {
        let mut obs = env.reset(Some(seed + episode));
        episode += 1;
        loop {
            let action = policy(&obs);
            let step = env.step(&action)?;
            data.observations.extend_from_slice(&obs);
            data.actions.extend_from_slice(&action);
            data.rewards.push(step.reward);
            data.next_observations.extend_from_slice(&step.observation);
            data.terminals.push(step.terminated);
            let end = data.len() == target;
            data.timeouts
                .push(step.truncated || (end && !step.terminated));
            data.goal_switches.push(false);
            if data.len().is_multiple_of(10_000) || end {
                progress(data.len());
            }
            if step.terminated || step.truncated || end {
                break;
            }
            obs = step.observation;
        }
    }
    Ok(())
}

/// A policy with clipped Gaussian action noise from its own stream.
fn noisy(policy: &LinearPolicy, sigma: f32, seed: u64) -> impl FnMut(&[f32]) -> Vec<f32> + '_ {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let normal = Normal::new(0.0f32, sigma.max(0.0)).expect("valid sigma");
    move |obs: &[f32]| {
        let mut a = policy.act(obs);
        if sigma > 0.0 {
            for x in &mut a {
                *x = (*x + normal.sample(&mut rng)).clamp(-1.0, 1.0);
            }
        }
        a
    }
}

/// Collects the dense-reward data of a locomotion dataset (relabelling is the caller's).
pub fn collect_locomotion(
    id: &LocomotionDatasetId,
    config: &LocomotionCollectConfig,
    policies: &BehaviourPolicies,
    threads: usize,
    progress: &mut dyn FnMut(usize),
) -> Result<Transitions, CollectError> {
    let mut env = make(&id.base_env_id)?;
    let mut data = Transitions::new(env.observation_dim(), env.action_space().dim());
    let n = config.transitions;
    let medium = &policies.run.checkpoints[policies.medium_index(config.medium_fraction)];
    match config.level {
        Level::Random => {
            let dim = env.action_space().dim();
            let mut rng = ChaCha8Rng::seed_from_u64(config.seed ^ 0xA11);
            let mut policy = |_: &[f32]| (0..dim).map(|_| rng.random_range(-1.0..=1.0)).collect();
            run_until(
                env.as_mut(),
                &mut data,
                n,
                config.seed,
                &mut policy,
                progress,
            )?;
        }
        Level::Medium | Level::Expert => {
            let policy = if config.level == Level::Medium {
                &medium.policy
            } else {
                policies.expert()
            };
            let mut act = noisy(policy, config.action_noise, config.seed ^ 0xA11);
            run_until(env.as_mut(), &mut data, n, config.seed, &mut act, progress)?;
        }
        Level::MediumExpert => {
            let half = n / 2;
            let mut act = noisy(&medium.policy, config.action_noise, config.seed ^ 0xA11);
            run_until(
                env.as_mut(),
                &mut data,
                half,
                config.seed,
                &mut act,
                progress,
            )?;
            let mut act = noisy(policies.expert(), config.action_noise, config.seed ^ 0xE11);
            let seed = config.seed + 1_000_000;
            run_until(env.as_mut(), &mut data, n, seed, &mut act, progress)?;
        }
        Level::MediumReplay => {
            // Replay the (deterministic) ARS run up to the medium checkpoint, keeping every
            // k-th rollout so that the whole history fits the cap.
            let keep_every = (medium.env_steps as usize).div_ceil(n).max(1);
            let mut index = 0usize;
            let mut keep = |rollout: &Transitions| {
                if index.is_multiple_of(keep_every) && data.len() < n {
                    append_truncated(&mut data, rollout, n);
                    progress(data.len());
                }
                index += 1;
            };
            let replay = train_ars(
                &id.base_env_id,
                &policies.run.config,
                threads,
                Some(medium.iteration),
                Some(&mut keep),
                &mut |_| {},
            )?;
            // The replay must retrace the cached run exactly, or the data would be another
            // run's history than the medium policy it claims to lead to.
            let end = replay.last();
            if end.iteration != medium.iteration || end.policy != medium.policy {
                return Err(CollectError::ReplayDiverged {
                    env: id.base_env_id.clone(),
                    iteration: medium.iteration,
                });
            }
        }
    }
    Ok(data)
}

/// Appends `rollout`, cut so that `data` holds at most `cap` transitions (a cut marks a timeout).
fn append_truncated(data: &mut Transitions, rollout: &Transitions, cap: usize) {
    let take = rollout.len().min(cap - data.len());
    let (o, a) = (rollout.observation_dim, rollout.action_dim);
    data.observations
        .extend_from_slice(&rollout.observations[..take * o]);
    data.actions.extend_from_slice(&rollout.actions[..take * a]);
    data.rewards.extend_from_slice(&rollout.rewards[..take]);
    data.next_observations
        .extend_from_slice(&rollout.next_observations[..take * o]);
    data.terminals.extend_from_slice(&rollout.terminals[..take]);
    data.timeouts.extend_from_slice(&rollout.timeouts[..take]);
    data.goal_switches
        .extend_from_slice(&rollout.goal_switches[..take]);
    if take > 0 && !data.terminals[data.len() - 1] {
        *data.timeouts.last_mut().expect("non-empty") = true;
    }
}
