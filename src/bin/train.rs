//! `train`: train QT, DT or BC on a dataset and evaluate it in the dataset's environment.

use std::fs::{self, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use burn::tensor::Device;
use clap::{Parser, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use qtbench_agent::checkpoint;
use qtbench_agent::presets::task_hyperparameters;
use qtbench_agent::targets::TargetKind;
use qtbench_agent::{
    evaluate, CriticProbe, EvalConfig, EvalResult, Method, QtConfig, QtTrainer, Selection,
    WindowSampler,
};
use qtbench_datasets::format::write_atomic;
use serde::{Deserialize, Serialize};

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
    /// qt, dt or bc. DT and BC train as the Decision Transformer paper does: AdamW lr 1e-4,
    /// weight decay 1e-4, grad-norm clip 0.25, linear warm-up over 10k steps (a tenth of the
    /// run below 100k steps), then a constant rate. QT: the official code's Adam (coupled L2
    /// 1e-4) at 3e-4 on the official cosine (T_max 500k steps, stepped every 1000), grad-norm
    /// clip from the paper's Table 9.
    #[arg(long, default_value = "qt")]
    method: Method,
    #[arg(long, value_enum, default_value = "small")]
    preset: Preset,
    /// Gradient steps [default: 50000 with --preset paper, 5000 with small].
    #[arg(long)]
    steps: Option<usize>,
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
    method: Option<Method>,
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

fn config_from(args: &Args, manifest: &qtbench_datasets::Manifest) -> Result<QtConfig> {
    let mut config = match args.preset {
        Preset::Paper => QtConfig::for_method(args.method),
        Preset::Small => QtConfig::cpu_small(args.method).with_steps(5_000),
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

/// `FIELD=VALUE` overrides on the configuration's JSON form, so every field (present and
/// future) can be set without a flag of its own; unknown fields and ill-typed values are errors.
fn apply_overrides(config: QtConfig, overrides: &[String]) -> Result<QtConfig> {
    if overrides.is_empty() {
        return Ok(config);
    }
    let mut value = serde_json::to_value(&config)?;
    for item in overrides {
        let Some((field, raw)) = item.split_once('=') else {
            bail!("--set expects FIELD=VALUE, got `{item}`");
        };
        let fields = value
            .as_object_mut()
            .expect("the configuration is a JSON object");
        if !fields.contains_key(field) {
            let mut known: Vec<&str> = fields.keys().map(String::as_str).collect();
            known.sort_unstable();
            bail!(
                "--set: unknown field `{field}`; known: {}",
                known.join(", ")
            );
        }
        // A bare word that is not JSON is taken as a string (e.g. `target=one-step`).
        let parsed = serde_json::from_str(raw)
            .unwrap_or_else(|_| serde_json::Value::String(raw.to_string()));
        fields.insert(field.to_string(), parsed);
    }
    serde_json::from_value(value).context("--set: a value does not fit its field's type")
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

fn main() -> Result<()> {
    let args = Args::parse();
    qtbench_agent::keep_freed_tensor_memory();
    qtbench_agent::on_tensor_threads(|| run(args))
}

fn run(args: Args) -> Result<()> {
    let dataset = qtbench_datasets::load(&args.dataset)
        .with_context(|| format!("loading dataset {}", args.dataset.display()))?;
    let manifest = dataset.manifest.clone();
    let config = config_from(&args, &manifest)?;
    let out = args.out.clone().unwrap_or_else(|| {
        PathBuf::from("results/train").join(format!(
            "{}-{}-s{}",
            manifest.dataset,
            format!("{:?}", config.method).to_lowercase(),
            config.seed
        ))
    });
    fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let device = Device::flex();
    let (s, a) = (manifest.observation_dim, manifest.action_dim);
    let ckpt_dir = out.join("checkpoint");
    let log_path = out.join("log.jsonl");

    let (mut trainer, mut summary) = if ckpt_dir.exists() && !args.restart {
        let (trainer, summary): (QtTrainer, RunSummary) =
            checkpoint::load(&config, s, a, &device, &ckpt_dir).with_context(|| {
                format!(
                    "resuming {} (pass --restart to start over, or choose another --out)",
                    out.display()
                )
            })?;
        eprintln!("resuming {} at step {}", out.display(), trainer.step);
        truncate_log(&log_path, trainer.step)?;
        (trainer, summary)
    } else {
        if log_path.exists() {
            fs::remove_file(&log_path)?;
        }
        let summary = RunSummary {
            dataset: manifest.dataset.clone(),
            env_id: manifest.env_id.clone(),
            method: Some(config.method),
            seed: config.seed,
            steps: config.steps,
            ..RunSummary::default()
        };
        (QtTrainer::new(config.clone(), s, a, &device), summary)
    };
    let mut sampler = WindowSampler::new(&dataset, config.sampler_config(), config.seed);
    let eval_config = EvalConfig {
        env_id: manifest.env_id.clone(),
        episodes: args.eval_episodes,
        seed: 1_000 + config.seed * 100,
        context: config.context,
        max_timestep: config.max_timestep,
        rtg_targets: config.rtg_targets.clone(),
        rtg_scale: config.rtg_scale,
        selection: config.selection,
        delayed_reward: config.delayed_reward,
    };
    let probe = CriticProbe::new(
        &sampler,
        config.discount,
        CRITIC_PROBE_WINDOWS,
        CRITIC_PROBE_SEED,
    );
    let eval_every = args.eval_every.unwrap_or((config.steps / 5).max(1));
    let mut log = OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .with_context(|| format!("opening {}", log_path.display()))?;
    #[cfg(feature = "rerun")]
    let rec = match &args.record {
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
    if args.record.is_some() {
        bail!("this build has no rerun support; rebuild with the default `rerun` feature");
    }

    let bar = ProgressBar::new(config.steps as u64).with_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} {per_sec} eta {eta} {msg}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar.set_prefix(format!("{:?} {}", config.method, manifest.dataset));
    bar.set_position(trainer.step as u64);
    let mut mark = Instant::now();
    while trainer.step < config.steps {
        // Batches are drawn per step from a generator seeded by (seed, step): resuming
        // repeats exactly the batches the interrupted run would have drawn.
        sampler.reseed(
            config
                .seed
                .wrapping_mul(1_000_003)
                .wrapping_add(trainer.step as u64),
        );
        let batch = sampler.sample(config.batch_size);
        let m = trainer.train_step(&batch);
        let done = trainer.step;
        if done % 10 == 0 || done == config.steps {
            bar.set_position(done as u64);
            bar.set_message(format!(
                "bc {:.4} critic {:.3} Q {:.2}",
                m.bc_loss, m.critic_loss, m.mean_q
            ));
            writeln!(
                log,
                "{}",
                serde_json::json!({"kind": "train", "metrics": m})
            )?;
            #[cfg(feature = "rerun")]
            if let Some(rec) = &rec {
                rec.set_time_sequence("step", done as i64);
                rec.log("train/bc_loss", &rerun::Scalars::single(m.bc_loss))?;
                rec.log("train/critic_loss", &rerun::Scalars::single(m.critic_loss))?;
                rec.log("train/mean_q", &rerun::Scalars::single(m.mean_q))?;
                if config.state_loss_weight > 0.0 {
                    rec.log("train/state_loss", &rerun::Scalars::single(m.state_loss))?;
                }
            }
        }
        if done % eval_every == 0 || done == config.steps {
            let (policy, critic) = trainer.inference_models();
            let critic_for_report = critic.clone();
            let critic = critic.filter(|_| config.infer_with_q);
            let mut positions: Vec<Vec<[f32; 2]>> = vec![Vec::new(); eval_config.episodes];
            let result = evaluate(
                &policy,
                critic.as_ref(),
                sampler.normalizer(),
                &manifest.reference_scores,
                &eval_config,
                &device,
                |_, obs| {
                    for (e, o) in obs.iter().enumerate() {
                        positions[e].push([o[0], o[1]]);
                    }
                },
            )?;
            let mut line = format!(
                "step {done}: return {:.2}, normalised {:.1} ± {:.1}",
                result.mean_return, result.mean_normalized, result.stderr_normalized
            );
            if result.chosen_candidates.len() > 1 {
                let pairs: Vec<String> = config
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
            {
                let report = probe.report(&policy, critic_for_report.as_ref(), &device);
                let line = if critic_for_report.is_none() {
                    format!(
                        "step {done}: action RMS gap to the data {:.3}",
                        report.action_rms_gap
                    )
                } else {
                    format!(
                    "step {done}: Q at data {:.1} (MC return {:.1}, over-estimate on terminal-ended {:.1}, corr {:.2}), at policy {:.1}, at zero {:.1}; action RMS gap {:.3}",
                    report.q_data,
                    report.mc_return,
                    report.overestimate_terminal,
                    report.q_mc_correlation,
                    report.q_policy,
                    report.q_zero,
                    report.action_rms_gap
                )
                };
                emit(
                    &bar,
                    &mut log,
                    &line,
                    serde_json::json!({"kind": "critic", "step": done, "report": report}),
                )?;
                #[cfg(feature = "rerun")]
                if let Some(rec) = &rec {
                    for (name, value) in [
                        ("q_data", report.q_data),
                        ("q_policy", report.q_policy),
                        ("mc_return", report.mc_return),
                        ("action_rms_gap", report.action_rms_gap),
                    ]
                    .into_iter()
                    .filter(|(_, value)| value.is_finite())
                    {
                        rec.log(format!("critic/{name}"), &rerun::Scalars::single(value))?;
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
            checkpoint::save(&trainer, &summary, &ckpt_dir)?;
        }
    }
    bar.finish_and_clear();
    summary.steps = config.steps;
    let result = serde_json::json!({ "config": config, "summary": summary });
    write_atomic(
        &out.join("result.json"),
        &serde_json::to_vec_pretty(&result)?,
    )?;
    let (ls, last) = summary.last.as_ref().expect("at least one evaluation");
    let (bs, best) = summary.best.as_ref().expect("at least one evaluation");
    println!(
        "{} {:?} seed {}: last (step {ls}) {:.1} ± {:.1}, best (step {bs}, selected on evaluation returns) {:.1} ± {:.1} -> {}",
        manifest.dataset,
        config.method,
        config.seed,
        last.mean_normalized,
        last.stderr_normalized,
        best.mean_normalized,
        best.stderr_normalized,
        out.display()
    );
    Ok(())
}
