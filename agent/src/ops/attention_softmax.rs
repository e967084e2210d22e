//! The attention weights, dropout(softmax(scale · QKᵀ + mask)), as one operation of the
//! autodiff graph on the host.
//!
//! burn records them as a scaling, the mask's addition, the softmax's five ops (max,
//! subtraction, exponential, sum, division) and the dropout mask's product, each a pass over the
//! scores with a buffer and a graph node, forward and backward. On the host ([`crate::ops::fused`]
//! on, f32 on burn-flex) [`attention_weights`] computes each row of weights in one pass and
//! its gradient in another, from the weights it kept (dropout's mask is applied on the way out
//! and its zeros on the way back). Elsewhere it is those tensor ops.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::{backend_extension, tensor::FloatTensor, Autodiff, Backend, Dispatch, Flex};
use burn::tensor::activation::softmax;
use burn::tensor::{DType, Device, Shape, Tensor, TensorData};
use rayon::prelude::*;

use crate::ops::dropout::{maybe_dropout, DropoutRng};
use crate::ops::host_tensor::{f32_values, flex_tensor, last_dim};
use crate::ops::simd::{exp_approx, with_avx2};

/// dropout(softmax(`scale` · `scores` + `bias`)) over the last dimension, for `scores
/// [B, H, M, N]` and the additive mask `bias [B, 1, M, N]` (shared by the heads); dropout with
/// probability `prob` when a generator is given (training).
pub fn attention_weights(
    scores: Tensor<4>,
    scale: f32,
    bias: Tensor<4>,
    rng: Option<&mut DropoutRng>,
    prob: f64,
) -> Tensor<4> {
    let on_host = crate::ops::fused::fused_kernels()
        && scores.dtype() == DType::F32
        && scores.device().inner() == Device::flex();
    if !on_host {
        return attention_weights_by_tensor_ops(scores, scale, bias, rng, prob);
    }
    let [b, h, m, n] = scores.dims();
    assert_eq!(bias.dims(), [b, 1, m, n], "attention mask shape");
    // The mask is drawn where burn's path draws it, so that a seed gives the same masks.
    let keep = match rng {
        Some(rng) if prob > 0.0 => {
            assert!(
                prob < 1.0,
                "dropout probability must be below 1, got {prob}"
            );
            rng.keep_mask(b * h * m * n, prob)
        }
        _ => Vec::new(),
    };
    let kept = keep.len();
    let keep = Tensor::<1>::from_data(TensorData::new(keep, [kept]), &Device::flex());
    Tensor::from_dispatch(<Dispatch as AttentionSoftmaxOps>::fused_attention_weights(
        scores.into_dispatch(),
        bias.into_dispatch(),
        keep.into_dispatch(),
        scale,
    ))
}

/// [`attention_weights`] by burn's tensor ops: the reference the fused kernel is pinned to.
pub fn attention_weights_by_tensor_ops(
    scores: Tensor<4>,
    scale: f32,
    bias: Tensor<4>,
    rng: Option<&mut DropoutRng>,
    prob: f64,
) -> Tensor<4> {
    let weights = softmax(scores.mul_scalar(scale) + bias, 3);
    maybe_dropout(weights, rng, prob)
}

/// The attention weights as one operation of burn-flex and of its autodiff decorator.
#[backend_extension(Flex, Autodiff)]
pub trait AttentionSoftmaxOps: Backend {
    /// dropout(softmax(`scale` · `scores` + `bias`)) with the dropout mask `keep` (0 or
    /// 1 / (1 − p) per weight; empty: no dropout).
    fn fused_attention_weights(
        scores: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        keep: FloatTensor<Self>,
        scale: f32,
    ) -> FloatTensor<Self>;
}

impl AttentionSoftmaxOps for Flex {
    fn fused_attention_weights(
        scores: FlexTensor,
        bias: FlexTensor,
        keep: FlexTensor,
        scale: f32,
    ) -> FlexTensor {
        forward(&scores, &bias, &keep, scale).output
    }
}

#[derive(Debug)]
struct AttentionSoftmaxBackward;

/// The softmax before dropout, the dropout mask and the scale.
#[derive(Clone, Debug)]
struct SavedForBackward {
    softmax: FlexTensor,
    keep: FlexTensor,
    scale: f32,
    heads: usize,
}

impl Backward<Flex, 2> for AttentionSoftmaxBackward {
    type State = SavedForBackward;

    fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_scores, node_bias] = ops.parents;
        let output_grad = grads.consume::<Flex>(&ops.node);
        let saved = ops.state;
        let mut d_logits = backward(&output_grad, &saved.softmax, &saved.keep);
        let shape = saved.softmax.layout().shape().clone();
        if let Some(node) = node_bias {
            // The mask is shared by the heads: its gradient sums theirs.
            let (b, h) = (shape[0], saved.heads);
            let per_head = d_logits.len() / (b * h);
            let mut d_bias = vec![0.0f32; b * per_head];
            for (i, chunk) in d_logits.chunks(per_head).enumerate() {
                let target = &mut d_bias[(i / h) * per_head..(i / h + 1) * per_head];
                for (t, &g) in target.iter_mut().zip(chunk) {
                    *t += g;
                }
            }
            let bias_shape = Shape::new([b, 1, shape[2], shape[3]]);
            grads.register::<Flex>(node.id, flex_tensor(d_bias, bias_shape));
        }
        if let Some(node) = node_scores {
            for g in d_logits.iter_mut() {
                *g *= saved.scale;
            }
            grads.register::<Flex>(node.id, flex_tensor(d_logits, shape));
        }
    }
}

impl<C: CheckpointStrategy> AttentionSoftmaxOps for Autodiff<Flex, C> {
    fn fused_attention_weights(
        scores: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        keep: FloatTensor<Self>,
        scale: f32,
    ) -> FloatTensor<Self> {
        let (scores, scores_node) = scores.into_parts();
        let (bias, bias_node) = bias.into_parts();
        let keep = keep.into_primitive();
        match AttentionSoftmaxBackward
            .prepare::<C>([scores_node, bias_node])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let pass = forward(&scores, &bias, &keep, scale);
                let saved = SavedForBackward {
                    softmax: pass.softmax,
                    keep,
                    scale,
                    heads: scores.layout().shape()[1],
                };
                prep.finish(saved, pass.output)
            }
            OpsKind::UnTracked(prep) => prep.finish(forward(&scores, &bias, &keep, scale).output),
        }
    }
}

/// Rows per parallel task (each row is independent, so the split does not change the bits).
const ROWS_PER_TASK: usize = 256;

/// The weights after dropout, and the softmax before it (the same tensor without dropout).
struct ForwardPass {
    output: FlexTensor,
    softmax: FlexTensor,
}

fn forward(scores: &FlexTensor, bias: &FlexTensor, keep: &FlexTensor, scale: f32) -> ForwardPass {
    let shape = scores.layout().shape().clone();
    let (h, m, n) = (shape[1], shape[2], shape[3]);
    let (scores, bias, keep) = (f32_values(scores), f32_values(bias), f32_values(keep));
    assert!(
        keep.is_empty() || keep.len() == scores.len(),
        "dropout mask of another size"
    );
    let mut softmax = vec![0.0f32; scores.len()];
    softmax
        .par_chunks_mut(ROWS_PER_TASK * n)
        .enumerate()
        .for_each(|(task, out)| {
            with_avx2(
                #[inline(always)]
                || {
                    for (r, out) in out.chunks_mut(n).enumerate() {
                        let row = task * ROWS_PER_TASK + r;
                        // Row (b, head, i) reads mask row (b, 0, i).
                        let (b, i) = (row / (h * m), row % m);
                        let mask = &bias[(b * m + i) * n..(b * m + i + 1) * n];
                        softmax_row(&scores[row * n..(row + 1) * n], mask, scale, out);
                    }
                },
            )
        });
    let softmax = flex_tensor(softmax, shape.clone());
    // Without dropout the weights are the softmax itself: one buffer, shared.
    let output = if keep.is_empty() {
        softmax.clone()
    } else {
        let values = f32_values(&softmax);
        let dropped = values.iter().zip(keep.iter()).map(|(s, k)| s * k).collect();
        flex_tensor(dropped, shape)
    };
    ForwardPass { output, softmax }
}

/// softmax(scale · scores + mask) of one row into `out`. Exponents below −87 (masked keys)
/// give exactly 0, as libm's exponential does there.
#[inline(always)]
fn softmax_row(scores: &[f32], mask: &[f32], scale: f32, out: &mut [f32]) {
    for ((o, &s), &b) in out.iter_mut().zip(scores).zip(mask) {
        *o = s * scale + b;
    }
    let max = out.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    for o in out.iter_mut() {
        let d = *o - max;
        *o = if d < -87.0 { 0.0 } else { exp_approx(d) };
    }
    let sum: f32 = out.iter().sum();
    for o in out.iter_mut() {
        *o /= sum;
    }
}

/// The gradient of the logits (scale · scores + mask): y·(g' − Σ y·g') with g' = g·keep.
fn backward(output_grad: &FlexTensor, softmax: &FlexTensor, keep: &FlexTensor) -> Vec<f32> {
    let n = last_dim(softmax);
    let (g, y, keep) = (
        f32_values(output_grad),
        f32_values(softmax),
        f32_values(keep),
    );
    assert_eq!(
        g.len(),
        y.len(),
        "attention weights: gradient of another shape"
    );
    let mut d = vec![0.0f32; y.len()];
    d.par_chunks_mut(ROWS_PER_TASK * n)
        .enumerate()
        .for_each(|(task, out)| {
            with_avx2(
                #[inline(always)]
                || {
                    let start = task * ROWS_PER_TASK * n;
                    for (r, out) in out.chunks_mut(n).enumerate() {
                        let at = start + r * n;
                        let (g, y) = (&g[at..at + n], &y[at..at + n]);
                        if keep.is_empty() {
                            logit_grad_row(g, y, None, out);
                        } else {
                            logit_grad_row(g, y, Some(&keep[at..at + n]), out);
                        }
                    }
                },
            )
        });
    d
}

#[inline(always)]
fn logit_grad_row(g: &[f32], y: &[f32], keep: Option<&[f32]>, out: &mut [f32]) {
    match keep {
        Some(keep) => {
            for ((o, &g), &k) in out.iter_mut().zip(g).zip(keep) {
                *o = g * k;
            }
        }
        None => out.copy_from_slice(g),
    }
    let dot: f32 = out.iter().zip(y).map(|(g, y)| g * y).sum();
    for (o, &y) in out.iter_mut().zip(y) {
        *o = y * (*o - dot);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::attention_mask::attention_bias;
    use crate::ops::host_tensor::testing::{assert_close, on_threads, paired, values};
    use burn::tensor::{Bool, Distribution};

    /// A causal mask over 7 tokens for 3 sequences, the first two tokens of the second padding.
    fn mask(device: &Device) -> Tensor<4> {
        let mut padding = vec![false; 3 * 7];
        padding[7] = true;
        padding[8] = true;
        attention_bias(Tensor::<2, Bool>::from_data(
            TensorData::new(padding, [3, 7]),
            device,
        ))
    }

    /// Weights, d scores of `loss = Σ weights·w` through the fused op and through burn's ops,
    /// dropout from the same seed on both sides.
    fn both_ways(scores: Tensor<4>, w: Tensor<4>, prob: f64) -> [(Vec<f32>, Vec<f32>); 2] {
        let device = scores.device();
        let run = |fused: bool| {
            let scores = scores.clone().require_grad();
            let mut rng = DropoutRng::seed_from_u64(3);
            let rng = (prob > 0.0).then_some(&mut rng);
            let y = if fused {
                attention_weights(scores.clone(), 0.35, mask(&device), rng, prob)
            } else {
                attention_weights_by_tensor_ops(scores.clone(), 0.35, mask(&device), rng, prob)
            };
            let grads = (y.clone() * w.clone()).sum().backward();
            [values(y), values(scores.grad(&grads).unwrap())]
        };
        paired(run(true), run(false))
    }

    #[test]
    fn fused_attention_weights_match_burns_values_and_gradients() {
        let device = Device::flex().autodiff();
        device.seed(21);
        for prob in [0.0, 0.1] {
            let dist = Distribution::Normal(0.0, 3.0);
            let scores = Tensor::<4>::random([3, 2, 7, 7], dist, &device);
            let w = Tensor::<4>::random([3, 2, 7, 7], dist, &device);
            let [y, d] = both_ways(scores, w, prob);
            assert_close("weights", &y.0, &y.1, 2e-6);
            assert_close("d scores", &d.0, &d.1, 2e-5);
            // Masked keys (the future, the padding) weigh exactly nothing for a real query
            // (a padded query sees no real key; its output is never read).
            let visible = values(mask(&device).equal_elem(0.0).float());
            for (i, &weight) in y.0.iter().enumerate() {
                let (b, at) = (i / (2 * 49), i % 49);
                let query = &visible[b * 49 + at / 7 * 7..][..7];
                if visible[b * 49 + at] == 0.0 && query.contains(&1.0) {
                    assert_eq!(weight, 0.0, "weight {i} on a masked key");
                }
            }
            if prob > 0.0 {
                assert!(y.0.iter().any(|&v| v == 0.0 && v.is_sign_positive()));
            }
        }
    }

    #[test]
    fn fused_attention_weights_are_bit_identical_on_any_thread_count() {
        let device = Device::flex().autodiff();
        device.seed(22);
        let dist = Distribution::Normal(0.0, 1.0);
        let scores = Tensor::<4>::random([3, 200, 7, 7], dist, &device);
        let w = Tensor::<4>::random([3, 200, 7, 7], dist, &device);
        let run = |threads: usize| {
            on_threads(threads, || {
                let scores = scores.clone().require_grad();
                let mut rng = DropoutRng::seed_from_u64(5);
                let y = attention_weights(scores.clone(), 0.5, mask(&device), Some(&mut rng), 0.1);
                let grads = (y.clone() * w.clone()).sum().backward();
                let bits = |v: Vec<f32>| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                (bits(values(y)), bits(values(scores.grad(&grads).unwrap())))
            })
        };
        assert_eq!(run(1), run(3));
    }

    #[test]
    fn a_tracked_mask_gets_the_heads_summed_gradient() {
        let device = Device::flex().autodiff();
        device.seed(23);
        let dist = Distribution::Normal(0.0, 1.0);
        let scores = Tensor::<4>::random([3, 2, 7, 7], dist, &device);
        let w = Tensor::<4>::random([3, 2, 7, 7], dist, &device);
        let run = |fused: bool| {
            let bias = mask(&device).clamp_min(-30.0).require_grad();
            let y = if fused {
                attention_weights(scores.clone(), 0.5, bias.clone(), None, 0.0)
            } else {
                attention_weights_by_tensor_ops(scores.clone(), 0.5, bias.clone(), None, 0.0)
            };
            let grads = (y * w.clone()).sum().backward();
            values(bias.grad(&grads).unwrap())
        };
        assert_close("d mask", &run(true), &run(false), 2e-5);
    }
}
