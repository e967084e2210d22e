//! Dataset collection by id: picks the behaviour generator, runs it and writes the manifest.
//!
//! Ids: maze2d env ids (`maze2d-umaze-v1`, …; `maze2d-umaze-stitch-v0`, … for the stitch
//! data), locomotion datasets
//! (`hopper-like-medium-replay-v0`, …), and any of them with `-delayed` appended, which
//! collects the same data and moves each episode's return onto its last step.

use std::path::PathBuf;

use qtbench_envs::make_maze2d;
use qtbench_envs::maze2d::Maze2dEnv;
use serde::{Deserialize, Serialize};

use crate::format::{
    GeneratorInfo, Manifest, RewardRelabel, TrajectorySplit, Transitions, FORMAT_VERSION,
    LOCOMOTION_GENERATOR, MAZE2D_GENERATOR, MAZE2D_STITCH_GENERATOR,
};
use crate::ids::{CollectError, DELAYED_SUFFIX};
use crate::locomotion::{
    behaviour_policies, collect_locomotion, ArsProgress, LocomotionCollectConfig,
    LocomotionDatasetId,
};
use crate::maze2d::{
    collect_maze2d, collect_maze2d_stitch, Maze2dCollectConfig, StitchCollectConfig,
};
use crate::reference::reference_scores;
use crate::relabel::relabel_delayed;

/// User-facing knobs of `collect`; everything else comes from the dataset id.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CollectOptions {
    /// Transitions to record; `None` is the dataset's default (see [`default_transitions`]).
    pub transitions: Option<usize>,
    pub seed: u64,
    /// Gaussian action-noise standard deviation; `None` is the generator's default.
    pub action_noise: Option<f32>,
    /// Directory caching trained behaviour policies (locomotion); `None` trains every time.
    pub policy_cache: Option<PathBuf>,
    /// Worker threads for behaviour training; 0 = all cores. Results do not depend on it.
    pub threads: usize,
    /// ARS iterations for locomotion behaviour policies; `None` is the body's default.
    pub ars_iterations: Option<usize>,
}

/// What a long collection reports while it runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CollectProgress {
    /// Training the behaviour policy (ARS) of a locomotion body.
    Training {
        iteration: usize,
        iterations: usize,
        eval_return: f64,
        rollout_return: f64,
    },
    /// Recording transitions.
    Collecting { done: usize, total: usize },
}

fn unknown(id: &str) -> CollectError {
    CollectError::UnknownDataset { id: id.to_string() }
}

/// Transitions a dataset id collects by default.
pub fn default_transitions(dataset_id: &str) -> Result<usize, CollectError> {
    let base = dataset_id
        .strip_suffix(DELAYED_SUFFIX)
        .unwrap_or(dataset_id);
    if let Some(id) = LocomotionDatasetId::parse(base) {
        return Ok(id.level.default_transitions());
    }
    let env = make_maze2d(base).map_err(|_| unknown(dataset_id))?;
    Ok(Maze2dCollectConfig::d4rl_default(env.layout()).transitions)
}

fn threads(options: &CollectOptions) -> usize {
    match options.threads {
        0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
        n => n,
    }
}

/// Runs the behaviour generator of `dataset_id` and returns the data with its manifest
/// (sha256 still empty: [`crate::format::save`] fills it in).
pub fn collect(
    dataset_id: &str,
    options: &CollectOptions,
    progress: &mut dyn FnMut(CollectProgress),
) -> Result<(Manifest, Transitions), CollectError> {
    if let Some(base) = dataset_id.strip_suffix(DELAYED_SUFFIX) {
        if base.ends_with(DELAYED_SUFFIX) {
            return Err(unknown(dataset_id));
        }
        let (mut manifest, mut data) = collect(base, options, progress)?;
        relabel_delayed(&mut data);
        manifest.dataset = dataset_id.to_string();
        manifest.env_id = format!("{}{DELAYED_SUFFIX}", manifest.env_id);
        manifest.reward_relabel = RewardRelabel::Delayed;
        // The reward is delayed over an episode, so the episode is the trajectory: a maze
        // split at goal switches would give every segment but the episode's last RTG 0.
        manifest.trajectory_split = TrajectorySplit::Timeouts;
        return Ok((manifest, data));
    }
    if let Some(id) = LocomotionDatasetId::parse(dataset_id) {
        return collect_locomotion_dataset(&id, options, progress);
    }
    let mut env = make_maze2d(dataset_id).map_err(|_| unknown(dataset_id))?;
    if !env.task_starts().is_empty() {
        return collect_stitch(dataset_id, &env, options, progress);
    }
    let mut config = Maze2dCollectConfig::d4rl_default(env.layout());
    config.seed = options.seed;
    if let Some(n) = options.transitions {
        config.transitions = n;
    }
    if let Some(noise) = options.action_noise {
        config.action_noise = noise;
    }
    let total = config.transitions;
    let data = collect_maze2d(&mut env, &config, &mut |done| {
        progress(CollectProgress::Collecting { done, total })
    })?;
    maze_dataset(dataset_id, MAZE2D_GENERATOR, &config, options, data)
}

/// A maze dataset's manifest beside its data: split at goal switches, with the references of
/// its environment (the dataset id).
fn maze_dataset(
    dataset_id: &str,
    generator: &str,
    config: &impl Serialize,
    options: &CollectOptions,
    data: Transitions,
) -> Result<(Manifest, Transitions), CollectError> {
    let manifest = manifest(
        dataset_id,
        dataset_id,
        GeneratorInfo::current(
            generator,
            serde_json::to_value(config).expect("config serialises"),
        ),
        options.seed,
        &data,
        TrajectorySplit::GoalSwitches,
        reference_scores(dataset_id)?,
    );
    Ok((manifest, data))
}

/// A stitch dataset: pieces collected in the same maze with D4RL's starts, evaluated on the
/// stitching tasks of `tasks` (whose id the manifest names and whose references it carries).
fn collect_stitch(
    dataset_id: &str,
    tasks: &Maze2dEnv,
    options: &CollectOptions,
    progress: &mut dyn FnMut(CollectProgress),
) -> Result<(Manifest, Transitions), CollectError> {
    let mut config = StitchCollectConfig::new(
        Maze2dCollectConfig::d4rl_default(tasks.layout()).transitions,
        options.seed,
    );
    if let Some(n) = options.transitions {
        config.transitions = n;
    }
    if let Some(noise) = options.action_noise {
        config.action_noise = noise;
    }
    let mut pieces = Maze2dEnv::new(dataset_id, tasks.layout().clone(), tasks.reward_kind());
    let total = config.transitions;
    let data = collect_maze2d_stitch(&mut pieces, &config, &mut |done| {
        progress(CollectProgress::Collecting { done, total })
    })?;
    maze_dataset(dataset_id, MAZE2D_STITCH_GENERATOR, &config, options, data)
}

fn collect_locomotion_dataset(
    id: &LocomotionDatasetId,
    options: &CollectOptions,
    progress: &mut dyn FnMut(CollectProgress),
) -> Result<(Manifest, Transitions), CollectError> {
    let mut config = LocomotionCollectConfig::new(id, options.seed);
    if let Some(n) = options.transitions {
        config.transitions = n;
    }
    if let Some(noise) = options.action_noise {
        config.action_noise = noise;
    }
    if let Some(n) = options.ars_iterations {
        config.ars.iterations = n;
        config.ars.eval_every = config.ars.eval_every.min(n.max(1));
    }
    let iterations = config.ars.iterations;
    let policies = behaviour_policies(
        &id.base_env_id,
        &config.ars,
        options.policy_cache.as_deref(),
        threads(options),
        &mut |p: &ArsProgress| {
            progress(CollectProgress::Training {
                iteration: p.iteration,
                iterations,
                eval_return: p.last_eval_return,
                rollout_return: p.rollout_return,
            })
        },
    )?;
    let total = config.transitions;
    let data = collect_locomotion(id, &config, &policies, threads(options), &mut |done| {
        progress(CollectProgress::Collecting { done, total })
    })?;
    let medium = &policies.run.checkpoints[policies.medium_index(config.medium_fraction)];
    let params = serde_json::json!({
        "config": config,
        "medium_checkpoint": { "iteration": medium.iteration, "eval_return": medium.eval_return },
        "expert_checkpoint": {
            "iteration": policies.run.last().iteration,
            "eval_return": policies.run.last().eval_return,
        },
    });
    let manifest = manifest(
        &id.id(),
        &id.base_env_id,
        GeneratorInfo::current(LOCOMOTION_GENERATOR, params),
        options.seed,
        &data,
        TrajectorySplit::Timeouts,
        policies.reference,
    );
    Ok((manifest, data))
}

fn manifest(
    dataset_id: &str,
    env_id: &str,
    generator: GeneratorInfo,
    seed: u64,
    data: &Transitions,
    split: TrajectorySplit,
    reference_scores: crate::format::ReferenceScores,
) -> Manifest {
    Manifest {
        format_version: FORMAT_VERSION,
        dataset: dataset_id.to_string(),
        env_id: env_id.to_string(),
        generator,
        seed,
        transitions: data.len(),
        observation_dim: data.observation_dim,
        action_dim: data.action_dim,
        episodes: data.trajectories(TrajectorySplit::Timeouts).len(),
        goal_segments: data.trajectories(TrajectorySplit::GoalSwitches).len(),
        trajectory_split: split,
        reference_scores,
        reward_relabel: RewardRelabel::None,
        data_file: String::new(),
        sha256: String::new(),
        created_by: format!("qtbench-datasets {}", env!("CARGO_PKG_VERSION")),
        manifest_sha256: None,
    }
}
