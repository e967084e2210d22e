//! Twin Q(s, a) critics: MLPs on (normalised state, action), Mish as in the QT code or ReLU
//! with orthogonal initialisation as in CORL's CQL.

use crate::nets::layer_init::linear_with;
use crate::ops::linear::linear;
use crate::ops::mish::mish;
use burn::config::Config;
use burn::module::Module;
use burn::nn::{Initializer, Linear, LinearConfig};
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

/// The hidden layers' non-linearity.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Activation {
    /// QT's critics.
    #[default]
    Mish,
    /// CQL's (CORL) critics and actor.
    Relu,
}

/// Shape of each critic. Defaults are the QT code's: 3 hidden layers of 256, Mish, burn's
/// (PyTorch's) default initialisation.
#[derive(Config, Debug, PartialEq)]
pub struct CriticConfig {
    pub state_dim: usize,
    pub action_dim: usize,
    #[config(default = 256)]
    pub hidden: usize,
    #[config(default = 3)]
    pub hidden_layers: usize,
    #[config(default = "Activation::Mish")]
    pub activation: Activation,
    /// CORL's `orthogonal_init`: hidden weights orthogonal with gain √2, the output layer
    /// orthogonal with gain 0.01, biases 0.
    #[config(default = false)]
    pub orthogonal_init: bool,
}

/// One Q network.
#[derive(Module, Debug)]
pub struct QNetwork {
    layers: Vec<Linear>,
    /// ReLU instead of Mish (a plain flag: a module's fields must be modules).
    relu: bool,
}

impl QNetwork {
    /// Q values `[N, 1]` for states `[N, S]` and actions `[N, A]`.
    pub fn forward(&self, states: Tensor<2>, actions: Tensor<2>) -> Tensor<2> {
        let mut x = Tensor::cat(vec![states, actions], 1);
        let last = self.layers.len() - 1;
        for (i, layer) in self.layers.iter().enumerate() {
            x = linear(layer, x);
            if i < last {
                x = if self.relu {
                    burn::tensor::activation::relu(x)
                } else {
                    mish(x)
                };
            }
        }
        x
    }
}

/// Q_φ1 and Q_φ2, trained on the same targets (double Q-learning).
#[derive(Module, Debug)]
pub struct TwinCritic {
    pub q1: QNetwork,
    pub q2: QNetwork,
}

impl CriticConfig {
    pub fn init_network(&self, device: &Device) -> QNetwork {
        let mut widths = vec![self.state_dim + self.action_dim];
        widths.extend(std::iter::repeat_n(self.hidden, self.hidden_layers));
        widths.push(1);
        let last = widths.len() - 2;
        QNetwork {
            layers: widths
                .windows(2)
                .enumerate()
                .map(|(i, w)| match (self.orthogonal_init, i == last) {
                    (false, _) => LinearConfig::new(w[0], w[1]).init(device),
                    (true, false) => linear_with(
                        w[0],
                        w[1],
                        Initializer::Orthogonal {
                            gain: std::f64::consts::SQRT_2,
                        },
                        device,
                    ),
                    (true, true) => {
                        linear_with(w[0], w[1], Initializer::Orthogonal { gain: 1e-2 }, device)
                    }
                })
                .collect(),
            relu: self.activation == Activation::Relu,
        }
    }

    pub fn init(&self, device: &Device) -> TwinCritic {
        TwinCritic {
            q1: self.init_network(device),
            q2: self.init_network(device),
        }
    }
}

impl TwinCritic {
    /// Both critics' values `[N, 1]`.
    pub fn forward(&self, states: Tensor<2>, actions: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        (
            self.q1.forward(states.clone(), actions.clone()),
            self.q2.forward(states, actions),
        )
    }

    /// min(Q1, Q2) `[N, 1]`: the pessimistic value used for targets and action selection.
    pub fn min_q(&self, states: Tensor<2>, actions: Tensor<2>) -> Tensor<2> {
        let (q1, q2) = self.forward(states, actions);
        q1.min_pair(q2)
    }
}
