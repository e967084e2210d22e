//! `train`: train QT, DT, BC, CQL, QDT, TD3+BC or IQL on a dataset and evaluate it in the dataset's
//! environment. Every method runs through the same loop (`driver::drive`): the same evaluation
//! protocol and seeds, JSON-lines log, checkpoints, resume and `result.json`.

mod args;
mod cql_stage;
mod driver;
mod learner;

use std::fs;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use qtbench_agent::precision::{set_matmul_precision, MatmulPrecision};
use qtbench_datasets::format::write_atomic;
use qtbench_datasets::Manifest;

pub use args::Args;
use args::*;
use cql_stage::*;
use driver::*;
use learner::*;

pub(crate) fn print_result(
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

/// What `result.json` records of where and how a run computed.
fn run_extra(args: &Args) -> serde_json::Value {
    serde_json::json!({
        "device": args.device.to_string(),
        "matmul_precision": args.precision,
    })
}

pub fn run(args: Args) -> Result<()> {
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
    args.precision
        .supported_on(args.device)
        .map_err(|e| anyhow::anyhow!(e))?;
    set_matmul_precision(args.precision).map_err(|e| anyhow::anyhow!(e))?;
    let dataset = qtbench_datasets::load(&args.dataset)
        .with_context(|| format!("loading dataset {}", args.dataset.display()))?;
    let manifest = dataset.manifest.clone();
    let out = args.out.clone().unwrap_or_else(|| {
        let precision = match args.precision {
            MatmulPrecision::F32 => "",
            MatmulPrecision::Bf16 => "-bf16",
        };
        PathBuf::from("results/train").join(format!(
            "{}-{}-s{}{precision}",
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

    // TD3+BC and IQL: the loop's plan for a Markovian method.
    let markovian = |label: &str, config: serde_json::Value, steps: usize| RunPlan {
        out: &out,
        label: format!("{label} {}", manifest.dataset),
        steps,
        eval_every: args.eval_every.unwrap_or((steps / 5).max(1)),
        config,
        extra: run_extra(&args),
        record: args.record.as_deref(),
        rtg_targets: Vec::new(),
    };
    let (ckpt, episodes) = (out.join("checkpoint"), args.eval_episodes);
    if args.method == Algorithm::Td3Bc {
        let config = td3bc_config_from(&args, &manifest)?;
        let (mut learner, resumed) =
            Td3BcLearner::open(&config, &dataset, episodes, &ckpt, args.restart, &device)
                .with_context(|| resume_hint(&out))?;
        let plan = markovian("TD3+BC", serde_json::to_value(&config)?, config.steps);
        return train_to_end(&mut learner, resumed, &plan, &args, &manifest, config.seed);
    }
    if args.method == Algorithm::Iql {
        let config = iql_config_from(&args, &manifest)?;
        let (mut learner, resumed) =
            IqlLearner::open(&config, &dataset, episodes, &ckpt, args.restart, &device)
                .with_context(|| resume_hint(&out))?;
        let plan = markovian("IQL", serde_json::to_value(&config)?, config.steps);
        return train_to_end(&mut learner, resumed, &plan, &args, &manifest, config.seed);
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
    for (key, value) in run_extra(&args).as_object().expect("an object") {
        extra[key] = value.clone();
    }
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
    train_to_end(&mut learner, resumed, &plan, &args, &manifest, config.seed)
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
