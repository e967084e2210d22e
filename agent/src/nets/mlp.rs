//! A ReLU multi-layer perceptron with PyTorch's default initialisation: the trunk of CORL's
//! TD3+BC and IQL actors and of IQL's value network.

use crate::ops::linear::linear;
use burn::config::Config;
use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};

#[derive(Config, Debug, PartialEq)]
pub struct MlpConfig {
    pub d_input: usize,
    pub d_output: usize,
    #[config(default = 256)]
    pub hidden: usize,
    #[config(default = 2)]
    pub hidden_layers: usize,
}

#[derive(Module, Debug)]
pub struct Mlp {
    layers: Vec<Linear>,
}

impl MlpConfig {
    pub fn init(&self, device: &Device) -> Mlp {
        let mut widths = vec![self.d_input];
        widths.extend(std::iter::repeat_n(self.hidden, self.hidden_layers));
        widths.push(self.d_output);
        Mlp {
            layers: widths
                .windows(2)
                .map(|w| LinearConfig::new(w[0], w[1]).init(device))
                .collect(),
        }
    }
}

impl Mlp {
    /// The output layer's pre-activation `[N, d_output]`, ReLU between the others.
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let last = self.layers.len() - 1;
        self.layers.iter().enumerate().fold(x, |x, (i, layer)| {
            let x = linear(layer, x);
            if i < last {
                relu(x)
            } else {
                x
            }
        })
    }

    pub fn depth(&self) -> usize {
        self.layers.len()
    }
}
