//! Training-loop checks on a small synthetic dataset: losses fall, checkpoints round-trip and
//! a resumed run repeats the uninterrupted one.

mod common;

use common::{act_of, synthetic};

use burn::tensor::Device;
use qtbench_agent::checkpoint;
use qtbench_agent::{Method, QtConfig, QtTrainer, SamplerConfig, WindowBatch, WindowSampler};

fn sampler(k: usize) -> WindowSampler {
    let (data, ranges) = synthetic();
    let config = SamplerConfig {
        context: k,
        rtg_scale: 10.0,
        max_timestep: 100,
        timeouts_are_terminal: false,
    };
    WindowSampler::from_transitions(&data, ranges, config, 0)
}

fn tiny(method: Method, steps: usize) -> QtConfig {
    QtConfig::cpu_small(method)
        .with_hidden(32)
        .with_critic_hidden(32)
        .with_context(4)
        .with_batch_size(32)
        .with_steps(steps)
        .with_ema_start(10)
        .with_eta(1.0)
        .with_seed(7)
        .normalized()
}

fn batches(n: usize) -> Vec<WindowBatch> {
    let mut s = sampler(4);
    (0..n).map(|_| s.sample(32)).collect()
}

#[test]
fn qt_losses_fall_on_a_learnable_dataset() {
    let device = Device::flex();
    let mut trainer = QtTrainer::new(tiny(Method::Qt, 300), 3, 2, &device);
    let data = batches(300);
    let first: Vec<_> = data[..10].iter().map(|b| trainer.train_step(b)).collect();
    for b in &data[10..290] {
        trainer.train_step(b);
    }
    let last: Vec<_> = data[290..].iter().map(|b| trainer.train_step(b)).collect();
    let mean = |m: &[qtbench_agent::StepMetrics], f: fn(&qtbench_agent::StepMetrics) -> f64| {
        m.iter().map(f).sum::<f64>() / m.len() as f64
    };
    let (bc0, bc1) = (mean(&first, |m| m.bc_loss), mean(&last, |m| m.bc_loss));
    let (c0, c1) = (
        mean(&first, |m| m.critic_loss),
        mean(&last, |m| m.critic_loss),
    );
    assert!(bc1 < 0.5 * bc0, "behaviour-cloning loss {bc0} -> {bc1}");
    assert!(c1 < 0.5 * c0, "critic loss {c0} -> {c1}");
    assert!(
        last.iter().all(|m| m.mean_q.is_finite() && m.mean_q > 0.0),
        "Q of positive rewards is positive"
    );
    assert!(last.iter().all(|m| m.actor_grad_norm.is_finite()));
}

#[test]
fn dt_and_bc_train_without_a_critic() {
    let device = Device::flex();
    for method in [Method::Dt, Method::Bc] {
        let mut trainer = QtTrainer::new(tiny(method, 50), 3, 2, &device);
        assert!(!trainer.config.uses_critic());
        let m = batches(2)
            .iter()
            .map(|b| trainer.train_step(b))
            .last()
            .unwrap();
        assert_eq!((m.critic_loss, m.q_loss), (0.0, 0.0), "{method:?}");
        assert!(m.bc_loss > 0.0);
    }
}

/// Table 3's "BC + n-step Q": QT's critics and Q term on a policy that reads no returns.
#[test]
fn a_return_free_policy_trains_with_the_critic_and_ignores_returns() {
    let device = Device::flex();
    let config = tiny(Method::Qt, 60)
        .with_condition_on_return(false)
        .normalized();
    assert_eq!(
        config.rtg_targets.len(),
        1,
        "one candidate: every RTG gives one action"
    );
    assert!(config.train_with_q && config.uses_critic());
    assert!(
        !QtConfig::cpu_small(Method::Bc)
            .normalized()
            .condition_on_return
    );
    let mut trainer = QtTrainer::new(config, 3, 2, &device);
    let data = batches(60);
    let metrics: Vec<_> = data.iter().map(|b| trainer.train_step(b)).collect();
    let last = metrics.last().unwrap();
    assert!(last.critic_loss > 0.0 && last.q_loss != 0.0, "{last:?}");
    assert!(last.mean_q.is_finite());
    let probe = sampler(4).sample(8);
    let mut other_returns = probe.clone();
    other_returns
        .returns_to_go
        .iter_mut()
        .for_each(|r| *r = *r * 3.0 + 5.0);
    assert_eq!(
        act_of(&trainer, &probe, &device),
        act_of(&trainer, &other_returns, &device),
        "the return-free policy's actions do not depend on the returns-to-go"
    );
    // The same network conditioned on returns does read them.
    let mut ctp = QtTrainer::new(tiny(Method::Qt, 60), 3, 2, &device);
    for b in &data[..20] {
        ctp.train_step(b);
    }
    assert_ne!(
        act_of(&ctp, &probe, &device),
        act_of(&ctp, &other_returns, &device)
    );
}

#[test]
fn the_optional_next_state_loss_is_trained_and_off_by_default() {
    let device = Device::flex();
    let data = batches(200);
    let mut off = QtTrainer::new(tiny(Method::Dt, 200), 3, 2, &device);
    assert_eq!(off.train_step(&data[0]).state_loss, 0.0);
    let config = tiny(Method::Dt, 200).with_state_loss_weight(1.0);
    let mut trainer = QtTrainer::new(config, 3, 2, &device);
    let losses: Vec<f64> = data
        .iter()
        .map(|b| trainer.train_step(b).state_loss)
        .collect();
    let (head, tail) = (
        losses[..10].iter().sum::<f64>() / 10.0,
        losses[190..].iter().sum::<f64>() / 10.0,
    );
    assert!(
        head > 0.0 && tail < 0.5 * head,
        "next-state loss {head} -> {tail}"
    );
}

#[test]
fn checkpoints_round_trip_and_resume_exactly() {
    let device = Device::flex();
    let config = tiny(Method::Qt, 40);
    let data = batches(40);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ckpt");

    let mut straight = QtTrainer::new(config.clone(), 3, 2, &device);
    let mut interrupted = QtTrainer::new(config.clone(), 3, 2, &device);
    for b in &data[..20] {
        straight.train_step(b);
        interrupted.train_step(b);
    }
    checkpoint::save(&interrupted, &"note".to_string(), &path).unwrap();
    let interrupted_actions = act_of(&interrupted, &data[0], &device);
    assert_eq!(
        act_of(&straight, &data[0], &device),
        interrupted_actions,
        "same run, same state"
    );
    drop(interrupted);
    let (mut resumed, extra): (QtTrainer, String) =
        checkpoint::load(&config, 3, 2, &device, &path).unwrap();
    assert_eq!(extra, "note");
    assert_eq!(resumed.step, 20);

    // Identical actions right after loading …
    let act = |t: &QtTrainer| act_of(t, &data[0], &device);
    assert_eq!(act(&resumed), interrupted_actions, "loaded = saved");
    // … and the same trajectory of losses afterwards (optimiser state restored).
    for b in &data[20..] {
        let a = straight.train_step(b);
        let r = resumed.train_step(b);
        assert_eq!(a, r, "step {}", a.step);
    }
    assert_eq!(act(&straight), act(&resumed));

    // A checkpoint from another configuration is refused.
    let other = config.clone().with_hidden(16);
    let err = checkpoint::load::<String, _>(&other, 3, 2, &device, &path)
        .err()
        .unwrap();
    assert!(err.to_string().contains("different configuration"), "{err}");
}

#[test]
fn a_damaged_checkpoint_is_an_error_naming_the_file_never_a_resume_from_altered_state() {
    use rand::{Rng, SeedableRng};
    let device = Device::flex();
    let config = tiny(Method::Qt, 4);
    let mut trainer = QtTrainer::new(config.clone(), 3, 2, &device);
    for b in &batches(2) {
        trainer.train_step(b);
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ckpt");
    checkpoint::save(&trainer, &"note".to_string(), &path).unwrap();
    let mut files: Vec<std::path::PathBuf> = std::fs::read_dir(&path)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    assert!(files
        .iter()
        .any(|f| f.ends_with(checkpoint::CHECKSUMS_FILE)));
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    for trial in 0..120 {
        let file = &files[trial % files.len()];
        let original = std::fs::read(file).unwrap();
        let mut damaged = original.clone();
        if trial % 3 == 0 {
            damaged.truncate(rng.random_range(0..original.len()));
        } else {
            let at = rng.random_range(0..original.len());
            damaged[at] ^= rng.random_range(1..=255u8);
        }
        std::fs::write(file, &damaged).unwrap();
        let name = file.file_name().unwrap().to_string_lossy().into_owned();
        match checkpoint::load::<String, _>(&config, 3, 2, &device, &path) {
            Err(e) => {
                let text = e.to_string();
                assert!(
                    text.contains(&name) || text.contains(checkpoint::CHECKSUMS_FILE),
                    "trial {trial} ({name}): {text}"
                );
            }
            // Only a change to the list that leaves it the same list (a blank for a blank).
            Ok(_) => assert!(
                file.ends_with(checkpoint::CHECKSUMS_FILE)
                    && serde_json::from_slice::<serde_json::Value>(&damaged).ok()
                        == serde_json::from_slice::<serde_json::Value>(&original).ok(),
                "trial {trial}: {name} damaged and loaded"
            ),
        }
        std::fs::write(file, &original).unwrap();
    }
    // Undamaged again, it loads.
    checkpoint::load::<String, _>(&config, 3, 2, &device, &path).unwrap();
}

#[test]
fn training_does_not_depend_on_the_thread_count() {
    // The critic update and the policy's forward pass run side by side on two threads and one
    // after the other on one; the kernels split their work by thread count. Neither may show
    // in the results.
    let device = Device::flex();
    let config = tiny(Method::Qt, 14);
    let data = batches(14);
    let run = |threads: usize| {
        common::on_threads(threads, || {
            let mut trainer = QtTrainer::new(config.clone(), 3, 2, &device);
            let metrics: Vec<_> = data.iter().map(|b| trainer.train_step(b)).collect();
            (metrics, act_of(&trainer, &data[0], &device))
        })
    };
    let (one, one_actions) = run(1);
    let (two, two_actions) = run(2);
    assert_eq!(one, two);
    assert_eq!(one_actions, two_actions);
    assert!(one.iter().all(|m| m.critic_loss > 0.0 && m.mean_q != 0.0));
}

#[test]
fn slices_of_a_batch_give_the_whole_batch_update() {
    // Without dropout (whose masks are drawn per slice) the policy update on 1, 2 or 3 slices
    // is the same update up to float summation order: every mean is over the whole batch.
    let device = Device::flex();
    let data = batches(3);
    let run = |slices: usize| {
        let config = tiny(Method::Qt, 3)
            .with_dropout(0.0)
            .with_state_loss_weight(0.5)
            .with_micro_batches(slices);
        let mut trainer = QtTrainer::new(config, 3, 2, &device);
        let metrics: Vec<_> = data.iter().map(|b| trainer.train_step(b)).collect();
        (metrics, act_of(&trainer, &data[0], &device))
    };
    let (whole, whole_actions) = run(1);
    for slices in [2, 3] {
        let (sliced, sliced_actions) = run(slices);
        for (w, s) in whole.iter().zip(&sliced) {
            for (name, u, v) in [
                ("bc", w.bc_loss, s.bc_loss),
                ("state", w.state_loss, s.state_loss),
                ("mean q", w.mean_q, s.mean_q),
                ("q term", w.q_loss, s.q_loss),
                ("actor grad norm", w.actor_grad_norm, s.actor_grad_norm),
                ("critic loss", w.critic_loss, s.critic_loss),
            ] {
                assert!(
                    (u - v).abs() <= 1e-4 * (1.0 + u.abs()),
                    "{slices} slices, step {}: {name} {u} vs {v}",
                    w.step
                );
            }
            assert!(w.actor_grad_norm > 0.0 && w.state_loss > 0.0);
        }
        for (u, v) in whole_actions.iter().zip(&sliced_actions) {
            assert!((u - v).abs() < 1e-4, "{slices} slices: action {u} vs {v}");
        }
    }
}

/// Table 3's "Q at inference only" row (`--no-train-q`): the critics that choose the RTG
/// candidate at inference must still be trained, though the actor's loss has no Q term.
#[test]
fn q_at_inference_only_still_trains_the_critics() {
    let device = Device::flex();
    let config = tiny(Method::Qt, 5).with_train_with_q(false);
    assert!(config.infer_with_q && config.uses_critic());
    let mut trainer = QtTrainer::new(config, 3, 2, &device);
    let m = batches(3)
        .iter()
        .map(|b| trainer.train_step(b))
        .last()
        .unwrap();
    assert!(m.critic_loss > 0.0, "the critics train: {m:?}");
    assert_eq!(m.q_loss, 0.0, "no Q term in the actor's loss");
    assert!(
        trainer.inference_models().1.is_some(),
        "inference gets the critics"
    );
}
