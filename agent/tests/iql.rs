//! IQL on hand-built data: a chain MDP's values and the policy the weighted regression keeps on
//! the data, checkpoints that resume exactly, and results that do not depend on the thread count.

mod common;

use burn::tensor::Device;
use common::{
    assert_chain_returns, chain, chain_q_and_actions, fixed_batches, flat, on_threads, t2,
};
use qtbench_agent::{IqlConfig, IqlTrainer, TransitionSampler};

fn small() -> IqlConfig {
    IqlConfig::new()
        .with_hidden(32)
        .with_batch_size(64)
        .with_seed(3)
}

/// Rewards do not depend on the action, so every action's Q, and V (their expectile), is the
/// discounted return, and the policy, a weighted regression on the data's actions, acts inside
/// their range.
#[test]
fn on_a_chain_iql_values_states_at_their_return_and_acts_like_the_data() {
    let device = Device::flex();
    let (len, gamma) = (5usize, 0.9f64);
    let data = chain(len, 20);
    let sampler = TransitionSampler::new(&data, false);
    let config = small()
        .with_actor_lr(1e-3)
        .with_qf_lr(1e-3)
        .with_vf_lr(1e-3)
        .with_discount(gamma)
        .with_steps(3000);
    let mut trainer = IqlTrainer::new(config, 1, 1, &device);
    for batch in fixed_batches(&sampler, 3000, 64) {
        trainer.train_step(&batch);
    }
    let (actor, critic) = trainer.inference_models();
    let (states, q, actions) = chain_q_and_actions(&sampler, len, &actor, &critic);
    let v = trainer
        .value_model()
        .forward(t2(&states, len, 1))
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
    assert_chain_returns(&q, gamma, "Q(s, a_data)");
    assert_chain_returns(&v, gamma, "V(s)");
    assert!(
        actions.iter().all(|a| (0.15..=0.85).contains(a)),
        "the weighted regression keeps the policy inside the data's actions: {actions:?}"
    );
}

/// A run interrupted and resumed from its checkpoint repeats the uninterrupted run, the
/// actor's cosine schedule included.
#[test]
fn iql_checkpoints_round_trip_and_resume_exactly() {
    let device = Device::flex();
    let sampler = TransitionSampler::new(&chain(5, 4), false);
    let config = small().with_steps(6);
    let batches = fixed_batches(&sampler, 6, 16);
    let mut straight = IqlTrainer::new(config.clone(), 1, 1, &device);
    let through: Vec<_> = batches.iter().map(|b| straight.train_step(b)).collect();

    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("checkpoint");
    let mut first = IqlTrainer::new(config.clone(), 1, 1, &device);
    for b in &batches[..3] {
        first.train_step(b);
    }
    qtbench_agent::checkpoint::save(&first, &"extra", &dir).unwrap();
    let (mut resumed, extra): (IqlTrainer, String) =
        qtbench_agent::checkpoint::load(&config, 1, 1, &device, &dir).unwrap();
    assert_eq!(extra, "extra");
    assert_eq!(resumed.step, 3);
    let after: Vec<_> = batches[3..].iter().map(|b| resumed.train_step(b)).collect();
    assert_eq!(
        after,
        through[3..].to_vec(),
        "resumed steps repeat the uninterrupted run"
    );
    assert_eq!(flat(&resumed.critic_target), flat(&straight.critic_target));
    assert_eq!(flat(&resumed.value), flat(&straight.value));

    let err =
        qtbench_agent::checkpoint::load::<String, _>(&config.with_beta(1.0), 1, 1, &device, &dir)
            .err()
            .unwrap();
    assert!(err.to_string().contains("different configuration"), "{err}");
}

#[test]
fn iql_training_does_not_depend_on_the_thread_count() {
    let sampler = TransitionSampler::new(&chain(5, 4), false);
    let batches = fixed_batches(&sampler, 4, 32);
    let run = |threads| {
        on_threads(threads, || {
            let mut trainer = IqlTrainer::new(small(), 1, 1, &Device::flex());
            let metrics: Vec<_> = batches.iter().map(|b| trainer.train_step(b)).collect();
            (metrics, flat(&trainer.actor), flat(&trainer.critic))
        })
    };
    assert_eq!(run(1), run(2));
}
