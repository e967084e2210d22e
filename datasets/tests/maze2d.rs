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
