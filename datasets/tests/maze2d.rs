//! maze2d behaviour data: the expert, the collection run, determinism and reference scores.

use qtbench_datasets::format::{encode_npz, sha256_hex};
use qtbench_datasets::maze2d::{collect_maze2d, Maze2dCollectConfig, WaypointController};
use qtbench_datasets::reference::{compute_reference_scores, maze2d_expert_return};
use qtbench_datasets::{collect, default_transitions, CollectOptions, TrajectorySplit};
use qtbench_envs::maze2d::{MazeLayout, LAYOUT_NAMES};
use qtbench_envs::{make_maze2d, Env};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn sparse_id(name: &str) -> String {
    format!(
        "maze2d-{name}-v{}",
        MazeLayout::by_name(name).unwrap().version
    )
}

#[test]
fn the_expert_reaches_the_fixed_goal_from_every_start() {
    for name in LAYOUT_NAMES {
        let mut env = make_maze2d(&sparse_id(name)).unwrap();
        let layout = env.layout().clone();
        let goal = env.goal();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let mut controller = WaypointController::new(&layout);
        for seed in 0..60 {
            let mut obs = env.reset(Some(seed));
            controller.set_target(&layout, [obs[0], obs[1]], layout.goal(), &mut rng);
            let mut reached_at = None;
            for t in 0..layout.max_episode_steps {
                let (action, solved) = controller.act([obs[0], obs[1]], [obs[2], obs[3]]);
                if solved && reached_at.is_none() {
                    reached_at = Some(t);
                }
                obs = env.step(&action).unwrap().observation;
            }
            let d = ((obs[0] - goal[0]).powi(2) + (obs[1] - goal[1]).powi(2)).sqrt();
            assert!(
                reached_at.is_some() && d < 0.1,
                "{name} seed {seed}: expert ends {d:.3} from the goal (reached at {reached_at:?})"
            );
        }
    }
}

fn small_run(name: &str, seed: u64, noise: f32) -> qtbench_datasets::Transitions {
    let mut env = make_maze2d(&sparse_id(name)).unwrap();
    let mut config = Maze2dCollectConfig::d4rl_default(env.layout());
    config.transitions = 20_000;
    config.seed = seed;
    config.action_noise = noise;
    collect_maze2d(&mut env, &config, &mut |_| {}).unwrap()
}

#[test]
fn collection_is_one_consistent_continuous_run() {
    let data = small_run("medium", 1, 0.3);
    let env = make_maze2d("maze2d-medium-v1").unwrap();
    let limit = env.max_episode_steps();
    assert_eq!(data.len(), 20_000);
    for t in 0..data.len() {
        let next = data.next_observation(t);
        assert_eq!(
            data.rewards[t],
            env.reward_at([next[0], next[1]]),
            "reward of step {t}"
        );
        if t + 1 < data.len() {
            assert_eq!(next, data.observation(t + 1), "continuity at {t}");
        }
        assert_eq!(
            data.timeouts[t],
            (t + 1) % limit == 0 || t + 1 == data.len(),
            "timeout {t}"
        );
        assert!(data.action(t).iter().all(|a| (-1.0..=1.0).contains(a)));
        assert!(!data.terminals[t]);
    }
    let segments = data.trajectories(TrajectorySplit::GoalSwitches);
    let episodes = data.trajectories(TrajectorySplit::Timeouts);
    assert_eq!(episodes.len(), 20_000usize.div_ceil(limit));
    assert!(
        segments.len() > episodes.len(),
        "goals are reached: {} segments",
        segments.len()
    );
    // The behaviour goes to random goals, so it visits most of the maze and some of it rewards.
    let reward: f32 = data.rewards.iter().sum();
    assert!(
        reward > 0.0 && reward < 0.5 * data.len() as f32,
        "reward mass {reward}"
    );
}

#[test]
fn same_seed_gives_the_same_sha256_and_another_seed_does_not() {
    let hash = |seed| sha256_hex(&encode_npz(&small_run("umaze", seed, 0.0)).unwrap());
    let first = hash(7);
    assert_eq!(first, hash(7));
    assert_ne!(first, hash(8));
    // Noise changes the data too.
    let noisy = sha256_hex(&encode_npz(&small_run("umaze", 7, 0.5)).unwrap());
    assert_ne!(first, noisy);
}

#[test]
fn reference_scores_separate_random_from_expert() {
    for id in [
        "maze2d-umaze-v1",
        "maze2d-umaze-dense-v1",
        "maze2d-large-v1",
    ] {
        let scores = compute_reference_scores(id, 20, 100).unwrap();
        assert!(
            scores.expert > scores.random + 20.0,
            "{id}: expert {} vs random {}",
            scores.expert,
            scores.random
        );
        assert!((scores.normalize(scores.expert) - 100.0).abs() < 1e-9);
        assert!(scores.normalize(scores.random).abs() < 1e-9);
        assert_eq!(
            compute_reference_scores(id, 20, 100).unwrap(),
            scores,
            "deterministic"
        );
    }
    // The expert collects reward nearly every step once at the goal: at most the horizon.
    let expert = maze2d_expert_return("maze2d-open-v0", 10, 0).unwrap();
    assert!(expert > 60.0 && expert <= 150.0, "{expert}");
}

#[test]
fn collect_by_id_fills_the_manifest() {
    let options = CollectOptions {
        transitions: Some(3_000),
        seed: 2,
        action_noise: None,
        ..Default::default()
    };
    let (manifest, data) = collect("maze2d-open-dense-v0", &options, &mut |_| {}).unwrap();
    assert_eq!(manifest.transitions, 3_000);
    assert_eq!(manifest.env_id, "maze2d-open-dense-v0");
    assert_eq!(manifest.episodes, 20); // 3000 / 150
    assert_eq!(manifest.trajectory_split, TrajectorySplit::GoalSwitches);
    assert_eq!(manifest.generator.params["transitions"], 3_000);
    assert_eq!(
        Some(manifest.generator.version),
        qtbench_datasets::format::generator_version("maze2d-waypoint-planner")
    );
    assert!(manifest.reference_scores.expert > manifest.reference_scores.random);
    assert!(
        data.rewards
            .iter()
            .all(|r| (0.0..=1.0).contains(r) && *r > 0.0),
        "dense rewards"
    );
    assert!(collect("maze2d-nowhere-v1", &options, &mut |_| {}).is_err());
    assert_eq!(default_transitions("maze2d-large-v1").unwrap(), 4_000_000);
    assert_eq!(
        default_transitions("maze2d-umaze-dense-v1").unwrap(),
        1_000_000
    );
}

#[test]
fn waypoints_sit_where_d4rl_puts_them() {
    use qtbench_envs::maze2d::cell_anchor;
    let layout = MazeLayout::by_name("large").unwrap();
    let planner = qtbench_datasets::maze2d::GridPlanner::new(&layout);
    let mut controller = WaypointController::new(&layout);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let (mut low, mut high) = (f32::INFINITY, f32::NEG_INFINITY);
    for _ in 0..50 {
        // From the anchor of (1,1) to the goal (7,9): 14 moves.
        controller.set_target(&layout, [1.2, 1.2], (7, 9), &mut rng);
        let cells = planner.path((1, 1), (7, 9)).unwrap();
        let waypoints = controller.waypoints();
        assert_eq!(waypoints.len(), cells.len());
        // The target is the goal cell's integer qpos, exactly.
        assert_eq!(*waypoints.last().unwrap(), cell_anchor((7, 9)));
        assert_eq!(*waypoints.last().unwrap(), [7.2, 9.2]);
        // Intermediate ones are that point − U(0, 0.2): between the anchor and the centre.
        for (w, cell) in waypoints.iter().zip(&cells).take(cells.len() - 1) {
            for (axis, offset) in [w[0] - cell.0 as f32, w[1] - cell.1 as f32]
                .into_iter()
                .enumerate()
            {
                assert!(
                    (0.0..=0.2 + 1e-6).contains(&offset),
                    "{cell:?} axis {axis}: {offset}"
                );
                low = low.min(offset);
                high = high.max(offset);
            }
        }
    }
    assert!(
        low < 0.01 && high > 0.19,
        "jitter spans [0, 0.2]: {low}..{high}"
    );
}

#[test]
fn the_behaviour_flies_through_a_goal_it_reaches() {
    // A straight corridor, the open room's row 1: start at rest on (1,1)'s anchor, take the
    // goal (1,3) and, the step it counts as reached, the goal (1,5), as the collection does.
    // D4RL's rule counts a goal reached on distance alone, so the ball never brakes to rest
    // at (1,3); a speed condition would stop it there.
    let mut env = make_maze2d("maze2d-open-v0").unwrap();
    let layout = env.layout().clone();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut controller = WaypointController::new(&layout);
    env.reset(Some(0));
    env.set_state([1.2, 1.2, 0.0, 0.0]);
    let mut obs = env.state();
    controller.set_target(&layout, [obs[0], obs[1]], (1, 3), &mut rng);
    let final_goal = [1.2, 5.2];
    let (mut moving, mut switched) = (false, false);
    for t in 0..300 {
        let (action, reached) = controller.act([obs[0], obs[1]], [obs[2], obs[3]]);
        obs = env.simulate(&action).unwrap();
        if reached && controller.target() == Some((1, 3)) {
            controller.set_target(&layout, [obs[0], obs[1]], (1, 5), &mut rng);
            switched = true;
        }
        let speed = obs[2].hypot(obs[3]);
        let to_goal = (obs[0] - final_goal[0]).hypot(obs[1] - final_goal[1]);
        if to_goal < 0.1 {
            assert!(switched, "the intermediate goal counted as reached");
            return;
        }
        moving |= speed >= 0.5;
        assert!(
            !moving || speed >= 0.5,
            "step {t}: speed {speed} at {obs:?}"
        );
    }
    panic!("never reached the final goal");
}

#[test]
fn collection_records_d4rls_jittered_goals_and_replans_only_on_a_new_cell() {
    use qtbench_envs::maze2d::cell_anchor;
    let data = small_run("umaze", 4, 0.0);
    let layout = MazeLayout::by_name("umaze").unwrap();
    let segments = data.trajectories(TrajectorySplit::GoalSwitches);
    for range in &segments {
        // One goal per segment: a free cell's integer qpos + U(−0.1, 0.1).
        let goal = &data.goals[2 * range.start..2 * range.start + 2];
        assert!(range.clone().all(|t| &data.goals[2 * t..2 * t + 2] == goal));
        let cell = layout
            .free_cells()
            .into_iter()
            .find(|&c| {
                let a = cell_anchor(c);
                (goal[0] - a[0]).abs() <= 0.1 && (goal[1] - a[1]).abs() <= 0.1
            })
            .unwrap_or_else(|| panic!("goal {goal:?} is no cell's anchor ± 0.1"));
        assert!(!layout.is_wall(cell));
    }
    // The behaviour passes its goals at speed: few steps at rest, unlike a brake-to-stop rule.
    let slow = (0..data.len())
        .filter(|&t| data.observation(t)[2].hypot(data.observation(t)[3]) < 0.1)
        .count();
    assert!(
        (slow as f64) < 0.01 * data.len() as f64,
        "{slow} of {} steps slower than 0.1",
        data.len()
    );
    // A goal drawn in the cell just reached is reached again at once: a one-step segment.
    assert!(
        segments.iter().any(|r| r.len() == 1),
        "no repeated goal cell in {} segments",
        segments.len()
    );
}

#[test]
fn delayed_maze_data_is_split_per_episode_with_the_episode_return_at_its_end() {
    let options = CollectOptions {
        transitions: Some(3_000),
        seed: 5,
        ..Default::default()
    };
    let (dense_manifest, dense) = collect("maze2d-umaze-dense-v1", &options, &mut |_| {}).unwrap();
    let (manifest, delayed) =
        collect("maze2d-umaze-dense-v1-delayed", &options, &mut |_| {}).unwrap();
    assert_eq!(
        dense_manifest.trajectory_split,
        TrajectorySplit::GoalSwitches
    );
    assert_eq!(manifest.trajectory_split, TrajectorySplit::Timeouts);
    assert_eq!(manifest.env_id, "maze2d-umaze-dense-v1-delayed");
    let episodes = delayed.trajectories(manifest.trajectory_split);
    assert_eq!(episodes.len(), 10); // 3000 / 300
    for range in episodes {
        let dense_return: f64 = dense.rewards[range.clone()].iter().map(|&r| r as f64).sum();
        let last = range.end - 1;
        assert!(delayed.rewards[range.start..last].iter().all(|&r| r == 0.0));
        assert_eq!(
            delayed.rewards[last], dense_return as f32,
            "episode ending at {last}"
        );
        assert!(delayed.timeouts[last]);
    }
    assert_eq!(delayed.observations, dense.observations);
}
