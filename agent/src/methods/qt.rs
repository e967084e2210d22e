//! The QT trainer: Algorithm 1 of "Q-value Regularized Transformer for Offline RL", with DT and
//! BC as the same loop with parts switched off.
//!
//! One call of [`QtTrainer::train_step`] is one iteration of Algorithm 1's loop:
//!
//! 1. sample a mini-batch of K-step windows                                  (`batch`)
//! 2. Q-value learning: â ~ π_θ'(window) with the EMA policy, n-step targets
//!    from min Q'_φ'(s, â), regress Q_φ1 and Q_φ2 on them              (Eq. 4, `critic_step`)
//! 3. policy learning: â_{t..t+K} ~ π_θ(window) (the causal mask gives each
//!    position its own prefix: the auto-regressive loop in one pass),
//!    minimise L_DT − α·Q(s, â), α = η / mean|Q| (detached)            (Eq. 6, `actor_step`)
//! 4. target updates: EMA of θ every few steps, Polyak average of φ        (`update_targets`)

use burn::config::Config;
use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::data::batch_tensors::BatchTensors;
use crate::data::sampler::{SamplerConfig, WindowBatch};
use crate::eval::selection::Selection;
use crate::methods::checkpoint::{Checkpoint, CheckpointConfig, CheckpointError, Parts};
use crate::methods::field_check::{at_least, non_negative, polyak, positive, require, unit};
use crate::methods::method::Method;
use crate::methods::targets::{bellman_targets, TargetKind};
use crate::nets::critic::{CriticConfig, TwinCritic};
use crate::nets::ctp::{Ctp, CtpConfig, CtpOutput};
use crate::ops::dropout::DropoutRng;
use crate::optim::fused_adam::FusedAdamConfig;
use crate::optim::grad_clip::clip_global_norm;
use crate::optim::grad_sum::sum_gradients;
use crate::optim::soft_update::soft_update;
use crate::runtime::device_rng;

/// Every hyper-parameter of QT, DT and BC. Defaults are the paper's; [`QtConfig::cpu_small`]
/// is a preset sized for these CPUs.
#[derive(Config, Debug, PartialEq)]
pub struct QtConfig {
    #[config(default = "Method::Qt")]
    pub method: Method,
    // --- policy (conditional transformer) ---
    #[config(default = 256)]
    pub hidden: usize,
    #[config(default = 4)]
    pub layers: usize,
    #[config(default = 4)]
    pub heads: usize,
    /// Context length K.
    #[config(default = 20)]
    pub context: usize,
    #[config(default = 0.1)]
    pub dropout: f64,
    #[config(default = 1000)]
    pub max_timestep: usize,
    /// Std of GPT-2's N(0, std²) initialisation of the transformer blocks; 0 (the default)
    /// keeps burn's Kaiming-uniform one. The official code's HF GPT-2 uses 0.02; qtbench keeps
    /// burn's because at the CPU budget 0.02 learnt less (the run that showed it:
    /// docs/findings.md#the-transformers-initialisation-is-burns-not-gpt-2s).
    #[config(default = 0.0)]
    pub transformer_init_std: f64,
    // --- critics ---
    #[config(default = 256)]
    pub critic_hidden: usize,
    #[config(default = 3)]
    pub critic_layers: usize,
    // --- optimisation ---
    #[config(default = 256)]
    pub batch_size: usize,
    /// Peak learning rate of both networks (see `warmup_steps` and `lr_decay`).
    #[config(default = 3e-4)]
    pub learning_rate: f64,
    /// The policy's weight decay: coupled L2 in Adam (`torch.optim.Adam(weight_decay=1e-4)`,
    /// the official QT code), or decoupled with `decoupled_weight_decay` (AdamW, DT).
    #[config(default = 1e-4)]
    pub actor_weight_decay: f64,
    /// AdamW's decoupled decay instead of Adam's L2 penalty for the policy.
    #[config(default = false)]
    pub decoupled_weight_decay: bool,
    /// Adam's ε for every optimiser: PyTorch's 1e-8 (burn's own default is 1e-5).
    #[config(default = 1e-8)]
    pub adam_epsilon: f64,
    /// Linear warm-up from lr/`warmup_steps` to lr over the first steps (DT: 10k); 0: none.
    #[config(default = 0)]
    pub warmup_steps: usize,
    /// Cosine decay of the learning rate as the official QT code schedules it:
    /// `CosineAnnealingLR(T_max = max_iters)` stepped once per 1000-step iteration, with
    /// `max_iters` 500, while runs stop after 51 (maze2d) or 101 (gym) iterations, so the rate
    /// ends at 97 % / 90 % of its peak. Off: the rate stays at its peak (DT).
    ///
    /// qtbench first annealed to 0 over the run instead: on hopper-like medium-replay at the
    /// small preset (5k steps, η 3, seed 100) that let the critic's Q at the policy's actions
    /// climb to 540 (still rising; the official trainer on the same data levels off near 290)
    /// and the policy end at 1.3 normalised; the official schedule levels off at 300.
    #[config(default = true)]
    pub lr_decay: bool,
    /// The cosine's period T_max in steps (official: 500 iterations of 1000 steps).
    #[config(default = 500_000)]
    pub lr_decay_period: usize,
    /// The cosine is evaluated at multiples of this many steps (official: once per iteration).
    #[config(default = 1000)]
    pub lr_decay_every: usize,
    /// The policy update runs on this many slices of each batch, each with its own copy of
    /// the policy and autodiff graph, whose gradients are summed into one step: the batch's
    /// gradient up to summation order. Slices run side by side on several threads and are
    /// faster on one too (smaller activations); results do not depend on the thread count.
    #[config(default = 2)]
    pub micro_batches: usize,
    /// Global gradient-norm clip of both networks (paper Table 9: 5–20).
    #[config(default = 9.0)]
    pub grad_norm: f64,
    /// Total gradient steps.
    #[config(default = 50_000)]
    pub steps: usize,
    // --- Q learning ---
    #[config(default = 0.99)]
    pub discount: f32,
    /// Polyak rate τ of the target critics.
    #[config(default = 0.005)]
    pub tau: f64,
    #[config(default = 0.995)]
    pub ema_decay: f64,
    #[config(default = 5)]
    pub ema_every: usize,
    /// Steps before the EMA policy starts following the policy (it stays at its
    /// initialisation until then, as in the official code).
    #[config(default = 1000)]
    pub ema_start: usize,
    /// The EMA policy proposes the bootstrap actions with dropout on. The official code never
    /// puts its EMA model in eval mode, so its target actions carry dropout noise (much as
    /// TD3's target-policy smoothing, a check on over-estimation).
    #[config(default = false)]
    pub target_policy_dropout: bool,
    /// Weight of the next-state prediction loss (MSE from each action token to the next
    /// state in the window). The official QT code adds it to L_DT with weight 1; the paper
    /// does not mention it, so it is off by default.
    #[config(default = 0.0)]
    pub state_loss_weight: f64,
    /// η: weight of the normalised Q term in the actor loss.
    #[config(default = 1.0)]
    pub eta: f64,
    #[config(default = "TargetKind::NStep")]
    pub target: TargetKind,
    /// Train the critics and use the η·Q term (components ablation: "train with Q").
    #[config(default = true)]
    pub train_with_q: bool,
    /// Choose among candidate RTGs by Q at inference ("infer with Q").
    #[config(default = true)]
    pub infer_with_q: bool,
    /// The policy reads returns-to-go (the conditional transformer policy, CTP). Off, it is a
    /// return-free transformer (BC's policy) that QT's critics and Q term can still train: the
    /// components ablation's "BC + n-step Q" (Table 3, experiment 2).
    #[config(default = true)]
    pub condition_on_return: bool,
    // --- returns-to-go ---
    /// Returns-to-go are divided by this before they enter the policy.
    #[config(default = 10.0)]
    pub rtg_scale: f32,
    /// Candidate initial returns-to-go (unscaled); DT uses the first.
    #[config(default = "vec![300.0, 200.0, 150.0, 100.0, 50.0, 20.0]")]
    pub rtg_targets: Vec<f32>,
    #[config(default = "Selection::Argmax")]
    pub selection: Selection,
    /// Reward arrives only at the end: do not decrement the RTG during evaluation.
    #[config(default = false)]
    pub delayed_reward: bool,
    #[config(default = 0)]
    pub seed: u64,
}

impl QtConfig {
    /// Every field in its valid range, whichever flag or override set it.
    pub fn validate(&self) -> Result<(), String> {
        require(
            matches!(self.method, Method::Qt | Method::Dt | Method::Bc),
            "method",
            "one the transformer trains (qt, dt or bc)",
            self.method,
        )?;
        at_least("hidden", self.hidden, 1)?;
        at_least("layers", self.layers, 1)?;
        require(
            self.heads >= 1 && self.hidden.is_multiple_of(self.heads),
            "heads",
            &format!("at least 1 and divide hidden ({})", self.hidden),
            self.heads,
        )?;
        at_least("context", self.context, 2)?;
        at_least("max_timestep", self.max_timestep, 1)?;
        require(
            (0.0..1.0).contains(&self.dropout),
            "dropout",
            "in [0, 1)",
            self.dropout,
        )?;
        non_negative("transformer_init_std", self.transformer_init_std)?;
        at_least("critic_hidden", self.critic_hidden, 1)?;
        at_least("critic_layers", self.critic_layers, 1)?;
        at_least("batch_size", self.batch_size, 1)?;
        require(
            (1..=self.batch_size).contains(&self.micro_batches),
            "micro_batches",
            &format!("between 1 and the batch size ({})", self.batch_size),
            self.micro_batches,
        )?;
        positive("learning_rate", self.learning_rate)?;
        non_negative("actor_weight_decay", self.actor_weight_decay)?;
        positive("adam_epsilon", self.adam_epsilon)?;
        at_least("lr_decay_period", self.lr_decay_period, 1)?;
        at_least("lr_decay_every", self.lr_decay_every, 1)?;
        positive("grad_norm", self.grad_norm)?;
        at_least("steps", self.steps, 1)?;
        unit("discount", self.discount)?;
        polyak("tau", self.tau)?;
        unit("ema_decay", self.ema_decay)?;
        at_least("ema_every", self.ema_every, 1)?;
        non_negative("state_loss_weight", self.state_loss_weight)?;
        non_negative("eta", self.eta)?;
        positive("rtg_scale", self.rtg_scale)?;
        require(
            !self.rtg_targets.is_empty() && self.rtg_targets.iter().all(|t| t.is_finite()),
            "rtg_targets",
            "a non-empty list of finite numbers",
            format!("{:?}", self.rtg_targets),
        )
    }

    /// The paper's defaults with the switches of `method`.
    pub fn for_method(method: Method) -> Self {
        Self::new().with_method(method).normalized()
    }

    /// Makes the switches consistent with the method: DT and BC train no critic, use no Q
    /// and a single RTG target; BC's policy reads no returns. A return-free policy proposes
    /// the same action for every RTG candidate, so it keeps one.
    pub fn normalized(mut self) -> Self {
        if self.method != Method::Qt {
            self.train_with_q = false;
            self.infer_with_q = false;
            self.eta = 0.0;
            self.rtg_targets.truncate(1);
        }
        if self.method == Method::Bc {
            self.condition_on_return = false;
        }
        if !self.condition_on_return {
            self.rtg_targets.truncate(1);
        }
        self
    }

    /// A CPU-sized preset: d 64, 2 layers, 1 head, K 10, batch 64 (config B of the speed
    /// benchmark), critics as wide as the policy (as the official code sets them).
    pub fn cpu_small(method: Method) -> Self {
        Self::new()
            .with_method(method)
            .with_hidden(64)
            .with_layers(2)
            .with_heads(1)
            .with_context(10)
            .with_critic_hidden(64)
            .with_batch_size(64)
            .normalized()
    }

    /// The windows this configuration trains on: its K, RTG scale and timestep table, and in
    /// delayed-reward data every episode end (time limit too) as the end of the reward.
    pub fn sampler_config(&self) -> SamplerConfig {
        SamplerConfig {
            context: self.context,
            rtg_scale: self.rtg_scale,
            max_timestep: self.max_timestep,
            timeouts_are_terminal: self.delayed_reward,
        }
    }

    /// Whether the critics are trained at all.
    pub fn uses_critic(&self) -> bool {
        self.train_with_q || self.infer_with_q
    }

    pub fn policy_config(&self, state_dim: usize, action_dim: usize) -> CtpConfig {
        CtpConfig::new(state_dim, action_dim)
            .with_hidden(self.hidden)
            .with_layers(self.layers)
            .with_heads(self.heads)
            .with_context(self.context)
            .with_dropout(self.dropout)
            .with_max_timestep(self.max_timestep)
            .with_condition_on_return(self.condition_on_return)
            .with_predict_next_state(self.state_loss_weight > 0.0)
            .with_init_std(self.transformer_init_std)
    }

    pub fn critic_config(&self, state_dim: usize, action_dim: usize) -> CriticConfig {
        CriticConfig::new(state_dim, action_dim)
            .with_hidden(self.critic_hidden)
            .with_hidden_layers(self.critic_layers)
    }

    /// Learning rate at `step`: linear warm-up (DT's `min((step + 1) / warmup, 1)`), then,
    /// with `lr_decay`, the official cosine `½(1 + cos(π·t/T))` at t = `step` rounded down to
    /// a multiple of `lr_decay_every` and T = `lr_decay_period` (0 from T on).
    pub fn learning_rate_at(&self, step: usize) -> f64 {
        let warmup = if self.warmup_steps > 0 {
            ((step + 1) as f64 / self.warmup_steps as f64).min(1.0)
        } else {
            1.0
        };
        let decay = if self.lr_decay {
            let every = self.lr_decay_every.max(1);
            let t = (step / every * every) as f64;
            let progress = (t / self.lr_decay_period.max(1) as f64).min(1.0);
            0.5 * (1.0 + (std::f64::consts::PI * progress).cos())
        } else {
            1.0
        };
        self.learning_rate * warmup * decay
    }

    /// The Decision Transformer paper's optimisation (kzl/decision-transformer, which trains
    /// its BC baseline the same way): AdamW lr 1e-4, weight decay 1e-4, gradient-norm clip
    /// 0.25, a linear warm-up then a constant rate. The warm-up is DT's 10k steps of its 100k,
    /// kept at that tenth of the run when the run is shorter. QT keeps its own settings.
    pub fn with_baseline_optimisation(self) -> Self {
        if self.method == Method::Qt {
            return self;
        }
        let warmup = DT_WARMUP_STEPS.min(self.steps * DT_WARMUP_STEPS / DT_TRAINING_STEPS);
        self.with_learning_rate(1e-4)
            .with_actor_weight_decay(1e-4)
            .with_decoupled_weight_decay(true)
            .with_grad_norm(0.25)
            .with_warmup_steps(warmup.max(1))
            .with_lr_decay(false)
    }

    /// The per-device choices of one config: micro-batches pay off on host threads only, so
    /// on an accelerator the batch runs whole.
    pub fn placed_on_host(self, host: bool) -> Self {
        if host {
            self
        } else {
            self.with_micro_batches(1)
        }
    }
}

/// Decision Transformer's warm-up and run length (10 iterations of 10k steps).
const DT_WARMUP_STEPS: usize = 10_000;
const DT_TRAINING_STEPS: usize = 100_000;

/// What one training step measured.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct StepMetrics {
    pub step: usize,
    pub actor_loss: f64,
    pub bc_loss: f64,
    /// Next-state prediction MSE (0 when `state_loss_weight` is 0).
    pub state_loss: f64,
    pub q_loss: f64,
    pub critic_loss: f64,
    /// Mean Q1 of the policy's actions on the batch.
    pub mean_q: f64,
    pub actor_grad_norm: f64,
    pub critic_grad_norm: f64,
}

/// The floor of α's denominator mean|Q_j|: a critic that outputs zeros would otherwise
/// divide by zero. α = η / mean|Q_j| is TD3+BC's normalisation, detached by construction
/// (`actor_step` computes it as a number, outside the graph).
const Q_SCALE_FLOOR: f32 = 1e-6;

/// −Σ Q_i / (valid · scale): the Q term from a sum of Q_i over valid positions, the number
/// of valid positions and the detached mean|Q_j| (all three over the whole batch when a slice
/// of it supplies the sum).
fn q_term(q_sum: Tensor<1>, valid: Tensor<1>, scale: Tensor<1>) -> Tensor<1> {
    -(q_sum / (valid * scale))
}

/// MSE of next-state predictions `[B, K, S]` (position t predicts s_{t+1}) against the
/// window's own states, over the positions t < K−1 where both t and t+1 are real steps.
pub fn next_state_loss(predicted: Tensor<3>, states: Tensor<3>, mask: Tensor<2>) -> Tensor<1> {
    let pairs = next_state_pairs(mask.clone()).sum().clamp_min(1.0);
    next_state_error_sum(predicted, states, mask) / pairs
}

/// 1 at the positions t < K−1 where both t and t+1 are real steps `[B, K−1]`.
fn next_state_pairs(mask: Tensor<2>) -> Tensor<2> {
    let k = mask.dims()[1];
    mask.clone().narrow(1, 0, k - 1) * mask.narrow(1, 1, k - 1)
}

/// The next-state squared errors (mean over state dimensions) summed over those pairs.
fn next_state_error_sum(predicted: Tensor<3>, states: Tensor<3>, mask: Tensor<2>) -> Tensor<1> {
    let [b, k, _] = states.dims();
    let error = (predicted.narrow(1, 0, k - 1) - states.narrow(1, 1, k - 1))
        .square()
        .mean_dim(2)
        .reshape([b, k - 1]);
    (error * next_state_pairs(mask)).sum()
}

/// Regresses both critics on the window's Bellman targets, bootstrapped from `bootstrap`
/// (see [`bootstrap_values`]); returns loss and grad norm.
fn critic_step(
    critic: &mut TwinCritic,
    optim: &mut ModuleOptimizer,
    config: &QtConfig,
    online: &BatchTensors,
    plain: &BatchTensors,
    bootstrap: Tensor<2>,
    lr: f64,
) -> (f64, f64) {
    let [b, k, s] = plain.states.dims();
    let a = plain.actions.dims()[2];
    let (targets, weights) = bellman_targets(
        config.target,
        config.discount,
        plain.rewards.clone(),
        plain.dones.clone(),
        plain.mask.clone(),
        bootstrap,
    );
    let targets = Tensor::<2>::from_inner(targets);
    let weights = Tensor::<2>::from_inner(weights);
    let count = weights.clone().sum().clamp_min(1.0);

    let (q1, q2) = critic.forward(
        online.states.clone().reshape([b * k, s]),
        online.actions.clone().reshape([b * k, a]),
    );
    let se = |q: Tensor<2>| (q.reshape([b, k]) - targets.clone()).square() * weights.clone();
    let loss = (se(q1) + se(q2)).sum() / count;
    let loss_value = loss.clone().into_scalar::<f32>() as f64;
    let mut grads = GradientsParams::from_grads(loss.backward(), &*critic);
    let norm = clip_global_norm(&*critic, &mut grads, config.grad_norm);
    *critic = optim.step(lr, critic.clone(), grads);
    (loss_value, norm)
}

/// min Q'(s_t, â_t) at every position `[B, K]`, â ~ π_θ'(window): what the n-step targets
/// bootstrap from. Inference-only networks on inference-only tensors; with `dropout` the EMA
/// policy proposes its actions with dropout on, as the official code's never-`eval()`ed EMA
/// model does.
fn bootstrap_values(
    ema_policy: &Ctp,
    critic_target: &TwinCritic,
    plain: &BatchTensors,
    dropout: Option<&mut DropoutRng>,
) -> Tensor<2> {
    let [b, k, s] = plain.states.dims();
    let next_actions = plain.forward_with(ema_policy, dropout).actions;
    let a = next_actions.dims()[2];
    critic_target
        .min_q(
            plain.states.clone().reshape([b * k, s]),
            next_actions.reshape([b * k, a]),
        )
        .reshape([b, k])
}

/// Separates the target policy's dropout masks from the online policy's in the same step.
const TARGET_POLICY_DROPOUT_STREAM: u64 = 0x7a26_e7d0_0b5e_c4f1;

/// One slice of a training batch for the policy update, with its own copy of the policy
/// (forked: the slices' autodiff graphs share nothing and can run side by side).
struct ActorSlice {
    windows: BatchTensors,
    policy: Ctp,
    dropout: DropoutRng,
}

/// A slice's share of the actor loss before the whole-batch normaliser of the Q term is known.
struct ActorPart {
    policy: Ctp,
    bc: Tensor<1>,
    state: Option<Tensor<1>>,
    /// (Σ Q_i, Σ |Q_j| detached) over the slice's valid positions.
    q: Option<(Tensor<1>, Tensor<1>)>,
}

/// The networks and optimiser state of one training run.
pub struct QtTrainer {
    pub config: QtConfig,
    /// Autodiff device the online networks train on.
    device: Device,
    pub policy: Ctp,
    /// π_θ': EMA of the policy, inference-only.
    pub ema_policy: Ctp,
    pub critic: TwinCritic,
    /// Q_φ': Polyak targets, inference-only.
    pub critic_target: TwinCritic,
    actor_optim: ModuleOptimizer,
    critic_optim: ModuleOptimizer,
    pub step: usize,
    state_dim: usize,
    action_dim: usize,
}

/// The policy's optimiser: Adam with coupled L2 decay (official QT) or AdamW (DT).
fn actor_optimizer(config: &QtConfig) -> ModuleOptimizer {
    FusedAdamConfig::new()
        .with_epsilon(config.adam_epsilon as f32)
        .with_weight_decay(config.actor_weight_decay as f32)
        .with_decoupled(config.decoupled_weight_decay)
        .init()
}

impl QtTrainer {
    /// Fresh networks on `device` (a plain device; autodiff is added here), seeded by
    /// `config.seed`.
    pub fn new(config: QtConfig, state_dim: usize, action_dim: usize, device: &Device) -> Self {
        let _rng = device_rng::lock();
        device.seed(config.seed);
        let device = device.clone().autodiff();
        let policy = config.policy_config(state_dim, action_dim).init(&device);
        let critic = config.critic_config(state_dim, action_dim).init(&device);
        device_rng::initialize_now(&policy);
        device_rng::initialize_now(&critic);
        Self {
            ema_policy: policy.valid(),
            critic_target: critic.valid(),
            policy,
            critic,
            actor_optim: actor_optimizer(&config),
            critic_optim: FusedAdamConfig::new()
                .with_epsilon(config.adam_epsilon as f32)
                .init(),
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

    /// One iteration of Algorithm 1 on `batch`.
    pub fn train_step(&mut self, batch: &WindowBatch) -> StepMetrics {
        let step = self.step;
        // Dropout and the critic choice are reseeded per step, so a resumed run repeats the
        // uninterrupted one.
        let step_seed = self.config.seed ^ (step as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15);
        let mut rng = ChaCha8Rng::seed_from_u64(self.config.seed.wrapping_add(step as u64));
        let lr = self.config.learning_rate_at(step);
        let device = self.device.clone();
        let mut metrics = StepMetrics {
            step,
            ..StepMetrics::default()
        };

        // The policy learns on `micro_batches` slices of the batch, each with its own copy of
        // the policy and so its own autodiff graph (see `QtConfig::micro_batches`).
        let mut slices: Vec<ActorSlice> = batch
            .split(self.config.micro_batches)
            .iter()
            .enumerate()
            .map(|(i, slice)| ActorSlice {
                windows: BatchTensors::new(slice, &device),
                policy: self.policy.clone().fork(&device),
                dropout: DropoutRng::seed_from_u64(
                    step_seed ^ (i as u64).wrapping_mul(0xd1b5_4a32_d192_ed03),
                ),
            })
            .collect();

        // Q-value function learning (Eq. 4) needs nothing of the online policy, and the
        // policy's forward passes for Eq. 6 nothing of the critics: they run side by side.
        // The actor loss then reads the updated critics, as in Algorithm 1.
        let plain = self
            .config
            .uses_critic()
            .then(|| BatchTensors::new(batch, &device.clone().inner()));
        let Self {
            config,
            ema_policy,
            critic,
            critic_target,
            critic_optim,
            ..
        } = self;
        let (critic_metrics, outputs) = rayon::join(
            || {
                plain.as_ref().map(|plain| {
                    let online = BatchTensors::new(batch, &device);
                    let mut dropout = config.target_policy_dropout.then(|| {
                        DropoutRng::seed_from_u64(step_seed ^ TARGET_POLICY_DROPOUT_STREAM)
                    });
                    let bootstrap =
                        bootstrap_values(ema_policy, critic_target, plain, dropout.as_mut());
                    critic_step(critic, critic_optim, config, &online, plain, bootstrap, lr)
                })
            },
            || {
                slices
                    .par_iter_mut()
                    .map(|slice| {
                        slice
                            .windows
                            .forward_with(&slice.policy, Some(&mut slice.dropout))
                    })
                    .collect::<Vec<_>>()
            },
        );
        if let Some((loss, norm)) = critic_metrics {
            metrics.critic_loss = loss;
            metrics.critic_grad_norm = norm;
        }

        // Policy learning (Eq. 6).
        let (bc, state, q, norm) =
            self.actor_step(batch, slices, outputs, lr, rng.random_bool(0.5));
        metrics.bc_loss = bc;
        metrics.state_loss = state;
        metrics.mean_q = q.0;
        metrics.q_loss = q.1;
        metrics.actor_loss = bc + self.config.state_loss_weight * state + self.config.eta * q.1;
        metrics.actor_grad_norm = norm;

        self.update_targets();
        self.step += 1;
        metrics
    }

    /// L_DT (+ λ·L_state) − α·Q with α = η / mean|Q_j| (detached) and (i, j) a random order
    /// of the critics, from the policy's `outputs` on the `slices` of `batch` (with dropout).
    /// Every mean is over the whole batch, so the slices' losses sum to the batch's and their
    /// gradients to its gradient. Returns (L_DT, L_state, (mean Q_i, Q term), grad norm).
    fn actor_step(
        &mut self,
        batch: &WindowBatch,
        slices: Vec<ActorSlice>,
        outputs: Vec<CtpOutput>,
        lr: f64,
        swap: bool,
    ) -> (f64, f64, (f64, f64), f64) {
        let device = self.device.clone();
        let scalar = |v: f32| Tensor::<1>::from_data(TensorData::new(vec![v], [1]), &device);
        let valid_count = batch.mask.iter().sum::<f32>().max(1.0);
        let valid = scalar(valid_count);
        // The number of (t, t+1) pairs of real steps, the next-state loss's denominator.
        let pairs: f32 = batch
            .mask
            .chunks(batch.context)
            .flat_map(|window| window.windows(2).map(|w| w[0] * w[1]))
            .sum();
        let pairs = scalar(pairs.max(1.0));
        let with_q = self.config.train_with_q && self.config.eta > 0.0;
        let (critic, state_weight) = (&self.critic, self.config.state_loss_weight);

        // Each slice's share of L_DT and L_state, and its sums of Q_i and |Q_j|.
        let parts: Vec<ActorPart> = slices
            .into_par_iter()
            .zip(outputs)
            .map(|(slice, output)| {
                let w = &slice.windows;
                let [b, k, s] = w.states.dims();
                let predicted = output.actions;
                let a = predicted.dims()[2];
                let per_step = (predicted.clone() - w.actions.clone())
                    .square()
                    .mean_dim(2)
                    .reshape([b, k]);
                let bc = (per_step * w.mask.clone()).sum() / valid.clone();
                let state = output.next_states.map(|next| {
                    next_state_error_sum(next, w.states.clone(), w.mask.clone()) / pairs.clone()
                });
                let q = with_q.then(|| {
                    let (q1, q2) = critic.clone().fork(&device).forward(
                        w.states.clone().reshape([b * k, s]),
                        predicted.reshape([b * k, a]),
                    );
                    let (qi, qj) = if swap { (q2, q1) } else { (q1, q2) };
                    let mask = w.mask.clone().reshape([b * k, 1]);
                    let abs_qj = (qj.abs() * mask.clone()).sum().detach();
                    ((qi * mask).sum(), abs_qj)
                });
                ActorPart {
                    policy: slice.policy,
                    bc,
                    state,
                    q,
                }
            })
            .collect();

        // α's detached denominator: mean|Q_j| over the whole batch.
        let scale = with_q.then(|| {
            let abs_sum = parts
                .iter()
                .filter_map(|p| p.q.as_ref().map(|q| q.1.clone().into_scalar::<f32>()))
                .sum::<f32>();
            (abs_sum / valid_count).max(Q_SCALE_FLOOR)
        });
        let value = |t: &Tensor<1>| t.clone().into_scalar::<f32>() as f64;
        let mut totals = (0.0, 0.0, 0.0);
        let mut losses = Vec::with_capacity(parts.len());
        for part in parts {
            totals.0 += value(&part.bc);
            let mut loss = part.bc;
            if let Some(state) = part.state {
                totals.1 += value(&state);
                loss = loss + state.mul_scalar(state_weight);
            }
            if let (Some((q_sum, _)), Some(scale)) = (part.q, scale) {
                totals.2 += value(&q_sum);
                let term = q_term(q_sum, valid.clone(), scalar(scale));
                loss = loss + term.mul_scalar(self.config.eta);
            }
            losses.push((part.policy, loss));
        }
        let grads: Vec<GradientsParams> = losses
            .into_par_iter()
            .map(|(policy, loss)| GradientsParams::from_grads(loss.backward(), &policy))
            .collect();
        let mut grads = sum_gradients(&self.policy, grads);
        let norm = clip_global_norm(&self.policy, &mut grads, self.config.grad_norm);
        self.policy = self.actor_optim.step(lr, self.policy.clone(), grads);

        let q_values = match scale {
            Some(scale) => {
                let mean_qi = totals.2 / valid_count as f64;
                (mean_qi, -mean_qi / scale as f64)
            }
            None => (0.0, 0.0),
        };
        (totals.0, totals.1, q_values, norm)
    }

    /// EMA of the policy every `ema_every` steps from `ema_start`; Polyak for the critics.
    fn update_targets(&mut self) {
        let c = &self.config;
        if self.step >= c.ema_start && self.step.is_multiple_of(c.ema_every) {
            self.ema_policy =
                soft_update(self.ema_policy.clone(), &self.policy.valid(), c.ema_decay);
        }
        if self.config.uses_critic() {
            self.critic_target = soft_update(
                self.critic_target.clone(),
                &self.critic.valid(),
                1.0 - c.tau,
            );
        }
    }

    /// Inference copies of the policy and (when trained) the target critics, for evaluation.
    pub fn inference_models(&self) -> (Ctp, Option<TwinCritic>) {
        (
            self.policy.valid(),
            self.config
                .uses_critic()
                .then(|| self.critic_target.clone()),
        )
    }
}

impl CheckpointConfig for QtConfig {
    type Trainer = QtTrainer;
}

/// A checkpoint holds every network and optimiser of the trainer, by field name.
impl Checkpoint for QtTrainer {
    type Config = QtConfig;

    fn fresh(config: &QtConfig, state_dim: usize, action_dim: usize, device: &Device) -> Self {
        QtTrainer::new(config.clone(), state_dim, action_dim, device)
    }

    fn config(&self) -> &QtConfig {
        &self.config
    }

    fn step(&self) -> usize {
        self.step
    }

    fn dims(&self) -> (usize, usize) {
        QtTrainer::dims(self)
    }

    fn save_parts(&self, parts: &Parts) -> Result<(), CheckpointError> {
        parts.save_module("policy", &self.policy)?;
        parts.save_module("ema_policy", &self.ema_policy)?;
        parts.save_module("critic", &self.critic)?;
        parts.save_module("critic_target", &self.critic_target)?;
        parts.save_optimizer("actor_optim", &self.actor_optim)?;
        parts.save_optimizer("critic_optim", &self.critic_optim)?;
        Ok(())
    }

    fn load_parts(mut self, parts: &Parts, step: usize) -> Result<Self, CheckpointError> {
        self.policy = parts.load_module("policy", self.policy)?;
        self.ema_policy = parts.load_module("ema_policy", self.ema_policy)?;
        self.critic = parts.load_module("critic", self.critic)?;
        self.critic_target = parts.load_module("critic_target", self.critic_target)?;
        self.actor_optim = parts.load_optimizer("actor_optim", &mut self.actor_optim)?;
        self.critic_optim = parts.load_optimizer("critic_optim", &mut self.critic_optim)?;
        self.step = step;
        Ok(self)
    }
}
