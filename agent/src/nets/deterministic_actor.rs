//! TD3+BC's actor: an MLP on the normalised state whose output is squashed by tanh (CORL's
//! `td3_bc.py` `Actor`), and the [`StatePolicy`] interface every Markovian actor evaluates
//! through.

use burn::config::Config;
use burn::module::Module;
use burn::tensor::{Device, Tensor};

use crate::nets::mlp::{Mlp, MlpConfig};
use crate::nets::tanh_gaussian::TanhGaussianActor;

/// A policy that acts on the (normalised) state alone: CQL's and TD3+BC's actors, as the
/// evaluation protocol and the critic probe query them.
pub trait StatePolicy {
    /// The action evaluation takes in each state `[N, S]` → `[N, A]`.
    fn act(&self, states: Tensor<2>) -> Tensor<2>;
}

impl StatePolicy for TanhGaussianActor {
    /// max_action · tanh(mean).
    fn act(&self, states: Tensor<2>) -> Tensor<2> {
        self.deterministic(states)
    }
}

/// Shape of the actor. Defaults are CORL's: 2 hidden layers of 256 with ReLU, PyTorch's
/// default initialisation.
#[derive(Config, Debug, PartialEq)]
pub struct DeterministicActorConfig {
    pub state_dim: usize,
    pub action_dim: usize,
    #[config(default = 256)]
    pub hidden: usize,
    #[config(default = 2)]
    pub hidden_layers: usize,
    /// Actions are `max_action · tanh(·)`.
    #[config(default = 1.0)]
    pub max_action: f64,
}

#[derive(Module, Debug)]
pub struct DeterministicActor {
    net: Mlp,
    max_action: f64,
}

impl DeterministicActorConfig {
    pub fn init(&self, device: &Device) -> DeterministicActor {
        DeterministicActor {
            net: MlpConfig::new(self.state_dim, self.action_dim)
                .with_hidden(self.hidden)
                .with_hidden_layers(self.hidden_layers)
                .init(device),
            max_action: self.max_action,
        }
    }
}

impl DeterministicActor {
    /// max_action · tanh(MLP(state)) `[N, A]`.
    pub fn forward(&self, states: Tensor<2>) -> Tensor<2> {
        self.net.forward(states).tanh().mul_scalar(self.max_action)
    }

    pub fn max_action(&self) -> f64 {
        self.max_action
    }
}

impl StatePolicy for DeterministicActor {
    fn act(&self, states: Tensor<2>) -> Tensor<2> {
        self.forward(states)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;

    #[test]
    fn actions_stay_inside_the_bound_and_the_layers_are_as_configured() {
        let _rng = crate::runtime::device_rng::lock();
        let device = Device::default();
        let actor = DeterministicActorConfig::new(3, 2)
            .with_hidden(8)
            .with_hidden_layers(3)
            .with_max_action(0.5)
            .init(&device);
        assert_eq!(actor.net.depth(), 4);
        assert_eq!(
            actor.num_params(),
            (3 * 8 + 8) + 2 * (8 * 8 + 8) + (8 * 2 + 2)
        );
        // Large inputs saturate the tanh: every action within ±max_action, some near it.
        let states = Tensor::<2>::from_data(
            TensorData::new(vec![1e3f32, -2e3, 5e2, -1e3, 4e3, -3e3], [2, 3]),
            &device,
        );
        let actions = actor.act(states).into_data().try_to_vec::<f32>().unwrap();
        assert!(actions.iter().all(|a| a.abs() <= 0.5), "{actions:?}");
        assert!(actions.iter().any(|a| a.abs() > 0.49), "{actions:?}");
    }
}
