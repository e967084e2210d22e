//! Conservative Q-learning (Kumar et al. 2020) as CORL's `algorithms/offline/cql.py` runs it:
//! SAC with twin critics, automatic entropy tuning and the conservative penalty.
//!
//! One call of [`CqlTrainer::train_step`] is one `ContinuousCQL.train` of CORL, every loss
//! computed from the parameters before any update, then the updates in CORL's order:
//!
//! 1. ã, log π(ã|s) ~ π(s); α-loss −log α·(log π + H̄), H̄ = −|A|             (`entropy`)
//! 2. policy loss α·log π − min Q(s, ã)                                          (`policy`)
//! 3. TD target r + γ(1 − d)·min Q′(s′, a′), a′ ~ π(s′)                       (`critic`)
//! 4. conservative penalty: logsumexp over 10 uniform, 10 π(s) and 10 π(s′) actions at s,
//!    each less its log-density (importance sampling), minus Q(s, a_data); weighted by
//!    `cql_alpha`, or by a Lagrange multiplier α′ that holds the gap at `target_action_gap`
//! 5. Adam steps of α, π, Q (and α′); Polyak Q′ ← (1 − τ)Q′ + τQ

use crate::methods::checkpoint::{Checkpoint, CheckpointConfig, CheckpointError, Parts};
use crate::methods::field_check::{at_least, non_negative, polyak, positive, require, unit};
use crate::optim::fused_adam::FusedAdamConfig;
use burn::config::Config;
use burn::module::{Module, Param};
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::data::transitions::TransitionBatch;
use crate::nets::critic::{Activation, CriticConfig, QNetwork, TwinCritic};
use crate::nets::tanh_gaussian::{TanhGaussianActor, TanhGaussianConfig};
use crate::optim::grad_sum::sum_gradients;
use crate::optim::soft_update::soft_update;
use crate::runtime::threads::SidePools;

/// Every hyper-parameter of CQL. Defaults are CORL's `TrainConfig` (its locomotion configs);
/// [`CqlConfig::for_maze2d`] gives its maze2d ones.
#[derive(Config, Debug, PartialEq)]
pub struct CqlConfig {
    /// Hidden width of the actor and both critics (CORL: 256).
    #[config(default = 256)]
    pub hidden: usize,
    /// Hidden layers of each critic (`q_n_hidden_layers`); the actor has 3.
    #[config(default = 3)]
    pub critic_layers: usize,
    #[config(default = 3)]
    pub actor_layers: usize,
    #[config(default = 256)]
    pub batch_size: usize,
    #[config(default = 0.99)]
    pub discount: f64,
    /// Learning rate of the actor and of the entropy temperature.
    #[config(default = 3e-5)]
    pub policy_lr: f64,
    /// Learning rate of the critics and of the Lagrange multiplier.
    #[config(default = 3e-4)]
    pub qf_lr: f64,
    /// Adam's ε (PyTorch's default).
    #[config(default = 1e-8)]
    pub adam_epsilon: f64,
    /// Polyak rate τ of the target critics (`soft_target_update_rate`).
    #[config(default = 0.005)]
    pub tau: f64,
    /// Learn α towards the target entropy −|A|; otherwise α = `alpha_multiplier`.
    #[config(default = true)]
    pub automatic_entropy_tuning: bool,
    #[config(default = 1.0)]
    pub alpha_multiplier: f64,
    /// Subtract α·log π(a′|s′) from the bootstrap value.
    #[config(default = false)]
    pub backup_entropy: bool,
    /// Sampled actions per state for each of the penalty's three proposals.
    #[config(default = 10)]
    pub n_actions: usize,
    /// Subtract each sampled action's log-density inside the logsumexp.
    #[config(default = true)]
    pub importance_sample: bool,
    /// Temperature of the logsumexp.
    #[config(default = 1.0)]
    pub temperature: f64,
    /// Weight of the conservative penalty (`cql_alpha`).
    #[config(default = 10.0)]
    pub cql_alpha: f64,
    /// Tune the penalty's weight α′ so the gap stays at `target_action_gap` (`cql_lagrange`).
    #[config(default = false)]
    pub lagrange: bool,
    #[config(default = -1.0)]
    pub target_action_gap: f64,
    /// CORL's orthogonal initialisation of the critics.
    #[config(default = true)]
    pub orthogonal_init: bool,
    /// Total gradient steps (CORL: 1M).
    #[config(default = 1_000_000)]
    pub steps: usize,
    /// Delayed-reward data: an episode's end (time limit too) is terminal.
    #[config(default = false)]
    pub delayed_reward: bool,
    #[config(default = 0)]
    pub seed: u64,
}

impl CqlConfig {
    /// Every field in its valid range, whichever flag or override set it.
    pub fn validate(&self) -> Result<(), String> {
        at_least("hidden", self.hidden, 1)?;
        at_least("critic_layers", self.critic_layers, 1)?;
        at_least("actor_layers", self.actor_layers, 1)?;
        at_least("batch_size", self.batch_size, 1)?;
        unit("discount", self.discount)?;
        positive("policy_lr", self.policy_lr)?;
        positive("qf_lr", self.qf_lr)?;
        positive("adam_epsilon", self.adam_epsilon)?;
        polyak("tau", self.tau)?;
        non_negative("alpha_multiplier", self.alpha_multiplier)?;
        at_least("n_actions", self.n_actions, 1)?;
        positive("temperature", self.temperature)?;
        non_negative("cql_alpha", self.cql_alpha)?;
        require(
            self.target_action_gap.is_finite(),
            "target_action_gap",
            "finite",
            self.target_action_gap,
        )?;
        at_least("steps", self.steps, 1)
    }

    /// CORL's `configs/offline/cql/maze2d/*.yaml`: the Lagrange version, α 10, gap 5.
    pub fn for_maze2d() -> Self {
        Self::new().with_lagrange(true).with_target_action_gap(5.0)
    }

    pub fn actor_config(&self, state_dim: usize, action_dim: usize) -> TanhGaussianConfig {
        TanhGaussianConfig::new(state_dim, action_dim)
            .with_hidden(self.hidden)
            .with_hidden_layers(self.actor_layers)
    }

    pub fn critic_config(&self, state_dim: usize, action_dim: usize) -> CriticConfig {
        CriticConfig::new(state_dim, action_dim)
            .with_hidden(self.hidden)
            .with_hidden_layers(self.critic_layers)
            .with_activation(Activation::Relu)
            .with_orthogonal_init(self.orthogonal_init)
    }
}

/// A learnt scalar (log α, log α′).
#[derive(Module, Debug)]
pub struct LogScalar {
    pub value: Param<Tensor<1>>,
}

impl LogScalar {
    pub fn new(value: f64, device: &Device) -> Self {
        Self {
            value: Param::from_tensor(Tensor::from_data(
                TensorData::new(vec![value as f32], [1]),
                device,
            )),
        }
    }

    pub fn get(&self) -> f64 {
        self.value.val().into_scalar::<f32>() as f64
    }
}

/// What one CQL step measured (CORL's log names where it has them).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct CqlMetrics {
    pub step: usize,
    pub policy_loss: f64,
    pub log_pi: f64,
    pub alpha: f64,
    pub alpha_loss: f64,
    pub qf1_loss: f64,
    pub qf2_loss: f64,
    /// Mean Q1 at the data actions.
    pub average_qf1: f64,
    pub average_target_q: f64,
    /// The conservative gap E[logsumexp − Q(s, a_data)] of Q1.
    pub cql_qf1_diff: f64,
    #[serde(default)]
    pub cql_qf2_diff: f64,
    /// Mean Q1 at the penalty's uniform random actions.
    pub cql_q1_rand: f64,
    /// Mean Q1(s, a) at a ~ π(s): what the policy's own actions are worth now.
    #[serde(default)]
    pub cql_q1_current_actions: f64,
    /// Mean Q1(s, a′) at a′ ~ π(s′), evaluated at s as CORL's penalty does.
    #[serde(default)]
    pub cql_q1_next_actions: f64,
    /// The penalty's weight multiplier α′ (0 without the Lagrange version).
    pub alpha_prime: f64,
}

/// The values the penalty's logsumexp runs over `[B, M]`: Q at the uniform, π(s) and π(s′)
/// actions, each less its log-density with importance sampling (uniform on [−1, 1]^A:
/// ln 0.5^A), or those and Q at the data action without.
///
/// Each `q_*`/`log_*` is `[B, n]`, `q_data` `[B]`.
#[allow(clippy::too_many_arguments)]
pub fn penalty_candidates(
    q_random: Tensor<2>,
    q_current: Tensor<2>,
    log_pi_current: Tensor<2>,
    q_next: Tensor<2>,
    log_pi_next: Tensor<2>,
    q_data: Tensor<1>,
    action_dim: usize,
    importance_sample: bool,
) -> Tensor<2> {
    if importance_sample {
        let random_density = action_dim as f64 * 0.5f64.ln();
        Tensor::cat(
            vec![
                q_random.sub_scalar(random_density),
                q_next - log_pi_next,
                q_current - log_pi_current,
            ],
            1,
        )
    } else {
        let b = q_data.dims()[0];
        Tensor::cat(vec![q_random, q_data.reshape([b, 1]), q_next, q_current], 1)
    }
}

/// The conservative gap mean_b(T·logsumexp_m(x_bm / T) − Q(s_b, a_b)) `[1]`.
pub fn conservative_gap(candidates: Tensor<2>, q_data: Tensor<1>, temperature: f64) -> Tensor<1> {
    let b = q_data.dims()[0];
    let scaled = candidates.div_scalar(temperature);
    // The shift is a constant: logsumexp's gradient is the softmax either way.
    let max = scaled.clone().max_dim(1).detach();
    let lse = ((scaled - max.clone()).exp().sum_dim(1).log() + max).mul_scalar(temperature);
    (lse.reshape([b]) - q_data).mean()
}

/// The networks and optimiser state of one CQL run.
pub struct CqlTrainer {
    pub config: CqlConfig,
    device: Device,
    pub actor: TanhGaussianActor,
    pub critic: TwinCritic,
    /// Q′: Polyak targets, inference-only.
    pub critic_target: TwinCritic,
    pub log_alpha: LogScalar,
    pub log_alpha_prime: LogScalar,
    actor_optim: ModuleOptimizer,
    critic_optim: ModuleOptimizer,
    alpha_optim: ModuleOptimizer,
    alpha_prime_optim: ModuleOptimizer,
    pub step: usize,
    state_dim: usize,
    action_dim: usize,
    /// Where the two critics' branches of a step run side by side.
    side_pools: SidePools,
}

/// Separates CQL's noise streams from any other user of the run's seed.
const CQL_NOISE_STREAM: u64 = 0xc9_1a7e_5eed;

impl CqlTrainer {
    /// Fresh networks on `device` (a plain device; autodiff is added here), seeded by
    /// `config.seed`.
    pub fn new(config: CqlConfig, state_dim: usize, action_dim: usize, device: &Device) -> Self {
        let _rng = crate::runtime::device_rng::lock();
        device.seed(config.seed);
        let device = device.clone().autodiff();
        let actor = config.actor_config(state_dim, action_dim).init(&device);
        let critic = config.critic_config(state_dim, action_dim).init(&device);
        // Every draw under the lock: another trainer in the process (tests run side by side)
        // must not interleave its own. Critics first, then the actor: the order a lone
        // process drew them in before (the critics at their target copy, the actor at its
        // first use).
        crate::runtime::device_rng::initialize_now(&critic);
        crate::runtime::device_rng::initialize_now(&actor);
        let adam = || {
            FusedAdamConfig::new()
                .with_epsilon(config.adam_epsilon as f32)
                .init()
        };
        Self {
            critic_target: critic.valid(),
            actor,
            critic,
            log_alpha: LogScalar::new(0.0, &device),
            log_alpha_prime: LogScalar::new(1.0, &device),
            actor_optim: adam(),
            critic_optim: adam(),
            alpha_optim: adam(),
            alpha_prime_optim: adam(),
            config,
            side_pools: SidePools::for_device(&device),
            device,
            step: 0,
            state_dim,
            action_dim,
        }
    }

    pub fn dims(&self) -> (usize, usize) {
        (self.state_dim, self.action_dim)
    }

    /// The target entropy H̄ = −|A| (SAC's heuristic, as CORL).
    pub fn target_entropy(&self) -> f64 {
        -(self.action_dim as f64)
    }

    /// One CQL update on `batch`; its noise is drawn from a generator seeded by (seed, step),
    /// so a resumed run repeats the uninterrupted one.
    pub fn train_step(&mut self, batch: &TransitionBatch) -> CqlMetrics {
        let c = self.config.clone();
        let (b, s, a, n) = (batch.batch, self.state_dim, self.action_dim, c.n_actions);
        let device = self.device.clone();
        let plain_device = device.clone().inner();
        let mut rng = ChaCha8Rng::seed_from_u64(
            c.seed
                .wrapping_mul(0x9e37_79b9_7f4a_7c15)
                .wrapping_add(self.step as u64)
                ^ CQL_NOISE_STREAM,
        );
        let mut normal = |rows: usize, dev: &Device| {
            let v: Vec<f32> = (0..rows * a).map(|_| rng.sample(StandardNormal)).collect();
            Tensor::<2>::from_data(TensorData::new(v, [rows, a]), dev)
        };
        let policy_noise = normal(b, &device);
        let target_noise = normal(b, &plain_device);
        let current_noise = normal(b * n, &plain_device);
        let next_noise = normal(b * n, &plain_device);
        let random: Vec<f32> = (0..b * n * a)
            .map(|_| rng.random_range(-1.0f32..1.0))
            .collect();
        let random_actions =
            Tensor::<2>::from_data(TensorData::new(random, [b * n, a]), &plain_device);

        let t2 = |v: &[f32], w: usize, dev: &Device| {
            Tensor::<2>::from_data(TensorData::new(v.to_vec(), [b, w]), dev)
        };
        let states = t2(&batch.states, s, &device);
        let actions = t2(&batch.actions, a, &device);
        let plain_states = t2(&batch.states, s, &plain_device);
        let plain_next = t2(&batch.next_states, s, &plain_device);
        let rewards =
            Tensor::<1>::from_data(TensorData::new(batch.rewards.clone(), [b]), &plain_device);
        let dones =
            Tensor::<1>::from_data(TensorData::new(batch.dones.clone(), [b]), &plain_device);
        let mut metrics = CqlMetrics {
            step: self.step,
            ..CqlMetrics::default()
        };

        // 1.–2. The entropy temperature and the policy loss: the actor's graph, through
        //      critics whose parameters take no gradient. Their gradients are taken here and
        //      applied in step 5 (every loss sees the parameters before any update).
        let alpha = if c.automatic_entropy_tuning {
            self.log_alpha.get().exp() * c.alpha_multiplier
        } else {
            c.alpha_multiplier
        };
        metrics.alpha = alpha;
        let target_entropy = self.target_entropy();
        let actor_branch = {
            let (actor, frozen, log_alpha) =
                (&self.actor, self.critic.clone().no_grad(), &self.log_alpha);
            let (states, automatic) = (states.clone(), c.automatic_entropy_tuning);
            move || {
                let (mean, log_std) = actor.distribution(states.clone());
                let (new_actions, log_pi) = actor.sample(mean, log_std, policy_noise);
                let mean_log_pi = log_pi.clone().detach().mean().into_scalar::<f32>() as f64;
                // −mean(log α·(log π + H̄)) with log α a scalar: −log α·mean(log π + H̄).
                let alpha_step = automatic.then(|| {
                    let loss = log_alpha
                        .value
                        .val()
                        .mul_scalar(-(mean_log_pi + target_entropy));
                    let value = loss.clone().into_scalar::<f32>() as f64;
                    (
                        value,
                        GradientsParams::from_grads(loss.backward(), log_alpha),
                    )
                });
                let q_new = frozen.min_q(states, new_actions).reshape([b]);
                let policy_loss = (log_pi.mul_scalar(alpha) - q_new).mean();
                let value = policy_loss.clone().into_scalar::<f32>() as f64;
                let grads = GradientsParams::from_grads(policy_loss.backward(), actor);
                (mean_log_pi, alpha_step, value, grads)
            }
        };

        // 3. The TD target from the policy's next action and the target critics.
        let actor = self.actor.valid();
        let (next_mean, next_log_std) = actor.distribution(plain_next.clone());
        let (next_actions, next_log_pi) =
            actor.sample(next_mean.clone(), next_log_std.clone(), target_noise);
        let mut target_q = self
            .critic_target
            .min_q(plain_next.clone(), next_actions)
            .reshape([b]);
        if c.backup_entropy {
            target_q = target_q - next_log_pi.mul_scalar(alpha);
        }
        metrics.average_target_q = target_q.clone().mean().into_scalar::<f32>() as f64;
        let td_target = Tensor::<1>::from_inner(
            rewards + (dones.neg().add_scalar(1.0) * target_q).mul_scalar(c.discount),
        );

        // 4. Q at the data action and at the 3n sampled actions of each state, all in one
        //    pass through each critic (one GEMM per layer).
        let (cur_mean, cur_log_std) = actor.distribution(plain_states.clone());
        let (cur_actions, cur_log_pi) =
            actor.sample_repeated(cur_mean, cur_log_std, current_noise, n);
        let (nxt_actions, nxt_log_pi) =
            actor.sample_repeated(next_mean, next_log_std, next_noise, n);
        let repeated_states = states
            .clone()
            .unsqueeze_dim::<3>(1)
            .repeat_dim(1, 3 * n)
            .reshape([3 * b * n, s]);
        // Rows: the data (b), then for each proposal a block of b·n, state-major.
        let proposal_actions = Tensor::<2>::from_inner(Tensor::cat(
            vec![random_actions, cur_actions, nxt_actions],
            0,
        ));
        let all_states = Tensor::cat(vec![states, repeated_states], 0);
        let all_actions = Tensor::cat(vec![actions, blocks_by_state(proposal_actions, b, n)], 0);
        let log_pi_current = Tensor::<2>::from_inner(cur_log_pi.reshape([b, n]));
        let log_pi_next = Tensor::<2>::from_inner(nxt_log_pi.reshape([b, n]));
        // The penalty's weight: cql_alpha, or α′·cql_alpha with α′ from before this step.
        let alpha_prime = self.log_alpha_prime.get().exp().clamp(0.0, 1e6);
        let weight = if c.lagrange {
            alpha_prime * c.cql_alpha
        } else {
            c.cql_alpha
        };
        // Each critic's loss MSE_i + weight·gap_i involves only its own parameters, so each
        // runs on its own autodiff graph, side by side with the other (after the actor).
        let critic_branch = |q: &QNetwork| {
            let q = q.clone().fork(&device);
            let values = q.forward(all_states.clone(), all_actions.clone());
            let data = values.clone().narrow(0, 0, b).reshape([b]);
            let sampled = values.narrow(0, b, 3 * b * n).reshape([b, 3, n]);
            let part = |i: usize| sampled.clone().narrow(1, i, 1).reshape([b, n]);
            let (random, current, next) = (part(0), part(1), part(2));
            let mse = (data.clone() - td_target.clone()).square().mean();
            let scalar = |t: &Tensor<1>| t.clone().into_scalar::<f32>() as f64;
            let mean_q_current = scalar(&current.clone().mean());
            let mean_q_next = scalar(&next.clone().mean());
            let candidates = penalty_candidates(
                random.clone(),
                current,
                log_pi_current.clone(),
                next,
                log_pi_next.clone(),
                data.clone(),
                a,
                c.importance_sample,
            );
            let gap = conservative_gap(candidates, data.clone(), c.temperature);
            let out = CriticBranch {
                mse: scalar(&mse),
                gap: scalar(&gap),
                mean_q: scalar(&data.mean()),
                mean_q_random: scalar(&random.mean()),
                mean_q_current,
                mean_q_next,
                grads: GradientsParams::new(),
            };
            // The Lagrange target shifts the penalty by a constant: no effect on the gradient.
            let loss = mse + gap.mul_scalar(weight);
            CriticBranch {
                grads: GradientsParams::from_grads(loss.backward(), &q),
                ..out
            }
        };
        // The actor's (small) branch first on every thread, then one critic per core.
        let (mean_log_pi, alpha_step, policy_loss, actor_grads) = actor_branch();
        let (q1, q2) = self.side_pools.join(
            || critic_branch(&self.critic.q1),
            || critic_branch(&self.critic.q2),
        );
        metrics.log_pi = mean_log_pi;
        metrics.policy_loss = policy_loss;
        metrics.qf1_loss = q1.mse;
        metrics.qf2_loss = q2.mse;
        metrics.average_qf1 = q1.mean_q;
        metrics.cql_q1_rand = q1.mean_q_random;
        metrics.cql_qf1_diff = q1.gap;
        metrics.cql_qf2_diff = q2.gap;
        metrics.cql_q1_current_actions = q1.mean_q_current;
        metrics.cql_q1_next_actions = q1.mean_q_next;
        metrics.alpha_prime = if c.lagrange { alpha_prime } else { 0.0 };
        // −½ Σ_i α′·cql_alpha·(gap_i − target), differentiated in log α′ only.
        let alpha_prime_loss = c.lagrange.then(|| {
            self.log_alpha_prime
                .value
                .val()
                .exp()
                .clamp(0.0, 1e6)
                .mul_scalar(
                    -0.5 * c.cql_alpha
                        * (q1.gap - c.target_action_gap + q2.gap - c.target_action_gap),
                )
        });

        // 5. The updates, in CORL's order.
        if let Some((loss, grads)) = alpha_step {
            metrics.alpha_loss = loss;
            self.log_alpha = self
                .alpha_optim
                .step(c.policy_lr, self.log_alpha.clone(), grads);
        }
        self.actor = self
            .actor_optim
            .step(c.policy_lr, self.actor.clone(), actor_grads);
        let grads = sum_gradients(&self.critic, vec![q1.grads, q2.grads]);
        self.critic = self.critic_optim.step(c.qf_lr, self.critic.clone(), grads);
        if let Some(loss) = alpha_prime_loss {
            let grads = GradientsParams::from_grads(loss.backward(), &self.log_alpha_prime);
            self.log_alpha_prime =
                self.alpha_prime_optim
                    .step(c.qf_lr, self.log_alpha_prime.clone(), grads);
        }
        self.critic_target = soft_update(
            self.critic_target.clone(),
            &self.critic.valid(),
            1.0 - c.tau,
        );
        self.step += 1;
        metrics
    }

    /// Inference copies of the actor and the critics.
    pub fn inference_models(&self) -> (TanhGaussianActor, TwinCritic) {
        (self.actor.valid(), self.critic.valid())
    }
}

/// What one critic's branch of a step measured, and its gradients.
struct CriticBranch {
    mse: f64,
    gap: f64,
    mean_q: f64,
    mean_q_random: f64,
    mean_q_current: f64,
    mean_q_next: f64,
    grads: GradientsParams,
}

/// Rows laid out as 3 proposal blocks of `[b·n]` (state-major) reordered to state-major
/// `[b, 3, n]`, so that each state's 3n rows are contiguous.
fn blocks_by_state(rows: Tensor<2>, b: usize, n: usize) -> Tensor<2> {
    let w = rows.dims()[1];
    rows.reshape([3, b, n, w])
        .swap_dims(0, 1)
        .reshape([3 * b * n, w])
}

impl CheckpointConfig for CqlConfig {
    type Trainer = CqlTrainer;
}

/// A checkpoint holds every network and optimiser of the trainer, by field name.
impl Checkpoint for CqlTrainer {
    type Config = CqlConfig;

    fn fresh(config: &CqlConfig, state_dim: usize, action_dim: usize, device: &Device) -> Self {
        CqlTrainer::new(config.clone(), state_dim, action_dim, device)
    }

    fn config(&self) -> &CqlConfig {
        &self.config
    }

    fn step(&self) -> usize {
        self.step
    }

    fn dims(&self) -> (usize, usize) {
        CqlTrainer::dims(self)
    }

    fn save_parts(&self, parts: &Parts) -> Result<(), CheckpointError> {
        parts.save_module("actor", &self.actor)?;
        parts.save_module("critic", &self.critic)?;
        parts.save_module("critic_target", &self.critic_target)?;
        parts.save_module("log_alpha", &self.log_alpha)?;
        parts.save_module("log_alpha_prime", &self.log_alpha_prime)?;
        parts.save_optimizer("actor_optim", &self.actor_optim)?;
        parts.save_optimizer("critic_optim", &self.critic_optim)?;
        parts.save_optimizer("alpha_optim", &self.alpha_optim)?;
        parts.save_optimizer("alpha_prime_optim", &self.alpha_prime_optim)?;
        Ok(())
    }

    fn load_parts(mut self, parts: &Parts, step: usize) -> Result<Self, CheckpointError> {
        self.actor = parts.load_module("actor", self.actor)?;
        self.critic = parts.load_module("critic", self.critic)?;
        self.critic_target = parts.load_module("critic_target", self.critic_target)?;
        self.log_alpha = parts.load_module("log_alpha", self.log_alpha)?;
        self.log_alpha_prime = parts.load_module("log_alpha_prime", self.log_alpha_prime)?;
        self.actor_optim = parts.load_optimizer("actor_optim", &mut self.actor_optim)?;
        self.critic_optim = parts.load_optimizer("critic_optim", &mut self.critic_optim)?;
        self.alpha_optim = parts.load_optimizer("alpha_optim", &mut self.alpha_optim)?;
        self.alpha_prime_optim =
            parts.load_optimizer("alpha_prime_optim", &mut self.alpha_prime_optim)?;
        self.step = step;
        Ok(self)
    }
}
