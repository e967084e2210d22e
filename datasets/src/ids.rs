//! Dataset ids and the error every collection step reports, shared by the maze and body
//! collectors and the reference scores.

use qtbench_envs::EnvError;

use crate::format::DatasetError;

/// Suffix of delayed-reward dataset ids.
pub const DELAYED_SUFFIX: &str = "-delayed";

/// Why a dataset could not be collected.
#[derive(Debug, thiserror::Error)]
pub enum CollectError {
    #[error("unknown dataset id `{id}`; known ids: {}", dataset_ids().join(", "))]
    UnknownDataset { id: String },
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error("{env}: replaying the cached ARS run did not end on its medium checkpoint (iteration {iteration}); the policy cache is stale: delete it and collect again")]
    ReplayDiverged { env: String, iteration: usize },
}

/// Every dataset id `collect` knows, in a stable order.
pub fn dataset_ids() -> Vec<String> {
    let mut ids: Vec<String> = qtbench_envs::ids()
        .into_iter()
        .filter(|id| qtbench_envs::EnvFamily::is_maze(id))
        .collect();
    ids.extend(crate::locomotion::dataset_ids());
    ids
}
