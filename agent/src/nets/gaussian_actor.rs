//! IQL's actor (CORL's `GaussianPolicy`): a Gaussian whose mean is tanh of an MLP on the
//! normalised state and whose log σ is one learnt vector, independent of the state. Not
//! squashed: the data's actions are scored under the Gaussian itself, and evaluation acts with
//! the mean.

use burn::config::Config;
use burn::module::{Module, Param};
use burn::tensor::{Device, Tensor, TensorData};

use crate::nets::deterministic_actor::StatePolicy;
use crate::nets::mlp::{Mlp, MlpConfig};

/// Shape of the actor. Defaults are CORL's: 2 hidden layers of 256 with ReLU, log σ starting at
/// 0 and clamped to [−20, 2], PyTorch's default initialisation.
#[derive(Config, Debug, PartialEq)]
pub struct GaussianActorConfig {
    pub state_dim: usize,
    pub action_dim: usize,
    #[config(default = 256)]
    pub hidden: usize,
    #[config(default = 2)]
    pub hidden_layers: usize,
    #[config(default = -20.0)]
    pub log_std_min: f64,
    #[config(default = 2.0)]
    pub log_std_max: f64,
    /// Actions are clamped to ±max_action (the mean is max_action·tanh(·)).
    #[config(default = 1.0)]
    pub max_action: f64,
}

#[derive(Module, Debug)]
pub struct GaussianActor {
    net: Mlp,
    log_std: Param<Tensor<1>>,
    log_std_min: f64,
    log_std_max: f64,
    max_action: f64,
}

impl GaussianActorConfig {
    pub fn init(&self, device: &Device) -> GaussianActor {
        GaussianActor {
            net: MlpConfig::new(self.state_dim, self.action_dim)
                .with_hidden(self.hidden)
                .with_hidden_layers(self.hidden_layers)
                .init(device),
            log_std: Param::from_tensor(Tensor::from_data(
                TensorData::new(vec![0.0f32; self.action_dim], [self.action_dim]),
                device,
            )),
            log_std_min: self.log_std_min,
            log_std_max: self.log_std_max,
            max_action: self.max_action,
        }
    }
}

/// ½·ln(2π), the Gaussian log-density's constant.
const HALF_LN_TWO_PI: f64 = 0.918_938_533_204_672_7;

impl GaussianActor {
    /// The Gaussian's mean tanh(MLP(s)) `[N, A]` (CORL's policy multiplies by max_action only
    /// when it acts).
    pub fn mean(&self, states: Tensor<2>) -> Tensor<2> {
        self.net.forward(states).tanh()
    }

    /// log π(a|s) of `actions` `[N, A]` under the Gaussian, summed over dimensions `[N]`.
    pub fn log_prob(&self, states: Tensor<2>, actions: Tensor<2>) -> Tensor<1> {
        let mean = self.mean(states);
        let [n, a] = mean.dims();
        let log_std = self
            .log_std
            .val()
            .clamp(self.log_std_min, self.log_std_max)
            .reshape([1, a]);
        let z = (actions - mean) * log_std.clone().neg().exp();
        (z.square().mul_scalar(-0.5) - log_std - HALF_LN_TWO_PI)
            .sum_dim(1)
            .reshape([n])
    }
}

impl StatePolicy for GaussianActor {
    /// clamp(max_action·mean, ±max_action), as CORL's `act` in evaluation.
    fn act(&self, states: Tensor<2>) -> Tensor<2> {
        self.mean(states)
            .mul_scalar(self.max_action)
            .clamp(-self.max_action, self.max_action)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_prob_is_the_gaussian_density_of_the_data_action() {
        let _rng = crate::runtime::device_rng::lock();
        let device = Device::default();
        let mut actor = GaussianActorConfig::new(2, 2).with_hidden(4).init(&device);
        actor.log_std = Param::from_tensor(Tensor::from_data(
            TensorData::new(vec![-0.5f32, 0.3], [2]),
            &device,
        ));
        let states = Tensor::<2>::from_data(TensorData::new(vec![0.1f32, -0.4], [1, 2]), &device);
        let mean = actor
            .mean(states.clone())
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        let action = [0.25f32, -0.6];
        let log_prob = actor
            .log_prob(
                states,
                Tensor::from_data(TensorData::new(action.to_vec(), [1, 2]), &device),
            )
            .into_scalar::<f32>() as f64;
        let expected: f64 = (0..2)
            .map(|i| {
                let ls = [-0.5f64, 0.3][i];
                let z = (action[i] as f64 - mean[i] as f64) / ls.exp();
                -0.5 * z * z - ls - 0.5 * (2.0 * std::f64::consts::PI).ln()
            })
            .sum();
        assert!(
            (log_prob - expected).abs() < 1e-5,
            "{log_prob} vs {expected}"
        );
        assert!(mean.iter().all(|m| m.abs() < 1.0));
    }
}
