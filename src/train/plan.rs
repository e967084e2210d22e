//! Where and how long one run trains: what the loop, its sinks and the CQL stage read.

use std::path::Path;

use super::paper_schedule::PaperSchedule;

/// Where and how long one run trains.
pub(crate) struct RunPlan<'a> {
    pub(crate) out: &'a Path,
    pub(crate) label: String,
    pub(crate) steps: usize,
    pub(crate) eval_every: usize,
    /// The official code's short evaluations beside the main ones (`--paper-evals`).
    pub(crate) paper: Option<PaperSchedule>,
    /// The run's seed, which picks the schedule's reset seeds.
    pub(crate) seed: u64,
    /// The run's full configuration, written into `result.json`.
    pub(crate) config: serde_json::Value,
    /// Extra `result.json` fields (QDT: its CQL stage).
    pub(crate) extra: serde_json::Value,
    pub(crate) record: Option<&'a Path>,
    /// Candidate RTGs, to name them in the evaluation line (none for CQL).
    pub(crate) rtg_targets: Vec<f32>,
}
