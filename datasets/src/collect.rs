//! Dataset collection by id: picks the behaviour generator, runs it and writes the manifest.

use qtbench_envs::{make_maze2d, EnvError};
use serde::{Deserialize, Serialize};

use crate::format::{GeneratorInfo, Manifest, TrajectorySplit, Transitions, FORMAT_VERSION};
use crate::maze2d::{collect_maze2d, Maze2dCollectConfig};
use crate::reference::reference_scores;

/// User-facing knobs of `collect`; everything else comes from the dataset id.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CollectOptions {
    /// Transitions to record; `None` is the dataset's default (D4RL's size for maze2d).
    pub transitions: Option<usize>,
    pub seed: u64,
    /// Gaussian action-noise standard deviation; `None` is the generator's default.
    pub action_noise: Option<f32>,
}

/// Transitions a dataset id collects by default.
pub fn default_transitions(dataset_id: &str) -> Result<usize, EnvError> {
    let env = make_maze2d(dataset_id)?;
    Ok(Maze2dCollectConfig::d4rl_default(env.layout()).transitions)
}

/// Runs the behaviour generator of `dataset_id` and returns the data with its manifest
/// (sha256 still empty: [`crate::format::save`] fills it in).
pub fn collect(
    dataset_id: &str,
    options: &CollectOptions,
    progress: &mut dyn FnMut(usize),
) -> Result<(Manifest, Transitions), EnvError> {
    let mut env = make_maze2d(dataset_id)?;
    let mut config = Maze2dCollectConfig::d4rl_default(env.layout());
    config.seed = options.seed;
    if let Some(n) = options.transitions {
        config.transitions = n;
    }
    if let Some(noise) = options.action_noise {
        config.action_noise = noise;
    }
    let data = collect_maze2d(&mut env, &config, progress)?;
    let manifest = Manifest {
        format_version: FORMAT_VERSION,
        dataset: dataset_id.to_string(),
        env_id: dataset_id.to_string(),
        generator: GeneratorInfo {
            name: "maze2d-waypoint-planner".into(),
            params: serde_json::to_value(&config).expect("config serialises"),
        },
        seed: options.seed,
        transitions: data.len(),
        observation_dim: data.observation_dim,
        action_dim: data.action_dim,
        episodes: data.trajectories(TrajectorySplit::Timeouts).len(),
        goal_segments: data.trajectories(TrajectorySplit::GoalSwitches).len(),
        trajectory_split: TrajectorySplit::GoalSwitches,
        reference_scores: reference_scores(dataset_id)?,
        data_file: String::new(),
        sha256: String::new(),
        created_by: format!("qtbench-datasets {}", env!("CARGO_PKG_VERSION")),
    };
    Ok((manifest, data))
}
