//! CQL's actor: a Gaussian on the normalised state squashed by tanh, sampled with the
//! reparameterisation trick (CORL's `TanhGaussianPolicy`).

use burn::config::Config;
use burn::module::{Module, Param};
use burn::nn::{Initializer, Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, TensorData};

use crate::nets::layer_init::linear_with;
use crate::ops::linear::linear;

/// Shape of the actor. Defaults are CORL's: 3 hidden layers of 256 with ReLU, log σ clamped
/// to [−20, 2], PyTorch's default initialisation with the output layer Xavier-uniform at gain
/// 0.01 (CORL's actor does not take its `orthogonal_init` flag).
#[derive(Config, Debug, PartialEq)]
pub struct TanhGaussianConfig {
    pub state_dim: usize,
    pub action_dim: usize,
    #[config(default = 256)]
    pub hidden: usize,
    #[config(default = 3)]
    pub hidden_layers: usize,
    #[config(default = -20.0)]
    pub log_std_min: f64,
    #[config(default = 2.0)]
    pub log_std_max: f64,
    /// Initial value of the learnt multiplier m in log σ = m·raw + c.
    #[config(default = 1.0)]
    pub log_std_multiplier: f64,
    /// Initial value of the learnt offset c (CORL: −1, a narrower start).
    #[config(default = -1.0)]
    pub log_std_offset: f64,
    /// Actions are `max_action · tanh(·)`.
    #[config(default = 1.0)]
    pub max_action: f64,
}

#[derive(Module, Debug)]
pub struct TanhGaussianActor {
    layers: Vec<Linear>,
    log_std_multiplier: Param<Tensor<1>>,
    log_std_offset: Param<Tensor<1>>,
    action_dim: usize,
    log_std_min: f64,
    log_std_max: f64,
    max_action: f64,
}

impl TanhGaussianConfig {
    pub fn init(&self, device: &Device) -> TanhGaussianActor {
        let mut widths = vec![self.state_dim];
        widths.extend(std::iter::repeat_n(self.hidden, self.hidden_layers));
        widths.push(2 * self.action_dim);
        let last = widths.len() - 2;
        let scalar = |v: f64| {
            Param::from_tensor(Tensor::<1>::from_data(
                TensorData::new(vec![v as f32], [1]),
                device,
            ))
        };
        TanhGaussianActor {
            layers: widths
                .windows(2)
                .enumerate()
                .map(|(i, w)| {
                    if i == last {
                        linear_with(
                            w[0],
                            w[1],
                            Initializer::XavierUniform { gain: 1e-2 },
                            device,
                        )
                    } else {
                        LinearConfig::new(w[0], w[1]).init(device)
                    }
                })
                .collect(),
            log_std_multiplier: scalar(self.log_std_multiplier),
            log_std_offset: scalar(self.log_std_offset),
            action_dim: self.action_dim,
            log_std_min: self.log_std_min,
            log_std_max: self.log_std_max,
            max_action: self.max_action,
        }
    }
}

/// ½·ln(2π), the Gaussian log-density's constant.
const HALF_LN_TWO_PI: f64 = 0.918_938_533_204_672_7;

impl TanhGaussianActor {
    /// The Gaussian before the squashing: mean and clamped log σ, each `[N, A]`.
    pub fn distribution(&self, states: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let mut x = states;
        let last = self.layers.len() - 1;
        for (i, layer) in self.layers.iter().enumerate() {
            x = linear(layer, x);
            if i < last {
                x = relu(x);
            }
        }
        let n = x.dims()[0];
        let a = self.action_dim;
        let mean = x.clone().narrow(1, 0, a);
        let raw = x.narrow(1, a, a);
        let log_std = raw * self.log_std_multiplier.val().reshape([1, 1])
            + self.log_std_offset.val().reshape([1, 1]);
        debug_assert_eq!(log_std.dims(), [n, a]);
        (mean, log_std.clamp(self.log_std_min, self.log_std_max))
    }

    /// max_action · tanh(mean): the action evaluation takes.
    pub fn deterministic(&self, states: Tensor<2>) -> Tensor<2> {
        self.distribution(states)
            .0
            .tanh()
            .mul_scalar(self.max_action)
    }

    /// Reparameterised samples a = max_action · tanh(μ + σ·ε) for standard-normal `noise`
    /// `[N, A]` (μ, log σ `[N, A]`), with their log-density under the squashed Gaussian `[N]`.
    pub fn sample(
        &self,
        mean: Tensor<2>,
        log_std: Tensor<2>,
        noise: Tensor<2>,
    ) -> (Tensor<2>, Tensor<1>) {
        let n = mean.dims()[0];
        let pre_tanh = mean + log_std.clone().exp() * noise.clone();
        let gaussian = noise.square().mul_scalar(-0.5) - log_std - HALF_LN_TWO_PI;
        let log_prob = (gaussian - log_tanh_jacobian(pre_tanh.clone()))
            .sum_dim(1)
            .reshape([n]);
        (pre_tanh.tanh().mul_scalar(self.max_action), log_prob)
    }

    /// `samples` actions per state: (mean, log σ) `[N, A]` repeated to `[N·samples, A]` (state
    /// i's samples are rows i·samples …), sampled with `noise` `[N·samples, A]`.
    pub fn sample_repeated(
        &self,
        mean: Tensor<2>,
        log_std: Tensor<2>,
        noise: Tensor<2>,
        samples: usize,
    ) -> (Tensor<2>, Tensor<1>) {
        let [n, a] = mean.dims();
        let repeat = |t: Tensor<2>| {
            t.unsqueeze_dim::<3>(1)
                .repeat_dim(1, samples)
                .reshape([n * samples, a])
        };
        self.sample(repeat(mean), repeat(log_std), noise)
    }
}

/// ln(1 − tanh²(x)) = 2·(ln 2 − x − softplus(−2x)), PyTorch's stable `TanhTransform` form.
fn log_tanh_jacobian(x: Tensor<2>) -> Tensor<2> {
    let z = x.clone().mul_scalar(-2.0);
    // softplus(z) = max(z, 0) + ln(1 + e^{−|z|})
    let softplus = relu(z.clone()) + z.abs().neg().exp().log1p();
    (x.neg() - softplus + std::f64::consts::LN_2).mul_scalar(2.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_density_matches_the_change_of_variables_formula() {
        // burn's generator is process-wide; the dropout test reseeds it and must not be interleaved.
        let _rng = crate::runtime::device_rng::lock();
        let device = Device::default();
        let actor = TanhGaussianConfig::new(3, 2).with_hidden(8).init(&device);
        let mean = Tensor::<2>::from_data(TensorData::new(vec![0.3f32, -1.2], [1, 2]), &device);
        let log_std = Tensor::<2>::from_data(TensorData::new(vec![-0.5f32, 0.2], [1, 2]), &device);
        let noise = Tensor::<2>::from_data(TensorData::new(vec![0.7f32, -2.5], [1, 2]), &device);
        let (action, log_prob) = actor.sample(mean, log_std, noise);
        let action = action.into_data().try_to_vec::<f32>().unwrap();
        let log_prob = log_prob.into_scalar::<f32>() as f64;
        let mut expected = 0.0;
        for (i, (m, (ls, e))) in [0.3f64, -1.2]
            .iter()
            .zip([-0.5f64, 0.2].iter().zip([0.7f64, -2.5]))
            .enumerate()
        {
            let x = m + ls.exp() * e;
            assert!((action[i] as f64 - x.tanh()).abs() < 1e-6);
            let normal = -0.5 * e * e - ls - 0.5 * (2.0 * std::f64::consts::PI).ln();
            expected += normal - (1.0 - x.tanh().powi(2)).ln();
        }
        assert!(
            (log_prob - expected).abs() < 1e-4,
            "{log_prob} vs {expected}"
        );
    }
}
