//! `train`'s run: the checks before it, then each method's path through the loop.

use std::fs;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use qtbench_agent::precision::{set_matmul_precision, MatmulPrecision};
use qtbench_agent::{IqlTrainer, Method, Td3BcTrainer};
use qtbench_datasets::format::write_atomic;
use qtbench_datasets::Manifest;

use super::args::*;
use super::cql_stage::*;
use super::driver::*;
use super::learner::*;
use super::plan::RunPlan;
use super::summary::RunSummary;

pub(crate) fn print_result(
    manifest: &Manifest,
    method: Method,
    seed: u64,
    summary: &RunSummary,
    out: &Path,
) {
    let (ls, last) = summary.last.as_ref().expect("at least one evaluation");
    let (bs, best) = summary.best.as_ref().expect("at least one evaluation");
    let paper = summary.paper_best().map_or(String::new(), |(step, best)| {
        format!(
            ", paper-style best (step {step}, best of {} evaluations of {} episodes) {:.1} ± {:.1}",
            summary.paper_evaluations.len(),
            best.episode_lengths.len(),
            best.mean_normalized,
            best.stderr_normalized
        )
    });
    println!(
        "{} {} seed {seed}: last (step {ls}) {:.1} ± {:.1}, best (step {bs}, selected on evaluation returns) {:.1} ± {:.1}{paper} -> {}",
        manifest.dataset,
        method.as_str().to_uppercase(),
        last.mean_normalized,
        last.stderr_normalized,
        best.mean_normalized,
        best.stderr_normalized,
        out.display()
    );
}

/// What `result.json` records of where and how a run computed.
fn run_extra(args: &Args) -> serde_json::Value {
    let mut extra = serde_json::json!({
        "device": args.device.to_string(),
        "matmul_precision": args.precision,
        "code": crate::provenance::code_json(),
    });
    if let Some(env_id) = &args.eval_env {
        extra["eval_env"] = serde_json::json!(env_id);
    }
    extra
}

/// What every method's run reads: the arguments, the data, where it writes, where it computes.
struct RunContext<'a> {
    args: &'a Args,
    dataset: &'a qtbench_datasets::Dataset,
    out: &'a Path,
    device: &'a burn::tensor::Device,
}

/// Trains and evaluates the run `args` describes, resuming it from its checkpoint if it has one.
pub fn run(args: Args) -> Result<()> {
    refuse_misplaced_flags(&args)?;
    let device = args.device.device().map_err(|e| anyhow::anyhow!(e))?;
    args.precision
        .supported_on(args.device)
        .map_err(|e| anyhow::anyhow!(e))?;
    set_matmul_precision(args.precision).map_err(|e| anyhow::anyhow!(e))?;
    let mut dataset = qtbench_datasets::load(&args.dataset)
        .with_context(|| format!("loading dataset {}", args.dataset.display()))?;
    if let Some(env_id) = &args.eval_env {
        evaluate_elsewhere(&mut dataset.manifest, env_id)?;
    }
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| default_out(&args, &dataset.manifest));
    fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let run = RunContext {
        args: &args,
        dataset: &dataset,
        out: &out,
        device: &device,
    };
    let manifest = &dataset.manifest;
    match args.method {
        Method::Cql => train_cql(&run),
        Method::Td3Bc => {
            let config = td3bc_config_from(&args, manifest)?;
            train_transitions::<Td3BcTrainer>(&run, "TD3+BC", &config, config.steps, config.seed)
        }
        Method::Iql => {
            let config = iql_config_from(&args, manifest)?;
            train_transitions::<IqlTrainer>(&run, "IQL", &config, config.steps, config.seed)
        }
        Method::Qt | Method::Dt | Method::Bc | Method::Qdt => train_transformer(&run),
    }
}

/// Points `manifest`'s evaluation at `env_id` (its reference scores with it), refused unless
/// it is a maze2d environment of the same maze the data were collected in.
fn evaluate_elsewhere(manifest: &mut Manifest, env_id: &str) -> Result<()> {
    let (Ok(there), Ok(here)) = (
        qtbench_envs::make_maze2d(env_id.trim_end_matches(qtbench_datasets::DELAYED_SUFFIX)),
        qtbench_envs::make_maze2d(
            manifest
                .env_id
                .trim_end_matches(qtbench_datasets::DELAYED_SUFFIX),
        ),
    ) else {
        bail!(
            "--eval-env {env_id}: both it and the dataset's {} must be maze2d environments",
            manifest.env_id
        );
    };
    if there.layout().name != here.layout().name
        || there.reward_kind() != here.reward_kind()
        || env_id.ends_with(qtbench_datasets::DELAYED_SUFFIX)
            != manifest.env_id.ends_with(qtbench_datasets::DELAYED_SUFFIX)
    {
        bail!(
            "--eval-env {env_id}: not the maze and reward of the dataset's {}",
            manifest.env_id
        );
    }
    manifest.reference_scores = qtbench_datasets::reference_scores(env_id)?;
    manifest.env_id = env_id.to_string();
    Ok(())
}

/// Flags that belong to another method, and schedules that cannot run.
fn refuse_misplaced_flags(args: &Args) -> Result<()> {
    if args.method != Method::Qdt {
        if let Some(flag) = [
            ("--cql-steps", args.cql_steps.is_some()),
            ("--cql-eval-every", args.cql_eval_every.is_some()),
        ]
        .into_iter()
        .find_map(|(flag, given)| given.then_some(flag))
        {
            bail!(
                "{flag} sets QDT's CQL stage; --method {} has none (use --steps and --eval-every)",
                args.method.as_str()
            );
        }
    }
    if args.eval_every == Some(0) || args.cql_eval_every == Some(0) || args.cql_steps == Some(0) {
        bail!("--eval-every, --cql-eval-every and --cql-steps must be positive");
    }
    args.paper_schedule()?;
    Ok(())
}

/// `results/train/<dataset>-<method>-s<seed>[-bf16]`.
fn default_out(args: &Args, manifest: &Manifest) -> PathBuf {
    let precision = match args.precision {
        MatmulPrecision::F32 => "",
        MatmulPrecision::Bf16 => "-bf16",
    };
    PathBuf::from("results/train").join(format!(
        "{}-{}-s{}{precision}",
        manifest.dataset,
        args.method.as_str(),
        args.seed
    ))
}

/// CQL runs as the cached stage QDT shares, then copies the stage's result and log.
fn train_cql(run: &RunContext) -> Result<()> {
    let (args, manifest) = (run.args, &run.dataset.manifest);
    let config = cql_config_from(args, manifest, args.steps)?;
    let eval_every = args.eval_every.unwrap_or((config.steps / 5).max(1));
    let (stage, summary) = cql_stage(
        args,
        run.dataset,
        &config,
        eval_every,
        args.paper_schedule()?,
        args.record.as_deref(),
        args.restart,
        run.device,
    )?;
    if stage != run.out {
        for name in ["result.json", "log.jsonl"] {
            let bytes = fs::read(stage.join(name))?;
            write_atomic(&run.out.join(name), &bytes)?;
        }
        // The last evaluation's paths, for recordings, where the stage kept them.
        if let Ok(bytes) = fs::read(stage.join("last_eval_paths.json")) {
            write_atomic(&run.out.join("last_eval_paths.json"), &bytes)?;
        }
    }
    print_result(manifest, args.method, config.seed, &summary, run.out);
    Ok(())
}

/// TD3+BC or IQL through the loop every method shares.
fn train_transitions<T: TransitionTrainer>(
    run: &RunContext,
    label: &str,
    config: &T::Config,
    steps: usize,
    seed: u64,
) -> Result<()> {
    let (args, manifest) = (run.args, &run.dataset.manifest);
    let (mut learner, resumed) = TransitionLearner::<T>::open(
        config,
        run.dataset,
        args.eval_episodes,
        &run.out.join("checkpoint"),
        args.restart,
        run.device,
    )
    .with_context(|| resume_hint(run.out))?;
    let plan = RunPlan {
        out: run.out,
        label: format!("{label} {}", manifest.dataset),
        steps,
        eval_every: args.eval_every.unwrap_or((steps / 5).max(1)),
        paper: args.paper_schedule()?,
        seed,
        config: serde_json::to_value(config)?,
        extra: run_extra(args),
        record: args.record.as_deref(),
        rtg_targets: Vec::new(),
    };
    train_to_end(&mut learner, resumed, &plan, args, manifest, seed)
}

/// QT, DT, BC, and QDT (its CQL stage and relabelling first, then its DT).
fn train_transformer(run: &RunContext) -> Result<()> {
    let (args, manifest) = (run.args, &run.dataset.manifest);
    let config = config_from(args, manifest)?;
    let (relabelled, mut extra) = match args.method {
        Method::Qdt => {
            let (rtg, stage) = qdt_relabelling(run, &config)?;
            (Some(rtg), stage)
        }
        _ => (None, serde_json::json!({})),
    };
    for (key, value) in run_extra(args).as_object().expect("an object") {
        extra[key] = value.clone();
    }
    let (mut learner, resumed) = TransformerLearner::open(
        &config,
        run.dataset,
        relabelled,
        args.eval_episodes,
        &run.out.join("checkpoint"),
        args.restart,
        run.device,
    )
    .with_context(|| resume_hint(run.out))?;
    let plan = RunPlan {
        out: run.out,
        label: format!(
            "{} {}",
            args.method.as_str().to_uppercase(),
            manifest.dataset
        ),
        steps: config.steps,
        eval_every: args.eval_every.unwrap_or((config.steps / 5).max(1)),
        paper: args.paper_schedule()?,
        seed: config.seed,
        config: serde_json::to_value(&config)?,
        extra,
        record: args.record.as_deref(),
        rtg_targets: config.rtg_targets.clone(),
    };
    train_to_end(&mut learner, resumed, &plan, args, manifest, config.seed)
}

/// QDT's CQL stage (cached and shared with the CQL run of the same data and seed) and the
/// returns-to-go it relabels, with what `result.json` records of it.
fn qdt_relabelling(
    run: &RunContext,
    config: &qtbench_agent::QtConfig,
) -> Result<(Vec<f32>, serde_json::Value)> {
    let (args, dataset) = (run.args, run.dataset);
    let cql = cql_config_from(args, &dataset.manifest, args.cql_steps.or(args.steps))?;
    let eval_every = match (args.cql_eval_every, args.eval_every) {
        (Some(every), _) => every,
        // The transformer's evaluation points, at the same fractions of the stage.
        (None, Some(every)) => {
            let scaled = every as u128 * cql.steps as u128 / config.steps.max(1) as u128;
            (scaled as usize).max(1)
        }
        (None, None) => (cql.steps / 5).max(1),
    };
    // The stage is QDT's value, not the run reported: the official schedule evaluates its DT.
    let (stage, _) = cql_stage(
        args, dataset, &cql, eval_every, None, None, false, run.device,
    )?;
    let rtg = relabelled_returns(&stage, dataset, &cql, run.device)?;
    let raised = raised_returns(dataset, &rtg);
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
    Ok((rtg, extra))
}

/// Trains `learner` (from the checkpoint's summary `resumed`, if one was found) through the
/// loop every method shares to `plan.steps`, and prints its last and best evaluation.
fn train_to_end(
    learner: &mut dyn Learner,
    resumed: Option<RunSummary>,
    plan: &RunPlan,
    args: &Args,
    manifest: &Manifest,
    seed: u64,
) -> Result<()> {
    let summary = start_summary(
        resumed,
        plan.out,
        learner.step(),
        manifest,
        args.method,
        seed,
        plan.steps,
    )?;
    let summary = drive(learner, summary, plan, manifest)?;
    print_result(manifest, args.method, seed, &summary, plan.out);
    Ok(())
}
