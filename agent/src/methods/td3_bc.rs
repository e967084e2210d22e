//! TD3+BC (Fujimoto & Gu 2021) as CORL's `algorithms/offline/td3_bc.py` runs it: TD3 on the
//! dataset with a behaviour-cloning term in the actor's loss.
//!
//! One call of [`Td3BcTrainer::train_step`] is one `TD3_BC.train` of CORL (its `total_it` is
//! this trainer's `step + 1`):
//!
//! 1. a′ = clip(π′(s′) + clip(ε·σ, −c, c), −max, max), ε ~ N(0, 1)   (target smoothing)
//! 2. y = r + γ(1 − d)·min(Q1′, Q2′)(s′, a′)
//! 3. critic loss MSE(Q1(s, a), y) + MSE(Q2(s, a), y); Adam step of both critics
//! 4. every `policy_freq`-th step, with the critics just updated:
//!    λ = α / mean|Q1(s, π(s))| (detached); actor loss −λ·mean Q1(s, π(s)) + MSE(π(s), a);
//!    Adam step of the actor; Polyak Q′ ← (1 − τ)Q′ + τQ, π′ ← (1 − τ)π′ + τπ

use crate::methods::checkpoint::{Checkpoint, CheckpointConfig, CheckpointError, Parts};
use crate::methods::field_check::{at_least, non_negative, polyak, positive, unit};
use crate::optim::fused_adam::FusedAdamConfig;
use burn::config::Config;
use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::data::transitions::TransitionBatch;
use crate::nets::critic::{Activation, CriticConfig, TwinCritic};
use crate::nets::deterministic_actor::{DeterministicActor, DeterministicActorConfig};
use crate::optim::soft_update::soft_update;

/// Every hyper-parameter of TD3+BC. Defaults are CORL's `TrainConfig`, which its maze2d and
/// locomotion configs keep (they differ only in evaluation episodes).
#[derive(Config, Debug, PartialEq)]
pub struct Td3BcConfig {
    /// Hidden width of the actor and both critics (CORL: 256).
    #[config(default = 256)]
    pub hidden: usize,
    /// Hidden layers of the actor and of each critic (CORL: 2).
    #[config(default = 2)]
    pub hidden_layers: usize,
    #[config(default = 256)]
    pub batch_size: usize,
    #[config(default = 0.99)]
    pub discount: f64,
    /// Adam's learning rate, actor and critics alike.
    #[config(default = 3e-4)]
    pub lr: f64,
    /// Adam's ε (PyTorch's default).
    #[config(default = 1e-8)]
    pub adam_epsilon: f64,
    /// Polyak rate τ of the target actor and critics.
    #[config(default = 0.005)]
    pub tau: f64,
    /// Standard deviation of the target policy's smoothing noise, in units of max_action.
    #[config(default = 0.2)]
    pub policy_noise: f64,
    /// The smoothing noise is clipped to ±noise_clip·max_action.
    #[config(default = 0.5)]
    pub noise_clip: f64,
    /// The actor and the targets update every this many critic steps.
    #[config(default = 2)]
    pub policy_freq: usize,
    /// α of λ = α / mean|Q|: the weight of the Q term against behaviour cloning.
    #[config(default = 2.5)]
    pub alpha: f64,
    /// The action bound (every qtbench environment's actions lie in [−1, 1]).
    #[config(default = 1.0)]
    pub max_action: f64,
    /// Total gradient steps (CORL: 1M).
    #[config(default = 1_000_000)]
    pub steps: usize,
    /// Delayed-reward data: an episode's end (time limit too) is terminal.
    #[config(default = false)]
    pub delayed_reward: bool,
    #[config(default = 0)]
    pub seed: u64,
}

impl Td3BcConfig {
    /// Every field in its valid range, whichever flag or override set it.
    pub fn validate(&self) -> Result<(), String> {
        at_least("hidden", self.hidden, 1)?;
        at_least("hidden_layers", self.hidden_layers, 1)?;
        at_least("batch_size", self.batch_size, 1)?;
        unit("discount", self.discount)?;
        positive("lr", self.lr)?;
        positive("adam_epsilon", self.adam_epsilon)?;
        polyak("tau", self.tau)?;
        non_negative("policy_noise", self.policy_noise)?;
        non_negative("noise_clip", self.noise_clip)?;
        at_least("policy_freq", self.policy_freq, 1)?;
        non_negative("alpha", self.alpha)?;
        positive("max_action", self.max_action)?;
        at_least("steps", self.steps, 1)
    }

    pub fn actor_config(&self, state_dim: usize, action_dim: usize) -> DeterministicActorConfig {
        DeterministicActorConfig::new(state_dim, action_dim)
            .with_hidden(self.hidden)
            .with_hidden_layers(self.hidden_layers)
            .with_max_action(self.max_action)
    }

    /// CORL's TD3+BC critics: ReLU, PyTorch's default initialisation.
    pub fn critic_config(&self, state_dim: usize, action_dim: usize) -> CriticConfig {
        CriticConfig::new(state_dim, action_dim)
            .with_hidden(self.hidden)
            .with_hidden_layers(self.hidden_layers)
            .with_activation(Activation::Relu)
            .with_orthogonal_init(false)
    }
}

/// What one TD3+BC step measured (CORL's log names where it has them).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct Td3BcMetrics {
    pub step: usize,
    /// MSE(Q1, y) + MSE(Q2, y), as CORL logs it.
    pub critic_loss: f64,
    /// The actor's loss at its last update (CORL logs it only on update steps).
    pub actor_loss: f64,
    /// Whether this step updated the actor and the targets.
    pub actor_updated: bool,
    /// Mean Q1 at the data's actions.
    pub mean_q: f64,
    pub mean_target_q: f64,
    /// At the last actor update: mean Q1(s, π(s)), λ and MSE(π(s), a).
    pub q_policy: f64,
    pub lambda: f64,
    pub bc_mse: f64,
}

/// The actor update's measurements, carried to the steps between updates (and in checkpoints,
/// so a resumed run logs what the uninterrupted one would).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct ActorUpdate {
    pub loss: f64,
    pub q_policy: f64,
    pub lambda: f64,
    pub bc_mse: f64,
}

/// Target actions a′ = clip(μ + clip(ε·σ, −c, c), −max, max) for the target actor's actions μ
/// and standard-normal draws ε (each `[B·A]`), with σ = `policy_noise`·max and
/// c = `noise_clip`·max (CORL scales both by max_action).
pub fn smoothed_target_actions(
    target_actions: &[f32],
    normal_draws: &[f32],
    config: &Td3BcConfig,
) -> Vec<f32> {
    let max = config.max_action as f32;
    let (sigma, clip) = (
        (config.policy_noise * config.max_action) as f32,
        (config.noise_clip * config.max_action) as f32,
    );
    target_actions
        .iter()
        .zip(normal_draws)
        .map(|(mu, eps)| (mu + (eps * sigma).clamp(-clip, clip)).clamp(-max, max))
        .collect()
}

/// The actor's loss −λ·mean Q + MSE(π(s), a) `[1]` with λ = α / mean|Q| detached, and λ.
/// `q` is Q1(s, π(s)) `[B]`, `policy_actions` and `data_actions` `[B, A]`.
pub fn actor_loss(
    q: Tensor<1>,
    policy_actions: Tensor<2>,
    data_actions: Tensor<2>,
    alpha: f64,
) -> (Tensor<1>, f64) {
    let mean_abs = q.clone().abs().mean().detach().into_scalar::<f32>() as f64;
    // mean|Q| = 0 only for a critic that outputs exactly 0 everywhere: no Q term then.
    let lambda = if mean_abs > 0.0 {
        alpha / mean_abs
    } else {
        0.0
    };
    let bc = (policy_actions - data_actions).square().mean();
    (q.mean().mul_scalar(-lambda) + bc, lambda)
}

/// The networks and optimiser state of one TD3+BC run.
pub struct Td3BcTrainer {
    pub config: Td3BcConfig,
    device: Device,
    pub actor: DeterministicActor,
    /// π′ and Q′: Polyak targets, inference-only.
    pub actor_target: DeterministicActor,
    pub critic: TwinCritic,
    pub critic_target: TwinCritic,
    actor_optim: ModuleOptimizer,
    critic_optim: ModuleOptimizer,
    pub step: usize,
    last_actor: ActorUpdate,
    state_dim: usize,
    action_dim: usize,
}

/// Separates TD3+BC's noise stream from any other user of the run's seed.
const TD3_BC_NOISE_STREAM: u64 = 0x7d3b_c5ee_d000;

impl Td3BcTrainer {
    /// Fresh networks on `device` (a plain device; autodiff is added here), seeded by
    /// `config.seed`.
    pub fn new(config: Td3BcConfig, state_dim: usize, action_dim: usize, device: &Device) -> Self {
        let _rng = crate::runtime::device_rng::lock();
        device.seed(config.seed);
        let device = device.clone().autodiff();
        let actor = config.actor_config(state_dim, action_dim).init(&device);
        let critic = config.critic_config(state_dim, action_dim).init(&device);
        crate::runtime::device_rng::initialize_now(&actor);
        crate::runtime::device_rng::initialize_now(&critic);
        let adam = || {
            FusedAdamConfig::new()
                .with_epsilon(config.adam_epsilon as f32)
                .init()
        };
        Self {
            actor_target: actor.valid(),
            critic_target: critic.valid(),
            actor,
            critic,
            actor_optim: adam(),
            critic_optim: adam(),
            config,
            device,
            step: 0,
            last_actor: ActorUpdate::default(),
            state_dim,
            action_dim,
        }
    }

    pub fn dims(&self) -> (usize, usize) {
        (self.state_dim, self.action_dim)
    }

    /// One TD3+BC update on `batch`; its noise is drawn from a generator seeded by (seed,
    /// step), so a resumed run repeats the uninterrupted one.
    pub fn train_step(&mut self, batch: &TransitionBatch) -> Td3BcMetrics {
        let c = self.config.clone();
        let (b, s, a) = (batch.batch, self.state_dim, self.action_dim);
        let device = self.device.clone();
        let plain = device.clone().inner();
        let mut rng = ChaCha8Rng::seed_from_u64(
            c.seed
                .wrapping_mul(0x9e37_79b9_7f4a_7c15)
                .wrapping_add(self.step as u64)
                ^ TD3_BC_NOISE_STREAM,
        );
        let draws: Vec<f32> = (0..b * a).map(|_| rng.sample(StandardNormal)).collect();
        let t2 = |v: &[f32], w: usize, dev: &Device| {
            Tensor::<2>::from_data(TensorData::new(v.to_vec(), [b, w]), dev)
        };
        let t1 = |v: &[f32]| Tensor::<1>::from_data(TensorData::new(v.to_vec(), [b]), &plain);
        let states = t2(&batch.states, s, &device);
        let actions = t2(&batch.actions, a, &device);
        let next_states = t2(&batch.next_states, s, &plain);

        // 1.–2. The smoothed target action and the TD target, off the graph.
        let mu = self
            .actor_target
            .forward(next_states.clone())
            .into_data()
            .try_to_vec::<f32>()
            .expect("f32 actions");
        let next_actions = t2(&smoothed_target_actions(&mu, &draws, &c), a, &plain);
        let target_q = self
            .critic_target
            .min_q(next_states, next_actions)
            .reshape([b]);
        let mean_target_q = target_q.clone().mean().into_scalar::<f32>() as f64;
        let y = t1(&batch.rewards)
            + (t1(&batch.dones).neg().add_scalar(1.0) * target_q).mul_scalar(c.discount);
        let y = Tensor::<1>::from_inner(y);

        // 3. Both critics on the same target.
        let (q1, q2) = self.critic.forward(states.clone(), actions.clone());
        let (q1, q2) = (q1.reshape([b]), q2.reshape([b]));
        let mean_q = q1.clone().detach().mean().into_scalar::<f32>() as f64;
        let critic_loss = (q1 - y.clone()).square().mean() + (q2 - y).square().mean();
        let critic_loss_value = critic_loss.clone().into_scalar::<f32>() as f64;
        let grads = GradientsParams::from_grads(critic_loss.backward(), &self.critic);
        self.critic = self.critic_optim.step(c.lr, self.critic.clone(), grads);

        // 4. The delayed actor and target updates (CORL: `total_it % policy_freq == 0`).
        let actor_updated = (self.step + 1).is_multiple_of(c.policy_freq);
        if actor_updated {
            let policy_actions = self.actor.forward(states.clone());
            let frozen = self.critic.q1.clone().no_grad();
            let q = frozen.forward(states, policy_actions.clone()).reshape([b]);
            let q_policy = q.clone().detach().mean().into_scalar::<f32>() as f64;
            let bc_mse = (policy_actions.clone().detach() - actions.clone())
                .square()
                .mean()
                .into_scalar::<f32>() as f64;
            let (loss, lambda) = actor_loss(q, policy_actions, actions, c.alpha);
            let loss_value = loss.clone().into_scalar::<f32>() as f64;
            let grads = GradientsParams::from_grads(loss.backward(), &self.actor);
            self.actor = self.actor_optim.step(c.lr, self.actor.clone(), grads);
            self.critic_target = soft_update(
                self.critic_target.clone(),
                &self.critic.valid(),
                1.0 - c.tau,
            );
            self.actor_target =
                soft_update(self.actor_target.clone(), &self.actor.valid(), 1.0 - c.tau);
            self.last_actor = ActorUpdate {
                loss: loss_value,
                q_policy,
                lambda,
                bc_mse,
            };
        }
        let last = self.last_actor;
        let metrics = Td3BcMetrics {
            step: self.step,
            critic_loss: critic_loss_value,
            actor_loss: last.loss,
            actor_updated,
            mean_q,
            mean_target_q,
            q_policy: last.q_policy,
            lambda: last.lambda,
            bc_mse: last.bc_mse,
        };
        self.step += 1;
        metrics
    }

    /// Inference copies of the actor and the critics.
    pub fn inference_models(&self) -> (DeterministicActor, TwinCritic) {
        (self.actor.valid(), self.critic.valid())
    }
}

impl CheckpointConfig for Td3BcConfig {
    type Trainer = Td3BcTrainer;
}

/// A checkpoint holds every network and optimiser of the trainer, by field name.
impl Checkpoint for Td3BcTrainer {
    type Config = Td3BcConfig;

    fn fresh(config: &Td3BcConfig, state_dim: usize, action_dim: usize, device: &Device) -> Self {
        Td3BcTrainer::new(config.clone(), state_dim, action_dim, device)
    }

    fn config(&self) -> &Td3BcConfig {
        &self.config
    }

    fn step(&self) -> usize {
        self.step
    }

    fn dims(&self) -> (usize, usize) {
        Td3BcTrainer::dims(self)
    }

    fn save_parts(&self, parts: &Parts) -> Result<(), CheckpointError> {
        parts.save_module("actor", &self.actor)?;
        parts.save_module("actor_target", &self.actor_target)?;
        parts.save_module("critic", &self.critic)?;
        parts.save_module("critic_target", &self.critic_target)?;
        parts.save_optimizer("actor_optim", &self.actor_optim)?;
        parts.save_optimizer("critic_optim", &self.critic_optim)?;
        Ok(())
    }

    fn load_parts(mut self, parts: &Parts, step: usize) -> Result<Self, CheckpointError> {
        self.actor = parts.load_module("actor", self.actor)?;
        self.actor_target = parts.load_module("actor_target", self.actor_target)?;
        self.critic = parts.load_module("critic", self.critic)?;
        self.critic_target = parts.load_module("critic_target", self.critic_target)?;
        self.actor_optim = parts.load_optimizer("actor_optim", &mut self.actor_optim)?;
        self.critic_optim = parts.load_optimizer("critic_optim", &mut self.critic_optim)?;
        self.step = step;
        Ok(self)
    }

    /// The actor update of the last step (TD3+BC updates its actor every few steps).
    fn extra_state(&self) -> serde_json::Map<String, serde_json::Value> {
        let mut state = serde_json::Map::new();
        let last = serde_json::to_value(self.last_actor).expect("serialisable");
        state.insert("last_actor".into(), last);
        state
    }

    fn load_extra_state(&mut self, state: &serde_json::Value) -> Result<(), String> {
        let last =
            serde_json::from_value(state["last_actor"].clone()).map_err(|e| e.to_string())?;
        self.last_actor = last;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params(module: &impl Module) -> Vec<f32> {
        use burn::module::{ModuleVisitor, Param};
        struct Flatten(Vec<f32>);
        impl ModuleVisitor for Flatten {
            fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                self.0
                    .extend(param.val().into_data().try_to_vec::<f32>().unwrap());
            }
        }
        let mut flat = Flatten(Vec::new());
        module.visit(&mut flat);
        flat.0
    }

    fn batch(b: usize, s: usize, a: usize) -> TransitionBatch {
        let f = |n: usize, k: f32| (0..n).map(|i| ((i as f32 + k) * 0.37).sin()).collect();
        TransitionBatch {
            batch: b,
            state_dim: s,
            action_dim: a,
            states: f(b * s, 0.0),
            actions: f(b * a, 1.0),
            rewards: f(b, 2.0),
            next_states: f(b * s, 3.0),
            dones: (0..b).map(|i| (i % 3 == 0) as u8 as f32).collect(),
        }
    }

    #[test]
    fn lambda_is_alpha_over_mean_abs_q_and_takes_no_gradient() {
        let device = Device::default().autodiff();
        let q = Tensor::<1>::from_data(TensorData::new(vec![1.0f32, -3.0], [2]), &device)
            .require_grad();
        let pi = Tensor::<2>::from_data(
            TensorData::new(vec![0.5f32, 0.0, 0.0, -1.0], [2, 2]),
            &device,
        )
        .require_grad();
        let data = Tensor::<2>::from_data(TensorData::new(vec![0.0f32; 4], [2, 2]), &device);
        let (loss, lambda) = actor_loss(q.clone(), pi.clone(), data, 2.5);
        // mean|Q| = 2 → λ = 1.25; −λ·mean Q = −1.25·(−1) = 1.25; MSE = (0.25 + 1)/4 = 0.3125.
        assert!((lambda - 1.25).abs() < 1e-12);
        let value = loss.clone().into_scalar::<f32>() as f64;
        assert!((value - 1.5625).abs() < 1e-6, "{value}");
        let grads = loss.backward();
        // λ detached: ∂/∂Q_i = −λ/B exactly (a λ on the graph would add α·sign(Q_i)·mean Q/…).
        let dq = q
            .grad(&grads)
            .unwrap()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        assert!(dq.iter().all(|g| (g + 0.625).abs() < 1e-6), "{dq:?}");
        // ∂MSE/∂π = 2(π − a)/(B·A).
        let dpi = pi
            .grad(&grads)
            .unwrap()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        let expected = [0.25f32, 0.0, 0.0, -0.5];
        for (g, e) in dpi.iter().zip(expected) {
            assert!((g - e).abs() < 1e-6, "{dpi:?}");
        }
    }

    #[test]
    fn smoothed_target_actions_keep_the_noise_and_the_action_bounds() {
        let config = Td3BcConfig::new();
        // σ 0.2, clip 0.5: draws of 1 → +0.2; 10 → clipped at +0.5; then the action bound.
        let mu = [0.0f32, 0.0, 0.9, -0.9, 0.3];
        let eps = [1.0f32, 10.0, 1.0, -10.0, -2.0];
        let out = smoothed_target_actions(&mu, &eps, &config);
        let expected = [0.2f32, 0.5, 1.0, -1.0, -0.1];
        for (o, e) in out.iter().zip(expected) {
            assert!((o - e).abs() < 1e-6, "{out:?}");
        }
        // Any draw: within the noise clip of μ and within ±max_action.
        let config = config.with_max_action(2.0);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mu: Vec<f32> = (0..2000).map(|_| rng.random_range(-2.0f32..2.0)).collect();
        let eps: Vec<f32> = (0..2000)
            .map(|_| 5.0 * rng.sample::<f32, _>(StandardNormal))
            .collect();
        for (o, m) in smoothed_target_actions(&mu, &eps, &config).iter().zip(&mu) {
            assert!(
                o.abs() <= 2.0 && (o - m).abs() <= 1.0 + 1e-6,
                "{o} from {m}"
            );
        }
    }

    #[test]
    fn the_actor_and_the_targets_move_only_every_policy_freq_steps() {
        let config = Td3BcConfig::new()
            .with_hidden(16)
            .with_policy_freq(3)
            .with_seed(4);
        let mut trainer = Td3BcTrainer::new(config, 4, 2, &Device::default());
        let batch = batch(32, 4, 2);
        let start = (
            params(&trainer.actor),
            params(&trainer.actor_target),
            params(&trainer.critic_target),
        );
        let mut critic = params(&trainer.critic);
        for step in 0..6 {
            let before = (
                params(&trainer.actor),
                params(&trainer.actor_target),
                params(&trainer.critic_target),
            );
            let m = trainer.train_step(&batch);
            assert!(m.critic_loss.is_finite());
            let now = params(&trainer.critic);
            assert_ne!(now, critic, "the critics update every step");
            critic = now;
            let after = (
                params(&trainer.actor),
                params(&trainer.actor_target),
                params(&trainer.critic_target),
            );
            // CORL's total_it is step + 1: updates after the 3rd and 6th critic steps.
            let updates = step % 3 == 2;
            assert_eq!(m.actor_updated, updates, "step {step}");
            assert_eq!(before.0 != after.0, updates, "actor at step {step}");
            assert_eq!(before.1 != after.1, updates, "actor target at step {step}");
            assert_eq!(before.2 != after.2, updates, "critic target at step {step}");
            if updates {
                assert!(m.lambda > 0.0 && m.bc_mse > 0.0, "{m:?}");
            }
        }
        assert_ne!(start.0, params(&trainer.actor));
        // A Polyak step moves the target by τ of the gap: far less than the online network.
        let drift = |x: &[f32], y: &[f32]| x.iter().zip(y).map(|(u, v)| (u - v).abs()).sum::<f32>();
        assert!(
            drift(&start.1, &params(&trainer.actor_target))
                < 0.05 * drift(&start.0, &params(&trainer.actor))
        );
    }

    #[test]
    fn a_field_out_of_range_is_refused_by_name() {
        assert!(Td3BcConfig::new().validate().is_ok());
        let err = Td3BcConfig::new()
            .with_policy_freq(0)
            .validate()
            .unwrap_err();
        assert!(err.contains("policy_freq"), "{err}");
        let err = Td3BcConfig::new()
            .with_alpha(f64::NAN)
            .validate()
            .unwrap_err();
        assert!(err.contains("alpha"), "{err}");
    }
}
