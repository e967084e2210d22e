//! `train`: train QT, DT, BC, CQL or QDT on a dataset and evaluate it in the dataset's
//! environment. Every method runs through the same loop ([`drive`]): the same evaluation
//! protocol and seeds, JSON-lines log, checkpoints, resume and `result.json`.

use std::fs::{self, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use burn::tensor::Device;
use clap::{Parser, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use qtbench_agent::checkpoint;
use qtbench_agent::presets::{cql_hyperparameters, task_hyperparameters};
use qtbench_agent::qdt::{relabel_returns, state_values};
use qtbench_agent::targets::TargetKind;
use qtbench_agent::{
    evaluate, evaluate_actor, CqlConfig, CqlTrainer, CriticProbe, CriticReport, DeviceChoice,
    EvalConfig, EvalResult, Method, QtConfig, QtTrainer, Selection, TransitionSampler,
    WindowSampler,
};
use qtbench_datasets::format::{sha256_hex, write_atomic};
use qtbench_datasets::{Dataset, Manifest};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{de::DeserializeOwned, Deserialize, Serialize};

/// The algorithm a run trains.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Algorithm {
    /// Q-value regularised transformer.
    Qt,
    /// Decision Transformer.
    Dt,
    /// Behaviour cloning (the transformer without return tokens).
    Bc,
    /// Conservative Q-learning (CORL's).
    Cql,
    /// Q-learning Decision Transformer: CQL, relabelled returns-to-go, then DT.
    Qdt,
}

impl Algorithm {
    fn name(self) -> &'static str {
        match self {
            Algorithm::Qt => "qt",
            Algorithm::Dt => "dt",
            Algorithm::Bc => "bc",
            Algorithm::Cql => "cql",
            Algorithm::Qdt => "qdt",
        }
    }

    /// The transformer method that trains the policy (QDT's is DT).
    fn transformer(self) -> Option<Method> {
        match self {
            Algorithm::Qt => Some(Method::Qt),
            Algorithm::Dt | Algorithm::Qdt => Some(Method::Dt),
            Algorithm::Bc => Some(Method::Bc),
            Algorithm::Cql => None,
        }
    }
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum Preset {
    /// The paper's network (H 256, 4 layers, 4 heads, K 20, batch 256).
    Paper,
    /// CPU-sized: H 64, 2 layers, 1 head, K 10, batch 64.
    Small,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum Target {
    NStep,
    NStepOfficial,
    OneStep,
}

/// Train QT (or the DT / BC baselines) on a qtbench dataset, evaluating as it goes.
///
/// Writes <out>/log.jsonl (losses and evaluations), <out>/checkpoint/ (resumable) and
/// <out>/result.json (last and best evaluation, labelled) atomically.
#[derive(Debug, Parser)]
#[command(version, about, long_about)]
struct Args {
    /// Dataset directory written by `collect` (e.g. data/maze2d-umaze-v1).
    #[arg(long)]
    dataset: PathBuf,
    /// Where to compute: cpu (burn-flex), ndarray (the deprecated burn-ndarray, for
    /// comparison), cuda[:N], vulkan[:N], vulkan:cpu (a software Vulkan such as Mesa's
    /// lavapipe), wgpu[:N] or wgpu:cpu (WGSL shaders on whichever graphics API wgpu finds).
    /// All but cpu need qtbench built with the cargo feature of that name. Off the
    /// host, the policy learns on one batch (no micro-batches) and dropout masks are drawn on
    /// the device; results are reproducible per device and seed.
    #[arg(long, default_value = "cpu")]
    device: DeviceChoice,
    /// qt, dt, bc, cql or qdt. DT and BC (and QDT's DT) train as the Decision Transformer
    /// paper does: AdamW lr 1e-4, weight decay 1e-4, grad-norm clip 0.25, linear warm-up over
    /// 10k steps (a tenth of the run below 100k steps), then a constant rate. QT: the official
    /// code's Adam (coupled L2 1e-4) at 3e-4 on the official cosine (T_max 500k steps, stepped
    /// every 1000), grad-norm clip from the paper's Table 9. CQL: CORL's `cql.py` defaults
    /// (policy lr 3e-5, Q lr 3e-4, τ 5e-3, 10 sampled actions, α 10; maze2d its Lagrange
    /// version with action gap 5, as CORL's maze2d configs). QDT: a CQL run (cached, see
    /// --cache-dir), returns-to-go relabelled with its value, then DT.
    #[arg(long, value_enum, default_value = "qt")]
    method: Algorithm,
    /// Network sizes; CQL small: 3×64 actor and critics, batch 64 (as QT's small critics);
    /// CQL paper: CORL's 3×256, batch 256.
    #[arg(long, value_enum, default_value = "small")]
    preset: Preset,
    /// Gradient steps [default: 50000 with --preset paper (CQL: CORL's 1M), 5000 with small].
    #[arg(long)]
    steps: Option<usize>,
    /// QDT: gradient steps of its CQL stage [default: as --steps].
    #[arg(long)]
    cql_steps: Option<usize>,
    /// QDT: evaluate its CQL stage every this many steps [default: --eval-every scaled from
    /// --steps to --cql-steps], so that a `--method cql` run with the same steps and
    /// evaluations is the same cached stage.
    #[arg(long)]
    cql_eval_every: Option<usize>,
    /// Where CQL runs live, keyed by dataset sha256, configuration and evaluation settings,
    /// so `--method cql` and every `--method qdt` of the same (dataset, seed) share one.
    #[arg(long, default_value = "results/cache")]
    cache_dir: PathBuf,
    /// η of the Q term [default: the paper's Table 9 per-task value; 0.01 for delayed-reward
    /// data, the paper's sparse-reward setting (Table 10)].
    #[arg(long)]
    eta: Option<f64>,
    /// Global gradient-norm clip [default: QT Table 9 per task; DT and BC 0.25].
    #[arg(long)]
    grad_norm: Option<f64>,
    #[arg(long)]
    batch_size: Option<usize>,
    #[arg(long)]
    context: Option<usize>,
    /// Slices of each batch the policy update runs on, each with its own autodiff graph, side
    /// by side on several threads (the batch's gradient up to summation order; results do
    /// not depend on the thread count, but do on this number) [default: 2].
    #[arg(long)]
    micro_batches: Option<usize>,
    #[arg(long, value_enum, default_value = "n-step")]
    target: Target,
    /// Weight of the next-state prediction loss from the action tokens (the official QT code
    /// uses 1; the paper does not mention it).
    #[arg(long, default_value_t = 0.0)]
    state_loss_weight: f64,
    /// Train without the critic's Q term (components ablation).
    #[arg(long)]
    no_train_q: bool,
    /// Do not choose among RTG candidates by Q at inference (components ablation).
    #[arg(long)]
    no_infer_q: bool,
    /// Sample the inference action from softmax(Q) instead of taking the argmax.
    #[arg(long)]
    softmax: bool,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Evaluate (and checkpoint) every this many steps [default: steps / 5].
    #[arg(long)]
    eval_every: Option<usize>,
    #[arg(long, default_value_t = 10)]
    eval_episodes: usize,
    /// Output directory [default: results/train/<dataset>-<method>-s<seed>].
    #[arg(long)]
    out: Option<PathBuf>,
    /// Start over even if <out>/checkpoint exists (by default a run resumes).
    #[arg(long)]
    restart: bool,
    /// Write training curves and the last evaluation's trajectories to this .rrd file.
    #[arg(long, value_name = "FILE.rrd")]
    record: Option<PathBuf>,
    /// Override any configuration field after every other flag, as FIELD=VALUE with VALUE in
    /// JSON (e.g. `--set lr_decay=false --set ema_start=200 --set critic_hidden=256`); the
    /// fields are those `result.json` lists under "config". Repeatable.
    #[arg(long = "set", value_name = "FIELD=VALUE")]
    overrides: Vec<String>,
}

/// What `result.json` holds, and what a checkpoint carries between runs.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
struct RunSummary {
    dataset: String,
    env_id: String,
    /// qt, dt, bc, cql or qdt.
    method: Option<String>,
    seed: u64,
    steps: usize,
    evaluations: Vec<(usize, EvalResult)>,
    /// The last evaluation (the number to report).
    last: Option<(usize, EvalResult)>,
    /// The best evaluation over training (model selection on test returns, as the paper
    /// reports it; labelled as such).
    best: Option<(usize, EvalResult)>,
    train_seconds: f64,
}

fn config_from(args: &Args, manifest: &Manifest) -> Result<QtConfig> {
    let method = args
        .method
        .transformer()
        .expect("a transformer method trains a transformer");
    let mut config = match args.preset {
        Preset::Paper => QtConfig::for_method(method),
        Preset::Small => QtConfig::cpu_small(method).with_steps(5_000),
    };
    let task = task_hyperparameters(manifest);
    config = config
        .with_grad_norm(task.grad_norm)
        .with_rtg_scale(task.rtg_scale)
        .with_rtg_targets(task.rtg_targets)
        .with_delayed_reward(task.delayed_reward)
        .with_seed(args.seed)
        .with_eta(task.eta);
    if let Some(v) = args.steps {
        config = config.with_steps(v);
    }
    // DT and BC train as the Decision Transformer paper does (after the run length is known:
    // the warm-up scales with it); the flags below still override.
    config = config.with_baseline_optimisation();
    if let Some(v) = args.eta {
        if !(v.is_finite() && v >= 0.0) {
            bail!("--eta must be a finite non-negative number, got {v}");
        }
        config = config.with_eta(v);
    }
    if !(args.state_loss_weight.is_finite() && args.state_loss_weight >= 0.0) {
        bail!(
            "--state-loss-weight must be a finite non-negative number, got {}",
            args.state_loss_weight
        );
    }
    config = config.with_state_loss_weight(args.state_loss_weight);
    if let Some(v) = args.grad_norm {
        config = config.with_grad_norm(v);
    }
    if let Some(v) = args.batch_size {
        config = config.with_batch_size(v);
    }
    if let Some(v) = args.context {
        config = config.with_context(v);
    }
    config = config.placed_on_host(args.device.is_host());
    if let Some(v) = args.micro_batches {
        config = config.with_micro_batches(v);
    }
    let ema_start = 1000.min(config.steps / 10);
    config = config
        .with_target(match args.target {
            Target::NStep => TargetKind::NStep,
            Target::NStepOfficial => TargetKind::NStepOfficial,
            Target::OneStep => TargetKind::OneStep,
        })
        .with_train_with_q(!args.no_train_q)
        .with_infer_with_q(!args.no_infer_q)
        .with_selection(if args.softmax {
            Selection::Softmax
        } else {
            Selection::Argmax
        })
        // Short CPU runs cannot wait 1000 steps for the EMA target policy.
        .with_ema_start(ema_start);
    let config = apply_overrides(config, &args.overrides)?;
    if config.steps == 0 || config.batch_size == 0 || config.context < 2 {
        bail!("--steps and --batch-size must be positive and --context at least 2");
    }
    if config.micro_batches == 0 || config.micro_batches > config.batch_size {
        bail!(
            "--micro-batches must be between 1 and the batch size ({})",
            config.batch_size
        );
    }
    Ok(config.normalized())
}

/// CQL's configuration: CORL's defaults for the dataset (maze2d: the Lagrange version), the
/// preset's sizes, then the flags that apply to it. QT-only flags are refused.
fn cql_config_from(args: &Args, manifest: &Manifest, steps: Option<usize>) -> Result<CqlConfig> {
    let qt_only = [
        ("--eta", args.eta.is_some()),
        ("--grad-norm", args.grad_norm.is_some()),
        ("--context", args.context.is_some()),
        ("--micro-batches", args.micro_batches.is_some()),
        ("--state-loss-weight", args.state_loss_weight != 0.0),
        ("--no-train-q", args.no_train_q),
        ("--no-infer-q", args.no_infer_q),
        ("--softmax", args.softmax),
    ];
    if args.method == Algorithm::Cql {
        if let Some((flag, _)) = qt_only.iter().find(|(_, given)| *given) {
            bail!("{flag} is a transformer setting; --method cql does not use it");
        }
    }
    let mut config = cql_hyperparameters(manifest).with_seed(args.seed);
    config = match args.preset {
        Preset::Paper => config,
        Preset::Small => config.with_hidden(64).with_batch_size(64).with_steps(5_000),
    };
    if let Some(v) = steps {
        config = config.with_steps(v);
    }
    if let Some(v) = args.batch_size {
        config = config.with_batch_size(v);
    }
    // QDT's --set overrides its DT; the CQL stage keeps the dataset's CQL settings.
    if args.method == Algorithm::Cql {
        config = apply_overrides(config, &args.overrides)?;
    }
    if config.steps == 0 || config.batch_size == 0 || config.n_actions == 0 {
        bail!("--steps, --batch-size and n_actions must be positive");
    }
    Ok(config)
}

/// `train --set`, on the configuration of `--method`.
fn apply_overrides<C: Serialize + DeserializeOwned>(config: C, overrides: &[String]) -> Result<C> {
    qtbench::overrides::apply_overrides(config, overrides, "field").map_err(|e| anyhow::anyhow!(e))
}

/// Drops log lines written after the checkpoint at `steps_done` (by an interrupted run), so a
/// resumed run's log has each step once.
fn truncate_log(path: &Path, steps_done: usize) -> Result<()> {
    let Ok(text) = fs::read_to_string(path) else {
        return Ok(());
    };
    let kept: String = text
        .lines()
        .filter(|line| {
            let v: serde_json::Value = serde_json::from_str(line).unwrap_or_default();
            match v["kind"].as_str() {
                Some("train") => v["metrics"]["step"]
                    .as_u64()
                    .is_some_and(|s| (s as usize) < steps_done),
                Some("eval" | "critic") => {
                    v["step"].as_u64().is_some_and(|s| s as usize <= steps_done)
                }
                _ => false,
            }
        })
        .flat_map(|line| [line, "\n"])
        .collect();
    Ok(write_atomic(path, kept.as_bytes())?)
}

/// `line` for the reader (above the progress bar, or on stderr when it is hidden) and `record`
/// as one JSON line of the log.
fn emit(
    bar: &ProgressBar,
    log: &mut fs::File,
    line: &str,
    record: serde_json::Value,
) -> Result<()> {
    if bar.is_hidden() {
        eprintln!("{line}");
    } else {
        bar.println(line);
    }
    Ok(writeln!(log, "{record}")?)
}

/// Dataset windows the critic report is computed on at every evaluation (the same ones
/// throughout a run, and for every run on the same dataset).
const CRITIC_PROBE_WINDOWS: usize = 256;
const CRITIC_PROBE_SEED: u64 = 0x5EED_C817;

/// Policy actions per state in QDT's value estimate V(s) (Yamagata et al.: 10).
const QDT_VALUE_SAMPLES: usize = 10;

/// How V(s) is estimated, recorded beside every QDT run and naming the relabelling's cache
/// file, so a stage relabelled another way is relabelled again.
const QDT_VALUE_ESTIMATE: &str = "mean-twin-q-10-policy-samples";

/// What one training step reports: its log record, the progress bar's message and the
/// recording's scalars.
struct StepReport {
    metrics: serde_json::Value,
    message: String,
    #[cfg_attr(not(feature = "rerun"), allow(dead_code))]
    scalars: Vec<(&'static str, f64)>,
}

/// A diagnostic line after an evaluation (the critic probe).
struct Diagnostic {
    line: String,
    record: serde_json::Value,
    #[cfg_attr(not(feature = "rerun"), allow(dead_code))]
    scalars: Vec<(&'static str, f64)>,
}

/// `value` to `digits` decimals, or "n/a" where the probe has nothing to measure it on (no
/// terminal-ended window, as on maze2d).
fn shown(value: f64, digits: usize) -> String {
    if value.is_finite() {
        format!("{value:.digits$}")
    } else {
        "n/a".to_string()
    }
}

/// The critic probe's line, log record and recording scalars.
fn critic_diagnostic(report: &CriticReport, has_critic: bool) -> Diagnostic {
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
trait Learner {
    /// Gradient steps done.
    fn step(&self) -> usize;
    /// One gradient step on the batch drawn for this step from the run's seed (so a resumed
    /// run draws the batches the interrupted one would have).
    fn train_step(&mut self) -> StepReport;
    /// The evaluation protocol every method shares; `on_step` sees every environment step's
    /// observations.
    fn evaluate(&self, on_step: &mut dyn FnMut(usize, &[Vec<f32>])) -> Result<EvalResult>;
    /// Diagnostics after an evaluation, if the method has any.
    fn diagnose(&self) -> Option<Diagnostic>;
    fn save(&self, summary: &RunSummary, dir: &Path) -> Result<()>;
}

/// The evaluation protocol: episodes, reset seeds and horizon are the same for every method
/// of a (dataset, seed); the transformer fields only matter to the transformers.
fn eval_config(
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
struct TransformerLearner {
    trainer: QtTrainer,
    sampler: WindowSampler,
    probe: CriticProbe,
    eval: EvalConfig,
    manifest: Manifest,
    device: Device,
}

impl TransformerLearner {
    fn open(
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
        let (trainer, summary) = if ckpt_dir.exists() && !restart {
            let (trainer, summary) = checkpoint::load(config, s, a, &device, ckpt_dir)?;
            (trainer, Some(summary))
        } else {
            (QtTrainer::new(config.clone(), s, a, &device), None)
        };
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

    fn evaluate(&self, on_step: &mut dyn FnMut(usize, &[Vec<f32>])) -> Result<EvalResult> {
        let (policy, critic) = self.trainer.inference_models();
        let critic = critic.filter(|_| self.trainer.config.infer_with_q);
        Ok(evaluate(
            &policy,
            critic.as_ref(),
            self.sampler.normalizer(),
            &self.manifest.reference_scores,
            &self.eval,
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

/// CQL on single transitions.
struct CqlLearner {
    trainer: CqlTrainer,
    sampler: TransitionSampler,
    /// The critic probe on the windows QT's small preset probes (each position one state).
    probe: CriticProbe,
    eval: EvalConfig,
    manifest: Manifest,
    device: Device,
}

impl CqlLearner {
    fn open(
        config: &CqlConfig,
        dataset: &Dataset,
        episodes: usize,
        ckpt_dir: &Path,
        restart: bool,
        device: &Device,
    ) -> Result<(Self, Option<RunSummary>)> {
        let manifest = dataset.manifest.clone();
        let device = device.clone();
        let (s, a) = (manifest.observation_dim, manifest.action_dim);
        let (trainer, summary) = if ckpt_dir.exists() && !restart {
            let (trainer, summary) = checkpoint::load_cql(config, s, a, &device, ckpt_dir)?;
            (trainer, Some(summary))
        } else {
            (CqlTrainer::new(config.clone(), s, a, &device), None)
        };
        let task = task_hyperparameters(&manifest);
        let windows = QtConfig::cpu_small(Method::Qt)
            .with_rtg_scale(task.rtg_scale)
            .with_delayed_reward(config.delayed_reward)
            .sampler_config();
        let probe = CriticProbe::new(
            &WindowSampler::new(dataset, windows, config.seed),
            config.discount as f32,
            CRITIC_PROBE_WINDOWS,
            CRITIC_PROBE_SEED,
        );
        Ok((
            Self {
                trainer,
                sampler: TransitionSampler::new(&dataset.transitions, config.delayed_reward),
                probe,
                eval: eval_config(&manifest, episodes, config.seed, None),
                manifest,
                device,
            },
            summary,
        ))
    }
}

impl Learner for CqlLearner {
    fn step(&self) -> usize {
        self.trainer.step
    }

    fn train_step(&mut self) -> StepReport {
        let config = &self.trainer.config;
        let mut rng = ChaCha8Rng::seed_from_u64(
            config
                .seed
                .wrapping_mul(1_000_003)
                .wrapping_add(self.trainer.step as u64),
        );
        let batch = self.sampler.sample(&mut rng, config.batch_size);
        let m = self.trainer.train_step(&batch);
        StepReport {
            metrics: serde_json::to_value(m).expect("serialisable"),
            message: format!(
                "Q data {:.2} π(s) {:.2} π(s′) {:.2} rand {:.2} gap {:.2} α {:.3} α′ {:.2}",
                m.average_qf1,
                m.cql_q1_current_actions,
                m.cql_q1_next_actions,
                m.cql_q1_rand,
                m.cql_qf1_diff,
                m.alpha,
                m.alpha_prime
            ),
            scalars: vec![
                ("train/critic_loss", m.qf1_loss),
                ("train/mean_q", m.average_qf1),
                ("train/cql_q1_current_actions", m.cql_q1_current_actions),
                ("train/cql_q1_next_actions", m.cql_q1_next_actions),
                ("train/cql_q1_rand", m.cql_q1_rand),
                ("train/cql_gap", m.cql_qf1_diff),
                ("train/alpha", m.alpha),
                ("train/alpha_prime", m.alpha_prime),
                ("train/policy_loss", m.policy_loss),
            ],
        }
    }

    fn evaluate(&self, on_step: &mut dyn FnMut(usize, &[Vec<f32>])) -> Result<EvalResult> {
        let (actor, _) = self.trainer.inference_models();
        Ok(evaluate_actor(
            &actor,
            self.sampler.normalizer(),
            &self.manifest.reference_scores,
            &self.eval,
            &self.device,
            on_step,
        )?)
    }

    fn diagnose(&self) -> Option<Diagnostic> {
        let (actor, critic) = self.trainer.inference_models();
        let report = self
            .probe
            .report_state_policy(&actor, &critic, &self.device);
        Some(critic_diagnostic(&report, true))
    }

    fn save(&self, summary: &RunSummary, dir: &Path) -> Result<()> {
        Ok(checkpoint::save_cql(&self.trainer, summary, dir)?)
    }
}

/// Where and how long one run trains.
struct RunPlan<'a> {
    out: &'a Path,
    label: String,
    steps: usize,
    eval_every: usize,
    /// The run's full configuration, written into `result.json`.
    config: serde_json::Value,
    /// Extra `result.json` fields (QDT: its CQL stage).
    extra: serde_json::Value,
    record: Option<&'a Path>,
    /// Candidate RTGs, to name them in the evaluation line (none for CQL).
    rtg_targets: Vec<f32>,
}

/// The loop every method shares: train, log every 10 steps, evaluate and checkpoint every
/// `eval_every` steps and at the end, then write `result.json` atomically.
fn drive(
    learner: &mut dyn Learner,
    summary: RunSummary,
    plan: &RunPlan,
    manifest: &Manifest,
) -> Result<RunSummary> {
    let mut summary = summary;
    let log_path = plan.out.join("log.jsonl");
    let mut log = OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .with_context(|| format!("opening {}", log_path.display()))?;
    #[cfg(feature = "rerun")]
    let rec = match plan.record {
        Some(path) => {
            let rec = rerun::RecordingStreamBuilder::new("qtbench-train").save(path)?;
            if manifest.env_id.starts_with("maze2d-") {
                let env = qtbench_envs::make_maze2d(&manifest.env_id)?;
                qtbench_envs::rerun_scene::log_maze(&rec, "maze", env.layout())?;
            }
            Some(rec)
        }
        None => None,
    };
    #[cfg(not(feature = "rerun"))]
    {
        if plan.record.is_some() {
            bail!("this build has no rerun support; rebuild with the default `rerun` feature");
        }
    }

    let bar = ProgressBar::new(plan.steps as u64).with_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} {per_sec} eta {eta} {msg}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar.set_prefix(plan.label.clone());
    bar.set_position(learner.step() as u64);
    let mut mark = Instant::now();
    while learner.step() < plan.steps {
        let report = learner.train_step();
        let done = learner.step();
        if done.is_multiple_of(10) || done == plan.steps {
            bar.set_position(done as u64);
            bar.set_message(report.message);
            writeln!(
                log,
                "{}",
                serde_json::json!({"kind": "train", "metrics": report.metrics})
            )?;
            #[cfg(feature = "rerun")]
            if let Some(rec) = &rec {
                rec.set_time_sequence("step", done as i64);
                for (name, value) in &report.scalars {
                    rec.log(*name, &rerun::Scalars::single(*value))?;
                }
            }
        }
        if done.is_multiple_of(plan.eval_every) || done == plan.steps {
            let mut positions: Vec<Vec<[f32; 2]>> = Vec::new();
            let result = learner.evaluate(&mut |_, obs| {
                positions.resize(obs.len(), Vec::new());
                for (e, o) in obs.iter().enumerate() {
                    positions[e].push([o[0], o[1]]);
                }
            })?;
            let mut line = format!(
                "step {done}: return {:.2}, normalised {:.1} ± {:.1}",
                result.mean_return, result.mean_normalized, result.stderr_normalized
            );
            if result.chosen_candidates.len() > 1 {
                let pairs: Vec<String> = plan
                    .rtg_targets
                    .iter()
                    .zip(&result.chosen_candidates)
                    .map(|(target, count)| format!("{target}: {count}"))
                    .collect();
                line.push_str(&format!(
                    "; steps per RTG candidate {{{}}}",
                    pairs.join(", ")
                ));
            }
            emit(
                &bar,
                &mut log,
                &line,
                serde_json::json!({"kind": "eval", "step": done, "result": result}),
            )?;
            #[cfg(feature = "rerun")]
            if let Some(rec) = &rec {
                rec.set_time_sequence("step", done as i64);
                rec.log(
                    "eval/normalized_score",
                    &rerun::Scalars::single(result.mean_normalized),
                )?;
                if manifest.env_id.starts_with("maze2d-") {
                    let strips: Vec<Vec<[f32; 3]>> = positions
                        .iter()
                        .map(|p| p.iter().map(|q| [q[0], q[1], 0.0]).collect())
                        .collect();
                    rec.log("eval/trajectories", &rerun::LineStrips3D::new(strips))?;
                }
            }
            if done == plan.steps {
                // The last evaluation's paths (maze2d: x, y; bodies: the first two observation
                // entries, torso height and pitch), for `ablate --record`.
                let paths = serde_json::json!({
                    "env_id": manifest.env_id,
                    "step": done,
                    "episodes": positions,
                });
                write_atomic(
                    &plan.out.join("last_eval_paths.json"),
                    &serde_json::to_vec(&paths)?,
                )?;
            }
            if let Some(diagnostic) = learner.diagnose() {
                emit(
                    &bar,
                    &mut log,
                    &format!("step {done}: {}", diagnostic.line),
                    serde_json::json!({"kind": "critic", "step": done, "report": diagnostic.record}),
                )?;
                #[cfg(feature = "rerun")]
                if let Some(rec) = &rec {
                    for (name, value) in &diagnostic.scalars {
                        rec.log(*name, &rerun::Scalars::single(*value))?;
                    }
                }
            }
            let better = summary
                .best
                .as_ref()
                .is_none_or(|(_, b)| result.mean_normalized > b.mean_normalized);
            if better {
                summary.best = Some((done, result.clone()));
            }
            summary.last = Some((done, result.clone()));
            summary.evaluations.push((done, result));
            summary.train_seconds += mark.elapsed().as_secs_f64();
            mark = Instant::now();
            learner.save(&summary, &plan.out.join("checkpoint"))?;
        }
    }
    bar.finish_and_clear();
    summary.steps = plan.steps;
    let mut result = serde_json::json!({ "config": plan.config, "summary": summary });
    if let (Some(fields), Some(extra)) = (result.as_object_mut(), plan.extra.as_object()) {
        fields.extend(extra.clone());
    }
    write_atomic(
        &plan.out.join("result.json"),
        &serde_json::to_vec_pretty(&result)?,
    )?;
    Ok(summary)
}

/// A resumed run's summary (its log cut back to the checkpoint), or a fresh one (its old log
/// removed).
fn start_summary(
    resumed: Option<RunSummary>,
    out: &Path,
    step: usize,
    manifest: &Manifest,
    method: Algorithm,
    seed: u64,
    steps: usize,
) -> Result<RunSummary> {
    let log_path = out.join("log.jsonl");
    match resumed {
        Some(summary) => {
            eprintln!("resuming {} at step {step}", out.display());
            truncate_log(&log_path, step)?;
            Ok(summary)
        }
        None => {
            if log_path.exists() {
                fs::remove_file(&log_path)?;
            }
            Ok(RunSummary {
                dataset: manifest.dataset.clone(),
                env_id: manifest.env_id.clone(),
                method: Some(method.name().to_string()),
                seed,
                steps,
                ..RunSummary::default()
            })
        }
    }
}

fn resume_hint(out: &Path) -> String {
    format!(
        "resuming {} (pass --restart to start over, or choose another --out)",
        out.display()
    )
}

/// The CQL run for this dataset, configuration and evaluation settings: reused when finished,
/// resumed when interrupted, trained otherwise, in `<cache-dir>/cql/<dataset>-<key>-s<seed>`
/// where the key hashes the dataset's sha256, the configuration and the evaluation settings.
#[allow(clippy::too_many_arguments)]
fn cql_stage(
    args: &Args,
    dataset: &Dataset,
    config: &CqlConfig,
    eval_every: usize,
    record: Option<&Path>,
    restart: bool,
    device: &Device,
) -> Result<(PathBuf, RunSummary)> {
    let manifest = &dataset.manifest;
    let mut key = serde_json::json!({
        "dataset_sha256": manifest.sha256,
        "config": config,
        "eval_episodes": args.eval_episodes,
        "eval_every": eval_every,
    });
    // Results are reproducible per device: a stage trained elsewhere is another stage (cpu
    // stays out of the key, which keeps the keys of stages trained before `--device`).
    if args.device != DeviceChoice::Cpu {
        key["device"] = serde_json::json!(args.device.to_string());
    }
    let key = &sha256_hex(key.to_string().as_bytes())[..16];
    let dir = args
        .cache_dir
        .join("cql")
        .join(format!("{}-{key}-s{}", manifest.dataset, config.seed));
    fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    // One process trains a stage at a time (e.g. `ablate --jobs 2` starting a QDT cell while
    // its CQL cell still trains); the others wait here, then reuse it. The OS releases the
    // lock when its holder dies.
    let lock_path = dir.join("lock");
    let lock = fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&lock_path)
        .with_context(|| format!("opening {}", lock_path.display()))?;
    lock.lock()
        .with_context(|| format!("locking {}", lock_path.display()))?;
    let result_path = dir.join("result.json");
    if result_path.exists() && !restart {
        let result: serde_json::Value = serde_json::from_slice(&fs::read(&result_path)?)
            .with_context(|| format!("reading {}", result_path.display()))?;
        let summary: RunSummary = serde_json::from_value(result["summary"].clone())
            .with_context(|| format!("reading {}", result_path.display()))?;
        eprintln!("CQL: reusing the finished run in {}", dir.display());
        return Ok((dir, summary));
    }
    let (mut learner, resumed) = CqlLearner::open(
        config,
        dataset,
        args.eval_episodes,
        &dir.join("checkpoint"),
        restart,
        device,
    )
    .with_context(|| resume_hint(&dir))?;
    let summary = start_summary(
        resumed,
        &dir,
        learner.step(),
        manifest,
        Algorithm::Cql,
        config.seed,
        config.steps,
    )?;
    let plan = RunPlan {
        out: &dir,
        label: format!("CQL {}", manifest.dataset),
        steps: config.steps,
        eval_every,
        config: serde_json::to_value(config)?,
        extra: serde_json::json!({
            "dataset_sha256": manifest.sha256,
            "device": args.device.to_string(),
        }),
        record,
        rtg_targets: Vec::new(),
    };
    let summary = drive(&mut learner, summary, &plan, manifest)?;
    Ok((dir, summary))
}

/// QDT's returns-to-go from the finished CQL stage in `stage` (cached there).
fn relabelled_returns(
    stage: &Path,
    dataset: &Dataset,
    config: &CqlConfig,
    device: &Device,
) -> Result<Vec<f32>> {
    let path = stage.join(format!("relabelled_rtg-{QDT_VALUE_ESTIMATE}.f32le"));
    let n = dataset.transitions.len();
    if let Ok(bytes) = fs::read(&path) {
        if bytes.len() == 4 * n {
            return Ok(bytes
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect());
        }
    }
    let (s, a) = (
        dataset.manifest.observation_dim,
        dataset.manifest.action_dim,
    );
    let (trainer, _): (CqlTrainer, RunSummary) =
        checkpoint::load_cql(config, s, a, device, &stage.join("checkpoint"))
            .with_context(|| format!("loading the CQL stage in {}", stage.display()))?;
    let (actor, critic) = trainer.inference_models();
    let sampler = TransitionSampler::new(&dataset.transitions, config.delayed_reward);
    eprintln!("QDT: relabelling {n} returns-to-go with the CQL value");
    let values = state_values(
        &actor,
        &critic,
        sampler.states(),
        s,
        QDT_VALUE_SAMPLES,
        config.seed ^ 0x0d7_5a3e,
        device,
    );
    let rtg = relabel_returns(
        &dataset.transitions.rewards,
        &dataset.trajectories(),
        &values,
    );
    let bytes: Vec<u8> = rtg.iter().flat_map(|v| v.to_le_bytes()).collect();
    write_atomic(&path, &bytes)?;
    Ok(rtg)
}

fn raised_returns(dataset: &Dataset, relabelled: &[f32]) -> (usize, f64) {
    qtbench_agent::qdt::raised_returns(
        &dataset.transitions.rewards,
        &dataset.trajectories(),
        relabelled,
    )
}

fn print_result(
    manifest: &Manifest,
    method: Algorithm,
    seed: u64,
    summary: &RunSummary,
    out: &Path,
) {
    let (ls, last) = summary.last.as_ref().expect("at least one evaluation");
    let (bs, best) = summary.best.as_ref().expect("at least one evaluation");
    println!(
        "{} {} seed {seed}: last (step {ls}) {:.1} ± {:.1}, best (step {bs}, selected on evaluation returns) {:.1} ± {:.1} -> {}",
        manifest.dataset,
        method.name().to_uppercase(),
        last.mean_normalized,
        last.stderr_normalized,
        best.mean_normalized,
        best.stderr_normalized,
        out.display()
    );
}

fn main() -> Result<()> {
    let args = Args::parse();
    qtbench_agent::keep_freed_tensor_memory();
    qtbench_agent::on_tensor_threads(|| run(args))
}

fn run(args: Args) -> Result<()> {
    if args.method != Algorithm::Qdt {
        if let Some(flag) = [
            ("--cql-steps", args.cql_steps.is_some()),
            ("--cql-eval-every", args.cql_eval_every.is_some()),
        ]
        .into_iter()
        .find_map(|(flag, given)| given.then_some(flag))
        {
            bail!(
                "{flag} sets QDT's CQL stage; --method {} has none (use --steps and --eval-every)",
                args.method.name()
            );
        }
    }
    if args.eval_every == Some(0) || args.cql_eval_every == Some(0) || args.cql_steps == Some(0) {
        bail!("--eval-every, --cql-eval-every and --cql-steps must be positive");
    }
    let device = args.device.device().map_err(|e| anyhow::anyhow!(e))?;
    let dataset = qtbench_datasets::load(&args.dataset)
        .with_context(|| format!("loading dataset {}", args.dataset.display()))?;
    let manifest = dataset.manifest.clone();
    let out = args.out.clone().unwrap_or_else(|| {
        PathBuf::from("results/train").join(format!(
            "{}-{}-s{}",
            manifest.dataset,
            args.method.name(),
            args.seed
        ))
    });
    fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;

    if args.method == Algorithm::Cql {
        let config = cql_config_from(&args, &manifest, args.steps)?;
        let eval_every = args.eval_every.unwrap_or((config.steps / 5).max(1));
        let (stage, summary) = cql_stage(
            &args,
            &dataset,
            &config,
            eval_every,
            args.record.as_deref(),
            args.restart,
            &device,
        )?;
        if stage != out {
            for name in ["result.json", "log.jsonl"] {
                let bytes = fs::read(stage.join(name))?;
                write_atomic(&out.join(name), &bytes)?;
            }
        }
        print_result(&manifest, args.method, config.seed, &summary, &out);
        return Ok(());
    }

    let config = config_from(&args, &manifest)?;
    let (relabelled, extra) = if args.method == Algorithm::Qdt {
        let cql = cql_config_from(&args, &manifest, args.cql_steps.or(args.steps))?;
        let eval_every = match (args.cql_eval_every, args.eval_every) {
            (Some(every), _) => every,
            // The transformer's evaluation points, at the same fractions of the stage.
            (None, Some(every)) => {
                let scaled = every as u128 * cql.steps as u128 / config.steps.max(1) as u128;
                (scaled as usize).max(1)
            }
            (None, None) => (cql.steps / 5).max(1),
        };
        let (stage, _) = cql_stage(&args, &dataset, &cql, eval_every, None, false, &device)?;
        let rtg = relabelled_returns(&stage, &dataset, &cql, &device)?;
        let raised = raised_returns(&dataset, &rtg);
        let fraction = raised.0 as f64 / rtg.len().max(1) as f64;
        eprintln!(
            "QDT: the CQL value raised {} of {} returns-to-go ({:.2} %; mean raise of those {:.2})",
            raised.0,
            rtg.len(),
            100.0 * fraction,
            raised.1
        );
        let extra = serde_json::json!({ "cql_stage": {
            "dir": stage,
            "config": cql,
            "eval_every": eval_every,
            "value_estimate": QDT_VALUE_ESTIMATE,
            "raised_returns": raised.0,
            "raised_fraction": fraction,
            "mean_raise": raised.1,
        } });
        (Some(rtg), extra)
    } else {
        (None, serde_json::json!({}))
    };
    let mut extra = extra;
    extra["device"] = serde_json::json!(args.device.to_string());
    let (mut learner, resumed) = TransformerLearner::open(
        &config,
        &dataset,
        relabelled,
        args.eval_episodes,
        &out.join("checkpoint"),
        args.restart,
        &device,
    )
    .with_context(|| resume_hint(&out))?;
    let summary = start_summary(
        resumed,
        &out,
        learner.step(),
        &manifest,
        args.method,
        config.seed,
        config.steps,
    )?;
    let plan = RunPlan {
        out: &out,
        label: format!("{} {}", args.method.name().to_uppercase(), manifest.dataset),
        steps: config.steps,
        eval_every: args.eval_every.unwrap_or((config.steps / 5).max(1)),
        config: serde_json::to_value(&config)?,
        extra,
        record: args.record.as_deref(),
        rtg_targets: config.rtg_targets.clone(),
    };
    let summary = drive(&mut learner, summary, &plan, &manifest)?;
    print_result(&manifest, args.method, config.seed, &summary, &out);
    Ok(())
}
