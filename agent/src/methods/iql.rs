//! Implicit Q-learning (Kostrikov et al. 2022) as CORL's `algorithms/offline/iql.py` runs it:
//! values fitted by expectile regression on the data's actions only, then the policy extracted
//! by advantage-weighted regression.
//!
//! One call of [`IqlTrainer::train_step`] is one `ImplicitQLearning.train` of CORL:
//!
//! 1. V(s′) from the value network before its update
//! 2. u = min(Q1′, Q2′)(s, a) − V(s); value loss mean(|τ − 1(u < 0)|·u²); Adam step of V
//! 3. y = r + γ(1 − d)·V(s′); Q loss ½(MSE(Q1, y) + MSE(Q2, y)); Adam step of Q;
//!    Polyak Q′ ← (1 − τ′)Q′ + τ′Q
//! 4. weights w = min(exp(β·u), 100) (u from step 2, without gradient); actor loss
//!    mean(w · −log π(a|s)) for the Gaussian actor, mean(w · ‖π(s) − a‖²) for the
//!    deterministic one; Adam step at the cosine-annealed rate lr·½(1 + cos(π·t/T))

use crate::methods::checkpoint::{Checkpoint, CheckpointConfig, CheckpointError, Parts};
use crate::methods::field_check::{at_least, non_negative, polyak, positive, require, unit};
use crate::optim::fused_adam::FusedAdamConfig;
use burn::config::Config;
use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use crate::data::transitions::TransitionBatch;
use crate::nets::critic::{Activation, CriticConfig, TwinCritic};
use crate::nets::gaussian_actor::{GaussianActor, GaussianActorConfig};
use crate::nets::value_network::{ValueNetwork, ValueNetworkConfig};
use crate::optim::soft_update::soft_update;

/// Every hyper-parameter of IQL. Defaults are CORL's `TrainConfig` and its maze2d configs;
/// [`crate::methods::presets::iql_hyperparameters`] gives its per-dataset locomotion ones.
#[derive(Config, Debug, PartialEq)]
pub struct IqlConfig {
    /// Hidden width of the actor, the value network and both critics (CORL: 256).
    #[config(default = 256)]
    pub hidden: usize,
    /// Hidden layers of each network (CORL: 2).
    #[config(default = 2)]
    pub hidden_layers: usize,
    #[config(default = 256)]
    pub batch_size: usize,
    #[config(default = 0.99)]
    pub discount: f64,
    /// The actor's initial learning rate, annealed by a cosine to 0 over `steps`.
    #[config(default = 3e-4)]
    pub actor_lr: f64,
    #[config(default = 3e-4)]
    pub qf_lr: f64,
    #[config(default = 3e-4)]
    pub vf_lr: f64,
    /// Adam's ε (PyTorch's default).
    #[config(default = 1e-8)]
    pub adam_epsilon: f64,
    /// Polyak rate of the target critics (CORL's `tau`).
    #[config(default = 0.005)]
    pub tau: f64,
    /// Inverse temperature β of the advantage weights: small is behaviour cloning, large
    /// maximises Q.
    #[config(default = 3.0)]
    pub beta: f64,
    /// The expectile τ of the value loss (CORL's `iql_tau`): 0.5 is the mean, towards 1 the
    /// best action the data shows.
    #[config(default = 0.7)]
    pub expectile: f64,
    /// The advantage weights are clipped at this (CORL's `EXP_ADV_MAX`).
    #[config(default = 100.0)]
    pub max_weight: f64,
    /// A deterministic actor regressed by squared error instead of the Gaussian's likelihood
    /// (CORL's `iql_deterministic`, its hopper configs).
    #[config(default = false)]
    pub deterministic: bool,
    /// Rewards scaled by 1000 / (max − min episode return) (CORL's `normalize_reward`, its
    /// hopper configs); applied to the data, recorded here.
    #[config(default = false)]
    pub normalize_reward: bool,
    #[config(default = 1.0)]
    pub max_action: f64,
    /// Total gradient steps (CORL: 1M), also the cosine schedule's length.
    #[config(default = 1_000_000)]
    pub steps: usize,
    /// Delayed-reward data: an episode's end (time limit too) is terminal.
    #[config(default = false)]
    pub delayed_reward: bool,
    #[config(default = 0)]
    pub seed: u64,
}

impl IqlConfig {
    /// Every field in its valid range, whichever flag or override set it.
    pub fn validate(&self) -> Result<(), String> {
        at_least("hidden", self.hidden, 1)?;
        at_least("hidden_layers", self.hidden_layers, 1)?;
        at_least("batch_size", self.batch_size, 1)?;
        unit("discount", self.discount)?;
        positive("actor_lr", self.actor_lr)?;
        positive("qf_lr", self.qf_lr)?;
        positive("vf_lr", self.vf_lr)?;
        positive("adam_epsilon", self.adam_epsilon)?;
        polyak("tau", self.tau)?;
        non_negative("beta", self.beta)?;
        require(
            self.expectile > 0.0 && self.expectile < 1.0,
            "expectile",
            "in (0, 1)",
            self.expectile,
        )?;
        positive("max_weight", self.max_weight)?;
        positive("max_action", self.max_action)?;
        at_least("steps", self.steps, 1)
    }

    pub fn actor_config(&self, state_dim: usize, action_dim: usize) -> GaussianActorConfig {
        GaussianActorConfig::new(state_dim, action_dim)
            .with_hidden(self.hidden)
            .with_hidden_layers(self.hidden_layers)
            .with_max_action(self.max_action)
    }

    /// CORL's IQL critics: ReLU, PyTorch's default initialisation.
    pub fn critic_config(&self, state_dim: usize, action_dim: usize) -> CriticConfig {
        CriticConfig::new(state_dim, action_dim)
            .with_hidden(self.hidden)
            .with_hidden_layers(self.hidden_layers)
            .with_activation(Activation::Relu)
            .with_orthogonal_init(false)
    }

    pub fn value_config(&self, state_dim: usize) -> ValueNetworkConfig {
        ValueNetworkConfig::new(state_dim)
            .with_hidden(self.hidden)
            .with_hidden_layers(self.hidden_layers)
    }
}

/// The expectile loss mean(|τ − 1(u < 0)|·u²) `[1]` of the advantages u `[B]`.
pub fn expectile_loss(advantages: Tensor<1>, expectile: f64) -> Tensor<1> {
    let below = advantages.clone().lower_elem(0.0).float();
    // |τ − 1(u < 0)| is τ above 0 and 1 − τ below.
    let weight = below
        .mul_scalar(1.0 - 2.0 * expectile)
        .add_scalar(expectile);
    (weight * advantages.square()).mean()
}

/// The advantage-weighted regression's weights min(exp(β·u), max) of the advantages u.
pub fn advantage_weights(advantages: &[f32], beta: f64, max_weight: f64) -> Vec<f32> {
    advantages
        .iter()
        .map(|&u| ((beta * u as f64).exp().min(max_weight)) as f32)
        .collect()
}

/// The actor's learning rate at step `t` of `total` (PyTorch's `CosineAnnealingLR` with
/// T_max = total and a floor of 0, stepped after every update).
pub fn cosine_lr(base: f64, t: usize, total: usize) -> f64 {
    base * 0.5 * (1.0 + (std::f64::consts::PI * t as f64 / total.max(1) as f64).cos())
}

/// CORL's `normalize_reward` scale for locomotion data: 1000 / (max − min episode return),
/// episodes ending at a terminal or a time limit (its `return_reward_range`).
pub fn reward_scale(data: &qtbench_datasets::Transitions) -> f32 {
    let (mut returns, mut running) = (Vec::new(), 0.0f64);
    for t in 0..data.len() {
        running += data.rewards[t] as f64;
        if data.terminals[t] || data.timeouts[t] || t + 1 == data.len() {
            returns.push(running);
            running = 0.0;
        }
    }
    let (min, max) = returns
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &r| {
            (lo.min(r), hi.max(r))
        });
    if max > min {
        (1000.0 / (max - min)) as f32
    } else {
        1.0
    }
}

/// What one IQL step measured (CORL's log names where it has them).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct IqlMetrics {
    pub step: usize,
    pub value_loss: f64,
    pub q_loss: f64,
    pub actor_loss: f64,
    /// Mean V(s) and mean min Q′(s, a) at the data's actions.
    pub mean_v: f64,
    pub mean_q: f64,
    /// Mean advantage min Q′(s, a) − V(s): above 0 where the expectile sits above the mean.
    pub mean_advantage: f64,
    pub mean_weight: f64,
    /// Share of the batch whose weight hit `max_weight`.
    pub clipped_weights: f64,
    pub actor_lr: f64,
}

/// The networks and optimiser state of one IQL run.
pub struct IqlTrainer {
    pub config: IqlConfig,
    device: Device,
    pub actor: GaussianActor,
    pub value: ValueNetwork,
    pub critic: TwinCritic,
    /// Q′: Polyak targets, inference-only.
    pub critic_target: TwinCritic,
    actor_optim: ModuleOptimizer,
    value_optim: ModuleOptimizer,
    critic_optim: ModuleOptimizer,
    pub step: usize,
    state_dim: usize,
    action_dim: usize,
}

impl IqlTrainer {
    /// Fresh networks on `device` (a plain device; autodiff is added here), seeded by
    /// `config.seed`.
    pub fn new(config: IqlConfig, state_dim: usize, action_dim: usize, device: &Device) -> Self {
        let _rng = crate::runtime::device_rng::lock();
        device.seed(config.seed);
        let device = device.clone().autodiff();
        let critic = config.critic_config(state_dim, action_dim).init(&device);
        let value = config.value_config(state_dim).init(&device);
        let actor = config.actor_config(state_dim, action_dim).init(&device);
        crate::runtime::device_rng::initialize_now(&critic);
        crate::runtime::device_rng::initialize_now(&value);
        crate::runtime::device_rng::initialize_now(&actor);
        let adam = || {
            FusedAdamConfig::new()
                .with_epsilon(config.adam_epsilon as f32)
                .init()
        };
        Self {
            critic_target: critic.valid(),
            actor,
            value,
            critic,
            actor_optim: adam(),
            value_optim: adam(),
            critic_optim: adam(),
            config,
            device,
            step: 0,
            state_dim,
            action_dim,
        }
    }

    pub fn dims(&self) -> (usize, usize) {
        (self.state_dim, self.action_dim)
    }

    /// One IQL update on `batch` (IQL draws no noise: the step is a function of the batch).
    pub fn train_step(&mut self, batch: &TransitionBatch) -> IqlMetrics {
        let c = self.config.clone();
        let (b, s, a) = (batch.batch, self.state_dim, self.action_dim);
        let device = self.device.clone();
        let plain = device.clone().inner();
        let t2 = |v: &[f32], w: usize, dev: &Device| {
            Tensor::<2>::from_data(TensorData::new(v.to_vec(), [b, w]), dev)
        };
        let t1 = |v: &[f32]| Tensor::<1>::from_data(TensorData::new(v.to_vec(), [b]), &plain);
        let scalar = |t: Tensor<1>| t.into_scalar::<f32>() as f64;
        let states = t2(&batch.states, s, &device);
        let actions = t2(&batch.actions, a, &device);
        let plain_states = t2(&batch.states, s, &plain);

        // 1. V(s′) before V's update.
        let next_v = self
            .value
            .valid()
            .forward(t2(&batch.next_states, s, &plain));

        // 2. The expectile regression of V towards min Q′(s, a).
        let target_q = self
            .critic_target
            .min_q(plain_states, t2(&batch.actions, a, &plain))
            .reshape([b]);
        let v = self.value.forward(states.clone());
        let advantages = Tensor::<1>::from_inner(target_q.clone()) - v.clone();
        let value_loss = expectile_loss(advantages.clone(), c.expectile);
        let metrics_v = (
            scalar(value_loss.clone()),
            scalar(v.detach().mean()),
            scalar(target_q.mean()),
        );
        let grads = GradientsParams::from_grads(value_loss.backward(), &self.value);
        self.value = self.value_optim.step(c.vf_lr, self.value.clone(), grads);
        let advantages = advantages
            .detach()
            .into_data()
            .try_to_vec::<f32>()
            .expect("f32 advantages");

        // 3. Both critics towards r + γ(1 − d)·V(s′), then the targets.
        let y = t1(&batch.rewards)
            + (t1(&batch.dones).neg().add_scalar(1.0) * next_v).mul_scalar(c.discount);
        let y = Tensor::<1>::from_inner(y);
        let (q1, q2) = self.critic.forward(states.clone(), actions.clone());
        let q_loss = ((q1.reshape([b]) - y.clone()).square().mean()
            + (q2.reshape([b]) - y).square().mean())
        .mul_scalar(0.5);
        let q_loss_value = scalar(q_loss.clone());
        let grads = GradientsParams::from_grads(q_loss.backward(), &self.critic);
        self.critic = self.critic_optim.step(c.qf_lr, self.critic.clone(), grads);
        self.critic_target = soft_update(
            self.critic_target.clone(),
            &self.critic.valid(),
            1.0 - c.tau,
        );

        // 4. Advantage-weighted regression of the actor.
        let weights = advantage_weights(&advantages, c.beta, c.max_weight);
        let clipped = weights
            .iter()
            .filter(|&&w| w as f64 >= c.max_weight)
            .count() as f64
            / b as f64;
        let mean_weight = weights.iter().map(|&w| w as f64).sum::<f64>() / b as f64;
        let weights = Tensor::<1>::from_data(TensorData::new(weights, [b]), &device);
        let regression = if c.deterministic {
            (self.actor.mean(states) - actions)
                .square()
                .sum_dim(1)
                .reshape([b])
        } else {
            self.actor.log_prob(states, actions).neg()
        };
        let actor_loss = (weights * regression).mean();
        let actor_loss_value = scalar(actor_loss.clone());
        let lr = cosine_lr(c.actor_lr, self.step, c.steps);
        let grads = GradientsParams::from_grads(actor_loss.backward(), &self.actor);
        self.actor = self.actor_optim.step(lr, self.actor.clone(), grads);

        let metrics = IqlMetrics {
            step: self.step,
            value_loss: metrics_v.0,
            q_loss: q_loss_value,
            actor_loss: actor_loss_value,
            mean_v: metrics_v.1,
            mean_q: metrics_v.2,
            mean_advantage: advantages.iter().map(|&u| u as f64).sum::<f64>() / b as f64,
            mean_weight,
            clipped_weights: clipped,
            actor_lr: lr,
        };
        self.step += 1;
        metrics
    }

    /// Inference copies of the actor and the critics.
    pub fn inference_models(&self) -> (GaussianActor, TwinCritic) {
        (self.actor.valid(), self.critic.valid())
    }

    /// An inference copy of V.
    pub fn value_model(&self) -> ValueNetwork {
        self.value.valid()
    }
}

impl CheckpointConfig for IqlConfig {
    type Trainer = IqlTrainer;
}

/// A checkpoint holds every network and optimiser of the trainer, by field name.
impl Checkpoint for IqlTrainer {
    type Config = IqlConfig;

    fn fresh(config: &IqlConfig, state_dim: usize, action_dim: usize, device: &Device) -> Self {
        IqlTrainer::new(config.clone(), state_dim, action_dim, device)
    }

    fn config(&self) -> &IqlConfig {
        &self.config
    }

    fn step(&self) -> usize {
        self.step
    }

    fn dims(&self) -> (usize, usize) {
        IqlTrainer::dims(self)
    }

    fn save_parts(&self, parts: &Parts) -> Result<(), CheckpointError> {
        parts.save_module("actor", &self.actor)?;
        parts.save_module("value", &self.value)?;
        parts.save_module("critic", &self.critic)?;
        parts.save_module("critic_target", &self.critic_target)?;
        parts.save_optimizer("actor_optim", &self.actor_optim)?;
        parts.save_optimizer("value_optim", &self.value_optim)?;
        parts.save_optimizer("critic_optim", &self.critic_optim)?;
        Ok(())
    }

    fn load_parts(mut self, parts: &Parts, step: usize) -> Result<Self, CheckpointError> {
        self.actor = parts.load_module("actor", self.actor)?;
        self.value = parts.load_module("value", self.value)?;
        self.critic = parts.load_module("critic", self.critic)?;
        self.critic_target = parts.load_module("critic_target", self.critic_target)?;
        self.actor_optim = parts.load_optimizer("actor_optim", &mut self.actor_optim)?;
        self.value_optim = parts.load_optimizer("value_optim", &mut self.value_optim)?;
        self.critic_optim = parts.load_optimizer("critic_optim", &mut self.critic_optim)?;
        self.step = step;
        Ok(self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_expectile_loss_weighs_positive_and_negative_advantages_by_hand() {
        let device = Device::default().autodiff();
        let u =
            Tensor::<1>::from_data(TensorData::new(vec![2.0f32, -1.0, 0.5, -3.0], [4]), &device)
                .require_grad();
        let loss = expectile_loss(u.clone(), 0.7);
        // (0.7·4 + 0.3·1 + 0.7·0.25 + 0.3·9) / 4 = (2.8 + 0.3 + 0.175 + 2.7) / 4 = 1.49375.
        let value = loss.clone().into_scalar::<f32>() as f64;
        assert!((value - 1.49375).abs() < 1e-6, "{value}");
        // ∂/∂u_i = 2·w_i·u_i / 4.
        let grad = u
            .grad(&loss.backward())
            .unwrap()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        let expected = [0.7f32, -0.15, 0.175, -0.45];
        for (g, e) in grad.iter().zip(expected) {
            assert!((g - e).abs() < 1e-6, "{grad:?}");
        }
        // τ = 0.5 is half the mean squared error.
        let half = expectile_loss(u.detach(), 0.5).into_scalar::<f32>() as f64;
        assert!((half - 0.5 * (4.0 + 1.0 + 0.25 + 9.0) / 4.0).abs() < 1e-6);
    }

    #[test]
    fn advantage_weights_are_exponentiated_and_clipped() {
        let w = advantage_weights(&[0.0, 0.5, -1.0, 2.0], 3.0, 100.0);
        let expected = [1.0f64, 1.5f64.exp(), (-3.0f64).exp(), 100.0];
        for (w, e) in w.iter().zip(expected) {
            assert!((*w as f64 - e).abs() < 1e-5 * e, "{w} vs {e}");
        }
    }

    #[test]
    fn the_actor_rate_follows_pytorchs_cosine_annealing() {
        assert_eq!(cosine_lr(3e-4, 0, 100), 3e-4);
        assert!((cosine_lr(3e-4, 50, 100) - 1.5e-4).abs() < 1e-15);
        assert!(cosine_lr(3e-4, 100, 100).abs() < 1e-15);
        assert!((cosine_lr(3e-4, 25, 100) - 3e-4 * 0.5 * (1.0 + 0.5f64.sqrt())).abs() < 1e-15);
    }

    #[test]
    fn the_reward_scale_spans_the_episode_returns() {
        let mut data = qtbench_datasets::Transitions::new(1, 1);
        // Episodes returning 3 (terminal), 1 (time limit) and 11 (the data's end).
        for (r, terminal, timeout) in [
            (1.0, false, false),
            (2.0, true, false),
            (1.0, false, true),
            (5.0, false, false),
            (6.0, false, false),
        ] {
            data.observations.push(0.0);
            data.next_observations.push(0.0);
            data.actions.push(0.0);
            data.rewards.push(r);
            data.terminals.push(terminal);
            data.timeouts.push(timeout);
            data.goal_switches.push(false);
        }
        assert!((reward_scale(&data) - 100.0).abs() < 1e-4);
    }

    #[test]
    fn a_field_out_of_range_is_refused_by_name() {
        assert!(IqlConfig::new().validate().is_ok());
        let err = IqlConfig::new().with_expectile(1.0).validate().unwrap_err();
        assert!(err.contains("expectile"), "{err}");
        let err = IqlConfig::new().with_beta(-1.0).validate().unwrap_err();
        assert!(err.contains("beta"), "{err}");
    }
}
