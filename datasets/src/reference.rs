//! Reference returns (random and expert policy means) that define normalised scores, computed
//! by qtbench's own policies on its own environments, as D4RL computed `infos.py`.

use std::collections::HashMap;
use std::path::Path;
use std::sync::{Mutex, OnceLock};

use qtbench_envs::{make, make_maze2d, Env, EnvError};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::format::ReferenceScores;
use crate::ids::{CollectError, DELAYED_SUFFIX};
use crate::locomotion::collect::DEFAULT_POLICY_CACHE;
use crate::locomotion::{behaviour_policies, ArsConfig, LocomotionDatasetId};
use crate::maze2d::WaypointController;
use crate::rollouts::{random_policy_return, REFERENCE_EPISODES, REFERENCE_SEED};

/// Mean return of the planner + waypoint controller driving to the maze's fixed goal.
pub fn maze2d_expert_return(env_id: &str, episodes: usize, seed: u64) -> Result<f64, EnvError> {
    let mut env = make_maze2d(env_id)?;
    let layout = env.layout().clone();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
    let mut controller = WaypointController::new(&layout);
    let mut sum = 0.0;
    for i in 0..episodes {
        let mut obs = env.reset(Some(seed + i as u64));
        controller.set_target(&layout, [obs[0], obs[1]], layout.goal(), &mut rng);
        loop {
            let (action, _) = controller.act([obs[0], obs[1]], [obs[2], obs[3]]);
            let step = env.step(&action)?;
            sum += step.reward as f64;
            if step.truncated || step.terminated {
                break;
            }
            obs = step.observation;
        }
    }
    Ok(sum / episodes.max(1) as f64)
}

/// Computes the reference scores of a maze2d environment with `episodes` episodes per policy
/// (locomotion experts are ARS policies: see [`reference_scores`]).
pub fn compute_reference_scores(
    env_id: &str,
    episodes: usize,
    seed: u64,
) -> Result<ReferenceScores, EnvError> {
    let mut env = make(env_id)?;
    let random = random_policy_return(env.as_mut(), episodes, seed)?;
    let expert = if qtbench_envs::EnvFamily::is_maze(env_id) {
        maze2d_expert_return(env_id, episodes, seed)?
    } else {
        return Err(EnvError::UnknownId {
            id: env_id.to_string(),
            known: qtbench_envs::ids(),
        });
    };
    Ok(ReferenceScores {
        random,
        expert,
        episodes,
        seed,
    })
}

/// The reference scores of an environment or dataset id under the standard protocol
/// ([`REFERENCE_EPISODES`] episodes from [`REFERENCE_SEED`]).
///
/// maze2d ids run the random policy and the planner expert here (seconds, once per process).
/// Locomotion ids (`hopper-like-v0` or a dataset id such as `hopper-like-medium-v0`) take them
/// from the body's default ARS behaviour policies in [`DEFAULT_POLICY_CACHE`], training and
/// caching those first if they are missing (minutes, as `collect` does). A `-delayed` id has
/// its base id's scores: the delayed reward pays the same return at the episode's end.
pub fn reference_scores(id: &str) -> Result<ReferenceScores, CollectError> {
    reference_scores_with_cache(id, Path::new(DEFAULT_POLICY_CACHE))
}

/// [`reference_scores`] with the locomotion policy cache in `policy_cache`.
pub fn reference_scores_with_cache(
    id: &str,
    policy_cache: &Path,
) -> Result<ReferenceScores, CollectError> {
    let base = id.strip_suffix(DELAYED_SUFFIX).unwrap_or(id);
    let env_id = LocomotionDatasetId::parse(base).map_or(base.to_string(), |d| d.base_env_id);
    if qtbench_envs::locomotion::task(&env_id).is_some() {
        let config = ArsConfig::for_env(&env_id);
        let policies = behaviour_policies(&env_id, &config, Some(policy_cache), 0, &mut |_| {})?;
        return Ok(policies.reference);
    }
    static CACHE: OnceLock<Mutex<HashMap<String, ReferenceScores>>> = OnceLock::new();
    let cache = CACHE.get_or_init(Default::default);
    if let Some(scores) = cache.lock().expect("cache lock").get(base) {
        return Ok(*scores);
    }
    let scores = compute_reference_scores(base, REFERENCE_EPISODES, REFERENCE_SEED)?;
    cache
        .lock()
        .expect("cache lock")
        .insert(base.to_string(), scores);
    Ok(scores)
}

/// D4RL-style normalised score, 100·(R − random)/(expert − random), under the standard
/// reference protocol.
pub fn normalized_score(env_id: &str, episode_return: f64) -> Result<f64, CollectError> {
    Ok(reference_scores(env_id)?.normalize(episode_return))
}
