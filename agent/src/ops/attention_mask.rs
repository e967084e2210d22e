//! The additive attention mask that combines causality and left padding, shared by the
//! attention weights' kernel and the transformer's attention.

use burn::tensor::{Bool, Tensor, TensorData};

/// Added to the score of a masked (future or padded) key: exp(−10⁴) is 0 in f32, and a row
/// with every key masked (a padded query) stays finite.
pub const MASKED_SCORE: f32 = -1.0e4;

/// The additive attention mask `[B, 1, N, N]` for token padding `[B, N]` (true = padding):
/// 0 where query i may see key j (j ≤ i and key j is real), at most [`MASKED_SCORE`] elsewhere.
pub fn attention_bias(padding: Tensor<2, Bool>) -> Tensor<4> {
    let [b, n] = padding.dims();
    let device = padding.device();
    let causal: Vec<f32> = (0..n * n)
        .map(|ij| if ij % n > ij / n { MASKED_SCORE } else { 0.0 })
        .collect();
    let causal = Tensor::<4>::from_data(TensorData::new(causal, [1, 1, n, n]), &device);
    let padded_keys = padding
        .float()
        .mul_scalar(MASKED_SCORE)
        .reshape([b, 1, 1, n]);
    causal + padded_keys
}
