//! `bench kernels`: each fused host kernel beside the burn ops it replaces, interleaved in one
//! process (the same data, the same threads, alternating calls), two rounds.

use std::hint::black_box;
use std::time::Instant;

use anyhow::Result;
use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Device, Tensor, TensorData};
use qtbench_agent::attention_softmax::{attention_weights, attention_weights_by_tensor_ops};
use qtbench_agent::bf16_gemm;
use qtbench_agent::dropout::DropoutRng;
use qtbench_agent::fused_adam::FusedAdamConfig;
use qtbench_agent::layer_norm::{layer_norm_by_tensor_ops, LayerNorm, LayerNormConfig};
use qtbench_agent::linear::linear;
use qtbench_agent::mish::{mish, mish_by_tensor_ops};
use qtbench_agent::mlp::{Mlp, MlpConfig};
use qtbench_agent::ops::attention_mask::attention_bias;
use qtbench_agent::precision::{set_matmul_precision, MatmulPrecision};

/// Rounds of the interleaved comparison (the VMs drift within minutes; a round's ratio is its own).
const ROUNDS: usize = 2;

/// Milliseconds per call of `f` on `x`, the mean over `calls` (at least 1) after two warm-up
/// calls. With `tracked`, each call gets `x` as a fresh autodiff leaf that requires a
/// gradient: a leaf that outlived the calls would gather every call's graph, and each
/// `backward` would then sweep all of them.
fn ms_per_call(
    calls: usize,
    x: &Tensor<2>,
    tracked: bool,
    f: impl Fn(Tensor<2>) -> Tensor<2>,
) -> f64 {
    let input = || {
        if tracked {
            x.clone().autodiff().require_grad()
        } else {
            x.clone()
        }
    };
    for _ in 0..2 {
        black_box(f(input()));
    }
    let start = Instant::now();
    for _ in 0..calls {
        black_box(f(input()));
    }
    start.elapsed().as_secs_f64() * 1e3 / calls as f64
}

/// A critic-shaped MLP for the Adam measurement: state and action (6) in, three hidden layers
/// of `width`, one value out.
fn adam_critic(width: usize) -> Mlp {
    MlpConfig::new(6, 1)
        .with_hidden(width)
        .with_hidden_layers(3)
        .init(&Device::flex().autodiff())
}

/// Milliseconds per Adam step over every parameter of a fresh [`adam_critic`] (only the step is
/// timed; each step's gradients come from a fresh backward pass), by qtbench's fused Adam or
/// burn's.
fn adam_ms(calls: usize, width: usize, fused: bool) -> f64 {
    let mut optimiser = if fused {
        FusedAdamConfig::new().init()
    } else {
        AdamConfig::new().init()
    };
    let mut critic = adam_critic(width);
    let x = Tensor::<2>::ones([64, 6], &Device::flex().autodiff());
    let mut elapsed = 0.0;
    for call in 0..calls + 2 {
        let grads =
            GradientsParams::from_grads(critic.forward(x.clone()).sum().backward(), &critic);
        let start = Instant::now();
        critic = optimiser.step(1e-3, critic, grads);
        if call >= 2 {
            elapsed += start.elapsed().as_secs_f64();
        }
    }
    elapsed * 1e3 / calls as f64
}

/// The activations' sizes: the critics' `[rows × cols]` (Mish), the policy's
/// `[policy_rows × policy_width]` (layer norm, linear) and its attention over `tokens`
/// (`policy_rows / tokens` sequences).
pub(crate) struct KernelShapes {
    pub rows: usize,
    pub cols: usize,
    pub policy_rows: usize,
    pub policy_width: usize,
    pub tokens: usize,
}

/// Deterministic activations in [−4, 4).
fn activations(rows: usize, cols: usize) -> TensorData {
    let values: Vec<f32> = (0..rows * cols)
        .map(|i| ((i as f32 * 0.618_034).fract() - 0.5) * 8.0)
        .collect();
    TensorData::new(values, [rows, cols])
}

/// Layer norm's value and, for a tracked input, its gradients (of the sum of its outputs) by
/// the fused op or by burn's; a tracked input gets a fresh layer norm (see [`ms_per_call`]).
fn layer_norm_pass(norm: &LayerNorm, x: Tensor<2>, fused: bool) -> Tensor<2> {
    let fresh;
    let norm = if x.is_tracked() {
        fresh = LayerNormConfig::new(norm.gamma.dims()[0]).init(&x.device());
        &fresh
    } else {
        norm
    };
    let y = if fused {
        norm.forward(x.clone())
    } else {
        layer_norm_by_tensor_ops(x.clone(), norm.gamma.val(), norm.beta.val(), 1e-5)
    };
    if x.is_tracked() {
        let grads = y.clone().sum().backward();
        black_box(x.grad(&grads));
    }
    y
}

/// The policy MLP's first layer (width → 4·width, biased) by the fused op or by burn's, with
/// its gradients for a tracked input (a fresh layer each time, see [`ms_per_call`]).
fn linear_pass(layer: &Linear, x: Tensor<2>, fused: bool) -> Tensor<2> {
    let fresh;
    let layer = if x.is_tracked() {
        let [d_in, d_out] = layer.weight.dims();
        fresh = LinearConfig::new(d_in, d_out).init(&x.device());
        &fresh
    } else {
        layer
    };
    let y = if fused {
        linear(layer, x.clone())
    } else {
        layer.forward(x.clone())
    };
    if x.is_tracked() {
        let grads = y.clone().sum().backward();
        black_box(x.grad(&grads));
    }
    y
}

/// The policy's attention weights over `tokens` tokens (causal, no padding), the scores given
/// as `[batch · tokens, tokens]`; with dropout 0.1 and the scores' gradient for a tracked input.
fn attention_pass(x: Tensor<2>, tokens: usize, fused: bool) -> Tensor<2> {
    let [rows, _] = x.dims();
    let batch = rows / tokens;
    let device = x.device();
    let scores = x.clone().reshape([batch, 1, tokens, tokens]);
    let padding = Tensor::<2, burn::tensor::Bool>::from_data(
        TensorData::new(vec![false; batch * tokens], [batch, tokens]),
        &device,
    );
    let mask = attention_bias(padding);
    let mut rng = DropoutRng::seed_from_u64(0);
    let (rng, prob) = if x.is_tracked() {
        (Some(&mut rng), 0.1)
    } else {
        (None, 0.0)
    };
    let y = if fused {
        attention_weights(scores, 0.125, mask, rng, prob)
    } else {
        attention_weights_by_tensor_ops(scores, 0.125, mask, rng, prob)
    };
    if x.is_tracked() {
        let grads = y.clone().sum().backward();
        black_box(x.grad(&grads));
    }
    y.reshape([rows, tokens])
}

pub(crate) fn bench_kernels(calls: usize, shapes: &KernelShapes) -> Result<()> {
    let KernelShapes {
        rows,
        cols,
        policy_rows,
        policy_width,
        tokens,
    } = *shapes;
    anyhow::ensure!(
        calls >= 1 && rows >= 1 && cols >= 1 && policy_rows >= 1 && policy_width >= 1,
        "calls, rows, cols, policy rows and policy width must be at least 1"
    );
    anyhow::ensure!(
        tokens >= 1 && policy_rows % tokens == 0,
        "tokens must be at least 1 and divide the policy rows ({policy_rows}), got {tokens}"
    );
    // The allocator setting `train` runs with, so that buffers are reused as they are there.
    qtbench_agent::keep_freed_tensor_memory();
    let critic_input = Tensor::<2>::from_data(activations(rows, cols), &Device::flex());
    let policy_input =
        Tensor::<2>::from_data(activations(policy_rows, policy_width), &Device::flex());
    let norm = LayerNormConfig::new(policy_width).init(&Device::flex());
    let mlp_in = LinearConfig::new(policy_width, 4 * policy_width).init(&Device::flex());
    let attention_input = Tensor::<2>::from_data(activations(policy_rows, tokens), &Device::flex());
    let threads = std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "all".into());
    println!(
        "{:<66} {:>9} {:>9} {:>7}",
        format!("kernel, RAYON_NUM_THREADS {threads}"),
        "fused ms",
        "ops ms",
        "ratio"
    );
    let critic = format!("[{rows} × {cols}]");
    let policy = format!("[{policy_rows} × {policy_width}]");
    let linear_shape = format!("[{policy_rows} × {policy_width} → {}]", 4 * policy_width);
    let attention_shape = format!("[{} × {tokens} × {tokens}]", policy_rows / tokens);
    let adam_label = format!(
        "Adam, one step of a 3 × {cols} critic ({} parameters)",
        adam_critic(cols).num_params()
    );
    for round in 1..=ROUNDS {
        let compare = |label: &str,
                       input: &Tensor<2>,
                       tracked: bool,
                       pass: &dyn Fn(Tensor<2>, bool) -> Tensor<2>| {
            let fused = ms_per_call(calls, input, tracked, |x| pass(x, true));
            let ops = ms_per_call(calls, input, tracked, |x| pass(x, false));
            report(label, fused, ops, round);
        };
        let mish_pass = |x: Tensor<2>, fused| {
            let y = if fused {
                mish(x.clone())
            } else {
                mish_by_tensor_ops(x.clone())
            };
            if x.is_tracked() {
                let grads = y.clone().sum().backward();
                black_box(x.grad(&grads));
            }
            y
        };
        let norm_pass = |x, fused| layer_norm_pass(&norm, x, fused);
        let linear = |x, fused| linear_pass(&mlp_in, x, fused);
        // The fused layer with bf16 products ("fused" column) and with f32 ones.
        let linear_at_bf16 = |x, bf16: bool| {
            let precision = if bf16 {
                MatmulPrecision::Bf16
            } else {
                MatmulPrecision::F32
            };
            set_matmul_precision(precision).expect("bf16 was detected");
            let y = linear_pass(&mlp_in, x, true);
            set_matmul_precision(MatmulPrecision::F32).expect("f32 is always there");
            y
        };
        let attention = |x, fused| attention_pass(x, tokens, fused);
        for (kind, tracked) in [
            ("forward and backward (a trained critic)", true),
            ("value only (targets, inference)", false),
        ] {
            let label = format!("critic Mish, {kind} {critic}");
            compare(&label, &critic_input, tracked, &mish_pass);
        }
        for (kind, tracked) in [
            ("forward and backward (training)", true),
            ("forward (targets, inference)", false),
        ] {
            let label = format!("layer norm, {kind} {policy}");
            compare(&label, &policy_input, tracked, &norm_pass);
            let label = format!("linear + bias, {kind} {linear_shape}");
            compare(&label, &policy_input, tracked, &linear);
            if bf16_gemm::available() {
                let label = format!("linear + bias at bf16 against f32, {kind} {linear_shape}");
                compare(&label, &policy_input, tracked, &linear_at_bf16);
            }
        }
        for (kind, tracked) in [
            ("dropout and backward (training)", true),
            ("forward (targets, inference)", false),
        ] {
            let label = format!("attention weights, {kind} {attention_shape}");
            compare(&label, &attention_input, tracked, &attention);
        }
        report(
            &adam_label,
            adam_ms(calls, cols, true),
            adam_ms(calls, cols, false),
            round,
        );
    }
    Ok(())
}

fn report(label: &str, fused: f64, ops: f64, round: usize) {
    println!(
        "{label:<66} {fused:>9.3} {ops:>9.3} {:>6.2}x   round {round}",
        ops / fused
    );
}
