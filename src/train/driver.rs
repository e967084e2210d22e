//! The loop every method shares: logging, evaluation schedule, checkpoints, resume and
//! `result.json`.

use std::fs::{self, OpenOptions};
use std::io::Write;
use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use qtbench_agent::precision::{matmul_precision, MatmulPrecision};
use qtbench_agent::EvalResult;
use qtbench_datasets::format::write_atomic;
use qtbench_datasets::Manifest;
use serde::{Deserialize, Serialize};

use super::args::Algorithm;
use super::learner::Learner;

/// What `result.json` holds, and what a checkpoint carries between runs.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub(crate) struct RunSummary {
    pub(crate) dataset: String,
    pub(crate) env_id: String,
    /// qt, dt, bc, cql, qdt, td3bc or iql.
    pub(crate) method: Option<String>,
    pub(crate) seed: u64,
    pub(crate) steps: usize,
    pub(crate) evaluations: Vec<(usize, EvalResult)>,
    /// The last evaluation (the number to report).
    pub(crate) last: Option<(usize, EvalResult)>,
    /// The best evaluation over training (model selection on test returns, as the paper
    /// reports it; labelled as such).
    pub(crate) best: Option<(usize, EvalResult)>,
    pub(crate) train_seconds: f64,
    /// How the linear layers multiplied (absent: f32, as every run before bf16 existed).
    #[serde(default, skip_serializing_if = "is_f32")]
    pub(crate) matmul_precision: MatmulPrecision,
}

fn is_f32(precision: &MatmulPrecision) -> bool {
    *precision == MatmulPrecision::F32
}

/// Drops log lines written after the checkpoint at `steps_done` (by an interrupted run), so a
/// resumed run's log has each step once.
pub(crate) fn truncate_log(path: &Path, steps_done: usize) -> Result<()> {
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
pub(crate) fn emit(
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

/// Where and how long one run trains.
pub(crate) struct RunPlan<'a> {
    pub(crate) out: &'a Path,
    pub(crate) label: String,
    pub(crate) steps: usize,
    pub(crate) eval_every: usize,
    /// The run's full configuration, written into `result.json`.
    pub(crate) config: serde_json::Value,
    /// Extra `result.json` fields (QDT: its CQL stage).
    pub(crate) extra: serde_json::Value,
    pub(crate) record: Option<&'a Path>,
    /// Candidate RTGs, to name them in the evaluation line (none for CQL).
    pub(crate) rtg_targets: Vec<f32>,
}

/// The loop every method shares: train, log every 10 steps, evaluate and checkpoint every
/// `eval_every` steps and at the end, then write `result.json` atomically.
pub(crate) fn drive(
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
            anyhow::bail!(
                "this build has no rerun support; rebuild with the default `rerun` feature"
            );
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
/// removed); a checkpoint trained at another matmul precision is refused, not mixed.
pub(crate) fn start_summary(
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
            let now = matmul_precision();
            if summary.matmul_precision != now {
                anyhow::bail!(
                    "{} was trained with --precision {}, this run asks for {now}",
                    out.display(),
                    summary.matmul_precision
                );
            }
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
                matmul_precision: matmul_precision(),
                ..RunSummary::default()
            })
        }
    }
}

pub(crate) fn resume_hint(out: &Path) -> String {
    format!(
        "resuming {} (pass --restart to start over, or choose another --out)",
        out.display()
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_resumed_log_keeps_each_step_before_its_checkpoint_once() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("log.jsonl");
        let lines = [
            r#"{"kind":"train","metrics":{"step":9}}"#,
            r#"{"kind":"eval","step":10,"result":{}}"#,
            r#"{"kind":"critic","step":10,"report":{}}"#,
            // Written after the checkpoint at step 10 by the interrupted run:
            r#"{"kind":"train","metrics":{"step":10}}"#,
            r#"{"kind":"train","metrics":{"step":19}}"#,
            r#"{"kind":"eval","step":20,"result":{}}"#,
            "half a line",
        ];
        fs::write(&path, lines.join("\n")).unwrap();
        truncate_log(&path, 10).unwrap();
        let kept = fs::read_to_string(&path).unwrap();
        assert_eq!(kept, format!("{}\n", lines[..3].join("\n")));
        // No log yet: nothing to cut.
        truncate_log(&dir.path().join("none.jsonl"), 10).unwrap();
    }
}
