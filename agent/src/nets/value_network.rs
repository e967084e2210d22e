//! V(s): an MLP on the normalised state (IQL's `ValueFunction`, CORL: 2 hidden layers of 256
//! with ReLU, PyTorch's default initialisation).

use burn::config::Config;
use burn::module::Module;
use burn::tensor::{Device, Tensor};

use crate::nets::mlp::{Mlp, MlpConfig};

#[derive(Config, Debug, PartialEq)]
pub struct ValueNetworkConfig {
    pub state_dim: usize,
    #[config(default = 256)]
    pub hidden: usize,
    #[config(default = 2)]
    pub hidden_layers: usize,
}

#[derive(Module, Debug)]
pub struct ValueNetwork {
    net: Mlp,
}

impl ValueNetworkConfig {
    pub fn init(&self, device: &Device) -> ValueNetwork {
        ValueNetwork {
            net: MlpConfig::new(self.state_dim, 1)
                .with_hidden(self.hidden)
                .with_hidden_layers(self.hidden_layers)
                .init(device),
        }
    }
}

impl ValueNetwork {
    /// V(s) `[N]` for states `[N, S]`.
    pub fn forward(&self, states: Tensor<2>) -> Tensor<1> {
        let n = states.dims()[0];
        self.net.forward(states).reshape([n])
    }
}
