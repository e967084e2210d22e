//! Twin Q(s, a) critics: MLPs with Mish activations on (normalised state, action).

use burn::config::Config;
use burn::module::Module;
use burn::nn::activation::Mish;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::{Device, Tensor};

/// Shape of each critic. Defaults are the QT code's: 3 hidden layers of 256, Mish.
#[derive(Config, Debug, PartialEq)]
pub struct CriticConfig {
    pub state_dim: usize,
    pub action_dim: usize,
    #[config(default = 256)]
    pub hidden: usize,
    #[config(default = 3)]
    pub hidden_layers: usize,
}

/// One Q network.
#[derive(Module, Debug)]
pub struct QNetwork {
    layers: Vec<Linear>,
    activation: Mish,
}

impl QNetwork {
    /// Q values `[N, 1]` for states `[N, S]` and actions `[N, A]`.
    pub fn forward(&self, states: Tensor<2>, actions: Tensor<2>) -> Tensor<2> {
        let mut x = Tensor::cat(vec![states, actions], 1);
        let last = self.layers.len() - 1;
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward(x);
            if i < last {
                x = self.activation.forward(x);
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
        QNetwork {
            layers: widths
                .windows(2)
                .map(|w| LinearConfig::new(w[0], w[1]).init(device))
                .collect(),
            activation: Mish::new(),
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
