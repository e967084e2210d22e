//! The objectives as training really runs them: the actor step through `QtTrainer::train_step`,
//! the critic's targets on the windows `train` samples, the per-task settings and schedules.

mod common;

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use common::flat;
use qtbench_agent::presets::{task_hyperparameters, SPARSE_REWARD_ETA};
use qtbench_agent::targets::{bellman_targets, TargetKind};
use qtbench_agent::BatchTensors;
use qtbench_agent::{Method, QtConfig, QtTrainer, WindowBatch, WindowSampler};
use qtbench_datasets::format::{GeneratorInfo, Manifest, ReferenceScores, TrajectorySplit};
use qtbench_datasets::{RewardRelabel, Transitions};

/// Trajectories of `len` steps in a 3-D state space with reward `reward(traj, t)`; even ones
/// end in a terminal state, odd ones at a time limit.
fn trajectories(count: usize, len: usize, reward: impl Fn(usize, usize) -> f32) -> Transitions {
    let mut data = Transitions::new(3, 2);
    for traj in 0..count {
        for t in 0..len {
            let x = [
                (traj as f32 * 0.3 + t as f32 * 0.1).sin(),
                (t as f32 * 0.5).cos(),
                traj as f32 / count as f32,
            ];
            data.observations.extend(x);
            data.next_observations.extend(x);
            data.actions
                .extend([(0.8 * x[0]).tanh(), (0.5 * x[2] - 0.2 * x[1]).tanh()]);
            data.rewards.push(reward(traj, t));
            data.terminals.push(t + 1 == len && traj % 2 == 0);
            data.timeouts.push(t + 1 == len && traj % 2 == 1);
            data.goal_switches.push(false);
        }
    }
    data
}

fn ranges(count: usize, len: usize) -> Vec<std::ops::Range<usize>> {
    (0..count).map(|i| i * len..(i + 1) * len).collect()
}

fn tiny_qt() -> QtConfig {
    QtConfig::cpu_small(Method::Qt)
        .with_hidden(16)
        .with_layers(1)
        .with_critic_hidden(16)
        .with_context(4)
        .with_batch_size(16)
        .with_micro_batches(1)
        .with_dropout(0.0)
        .with_steps(100)
        .with_seed(11)
        .normalized()
}

/// Masked mean of `q` `[B·K, 1]` over the batch's real steps.
fn masked_mean(q: Tensor<2>, batch: &WindowBatch) -> f64 {
    let values = q.into_data().try_to_vec::<f32>().unwrap();
    let valid: f32 = batch.mask.iter().sum();
    values
        .iter()
        .zip(&batch.mask)
        .map(|(q, m)| (q * m) as f64)
        .sum::<f64>()
        / valid as f64
}

#[test]
fn the_actor_step_climbs_the_critic_and_reports_the_normalised_q_term() {
    let device = Device::flex();
    let data = trajectories(20, 10, |traj, t| (traj % 3) as f32 + 0.1 * t as f32);
    // A large η and a loose clip: the Q term decides where one step moves the policy.
    let eta = 50.0;
    let config = tiny_qt()
        .with_eta(eta)
        .with_grad_norm(1e9)
        .with_learning_rate(1e-3)
        .with_lr_decay(false);
    let mut sampler =
        WindowSampler::from_transitions(&data, ranges(20, 10), config.sampler_config(), 1);
    let mut trainer = QtTrainer::new(config, 3, 2, &device);
    let batch = sampler.sample(16);
    let windows = BatchTensors::new(&batch, &device);
    let [b, k, s] = windows.states.dims();
    let before = windows.predict_with(&trainer.policy.valid());
    let metrics = trainer.train_step(&batch);
    // The actor step read the critics as they are after this step's critic update.
    let critic = trainer.critic.valid();
    let q_at = |actions: Tensor<3>| {
        let (q1, q2) = critic.forward(
            windows.states.clone().reshape([b * k, s]),
            actions.reshape([b * k, 2]),
        );
        [
            masked_mean(q1.clone(), &batch),
            masked_mean(q2.clone(), &batch),
            masked_mean(q1.abs(), &batch),
            masked_mean(q2.abs(), &batch),
        ]
    };
    let [q1, q2, abs1, abs2] = q_at(before.clone());
    // (i, j) is a random order of the two critics: the reported numbers fit exactly one.
    let orders = [(q1, abs2, 0usize), (q2, abs1, 1)];
    let (qi, abs_qj, i) = orders
        .into_iter()
        .find(|(qi, _, _)| (qi - metrics.mean_q).abs() < 1e-4 * (1.0 + qi.abs()))
        .unwrap_or_else(|| panic!("mean Q {} is neither Q1 {q1} nor Q2 {q2}", metrics.mean_q));
    let q_term = -qi / abs_qj;
    assert!(
        (metrics.q_loss - q_term).abs() < 1e-4 * (1.0 + q_term.abs()),
        "Q term {} vs −mean Q_i / mean|Q_j| = {q_term}",
        metrics.q_loss
    );
    let with_eta = metrics.actor_loss - metrics.bc_loss;
    assert!(
        (with_eta - eta * q_term).abs() < 1e-3 * (1.0 + (eta * q_term).abs()),
        "actor loss − L_DT = {with_eta}, η·Q term = {}",
        eta * q_term
    );
    // One step moved the policy's actions up that critic's slope.
    let after = windows.predict_with(&trainer.policy.valid());
    let q_after = q_at(after.clone())[i];
    assert!(
        q_after > qi,
        "Q_{} at the policy's actions: {qi} -> {q_after}",
        i + 1
    );
    let moved: f32 = (after - before).abs().max().into_scalar();
    assert!(moved > 1e-4, "the policy did not move ({moved})");
}

#[test]
fn the_reported_critic_loss_is_both_critics_weighted_squared_error_before_the_step() {
    let device = Device::flex();
    let data = trajectories(20, 10, |traj, t| (traj % 3) as f32 + 0.1 * t as f32);
    let config = tiny_qt();
    let mut sampler =
        WindowSampler::from_transitions(&data, ranges(20, 10), config.sampler_config(), 2);
    let mut trainer = QtTrainer::new(config.clone(), 3, 2, &device);
    // A few steps first, so that online and target critics differ.
    for _ in 0..3 {
        let batch = sampler.sample(16);
        trainer.train_step(&batch);
    }
    let batch = sampler.sample(16);
    let windows = BatchTensors::new(&batch, &device);
    let [b, k, _] = windows.states.dims();
    let flat = |t: Tensor<3>| {
        let width = t.dims()[2];
        t.reshape([b * k, width])
    };
    let next_actions = windows.predict_with(&trainer.ema_policy.valid());
    let bootstrap = trainer
        .critic_target
        .valid()
        .min_q(flat(windows.states.clone()), flat(next_actions))
        .reshape([b, k]);
    let (targets, weights) = bellman_targets(
        config.target,
        config.discount,
        windows.rewards.clone(),
        windows.dones.clone(),
        windows.mask.clone(),
        bootstrap,
    );
    let (q1, q2) = trainer
        .critic
        .valid()
        .forward(flat(windows.states.clone()), flat(windows.actions.clone()));
    let to_vec = |t: Tensor<2>| t.into_data().try_to_vec::<f32>().unwrap();
    let (y, w) = (to_vec(targets), to_vec(weights));
    let (q1, q2) = (to_vec(q1), to_vec(q2));
    assert!(
        w.contains(&0.0) && w.iter().any(|&w| w > 0.0),
        "the batch should hold positions with and without a target: {w:?}"
    );
    let squared: f64 = (0..b * k)
        .map(|i| w[i] as f64 * ((q1[i] - y[i]).powi(2) + (q2[i] - y[i]).powi(2)) as f64)
        .sum();
    let want = squared / w.iter().map(|&w| w as f64).sum::<f64>().max(1.0);
    let metrics = trainer.train_step(&batch);
    assert!(
        (metrics.critic_loss - want).abs() < 1e-4 * (1.0 + want.abs()),
        "reported critic loss {} vs Σ w·((Q1−y)² + (Q2−y)²) / Σ w = {want}",
        metrics.critic_loss
    );
}

#[test]
fn the_reported_actor_losses_are_the_masked_imitation_and_next_state_errors() {
    let device = Device::flex();
    let data = trajectories(20, 10, |traj, t| (traj % 3) as f32 + 0.1 * t as f32);
    // Without the Q term (switched off, or at η 0) the actor loss is L_DT + λ·L_state alone.
    for (train_with_q, eta) in [(false, 5.0), (true, 0.0)] {
        let config = tiny_qt()
            .with_state_loss_weight(0.5)
            .with_train_with_q(train_with_q)
            .with_eta(eta);
        let mut sampler =
            WindowSampler::from_transitions(&data, ranges(20, 10), config.sampler_config(), 3);
        let mut trainer = QtTrainer::new(config.clone(), 3, 2, &device);
        trainer.train_step(&sampler.sample(16));
        let batch = sampler.sample(16);
        let windows = BatchTensors::new(&batch, &device);
        let output = windows.forward_with(&trainer.policy.valid(), None);
        let to_vec = |t: Tensor<3>| t.into_data().try_to_vec::<f32>().unwrap();
        let actions = to_vec(output.actions);
        let next_states = to_vec(output.next_states.expect("a next-state head"));
        let (data_actions, data_states) = (to_vec(windows.actions), to_vec(windows.states));
        let (k, s, a) = (batch.context, 3, 2);
        let mask = &batch.mask;
        assert!(mask.contains(&0.0), "the batch should hold padding");
        let mean_sq = |x: &[f32], y: &[f32]| {
            x.iter()
                .zip(y)
                .map(|(x, y)| ((x - y) as f64).powi(2))
                .sum::<f64>()
                / x.len() as f64
        };
        let (mut bc, mut state, mut pairs) = (0.0, 0.0, 0.0);
        for i in 0..mask.len() {
            bc += mask[i] as f64 * mean_sq(&actions[i * a..][..a], &data_actions[i * a..][..a]);
            if (i + 1) % k != 0 {
                let pair = (mask[i] * mask[i + 1]) as f64;
                pairs += pair;
                state +=
                    pair * mean_sq(&next_states[i * s..][..s], &data_states[(i + 1) * s..][..s]);
            }
        }
        let valid: f64 = mask.iter().map(|&m| m as f64).sum();
        let (bc, state) = (bc / valid, state / pairs);
        let metrics = trainer.train_step(&batch);
        assert_eq!(metrics.step, 1, "the step's index");
        let close = |x: f64, y: f64| (x - y).abs() < 1e-4 * (1.0 + y.abs());
        let case = format!("train_with_q {train_with_q}, η {eta}");
        assert!(
            close(metrics.bc_loss, bc),
            "{case}: L_DT {} vs {bc}",
            metrics.bc_loss
        );
        assert!(
            close(metrics.state_loss, state),
            "{case}: L_state {} vs {state}",
            metrics.state_loss
        );
        assert_eq!(metrics.q_loss, 0.0, "{case}: no Q term");
        assert!(
            close(metrics.actor_loss, bc + 0.5 * state),
            "{case}: actor loss {} vs L_DT + λ·L_state = {}",
            metrics.actor_loss,
            bc + 0.5 * state
        );
    }
}

/// n-step targets of the windows that end each trajectory, bootstrapped from a constant.
fn final_windows(config: &QtConfig, kind: TargetKind) -> (Vec<f32>, Vec<f32>, WindowBatch) {
    let (count, len) = (2, 6);
    // Delayed rewards: trajectory 0 (terminal) pays 8 at its end, trajectory 1 (time limit) 5.
    let data = trajectories(count, len, |traj, t| match (traj, t + 1 == len) {
        (0, true) => 8.0,
        (1, true) => 5.0,
        _ => 0.0,
    });
    let sampler =
        WindowSampler::from_transitions(&data, ranges(count, len), config.sampler_config(), 0);
    let k = config.context;
    let batch = sampler.windows(&[(0, len - k), (1, len - k)]);
    let device = Device::flex();
    let t2 = |v: &[f32]| Tensor::<2>::from_data(TensorData::new(v.to_vec(), [2, k]), &device);
    let bootstrap =
        Tensor::<2>::from_data(TensorData::new(vec![1000.0f32; 2 * k], [2, k]), &device);
    let (targets, weights) = bellman_targets(
        kind,
        config.discount,
        t2(&batch.rewards),
        t2(&batch.dones),
        t2(&batch.mask),
        bootstrap,
    );
    (
        targets.into_data().try_to_vec().unwrap(),
        weights.into_data().try_to_vec().unwrap(),
        batch,
    )
}

#[test]
fn delayed_windows_ending_at_a_timeout_or_a_terminal_both_learn_the_final_reward() {
    let delayed = tiny_qt().with_delayed_reward(true);
    let k = delayed.context;
    let gamma = delayed.discount;
    let (targets, weights, batch) = final_windows(&delayed, TargetKind::NStep);
    for (row, r_last) in [(0usize, 8.0f32), (1, 5.0)] {
        assert_eq!(
            batch.dones[row * k + k - 1],
            1.0,
            "row {row}: the episode's end is its reward's end"
        );
        for t in 0..k {
            let want = gamma.powi((k - 1 - t) as i32) * r_last;
            let got = targets[row * k + t];
            assert!(
                (got - want).abs() < 1e-4,
                "row {row} position {t}: {got} vs {want}"
            );
            assert_eq!(
                weights[row * k + t],
                1.0,
                "row {row} position {t} is trained"
            );
        }
    }
    // Dense data: a time limit is no terminal, so that window bootstraps past its end.
    let dense = tiny_qt();
    let (targets, weights, _) = final_windows(&dense, TargetKind::NStep);
    assert!(targets[k..].iter().all(|&y| y > 500.0), "{targets:?}");
    assert_eq!(weights[2 * k - 1], 0.0);
    assert_eq!(
        weights[k - 1],
        1.0,
        "the terminal's reward is still learned"
    );
    // The official target never trains the last position and drops r_L there.
    let (targets, weights, _) = final_windows(&delayed, TargetKind::NStepOfficial);
    assert_eq!(weights[k - 1], 0.0);
    assert_eq!(weights[2 * k - 1], 0.0);
    assert!(targets.iter().all(|&y| y == 0.0), "{targets:?}");
}

fn manifest(dataset: &str, delayed: bool, expert: f64) -> Manifest {
    let env_id = if delayed {
        format!("{dataset}-delayed")
    } else {
        dataset.to_string()
    };
    Manifest {
        format_version: qtbench_datasets::format::FORMAT_VERSION,
        dataset: env_id.clone(),
        env_id,
        generator: GeneratorInfo::current("maze2d-waypoint-planner", serde_json::json!({})),
        seed: 0,
        transitions: 1,
        observation_dim: 4,
        action_dim: 2,
        episodes: 1,
        goal_segments: 1,
        trajectory_split: TrajectorySplit::Timeouts,
        reference_scores: ReferenceScores {
            random: 0.0,
            expert,
            episodes: 1,
            seed: 0,
        },
        reward_relabel: if delayed {
            RewardRelabel::Delayed
        } else {
            RewardRelabel::None
        },
        data_file: String::new(),
        sha256: String::new(),
        created_by: "test".into(),
        manifest_sha256: None,
    }
}

#[test]
fn task_hyperparameters_follow_tables_9_and_10() {
    // (dataset, dense η, grad norm, RTG scale, first RTG target at expert return 1000)
    let cases = [
        ("maze2d-open-v0", 0.01, 9.0, 10.0, 300.0),
        ("maze2d-umaze-v1", 5.0, 20.0, 10.0, 300.0),
        ("maze2d-medium-dense-v1", 5.0, 9.0, 10.0, 300.0),
        ("maze2d-large-v1", 4.0, 9.0, 10.0, 300.0),
        ("hopper-like-medium-v0", 1.0, 9.0, 1000.0, 1110.0),
        ("hopper-like-medium-replay-v0", 3.0, 9.0, 1000.0, 1110.0),
        (
            "halfcheetah-like-medium-replay-v0",
            5.0,
            15.0,
            1000.0,
            990.0,
        ),
        (
            "halfcheetah-like-medium-expert-v0",
            2.5,
            15.0,
            1000.0,
            990.0,
        ),
        ("walker2d-like-medium-v0", 2.0, 5.0, 1000.0, 1090.0),
        ("walker2d-like-medium-replay-v0", 2.0, 5.0, 1000.0, 1090.0),
    ];
    for (dataset, eta, grad_norm, scale, first_target) in cases {
        for delayed in [false, true] {
            let hyper = task_hyperparameters(&manifest(dataset, delayed, 1000.0));
            let want_eta = if delayed { SPARSE_REWARD_ETA } else { eta };
            assert_eq!(hyper.eta, want_eta, "{dataset} delayed {delayed}");
            assert_eq!(hyper.grad_norm, grad_norm, "{dataset}");
            assert_eq!(hyper.rtg_scale, scale, "{dataset}");
            assert!(
                (hyper.rtg_targets[0] - first_target).abs() < 1e-3,
                "{dataset}: {:?}",
                hyper.rtg_targets
            );
            assert_eq!(hyper.delayed_reward, delayed, "{dataset}");
        }
        // Either marker alone makes a dataset delayed: a relabelled manifest under a plain id,
        // and a `-delayed` env id whose manifest does not record the relabel.
        let mut relabelled_only = manifest(dataset, false, 1000.0);
        relabelled_only.reward_relabel = RewardRelabel::Delayed;
        let mut id_only = manifest(dataset, true, 1000.0);
        id_only.reward_relabel = RewardRelabel::None;
        for (marker, one_marker) in [("relabel", relabelled_only), ("env id", id_only)] {
            let hyper = task_hyperparameters(&one_marker);
            assert!(hyper.delayed_reward, "{dataset}: {marker} alone");
            assert_eq!(hyper.eta, SPARSE_REWARD_ETA, "{dataset}: {marker} alone");
        }
    }
    assert_eq!(SPARSE_REWARD_ETA, 0.01);
}

#[test]
fn learning_rate_schedules_and_optimisers_per_method() {
    // QT: the official cosine (T_max 500 iterations of 1000 steps, stepped per iteration),
    // whatever the run's length; Adam with coupled L2 decay, ε 1e-8.
    let qt = QtConfig::cpu_small(Method::Qt).with_steps(1000);
    assert!(!qt.decoupled_weight_decay);
    assert_eq!(qt.adam_epsilon, 1e-8);
    let cosine = |iteration: f64| 1.5e-4 * (1.0 + (std::f64::consts::PI * iteration / 500.0).cos());
    assert!((qt.learning_rate_at(0) - 3e-4).abs() < 1e-12);
    assert!(
        (qt.learning_rate_at(999) - 3e-4).abs() < 1e-12,
        "constant within an iteration"
    );
    assert!((qt.learning_rate_at(1000) - cosine(1.0)).abs() < 1e-12);
    // Where the official runs stop: maze2d after 51 iterations (97 %), gym after 101 (90 %).
    assert!((qt.learning_rate_at(51_500) - cosine(51.0)).abs() < 1e-12);
    assert!((qt.learning_rate_at(101_000) / 3e-4 - 0.9027).abs() < 1e-3);
    assert!((qt.learning_rate_at(250_000) - 1.5e-4).abs() < 1e-12);
    assert!(qt.learning_rate_at(500_000).abs() < 1e-15);
    assert!(qt.learning_rate_at(900_000).abs() < 1e-15);
    assert_eq!(
        qt.clone().with_baseline_optimisation(),
        qt,
        "QT keeps its settings"
    );
    // DT and BC: the Decision Transformer paper's AdamW 1e-4, clip 0.25, warm-up then constant;
    // the 10k-step warm-up is a tenth of the run below DT's 100k steps.
    for method in [Method::Dt, Method::Bc] {
        let short = QtConfig::cpu_small(method)
            .with_steps(5000)
            .with_baseline_optimisation();
        assert!(short.decoupled_weight_decay && !short.lr_decay);
        assert_eq!((short.grad_norm, short.actor_weight_decay), (0.25, 1e-4));
        assert_eq!(short.warmup_steps, 500);
        assert!((short.learning_rate_at(0) - 1e-4 / 500.0).abs() < 1e-15);
        assert!((short.learning_rate_at(249) - 0.5e-4).abs() < 1e-15);
        assert!((short.learning_rate_at(499) - 1e-4).abs() < 1e-15);
        assert!((short.learning_rate_at(4999) - 1e-4).abs() < 1e-15);
        let long = QtConfig::cpu_small(method)
            .with_steps(300_000)
            .with_baseline_optimisation();
        assert_eq!(long.warmup_steps, 10_000);
    }
}

#[test]
fn normalising_keeps_qt_candidates_and_gives_a_return_free_policy_one() {
    let qt = QtConfig::for_method(Method::Qt);
    assert!(qt.rtg_targets.len() > 1, "QT keeps its candidate RTGs");
    assert!(qt.train_with_q && qt.infer_with_q && qt.eta > 0.0 && qt.condition_on_return);
    // From a config that was never normalised: a return-free QT policy proposes one action
    // whatever the RTG, so one candidate; it still trains with Q (Table 3's BC + Q rows).
    let free = QtConfig::new()
        .with_method(Method::Qt)
        .with_condition_on_return(false)
        .normalized();
    assert_eq!(free.rtg_targets.len(), 1);
    assert!(free.train_with_q && free.uses_critic());
    // The critics train when either side of QT uses them.
    assert!(qt.clone().with_train_with_q(false).uses_critic());
    assert!(qt.clone().with_infer_with_q(false).uses_critic());
    assert!(!qt
        .with_train_with_q(false)
        .with_infer_with_q(false)
        .uses_critic());
}

/// The policy's optimiser seen where a parameter gets no gradient (timestep rows that no
/// window visits): official QT's Adam with coupled L2 decay steps on g = λθ alone, which
/// Adam's first step normalises to lr·g/(|g| + ε), about lr·sign(θ); DT's AdamW shrinks θ by
/// lr·λ·θ; without decay the rows stay.
#[test]
fn the_policy_optimiser_decays_weights_coupled_for_qt_and_decoupled_for_adamw() {
    let device = Device::flex();
    let data = trajectories(6, 8, |_, t| t as f32);
    let (hidden, seen) = (16, 8);
    let unseen_rows = |config: QtConfig| {
        let mut sampler =
            WindowSampler::from_transitions(&data, ranges(6, 8), config.sampler_config(), 3);
        let rows = config.max_timestep;
        let mut trainer = QtTrainer::new(config, 3, 2, &device);
        let table = |trainer: &QtTrainer| {
            let mut p = PerParam(Vec::new());
            trainer.policy.visit(&mut p);
            let mut tables = p.0.into_iter().filter(|v| v.len() == rows * hidden);
            let table = tables.next().expect("the timestep table");
            assert!(tables.next().is_none(), "one parameter of that size");
            table[seen * hidden..].to_vec()
        };
        let before = table(&trainer);
        trainer.train_step(&sampler.sample(16));
        (before, table(&trainer))
    };
    let lr = 3e-4f64;
    let (before, after) = unseen_rows(tiny_qt());
    let (lambda, epsilon) = (1e-4f64, 1e-8f64);
    assert_eq!(tiny_qt().actor_weight_decay, lambda);
    for (x0, x1) in before.iter().zip(&after) {
        let g = lambda * *x0 as f64;
        let expected = *x0 as f64 - lr * g / (g.abs() + epsilon);
        assert!(
            (*x1 as f64 - expected).abs() < 1e-6,
            "coupled: {x0} -> {x1}, expected {expected}"
        );
    }
    let (before, after) = unseen_rows(
        tiny_qt()
            .with_decoupled_weight_decay(true)
            .with_actor_weight_decay(0.1),
    );
    for (x0, x1) in before.iter().zip(&after) {
        let expected = *x0 as f64 * (1.0 - lr * 0.1);
        assert!(
            (*x1 as f64 - expected).abs() < 1e-6 * (1.0 + expected.abs()),
            "decoupled: {x0} -> {x1}, expected {expected}"
        );
    }
    assert!(before.iter().zip(&after).any(|(a, b)| a != b));
    let (before, after) = unseen_rows(tiny_qt().with_actor_weight_decay(0.0));
    assert_eq!(before, after, "no decay: no gradient, no step");
}

#[test]
fn micro_batches_run_on_host_threads_only() {
    let config = QtConfig::cpu_small(Method::Qt).with_micro_batches(3);
    assert_eq!(config.clone().placed_on_host(true).micro_batches, 3);
    assert_eq!(config.placed_on_host(false).micro_batches, 1);
}

#[test]
fn the_ema_policy_follows_from_its_start_every_period() {
    let device = Device::flex();
    let data = trajectories(10, 8, |_, t| t as f32);
    let config = tiny_qt().with_ema_start(3).with_ema_every(2);
    let mut sampler =
        WindowSampler::from_transitions(&data, ranges(10, 8), config.sampler_config(), 2);
    let mut trainer = QtTrainer::new(config, 3, 2, &device);
    let probe = sampler.sample(4);
    let windows = BatchTensors::new(&probe, &device);
    let ema_actions = |trainer: &QtTrainer| -> Vec<f32> {
        windows
            .predict_with(&trainer.ema_policy)
            .into_data()
            .try_to_vec()
            .unwrap()
    };
    let mut previous = ema_actions(&trainer);
    // Steps 0..=8: the EMA moves at steps 4, 6 and 8 (from step 3 on, every second step).
    for step in 0..=8usize {
        trainer.train_step(&sampler.sample(16));
        let now = ema_actions(&trainer);
        let moved = now != previous;
        assert_eq!(moved, step >= 3 && step % 2 == 0, "step {step}");
        previous = now;
    }
}

#[test]
fn delayed_maze_returns_to_go_through_the_sampler_equal_hand_sums() {
    use qtbench_datasets::{collect, CollectOptions, Dataset};
    let options = CollectOptions {
        transitions: Some(1_500),
        seed: 3,
        ..Default::default()
    };
    let (manifest, transitions) =
        collect("maze2d-umaze-dense-v1-delayed", &options, &mut |_| {}).unwrap();
    let dataset = Dataset {
        manifest,
        transitions,
        dir: std::path::PathBuf::new(),
    };
    let mut config = tiny_qt().with_delayed_reward(true);
    config.rtg_scale = 10.0;
    let sampler = WindowSampler::new(&dataset, config.sampler_config(), 0);
    let data = &dataset.transitions;
    // One trajectory per 300-step episode, not per goal segment.
    let episodes = sampler.trajectories().to_vec();
    assert_eq!(episodes.len(), 5);
    for (i, range) in episodes.iter().enumerate() {
        assert_eq!(range.len(), 300);
        let episode_return: f64 = data.rewards[range.clone()].iter().map(|&r| r as f64).sum();
        assert!(episode_return > 0.0);
        for t in range.clone() {
            let hand: f64 = data.rewards[t..range.end].iter().map(|&r| r as f64).sum();
            // Delayed: every step of the episode sees the episode's whole return ahead of it.
            assert!((hand - episode_return).abs() < 1e-9);
            let rtg = sampler.returns_to_go()[t] as f64;
            assert!(
                (rtg - hand).abs() < 1e-3 * (1.0 + hand),
                "episode {i} step {t}: {rtg} vs {hand}"
            );
        }
        // And a window ending the episode scales it and marks the end of the reward.
        let k = config.context;
        let w = sampler.windows(&[(i, range.len() - k)]);
        assert!(
            (w.returns_to_go[0] as f64 - episode_return / 10.0).abs()
                < 1e-4 * (1.0 + episode_return)
        );
        assert_eq!(w.dones[k - 1], 1.0);
    }
}

#[test]
fn train_step_moves_the_target_critics_by_polyak_and_the_ema_policy_from_its_start() {
    let device = Device::flex();
    let data = trajectories(12, 8, |traj, t| (traj % 2) as f32 + 0.2 * t as f32);
    let config = tiny_qt()
        .with_tau(0.1)
        .with_ema_decay(0.7)
        .with_ema_start(2)
        .with_ema_every(2);
    let mut sampler =
        WindowSampler::from_transitions(&data, ranges(12, 8), config.sampler_config(), 4);
    let mut trainer = QtTrainer::new(config, 3, 2, &device);
    let ema_at_start = flat(&trainer.ema_policy);
    for step in 0..4 {
        let (target_before, ema_before) = (flat(&trainer.critic_target), flat(&trainer.ema_policy));
        trainer.train_step(&sampler.sample(16));
        // φ' ← (1 − τ)·φ' + τ·φ with the critic as this step left it.
        let critic = flat(&trainer.critic);
        for ((new, old), online) in flat(&trainer.critic_target)
            .iter()
            .zip(&target_before)
            .zip(&critic)
        {
            let expected = 0.9 * old + 0.1 * online;
            assert!(
                (new - expected).abs() < 1e-5 * (1.0 + expected.abs()),
                "step {step}: target {new} vs {expected}"
            );
        }
        let ema = flat(&trainer.ema_policy);
        if step < 2 {
            assert_eq!(ema, ema_at_start, "the EMA policy waits for ema_start");
        } else if step % 2 == 1 {
            assert_eq!(ema, ema_before, "step {step}: the EMA moves every 2nd step");
        } else {
            let policy = flat(&trainer.policy);
            for ((new, old), online) in ema.iter().zip(&ema_before).zip(&policy) {
                let expected = 0.7 * old + 0.3 * online;
                assert!((new - expected).abs() < 1e-5 * (1.0 + expected.abs()));
            }
            assert_ne!(ema, ema_before);
        }
    }
}

/// Each float parameter of a module as its own vector, in visiting order.
struct PerParam(Vec<Vec<f32>>);
impl burn::module::ModuleVisitor for PerParam {
    fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<Tensor<D>>) {
        self.0
            .push(param.val().into_data().try_to_vec::<f32>().unwrap());
    }
}

#[test]
fn every_parameter_of_the_policy_and_critics_trains() {
    let device = Device::flex();
    let data = trajectories(12, 8, |traj, t| (traj % 2) as f32 + 0.2 * t as f32);
    let config = tiny_qt().with_state_loss_weight(1.0);
    let mut sampler =
        WindowSampler::from_transitions(&data, ranges(12, 8), config.sampler_config(), 2);
    let mut trainer = QtTrainer::new(config, 3, 2, &device);
    let params = |m: &dyn Fn(&mut PerParam)| {
        let mut p = PerParam(Vec::new());
        m(&mut p);
        p.0
    };
    let policy_before = params(&|p| trainer.policy.visit(p));
    let critic_before = params(&|p| trainer.critic.visit(p));
    for _ in 0..3 {
        trainer.train_step(&sampler.sample(16));
    }
    let policy_after = params(&|p| trainer.policy.visit(p));
    let critic_after = params(&|p| trainer.critic.visit(p));
    // A parameter left out of autodiff (e.g. one replaced by a mapped tensor at init) would
    // keep its initial value; the timestep table only moves at the timesteps seen.
    for (name, before, after) in [
        ("policy", policy_before, policy_after),
        ("critic", critic_before, critic_after),
    ] {
        assert_eq!(before.len(), after.len());
        for (i, (b, a)) in before.iter().zip(&after).enumerate() {
            assert_ne!(
                b,
                a,
                "{name} parameter #{i} ({} values) did not train",
                b.len()
            );
        }
    }
}

#[test]
fn the_target_policy_can_propose_with_dropout_deterministically() {
    let device = Device::flex();
    let data = trajectories(12, 8, |traj, t| (traj % 2) as f32 + 0.2 * t as f32);
    let config = tiny_qt().with_dropout(0.3).with_ema_start(0);
    let mut sampler =
        WindowSampler::from_transitions(&data, ranges(12, 8), config.sampler_config(), 6);
    let batches: Vec<WindowBatch> = (0..3).map(|_| sampler.sample(16)).collect();
    let run = |dropout: bool| {
        let mut trainer = QtTrainer::new(
            config.clone().with_target_policy_dropout(dropout),
            3,
            2,
            &device,
        );
        batches
            .iter()
            .map(|b| trainer.train_step(b).critic_loss)
            .collect::<Vec<f64>>()
    };
    let (plain, noisy, again) = (run(false), run(true), run(true));
    // The first critic loss is computed before the targets could differ in anything but the
    // bootstrap actions, so dropout there must change it; the run repeats from its seed.
    assert_ne!(
        plain[0], noisy[0],
        "dropout on the bootstrap actions changed nothing"
    );
    assert_eq!(noisy, again);
}
