//! Behaviour policies (ARS), locomotion datasets and the delayed-reward relabel.

use qtbench_datasets::locomotion::{
    dataset_ids, train_ars, ArsConfig, Level, LinearPolicy, LocomotionDatasetId, RunningStat,
};
use qtbench_datasets::{
    collect, relabel_delayed, CollectOptions, RewardRelabel, TrajectorySplit, Transitions,
};

/// A short hopper run: the paper's walker2d hyper-parameters, 30 iterations (≈ 3 s).
fn short_config() -> ArsConfig {
    ArsConfig {
        iterations: 30,
        eval_every: 30,
        eval_episodes: 5,
        ..ArsConfig::for_env("hopper-like-v0")
    }
}

#[test]
fn ars_improves_the_return_and_the_expert_beats_random() {
    let config = short_config();
    let mut iterations_seen = 0;
    let run = train_ars("hopper-like-v0", &config, 2, None, None, &mut |p| {
        iterations_seen = p.iteration
    })
    .unwrap();
    assert_eq!(iterations_seen, 30);
    let first = run.checkpoints[0].eval_return;
    let last = run.last().eval_return;
    // The zero policy stands ≈ 100 steps (return ≈ 98); measured after 30 iterations: 573.
    assert!(last > 2.0 * first, "ARS did not improve: {first} -> {last}");
    let options = CollectOptions {
        transitions: Some(2_000),
        seed: 0,
        ars_iterations: Some(30),
        ..Default::default()
    };
    let (manifest, _) = collect("hopper-like-expert-v0", &options, &mut |_| {}).unwrap();
    let scores = manifest.reference_scores;
    assert!(
        scores.expert > scores.random + 200.0,
        "expert {} vs random {}",
        scores.expert,
        scores.random
    );
}

#[test]
fn ars_runs_do_not_depend_on_the_thread_count() {
    let config = ArsConfig {
        iterations: 4,
        eval_every: 2,
        ..short_config()
    };
    let one = train_ars("hopper-like-v0", &config, 1, None, None, &mut |_| {}).unwrap();
    let two = train_ars("hopper-like-v0", &config, 2, None, None, &mut |_| {}).unwrap();
    assert_eq!(one.checkpoints, two.checkpoints);
    // Replaying a prefix reproduces its checkpoints exactly (what medium-replay relies on).
    let prefix = train_ars("hopper-like-v0", &config, 2, Some(2), None, &mut |_| {}).unwrap();
    assert_eq!(prefix.checkpoints[..], one.checkpoints[..2]);
}

#[test]
fn regenerating_a_dataset_gives_the_same_sha256() {
    let dir = tempfile::tempdir().unwrap();
    let options = |threads| CollectOptions {
        transitions: Some(3_000),
        seed: 5,
        ars_iterations: Some(3),
        threads,
        policy_cache: Some(dir.path().join("policies")),
        ..Default::default()
    };
    let (m1, d1) = collect("halfcheetah-like-medium-v0", &options(1), &mut |_| {}).unwrap();
    // Second time: policies from the cache, other thread count.
    let (m2, d2) = collect("halfcheetah-like-medium-v0", &options(2), &mut |_| {}).unwrap();
    assert_eq!(d1, d2);
    let a = qtbench_datasets::save(&dir.path().join("a"), m1, &d1).unwrap();
    let b = qtbench_datasets::save(&dir.path().join("b"), m2, &d2).unwrap();
    assert_eq!(a.manifest.sha256, b.manifest.sha256);
    assert_eq!(a.manifest.transitions, 3_000);
    assert_eq!(a.manifest.env_id, "halfcheetah-like-v0");
    assert!(dir
        .path()
        .join("policies/halfcheetah-like-v0/ars-seed0.json")
        .exists());
    // Another seed gives other data.
    let (_, d3) = collect(
        "halfcheetah-like-medium-v0",
        &CollectOptions {
            seed: 6,
            ..options(2)
        },
        &mut |_| {},
    )
    .unwrap();
    assert_ne!(d1, d3);
}

#[test]
fn every_level_collects_well_formed_data() {
    let dir = tempfile::tempdir().unwrap();
    for level in Level::ALL {
        let id = LocomotionDatasetId {
            base_env_id: "hopper-like-v0".into(),
            level,
            delayed: false,
        }
        .id();
        let options = CollectOptions {
            transitions: Some(4_000),
            seed: 1,
            ars_iterations: Some(6),
            policy_cache: Some(dir.path().to_path_buf()),
            ..Default::default()
        };
        let (manifest, data) = collect(&id, &options, &mut |_| {}).unwrap();
        assert_eq!(manifest.dataset, id);
        assert_eq!(manifest.trajectory_split, TrajectorySplit::Timeouts);
        assert_eq!((data.observation_dim, data.action_dim), (11, 3));
        assert!(
            data.len() <= 4_000 && data.len() > 500,
            "{id}: {}",
            data.len()
        );
        if level != Level::MediumReplay {
            assert_eq!(data.len(), 4_000, "{id}");
        }
        assert!(
            data.actions.iter().all(|a| (-1.0..=1.0).contains(a)),
            "{id}"
        );
        // Every trajectory ends in a terminal or a timeout, and next_observations chain.
        let last = data.len() - 1;
        assert!(data.terminals[last] || data.timeouts[last], "{id}");
        for t in 0..last {
            if !(data.terminals[t] || data.timeouts[t]) {
                assert_eq!(
                    data.next_observation(t),
                    data.observation(t + 1),
                    "{id} at {t}"
                );
            }
        }
    }
}

#[test]
fn delayed_relabel_conserves_each_episode_return_on_its_last_step() {
    let mut data = Transitions::new(1, 1);
    let rewards = [1.0, 2.0, 3.0, 0.5, 0.25, -1.0, 4.0];
    let ends = [false, false, true, false, true, false, false];
    for (i, (&r, &end)) in rewards.iter().zip(&ends).enumerate() {
        data.observations.push(i as f32);
        data.next_observations.push(i as f32 + 1.0);
        data.actions.push(0.0);
        data.rewards.push(r);
        data.terminals.push(i == 2);
        data.timeouts.push(end && i != 2);
        data.goal_switches.push(false);
    }
    relabel_delayed(&mut data);
    assert_eq!(data.rewards, vec![0.0, 0.0, 6.0, 0.0, 0.75, 0.0, 3.0]);

    let options = CollectOptions {
        transitions: Some(3_000),
        seed: 2,
        ..Default::default()
    };
    let (dense_m, dense) = collect("maze2d-umaze-dense-v1", &options, &mut |_| {}).unwrap();
    let (m, delayed) = collect("maze2d-umaze-dense-v1-delayed", &options, &mut |_| {}).unwrap();
    assert_eq!(m.env_id, "maze2d-umaze-dense-v1-delayed");
    assert_eq!(m.reward_relabel, RewardRelabel::Delayed);
    assert_eq!(dense_m.reward_relabel, RewardRelabel::None);
    assert_eq!(dense.observations, delayed.observations);
    for range in dense.trajectories(TrajectorySplit::Timeouts) {
        let total: f64 = dense.rewards[range.clone()]
            .iter()
            .map(|&r| f64::from(r))
            .sum();
        let last = range.end - 1;
        assert!((f64::from(delayed.rewards[last]) - total).abs() < 1e-3);
        assert!(delayed.rewards[range.start..last].iter().all(|&r| r == 0.0));
    }
}

#[test]
fn dataset_ids_parse_and_unknown_ones_are_errors() {
    let ids = dataset_ids();
    assert_eq!(ids.len(), 30);
    for id in &ids {
        assert_eq!(&LocomotionDatasetId::parse(id).unwrap().id(), id);
    }
    let d = LocomotionDatasetId::parse("walker2d-like-medium-replay-v0-delayed").unwrap();
    assert_eq!(d.level, Level::MediumReplay);
    assert_eq!(d.env_id(), "walker2d-like-v0-delayed");
    for bad in [
        "hopper-like-v0",
        "hopper-like-great-v0",
        "ant-like-medium-v0",
    ] {
        assert!(LocomotionDatasetId::parse(bad).is_none(), "{bad}");
        let err = collect(bad, &CollectOptions::default(), &mut |_| {}).unwrap_err();
        assert!(err.to_string().contains(bad), "{err}");
    }
}

#[test]
fn running_statistics_merge_like_one_pass() {
    let xs: Vec<[f32; 2]> = (0..50)
        .map(|i| [i as f32 * 0.3, (i * i % 7) as f32])
        .collect();
    let mut all = RunningStat::new(2);
    xs.iter().for_each(|x| all.push(x));
    let (mut a, mut b) = (RunningStat::new(2), RunningStat::new(2));
    xs[..17].iter().for_each(|x| a.push(x));
    xs[17..].iter().for_each(|x| b.push(x));
    a.merge(&b);
    for i in 0..2 {
        assert!((a.mean[i] - all.mean[i]).abs() < 1e-9);
        assert!((a.m2[i] - all.m2[i]).abs() < 1e-6);
    }
    let policy = LinearPolicy {
        weights: vec![1.0, 0.0, -2.0, 1.0],
        obs_mean: vec![1.0, 0.0],
        obs_std: vec![2.0, 1.0],
        ..LinearPolicy::zeros(2, 2)
    };
    // a = clip(W (s − μ)/σ): [(3−1)/2, −2·1 + 0.25] → [1, −1.75 → −1].
    assert_eq!(policy.act(&[3.0, 0.25]), vec![1.0, -1.0]);
}
