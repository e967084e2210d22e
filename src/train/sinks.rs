//! Where a run's progress goes: the progress bar (or stderr), the JSON-lines log and, when
//! asked for, a rerun recording. One type, so that the training loop reads as the loop.

use std::fs::{self, OpenOptions};
use std::io::Write;

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use qtbench_agent::EvalResult;
use qtbench_datasets::Manifest;

use super::learner::{Diagnostic, StepReport};
use super::plan::RunPlan;

/// The progress bar, the log and the recording of one run.
pub(crate) struct RunSinks {
    bar: ProgressBar,
    log: fs::File,
    #[cfg(feature = "rerun")]
    recording: Option<rerun::RecordingStream>,
    /// Whether the run's environment is a maze (its paths are drawn over it).
    #[cfg(feature = "rerun")]
    maze: bool,
}

impl RunSinks {
    /// Opens the log for appending (a resumed run continues it), the recording if the plan
    /// asks for one (with the maze drawn first), and the bar at `start_step`.
    #[cfg_attr(not(feature = "rerun"), allow(unused_variables))]
    pub(crate) fn open(plan: &RunPlan, manifest: &Manifest, start_step: usize) -> Result<Self> {
        let log_path = plan.out.join("log.jsonl");
        let log = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log_path)
            .with_context(|| format!("opening {}", log_path.display()))?;
        #[cfg(feature = "rerun")]
        let maze = qtbench_envs::EnvFamily::is_maze(&manifest.env_id);
        #[cfg(feature = "rerun")]
        let recording = match plan.record {
            Some(path) => {
                let rec = rerun::RecordingStreamBuilder::new("qtbench-train").save(path)?;
                if maze {
                    let env = qtbench_envs::make_maze2d(&manifest.env_id)?;
                    qtbench_envs::rerun_scene::log_maze(&rec, "maze", env.layout())?;
                }
                Some(rec)
            }
            None => None,
        };
        #[cfg(not(feature = "rerun"))]
        if plan.record.is_some() {
            anyhow::bail!(
                "this build has no rerun support; rebuild with the default `rerun` feature"
            );
        }
        let bar = ProgressBar::new(plan.steps as u64).with_style(
            ProgressStyle::with_template(
                "{prefix} [{bar:30}] {pos}/{len} {per_sec} eta {eta} {msg}",
            )
            .expect("valid template")
            .progress_chars("=> "),
        );
        bar.set_prefix(plan.label.clone());
        bar.set_position(start_step as u64);
        Ok(Self {
            bar,
            log,
            #[cfg(feature = "rerun")]
            recording,
            #[cfg(feature = "rerun")]
            maze,
        })
    }

    /// A logged training step: the bar, a `train` log line, the recording's scalars.
    pub(crate) fn train(&mut self, step: usize, report: StepReport) -> Result<()> {
        self.bar.set_position(step as u64);
        self.bar.set_message(report.message);
        writeln!(
            self.log,
            "{}",
            serde_json::json!({"kind": "train", "metrics": report.metrics})
        )?;
        #[cfg(feature = "rerun")]
        if let Some(rec) = &self.recording {
            rec.set_time_sequence("step", step as i64);
            for (name, value) in &report.scalars {
                rec.log(*name, &rerun::Scalars::single(*value))?;
            }
        }
        Ok(())
    }

    /// An evaluation: its line, an `eval` log record, the score and (mazes) the paths recorded.
    #[cfg_attr(not(feature = "rerun"), allow(unused_variables))]
    pub(crate) fn evaluation(
        &mut self,
        step: usize,
        line: &str,
        result: &EvalResult,
        paths: &[Vec<[f32; 2]>],
    ) -> Result<()> {
        self.emit(
            line,
            serde_json::json!({"kind": "eval", "step": step, "result": result}),
        )?;
        #[cfg(feature = "rerun")]
        if let Some(rec) = &self.recording {
            rec.set_time_sequence("step", step as i64);
            rec.log(
                "eval/normalized_score",
                &rerun::Scalars::single(result.mean_normalized),
            )?;
            if self.maze {
                let strips: Vec<Vec<[f32; 3]>> = paths
                    .iter()
                    .map(|p| p.iter().map(|q| [q[0], q[1], 0.0]).collect())
                    .collect();
                rec.log("eval/trajectories", &rerun::LineStrips3D::new(strips))?;
            }
        }
        Ok(())
    }

    /// One of the official schedule's evaluations: a `paper_eval` log record and its score,
    /// no line (there are dozens).
    #[cfg_attr(not(feature = "rerun"), allow(unused_variables))]
    pub(crate) fn paper_evaluation(&mut self, step: usize, result: &EvalResult) -> Result<()> {
        writeln!(
            self.log,
            "{}",
            serde_json::json!({"kind": "paper_eval", "step": step, "result": result})
        )?;
        #[cfg(feature = "rerun")]
        if let Some(rec) = &self.recording {
            rec.set_time_sequence("step", step as i64);
            rec.log(
                "eval/paper_schedule_score",
                &rerun::Scalars::single(result.mean_normalized),
            )?;
        }
        Ok(())
    }

    /// The critic probe after an evaluation: its line, a `critic` log record, its scalars.
    pub(crate) fn diagnostic(&mut self, step: usize, diagnostic: &Diagnostic) -> Result<()> {
        self.emit(
            &format!("step {step}: {}", diagnostic.line),
            serde_json::json!({"kind": "critic", "step": step, "report": diagnostic.record}),
        )?;
        #[cfg(feature = "rerun")]
        if let Some(rec) = &self.recording {
            for (name, value) in &diagnostic.scalars {
                rec.log(*name, &rerun::Scalars::single(*value))?;
            }
        }
        Ok(())
    }

    /// `line` for the reader (above the progress bar, or on stderr when it is hidden) and
    /// `record` as one JSON line of the log.
    fn emit(&mut self, line: &str, record: serde_json::Value) -> Result<()> {
        if self.bar.is_hidden() {
            eprintln!("{line}");
        } else {
            self.bar.println(line);
        }
        Ok(writeln!(self.log, "{record}")?)
    }

    pub(crate) fn finish(self) {
        self.bar.finish_and_clear();
    }
}
