//! `train`'s command line and the configurations it gives: one place where every flag and
//! `--set` override is turned into a method's configuration.

use std::path::PathBuf;

use anyhow::{bail, Result};
use clap::builder::{PossibleValue, PossibleValuesParser, TypedValueParser};
use clap::{Parser, ValueEnum};
use qtbench_agent::precision::MatmulPrecision;
use qtbench_agent::presets::{
    cql_hyperparameters, iql_hyperparameters, is_locomotion, task_hyperparameters,
    td3bc_hyperparameters, SMALL_DENSE_LOCOMOTION_ETA, SMALL_LOCOMOTION_CRITIC_HIDDEN,
};
use qtbench_agent::targets::TargetKind;
use qtbench_agent::{CqlConfig, DeviceChoice, IqlConfig, Method, QtConfig, Selection, Td3BcConfig};
use qtbench_datasets::Manifest;

use super::paper_schedule::PaperSchedule;
use serde::{de::DeserializeOwned, Serialize};

/// `--method`: the workspace's method names, each with its line in `--help`.
fn method_parser() -> impl clap::builder::TypedValueParser<Value = Method> {
    let described = Method::ALL.map(|method| {
        let help = match method {
            Method::Qt => "Q-value regularised transformer",
            Method::Dt => "Decision Transformer",
            Method::Bc => "Behaviour cloning (the transformer without return tokens)",
            Method::Cql => "Conservative Q-learning (CORL's)",
            Method::Qdt => {
                "Q-learning Decision Transformer: CQL, relabelled returns-to-go, then DT"
            }
            Method::Td3Bc => "TD3 with behaviour cloning (CORL's)",
            Method::Iql => "Implicit Q-learning (CORL's)",
        };
        PossibleValue::new(method.as_str()).help(help)
    });
    PossibleValuesParser::new(described)
        .map(|name| name.parse::<Method>().expect("a listed method"))
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub(crate) enum Preset {
    /// The paper's network (H 256, 4 layers, 4 heads, K 20, batch 256).
    Paper,
    /// CPU-sized: H 64, 2 layers, 1 head, K 10, batch 64.
    Small,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub(crate) enum Target {
    NStep,
    NStepOfficial,
    OneStep,
}

/// Train QT (or the DT / BC baselines) on a qtbench dataset, evaluating as it goes.
///
/// Writes <out>/log.jsonl (losses and evaluations), <out>/checkpoint/ (resumable) and
/// <out>/result.json (last and best evaluation, labelled) atomically.
#[derive(Debug, Parser)]
#[command(version, long_version = crate::provenance::LONG_VERSION, about, long_about)]
pub struct Args {
    /// Dataset directory written by `collect` (e.g. data/maze2d-umaze-v1).
    #[arg(long)]
    pub(crate) dataset: PathBuf,
    /// Where to compute: cpu (burn-flex), ndarray (the deprecated burn-ndarray, for
    /// comparison), cuda[:N], vulkan[:N], vulkan:cpu (a software Vulkan such as Mesa's
    /// lavapipe), wgpu[:N] or wgpu:cpu (WGSL shaders on whichever graphics API wgpu finds).
    /// All but cpu need qtbench built with the cargo feature of that name. Off the
    /// host, the policy learns on one batch (no micro-batches) and dropout masks are drawn on
    /// the device; results are reproducible per device and seed.
    #[arg(long, default_value = "cpu")]
    pub(crate) device: DeviceChoice,
    /// qt, dt, bc, cql, qdt, td3bc or iql. DT and BC (and QDT's DT) train as the Decision Transformer
    /// paper does: AdamW lr 1e-4, weight decay 1e-4, grad-norm clip 0.25, linear warm-up over
    /// 10k steps (a tenth of the run below 100k steps), then a constant rate. QT: the official
    /// code's Adam (coupled L2 1e-4) at 3e-4 on the official cosine (T_max 500k steps, stepped
    /// every 1000), grad-norm clip from the paper's Table 9. CQL: CORL's `cql.py` defaults
    /// (policy lr 3e-5, Q lr 3e-4, τ 5e-3, 10 sampled actions, α 10; maze2d its Lagrange
    /// version with action gap 5, as CORL's maze2d configs). QDT: a CQL run (cached, see
    /// --cache-dir), returns-to-go relabelled with its value, then DT. TD3+BC: CORL's
    /// `td3_bc.py` (α 2.5, lr 3e-4, target noise 0.2 clipped at 0.5, the actor and targets
    /// every 2nd step, τ 5e-3). IQL: CORL's `iql.py` (expectile 0.7, β 3 with weights clipped
    /// at 100, lr 3e-4 with the actor's cosine schedule, τ 5e-3; its per-dataset configs, e.g.
    /// hopper's deterministic actor).
    #[arg(long, default_value = "qt", value_parser = method_parser())]
    pub(crate) method: Method,
    /// How the linear layers multiply on the host: f32, or bf16 (operands rounded to bf16,
    /// products and sums f32; needs a CPU with AVX512-BF16). Attention's products, the
    /// parameters and the optimiser stay f32. Recorded in result.json; the default output
    /// directory ends in -bf16. Its effect on learning: docs/benchmarks.md.
    #[arg(long, default_value = "f32")]
    pub(crate) precision: MatmulPrecision,
    /// Network sizes; small on the locomotion bodies: QT's critics 3×256 (as the quick
    /// tables); CQL small: 3×64 actor and critics, batch 64; CQL paper: CORL's 3×256, batch 256;
    /// TD3+BC and IQL small: 2×64, batch 64; paper: CORL's 2×256, batch 256.
    #[arg(long, value_enum, default_value = "small")]
    pub(crate) preset: Preset,
    /// Gradient steps [default: 50000 with --preset paper (CQL, TD3+BC, IQL: CORL's 1M), 5000 with
    /// small].
    #[arg(long)]
    pub(crate) steps: Option<usize>,
    /// QDT: gradient steps of its CQL stage [default: as --steps].
    #[arg(long)]
    pub(crate) cql_steps: Option<usize>,
    /// QDT: evaluate its CQL stage every this many steps [default: --eval-every scaled from
    /// --steps to --cql-steps], so that a `--method cql` run with the same steps and
    /// evaluations is the same cached stage.
    #[arg(long)]
    pub(crate) cql_eval_every: Option<usize>,
    /// Where CQL runs live, keyed by dataset sha256, configuration and evaluation settings,
    /// so `--method cql` and every `--method qdt` of the same (dataset, seed) share one.
    #[arg(long, default_value = "results/cache")]
    pub(crate) cache_dir: PathBuf,
    /// η of the Q term [default: the paper's Table 9 per-task value; 0.01 for delayed-reward
    /// data, the paper's sparse-reward setting (Table 10)]. With --preset small on dense
    /// locomotion data the paper's η collapses the policy at CPU budgets; the quick tables
    /// use 0.1 (train warns).
    #[arg(long)]
    pub(crate) eta: Option<f64>,
    /// Global gradient-norm clip [default: QT Table 9 per task; DT and BC 0.25].
    #[arg(long)]
    pub(crate) grad_norm: Option<f64>,
    #[arg(long)]
    pub(crate) batch_size: Option<usize>,
    #[arg(long)]
    pub(crate) context: Option<usize>,
    /// Slices of each batch the policy update runs on, each with its own autodiff graph, side
    /// by side on several threads (the batch's gradient up to summation order; results do
    /// not depend on the thread count, but do on this number) [default: 2].
    #[arg(long)]
    pub(crate) micro_batches: Option<usize>,
    #[arg(long, value_enum, default_value = "n-step")]
    pub(crate) target: Target,
    /// Weight of the next-state prediction loss from the action tokens (the official QT code
    /// uses 1; the paper does not mention it).
    #[arg(long, default_value_t = 0.0)]
    pub(crate) state_loss_weight: f64,
    /// Train without the critic's Q term (components ablation).
    #[arg(long)]
    pub(crate) no_train_q: bool,
    /// Do not choose among RTG candidates by Q at inference (components ablation).
    #[arg(long)]
    pub(crate) no_infer_q: bool,
    /// Sample the inference action from softmax(Q) instead of taking the argmax.
    #[arg(long)]
    pub(crate) softmax: bool,
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// Evaluate (and checkpoint) every this many steps [default: steps / 5].
    #[arg(long)]
    pub(crate) eval_every: Option<usize>,
    #[arg(long, default_value_t = 10)]
    pub(crate) eval_episodes: usize,
    /// Evaluate in this environment instead of the dataset's own (a maze2d id of the same maze,
    /// e.g. `maze2d-umaze-stitch-v0`: D4RL-style data judged on the stitching tasks); scores are
    /// normalised by its reference scores, computed here. Recorded in result.json.
    #[arg(long, value_name = "ENV_ID")]
    pub(crate) eval_env: Option<String>,
    /// Also evaluate on the official QT code's schedule: this many short evaluations spread
    /// evenly over the run (⌈i · steps / N⌉ for i = 1..N; the official runs make 51 on maze2d
    /// and 101 on the bodies), each on new start states, logged as `paper_eval` and kept in
    /// result.json apart from the main evaluations; their best is the paper's statistic.
    /// They leave training as it is.
    #[arg(long, value_name = "N")]
    pub(crate) paper_evals: Option<usize>,
    /// Episodes of each of those evaluations (the official code's 10).
    #[arg(long, default_value_t = 10)]
    pub(crate) paper_eval_episodes: usize,
    /// Output directory [default: results/train/<dataset>-<method>-s<seed>].
    #[arg(long)]
    pub(crate) out: Option<PathBuf>,
    /// Start over even if <out>/checkpoint exists (by default a run resumes).
    #[arg(long)]
    pub(crate) restart: bool,
    /// Write training curves and the last evaluation's trajectories to this .rrd file.
    #[arg(long, value_name = "FILE.rrd")]
    pub(crate) record: Option<PathBuf>,
    /// Override any configuration field after every other flag, as FIELD=VALUE with VALUE in
    /// JSON (e.g. `--set lr_decay=false --set ema_start=200 --set critic_hidden=256`); the
    /// fields are those `result.json` lists under "config". Repeatable.
    #[arg(long = "set", value_name = "FIELD=VALUE")]
    pub(crate) overrides: Vec<String>,
}

impl Args {
    /// The official schedule `--paper-evals` asks for, checked.
    pub(crate) fn paper_schedule(&self) -> Result<Option<PaperSchedule>> {
        self.paper_evals
            .map(|n| PaperSchedule::new(n, self.paper_eval_episodes))
            .transpose()
    }
}

pub(crate) fn config_from(args: &Args, manifest: &Manifest) -> Result<QtConfig> {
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
    // The small preset on a body takes the quick tables' critic width; the paper's η stays the
    // default (runs named by their η rely on it) but is called out, since it collapses a small
    // policy at CPU budgets.
    if matches!(args.preset, Preset::Small) && is_locomotion(manifest) {
        config = config.with_critic_hidden(SMALL_LOCOMOTION_CRITIC_HIDDEN);
        if !task.delayed_reward && method == Method::Qt && args.eta.is_none() {
            eprintln!(
                "warning: η {} is the paper's Table 9 value, tuned for 100k steps at paper size; \
                 at CPU budgets it collapses the small policy (docs/findings.md). The quick \
                 tables train with --eta {SMALL_DENSE_LOCOMOTION_ETA}, chosen on tuning seeds.",
                task.eta
            );
        }
    }
    if let Some(v) = args.steps {
        config = config.with_steps(v);
    }
    // DT and BC train as the Decision Transformer paper does (after the run length is known:
    // the warm-up scales with it); the flags below still override.
    config = config.with_baseline_optimisation();
    if let Some(v) = args.eta {
        config = config.with_eta(v);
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
    // One check of every field, whether a flag (--eta) or an override (--set eta=…) set it.
    config.validate().map_err(invalid)?;
    Ok(config.normalized())
}

/// What the transition methods' configurations (CQL, TD3+BC, IQL) share, so one builder,
/// [`transition_config`], serves all three.
pub(crate) trait TransitionConfig: Serialize + DeserializeOwned + Sized {
    fn seeded(self, seed: u64) -> Self;
    fn sized(self, hidden: usize, batch_size: usize) -> Self;
    fn steps(self, steps: usize) -> Self;
    fn batch(self, batch_size: usize) -> Self;
    fn check(&self) -> Result<(), String>;
}

/// The builders burn's `Config` derive gives every one of them.
macro_rules! transition_config {
    ($($config:ty),*) => {$(
        impl TransitionConfig for $config {
            fn seeded(self, seed: u64) -> Self {
                self.with_seed(seed)
            }
            fn sized(self, hidden: usize, batch_size: usize) -> Self {
                self.with_hidden(hidden).with_batch_size(batch_size)
            }
            fn steps(self, steps: usize) -> Self {
                self.with_steps(steps)
            }
            fn batch(self, batch_size: usize) -> Self {
                self.with_batch_size(batch_size)
            }
            fn check(&self) -> Result<(), String> {
                self.validate()
            }
        }
    )*};
}
transition_config!(CqlConfig, Td3BcConfig, IqlConfig);

/// A transition method's configuration: the dataset's `defaults` (CORL's), the preset's sizes,
/// then the flags that apply to it. When the run is this method's own (`own`: not QDT's CQL
/// stage) the transformer's flags are refused and `--set` applies to it.
fn transition_config<C: TransitionConfig>(
    args: &Args,
    defaults: C,
    steps: Option<usize>,
    own: bool,
) -> Result<C> {
    if own {
        refuse_transformer_flags(args)?;
    }
    let mut config = defaults.seeded(args.seed);
    config = match args.preset {
        Preset::Paper => config,
        Preset::Small => config.sized(64, 64).steps(5_000),
    };
    if let Some(v) = steps {
        config = config.steps(v);
    }
    if let Some(v) = args.batch_size {
        config = config.batch(v);
    }
    if own {
        config = apply_overrides(config, &args.overrides)?;
    }
    config.check().map_err(invalid)?;
    Ok(config)
}

/// CQL's configuration: CORL's defaults for the dataset (maze2d: the Lagrange version). For
/// QDT's CQL stage `--set` overrides its DT, and the stage keeps the dataset's CQL settings.
pub(crate) fn cql_config_from(
    args: &Args,
    manifest: &Manifest,
    steps: Option<usize>,
) -> Result<CqlConfig> {
    let own = args.method == Method::Cql;
    transition_config(args, cql_hyperparameters(manifest), steps, own)
}

/// TD3+BC's configuration: CORL's defaults.
pub(crate) fn td3bc_config_from(args: &Args, manifest: &Manifest) -> Result<Td3BcConfig> {
    transition_config(args, td3bc_hyperparameters(manifest), args.steps, true)
}

/// IQL's configuration: CORL's configs for the dataset.
pub(crate) fn iql_config_from(args: &Args, manifest: &Manifest) -> Result<IqlConfig> {
    transition_config(args, iql_hyperparameters(manifest), args.steps, true)
}

/// A Markovian method (CQL, TD3+BC, IQL) refuses the transformer's flags by name.
fn refuse_transformer_flags(args: &Args) -> Result<()> {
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
    match qt_only.iter().find(|(_, given)| *given) {
        Some((flag, _)) => bail!(
            "{flag} is a transformer setting; --method {} does not use it",
            args.method.as_str()
        ),
        None => Ok(()),
    }
}

/// A configuration field out of its range, named as the flags and `--set` name it.
fn invalid(message: String) -> anyhow::Error {
    anyhow::anyhow!("invalid configuration: {message} (a flag or `--set FIELD=VALUE` set it)")
}

/// `train --set`, on the configuration of `--method`.
pub(crate) fn apply_overrides<C: Serialize + DeserializeOwned>(
    config: C,
    overrides: &[String],
) -> Result<C> {
    crate::overrides::apply_overrides(config, overrides, "field").map_err(|e| anyhow::anyhow!(e))
}
