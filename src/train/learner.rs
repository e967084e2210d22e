//! Each method's trainer, data and evaluation behind the one loop ([`super::driver::drive`]),
//! and the critic probe's report after each evaluation.

use std::path::Path;

use anyhow::Result;
use burn::tensor::Device;
use qtbench_agent::checkpoint::{self, Checkpoint, CheckpointConfig};
use qtbench_agent::critic::TwinCritic;
use qtbench_agent::gaussian_actor::GaussianActor;
use qtbench_agent::presets::task_hyperparameters;
use qtbench_agent::tanh_gaussian::TanhGaussianActor;
use qtbench_agent::{
    evaluate, evaluate_actor, CqlConfig, CqlMetrics, CqlTrainer, CriticProbe, CriticReport,
    DeterministicActor, EvalConfig, EvalResult, IqlConfig, IqlMetrics, IqlTrainer, Method,
    QtConfig, QtTrainer, Selection, StatePolicy, Td3BcConfig, Td3BcMetrics, Td3BcTrainer,
    TransitionBatch, TransitionSampler, WindowSampler,
};
use qtbench_datasets::{Dataset, Manifest};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::summary::RunSummary;

/// Dataset windows the critic report is computed on at every evaluation (the same ones
/// throughout a run, and for every run on the same dataset).
pub(crate) const CRITIC_PROBE_WINDOWS: usize = 256;
pub(crate) const CRITIC_PROBE_SEED: u64 = 0x5EED_C817;

/// What one training step reports: its log record, the progress bar's message and the
/// recording's scalars.
pub(crate) struct StepReport {
    pub(crate) metrics: serde_json::Value,
    pub(crate) message: String,
    #[cfg_attr(not(feature = "rerun"), allow(dead_code))]
    pub(crate) scalars: Vec<(&'static str, f64)>,
}

/// A diagnostic line after an evaluation (the critic probe).
pub(crate) struct Diagnostic {
    pub(crate) line: String,
    pub(crate) record: serde_json::Value,
    #[cfg_attr(not(feature = "rerun"), allow(dead_code))]
    pub(crate) scalars: Vec<(&'static str, f64)>,
}

/// `value` to `digits` decimals, or "n/a" where the probe has nothing to measure it on (no
/// terminal-ended window, as on maze2d).
pub(crate) fn shown(value: f64, digits: usize) -> String {
    if value.is_finite() {
        format!("{value:.digits$}")
    } else {
        "n/a".to_string()
    }
}

/// The critic probe's line, log record and recording scalars.
pub(crate) fn critic_diagnostic(report: &CriticReport, has_critic: bool) -> Diagnostic {
    let line = if has_critic {
        format!(
            "Q at data {} (MC return {}, over-estimate on terminal-ended {}, corr {}), at policy {}, at zero {}; action RMS gap {}",
            shown(report.q_data, 1),
            shown(report.mc_return, 1),
            shown(report.overestimate_terminal, 1),
            shown(report.q_mc_correlation, 2),
            shown(report.q_policy, 1),
            shown(report.q_zero, 1),
            shown(report.action_rms_gap, 3)
        )
    } else {
        format!(
            "action RMS gap to the data {}",
            shown(report.action_rms_gap, 3)
        )
    };
    let scalars = [
        ("critic/q_data", report.q_data),
        ("critic/q_policy", report.q_policy),
        ("critic/mc_return", report.mc_return),
        ("critic/action_rms_gap", report.action_rms_gap),
    ]
    .into_iter()
    .filter(|(_, value)| value.is_finite())
    .collect();
    Diagnostic {
        line,
        record: serde_json::to_value(report).expect("serialisable"),
        scalars,
    }
}

/// One method's trainer, data and evaluation behind the loop every method shares.
pub(crate) trait Learner {
    /// Gradient steps done.
    fn step(&self) -> usize;
    /// One gradient step on the batch drawn for this step from the run's seed (so a resumed
    /// run draws the batches the interrupted one would have).
    fn train_step(&mut self) -> StepReport;
    /// The evaluation protocol every method shares, on its own episodes or on `episodes`;
    /// `on_step` sees every environment step's observations.
    fn evaluate(
        &self,
        episodes: Option<Episodes>,
        on_step: &mut dyn FnMut(usize, &[Vec<f32>]),
    ) -> Result<EvalResult>;
    /// Diagnostics after an evaluation, if the method has any.
    fn diagnose(&self) -> Option<Diagnostic>;
    fn save(&self, summary: &RunSummary, dir: &Path) -> Result<()>;
}

/// Which episodes an evaluation plays instead of the protocol's own: `count` of them, episode e
/// reset from `first_seed + e`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Episodes {
    pub(crate) count: usize,
    pub(crate) first_seed: u64,
}

/// `protocol` on `episodes` where given: everything but which episodes stays the same.
fn on_episodes(protocol: &EvalConfig, episodes: Option<Episodes>) -> EvalConfig {
    match episodes {
        None => protocol.clone(),
        Some(e) => EvalConfig {
            episodes: e.count,
            seed: e.first_seed,
            ..protocol.clone()
        },
    }
}

/// The evaluation protocol: episodes, reset seeds and horizon are the same for every method
/// of a (dataset, seed); the transformer fields only matter to the transformers.
pub(crate) fn eval_config(
    manifest: &Manifest,
    episodes: usize,
    seed: u64,
    qt: Option<&QtConfig>,
) -> EvalConfig {
    EvalConfig {
        env_id: manifest.env_id.clone(),
        episodes,
        seed: 1_000 + seed * 100,
        context: qt.map_or(1, |c| c.context),
        max_timestep: qt.map_or(1, |c| c.max_timestep),
        rtg_targets: qt.map_or_else(Vec::new, |c| c.rtg_targets.clone()),
        rtg_scale: qt.map_or(1.0, |c| c.rtg_scale),
        selection: qt.map_or(Selection::Argmax, |c| c.selection),
        delayed_reward: qt.is_some_and(|c| c.delayed_reward),
    }
}

/// QT, DT, BC and QDT's DT.
pub(crate) struct TransformerLearner {
    trainer: QtTrainer,
    sampler: WindowSampler,
    probe: CriticProbe,
    eval: EvalConfig,
    manifest: Manifest,
    device: Device,
}

impl TransformerLearner {
    pub(crate) fn open(
        config: &QtConfig,
        dataset: &Dataset,
        relabelled: Option<Vec<f32>>,
        episodes: usize,
        ckpt_dir: &Path,
        restart: bool,
        device: &Device,
    ) -> Result<(Self, Option<RunSummary>)> {
        let manifest = dataset.manifest.clone();
        let device = device.clone();
        let (s, a) = (manifest.observation_dim, manifest.action_dim);
        let (trainer, summary) = resume_or_start(config, (s, a), &device, ckpt_dir, restart)?;
        let mut sampler = WindowSampler::new(dataset, config.sampler_config(), config.seed);
        if let Some(rtg) = relabelled {
            sampler = sampler.with_relabelled_returns(rtg);
        }
        let probe = CriticProbe::new(
            &sampler,
            config.discount,
            CRITIC_PROBE_WINDOWS,
            CRITIC_PROBE_SEED,
        );
        let eval = eval_config(&manifest, episodes, config.seed, Some(config));
        Ok((
            Self {
                trainer,
                sampler,
                probe,
                eval,
                manifest,
                device,
            },
            summary,
        ))
    }
}

impl Learner for TransformerLearner {
    fn step(&self) -> usize {
        self.trainer.step
    }

    fn train_step(&mut self) -> StepReport {
        let config = &self.trainer.config;
        self.sampler.reseed(
            config
                .seed
                .wrapping_mul(1_000_003)
                .wrapping_add(self.trainer.step as u64),
        );
        let batch = self.sampler.sample(config.batch_size);
        let m = self.trainer.train_step(&batch);
        let mut scalars = vec![
            ("train/bc_loss", m.bc_loss),
            ("train/critic_loss", m.critic_loss),
            ("train/mean_q", m.mean_q),
        ];
        if self.trainer.config.state_loss_weight > 0.0 {
            scalars.push(("train/state_loss", m.state_loss));
        }
        StepReport {
            metrics: serde_json::to_value(m).expect("serialisable"),
            message: format!(
                "bc {:.4} critic {:.3} Q {:.2}",
                m.bc_loss, m.critic_loss, m.mean_q
            ),
            scalars,
        }
    }

    fn evaluate(
        &self,
        episodes: Option<Episodes>,
        on_step: &mut dyn FnMut(usize, &[Vec<f32>]),
    ) -> Result<EvalResult> {
        let (policy, critic) = self.trainer.inference_models();
        let critic = critic.filter(|_| self.trainer.config.infer_with_q);
        Ok(evaluate(
            &policy,
            critic.as_ref(),
            self.sampler.normalizer(),
            &self.manifest.reference_scores,
            &on_episodes(&self.eval, episodes),
            &self.device,
            on_step,
        )?)
    }

    fn diagnose(&self) -> Option<Diagnostic> {
        let (policy, critic) = self.trainer.inference_models();
        let report = self.probe.report(&policy, critic.as_ref(), &self.device);
        Some(critic_diagnostic(&report, critic.is_some()))
    }

    fn save(&self, summary: &RunSummary, dir: &Path) -> Result<()> {
        Ok(checkpoint::save(&self.trainer, summary, dir)?)
    }
}

/// A trainer of `config` resumed from the checkpoint in `ckpt_dir` (with the run summary it
/// carries) or, without one or with `restart`, started afresh: the same for every method.
fn resume_or_start<C: CheckpointConfig>(
    config: &C,
    (state_dim, action_dim): (usize, usize),
    device: &Device,
    ckpt_dir: &Path,
    restart: bool,
) -> Result<(C::Trainer, Option<RunSummary>)> {
    if ckpt_dir.exists() && !restart {
        let (trainer, summary) = checkpoint::load(config, state_dim, action_dim, device, ckpt_dir)?;
        Ok((trainer, Some(summary)))
    } else {
        Ok((
            C::Trainer::fresh(config, state_dim, action_dim, device),
            None,
        ))
    }
}

/// What a Markovian method (CQL, TD3+BC, IQL) trains and is judged on, whatever its networks: the
/// dataset's single transitions, the evaluation protocol every method shares, and the critic
/// probe on the windows QT's small preset probes (each position one state), so its numbers sit
/// beside QT's.
pub(crate) struct TransitionData {
    sampler: TransitionSampler,
    probe: CriticProbe,
    eval: EvalConfig,
    manifest: Manifest,
    device: Device,
}

impl TransitionData {
    fn new(
        dataset: &Dataset,
        delayed_reward: bool,
        discount: f64,
        seed: u64,
        episodes: usize,
        device: &Device,
    ) -> Self {
        let task = task_hyperparameters(&dataset.manifest);
        let windows = QtConfig::cpu_small(Method::Qt)
            .with_rtg_scale(task.rtg_scale)
            .with_delayed_reward(delayed_reward)
            .sampler_config();
        Self {
            sampler: TransitionSampler::new(&dataset.transitions, delayed_reward),
            probe: CriticProbe::new(
                &WindowSampler::new(dataset, windows, seed),
                discount as f32,
                CRITIC_PROBE_WINDOWS,
                CRITIC_PROBE_SEED,
            ),
            eval: eval_config(&dataset.manifest, episodes, seed, None),
            manifest: dataset.manifest.clone(),
            device: device.clone(),
        }
    }

    /// The batch of gradient step `step` of a run seeded `seed`, drawn from (seed, step) so a
    /// resumed run draws the batches the interrupted one would have.
    fn batch(&self, seed: u64, step: usize, size: usize) -> TransitionBatch {
        let mut rng =
            ChaCha8Rng::seed_from_u64(seed.wrapping_mul(1_000_003).wrapping_add(step as u64));
        self.sampler.sample(&mut rng, size)
    }

    fn evaluate(
        &self,
        actor: &impl StatePolicy,
        episodes: Option<Episodes>,
        on_step: &mut dyn FnMut(usize, &[Vec<f32>]),
    ) -> Result<EvalResult> {
        Ok(evaluate_actor(
            actor,
            self.sampler.normalizer(),
            &self.manifest.reference_scores,
            &on_episodes(&self.eval, episodes),
            &self.device,
            on_step,
        )?)
    }

    fn diagnose(&self, actor: &impl StatePolicy, critic: &TwinCritic) -> Diagnostic {
        let report = self.probe.report_state_policy(actor, critic, &self.device);
        critic_diagnostic(&report, true)
    }
}

/// What the loop needs from a trainer of single transitions (CQL, TD3+BC, IQL) beyond its
/// checkpoint, so one [`TransitionLearner`] drives all three.
pub(crate) trait TransitionTrainer: Checkpoint {
    type Metrics: serde::Serialize;
    type Actor: StatePolicy;

    /// The data settings the transitions are read with: (delayed reward, discount, seed).
    fn data_settings(config: &Self::Config) -> (bool, f64, u64);
    /// A factor the dataset's rewards are scaled by before training, if the method scales them.
    fn reward_scale(_config: &Self::Config, _dataset: &Dataset) -> Option<f32> {
        None
    }
    fn batch_size(&self) -> usize;
    fn train(&mut self, batch: &TransitionBatch) -> Self::Metrics;
    /// The progress bar's message and the recording's scalars for one step's metrics.
    fn describe(metrics: &Self::Metrics) -> (String, Vec<(&'static str, f64)>);
    fn models(&self) -> (Self::Actor, TwinCritic);
}

/// A Markovian method on single transitions.
pub(crate) struct TransitionLearner<T: TransitionTrainer> {
    trainer: T,
    data: TransitionData,
    seed: u64,
}

impl<T: TransitionTrainer> TransitionLearner<T> {
    pub(crate) fn open(
        config: &T::Config,
        dataset: &Dataset,
        episodes: usize,
        ckpt_dir: &Path,
        restart: bool,
        device: &Device,
    ) -> Result<(Self, Option<RunSummary>)> {
        let (s, a) = (
            dataset.manifest.observation_dim,
            dataset.manifest.action_dim,
        );
        let (trainer, summary) = resume_or_start(config, (s, a), device, ckpt_dir, restart)?;
        let (delayed_reward, discount, seed) = T::data_settings(config);
        let mut data =
            TransitionData::new(dataset, delayed_reward, discount, seed, episodes, device);
        if let Some(scale) = T::reward_scale(config, dataset) {
            data.sampler.scale_rewards(scale);
        }
        Ok((
            Self {
                trainer,
                data,
                seed,
            },
            summary,
        ))
    }
}

impl<T: TransitionTrainer> Learner for TransitionLearner<T> {
    fn step(&self) -> usize {
        Checkpoint::step(&self.trainer)
    }

    fn train_step(&mut self) -> StepReport {
        let batch = self.data.batch(
            self.seed,
            Checkpoint::step(&self.trainer),
            self.trainer.batch_size(),
        );
        let m = self.trainer.train(&batch);
        let (message, scalars) = T::describe(&m);
        StepReport {
            metrics: serde_json::to_value(&m).expect("serialisable"),
            message,
            scalars,
        }
    }

    fn evaluate(
        &self,
        episodes: Option<Episodes>,
        on_step: &mut dyn FnMut(usize, &[Vec<f32>]),
    ) -> Result<EvalResult> {
        self.data
            .evaluate(&self.trainer.models().0, episodes, on_step)
    }

    fn diagnose(&self) -> Option<Diagnostic> {
        let (actor, critic) = self.trainer.models();
        Some(self.data.diagnose(&actor, &critic))
    }

    fn save(&self, summary: &RunSummary, dir: &Path) -> Result<()> {
        Ok(checkpoint::save(&self.trainer, summary, dir)?)
    }
}

impl TransitionTrainer for CqlTrainer {
    type Metrics = CqlMetrics;
    type Actor = TanhGaussianActor;

    fn data_settings(c: &CqlConfig) -> (bool, f64, u64) {
        (c.delayed_reward, c.discount, c.seed)
    }
    fn batch_size(&self) -> usize {
        self.config.batch_size
    }
    fn train(&mut self, batch: &TransitionBatch) -> Self::Metrics {
        self.train_step(batch)
    }
    fn models(&self) -> (Self::Actor, TwinCritic) {
        self.inference_models()
    }

    fn describe(m: &CqlMetrics) -> (String, Vec<(&'static str, f64)>) {
        let message = format!(
            "Q data {:.2} π(s) {:.2} π(s′) {:.2} rand {:.2} gap {:.2} α {:.3} α′ {:.2}",
            m.average_qf1,
            m.cql_q1_current_actions,
            m.cql_q1_next_actions,
            m.cql_q1_rand,
            m.cql_qf1_diff,
            m.alpha,
            m.alpha_prime
        );
        let scalars = vec![
            ("train/critic_loss", m.qf1_loss),
            ("train/mean_q", m.average_qf1),
            ("train/cql_q1_current_actions", m.cql_q1_current_actions),
            ("train/cql_q1_next_actions", m.cql_q1_next_actions),
            ("train/cql_q1_rand", m.cql_q1_rand),
            ("train/cql_gap", m.cql_qf1_diff),
            ("train/alpha", m.alpha),
            ("train/alpha_prime", m.alpha_prime),
            ("train/policy_loss", m.policy_loss),
        ];
        (message, scalars)
    }
}

impl TransitionTrainer for Td3BcTrainer {
    type Metrics = Td3BcMetrics;
    type Actor = DeterministicActor;

    fn data_settings(c: &Td3BcConfig) -> (bool, f64, u64) {
        (c.delayed_reward, c.discount, c.seed)
    }
    fn batch_size(&self) -> usize {
        self.config.batch_size
    }
    fn train(&mut self, batch: &TransitionBatch) -> Self::Metrics {
        self.train_step(batch)
    }
    fn models(&self) -> (Self::Actor, TwinCritic) {
        self.inference_models()
    }

    fn describe(m: &Td3BcMetrics) -> (String, Vec<(&'static str, f64)>) {
        let message = format!(
            "critic {:.3} Q data {:.2} π {:.2} λ {:.3} bc {:.4}",
            m.critic_loss, m.mean_q, m.q_policy, m.lambda, m.bc_mse
        );
        let scalars = vec![
            ("train/critic_loss", m.critic_loss),
            ("train/mean_q", m.mean_q),
            ("train/q_policy", m.q_policy),
            ("train/lambda", m.lambda),
            ("train/bc_mse", m.bc_mse),
            ("train/actor_loss", m.actor_loss),
        ];
        (message, scalars)
    }
}

/// IQL scales the rewards as CORL's config for the dataset says.
impl TransitionTrainer for IqlTrainer {
    type Metrics = IqlMetrics;
    type Actor = GaussianActor;

    fn data_settings(c: &IqlConfig) -> (bool, f64, u64) {
        (c.delayed_reward, c.discount, c.seed)
    }
    fn batch_size(&self) -> usize {
        self.config.batch_size
    }
    fn train(&mut self, batch: &TransitionBatch) -> Self::Metrics {
        self.train_step(batch)
    }
    fn models(&self) -> (Self::Actor, TwinCritic) {
        self.inference_models()
    }

    fn reward_scale(config: &IqlConfig, dataset: &Dataset) -> Option<f32> {
        config
            .normalize_reward
            .then(|| qtbench_agent::iql::reward_scale(&dataset.transitions))
    }

    fn describe(m: &IqlMetrics) -> (String, Vec<(&'static str, f64)>) {
        let message = format!(
            "V {:.2} Q {:.2} adv {:.3} w {:.2} (clipped {:.0} %) actor {:.3}",
            m.mean_v,
            m.mean_q,
            m.mean_advantage,
            m.mean_weight,
            100.0 * m.clipped_weights,
            m.actor_loss
        );
        let scalars = vec![
            ("train/value_loss", m.value_loss),
            ("train/q_loss", m.q_loss),
            ("train/actor_loss", m.actor_loss),
            ("train/mean_v", m.mean_v),
            ("train/mean_q", m.mean_q),
            ("train/mean_advantage", m.mean_advantage),
            ("train/mean_weight", m.mean_weight),
        ];
        (message, scalars)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report(overestimate: f64) -> CriticReport {
        CriticReport {
            positions: 10,
            q_data: 1.25,
            q_policy: 2.0,
            q_zero: 0.5,
            mc_return: 1.0,
            overestimate_terminal: overestimate,
            q_mc_correlation: 0.5,
            action_rms_gap: 0.125,
        }
    }

    #[test]
    fn the_probe_line_says_n_a_where_a_dataset_cannot_measure_a_field() {
        // maze2d has no terminal-ended window: the over-estimate there is NaN.
        let line = critic_diagnostic(&report(f64::NAN), true).line;
        assert!(
            line.contains("over-estimate on terminal-ended n/a"),
            "{line}"
        );
        assert!(!line.contains("NaN"), "{line}");
        assert!(line.starts_with("Q at data 1.2"), "{line}");
        let line = critic_diagnostic(&report(0.75), true).line;
        assert!(
            line.contains("over-estimate on terminal-ended 0.8"),
            "{line}"
        );
        // DT and BC have no critic: only the action gap, and no NaN scalars recorded.
        let none = CriticReport {
            q_data: f64::NAN,
            q_policy: f64::NAN,
            q_zero: f64::NAN,
            ..report(f64::NAN)
        };
        let diagnostic = critic_diagnostic(&none, false);
        assert_eq!(diagnostic.line, "action RMS gap to the data 0.125");
        assert!(diagnostic.scalars.iter().all(|(_, v)| v.is_finite()));
        assert_eq!(diagnostic.scalars.len(), 2);
    }
}
