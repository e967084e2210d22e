//! Evaluation: episodes run side by side must each behave as if run alone, also when some end
//! early and leave the batch.

mod common;

use burn::tensor::Device;
use qtbench_agent::critic::CriticConfig;
use qtbench_agent::ctp::CtpConfig;
use qtbench_agent::{evaluate, EvalConfig, Selection, StateNormalizer};
use qtbench_datasets::ReferenceScores;

/// burn's device generator is process-wide, parameters are drawn lazily (at first use), and
/// the tests of this file run side by side: each holds this lock from seeding to its end, so
/// every test's networks are its own.
static DEVICE_RNG: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn device_rng() -> std::sync::MutexGuard<'static, ()> {
    DEVICE_RNG
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// An untrained one-block policy (H 16, one head, context `k`) and critics (H 16).
fn tiny_networks(
    s: usize,
    a: usize,
    k: usize,
    device: &Device,
) -> (qtbench_agent::ctp::Ctp, qtbench_agent::critic::TwinCritic) {
    let policy = CtpConfig::new(s, a)
        .with_hidden(16)
        .with_layers(1)
        .with_heads(1)
        .with_context(k)
        .init(device);
    (policy, CriticConfig::new(s, a).with_hidden(16).init(device))
}

#[test]
fn batched_episodes_match_episodes_run_alone() {
    let device = Device::default();
    let _rng = device_rng();
    device.seed(3);
    // An untrained policy on the hopper: episodes fall at different times.
    let (s, a) = (11, 3);
    let (policy, critic) = tiny_networks(s, a, 4, &device);
    let normalizer = StateNormalizer {
        mean: vec![0.0; s],
        // A small std magnifies the reset noise, so the untrained policy acts differently per episode.
        std: vec![0.002; s],
    };
    let reference = common::identity_reference();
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

/// An untrained policy and critic on umaze, with the evaluation protocol of `selection`.
fn umaze_setup(
    device: &Device,
) -> (
    qtbench_agent::ctp::Ctp,
    qtbench_agent::critic::TwinCritic,
    StateNormalizer,
    ReferenceScores,
    EvalConfig,
) {
    device.seed(5);
    let (s, a) = (4, 2);
    let (policy, critic) = tiny_networks(s, a, 3, device);
    let normalizer = StateNormalizer {
        mean: vec![2.0, 2.0, 0.0, 0.0],
        std: vec![1.0, 1.0, 1.0, 1.0],
    };
    let reference = common::identity_reference();
    let config = EvalConfig {
        env_id: "maze2d-umaze-dense-v1".into(),
        episodes: 2,
        seed: 4,
        context: 3,
        max_timestep: 1000,
        // Far-apart candidates, so the policy proposes clearly different actions.
        rtg_targets: vec![3000.0, -3000.0, 0.0],
        rtg_scale: 10.0,
        selection: Selection::Argmax,
        delayed_reward: false,
    };
    (policy, critic, normalizer, reference, config)
}

#[test]
fn evaluation_takes_the_candidate_with_the_highest_min_q() {
    use burn::tensor::{Bool, Int, Tensor, TensorData};
    use qtbench_envs::make;
    let device = Device::default();
    let _rng = device_rng();
    let (policy, critic, normalizer, reference, config) = umaze_setup(&device);
    let mut first_states = Vec::new();
    let result = evaluate(
        &policy,
        Some(&critic),
        &normalizer,
        &reference,
        &config,
        &device,
        |t, observations| {
            if t == 0 {
                first_states = observations.to_vec();
            }
        },
    )
    .unwrap();
    // By hand: each candidate's first action, min-Q of each, the argmax executed.
    let m = config.rtg_targets.len();
    // The choice counts cover every step of every episode, one entry per candidate.
    assert_eq!(result.chosen_candidates.len(), m);
    assert_eq!(
        result.chosen_candidates.iter().sum::<usize>(),
        result.episode_lengths.iter().sum::<usize>()
    );
    for (e, executed) in first_states.iter().enumerate() {
        let mut env = make(&config.env_id).unwrap();
        let obs = env.reset(Some(config.seed + e as u64));
        let mut norm = vec![0.0; 4];
        normalizer.normalize_into(&obs, &mut norm);
        let (k, rows) = (config.context, m);
        let mut states = vec![0.0f32; rows * k * 4];
        let mut rtg = vec![0.0f32; rows * k];
        let mut pad = vec![true; rows * k];
        for c in 0..m {
            let pos = c * k + k - 1;
            states[pos * 4..pos * 4 + 4].copy_from_slice(&norm);
            rtg[pos] = config.rtg_targets[c] / config.rtg_scale;
            pad[pos] = false;
        }
        let actions = policy.act(
            Tensor::from_data(TensorData::new(rtg, [rows, k, 1]), &device),
            Tensor::from_data(TensorData::new(states, [rows, k, 4]), &device),
            Tensor::from_data(
                TensorData::new(vec![0.0f32; rows * k * 2], [rows, k, 2]),
                &device,
            ),
            Tensor::<2, Int>::from_data(TensorData::new(vec![0i64; rows * k], [rows, k]), &device),
            Tensor::<2, Bool>::from_data(TensorData::new(pad, [rows, k]), &device),
        );
        let q: Vec<f32> = critic
            .min_q(
                Tensor::from_data(TensorData::new(norm.repeat(m), [m, 4]), &device),
                actions.clone(),
            )
            .into_data()
            .try_to_vec()
            .unwrap();
        let proposals: Vec<f32> = actions.into_data().try_to_vec().unwrap();
        let best = (0..m).max_by(|&i, &j| q[i].total_cmp(&q[j])).unwrap();
        let worst = (0..m).min_by(|&i, &j| q[i].total_cmp(&q[j])).unwrap();
        let step = |c: usize| {
            let mut env = make(&config.env_id).unwrap();
            env.reset(Some(config.seed + e as u64));
            env.step(&proposals[c * 2..c * 2 + 2]).unwrap().observation
        };
        assert_ne!(
            step(best),
            step(worst),
            "episode {e}: the candidates must differ"
        );
        assert_eq!(executed, &step(best), "episode {e}: Q {q:?}");
    }
}

#[test]
fn evaluation_gives_the_same_returns_on_one_and_two_threads() {
    let device = Device::default();
    let _rng = device_rng();
    let (policy, critic, normalizer, reference, config) = umaze_setup(&device);
    let run = |threads: usize, selection: Selection| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let config = EvalConfig {
            selection,
            ..config.clone()
        };
        pool.install(|| {
            evaluate(
                &policy,
                Some(&critic),
                &normalizer,
                &reference,
                &config,
                &device,
                |_, _| {},
            )
            .unwrap()
        })
    };
    for selection in [Selection::Argmax, Selection::Softmax] {
        let one = run(1, selection);
        let two = run(2, selection);
        assert_eq!(one.returns, two.returns, "{selection:?}");
        assert_eq!(one.episode_lengths, two.episode_lengths);
    }
    // Softmax sampling follows other candidates than the argmax at some steps.
    assert_ne!(
        run(1, Selection::Argmax).returns,
        run(1, Selection::Softmax).returns
    );
}

#[test]
fn returns_to_go_fall_by_the_scaled_reward_except_in_delayed_mode() {
    use burn::tensor::{Bool, Int, Tensor, TensorData};
    use qtbench_envs::make;
    let device = Device::default();
    let _rng = device_rng();
    let (policy, _, normalizer, reference, config) = umaze_setup(&device);
    let target = 300.0;
    let (k, scale) = (config.context, config.rtg_scale);
    let norm = |obs: &[f32]| {
        let mut out = vec![0.0; 4];
        normalizer.normalize_into(obs, &mut out);
        out
    };
    // The policy's action after the steps so far (states, earlier actions, RTGs), by hand.
    let act = |states: &[Vec<f32>], actions: &[Vec<f32>], rtgs: &[f32]| -> Vec<f32> {
        let (len, pad) = (states.len(), k - states.len());
        let mut w_states = vec![0.0f32; k * 4];
        let mut w_actions = vec![0.0f32; k * 2];
        let mut w_rtg = vec![0.0f32; k];
        let mut w_time = vec![0i64; k];
        let mut w_pad = vec![true; k];
        for j in 0..len {
            let pos = pad + j;
            w_states[pos * 4..pos * 4 + 4].copy_from_slice(&states[j]);
            if let Some(a) = actions.get(j) {
                w_actions[pos * 2..pos * 2 + 2].copy_from_slice(a);
            }
            w_rtg[pos] = rtgs[j];
            w_time[pos] = j as i64;
            w_pad[pos] = false;
        }
        policy
            .act(
                Tensor::from_data(TensorData::new(w_rtg, [1, k, 1]), &device),
                Tensor::from_data(TensorData::new(w_states, [1, k, 4]), &device),
                Tensor::from_data(TensorData::new(w_actions, [1, k, 2]), &device),
                Tensor::<2, Int>::from_data(TensorData::new(w_time, [1, k]), &device),
                Tensor::<2, Bool>::from_data(TensorData::new(w_pad, [1, k]), &device),
            )
            .into_data()
            .try_to_vec()
            .unwrap()
    };
    for delayed in [false, true] {
        let config = EvalConfig {
            episodes: 1,
            rtg_targets: vec![target],
            delayed_reward: delayed,
            ..config.clone()
        };
        let mut seen = Vec::new();
        evaluate(
            &policy,
            None,
            &normalizer,
            &reference,
            &config,
            &device,
            |t, obs| {
                if t < 2 {
                    seen.push(obs[0].clone());
                }
            },
        )
        .unwrap();
        let mut env = make(&config.env_id).unwrap();
        let o0 = env.reset(Some(config.seed));
        let r = target / scale;
        let a0 = act(&[norm(&o0)], &[], &[r]);
        let step = env.step(&a0).unwrap();
        assert_eq!(seen[0], step.observation);
        assert!(step.reward > 0.0, "the dense maze pays every step");
        // The second step's RTG: the target less the first reward / scale, or unchanged.
        let (decremented, kept) = (r - step.reward / scale, r);
        let (rtg1, other) = if delayed {
            (kept, decremented)
        } else {
            (decremented, kept)
        };
        let states = [norm(&o0), norm(&step.observation)];
        let a1 = act(&states, std::slice::from_ref(&a0), &[r, rtg1]);
        assert_ne!(a1, act(&states, &[a0], &[r, other]), "the RTG must matter");
        let next = env.step(&a1).unwrap();
        assert_eq!(seen[1], next.observation, "delayed {delayed}");
    }
}
