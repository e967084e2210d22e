//! The CQL run a `--method cql` run and every `--method qdt` of the same (dataset, seed) share,
//! cached and locked, and QDT's relabelled returns-to-go from it.

use std::fs::{self};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use burn::tensor::Device;
use qtbench_agent::checkpoint;
use qtbench_agent::precision::MatmulPrecision;
use qtbench_agent::qdt::{relabel_returns, state_values};
use qtbench_agent::{CqlConfig, CqlTrainer, DeviceChoice, TransitionSampler};
use qtbench_datasets::format::{sha256_hex, write_atomic};
use qtbench_datasets::Dataset;

use super::args::Args;
use super::driver::{drive, resume_hint, start_summary};
use super::learner::{Learner, TransitionLearner};
use super::paper_schedule::PaperSchedule;
use super::plan::RunPlan;
use super::summary::RunSummary;
use qtbench_agent::Method;

/// Policy actions per state in QDT's value estimate V(s) (Yamagata et al.: 10).
pub(crate) const QDT_VALUE_SAMPLES: usize = 10;

/// How V(s) is estimated, recorded beside every QDT run and naming the relabelling's cache
/// file, so a stage relabelled another way is relabelled again.
pub(crate) const QDT_VALUE_ESTIMATE: &str = "mean-twin-q-10-policy-samples";

/// The CQL run for this dataset, configuration and evaluation settings: reused when finished,
/// resumed when interrupted, trained otherwise, in `<cache-dir>/cql/<dataset>-<key>-s<seed>`
/// where the key hashes the dataset's sha256, the configuration and the evaluation settings.
#[allow(clippy::too_many_arguments)]
pub(crate) fn cql_stage(
    args: &Args,
    dataset: &Dataset,
    config: &CqlConfig,
    eval_every: usize,
    paper: Option<PaperSchedule>,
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
    // A stage evaluated on the official schedule too is another stage (none stays out of the
    // key, which keeps the keys of stages cached before the schedule existed).
    if let Some(paper) = paper {
        key["paper_schedule"] = serde_json::json!(paper);
    }
    // Likewise a stage evaluated in another environment (`--eval-env`).
    if let Some(env_id) = &args.eval_env {
        key["eval_env"] = serde_json::json!(env_id);
    }
    // Results are reproducible per device: a stage trained elsewhere is another stage (cpu
    // stays out of the key, which keeps the keys of stages trained before `--device`).
    if args.device != DeviceChoice::Cpu {
        key["device"] = serde_json::json!(args.device.to_string());
    }
    // Likewise a stage trained with bf16 products (f32 stays out of the key).
    if args.precision != MatmulPrecision::F32 {
        key["matmul_precision"] = serde_json::json!(args.precision);
    }
    // A stage another version of the training code made is another stage: a QDT run's record
    // names one code for both of its stages.
    key["training_code"] = serde_json::json!(crate::provenance::TRAINING_CODE);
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
    let (mut learner, resumed) = TransitionLearner::<CqlTrainer>::open(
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
        Method::Cql,
        config.seed,
        config.steps,
    )?;
    let plan = RunPlan {
        out: &dir,
        label: format!("CQL {}", manifest.dataset),
        steps: config.steps,
        eval_every,
        paper,
        seed: config.seed,
        config: serde_json::to_value(config)?,
        extra: serde_json::json!({
            "dataset_sha256": manifest.sha256,
            "device": args.device.to_string(),
            "matmul_precision": args.precision,
            "code": crate::provenance::code_json(),
        }),
        record,
        rtg_targets: Vec::new(),
    };
    let summary = drive(&mut learner, summary, &plan, manifest)?;
    Ok((dir, summary))
}

/// QDT's returns-to-go from the finished CQL stage in `stage` (cached there).
pub(crate) fn relabelled_returns(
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
        checkpoint::load(config, s, a, device, &stage.join("checkpoint"))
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

pub(crate) fn raised_returns(dataset: &Dataset, relabelled: &[f32]) -> (usize, f64) {
    qtbench_agent::qdt::raised_returns(
        &dataset.transitions.rewards,
        &dataset.trajectories(),
        relabelled,
    )
}
