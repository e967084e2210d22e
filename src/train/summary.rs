//! What `result.json` holds, and what a checkpoint carries between runs: shared by the loop
//! that writes it and the learners and the CQL stage that read it.

use qtbench_agent::precision::MatmulPrecision;
use qtbench_agent::EvalResult;
use serde::{Deserialize, Serialize};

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
    /// The official code's short evaluations (`--paper-evals`), apart from the main ones: the
    /// best of them is the statistic the paper reports.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub(crate) paper_evaluations: Vec<(usize, EvalResult)>,
    /// Seconds of `train_seconds` spent in those evaluations (what the schedule costs).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub(crate) paper_evaluation_seconds: f64,
    /// How the linear layers multiplied (absent: f32, as every run before bf16 existed).
    #[serde(default, skip_serializing_if = "is_f32")]
    pub(crate) matmul_precision: MatmulPrecision,
    /// The training code's digest (`provenance::TRAINING_CODE`) that trained the run from its
    /// first step: a checkpoint of other code is not resumed (absent in runs from before).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(crate) training_code: Option<String>,
}

fn is_zero(seconds: &f64) -> bool {
    *seconds == 0.0
}

fn is_f32(precision: &MatmulPrecision) -> bool {
    *precision == MatmulPrecision::F32
}

impl RunSummary {
    /// Records the evaluation at `step`: the last one, the best so far (by normalised score,
    /// the earlier on a tie), and the whole list.
    pub(crate) fn record(&mut self, step: usize, result: EvalResult) {
        let better = self
            .best
            .as_ref()
            .is_none_or(|(_, b)| result.mean_normalized > b.mean_normalized);
        if better {
            self.best = Some((step, result.clone()));
        }
        self.last = Some((step, result.clone()));
        self.evaluations.push((step, result));
    }

    /// The best of the official schedule's evaluations (the earlier on a tie), if it ran.
    pub(crate) fn paper_best(&self) -> Option<&(usize, EvalResult)> {
        self.paper_evaluations
            .iter()
            .fold(None, |best, e| match best {
                Some(b) if b.1.mean_normalized >= e.1.mean_normalized => Some(b),
                _ => Some(e),
            })
    }
}
