//! The same training on another backend (`--device`): built only with one of the features
//! `ndarray`, `vulkan`, `wgpu`, `cuda`. The device is `QTBENCH_TEST_DEVICE` (e.g. `wgpu:cpu` on
//! Mesa's lavapipe), else the first one compiled in.
#![cfg(any(
    feature = "ndarray",
    feature = "vulkan",
    feature = "wgpu",
    feature = "cuda"
))]

mod common;

use common::act_of as actions;

use burn::tensor::Device;
use qtbench_agent::{checkpoint, evaluate, DeviceChoice, EvalConfig, Selection, StateNormalizer};
use qtbench_agent::{Method, QtConfig, QtTrainer, SamplerConfig, WindowBatch, WindowSampler};

fn other_device() -> (DeviceChoice, Device) {
    let name = std::env::var("QTBENCH_TEST_DEVICE").unwrap_or_else(|_| {
        if cfg!(feature = "ndarray") {
            "ndarray".into()
        } else if cfg!(feature = "vulkan") {
            "vulkan:cpu".into()
        } else if cfg!(feature = "wgpu") {
            "wgpu:cpu".into()
        } else {
            "cuda".into()
        }
    });
    let choice: DeviceChoice = name.parse().unwrap();
    let device = choice.device().unwrap_or_else(|e| panic!("{e}"));
    (choice, device)
}

/// Windows of the training tests' synthetic dataset.
fn batches(n: usize) -> Vec<WindowBatch> {
    let (data, ranges) = common::synthetic();
    let config = SamplerConfig {
        context: 4,
        rtg_scale: 10.0,
        max_timestep: 100,
        timeouts_are_terminal: false,
    };
    let mut sampler = WindowSampler::from_transitions(&data, ranges, config, 0);
    (0..n).map(|_| sampler.sample(16)).collect()
}

/// A small QT without dropout (the masks are drawn differently off the host).
fn small_config() -> QtConfig {
    QtConfig::cpu_small(Method::Qt)
        .with_hidden(32)
        .with_critic_hidden(32)
        .with_context(4)
        .with_batch_size(16)
        .with_micro_batches(1)
        .with_dropout(0.0)
        .with_steps(8)
        .with_ema_start(2)
        .with_seed(3)
        .normalized()
}

/// Losses and actions agree with the CPU backend's within float tolerance, and a CPU
/// checkpoint loads on the device.
#[test]
fn qt_trains_on_the_other_device_as_on_the_cpu_and_loads_its_checkpoints() {
    let (choice, device) = other_device();
    let cpu = Device::flex();
    let config = small_config();
    let data = batches(8);
    let mut on_cpu = QtTrainer::new(config.clone(), 3, 2, &cpu);
    let dir = tempfile::tempdir().unwrap();
    checkpoint::save(&on_cpu, &0u8, &dir.path().join("start")).unwrap();
    let (mut on_device, _): (QtTrainer, u8) =
        checkpoint::load(&config, 3, 2, &device, &dir.path().join("start")).unwrap();
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-3 * (1.0 + a.abs().max(b.abs()));
    for batch in &data {
        let (m, n) = (on_cpu.train_step(batch), on_device.train_step(batch));
        for (name, a, b) in [
            ("bc_loss", m.bc_loss, n.bc_loss),
            ("critic_loss", m.critic_loss, n.critic_loss),
            ("mean_q", m.mean_q, n.mean_q),
        ] {
            assert!(
                close(a, b),
                "{choice}, step {}: {name} {a} on cpu, {b}",
                m.step
            );
        }
    }
    let (a, b) = (
        actions(&on_cpu, &data[0], &cpu),
        actions(&on_device, &data[0], &device),
    );
    let worst = |a: &[f32], b: &[f32]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    };
    assert!(
        worst(&a, &b) < 1e-3,
        "{choice}: actions differ by up to {}",
        worst(&a, &b)
    );
    // And back: the device's checkpoint loads on the CPU with the same actions.
    checkpoint::save(&on_device, &0u8, &dir.path().join("end")).unwrap();
    let (back, _): (QtTrainer, u8) =
        checkpoint::load(&config, 3, 2, &cpu, &dir.path().join("end")).unwrap();
    let back = actions(&back, &data[0], &cpu);
    assert!(
        worst(&back, &b) < 1e-4,
        "{choice}: reloaded on the cpu, {}",
        worst(&back, &b)
    );
}

/// Off the host, dropout masks come from the device's own generator, seeded per mask from the
/// run's stream: a mask there drops the expected fraction and repeats for a seed, and one seed
/// trains to the same losses twice, another seed to other losses.
#[test]
fn dropout_on_the_other_device_repeats_for_a_seed() {
    let (choice, device) = other_device();
    let mask = |seed: u64| {
        qtbench_agent::dropout::DropoutRng::seed_from_u64(seed)
            .device_mask::<2>(burn::tensor::Shape::new([200, 500]), 0.1, &device)
            .into_data()
            .try_to_vec::<f32>()
            .unwrap()
    };
    let (a, b, c) = (mask(3), mask(3), mask(4));
    assert_eq!(a, b, "{choice}: one seed, two masks");
    assert_ne!(a, c, "{choice}: two seeds, one mask");
    let kept = a.iter().filter(|&&m| m > 0.0).count() as f64 / a.len() as f64;
    assert!((kept - 0.9).abs() < 0.003, "{choice}: kept fraction {kept}");
    assert!(a.iter().all(|&m| m == 0.0 || (m - 1.0 / 0.9).abs() < 1e-6));

    let data = batches(4);
    let run = |seed: u64| {
        let config = small_config().with_dropout(0.1).with_seed(seed);
        let mut trainer = QtTrainer::new(config, 3, 2, &device);
        data.iter()
            .map(|batch| {
                let m = trainer.train_step(batch);
                [m.bc_loss, m.critic_loss]
            })
            .collect::<Vec<_>>()
    };
    let first = run(5);
    assert_eq!(first, run(5), "{choice}: seed 5 trained differently twice");
    assert_ne!(first, run(6), "{choice}: seeds 5 and 6 trained alike");
}

/// Evaluation's candidates run on the device: the same untrained networks, on the CPU and
/// on the device, steer the same umaze episodes over their first steps (float tolerance;
/// later the physics amplifies last-digit differences, as it would between two CPUs).
#[test]
fn evaluation_on_the_other_device_follows_the_cpu_episodes() {
    let (choice, device) = other_device();
    let cpu = Device::flex();
    let (s, a) = (4, 2);
    let on_cpu = QtTrainer::new(small_config(), s, a, &cpu);
    let dir = tempfile::tempdir().unwrap();
    checkpoint::save(&on_cpu, &0u8, &dir.path().join("start")).unwrap();
    let (on_device, _): (QtTrainer, u8) =
        checkpoint::load(&small_config(), s, a, &device, &dir.path().join("start")).unwrap();
    let normalizer = StateNormalizer {
        mean: vec![0.0; s],
        std: vec![1.0; s],
    };
    let reference = common::identity_reference();
    let config = EvalConfig {
        env_id: "maze2d-umaze-v1".into(),
        episodes: 2,
        seed: 7,
        context: 4,
        max_timestep: 100,
        rtg_targets: vec![2.0, 1.0, 0.5],
        rtg_scale: 10.0,
        selection: Selection::Argmax,
        delayed_reward: false,
    };
    let observed = |trainer: &QtTrainer, device: &Device| {
        let (policy, critic) = trainer.inference_models();
        let mut seen: Vec<Vec<Vec<f32>>> = Vec::new();
        evaluate(
            &policy,
            critic.as_ref(),
            &normalizer,
            &reference,
            &config,
            device,
            |_, observations| seen.push(observations.to_vec()),
        )
        .unwrap();
        seen
    };
    let (here, there) = (observed(&on_cpu, &cpu), observed(&on_device, &device));
    assert_eq!(here.len(), there.len(), "{choice}: episode lengths differ");
    for (t, (x, y)) in here.iter().zip(&there).take(20).enumerate() {
        for (u, v) in x.iter().flatten().zip(y.iter().flatten()) {
            assert!(
                (u - v).abs() < 1e-3,
                "{choice}, step {t}: {x:?} on cpu, {y:?}"
            );
        }
    }
}
