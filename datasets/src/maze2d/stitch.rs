//! OGBench-style stitch data on the D4RL mazes: short episodes of the same planner and
//! controller, each from a random cell to a goal at most four cell moves away, so a stitching
//! task (a start at least six moves from the maze's goal) is reached only by joining pieces.

use qtbench_envs::maze2d::{anchor_cell, cell_anchor, Maze2dEnv, STITCH_PIECE_MAX_DISTANCE};
use qtbench_envs::{Env, EnvError};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use super::collect::maze_transitions;
use super::controller::WaypointController;
use crate::format::Transitions;

/// Everything that determines a stitch dataset; recorded in its manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StitchCollectConfig {
    /// Transitions to record (the D4RL-style dataset's count at the same preset, so only the
    /// structure differs); the last episode is cut short where they run out.
    pub transitions: usize,
    pub seed: u64,
    /// Standard deviation of Gaussian noise on the controller's action before clipping.
    pub action_noise: f32,
    /// Steps of every episode (OGBench's stitch datasets: 200); after reaching its goal the
    /// controller holds the ball there.
    pub episode_steps: usize,
    /// The farthest an episode's goal cell lies from its start cell, in cell moves.
    pub max_goal_distance: u32,
}

impl StitchCollectConfig {
    /// `transitions` of 200-step pieces reaching at most four moves, without noise.
    pub fn new(transitions: usize, seed: u64) -> Self {
        Self {
            transitions,
            seed,
            action_noise: 0.0,
            episode_steps: 200,
            max_goal_distance: STITCH_PIECE_MAX_DISTANCE,
        }
    }
}

/// Runs the pieces in `env` (a D4RL maze: any free start cell); rewards relabelled against the
/// maze's fixed goal from the post-step state, as every maze2d dataset's. `progress(done)` is
/// called every few thousand steps.
pub fn collect_maze2d_stitch(
    env: &mut Maze2dEnv,
    config: &StitchCollectConfig,
    progress: &mut dyn FnMut(usize),
) -> Result<Transitions, EnvError> {
    let layout = env.layout().clone();
    let width = layout.width();
    let free = layout.free_cells();
    let noise = Normal::new(0.0f32, config.action_noise.max(0.0)).expect("valid noise");
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let mut controller = WaypointController::new(&layout);
    let n = config.transitions;
    let mut data = maze_transitions(n);
    let mut t = 0;
    while t < n {
        let first = env.reset(Some(rng.random()));
        let mut state = [first[0], first[1], first[2], first[3]];
        let start = anchor_cell([state[0], state[1]])
            .filter(|&c| !layout.is_wall(c))
            .expect("a reset starts at a free cell's anchor");
        let distance = layout.distances_to(start);
        let goals: Vec<_> = free
            .iter()
            .copied()
            .filter(|c| (1..=config.max_goal_distance).contains(&distance[c.0 * width + c.1]))
            .collect();
        let goal = goals[rng.random_range(0..goals.len())];
        let anchor = cell_anchor(goal);
        let goal_point = [
            anchor[0] + rng.random_range(-0.1..0.1),
            anchor[1] + rng.random_range(-0.1..0.1),
        ];
        controller.set_target(&layout, [state[0], state[1]], goal, &mut rng);
        let steps = config.episode_steps.min(n - t);
        for k in 0..steps {
            let (mut action, _) = controller.act([state[0], state[1]], [state[2], state[3]]);
            if config.action_noise > 0.0 {
                for a in &mut action {
                    *a = (*a + noise.sample(&mut rng)).clamp(-1.0, 1.0);
                }
            }
            let next = env.simulate(&action)?;
            let last = k + 1 == steps;
            data.observations.extend_from_slice(&state);
            data.actions.extend_from_slice(&action);
            data.rewards.push(env.reward_at([next[0], next[1]]));
            data.next_observations.extend_from_slice(&next);
            data.terminals.push(false);
            data.timeouts.push(last);
            data.goal_switches.push(last);
            data.goals.extend_from_slice(&goal_point);
            state = next;
            t += 1;
            if t % 4096 == 0 || t == n {
                progress(t);
            }
        }
    }
    Ok(data)
}
