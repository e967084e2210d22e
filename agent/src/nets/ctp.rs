//! The conditional transformer policy: a GPT over interleaved (R̂, s, a) tokens whose state
//! tokens predict actions (Decision Transformer's architecture, as the QT code builds it).

use std::ops::Range;

use burn::config::Config;
use burn::module::Module;
use burn::nn::{Embedding, EmbeddingConfig, Linear, LinearConfig};
use burn::tensor::{Bool, Device, Int, Tensor};

use crate::nets::gpt_block::{GptBlock, GptBlockConfig};
use crate::ops::attention_mask::attention_bias;
use crate::ops::dropout::{maybe_dropout, DropoutRng};
use crate::ops::layer_norm::{LayerNorm, LayerNormConfig};
use crate::ops::linear::linear;

/// Shape of the policy network. Defaults are the paper's (QT code) for D4RL.
#[derive(Config, Debug, PartialEq)]
pub struct CtpConfig {
    pub state_dim: usize,
    pub action_dim: usize,
    /// Token width H.
    #[config(default = 256)]
    pub hidden: usize,
    /// Transformer blocks.
    #[config(default = 4)]
    pub layers: usize,
    #[config(default = 4)]
    pub heads: usize,
    /// Context length K (steps; 3K tokens with returns-to-go).
    #[config(default = 20)]
    pub context: usize,
    /// Embedding, attention and residual dropout (GPT-2's three pdrops), applied only by
    /// [`Ctp::forward_with_dropout`].
    #[config(default = 0.1)]
    pub dropout: f64,
    /// Size of the learned timestep embedding table.
    #[config(default = 1000)]
    pub max_timestep: usize,
    /// Condition on returns-to-go (QT, DT). Off gives (s, a) tokens only: behaviour cloning
    /// with the same transformer.
    #[config(default = true)]
    pub condition_on_return: bool,
    /// A linear head on each action token that predicts the next state (the official QT
    /// code trains one; the paper does not mention it).
    #[config(default = false)]
    pub predict_next_state: bool,
    /// Std of GPT-2's N(0, std²) initialisation of the transformer blocks (HF GPT-2's
    /// `initializer_range`, 0.02 in the DT and QT code, where the embeddings and heads keep the
    /// framework's default). 0: burn's default everywhere.
    #[config(default = 0.0)]
    pub init_std: f64,
}

/// What a training forward pass produces.
pub struct CtpOutput {
    /// `[B, K, A]`, read from the state tokens.
    pub actions: Tensor<3>,
    /// `[B, K, S]` from the action tokens (position t predicts s_{t+1}), when the policy has
    /// a next-state head.
    pub next_states: Option<Tensor<3>>,
}

/// Returns-to-go `[B, K, 1]`, states `[B, K, S]`, actions `[B, K, A]`, timesteps `[B, K]`,
/// padding `[B, K]`: the window a policy reads.
type WindowInputs = (
    Tensor<3>,
    Tensor<3>,
    Tensor<3>,
    Tensor<2, Int>,
    Tensor<2, Bool>,
);

/// The policy π_θ(a_t | R̂_{≤t}, s_{≤t}, a_{<t}).
#[derive(Module, Debug)]
pub struct Ctp {
    embed_timestep: Embedding,
    embed_return: Linear,
    embed_state: Linear,
    embed_action: Linear,
    embed_norm: LayerNorm,
    blocks: Vec<GptBlock>,
    final_norm: LayerNorm,
    action_head: Linear,
    state_head: Option<Linear>,
    tokens_per_step: usize,
    hidden: usize,
    dropout: f64,
}

impl CtpConfig {
    pub fn init(&self, device: &Device) -> Ctp {
        let h = self.hidden;
        let block = GptBlockConfig::new(h)
            .with_heads(self.heads)
            .with_dropout(self.dropout)
            .with_init_std(self.init_std)
            .with_layers_in_stack(self.layers);
        Ctp {
            embed_timestep: EmbeddingConfig::new(self.max_timestep, h).init(device),
            embed_return: LinearConfig::new(1, h).init(device),
            embed_state: LinearConfig::new(self.state_dim, h).init(device),
            embed_action: LinearConfig::new(self.action_dim, h).init(device),
            embed_norm: LayerNormConfig::new(h).init(device),
            blocks: (0..self.layers).map(|_| block.init(device)).collect(),
            final_norm: LayerNormConfig::new(h).init(device),
            action_head: LinearConfig::new(h, self.action_dim).init(device),
            state_head: self
                .predict_next_state
                .then(|| LinearConfig::new(h, self.state_dim).init(device)),
            tokens_per_step: if self.condition_on_return { 3 } else { 2 },
            hidden: h,
            dropout: self.dropout,
        }
    }
}

impl Ctp {
    /// Actions `[B, K, A]` predicted at every state token, without dropout (inference, EMA
    /// targets).
    ///
    /// `returns_to_go [B, K, 1]`, `states [B, K, S]` (normalised), `actions [B, K, A]`,
    /// `timesteps [B, K]`, `padding [B, K]` (true where the step is left padding).
    pub fn forward(
        &self,
        returns_to_go: Tensor<3>,
        states: Tensor<3>,
        actions: Tensor<3>,
        timesteps: Tensor<2, Int>,
        padding: Tensor<2, Bool>,
    ) -> Tensor<3> {
        self.forward_with_dropout(returns_to_go, states, actions, timesteps, padding, None)
            .actions
    }

    /// The action `[B, A]` at the last step of each window only (acting in an environment):
    /// the last block then runs its queries and MLP on one token per window.
    pub fn act(
        &self,
        returns_to_go: Tensor<3>,
        states: Tensor<3>,
        actions: Tensor<3>,
        timesteps: Tensor<2, Int>,
        padding: Tensor<2, Bool>,
    ) -> Tensor<2> {
        let ([b, k, _], a) = (states.dims(), actions.dims()[2]);
        let inputs = (returns_to_go, states, actions, timesteps, padding);
        self.run(inputs, k - 1..k, None).actions.reshape([b, a])
    }

    /// [`Ctp::forward`] with dropout masks drawn from `rng` when given (training).
    pub fn forward_with_dropout(
        &self,
        returns_to_go: Tensor<3>,
        states: Tensor<3>,
        actions: Tensor<3>,
        timesteps: Tensor<2, Int>,
        padding: Tensor<2, Bool>,
        rng: Option<&mut DropoutRng>,
    ) -> CtpOutput {
        let k = states.dims()[1];
        let inputs = (returns_to_go, states, actions, timesteps, padding);
        self.run(inputs, 0..k, rng)
    }

    /// The outputs at the steps `read_steps` of each window (`[B, len, ·]`).
    fn run(
        &self,
        (returns_to_go, states, actions, timesteps, padding): WindowInputs,
        read_steps: Range<usize>,
        mut rng: Option<&mut DropoutRng>,
    ) -> CtpOutput {
        let [b, k, _] = states.dims();
        let (h, n) = (self.hidden, self.tokens_per_step);
        let time = self.embed_timestep.forward(timesteps);
        let state = linear(&self.embed_state, states) + time.clone();
        let action = linear(&self.embed_action, actions) + time.clone();
        let tokens = if n == 3 {
            let ret = linear(&self.embed_return, returns_to_go) + time;
            vec![ret, state, action]
        } else {
            vec![state, action]
        };
        // [B, K, n, H] -> [B, nK, H]: R̂_1, s_1, a_1, R̂_2, …
        let x: Tensor<4> = Tensor::stack(tokens, 2);
        let mut x = maybe_dropout(
            self.embed_norm.forward(x.reshape([b, n * k, h])),
            rng.as_deref_mut(),
            self.dropout,
        );
        let pad: Tensor<3, Bool> = padding.unsqueeze_dim(2);
        let bias = attention_bias(pad.expand([b, k, n]).reshape([b, n * k]));
        let (last, inner) = self.blocks.split_last().expect("at least one block");
        for block in inner {
            x = block.forward(x, bias.clone(), rng.as_deref_mut());
        }
        // The heads read the state token (the second of (R̂, s, a), the first of (s, a)) and,
        // with a next-state head, the action token after it: the last block computes its
        // output at those tokens only (a third of them for DT and QT; the others still serve
        // as keys and values).
        let first = n - 2;
        let read = if self.state_head.is_some() { 2 } else { 1 };
        let (from, steps) = (read_steps.start, read_steps.len());
        let select = |t: Tensor<3>| {
            let width = t.dims()[2];
            let t = narrow_unless_whole(t.reshape([b, k, n, width]), 1, from, steps);
            narrow_unless_whole(t, 2, first, read).reshape([b, steps * read, width])
        };
        let bias_rows =
            select(bias.reshape([b, n * k, n * k])).reshape([b, 1, steps * read, n * k]);
        let x = last.forward_selected(x, bias_rows, select, rng);
        let x = self.final_norm.forward(x).reshape([b, steps, read, h]);
        let token = |i: usize| narrow_unless_whole(x.clone(), 2, i, 1).reshape([b, steps, h]);
        CtpOutput {
            actions: linear(&self.action_head, token(0)).tanh(),
            next_states: self.state_head.as_ref().map(|head| linear(head, token(1))),
        }
    }
}

/// `t.narrow(dim, start, len)`, or `t` itself where that is the whole dimension: the same
/// values, without a slice in the graph, whose backward would build a zeroed tensor of the
/// whole input to assign the gradient into (training reads every step of every window).
fn narrow_unless_whole<const D: usize>(
    t: Tensor<D>,
    dim: usize,
    start: usize,
    len: usize,
) -> Tensor<D> {
    if start == 0 && len == t.dims()[dim] {
        t
    } else {
        t.narrow(dim, start, len)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::host_tensor::testing::bits;
    use burn::tensor::Distribution;

    /// The whole dimension passes through as it is, a part of it is narrowed, and the gradient
    /// reaching the input is the narrowed path's bit for bit in both cases.
    #[test]
    fn narrowing_to_the_whole_dimension_is_the_identity_and_keeps_the_gradient() {
        let device = Device::flex().autodiff();
        let x = Tensor::<3>::random([2, 3, 4], Distribution::Default, &device).require_grad();
        for (start, len) in [(0, 3), (1, 2), (0, 1)] {
            let weights = Tensor::<3>::random([2, len, 4], Distribution::Default, &device);
            let run = |skip: bool| {
                let y = if skip {
                    narrow_unless_whole(x.clone(), 1, start, len)
                } else {
                    x.clone().narrow(1, start, len)
                };
                let grads = (y.clone() * weights.clone()).sum().backward();
                (bits(y), bits(x.grad(&grads).unwrap()))
            };
            assert_eq!(run(true), run(false), "start {start}, len {len}");
        }
    }
}
