//! Causal multi-head self-attention as GPT-2 computes it, with an additive mask that combines
//! causality and left padding and dropout on the attention weights. Q, K and V have their own
//! projections: a fused 3H projection measured no faster here, because the backward of each
//! slice of it zero-pads a full 3H gradient.

use burn::config::Config;
use burn::module::Module;
use burn::nn::Linear;
use burn::tensor::{Device, Tensor};

use crate::nets::layer_init::gpt2_linear;
use crate::ops::attention_softmax::attention_weights;
use crate::ops::batched_matmul::batched_matmul;
use crate::ops::dropout::DropoutRng;
use crate::ops::linear::linear;

#[derive(Config, Debug, PartialEq)]
pub struct CausalSelfAttentionConfig {
    /// Token width; must be a multiple of `heads`.
    pub d_model: usize,
    #[config(default = 1)]
    pub heads: usize,
    /// GPT-2's initialisation: weights N(0, std²) and zero biases for Q, K, V, and
    /// `output_init_std` for the output projection (GPT-2: 0.02 and 0.02/√(2·layers)); 0
    /// keeps burn's Kaiming-uniform default.
    #[config(default = 0.0)]
    pub init_std: f64,
    #[config(default = 0.0)]
    pub output_init_std: f64,
}

#[derive(Module, Debug)]
pub struct CausalSelfAttention {
    query: Linear,
    key: Linear,
    value: Linear,
    output: Linear,
    heads: usize,
}

impl CausalSelfAttentionConfig {
    pub fn init(&self, device: &Device) -> CausalSelfAttention {
        assert!(
            self.heads > 0 && self.d_model.is_multiple_of(self.heads),
            "d_model {} is not a multiple of heads {}",
            self.d_model,
            self.heads
        );
        CausalSelfAttention {
            query: gpt2_linear(self.d_model, self.d_model, self.init_std, device),
            key: gpt2_linear(self.d_model, self.d_model, self.init_std, device),
            value: gpt2_linear(self.d_model, self.d_model, self.init_std, device),
            output: gpt2_linear(self.d_model, self.d_model, self.output_init_std, device),
            heads: self.heads,
        }
    }
}

impl CausalSelfAttention {
    /// `x [B, N, H]` attended under `bias [B, 1, N, N]` (see [`attention_bias`]); dropout with
    /// probability `prob` on the attention weights when `rng` is given.
    pub fn forward(
        &self,
        x: Tensor<3>,
        bias: Tensor<4>,
        rng: Option<&mut DropoutRng>,
        prob: f64,
    ) -> Tensor<3> {
        self.forward_queries(x.clone(), x, bias, rng, prob)
    }

    /// The outputs at `queries [B, M, H]` only (a subset of the tokens of `x [B, N, H]`), which
    /// attend to every token of `x` under `bias [B, 1, M, N]` (the rows of the full mask that
    /// belong to those queries).
    pub fn forward_queries(
        &self,
        queries: Tensor<3>,
        x: Tensor<3>,
        bias: Tensor<4>,
        rng: Option<&mut DropoutRng>,
        prob: f64,
    ) -> Tensor<3> {
        let [b, n, h] = x.dims();
        let m = queries.dims()[1];
        let (heads, dh) = (self.heads, h / self.heads);
        let heads_first = |layer: &Linear, x: Tensor<3>, n: usize| {
            linear(layer, x).reshape([b, n, heads, dh]).swap_dims(1, 2)
        };
        let q = heads_first(&self.query, queries, m);
        let k = heads_first(&self.key, x.clone(), n);
        let v = heads_first(&self.value, x, n);
        let scale = 1.0 / (dh as f32).sqrt();
        let scores = batched_matmul(q, k.swap_dims(2, 3));
        let weights = attention_weights(scores, scale, bias, rng, prob);
        let context = batched_matmul(weights, v)
            .swap_dims(1, 2)
            .reshape([b, m, h]);
        linear(&self.output, context)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::attention_mask::{attention_bias, MASKED_SCORE};
    use burn::tensor::{Bool, TensorData};

    #[test]
    fn bias_masks_future_and_padded_keys() {
        let device = Device::default();
        // Batch 0: no padding; batch 1: the first token is padding.
        let padding =
            Tensor::<2, Bool>::from_data([[false, false, false], [true, false, false]], &device);
        let bias = attention_bias(padding)
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        let visible: Vec<bool> = bias.iter().map(|&v| v == 0.0).collect();
        #[rustfmt::skip]
        let expected = [
            true, false, false,  true, true, false,  true, true, true,
            false, false, false, false, true, false, false, true, true,
        ];
        assert_eq!(visible, expected);
        assert!(bias.iter().all(|&v| v == 0.0 || v <= MASKED_SCORE));
    }

    #[test]
    fn a_token_attends_only_to_itself_and_earlier_real_tokens() {
        // burn's generator is process-wide; the dropout test reseeds it and must not be interleaved.
        let _rng = crate::runtime::device_rng::lock();
        let device = Device::default();
        let attn = CausalSelfAttentionConfig::new(8)
            .with_heads(2)
            .init(&device);
        let x = Tensor::<3>::random([1, 4, 8], burn::tensor::Distribution::Default, &device);
        let padding = Tensor::<2, Bool>::from_data([[true, false, false, false]], &device);
        let base = attn.forward(x.clone(), attention_bias(padding.clone()), None, 0.0);
        let base_last = base.clone();
        // Change the padded token and the last token: outputs 1 and 2 must not move.
        let noise = Tensor::<3>::random([1, 4, 8], burn::tensor::Distribution::Default, &device);
        let keep = Tensor::<3>::from_data(
            TensorData::new(
                [[0.0f32; 8], [1.0; 8], [1.0; 8], [0.0; 8]].concat(),
                [1, 4, 8],
            ),
            &device,
        );
        let perturbed = x.clone() * keep.clone() + noise * (keep.neg() + 1.0);
        let moved = attn.forward(perturbed, attention_bias(padding), None, 0.0);
        let (a, b) = (
            base.narrow(1, 1, 2)
                .into_data()
                .try_to_vec::<f32>()
                .unwrap(),
            moved
                .clone()
                .narrow(1, 1, 2)
                .into_data()
                .try_to_vec::<f32>()
                .unwrap(),
        );
        for (u, v) in a.iter().zip(&b) {
            assert!((u - v).abs() < 1e-5, "{u} vs {v}");
        }
        let last = |t: Tensor<3>| t.narrow(1, 3, 1).into_data().try_to_vec::<f32>().unwrap();
        let shift: f32 = last(base_last.clone())
            .iter()
            .zip(last(moved))
            .map(|(u, v)| (u - v).abs())
            .sum();
        assert!(
            shift > 1e-3,
            "the perturbed last token did not change its own output"
        );
    }
}
