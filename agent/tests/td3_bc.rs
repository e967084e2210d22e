//! TD3+BC on hand-built data: a chain MDP's values and the policy the BC term holds near the
//! data, checkpoints that resume exactly, and results that do not depend on the thread count.

mod common;

use burn::tensor::Device;
use common::{assert_chain_returns, chain, chain_q_and_actions, fixed_batches, flat, on_threads};
use qtbench_agent::{Td3BcConfig, Td3BcTrainer, TransitionSampler};

fn small() -> Td3BcConfig {
    Td3BcConfig::new()
        .with_hidden(32)
        .with_batch_size(64)
        .with_seed(3)
}

/// Rewards do not depend on the action, so Q(s, a) at the data's actions is the discounted
/// return, and the policy, pulled to the data by the BC term and indifferent in Q, acts
/// inside the data's range.
#[test]
fn on_a_chain_td3bc_values_data_actions_at_their_return_and_acts_like_the_data() {
    let device = Device::flex();
    let (len, gamma) = (5usize, 0.9f64);
    let data = chain(len, 20);
    let sampler = TransitionSampler::new(&data, false);
    let config = small().with_lr(1e-3).with_discount(gamma);
    let mut trainer = Td3BcTrainer::new(config, 1, 1, &device);
    // The targets move every 2nd step by τ 5e-3: the chain's 5 bootstraps take thousands of
    // steps to reach its start (at 1500, Q(s_0) is still 3.1 of 4.1).
    for batch in fixed_batches(&sampler, 5000, 64) {
        trainer.train_step(&batch);
    }
    let (actor, critic) = trainer.inference_models();
    let (_, q, actions) = chain_q_and_actions(&sampler, len, &actor, &critic);
    assert_chain_returns(&q, gamma, "Q(s, a_data)");
    assert!(
        actions.iter().all(|a| (0.15..=0.85).contains(a)),
        "the BC term keeps the policy inside the data's actions: {actions:?}"
    );
}

/// A run interrupted after an odd step (between actor updates) and resumed from its checkpoint
/// repeats the uninterrupted run, logged measurements included.
#[test]
fn td3bc_checkpoints_round_trip_and_resume_exactly() {
    let device = Device::flex();
    let sampler = TransitionSampler::new(&chain(5, 4), false);
    let config = small().with_steps(6);
    let batches = fixed_batches(&sampler, 6, 16);
    let mut straight = Td3BcTrainer::new(config.clone(), 1, 1, &device);
    let through: Vec<_> = batches.iter().map(|b| straight.train_step(b)).collect();

    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("checkpoint");
    let mut first = Td3BcTrainer::new(config.clone(), 1, 1, &device);
    for b in &batches[..3] {
        first.train_step(b);
    }
    qtbench_agent::checkpoint::save(&first, &"extra", &dir).unwrap();
    let (mut resumed, extra): (Td3BcTrainer, String) =
        qtbench_agent::checkpoint::load(&config, 1, 1, &device, &dir).unwrap();
    assert_eq!(extra, "extra");
    assert_eq!(resumed.step, 3);
    let after: Vec<_> = batches[3..].iter().map(|b| resumed.train_step(b)).collect();
    assert_eq!(
        after,
        through[3..].to_vec(),
        "resumed steps repeat the uninterrupted run"
    );
    assert_eq!(flat(&resumed.actor_target), flat(&straight.actor_target));
    assert_eq!(flat(&resumed.critic_target), flat(&straight.critic_target));

    let err =
        qtbench_agent::checkpoint::load::<String, _>(&config.with_alpha(1.0), 1, 1, &device, &dir)
            .err()
            .unwrap();
    assert!(err.to_string().contains("different configuration"), "{err}");
}

#[test]
fn td3bc_training_does_not_depend_on_the_thread_count() {
    let sampler = TransitionSampler::new(&chain(5, 4), false);
    let batches = fixed_batches(&sampler, 4, 32);
    let run = |threads| {
        on_threads(threads, || {
            let mut trainer = Td3BcTrainer::new(small(), 1, 1, &Device::flex());
            let metrics: Vec<_> = batches.iter().map(|b| trainer.train_step(b)).collect();
            (metrics, flat(&trainer.actor), flat(&trainer.critic))
        })
    };
    assert_eq!(run(1), run(2));
}
