//! Locomotion behaviour data: ARS-trained linear policies at several levels.

pub mod ars;
pub mod collect;
pub mod levels;
pub mod policy;

pub use ars::{train_ars, ArsCheckpoint, ArsConfig, ArsProgress, ArsRun};
pub use collect::{
    behaviour_policies, collect_locomotion, BehaviourPolicies, LocomotionCollectConfig,
};
pub use levels::{dataset_ids, Level, LocomotionDatasetId};
pub use policy::{LinearPolicy, RunningStat};
