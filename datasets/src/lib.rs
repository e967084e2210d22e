//! qtbench datasets: the on-disk format, behaviour policies, collection and reference scores.
//!
//! Data flows one way: environments ([`qtbench_envs`]) → datasets → agents. Agents read data
//! only through [`format::load`] and the types here.

pub mod collect;
pub mod format;
pub mod ids;
pub mod locomotion;
pub mod maze2d;
#[cfg(feature = "rerun")]
pub mod record;
pub mod reference;
pub mod relabel;
pub mod rollouts;

pub use collect::{collect, default_transitions, CollectOptions, CollectProgress};
pub use format::{
    load, load_manifest, save, Dataset, DatasetError, Manifest, ReferenceScores, RewardRelabel,
    TrajectorySplit, Transitions,
};
pub use ids::{dataset_ids, CollectError, DELAYED_SUFFIX};
pub use reference::{normalized_score, reference_scores, reference_scores_with_cache};
pub use relabel::relabel_delayed;
