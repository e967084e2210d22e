//! Attention's batched products `[B, H, M, K] · [B, H, K, N]` as one operation of the autodiff
//! graph on the host, writing straight into the output's own vector.
//!
//! burn-flex multiplies into `FlexTensor::empty`, which zeroes a byte vector and then copies it
//! into a 16-byte-aligned allocation (its `Bytes` enforces that alignment on a vector of
//! bytes): two passes over every output before the product writes it, in the forward product
//! and in both products of its backward. Here the output is a `Vec<f32>` the `gemm` crate
//! writes without reading it first, with the same `gemm` call per matrix (the same strides,
//! the same threading rule), so the values are burn-flex's bit for bit. Elsewhere it is burn's
//! `matmul`.

use std::mem::MaybeUninit;

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::{backend_extension, tensor::FloatTensor, Autodiff, Backend, Dispatch, Flex};
use burn::tensor::{DType, Device, Shape, Tensor};
use rayon::prelude::*;

use crate::ops::gemm::{gemm_raw, splits_across_threads};
use crate::ops::host_tensor::flex_tensor;

/// `lhs [B, H, M, K] · rhs [B, H, K, N]`, both with the same leading dimensions.
pub fn batched_matmul(lhs: Tensor<4>, rhs: Tensor<4>) -> Tensor<4> {
    if !(crate::ops::fused::fused_kernels()
        && lhs.dtype() == DType::F32
        && rhs.dtype() == DType::F32
        && lhs.device().inner() == Device::flex())
    {
        return lhs.matmul(rhs);
    }
    Tensor::from_dispatch(<Dispatch as BatchedMatmulOps>::batched_matmul(
        lhs.into_dispatch(),
        rhs.into_dispatch(),
    ))
}

/// The batched product as one operation of burn-flex and of its autodiff decorator.
#[backend_extension(Flex, Autodiff)]
pub trait BatchedMatmulOps: Backend {
    /// `lhs [B, H, M, K] · rhs [B, H, K, N]`.
    fn batched_matmul(lhs: FloatTensor<Self>, rhs: FloatTensor<Self>) -> FloatTensor<Self>;
}

impl BatchedMatmulOps for Flex {
    fn batched_matmul(lhs: FlexTensor, rhs: FlexTensor) -> FlexTensor {
        product(&lhs, &rhs)
    }
}

#[derive(Debug)]
struct BatchedMatmulBackward;

/// What backward needs: rhs for lhs's gradient, lhs for rhs's, each only when the other is
/// tracked.
#[derive(Clone, Debug)]
struct SavedForBackward {
    lhs: Option<FlexTensor>,
    rhs: Option<FlexTensor>,
}

impl Backward<Flex, 2> for BatchedMatmulBackward {
    type State = SavedForBackward;

    /// burn-autodiff's matmul backward: d lhs = d out · rhsᵀ, d rhs = lhsᵀ · d out, the
    /// transposes as strides.
    fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_lhs, node_rhs] = ops.parents;
        let output_grad = grads.consume::<Flex>(&ops.node);
        if let Some(node) = node_lhs {
            let rhs = ops.state.rhs.as_ref().expect("saved when lhs is tracked");
            let grad = product(&output_grad, &rhs.transpose(2, 3));
            grads.register::<Flex>(node.id, grad);
        }
        if let Some(node) = node_rhs {
            let lhs = ops.state.lhs.as_ref().expect("saved when rhs is tracked");
            let grad = product(&lhs.transpose(2, 3), &output_grad);
            grads.register::<Flex>(node.id, grad);
        }
    }
}

impl<C: CheckpointStrategy> BatchedMatmulOps for Autodiff<Flex, C> {
    fn batched_matmul(lhs: FloatTensor<Self>, rhs: FloatTensor<Self>) -> FloatTensor<Self> {
        let (lhs_tracked, rhs_tracked) = (lhs.is_tracked(), rhs.is_tracked());
        let (lhs, lhs_node) = lhs.into_parts();
        let (rhs, rhs_node) = rhs.into_parts();
        match BatchedMatmulBackward
            .prepare::<C>([lhs_node, rhs_node])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let output = product(&lhs, &rhs);
                let saved = SavedForBackward {
                    lhs: rhs_tracked.then_some(lhs),
                    rhs: lhs_tracked.then_some(rhs),
                };
                prep.finish(saved, output)
            }
            OpsKind::UnTracked(prep) => prep.finish(product(&lhs, &rhs)),
        }
    }
}

/// burn-flex's rules for splitting a batched product across rayon's threads: a matrix large
/// enough for [`splits_across_threads`] is split inside `gemm` unless the batch is split
/// instead, from 4 matrices and 128³ multiply-adds in all.
const BATCH_PARALLEL_THRESHOLD: usize = 128 * 128 * 128;

/// One input's matrices: where each starts and its row and column strides.
struct Operand<'a> {
    values: &'a [f32],
    start: isize,
    batch_strides: [isize; 2],
    row_stride: isize,
    col_stride: isize,
}

impl<'a> Operand<'a> {
    fn of(tensor: &'a FlexTensor) -> Self {
        let layout = tensor.layout();
        let s = layout.strides();
        Self {
            values: tensor.storage::<f32>(),
            start: layout.start_offset() as isize,
            batch_strides: [s[0], s[1]],
            row_stride: s[2],
            col_stride: s[3],
        }
    }

    /// The first element of matrix `index` (over the two batch dimensions, row-major).
    fn matrix(&self, index: usize, heads: usize) -> *const f32 {
        let offset = self.start
            + (index / heads) as isize * self.batch_strides[0]
            + (index % heads) as isize * self.batch_strides[1];
        self.values.as_ptr().wrapping_offset(offset)
    }
}

/// `lhs · rhs` for rank-4 tensors of equal leading dimensions, into a new row-major tensor.
fn product(lhs: &FlexTensor, rhs: &FlexTensor) -> FlexTensor {
    let (ls, rs) = (lhs.layout().shape(), rhs.layout().shape());
    assert!(
        ls.num_dims() == 4 && rs.num_dims() == 4,
        "batched_matmul: rank-4 operands"
    );
    let (batch, heads, m, k, n) = (ls[0], ls[1], ls[2], ls[3], rs[3]);
    assert_eq!(
        (rs[0], rs[1], rs[2]),
        (batch, heads, k),
        "batched_matmul: [B, H, M, K] · [B, H, K, N]"
    );
    let (a, b) = (Operand::of(lhs), Operand::of(rhs));
    let len = batch * heads * m * n;
    let mut output: Vec<f32> = Vec::with_capacity(len);
    write_product(
        &a,
        &b,
        (batch, heads, m, k, n),
        &mut output.spare_capacity_mut()[..len],
    );
    // SAFETY: `write_product` wrote every element.
    unsafe { output.set_len(len) };
    flex_tensor(output, Shape::new([batch, heads, m, n]))
}

/// `a · b` into `out` (row-major `[B, H, M, N]`), every element written and none read, by
/// burn-flex's `gemm` call and threading rule for each matrix.
fn write_product(
    a: &Operand,
    b: &Operand,
    (batch, heads, m, k, n): (usize, usize, usize, usize, usize),
    out: &mut [MaybeUninit<f32>],
) {
    assert_eq!(out.len(), batch * heads * m * n);
    let matrices = batch * heads;
    let size = m * n;
    let per_matrix = m.saturating_mul(n).saturating_mul(k);
    let total = matrices.saturating_mul(per_matrix);
    let prefer_batch_parallel = matrices >= 4 && total >= BATCH_PARALLEL_THRESHOLD;
    let run = |index: usize, out: &mut [MaybeUninit<f32>], parallelism: gemm::Parallelism| {
        // SAFETY: `out` holds the m × n row-major output matrix; the operands' strides come
        // from their layouts, which address only elements of their storage; with `read_dst`
        // false `gemm` writes every output element without reading it.
        unsafe {
            gemm_raw(
                (m, n, k),
                out.as_mut_ptr().cast::<f32>(),
                false,
                (a.matrix(index, heads), a.row_stride, a.col_stride),
                (b.matrix(index, heads), b.row_stride, b.col_stride),
                parallelism,
            );
        }
    };
    if size > 0 {
        if splits_across_threads((m, n, k)) && !prefer_batch_parallel {
            for (index, out) in out.chunks_mut(size).enumerate() {
                run(index, out, gemm::Parallelism::Rayon(0));
            }
        } else if total >= BATCH_PARALLEL_THRESHOLD && matrices > 1 {
            out.par_chunks_mut(size)
                .enumerate()
                .for_each(|(index, out)| run(index, out, gemm::Parallelism::None));
        } else {
            for (index, out) in out.chunks_mut(size).enumerate() {
                run(index, out, gemm::Parallelism::None);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::host_tensor::testing::{bits, on_threads};
    use burn::tensor::Distribution;

    /// Forward values and both gradients, bit for bit burn-flex's `matmul` and burn-autodiff's
    /// backward, for operands laid out as attention lays them (heads swapped in front of the
    /// tokens, keys transposed by strides), with shapes on every side of the threading rules,
    /// on one and two threads.
    #[test]
    fn products_and_gradients_are_burns_bit_for_bit() {
        let device = Device::flex().autodiff();
        // (B, H, M, K, N): config B's scores and context, a 4-head paper-sized one, a
        // single large matrix split inside gemm, small and degenerate ones.
        let shapes = [
            (64, 1, 10, 64, 30),
            (64, 1, 10, 30, 64),
            (8, 4, 60, 64, 60),
            (1, 1, 200, 220, 210),
            (2, 3, 5, 1, 7),
            (3, 2, 1, 9, 1),
            (1, 1, 0, 4, 3),
        ];
        for threads in [1, 2] {
            for &(b, h, m, k, n) in &shapes {
                on_threads(threads, || {
                    // [B, M, H, K] swapped to [B, H, M, K], as attention's heads are.
                    let lhs = Tensor::<4>::random([b, m, h, k], Distribution::Default, &device)
                        .require_grad();
                    // Keys as [B, N, H, K] → [B, H, K, N] through two swaps of strides.
                    let rhs = Tensor::<4>::random([b, n, h, k], Distribution::Default, &device)
                        .require_grad();
                    let weights = Tensor::<4>::random([b, h, m, n], Distribution::Default, &device);
                    let run = |fused: bool| {
                        let (l, r) = (lhs.clone().swap_dims(1, 2), rhs.clone().swap_dims(1, 2));
                        let r = r.swap_dims(2, 3);
                        let out = if fused {
                            batched_matmul(l, r)
                        } else {
                            l.matmul(r)
                        };
                        let grads = (out.clone() * weights.clone()).sum().backward();
                        [
                            bits(out),
                            bits(lhs.grad(&grads).unwrap()),
                            bits(rhs.grad(&grads).unwrap()),
                        ]
                    };
                    let (fused, reference) = (run(true), run(false));
                    for (part, (f, r)) in ["output", "lhs grad", "rhs grad"]
                        .iter()
                        .zip(fused.iter().zip(&reference))
                    {
                        assert_eq!(f, r, "{part} of {:?} on {threads} threads", (b, h, m, k, n));
                    }
                });
            }
        }
    }

    /// The products write every output element without reading it: an output buffer that held
    /// NaN shows none, for an empty inner dimension, vector shapes and small and large matrices.
    #[test]
    fn every_output_element_is_written_and_none_read() {
        for &(b, h, m, k, n) in &[
            (2, 1, 3, 0, 5),
            (1, 2, 1, 4, 1),
            (3, 1, 1, 6, 9),
            (4, 1, 16, 16, 16),
            (1, 1, 200, 220, 210),
        ] {
            let lhs = flex_tensor(vec![1.0; b * h * m * k], Shape::new([b, h, m, k]));
            let rhs = flex_tensor(vec![1.0; b * h * k * n], Shape::new([b, h, k, n]));
            let mut out = vec![MaybeUninit::new(f32::NAN); b * h * m * n];
            write_product(
                &Operand::of(&lhs),
                &Operand::of(&rhs),
                (b, h, m, k, n),
                &mut out,
            );
            // SAFETY: initialised with NaN above.
            let out: Vec<f32> = out.iter().map(|v| unsafe { v.assume_init() }).collect();
            assert!(out.iter().all(|&v| v == k as f32), "{:?}", (b, h, m, k, n));
        }
    }

    #[test]
    #[should_panic(expected = "[B, H, M, K] · [B, H, K, N]")]
    fn mismatched_operands_are_refused() {
        let device = Device::flex();
        let lhs = Tensor::<4>::ones([2, 1, 3, 4], &device);
        let rhs = Tensor::<4>::ones([2, 1, 5, 2], &device);
        let _ = batched_matmul(lhs, rhs);
    }
}
