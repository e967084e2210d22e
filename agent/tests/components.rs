//! Hand-checked arithmetic of QT's components: Bellman targets, causality, target-network
//! updates, the α normalisation, global-norm clipping and checkpoints.

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::optim::GradientsParams;
use burn::tensor::{Bool, Device, Int, Tensor, TensorData};
use qtbench_agent::ctp::CtpConfig;
use qtbench_agent::grad_clip::{clip_global_norm, global_grad_norm};
use qtbench_agent::qt::next_state_loss;
use qtbench_agent::soft_update::soft_update;
use qtbench_agent::targets::{bellman_targets, TargetKind};

fn t2(rows: &[&[f32]], device: &Device) -> Tensor<2> {
    let k = rows[0].len();
    let flat: Vec<f32> = rows.iter().flat_map(|r| r.iter().copied()).collect();
    Tensor::from_data(TensorData::new(flat, [rows.len(), k]), device)
}

fn values(t: Tensor<2>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap()
}

fn assert_close(got: &[f32], want: &[f32], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!((g - w).abs() < 1e-4, "{what}[{i}]: got {g}, want {w}");
    }
}

/// Four windows of K = 4, γ = 0.5:
/// 0 full, no terminal; 1 left-padded by one; 2 ending in a terminal step;
/// 3 delayed reward (all of it, 8, on the terminal step).
fn windows(device: &Device) -> [Tensor<2>; 4] {
    let rewards = t2(
        &[
            &[1.0, 2.0, 3.0, 4.0],
            &[0.0, 1.0, 1.0, 1.0],
            &[1.0, 1.0, 1.0, 2.0],
            &[0.0, 0.0, 0.0, 8.0],
        ],
        device,
    );
    let dones = t2(
        &[
            &[0.0, 0.0, 0.0, 0.0],
            &[0.0, 0.0, 0.0, 0.0],
            &[0.0, 0.0, 0.0, 1.0],
            &[0.0, 0.0, 0.0, 1.0],
        ],
        device,
    );
    let mask = t2(
        &[
            &[1.0, 1.0, 1.0, 1.0],
            &[0.0, 1.0, 1.0, 1.0],
            &[1.0, 1.0, 1.0, 1.0],
            &[1.0, 1.0, 1.0, 1.0],
        ],
        device,
    );
    // min Q'(s_t, â_t) at each position.
    let bootstrap = t2(
        &[
            &[10.0, 20.0, 30.0, 40.0],
            &[5.0, 6.0, 7.0, 8.0],
            &[1.0, 1.0, 1.0, 100.0],
            &[0.0, 0.0, 0.0, 100.0],
        ],
        device,
    );
    [rewards, dones, mask, bootstrap]
}

#[test]
fn n_step_targets_match_hand_computed_windows() {
    let device = Device::flex();
    let [r, d, m, q] = windows(&device);
    let (y, w) = bellman_targets(TargetKind::NStep, 0.5, r, d, m, q);
    let (y, w) = (values(y), values(w));
    // Window 0: y_t = Σ_{p=t}^{2} 0.5^{p-t} r_p + 0.5^{3-t}·40.
    let w0 = [1.0 + 1.0 + 0.75 + 5.0, 2.0 + 1.5 + 10.0, 3.0 + 20.0];
    assert_close(&y[0..3], &w0, "full window");
    assert_eq!(
        &w[0..4],
        &[1.0, 1.0, 1.0, 0.0],
        "L is not trained without a terminal"
    );
    // Window 1: padded position 0 excluded; y_1 = 1 + 0.5 + 0.25·8, y_2 = 1 + 0.5·8.
    assert_close(&y[5..7], &[3.5, 5.0], "left-padded window");
    assert_eq!(&w[4..8], &[0.0, 1.0, 1.0, 0.0]);
    // Window 2: terminal at L: no bootstrap (Q' = 100 ignored), r_L = 2 enters every target.
    assert_close(
        &y[8..12],
        &[1.0 + 0.5 + 0.25 + 0.25, 1.0 + 0.5 + 0.5, 1.0 + 1.0, 2.0],
        "terminal",
    );
    assert_eq!(
        &w[8..12],
        &[1.0; 4],
        "terminal step itself is trained on r_L"
    );
    // Window 3: delayed reward: the whole return reaches every position.
    assert_close(&y[12..16], &[1.0, 2.0, 4.0, 8.0], "delayed reward");
    assert_eq!(&w[12..16], &[1.0; 4]);
}

#[test]
fn the_official_targets_drop_the_terminal_reward() {
    let device = Device::flex();
    let [r, d, m, q] = windows(&device);
    let (y, w) = bellman_targets(TargetKind::NStepOfficial, 0.5, r, d, m, q);
    let (y, w) = (values(y), values(w));
    // Non-terminal windows agree with NStep.
    assert_close(&y[0..3], &[7.75, 13.5, 23.0], "full window");
    // Terminal window: y_t = Σ_{p=t}^{2} 0.5^{p-t} r_p, no r_L, and L untrained.
    assert_close(&y[8..11], &[1.75, 1.5, 1.0], "terminal");
    assert_eq!(w[11], 0.0);
    // Delayed reward: the critic sees no reward at all (the quirk facts.md §4 describes).
    assert_close(&y[12..15], &[0.0, 0.0, 0.0], "delayed reward");
}

#[test]
fn one_step_targets_bootstrap_from_the_next_position() {
    let device = Device::flex();
    let [r, d, m, q] = windows(&device);
    let (y, w) = bellman_targets(TargetKind::OneStep, 0.5, r, d, m, q);
    let (y, w) = (values(y), values(w));
    assert_close(
        &y[0..3],
        &[1.0 + 10.0, 2.0 + 15.0, 3.0 + 20.0],
        "full window",
    );
    assert_close(&y[8..12], &[1.5, 1.5, 1.0 + 50.0, 2.0], "terminal");
    assert_eq!(&w[0..4], &[1.0, 1.0, 1.0, 0.0]);
    assert_eq!(&w[8..12], &[1.0; 4]);
}

fn small_policy(device: &Device) -> qtbench_agent::ctp::Ctp {
    device.seed(3);
    CtpConfig::new(3, 2)
        .with_hidden(16)
        .with_layers(2)
        .with_heads(2)
        .with_context(5)
        .with_max_timestep(50)
        .init(device)
        .valid()
}

type Window = (
    Tensor<3>,
    Tensor<3>,
    Tensor<3>,
    Tensor<2, Int>,
    Tensor<2, Bool>,
);

fn window(
    device: &Device,
    states: Vec<f32>,
    actions: Vec<f32>,
    rtg: Vec<f32>,
    pad: Vec<bool>,
) -> Window {
    (
        Tensor::from_data(TensorData::new(rtg, [1, 5, 1]), device),
        Tensor::from_data(TensorData::new(states, [1, 5, 3]), device),
        Tensor::from_data(TensorData::new(actions, [1, 5, 2]), device),
        Tensor::from_data(TensorData::new(vec![0i64, 1, 2, 3, 4], [1, 5]), device),
        Tensor::from_data(TensorData::new(pad, [1, 5]), device),
    )
}

fn act(policy: &qtbench_agent::ctp::Ctp, w: Window) -> Vec<f32> {
    policy
        .forward(w.0, w.1, w.2, w.3, w.4)
        .into_data()
        .try_to_vec::<f32>()
        .unwrap()
}

#[test]
fn actions_depend_only_on_the_past() {
    let device = Device::flex();
    let policy = small_policy(&device);
    let states: Vec<f32> = (0..15).map(|i| (i as f32 * 0.37).sin()).collect();
    let actions: Vec<f32> = (0..10).map(|i| (i as f32 * 0.21).cos() * 0.5).collect();
    let rtg: Vec<f32> = vec![3.0, 2.5, 2.0, 1.5, 1.0];
    let base = act(
        &policy,
        window(
            &device,
            states.clone(),
            actions.clone(),
            rtg.clone(),
            vec![false; 5],
        ),
    );
    for t in 0..5 {
        // Perturb every token after step t's state token: a_t, then R̂, s, a of later steps.
        let mut s2 = states.clone();
        let mut a2 = actions.clone();
        let mut r2 = rtg.clone();
        for j in t + 1..5 {
            s2[j * 3..j * 3 + 3].iter_mut().for_each(|v| *v += 3.0);
            r2[j] -= 7.0;
        }
        for j in t..5 {
            a2[j * 2..j * 2 + 2].iter_mut().for_each(|v| *v = -*v + 0.9);
        }
        let out = act(&policy, window(&device, s2, a2, r2, vec![false; 5]));
        assert_close(
            &out[..(t + 1) * 2],
            &base[..(t + 1) * 2],
            &format!("prefix up to {t}"),
        );
        if t < 4 {
            let later_changed = out[(t + 1) * 2..]
                .iter()
                .zip(&base[(t + 1) * 2..])
                .any(|(a, b)| (a - b).abs() > 1e-4);
            assert!(
                later_changed,
                "perturbation at {t} must reach later positions"
            );
        }
    }
    // Changing the step's own state does change its action.
    let mut s2 = states.clone();
    s2[6] += 1.0;
    let out = act(
        &policy,
        window(&device, s2, actions.clone(), rtg.clone(), vec![false; 5]),
    );
    assert!((out[4] - base[4]).abs() + (out[5] - base[5]).abs() > 1e-4);
    // Contents of left padding are invisible.
    let pad = vec![true, true, false, false, false];
    let a = act(
        &policy,
        window(
            &device,
            states.clone(),
            actions.clone(),
            rtg.clone(),
            pad.clone(),
        ),
    );
    let mut s3 = states.clone();
    s3[0..6].iter_mut().for_each(|v| *v = 42.0);
    let b = act(&policy, window(&device, s3, actions, rtg, pad));
    assert_close(&a[4..], &b[4..], "padding is masked");
}

#[test]
fn acting_reads_the_last_step_of_the_full_forward_pass() {
    let device = Device::flex();
    let policy = small_policy(&device);
    let states: Vec<f32> = (0..15).map(|i| (i as f32 * 0.53).cos()).collect();
    let actions: Vec<f32> = (0..10).map(|i| (i as f32 * 0.17).sin() * 0.7).collect();
    for pad in [vec![false; 5], vec![true, true, false, false, false]] {
        let w = window(
            &device,
            states.clone(),
            actions.clone(),
            vec![4.0, 3.0, 2.0, 1.0, 0.5],
            pad,
        );
        let all = act(&policy, w.clone());
        let last = policy
            .act(w.0, w.1, w.2, w.3, w.4)
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        assert_close(&last, &all[8..], "act() is forward() at the last step");
    }
}

#[test]
fn soft_update_is_the_convex_blend_and_keeps_ids() {
    let device = Device::flex();
    device.seed(1);
    let online: Linear = LinearConfig::new(3, 2).init(&device);
    let target = online.clone().map(&mut ZeroAll);
    let updated = soft_update(target, &online, 0.75);
    let w_online = online.weight.val().into_data().try_to_vec::<f32>().unwrap();
    let w_new = updated
        .weight
        .val()
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
    for (o, n) in w_online.iter().zip(&w_new) {
        assert!((n - 0.25 * o).abs() < 1e-6, "0.75·0 + 0.25·{o} = {n}");
    }
    assert_eq!(updated.weight.id, online.weight.id);
    // Repeated updates converge to the online network: ρ^n of the gap remains.
    let mut t = updated;
    for _ in 0..20 {
        t = soft_update(t, &online, 0.75);
    }
    let w = t.weight.val().into_data().try_to_vec::<f32>().unwrap();
    for (o, n) in w_online.iter().zip(&w) {
        assert!((n - o).abs() <= 0.75f32.powi(21) * o.abs() + 1e-6);
    }
}

struct ZeroAll;
impl burn::module::ModuleMapper for ZeroAll {
    fn map_float<const D: usize>(
        &mut self,
        param: burn::module::Param<Tensor<D>>,
    ) -> burn::module::Param<Tensor<D>> {
        param.map(|t| t.zeros_like())
    }
}

#[test]
fn global_norm_clipping_matches_the_formula() {
    let device = Device::flex().autodiff();
    device.seed(5);
    let layer: Linear = LinearConfig::new(4, 3).init(&device);
    let x = Tensor::<2>::from_data(
        TensorData::new((0..8).map(|i| i as f32 - 3.0).collect::<Vec<_>>(), [2, 4]),
        &device,
    );
    let loss = layer.forward(x).square().sum();
    let mut grads = GradientsParams::from_grads(loss.backward(), &layer);
    let gw = grads
        .get::<2>(layer.weight.id)
        .unwrap()
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
    let gb = grads
        .get::<1>(layer.bias.as_ref().unwrap().id)
        .unwrap()
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
    let expected: f64 = gw
        .iter()
        .chain(&gb)
        .map(|g| (*g as f64).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!((global_grad_norm(&layer, &grads) - expected).abs() < 1e-3 * expected);
    let before = clip_global_norm(&layer, &mut grads, expected / 4.0);
    assert!((before - expected).abs() < 1e-3 * expected);
    let after = global_grad_norm(&layer, &grads);
    assert!(
        (after - expected / 4.0).abs() < 1e-3 * expected,
        "{after} vs {}",
        expected / 4.0
    );
    // Direction is kept: every component is scaled by the same factor.
    let gw2 = grads
        .get::<2>(layer.weight.id)
        .unwrap()
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
    for (a, b) in gw.iter().zip(&gw2) {
        assert!((b - a / 4.0).abs() < 1e-3 * a.abs().max(1e-3));
    }
    // Below the threshold nothing changes.
    let norm = clip_global_norm(&layer, &mut grads, 1e9);
    assert!((global_grad_norm(&layer, &grads) - norm).abs() < 1e-9);
}

#[test]
fn next_state_loss_pairs_each_action_token_with_the_following_real_state() {
    let device = Device::default();
    // Two windows of K = 3, S = 2; the second is left-padded by one step.
    let t3 = |v: Vec<f32>| Tensor::<3>::from_data(TensorData::new(v, [2, 3, 2]), &device);
    let states = t3(vec![
        0.0, 0.0, 1.0, 1.0, 2.0, 2.0, 9.0, 9.0, 1.0, 0.0, 3.0, 0.0,
    ]);
    let predicted = t3(vec![
        1.0, 3.0, 2.0, 2.0, 7.0, 7.0, 5.0, 5.0, 1.0, 2.0, 0.0, 0.0,
    ]);
    let mask = t2(&[&[1.0, 1.0, 1.0], &[0.0, 1.0, 1.0]], &device);
    // Pairs (t → t+1) with both real: window 0: 0→1, 1→2; window 1: 1→2 only.
    // Squared errors per dimension, averaged over S = 2:
    //   (1−1)² + (3−1)² = 4 → 2;  (2−2)² + (2−2)² = 0 → 0;  (1−3)² + (2−0)² = 8 → 4.
    let loss = next_state_loss(predicted, states, mask).into_scalar::<f32>();
    assert!((loss - 2.0).abs() < 1e-6, "{loss}");
}

/// Every float parameter of a module, flattened, with its shape.
struct Params(Vec<(Vec<usize>, Vec<f32>)>);
impl burn::module::ModuleVisitor for Params {
    fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<Tensor<D>>) {
        let value = param.val();
        let dims = value.dims().to_vec();
        self.0
            .push((dims, value.into_data().try_to_vec::<f32>().unwrap()));
    }
}

fn std_of(values: &[f32]) -> f64 {
    let n = values.len() as f64;
    let mean = values.iter().map(|&v| v as f64).sum::<f64>() / n;
    (values
        .iter()
        .map(|&v| (v as f64 - mean).powi(2))
        .sum::<f64>()
        / n)
        .sqrt()
}

#[test]
fn transformer_blocks_start_from_gpt2_initialisation() {
    use qtbench_agent::gpt_block::GptBlockConfig;
    let device = Device::flex();
    device.seed(3);
    let (h, layers) = (64, 4);
    let block = GptBlockConfig::new(h)
        .with_init_std(0.02)
        .with_layers_in_stack(layers)
        .init(&device);
    let mut params = Params(Vec::new());
    block.visit(&mut params);
    let residual = 0.02 / (2.0 * layers as f64).sqrt();
    let mut seen = [0usize; 3];
    for (dims, values) in &params.0 {
        match dims.as_slice() {
            // Q, K, V: N(0, 0.02²); the attention output projection: the residual std.
            [a, b] if *a == h && *b == h => {
                let s = std_of(values);
                assert!(
                    (s - 0.02).abs() < 0.002 || (s - residual).abs() < 0.0008,
                    "attention weight std {s}"
                );
                seen[0] += 1;
            }
            [a, b] if *a == h && *b == 4 * h => {
                assert!((std_of(values) - 0.02).abs() < 0.001, "MLP in");
                seen[1] += 1;
            }
            [a, b] if *a == 4 * h && *b == h => {
                assert!((std_of(values) - residual).abs() < 0.0005, "MLP out");
                seen[2] += 1;
            }
            // Biases of the linear layers are zero; layer-norm scales are one.
            [n] if *n == 4 * h => assert!(values.iter().all(|&v| v == 0.0), "MLP bias"),
            _ => {}
        }
    }
    assert_eq!(seen, [4, 1, 1], "q, k, v, output; MLP in; MLP out");
    // The default, init_std 0, keeps burn's Kaiming-uniform: std 1/√(3·fan_in) for the MLP's input.
    let plain = GptBlockConfig::new(h).init(&device);
    let mut params = Params(Vec::new());
    plain.visit(&mut params);
    let mlp_in = params.0.iter().find(|(d, _)| d == &[h, 4 * h]).unwrap();
    let expected = 1.0 / (3.0 * h as f64).sqrt();
    assert!((std_of(&mlp_in.1) - expected).abs() < 0.1 * expected);
}
