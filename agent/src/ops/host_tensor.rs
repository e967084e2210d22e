//! What the fused host kernels need of burn-flex's tensors: their f32 values as one slice, new
//! tensors from vectors, and the helpers their tests share.

use std::borrow::Cow;

use burn::backend::flex::FlexTensor;
use burn::tensor::{Shape, TensorData};

/// The values of `tensor` in row-major order: borrowed when they already lie that way, else
/// a contiguous copy.
pub(crate) fn f32_values(tensor: &FlexTensor) -> Cow<'_, [f32]> {
    match tensor.as_slice::<f32>() {
        Some(values) => Cow::Borrowed(values),
        None => Cow::Owned(
            tensor
                .to_contiguous()
                .as_slice::<f32>()
                .expect("a contiguous f32 tensor")
                .to_vec(),
        ),
    }
}

/// A row-major tensor of `shape` holding `values`.
pub(crate) fn flex_tensor(values: Vec<f32>, shape: Shape) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(values, shape))
}

/// The size of `tensor`'s last dimension.
pub(crate) fn last_dim(tensor: &FlexTensor) -> usize {
    let shape = tensor.layout().shape();
    shape[shape.num_dims() - 1]
}

/// Test helpers the fused kernels' tests share.
#[cfg(test)]
pub(crate) mod testing {
    use burn::tensor::Tensor;

    pub(crate) fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    /// The bits of every value, for comparisons that must be exact.
    pub(crate) fn bits<const D: usize>(t: Tensor<D>) -> Vec<u32> {
        values(t).iter().map(|v| v.to_bits()).collect()
    }

    /// Every `fused` value within `tolerance`·(1 + |reference|) of burn's.
    pub(crate) fn assert_close(what: &str, fused: &[f32], reference: &[f32], tolerance: f32) {
        assert_eq!(fused.len(), reference.len(), "{what}: lengths");
        for (i, (a, b)) in fused.iter().zip(reference).enumerate() {
            assert!(
                (a - b).abs() <= tolerance * (1.0 + b.abs()),
                "{what}[{i}]: fused {a}, burn {b}"
            );
        }
    }

    /// The fused side's and the reference side's results, paired part by part.
    pub(crate) fn paired<const N: usize>(
        fused: [Vec<f32>; N],
        reference: [Vec<f32>; N],
    ) -> [(Vec<f32>, Vec<f32>); N] {
        let mut pairs = fused.into_iter().zip(reference);
        std::array::from_fn(|_| pairs.next().unwrap())
    }

    /// Runs `work` on a rayon pool of `threads` threads.
    pub(crate) fn on_threads<R: Send>(threads: usize, work: impl FnOnce() -> R + Send) -> R {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(work)
    }
}
