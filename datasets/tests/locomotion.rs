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

#[test]
fn a_policy_cache_from_other_physics_is_retrained_not_reused() {
    use qtbench_datasets::locomotion::collect::policy_fingerprint;
    use qtbench_datasets::locomotion::{behaviour_policies, BehaviourPolicies};
    let dir = tempfile::tempdir().unwrap();
    let config = ArsConfig {
        iterations: 2,
        eval_every: 2,
        eval_episodes: 2,
        ..short_config()
    };
    let env = "hopper-like-v0";
    let path = qtbench_datasets::locomotion::collect::cache_path(dir.path(), env, &config);
    let trained = behaviour_policies(env, &config, Some(dir.path()), 2, &mut |_| {}).unwrap();
    assert_eq!(trained.fingerprint, policy_fingerprint(env));
    assert_ne!(
        policy_fingerprint(env),
        policy_fingerprint("walker2d-like-v0")
    );
    // Mark the cached file: a reuse returns the mark, a retrain the real scores.
    let mark = |fingerprint: &str| {
        let mut cached: BehaviourPolicies =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        cached.reference.expert = -12345.0;
        cached.fingerprint = fingerprint.to_string();
        std::fs::write(&path, serde_json::to_string(&cached).unwrap()).unwrap();
    };
    mark(&trained.fingerprint);
    let reused = behaviour_policies(env, &config, Some(dir.path()), 2, &mut |_| {}).unwrap();
    assert_eq!(
        reused.reference.expert, -12345.0,
        "same fingerprint: reused"
    );
    for stale in ["another body or crate version", ""] {
        mark(stale);
        let again = behaviour_policies(env, &config, Some(dir.path()), 2, &mut |_| {}).unwrap();
        // Retrained (the run's wall time aside, the same deterministic result).
        let same = |p: &BehaviourPolicies| {
            (
                p.run.checkpoints.clone(),
                p.reference,
                p.fingerprint.clone(),
            )
        };
        assert_eq!(
            same(&again),
            same(&trained),
            "fingerprint {stale:?}: retrained"
        );
        let on_disk: BehaviourPolicies =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        assert_eq!(same(&on_disk), same(&trained), "and the cache replaced");
    }
}

#[test]
fn reference_scores_cover_locomotion_and_delayed_ids() {
    use qtbench_datasets::locomotion::collect::{cache_path, policy_fingerprint};
    use qtbench_datasets::locomotion::BehaviourPolicies;
    use qtbench_datasets::{reference_scores, reference_scores_with_cache, ReferenceScores};
    // The default policies take minutes to train; a cache entry for the default config with a
    // short run inside stands in for them (reference_scores only reads its scores).
    let dir = tempfile::tempdir().unwrap();
    let env = "walker2d-like-v0";
    let default = ArsConfig::for_env(env);
    let mut run = train_ars(env, &short_config(), 2, Some(1), None, &mut |_| {}).unwrap();
    run.env_id = env.to_string();
    run.config = default.clone();
    let reference = ReferenceScores {
        random: 1.5,
        expert: 801.5,
        episodes: 200,
        seed: 1,
    };
    let path = cache_path(dir.path(), env, &default);
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    let policies = BehaviourPolicies {
        run,
        reference,
        fingerprint: policy_fingerprint(env),
    };
    std::fs::write(&path, serde_json::to_string(&policies).unwrap()).unwrap();
    for id in [
        "walker2d-like-v0",
        "walker2d-like-v0-delayed",
        "walker2d-like-medium-replay-v0",
        "walker2d-like-medium-replay-v0-delayed",
    ] {
        let scores = reference_scores_with_cache(id, dir.path()).unwrap();
        assert_eq!(scores, reference, "{id}");
        assert!((scores.normalize(401.5) - 50.0).abs() < 1e-9);
    }
    // A delayed maze id has its dense twin's scores, and normalised scores work for both.
    let dense = reference_scores("maze2d-open-v0").unwrap();
    assert_eq!(reference_scores("maze2d-open-v0-delayed").unwrap(), dense);
    let half = (dense.random + dense.expert) / 2.0;
    let normalized = qtbench_datasets::normalized_score("maze2d-open-v0-delayed", half).unwrap();
    assert!((normalized - 50.0).abs() < 1e-9, "{normalized}");
    assert!(reference_scores("nowhere-like-v0").is_err());
}

#[test]
fn medium_replay_retraces_the_cached_run_to_its_medium_policy() {
    use qtbench_datasets::locomotion::LocomotionCollectConfig;
    use qtbench_datasets::locomotion::{behaviour_policies, collect_locomotion};
    let dir = tempfile::tempdir().unwrap();
    let id = LocomotionDatasetId::parse("hopper-like-medium-replay-v0").unwrap();
    let mut config = LocomotionCollectConfig::new(&id, 0);
    config.ars = ArsConfig {
        iterations: 10,
        eval_every: 2,
        eval_episodes: 2,
        ..short_config()
    };
    config.transitions = 5_000;
    let mut policies = behaviour_policies(
        &id.base_env_id,
        &config.ars,
        Some(dir.path()),
        2,
        &mut |_| {},
    )
    .unwrap();
    let medium = policies.medium_index(config.medium_fraction);
    assert!(medium > 0, "a medium checkpoint past the zero policy");
    let data = collect_locomotion(&id, &config, &policies, 2, &mut |_| {}).unwrap();
    assert!(!data.is_empty());
    // A cache whose medium policy is not where the replay ends is refused.
    policies.run.checkpoints[medium].policy.weights[0] += 1.0;
    let err = collect_locomotion(&id, &config, &policies, 2, &mut |_| {}).unwrap_err();
    assert!(
        matches!(err, qtbench_datasets::CollectError::ReplayDiverged { .. }),
        "{err}"
    );
}
