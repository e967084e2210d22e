//! qtbench datasets: the on-disk format, behaviour policies, collection and reference scores.
//!
//! Data flows one way: environments ([`qtbench_envs`]) → datasets → agents. Agents read data
//! only through [`format::load`] and the types here.

pub mod collect;
pub mod format;
pub mod locomotion;
pub mod maze2d;
#[cfg(feature = "rerun")]
pub mod record;
pub mod reference;
pub mod relabel;

pub use collect::{
    collect, dataset_ids, default_transitions, CollectError, CollectOptions, CollectProgress,
};
pub use format::{
    load, load_manifest, save, Dataset, DatasetError, Manifest, ReferenceScores, TrajectorySplit,
    Transitions,
};
pub use reference::{normalized_score, reference_scores, reference_scores_with_cache};
pub use relabel::{relabel_delayed, RewardRelabel};
