//! The loop every method shares: logging, evaluation schedule, checkpoints, resume and
//! `result.json`.

use std::fs;
use std::path::Path;
use std::time::Instant;

use anyhow::Result;
use qtbench_agent::precision::matmul_precision;
use qtbench_agent::EvalResult;
use qtbench_datasets::format::write_atomic;
use qtbench_datasets::Manifest;

use super::learner::{Episodes, Learner};
use super::plan::RunPlan;
use super::sinks::RunSinks;
use super::summary::RunSummary;
use qtbench_agent::Method;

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
                Some("eval" | "paper_eval" | "critic") => {
                    v["step"].as_u64().is_some_and(|s| s as usize <= steps_done)
                }
                _ => false,
            }
        })
        .flat_map(|line| [line, "\n"])
        .collect();
    Ok(write_atomic(path, kept.as_bytes())?)
}

/// The loop every method shares: train, log every 10 steps, evaluate and checkpoint every
/// `eval_every` steps and at the end, then write `result.json` atomically. The official
/// schedule's evaluations (`plan.paper`) run before the main one of the same step, so the
/// checkpoint after it holds them; they neither checkpoint nor probe the critic, and no
/// evaluation touches what training draws, so they leave the run's training as it was.
pub(crate) fn drive(
    learner: &mut dyn Learner,
    summary: RunSummary,
    plan: &RunPlan,
    manifest: &Manifest,
) -> Result<RunSummary> {
    let mut summary = summary;
    let mut sinks = RunSinks::open(plan, manifest, learner.step())?;
    // The official schedule's steps still ahead (a resumed run's summary has the others).
    let mut paper_steps: Vec<(usize, usize)> = plan
        .paper
        .map(|p| p.steps(plan.steps))
        .unwrap_or_default()
        .into_iter()
        .enumerate()
        .filter(|&(_, step)| step > learner.step())
        .rev()
        .collect();
    let mut mark = Instant::now();
    while learner.step() < plan.steps {
        let report = learner.train_step();
        let done = learner.step();
        if done.is_multiple_of(10) || done == plan.steps {
            sinks.train(done, report)?;
        }
        if let (Some(schedule), Some(&(index, step))) = (plan.paper, paper_steps.last()) {
            if step == done {
                paper_steps.pop();
                let started = Instant::now();
                let episodes = Episodes {
                    count: schedule.episodes,
                    first_seed: schedule.first_seed(plan.seed, index),
                };
                let result = learner.evaluate(Some(episodes), &mut |_, _| {})?;
                sinks.paper_evaluation(done, &result)?;
                summary.paper_evaluations.push((done, result));
                summary.paper_evaluation_seconds += started.elapsed().as_secs_f64();
            }
        }
        if done.is_multiple_of(plan.eval_every) || done == plan.steps {
            let mut paths: Vec<Vec<[f32; 2]>> = Vec::new();
            let result = learner.evaluate(None, &mut |_, obs| {
                paths.resize(obs.len(), Vec::new());
                for (e, o) in obs.iter().enumerate() {
                    paths[e].push([o[0], o[1]]);
                }
            })?;
            sinks.evaluation(done, &evaluation_line(done, &result, plan), &result, &paths)?;
            if done == plan.steps {
                write_last_paths(plan, manifest, done, &paths)?;
            }
            if let Some(diagnostic) = learner.diagnose() {
                sinks.diagnostic(done, &diagnostic)?;
            }
            summary.record(done, result);
            summary.train_seconds += mark.elapsed().as_secs_f64();
            mark = Instant::now();
            learner.save(&summary, &plan.out.join("checkpoint"))?;
        }
    }
    sinks.finish();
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

/// The evaluation's line: return, normalised score, and how often each RTG candidate acted.
fn evaluation_line(step: usize, result: &EvalResult, plan: &RunPlan) -> String {
    let mut line = format!(
        "step {step}: return {:.2}, normalised {:.1} ± {:.1}",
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
    line
}

/// The last evaluation's paths (maze2d: x, y; bodies: the first two observation entries,
/// torso height and pitch), for `ablate --record`.
fn write_last_paths(
    plan: &RunPlan,
    manifest: &Manifest,
    step: usize,
    paths: &[Vec<[f32; 2]>],
) -> Result<()> {
    let paths = serde_json::json!({
        "env_id": manifest.env_id,
        "step": step,
        "episodes": paths,
    });
    Ok(write_atomic(
        &plan.out.join("last_eval_paths.json"),
        &serde_json::to_vec(&paths)?,
    )?)
}

/// A resumed run's summary (its log cut back to the checkpoint), or a fresh one (its old log
/// removed); a checkpoint trained at another matmul precision, or by other training code, is
/// refused, not mixed.
pub(crate) fn start_summary(
    resumed: Option<RunSummary>,
    out: &Path,
    step: usize,
    manifest: &Manifest,
    method: Method,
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
            refuse_other_code(summary.training_code.as_deref(), out)?;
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
                method: Some(method.as_str().to_string()),
                seed,
                steps,
                matmul_precision: matmul_precision(),
                training_code: Some(crate::provenance::TRAINING_CODE.to_string()),
                ..RunSummary::default()
            })
        }
    }
}

/// A checkpoint whose first steps other training code made cannot continue under this build:
/// the run would name one code and be two.
fn refuse_other_code(checkpoint_code: Option<&str>, out: &Path) -> Result<()> {
    match checkpoint_code {
        Some(code) if code != crate::provenance::TRAINING_CODE => anyhow::bail!(
            "{} was trained by other training code ({code}) than this build's ({}); pass \
             --restart to train it from the start",
            out.display(),
            crate::provenance::TRAINING_CODE
        ),
        _ => Ok(()),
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
    fn a_checkpoint_of_other_training_code_is_not_resumed() {
        let out = Path::new("run");
        assert!(refuse_other_code(Some(crate::provenance::TRAINING_CODE), out).is_ok());
        assert!(
            refuse_other_code(None, out).is_ok(),
            "a checkpoint from before digests"
        );
        let err = refuse_other_code(Some("0123"), out)
            .unwrap_err()
            .to_string();
        assert!(err.contains("0123") && err.contains("--restart"), "{err}");
    }

    #[test]
    fn a_resumed_log_keeps_each_step_before_its_checkpoint_once() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("log.jsonl");
        let lines = [
            r#"{"kind":"train","metrics":{"step":9}}"#,
            r#"{"kind":"paper_eval","step":10,"result":{}}"#,
            r#"{"kind":"eval","step":10,"result":{}}"#,
            r#"{"kind":"critic","step":10,"report":{}}"#,
            // Written after the checkpoint at step 10 by the interrupted run:
            r#"{"kind":"train","metrics":{"step":10}}"#,
            r#"{"kind":"train","metrics":{"step":19}}"#,
            r#"{"kind":"paper_eval","step":20,"result":{}}"#,
            r#"{"kind":"eval","step":20,"result":{}}"#,
            "half a line",
        ];
        fs::write(&path, lines.join("\n")).unwrap();
        truncate_log(&path, 10).unwrap();
        let kept = fs::read_to_string(&path).unwrap();
        assert_eq!(kept, format!("{}\n", lines[..4].join("\n")));
        // No log yet: nothing to cut.
        truncate_log(&dir.path().join("none.jsonl"), 10).unwrap();
    }
}
