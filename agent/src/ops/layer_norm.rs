//! Layer norm over the last dimension, as one operation of the autodiff graph on the host.
//!
//! burn's autodiff records layer norm as the ten tensor ops of its definition (two means, a
//! subtraction, a square, a square root, a division, the scale and the shift), each a pass over
//! the activations forward and another backward, with a buffer and a graph node of its own.
//! On the host ([`crate::runtime::devices::is_host`] with burn-flex) this module's [`LayerNorm`] runs one
//! pass per row forward and one backward instead: a backend extension of burn-flex and of its
//! autodiff decorator, whose backward is written by hand. Elsewhere it is burn's `layer_norm`.
//! Both compute `(x − mean) / √(var + ε) · γ + β` with the biased variance, as PyTorch's
//! `nn.LayerNorm` does.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::{backend_extension, tensor::FloatTensor, Autodiff, Backend, Dispatch, Flex};
use burn::config::Config;
use burn::module::{Module, Param};
use burn::nn::Initializer;
use burn::tensor::{DType, Device, Shape, Tensor};
use rayon::prelude::*;

use crate::ops::host_tensor::{f32_values, flex_tensor};
use crate::ops::simd::with_avx2;

/// A layer norm's width and ε (PyTorch's and burn's default 1e-5).
#[derive(Config, Debug, PartialEq)]
pub struct LayerNormConfig {
    pub d_model: usize,
    #[config(default = 1e-5)]
    pub epsilon: f64,
}

/// γ and β over the last dimension; the same parameter names as burn's `LayerNorm`.
#[derive(Module, Debug)]
pub struct LayerNorm {
    pub gamma: Param<Tensor<1>>,
    pub beta: Param<Tensor<1>>,
    epsilon: f64,
}

impl LayerNormConfig {
    /// γ = 1, β = 0.
    pub fn init(&self, device: &Device) -> LayerNorm {
        LayerNorm {
            gamma: Initializer::Ones.init([self.d_model], device),
            beta: Initializer::Zeros.init([self.d_model], device),
            epsilon: self.epsilon,
        }
    }
}

impl LayerNorm {
    /// Normalises `x [..., d_model]` over its last dimension.
    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        let (gamma, beta) = (self.gamma.val(), self.beta.val());
        if fused_here(&x) {
            Tensor::from_dispatch(<Dispatch as LayerNormOps>::fused_layer_norm(
                x.into_dispatch(),
                gamma.into_dispatch(),
                beta.into_dispatch(),
                self.epsilon as f32,
            ))
        } else {
            layer_norm_by_tensor_ops(x, gamma, beta, self.epsilon)
        }
    }
}

/// burn's own layer norm: the reference the fused kernel is pinned to, and the path on devices
/// other than the host.
pub fn layer_norm_by_tensor_ops<const D: usize>(
    x: Tensor<D>,
    gamma: Tensor<1>,
    beta: Tensor<1>,
    epsilon: f64,
) -> Tensor<D> {
    burn::tensor::module::layer_norm(x, gamma, Some(beta), epsilon)
}

/// Whether `x` takes the fused op: f32 on burn-flex under autodiff, unless the fused kernels are
/// off ([`crate::ops::fused`]). Without autodiff burn-flex's own layer norm is already one kernel.
fn fused_here<const D: usize>(x: &Tensor<D>) -> bool {
    crate::ops::fused::fused_kernels()
        && x.is_autodiff()
        && x.dtype() == DType::F32
        && x.device().inner() == Device::flex()
}

/// Layer norm as one operation of burn-flex and of its autodiff decorator.
#[backend_extension(Flex, Autodiff)]
pub trait LayerNormOps: Backend {
    /// `(x − mean) / √(var + ε) · γ + β` over the last dimension of `x`.
    fn fused_layer_norm(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        epsilon: f32,
    ) -> FloatTensor<Self>;
}

impl LayerNormOps for Flex {
    fn fused_layer_norm(
        x: FlexTensor,
        gamma: FlexTensor,
        beta: FlexTensor,
        epsilon: f32,
    ) -> FlexTensor {
        // burn-flex's own forward kernel is the fastest without a backward pass to feed.
        <Flex as burn::backend::ops::ModuleOps<Flex>>::layer_norm(
            x,
            gamma,
            Some(beta),
            epsilon as f64,
        )
    }
}

/// The backward step: what it keeps of the forward pass.
#[derive(Debug)]
struct LayerNormBackward;

/// The normalised input x̂ `[rows · d]`, each row's 1 / √(var + ε), and γ.
#[derive(Clone, Debug)]
struct SavedForBackward {
    normalized: FlexTensor,
    inverse_std: std::sync::Arc<Vec<f32>>,
    gamma: FlexTensor,
}

impl Backward<Flex, 3> for LayerNormBackward {
    type State = SavedForBackward;

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_x, node_gamma, node_beta] = ops.parents;
        let output_grad = grads.consume::<Flex>(&ops.node);
        let saved = ops.state;
        let parts = backward(
            &output_grad,
            &saved.normalized,
            &saved.inverse_std,
            &saved.gamma,
        );
        if let Some(node) = node_x {
            grads.register::<Flex>(node.id, parts.x);
        }
        if let Some(node) = node_gamma {
            grads.register::<Flex>(node.id, parts.gamma);
        }
        if let Some(node) = node_beta {
            grads.register::<Flex>(node.id, parts.beta);
        }
    }
}

impl<C: CheckpointStrategy> LayerNormOps for Autodiff<Flex, C> {
    fn fused_layer_norm(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        epsilon: f32,
    ) -> FloatTensor<Self> {
        let (x_plain, x_node) = x.into_parts();
        let (gamma_plain, gamma_node) = gamma.into_parts();
        let (beta_plain, beta_node) = beta.into_parts();
        match LayerNormBackward
            .prepare::<C>([x_node, gamma_node, beta_node])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let pass = forward(&x_plain, &gamma_plain, &beta_plain, epsilon);
                let saved = SavedForBackward {
                    normalized: pass.normalized,
                    inverse_std: std::sync::Arc::new(pass.inverse_std),
                    gamma: gamma_plain,
                };
                prep.finish(saved, pass.output)
            }
            OpsKind::UnTracked(prep) => prep.finish(<Flex as LayerNormOps>::fused_layer_norm(
                x_plain,
                gamma_plain,
                beta_plain,
                epsilon,
            )),
        }
    }
}

/// Rows per parallel task: fixed, so that γ's and β's gradients (summed over rows, a block's
/// partial sums then the blocks in order) come out the same on any number of threads.
const ROWS_PER_TASK: usize = 64;

/// The forward pass's output, and x̂ and 1 / √(var + ε) for the backward pass.
struct ForwardPass {
    output: FlexTensor,
    normalized: FlexTensor,
    inverse_std: Vec<f32>,
}

fn forward(x: &FlexTensor, gamma: &FlexTensor, beta: &FlexTensor, epsilon: f32) -> ForwardPass {
    let shape = x.layout().shape().clone();
    let d = shape[shape.num_dims() - 1];
    let (input, gamma, beta) = (f32_values(x), f32_values(gamma), f32_values(beta));
    assert_eq!(
        gamma.len(),
        d,
        "layer norm: γ has {} values for width {d}",
        gamma.len()
    );
    assert_eq!(
        beta.len(),
        d,
        "layer norm: β has {} values for width {d}",
        beta.len()
    );
    assert!(d > 0, "layer norm over an empty last dimension");
    let rows = input.len() / d;
    let mut output = vec![0.0f32; input.len()];
    let mut normalized = vec![0.0f32; input.len()];
    let mut inverse_std = vec![0.0f32; rows];
    let block = ROWS_PER_TASK * d;
    output
        .par_chunks_mut(block)
        .zip(normalized.par_chunks_mut(block))
        .zip(input.par_chunks(block))
        .zip(inverse_std.par_chunks_mut(ROWS_PER_TASK))
        .for_each(|(((out, norm), inp), inv)| {
            let rows = Rows {
                d,
                gamma: &gamma,
                beta: &beta,
                epsilon,
            };
            with_avx2(
                #[inline(always)]
                || rows.normalize(inp, out, norm, inv),
            )
        });
    ForwardPass {
        output: flex_tensor(output, shape.clone()),
        normalized: flex_tensor(normalized, shape),
        inverse_std,
    }
}

/// A block of rows' parameters: the width, γ, β and ε.
struct Rows<'a> {
    d: usize,
    gamma: &'a [f32],
    beta: &'a [f32],
    epsilon: f32,
}

impl Rows<'_> {
    /// Normalises the rows of `input` into `output`, x̂ into `normalized` and each row's
    /// 1 / √(var + ε) into `inverse_std`.
    #[inline(always)]
    fn normalize(
        &self,
        input: &[f32],
        output: &mut [f32],
        normalized: &mut [f32],
        inverse_std: &mut [f32],
    ) {
        let d = self.d;
        let rows = output
            .chunks_mut(d)
            .zip(normalized.chunks_mut(d))
            .zip(input.chunks(d))
            .zip(inverse_std.iter_mut());
        for (((out, norm), row), inv) in rows {
            let mean = sum(row) / d as f32;
            let var = sum_sq_dev(row, mean) / d as f32;
            let rstd = 1.0 / (var + self.epsilon).sqrt();
            *inv = rstd;
            for ((((o, n), &x), &g), &b) in out
                .iter_mut()
                .zip(norm.iter_mut())
                .zip(row)
                .zip(self.gamma)
                .zip(self.beta)
            {
                *n = (x - mean) * rstd;
                *o = *n * g + b;
            }
        }
    }
}

/// Gradients of x, γ and β.
struct BackwardPass {
    x: FlexTensor,
    gamma: FlexTensor,
    beta: FlexTensor,
}

/// dx = (g − mean(g) − x̂·mean(g·x̂)) / √(var + ε) with g = dy·γ; dγ = Σ dy·x̂; dβ = Σ dy.
fn backward(
    output_grad: &FlexTensor,
    normalized: &FlexTensor,
    inverse_std: &[f32],
    gamma: &FlexTensor,
) -> BackwardPass {
    let shape = normalized.layout().shape().clone();
    let (dy, xhat, gamma) = (
        f32_values(output_grad),
        f32_values(normalized),
        f32_values(gamma),
    );
    let d = gamma.len();
    assert_eq!(
        dy.len(),
        xhat.len(),
        "layer norm: gradient of another shape"
    );
    let mut dx = vec![0.0f32; dy.len()];
    let block = ROWS_PER_TASK * d;
    let partials: Vec<(Vec<f32>, Vec<f32>)> = dx
        .par_chunks_mut(block)
        .zip(dy.par_chunks(block))
        .zip(xhat.par_chunks(block))
        .zip(inverse_std.par_chunks(ROWS_PER_TASK))
        .map(|(((dx, dy), xhat), inv)| {
            with_avx2(
                #[inline(always)]
                || backward_rows(&gamma, dy, xhat, inv, dx),
            )
        })
        .collect();
    let mut dgamma = vec![0.0f32; d];
    let mut dbeta = vec![0.0f32; d];
    for (part_gamma, part_beta) in &partials {
        for (total, part) in dgamma.iter_mut().zip(part_gamma) {
            *total += part;
        }
        for (total, part) in dbeta.iter_mut().zip(part_beta) {
            *total += part;
        }
    }
    BackwardPass {
        x: flex_tensor(dx, shape),
        gamma: flex_tensor(dgamma, Shape::new([d])),
        beta: flex_tensor(dbeta, Shape::new([d])),
    }
}

/// One block's dx, and its rows' sums of dy·x̂ and dy (dγ's and dβ's parts).
#[inline(always)]
fn backward_rows(
    gamma: &[f32],
    dy: &[f32],
    xhat: &[f32],
    inverse_std: &[f32],
    dx: &mut [f32],
) -> (Vec<f32>, Vec<f32>) {
    let d = gamma.len();
    let mut dgamma = vec![0.0f32; d];
    let mut dbeta = vec![0.0f32; d];
    let mut g = vec![0.0f32; d];
    let rows = dx
        .chunks_mut(d)
        .zip(dy.chunks(d))
        .zip(xhat.chunks(d))
        .zip(inverse_std);
    for (((dx, dy), xhat), &rstd) in rows {
        for (((((g, &dy), &x), &gamma), dgamma), dbeta) in g
            .iter_mut()
            .zip(dy)
            .zip(xhat)
            .zip(gamma)
            .zip(dgamma.iter_mut())
            .zip(dbeta.iter_mut())
        {
            *g = dy * gamma;
            *dgamma += dy * x;
            *dbeta += dy;
        }
        let mean_g = sum(&g) / d as f32;
        let mean_gx = dot(&g, xhat) / d as f32;
        for ((dx, &g), &x) in dx.iter_mut().zip(&g).zip(xhat) {
            *dx = (g - mean_g - x * mean_gx) * rstd;
        }
    }
    (dgamma, dbeta)
}

/// Lanes of the partial sums: enough independent accumulators for the compiler to vectorise.
const LANES: usize = 8;

fn sum(values: &[f32]) -> f32 {
    let mut lanes = [0.0f32; LANES];
    let chunks = values.chunks_exact(LANES);
    let tail: f32 = chunks.remainder().iter().sum();
    for chunk in chunks {
        for (lane, &v) in lanes.iter_mut().zip(chunk) {
            *lane += v;
        }
    }
    lanes.iter().sum::<f32>() + tail
}

fn sum_sq_dev(values: &[f32], mean: f32) -> f32 {
    let mut lanes = [0.0f32; LANES];
    let chunks = values.chunks_exact(LANES);
    let tail: f32 = chunks
        .remainder()
        .iter()
        .map(|v| (v - mean) * (v - mean))
        .sum();
    for chunk in chunks {
        for (lane, &v) in lanes.iter_mut().zip(chunk) {
            *lane += (v - mean) * (v - mean);
        }
    }
    lanes.iter().sum::<f32>() + tail
}

fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut lanes = [0.0f32; LANES];
    let chunks = a.chunks_exact(LANES).zip(b.chunks_exact(LANES));
    let start = a.len() - a.len() % LANES;
    let tail: f32 = a[start..].iter().zip(&b[start..]).map(|(x, y)| x * y).sum();
    for (ca, cb) in chunks {
        for ((lane, &x), &y) in lanes.iter_mut().zip(ca).zip(cb) {
            *lane += x * y;
        }
    }
    lanes.iter().sum::<f32>() + tail
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::host_tensor::testing::{assert_close, on_threads, paired, values};
    use burn::tensor::{Distribution, TensorData};

    /// A layer norm with γ and β away from 1 and 0, so that their gradients and the γ in dx
    /// are exercised.
    fn perturbed(d: usize, device: &Device) -> LayerNorm {
        let mut norm = LayerNormConfig::new(d).init(device);
        norm.gamma =
            Param::from_tensor(Tensor::random([d], Distribution::Uniform(0.5, 1.5), device));
        norm.beta = Param::from_tensor(Tensor::random([d], Distribution::Normal(0.0, 0.3), device));
        norm
    }

    /// Output, dx, dγ, dβ of `loss = Σ y·w` through the fused op and through burn's.
    fn both_ways(x: Tensor<3>, weights: Tensor<3>, norm: &LayerNorm) -> [(Vec<f32>, Vec<f32>); 4] {
        let run = |fused: bool| {
            let x = x.clone().require_grad();
            let y = if fused {
                norm.forward(x.clone())
            } else {
                layer_norm_by_tensor_ops(x.clone(), norm.gamma.val(), norm.beta.val(), 1e-5)
            };
            let grads = (y.clone() * weights.clone()).sum().backward();
            [
                values(y),
                values(x.grad(&grads).unwrap()),
                values(norm.gamma.val().grad(&grads).unwrap()),
                values(norm.beta.val().grad(&grads).unwrap()),
            ]
        };
        paired(run(true), run(false))
    }

    #[test]
    fn fused_layer_norm_matches_burns_values_and_gradients() {
        let device = Device::flex().autodiff();
        device.seed(7);
        // 3·50 = 150 rows: two full tasks of 64 rows and a partial one; widths with and
        // without a remainder past the 8 lanes.
        for (batch, tokens, d) in [(3, 50, 24), (2, 5, 13), (1, 1, 128)] {
            let norm = perturbed(d, &device);
            let x =
                Tensor::<3>::random([batch, tokens, d], Distribution::Normal(0.5, 2.0), &device);
            let w =
                Tensor::<3>::random([batch, tokens, d], Distribution::Normal(0.0, 1.0), &device);
            let [y, dx, dgamma, dbeta] = both_ways(x, w, &norm);
            assert_close("y", &y.0, &y.1, 2e-6);
            assert_close("dx", &dx.0, &dx.1, 2e-5);
            assert_close("dγ", &dgamma.0, &dgamma.1, 2e-5);
            assert_close("dβ", &dbeta.0, &dbeta.1, 2e-5);
        }
    }

    #[test]
    fn fused_layer_norm_gives_the_hand_computed_rows() {
        // Row (1, 2, 3, 4): mean 2.5, variance 1.25, so x̂ = (−1.5, −0.5, 0.5, 1.5) / √1.25.
        let device = Device::flex();
        let norm = LayerNormConfig::new(4).with_epsilon(0.0).init(&device);
        let x = Tensor::<2>::from_data(
            TensorData::new(vec![1.0f32, 2.0, 3.0, 4.0, 5.0, 5.0, 5.0, 7.0], [2, 4]),
            &device,
        );
        let y = values(norm.forward(x));
        let s = 1.25f32.sqrt();
        // Row (5, 5, 5, 7): mean 5.5, variance 0.75.
        let t = 0.75f32.sqrt();
        let expected = [
            -1.5 / s,
            -0.5 / s,
            0.5 / s,
            1.5 / s,
            -0.5 / t,
            -0.5 / t,
            -0.5 / t,
            1.5 / t,
        ];
        assert_close("y", &y, &expected, 1e-6);
    }

    #[test]
    fn fused_layer_norm_is_bit_identical_on_any_thread_count() {
        let device = Device::flex().autodiff();
        device.seed(3);
        let norm = perturbed(32, &device);
        let x = Tensor::<3>::random([9, 40, 32], Distribution::Normal(0.0, 1.0), &device);
        let w = Tensor::<3>::random([9, 40, 32], Distribution::Normal(0.0, 1.0), &device);
        let run = |threads: usize| {
            on_threads(threads, || {
                both_ways(x.clone(), w.clone(), &norm).map(|(fused, _)| fused)
            })
        };
        let bits =
            |parts: [Vec<f32>; 4]| parts.map(|v| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>());
        assert_eq!(bits(run(1)), bits(run(3)));
    }

    #[test]
    fn fused_layer_norm_takes_strided_inputs_and_untracked_inputs() {
        let device = Device::flex().autodiff();
        device.seed(11);
        let norm = perturbed(6, &device);
        // A transposed view: not contiguous in memory.
        let base = Tensor::<3>::random([1, 6, 10], Distribution::Normal(0.0, 1.0), &device);
        let x = base.swap_dims(1, 2);
        let fused = values(norm.forward(x.clone()));
        let reference = values(layer_norm_by_tensor_ops(
            x.clone(),
            norm.gamma.val(),
            norm.beta.val(),
            1e-5,
        ));
        assert_close("strided y", &fused, &reference, 2e-6);
        // x not tracked (an input, not a parameter): γ and β still get their gradients.
        let w = Tensor::<3>::random([1, 10, 6], Distribution::Normal(0.0, 1.0), &device);
        let grads = (norm.forward(x.clone()) * w.clone()).sum().backward();
        let reference =
            (layer_norm_by_tensor_ops(x.clone(), norm.gamma.val(), norm.beta.val(), 1e-5) * w)
                .sum()
                .backward();
        assert!(x.grad(&grads).is_none());
        assert_close(
            "dγ",
            &values(norm.gamma.val().grad(&grads).unwrap()),
            &values(norm.gamma.val().grad(&reference).unwrap()),
            2e-5,
        );
        // Outside autodiff: the same values.
        let plain = norm.valid();
        let x_plain = x.inner();
        assert_close("inference y", &values(plain.forward(x_plain)), &fused, 0.0);
    }
}
