//! One pre-LN GPT-2 block: x + Drop(Attn(LN(x))), then x + Drop(MLP(LN(x))), with a ReLU MLP
//! of width 4H as the Decision Transformer code configures GPT-2.

use burn::config::Config;
use burn::module::Module;
use burn::nn::Linear;
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};

use crate::nets::attention::{CausalSelfAttention, CausalSelfAttentionConfig};
use crate::nets::layer_init::gpt2_linear;
use crate::ops::dropout::{maybe_dropout, DropoutRng};
use crate::ops::layer_norm::{LayerNorm, LayerNormConfig};
use crate::ops::linear::linear;

#[derive(Config, Debug, PartialEq)]
pub struct GptBlockConfig {
    pub d_model: usize,
    #[config(default = 1)]
    pub heads: usize,
    /// Residual and attention dropout (GPT-2's resid_pdrop and attn_pdrop).
    #[config(default = 0.1)]
    pub dropout: f64,
    /// GPT-2's weight initialisation N(0, std²) with zero biases (GPT-2: 0.02); 0: burn's
    /// default.
    #[config(default = 0.0)]
    pub init_std: f64,
    /// The two residual projections (attention output, MLP output) get GPT-2's scaled
    /// std, init_std / √(2·layers).
    #[config(default = 1)]
    pub layers_in_stack: usize,
}

#[derive(Module, Debug)]
pub struct GptBlock {
    attn_norm: LayerNorm,
    attn: CausalSelfAttention,
    mlp_norm: LayerNorm,
    mlp_in: Linear,
    mlp_out: Linear,
    dropout: f64,
}

impl GptBlockConfig {
    pub fn init(&self, device: &Device) -> GptBlock {
        let h = self.d_model;
        let residual_std = self.init_std / (2.0 * self.layers_in_stack.max(1) as f64).sqrt();
        GptBlock {
            attn_norm: LayerNormConfig::new(h).init(device),
            attn: CausalSelfAttentionConfig::new(h)
                .with_heads(self.heads)
                .with_init_std(self.init_std)
                .with_output_init_std(residual_std)
                .init(device),
            mlp_norm: LayerNormConfig::new(h).init(device),
            mlp_in: gpt2_linear(h, 4 * h, self.init_std, device),
            mlp_out: gpt2_linear(4 * h, h, residual_std, device),
            dropout: self.dropout,
        }
    }
}

impl GptBlock {
    /// `x [B, N, H]` under the additive attention mask `bias [B, 1, N, N]`; dropout only when
    /// a generator is given (training).
    pub fn forward(
        &self,
        x: Tensor<3>,
        bias: Tensor<4>,
        rng: Option<&mut DropoutRng>,
    ) -> Tensor<3> {
        self.forward_selected(x, bias, |t| t, rng)
    }

    /// The block's outputs at the tokens `select` picks from `[B, N, H]` (`[B, M, H]`), each
    /// still attending to every token of `x`; `bias [B, 1, M, N]` holds the mask rows of the
    /// picked tokens. A last block whose outputs are read at some tokens only needs nothing
    /// else: its MLP and queries run on those tokens alone.
    pub fn forward_selected(
        &self,
        x: Tensor<3>,
        bias: Tensor<4>,
        select: impl Fn(Tensor<3>) -> Tensor<3>,
        mut rng: Option<&mut DropoutRng>,
    ) -> Tensor<3> {
        let p = self.dropout;
        let normed = self.attn_norm.forward(x.clone());
        let attended =
            self.attn
                .forward_queries(select(normed.clone()), normed, bias, rng.as_deref_mut(), p);
        let x = select(x) + maybe_dropout(attended, rng.as_deref_mut(), p);
        let hidden = linear(&self.mlp_in, self.mlp_norm.forward(x.clone()));
        let hidden = relu(hidden);
        let x2 = linear(&self.mlp_out, hidden);
        x + maybe_dropout(x2, rng, p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::attention_mask::attention_bias;
    use burn::tensor::{Bool, Distribution};

    #[test]
    fn outputs_at_selected_tokens_equal_the_full_block_at_those_tokens() {
        // burn's generator is process-wide; the dropout test reseeds it and must not be interleaved.
        let _rng = crate::runtime::device_rng::lock();
        let device = Device::default();
        let block = GptBlockConfig::new(8).with_heads(2).init(&device);
        // Two sequences of 3 steps × 3 tokens, the first with one padded step.
        let (b, k, n, h) = (2, 3, 3, 8);
        let x = Tensor::<3>::random([b, k * n, h], Distribution::Default, &device);
        let padding = Tensor::<2, Bool>::from_data(
            [
                [true, true, true, false, false, false, false, false, false],
                [false; 9],
            ],
            &device,
        );
        let bias = attention_bias(padding);
        let select = |t: Tensor<3>| t.reshape([b, k, n, h]).narrow(2, 1, 1).reshape([b, k, h]);
        let rows = bias
            .clone()
            .reshape([b, k, n, k * n])
            .narrow(2, 1, 1)
            .reshape([b, 1, k, k * n]);
        let full = select(block.forward(x.clone(), bias, None));
        let picked = block.forward_selected(x, rows, select, None);
        assert_eq!(picked.dims(), [b, k, h]);
        let (full, picked) = (
            full.into_data().try_to_vec::<f32>().unwrap(),
            picked.into_data().try_to_vec::<f32>().unwrap(),
        );
        for (u, v) in full.iter().zip(&picked) {
            assert!((u - v).abs() < 1e-5, "{u} vs {v}");
        }
    }
}
