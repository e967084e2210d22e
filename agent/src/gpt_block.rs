//! One pre-LN GPT-2 block: x + Drop(Attn(LN(x))), then x + Drop(MLP(LN(x))), with a ReLU MLP
//! of width 4H as the Decision Transformer code configures GPT-2.

use burn::config::Config;
use burn::module::Module;
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};

use crate::attention::{CausalSelfAttention, CausalSelfAttentionConfig};
use crate::dropout::{maybe_dropout, DropoutRng};

#[derive(Config, Debug, PartialEq)]
pub struct GptBlockConfig {
    pub d_model: usize,
    #[config(default = 1)]
    pub heads: usize,
    /// Residual and attention dropout (GPT-2's resid_pdrop and attn_pdrop).
    #[config(default = 0.1)]
    pub dropout: f64,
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
        GptBlock {
            attn_norm: LayerNormConfig::new(h).init(device),
            attn: CausalSelfAttentionConfig::new(h)
                .with_heads(self.heads)
                .init(device),
            mlp_norm: LayerNormConfig::new(h).init(device),
            mlp_in: LinearConfig::new(h, 4 * h).init(device),
            mlp_out: LinearConfig::new(4 * h, h).init(device),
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
        mut rng: Option<&mut DropoutRng>,
    ) -> Tensor<3> {
        let p = self.dropout;
        let attended = self.attn.forward(
            self.attn_norm.forward(x.clone()),
            bias,
            rng.as_deref_mut(),
            p,
        );
        let x = x + maybe_dropout(attended, rng.as_deref_mut(), p);
        let hidden = self.mlp_in.forward(self.mlp_norm.forward(x.clone()));
        let hidden = relu(hidden);
        let x2 = self.mlp_out.forward(hidden);
        x + maybe_dropout(x2, rng, p)
    }
}
