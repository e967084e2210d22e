//! CQL and QDT on hand-built data: the penalty's formula, the temperatures, the targets, a
//! chain MDP's values, and QDT's relabelled windows.

mod common;

use burn::tensor::{Device, Tensor, TensorData};
use common::{chain, fixed_batches, flat, per_param, t2};
use qtbench_agent::cql::{conservative_gap, penalty_candidates};
use qtbench_agent::qdt::{relabel_returns, state_values};
use qtbench_agent::{
    CqlConfig, CqlTrainer, SamplerConfig, TransitionBatch, TransitionSampler, WindowSampler,
};
use qtbench_datasets::Transitions;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn t1(v: &[f32]) -> Tensor<1> {
    Tensor::from_data(TensorData::new(v.to_vec(), [v.len()]), &Device::flex())
}

#[test]
fn the_penalty_is_the_importance_weighted_logsumexp_less_the_data_q() {
    // Two states, two sampled actions per proposal, action dimension 3.
    let q_random = [0.5f32, -1.0, 2.0, 0.0];
    let q_current = [1.0f32, 1.5, -0.5, 0.3];
    let log_current = [-0.2f32, 0.4, 1.0, -1.5];
    let q_next = [0.0f32, 2.5, 1.2, 0.7];
    let log_next = [0.1f32, -0.3, 0.0, 2.0];
    let q_data = [1.1f32, -0.4];
    let a = 3;
    let lse = |xs: &[f64]| {
        let m = xs.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        m + xs.iter().map(|x| (x - m).exp()).sum::<f64>().ln()
    };
    for (importance, temperature) in [(true, 1.0), (true, 0.5), (false, 1.0), (false, 2.0)] {
        let candidates = penalty_candidates(
            t2(&q_random, 2, 2),
            t2(&q_current, 2, 2),
            t2(&log_current, 2, 2),
            t2(&q_next, 2, 2),
            t2(&log_next, 2, 2),
            t1(&q_data),
            a,
            importance,
        );
        let gap = conservative_gap(candidates, t1(&q_data), temperature).into_scalar::<f32>();
        let mut expected = 0.0;
        #[allow(clippy::needless_range_loop)]
        for b in 0..2 {
            let mut xs = Vec::new();
            for j in 0..2 {
                let i = b * 2 + j;
                if importance {
                    // Uniform on [−1, 1]^3 has density 0.5^3.
                    xs.push(q_random[i] as f64 - 3.0 * 0.5f64.ln());
                    xs.push(q_next[i] as f64 - log_next[i] as f64);
                    xs.push(q_current[i] as f64 - log_current[i] as f64);
                } else {
                    xs.push(q_random[i] as f64);
                    xs.push(q_next[i] as f64);
                    xs.push(q_current[i] as f64);
                }
            }
            if !importance {
                xs.push(q_data[b] as f64);
            }
            let scaled: Vec<f64> = xs.iter().map(|x| x / temperature).collect();
            expected += temperature * lse(&scaled) - q_data[b] as f64;
        }
        expected /= 2.0;
        assert!(
            (gap as f64 - expected).abs() < 1e-5,
            "importance {importance}, T {temperature}: {gap} vs {expected}"
        );
    }
}

fn small(steps: usize) -> CqlConfig {
    CqlConfig::new()
        .with_hidden(32)
        .with_batch_size(64)
        .with_steps(steps)
        .with_seed(3)
}

#[test]
fn the_entropy_temperature_moves_towards_its_target_and_the_lagrange_weight_towards_its_gap() {
    let device = Device::flex();
    let data = chain(5, 4);
    let sampler = TransitionSampler::new(&data, false);
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    for (target_gap, grows) in [(-50.0, true), (50.0, false)] {
        let config = small(4)
            .with_lagrange(true)
            .with_target_action_gap(target_gap);
        let mut trainer = CqlTrainer::new(config, 1, 1, &device);
        for _ in 0..4 {
            let (alpha, alpha_prime) = (trainer.log_alpha.get(), trainer.log_alpha_prime.get());
            let m = trainer.train_step(&sampler.sample(&mut rng, 64));
            // The α-loss −log α·(log π + H̄): α falls while the policy's entropy exceeds the
            // target (log π < −H̄ = |A|) and rises below it.
            let entropy_low = m.log_pi + trainer.target_entropy() > 0.0;
            assert_eq!(
                trainer.log_alpha.get() > alpha,
                entropy_low,
                "log π {}: log α {alpha} -> {}",
                m.log_pi,
                trainer.log_alpha.get()
            );
            // α′ grows while the gap exceeds the target and shrinks below it.
            assert!(m.cql_qf1_diff.is_finite());
            assert_eq!(
                trainer.log_alpha_prime.get() > alpha_prime,
                grows,
                "gap {} vs target {target_gap}",
                m.cql_qf1_diff
            );
        }
    }
}

#[test]
fn target_critics_follow_polyak_and_every_network_trains() {
    let device = Device::flex();
    let data = chain(5, 4);
    let sampler = TransitionSampler::new(&data, false);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut trainer = CqlTrainer::new(small(3).with_tau(0.1), 1, 1, &device);
    let (actor0, critic0) = (per_param(&trainer.actor), per_param(&trainer.critic));
    for step in 0..3 {
        let before = flat(&trainer.critic_target);
        trainer.train_step(&sampler.sample(&mut rng, 32));
        let online = flat(&trainer.critic);
        for ((new, old), on) in flat(&trainer.critic_target)
            .iter()
            .zip(&before)
            .zip(&online)
        {
            let expected = 0.9 * old + 0.1 * on;
            assert!(
                (new - expected).abs() < 1e-5 * (1.0 + expected.abs()),
                "step {step}: {new} vs {expected}"
            );
        }
    }
    // Every actor and critic tensor moved (the policy loss's frozen critic copy must not
    // freeze the critics; log σ's multiplier and offset are learnt too). Single weights of
    // ReLU units dead on this 1-D chain may stay.
    for (name, before, after) in [
        ("actor", actor0, per_param(&trainer.actor)),
        ("critic", critic0, per_param(&trainer.critic)),
    ] {
        for (i, (b, a)) in before.iter().zip(&after).enumerate() {
            assert_ne!(b, a, "{name} parameter {i} did not train");
        }
    }
}

#[test]
fn on_a_chain_cql_values_data_actions_near_their_return_and_others_below() {
    let device = Device::flex();
    let (len, gamma) = (5usize, 0.9f64);
    let data = chain(len, 20);
    let sampler = TransitionSampler::new(&data, false);
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let config = small(1500)
        .with_qf_lr(1e-3)
        .with_policy_lr(1e-3)
        .with_cql_alpha(1.0)
        .with_discount(gamma);
    let mut trainer = CqlTrainer::new(config, 1, 1, &device);
    for _ in 0..1500 {
        trainer.train_step(&sampler.sample(&mut rng, 64));
    }
    let (_, critic) = trainer.inference_models();
    let states = sampler.batch(&(0..len).collect::<Vec<_>>()).states;
    let q_at = |action: f32| {
        critic
            .min_q(t2(&states, len, 1), t2(&vec![action; len], len, 1))
            .into_data()
            .try_to_vec::<f32>()
            .unwrap()
    };
    let (data_q, off_q) = (q_at(0.5), q_at(-0.9));
    for t in 0..len {
        let remaining = (len - t) as i32;
        let mc = (1.0 - gamma.powi(remaining)) / (1.0 - gamma);
        assert!(
            (data_q[t] as f64 - mc).abs() < 0.15 * mc + 0.2,
            "step {t}: Q(s, a_data) {} vs return {mc}",
            data_q[t]
        );
        assert!(
            off_q[t] < data_q[t] - 0.2,
            "step {t}: Q off the data {} not below {}",
            off_q[t],
            data_q[t]
        );
    }
    // V(s) from the learnt policy, for QDT, is near the data action's value.
    let (actor, critic) = trainer.inference_models();
    let values = state_values(&actor, &critic, &states, 1, 10, 0, &device);
    assert_eq!(values.len(), len);
    assert!(
        (values[0] - data_q[0]).abs() < 0.5 * data_q[0].abs() + 0.5,
        "{values:?}"
    );
}

#[test]
fn training_is_reproducible_and_batches_are_transitions() {
    let device = Device::flex();
    let data = chain(4, 2);
    let sampler = TransitionSampler::new(&data, false);
    let batch: TransitionBatch = sampler.batch(&[3, 4]);
    assert_eq!(batch.dones, vec![1.0, 0.0]);
    let run = || {
        let mut trainer = CqlTrainer::new(small(2), 1, 1, &device);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        (0..2)
            .map(|_| trainer.train_step(&sampler.sample(&mut rng, 16)))
            .collect::<Vec<_>>()
    };
    assert_eq!(run(), run());
}

#[test]
fn training_does_not_depend_on_the_thread_count() {
    // On two threads the critics' branches run side by side on pools of their own, on one
    // after each other; neither may show in the results.
    let device = Device::flex();
    let data = chain(6, 2);
    let sampler = TransitionSampler::new(&data, false);
    let run = |threads: usize| {
        common::on_threads(threads, || {
            let mut trainer = CqlTrainer::new(small(2), 1, 1, &device);
            let mut rng = ChaCha8Rng::seed_from_u64(9);
            (0..4)
                .map(|_| trainer.train_step(&sampler.sample(&mut rng, 32)))
                .collect::<Vec<_>>()
        })
    };
    let one = run(1);
    assert_eq!(one, run(2));
    assert!(one.iter().all(|m| m.qf1_loss > 0.0 && m.qf2_loss > 0.0));
    assert_ne!(one[3].qf1_loss, one[3].qf2_loss, "the critics are distinct");
}

#[test]
fn qdt_windows_end_on_the_relabelled_return_and_stay_consistent_before_it() {
    // One trajectory of 5 steps with rewards 1..5 and values that make relabelling matter.
    let mut data = Transitions::new(1, 1);
    for t in 0..5 {
        data.observations.push(t as f32);
        data.next_observations.push(t as f32 + 1.0);
        data.actions.push(0.0);
        data.rewards.push(1.0 + t as f32);
        data.terminals.push(t == 4);
        data.timeouts.push(false);
        data.goal_switches.push(false);
    }
    let values = [0.0, 0.0, 30.0, 0.0, 0.0];
    let relabelled = relabel_returns(&data.rewards, &one_trajectory(5), &values);
    // True RTGs 15, 14, 12, 9, 5; relabelled: 5, 9, 12, then 2 + max(12, 30) = 32, 33.
    assert_eq!(relabelled, vec![33.0, 32.0, 12.0, 9.0, 5.0]);
    let sampler = WindowSampler::from_transitions(&data, one_trajectory(5), config_k2(), 0)
        .with_relabelled_returns(relabelled);
    // The window over steps 0, 1 ends on step 1 (relabelled 32 for a true 14); step 0 keeps
    // r_0 + 32 = 33, not its own relabelled value.
    let w = sampler.windows(&[(0, 0)]);
    assert_eq!(w.returns_to_go, vec![33.0, 32.0]);
    assert_eq!(w.returns_to_go[0] - w.returns_to_go[1], w.rewards[0]);
    // Over steps 1, 2 it ends on step 2, whose relabelled return is its true one (12): step 1
    // takes 2 + 12 = 14, not its relabelled 32.
    let w = sampler.windows(&[(0, 1)]);
    assert_eq!(w.returns_to_go, vec![14.0, 12.0]);
    // Without relabelling the windows keep the true returns.
    let plain = WindowSampler::from_transitions(&data, one_trajectory(5), config_k2(), 0);
    assert_eq!(plain.windows(&[(0, 0)]).returns_to_go, vec![15.0, 14.0]);
}

fn one_trajectory(len: usize) -> Vec<std::ops::Range<usize>> {
    std::iter::once(0..len).collect()
}

fn config_k2() -> SamplerConfig {
    SamplerConfig {
        context: 2,
        rtg_scale: 1.0,
        max_timestep: 10,
        timeouts_are_terminal: false,
    }
}

#[test]
fn cql_checkpoints_round_trip_and_resume_exactly() {
    let device = Device::flex();
    let data = chain(5, 4);
    let sampler = TransitionSampler::new(&data, false);
    let config = small(4).with_lagrange(true).with_target_action_gap(2.0);
    let batches = fixed_batches(&sampler, 4, 16);
    let mut straight = CqlTrainer::new(config.clone(), 1, 1, &device);
    let through: Vec<_> = batches.iter().map(|b| straight.train_step(b)).collect();

    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("checkpoint");
    let mut first = CqlTrainer::new(config.clone(), 1, 1, &device);
    for b in &batches[..2] {
        first.train_step(b);
    }
    qtbench_agent::checkpoint::save(&first, &"extra", &dir).unwrap();
    let (mut resumed, extra): (CqlTrainer, String) =
        qtbench_agent::checkpoint::load(&config, 1, 1, &device, &dir).unwrap();
    assert_eq!(extra, "extra");
    assert_eq!(resumed.step, 2);
    assert_eq!(resumed.log_alpha_prime.get(), first.log_alpha_prime.get());
    let after: Vec<_> = batches[2..].iter().map(|b| resumed.train_step(b)).collect();
    assert_eq!(
        after,
        through[2..].to_vec(),
        "resumed steps repeat the uninterrupted run"
    );
    assert_eq!(flat(&resumed.critic_target), flat(&straight.critic_target));

    // Another configuration refuses the checkpoint.
    let err = qtbench_agent::checkpoint::load::<String, _>(
        &config.with_cql_alpha(5.0),
        1,
        1,
        &device,
        &dir,
    )
    .err()
    .unwrap();
    assert!(err.to_string().contains("different configuration"), "{err}");
}

/// Zeroes the action rows of every critic's first layer (weights `[S + A, H]`), so that
/// Q(s, a) is the same for every action.
struct ForgetActions {
    state_dim: usize,
    inputs: usize,
}

impl burn::module::ModuleMapper for ForgetActions {
    fn map_float<const D: usize>(
        &mut self,
        param: burn::module::Param<Tensor<D>>,
    ) -> burn::module::Param<Tensor<D>> {
        let dims = param.val().dims();
        if D != 2 || dims[0] != self.inputs {
            return param;
        }
        let (state_dim, width) = (self.state_dim, dims[1]);
        param.map(|w| {
            let device = w.device();
            let mut v = w.into_data().try_to_vec::<f32>().unwrap();
            v[state_dim * width..].iter_mut().for_each(|x| *x = 0.0);
            Tensor::from_data(TensorData::new(v, dims), &device).require_grad()
        })
    }
}

#[test]
fn the_logged_q_fields_on_a_fixed_batch_are_the_critics_values_and_the_gap_is_ln_31() {
    use burn::module::Module;
    let device = Device::flex();
    let data = chain(5, 4);
    let sampler = TransitionSampler::new(&data, false);
    let batch = sampler.batch(&[0, 3, 7, 12, 19]);
    for lagrange in [false, true] {
        // Without importance sampling the logsumexp runs over the 30 sampled actions and the
        // data's: 31 equal values when Q ignores the action, so the gap is T·ln 31 exactly.
        let config = small(1)
            .with_importance_sample(false)
            .with_temperature(2.0)
            .with_lagrange(lagrange);
        let mut trainer = CqlTrainer::new(config, 1, 1, &device);
        trainer.critic = trainer.critic.clone().map(&mut ForgetActions {
            state_dim: 1,
            inputs: 2,
        });
        let (_, critic) = trainer.inference_models();
        let states = t2(&batch.states, 5, 1);
        let any_action = t2(&[0.9, -0.9, 0.0, 0.3, -0.5], 5, 1);
        let (q1, q2) = critic.forward(states.clone(), any_action);
        let q1: Vec<f32> = q1.into_data().try_to_vec().unwrap();
        let q2: Vec<f32> = q2.into_data().try_to_vec().unwrap();
        // The batch's Q is not constant across states (a gap test on one value would not
        // catch a mean taken over the wrong axis).
        assert!(q1.iter().any(|q| (q - q1[0]).abs() > 1e-4), "{q1:?}");
        let mean_q1 = q1.iter().map(|&q| q as f64).sum::<f64>() / 5.0;
        let m = trainer.train_step(&batch);
        let close = |got: f64, want: f64, what: &str| {
            assert!(
                (got - want).abs() < 1e-5 * (1.0 + want.abs()),
                "{what}: {got} vs {want} (lagrange {lagrange})"
            )
        };
        close(m.average_qf1, mean_q1, "average_qf1");
        close(m.cql_q1_rand, mean_q1, "cql_q1_rand");
        close(m.cql_q1_current_actions, mean_q1, "cql_q1_current_actions");
        close(m.cql_q1_next_actions, mean_q1, "cql_q1_next_actions");
        close(m.cql_qf1_diff, 2.0 * 31f64.ln(), "cql_qf1_diff");
        close(m.cql_qf2_diff, 2.0 * 31f64.ln(), "cql_qf2_diff");
        assert!(
            q2.iter().zip(&q1).any(|(a, b)| a != b),
            "twin critics differ"
        );
        // α′ is logged as the weight the step used: e^(log α′ = 1) at the first step.
        close(
            m.alpha_prime,
            if lagrange { 1f64.exp() } else { 0.0 },
            "alpha_prime",
        );
    }
}
