//! A linear layer's x·W + b as one operation of the autodiff graph on the host.
//!
//! burn computes a biased linear layer as a matrix product into a zeroed buffer, then a
//! broadcast addition of the bias into a second buffer, and backward sums the output gradient
//! over the rows for the bias. On the host ([`crate::ops::fused`] on, f32 on burn-flex) [`linear`]
//! writes the bias into the output first and lets the GEMM (the `gemm` crate that burn-flex
//! multiplies with, with burn-flex's threading rule) accumulate the product onto it, and
//! backward takes the bias gradient's column sums in one pass beside the two products. With
//! `--precision bf16` ([`crate::ops::precision`]) all three products round their operands to bf16
//! ([`crate::ops::bf16_gemm`]). Elsewhere it is burn's `Linear::forward`.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::{backend_extension, tensor::FloatTensor, Autodiff, Backend, Dispatch, Flex};
use burn::nn::Linear;
use burn::tensor::{DType, Device, Shape, Tensor};

use crate::ops::bf16_gemm::gemm_bf16_into;
use crate::ops::gemm::{gemm_raw, splits_across_threads};
use crate::ops::host_tensor::{f32_values, flex_tensor, last_dim};
use crate::ops::precision::{matmul_precision, MatmulPrecision};
use crate::ops::simd::with_avx2;

/// `layer` applied to `x [..., d_in]`.
pub fn linear<const D: usize>(layer: &Linear, x: Tensor<D>) -> Tensor<D> {
    let Some(bias) = layer.bias.as_ref() else {
        return layer.forward(x);
    };
    if !(crate::ops::fused::fused_kernels()
        && x.dtype() == DType::F32
        && x.device().inner() == Device::flex())
    {
        return layer.forward(x);
    }
    Tensor::from_dispatch(<Dispatch as LinearOps>::fused_linear(
        x.into_dispatch(),
        layer.weight.val().into_dispatch(),
        bias.val().into_dispatch(),
    ))
}

/// x·W + b as one operation of burn-flex and of its autodiff decorator.
#[backend_extension(Flex, Autodiff)]
pub trait LinearOps: Backend {
    /// `x [..., d_in]` times `weight [d_in, d_out]` plus `bias [d_out]`.
    fn fused_linear(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
    ) -> FloatTensor<Self>;
}

impl LinearOps for Flex {
    fn fused_linear(x: FlexTensor, weight: FlexTensor, bias: FlexTensor) -> FlexTensor {
        forward(&x, &weight, &bias)
    }
}

#[derive(Debug)]
struct LinearBackward;

/// What backward needs: x for W's gradient, W for x's, each only when the other is tracked.
#[derive(Clone, Debug)]
struct SavedForBackward {
    x: Option<FlexTensor>,
    weight: Option<FlexTensor>,
}

impl Backward<Flex, 3> for LinearBackward {
    type State = SavedForBackward;

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_x, node_weight, node_bias] = ops.parents;
        let output_grad = grads.consume::<Flex>(&ops.node);
        let d_out = last_dim(&output_grad);
        let dy_values = f32_values(&output_grad);
        let rows = dy_values.len() / d_out;
        if let Some(node) = node_x {
            let weight = ops.state.weight.as_ref().expect("saved when x is tracked");
            let d_in = weight.layout().shape()[0];
            let w = f32_values(weight);
            // dx [rows, d_in] = dy [rows, d_out] · Wᵀ (Wᵀ read through W's strides).
            // SAFETY: every slice holds the rows × columns its strides address.
            let dx =
                unsafe { gemm_new((rows, d_in, d_out), (&dy_values, d_out, 1), (&w, 1, d_out)) };
            let mut shape = output_grad.layout().shape().clone();
            let last = shape.num_dims() - 1;
            shape[last] = d_in;
            grads.register::<Flex>(node.id, flex_tensor(dx, shape));
        }
        if let Some(node) = node_weight {
            let x = ops.state.x.as_ref().expect("saved when W is tracked");
            let d_in = last_dim(x);
            let x_values = f32_values(x);
            // dW [d_in, d_out] = xᵀ [d_in, rows] · dy [rows, d_out].
            // SAFETY: as above.
            let dw = unsafe {
                gemm_new(
                    (d_in, d_out, rows),
                    (&x_values, 1, d_in),
                    (&dy_values, d_out, 1),
                )
            };
            grads.register::<Flex>(node.id, flex_tensor(dw, Shape::new([d_in, d_out])));
        }
        if let Some(node) = node_bias {
            grads.register::<Flex>(
                node.id,
                flex_tensor(column_sums(&dy_values, d_out), Shape::new([d_out])),
            );
        }
    }
}

impl<C: CheckpointStrategy> LinearOps for Autodiff<Flex, C> {
    fn fused_linear(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
    ) -> FloatTensor<Self> {
        let (x_tracked, weight_tracked) = (x.is_tracked(), weight.is_tracked());
        let (x, x_node) = x.into_parts();
        let (weight, weight_node) = weight.into_parts();
        let (bias, bias_node) = bias.into_parts();
        match LinearBackward
            .prepare::<C>([x_node, weight_node, bias_node])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let output = forward(&x, &weight, &bias);
                let saved = SavedForBackward {
                    x: weight_tracked.then_some(x),
                    weight: x_tracked.then_some(weight),
                };
                prep.finish(saved, output)
            }
            OpsKind::UnTracked(prep) => prep.finish(forward(&x, &weight, &bias)),
        }
    }
}

fn forward(x: &FlexTensor, weight: &FlexTensor, bias: &FlexTensor) -> FlexTensor {
    let w_shape = weight.layout().shape();
    let (d_in, d_out) = (w_shape[0], w_shape[1]);
    assert_eq!(
        last_dim(x),
        d_in,
        "linear: input width against the weight's rows"
    );
    let b = f32_values(bias);
    assert_eq!(
        b.len(),
        d_out,
        "linear: bias length against the weight's columns"
    );
    let x_values = f32_values(x);
    let rows = x_values.len() / d_in.max(1);
    // The bias in every row, then the product accumulated onto it.
    let mut output = bias_rows(&b, rows);
    if d_in > 0 {
        // SAFETY: every slice holds the rows × columns its strides address.
        unsafe {
            gemm_into(
                (rows, d_out, d_in),
                &mut output,
                true,
                (&x_values, d_in, 1),
                (&f32_values(weight), d_out, 1),
            );
        }
    }
    let mut shape = x.layout().shape().clone();
    let last = shape.num_dims() - 1;
    shape[last] = d_out;
    flex_tensor(output, shape)
}

/// Floats the block [`bias_rows`] repeats holds at least: 4 KiB (under twice that, or one row
/// where a row is wider), so that every copy reads from the L1 cache. Doubling the filled part
/// all the way read each copy's source back from memory: in an evaluation's outputs of 9000
/// rows that was nearly a tenth of the policy's forward.
const BIAS_BLOCK: usize = 1024;

/// `rows` copies of `bias` in a row-major buffer: the first row, then the filled part copied
/// after itself until it holds [`BIAS_BLOCK`] floats or more, then that block over and over (a
/// few large copies, not one per row).
fn bias_rows(bias: &[f32], rows: usize) -> Vec<f32> {
    let total = rows * bias.len();
    let mut output = Vec::with_capacity(total);
    if total == 0 {
        return output;
    }
    output.extend_from_slice(bias);
    while output.len() < total.min(BIAS_BLOCK) {
        let take = output.len().min(total - output.len());
        output.extend_from_within(..take);
    }
    // A whole number of rows: every copy below starts at a row's start.
    let block = output.len();
    while output.len() < total {
        let take = block.min(total - output.len());
        output.extend_from_within(..take);
    }
    output
}

/// `dst [m, n]` (row-major) = `dst` (when `accumulate`, else 0) + lhs [m, k] · rhs [k, n], each
/// operand given as (values, row stride, column stride), at [`matmul_precision`].
///
/// # Safety
/// Each operand's strides must address only elements inside its slice for its shape.
unsafe fn gemm_into(
    (m, n, k): (usize, usize, usize),
    dst: &mut [f32],
    accumulate: bool,
    (lhs, lhs_rs, lhs_cs): (&[f32], usize, usize),
    (rhs, rhs_rs, rhs_cs): (&[f32], usize, usize),
) {
    assert_eq!(dst.len(), m * n);
    if matmul_precision() == MatmulPrecision::Bf16 {
        // SAFETY: the caller vouches for the operands' strides.
        unsafe {
            gemm_bf16_into(
                (m, n, k),
                dst,
                accumulate,
                (lhs, lhs_rs, lhs_cs),
                (rhs, rhs_rs, rhs_cs),
                splits_across_threads((m, n, k)),
            )
        };
        return;
    }
    // SAFETY: the caller vouches for the operands' strides; dst is m × n row-major.
    unsafe {
        gemm_f32(
            (m, n, k),
            dst.as_mut_ptr(),
            accumulate,
            (lhs, lhs_rs, lhs_cs),
            (rhs, rhs_rs, rhs_cs),
        )
    }
}

/// `lhs [m, k] · rhs [k, n]` in a new row-major vector, which the f32 product writes without
/// zeroing it first (the bf16 one is given zeros).
///
/// # Safety
/// As [`gemm_into`].
unsafe fn gemm_new(
    (m, n, k): (usize, usize, usize),
    lhs: (&[f32], usize, usize),
    rhs: (&[f32], usize, usize),
) -> Vec<f32> {
    if matmul_precision() == MatmulPrecision::Bf16 {
        let mut dst = vec![0.0; m * n];
        // SAFETY: the caller vouches for the operands' strides.
        unsafe { gemm_into((m, n, k), &mut dst, false, lhs, rhs) };
        return dst;
    }
    let mut dst = Vec::with_capacity(m * n);
    // SAFETY: the caller vouches for the strides; the capacity holds m × n floats, which `gemm`
    // writes without reading when it does not accumulate, and so all of them are set.
    unsafe {
        gemm_f32((m, n, k), dst.as_mut_ptr(), false, lhs, rhs);
        dst.set_len(m * n);
    }
    dst
}

/// The f32 product of [`gemm_into`] onto `dst`, which holds m × n floats (read only when
/// `accumulate`), with burn-flex's threading rule.
///
/// # Safety
/// As [`gemm_into`], and `dst` must be valid for m × n writes.
unsafe fn gemm_f32(
    (m, n, k): (usize, usize, usize),
    dst: *mut f32,
    accumulate: bool,
    (lhs, lhs_rs, lhs_cs): (&[f32], usize, usize),
    (rhs, rhs_rs, rhs_cs): (&[f32], usize, usize),
) {
    let parallelism = if splits_across_threads((m, n, k)) {
        gemm::Parallelism::Rayon(0)
    } else {
        gemm::Parallelism::None
    };
    // SAFETY: the caller vouches for the operands' strides and dst's m × n floats.
    unsafe {
        gemm_raw(
            (m, n, k),
            dst,
            accumulate,
            (lhs.as_ptr(), lhs_rs as isize, lhs_cs as isize),
            (rhs.as_ptr(), rhs_rs as isize, rhs_cs as isize),
            parallelism,
        )
    }
}

/// Σ over rows of `values [rows, width]`, row after row (the same order on any thread count),
/// AVX2 where the CPU has it (`bench kernels` times it against the baseline build's loop).
fn column_sums(values: &[f32], width: usize) -> Vec<f32> {
    let mut sums = vec![0.0f32; width];
    if width == 0 {
        return sums;
    }
    with_avx2(
        #[inline(always)]
        || {
            for row in values.chunks_exact(width) {
                for (sum, &v) in sums.iter_mut().zip(row) {
                    *sum += v;
                }
            }
        },
    );
    sums
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::host_tensor::testing::{assert_close, on_threads, paired, values};
    use burn::module::{Module, Param};
    use burn::nn::LinearConfig;
    use burn::tensor::Distribution;
    use burn::tensor::TensorData;

    /// A layer with a bias away from 0, so that the bias is seen in the output.
    fn layer(d_in: usize, d_out: usize, device: &Device) -> Linear {
        let mut layer = LinearConfig::new(d_in, d_out).init(device);
        layer.bias = Some(Param::from_tensor(Tensor::random(
            [d_out],
            Distribution::Normal(0.0, 1.0),
            device,
        )));
        layer
    }

    /// Output, dx, dW, db of `loss = Σ y·w` through the fused op and through burn's.
    fn both_ways(layer: &Linear, x: Tensor<3>, weights: Tensor<3>) -> [(Vec<f32>, Vec<f32>); 4] {
        let run = |fused: bool| {
            let x = x.clone().require_grad();
            let y = if fused {
                linear(layer, x.clone())
            } else {
                layer.forward(x.clone())
            };
            let grads = (y.clone() * weights.clone()).sum().backward();
            [
                values(y),
                values(x.grad(&grads).unwrap()),
                values(layer.weight.val().grad(&grads).unwrap()),
                values(layer.bias.as_ref().unwrap().val().grad(&grads).unwrap()),
            ]
        };
        paired(run(true), run(false))
    }

    #[test]
    fn fused_linear_matches_burns_values_and_gradients() {
        let device = Device::flex().autodiff();
        device.seed(5);
        // The last shape is past burn-flex's threshold for splitting a product across threads.
        for (batch, tokens, d_in, d_out) in [(2, 3, 5, 7), (4, 30, 64, 256), (2, 200, 200, 100)] {
            let layer = layer(d_in, d_out, &device);
            let dist = Distribution::Normal(0.0, 1.0);
            let x = Tensor::<3>::random([batch, tokens, d_in], dist, &device);
            let w = Tensor::<3>::random([batch, tokens, d_out], dist, &device);
            let [y, dx, dw, db] = both_ways(&layer, x, w);
            assert_close("y", &y.0, &y.1, 1e-5);
            assert_close("dx", &dx.0, &dx.1, 1e-5);
            assert_close("dW", &dw.0, &dw.1, 1e-4);
            assert_close("db", &db.0, &db.1, 1e-4);
        }
    }

    #[test]
    fn bias_rows_repeats_the_bias_in_every_row() {
        for rows in [0, 1, 2, 3, 7, 64, 341, 342, 343, 5000] {
            let filled = bias_rows(&[1.0, 2.0, 3.0], rows);
            assert_eq!(filled, [1.0, 2.0, 3.0].repeat(rows), "{rows} rows");
        }
        // Rows wider than the block, and a width that does not divide it.
        let wide: Vec<f32> = (0..5000).map(|i| i as f32).collect();
        assert_eq!(bias_rows(&wide, 3), wide.repeat(3));
        let odd: Vec<f32> = (0..100).map(|i| i as f32).collect();
        assert_eq!(bias_rows(&odd, 97), odd.repeat(97));
    }

    #[test]
    fn fused_linear_gives_the_hand_computed_product() {
        // x = (1, 2), W = [[1, 2, 3], [4, 5, 6]], b = (0.5, −1, 2): xW + b = (9.5, 11, 17).
        let device = Device::flex();
        let mut layer = LinearConfig::new(2, 3).init(&device);
        layer.weight = Param::from_tensor(Tensor::from_data(
            TensorData::new(vec![1.0f32, 2.0, 3.0, 4.0, 5.0, 6.0], [2, 3]),
            &device,
        ));
        layer.bias = Some(Param::from_tensor(Tensor::from_data(
            TensorData::new(vec![0.5f32, -1.0, 2.0], [3]),
            &device,
        )));
        let x = Tensor::<2>::from_data(TensorData::new(vec![1.0f32, 2.0], [1, 2]), &device);
        assert_eq!(values(linear(&layer, x)), vec![9.5, 11.0, 17.0]);
    }

    #[test]
    fn fused_linear_is_bit_identical_on_any_thread_count() {
        let device = Device::flex().autodiff();
        device.seed(9);
        let layer = layer(200, 100, &device);
        let dist = Distribution::Normal(0.0, 1.0);
        let x = Tensor::<3>::random([2, 200, 200], dist, &device);
        let w = Tensor::<3>::random([2, 200, 100], dist, &device);
        let run = |threads: usize| {
            on_threads(threads, || {
                both_ways(&layer, x.clone(), w.clone()).map(|(fused, _)| fused)
            })
        };
        let bits =
            |parts: [Vec<f32>; 4]| parts.map(|v| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>());
        assert_eq!(bits(run(1)), bits(run(3)));
    }

    #[test]
    fn fused_linear_takes_strided_and_untracked_inputs() {
        let device = Device::flex().autodiff();
        device.seed(13);
        let layer = layer(6, 4, &device);
        let base = Tensor::<3>::random([2, 6, 5], Distribution::Normal(0.0, 1.0), &device);
        // A transposed view: not contiguous in memory; not tracked, so only W and b get
        // gradients.
        let x = base.swap_dims(1, 2);
        let w = Tensor::<3>::random([2, 5, 4], Distribution::Normal(0.0, 1.0), &device);
        let fused = linear(&layer, x.clone());
        assert_close(
            "y",
            &values(fused.clone()),
            &values(layer.forward(x.clone())),
            1e-6,
        );
        let grads = (fused * w.clone()).sum().backward();
        let reference = (layer.forward(x.clone()) * w).sum().backward();
        assert!(x.grad(&grads).is_none());
        assert_close(
            "dW",
            &values(layer.weight.val().grad(&grads).unwrap()),
            &values(layer.weight.val().grad(&reference).unwrap()),
            1e-5,
        );
        // Outside autodiff: the same values.
        let plain = layer.valid();
        assert_close(
            "inference y",
            &values(linear(&plain, x.clone().inner())),
            &values(layer.forward(x)),
            1e-6,
        );
    }

    #[test]
    fn column_sums_add_each_column_row_after_row() {
        for width in [1, 5, 31, 32, 33, 64, 100] {
            let rows = 37;
            let values: Vec<f32> = (0..rows * width)
                .map(|i| ((i * 7919) % 1013) as f32 * 1e-3 - 0.4)
                .collect();
            let mut expected = vec![0.0f32; width];
            for r in 0..rows {
                for c in 0..width {
                    expected[c] += values[r * width + c];
                }
            }
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(
                bits(&column_sums(&values, width)),
                bits(&expected),
                "width {width}"
            );
        }
        assert!(column_sums(&[], 0).is_empty());
    }
}
