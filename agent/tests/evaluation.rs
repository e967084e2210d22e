//! Evaluation: episodes run side by side must each behave as if run alone, also when some end
//! early and leave the batch.

use burn::tensor::Device;
use qtbench_agent::critic::CriticConfig;
use qtbench_agent::ctp::CtpConfig;
use qtbench_agent::{evaluate, EvalConfig, Selection, StateNormalizer};
use qtbench_datasets::ReferenceScores;

#[test]
fn batched_episodes_match_episodes_run_alone() {
    let device = Device::default();
    device.seed(3);
    // An untrained policy on the hopper: episodes fall at different times.
    let (s, a) = (11, 3);
    let policy = CtpConfig::new(s, a)
        .with_hidden(16)
        .with_layers(1)
        .with_heads(1)
        .with_context(4)
        .init(&device);
    let critic = CriticConfig::new(s, a).with_hidden(16).init(&device);
    let normalizer = StateNormalizer {
        mean: vec![0.0; s],
        // A small std magnifies the reset noise, so the untrained policy acts differently per episode.
        std: vec![0.002; s],
    };
    let reference = ReferenceScores {
        random: 0.0,
        expert: 100.0,
        episodes: 1,
        seed: 0,
    };
    let config = |episodes: usize, seed: u64| EvalConfig {
        env_id: "hopper-like-v0".into(),
        episodes,
        seed,
        context: 4,
        max_timestep: 1000,
        rtg_targets: vec![3600.0, 1800.0],
        rtg_scale: 1000.0,
        selection: Selection::Argmax,
        delayed_reward: false,
    };
    let run = |c: EvalConfig| {
        evaluate(
            &policy,
            Some(&critic),
            &normalizer,
            &reference,
            &c,
            &device,
            |_, _| {},
        )
        .unwrap()
    };
    let together = run(config(4, 10));
    let lengths = &together.episode_lengths;
    assert!(
        lengths.iter().any(|&l| l != lengths[0]),
        "the test needs episodes of different lengths: {lengths:?}"
    );
    for (e, &length) in lengths.iter().enumerate() {
        let alone = run(config(1, 10 + e as u64));
        assert_eq!(alone.episode_lengths[0], length, "episode {e}");
        let (x, y) = (alone.returns[0], together.returns[e]);
        assert!(
            (x - y).abs() < 1e-6 * (1.0 + x.abs()),
            "episode {e}: {x} vs {y}"
        );
    }
}
