//! D4RL's maze2d behaviour data: one continuous run of the waypoint controller towards random
//! goal cells, rewards relabelled against the task's fixed goal from the post-step state.

use qtbench_envs::maze2d::{cell_anchor, Maze2dEnv, MazeLayout};
use qtbench_envs::{Env, EnvError};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use super::controller::WaypointController;
use crate::format::Transitions;

/// Everything that determines a maze2d dataset; recorded in its manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Maze2dCollectConfig {
    /// Transitions to record.
    pub transitions: usize,
    pub seed: u64,
    /// Standard deviation of Gaussian noise added to the controller's action before clipping
    /// (D4RL's `--noisy` used 0.5; its default is none).
    pub action_noise: f32,
    /// A goal still not reached after this many steps on it is abandoned for a new one on the
    /// next step (D4RL's `ts >= max_episode_steps` check, so a goal lasts at most this many
    /// steps plus one; D4RL uses the episode limit).
    pub steps_per_goal: usize,
}

impl Maze2dCollectConfig {
    /// D4RL's sizes: open and umaze 1M transitions, medium 2M, large 4M.
    pub fn d4rl_default(layout: &MazeLayout) -> Self {
        let transitions = match layout.name {
            "medium" => 2_000_000,
            "large" => 4_000_000,
            _ => 1_000_000,
        };
        Self {
            transitions,
            seed: 0,
            action_noise: 0.0,
            steps_per_goal: layout.max_episode_steps,
        }
    }
}

/// Runs the behaviour policy in `env`; `progress(done)` is called every few thousand steps.
pub fn collect_maze2d(
    env: &mut Maze2dEnv,
    config: &Maze2dCollectConfig,
    progress: &mut dyn FnMut(usize),
) -> Result<Transitions, EnvError> {
    let layout = env.layout().clone();
    let free = layout.free_cells();
    let limit = env.max_episode_steps();
    let noise = Normal::new(0.0f32, config.action_noise.max(0.0)).expect("valid noise");
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let mut controller = WaypointController::new(&layout);
    let n = config.transitions;
    let mut data = maze_transitions(n);

    let first = env.reset(Some(config.seed));
    let mut state = [first[0], first[1], first[2], first[3]];
    // D4RL's `set_target()`: a random free cell's integer qpos + U(−0.1, 0.1), recorded as
    // `infos/goal`; the controller drives to the cell's integer qpos.
    let draw_goal = |rng: &mut ChaCha8Rng| {
        let cell = free[rng.random_range(0..free.len())];
        let anchor = cell_anchor(cell);
        let jitter = [rng.random_range(-0.1..0.1), rng.random_range(-0.1..0.1)];
        (cell, [anchor[0] + jitter[0], anchor[1] + jitter[1]])
    };
    let (mut goal, mut goal_point) = draw_goal(&mut rng);
    controller.set_target(&layout, [state[0], state[1]], goal, &mut rng);
    let (mut steps_on_goal, mut episode_step) = (0, 0);
    for t in 0..n {
        let (mut action, reached) = controller.act([state[0], state[1]], [state[2], state[3]]);
        if config.action_noise > 0.0 {
            for a in &mut action {
                *a = (*a + noise.sample(&mut rng)).clamp(-1.0, 1.0);
            }
        }
        let switch = reached || steps_on_goal >= config.steps_per_goal;
        let next = env.simulate(&action)?;
        steps_on_goal += 1;
        episode_step += 1;
        let timeout = episode_step >= limit || t + 1 == n;
        data.observations.extend_from_slice(&state);
        data.actions.extend_from_slice(&action);
        data.rewards.push(env.reward_at([next[0], next[1]]));
        data.next_observations.extend_from_slice(&next);
        data.terminals.push(false);
        data.timeouts.push(timeout);
        data.goal_switches.push(switch);
        data.goals.extend_from_slice(&goal_point);
        if timeout {
            episode_step = 0;
        }
        if switch {
            (goal, goal_point) = draw_goal(&mut rng);
            // D4RL re-plans only when the gridified target changes: a goal drawn in the cell
            // just reached keeps the old plan (and counts as reached again at once).
            if controller.target() != Some(goal) {
                controller.set_target(&layout, [next[0], next[1]], goal, &mut rng);
            }
            steps_on_goal = 0;
        }
        state = next;
        if (t + 1) % 4096 == 0 || t + 1 == n {
            progress(t + 1);
        }
    }
    Ok(data)
}

/// Empty maze2d transitions (4-dimensional states, 2-dimensional actions) with room for `n`.
pub(super) fn maze_transitions(n: usize) -> Transitions {
    let mut data = Transitions::new(4, 2);
    data.observations.reserve(4 * n);
    data.next_observations.reserve(4 * n);
    data.actions.reserve(2 * n);
    data.goals.reserve(2 * n);
    data
}
