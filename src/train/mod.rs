//! `train`: train QT, DT, BC, CQL, QDT, TD3+BC or IQL on a dataset and evaluate it in the dataset's
//! environment. Every method runs through the same loop (`driver::drive`): the same evaluation
//! protocol and seeds, JSON-lines log, checkpoints, resume and `result.json`.

mod args;
mod cql_stage;
mod driver;
mod learner;
mod paper_schedule;
mod plan;
mod run;
mod sinks;
mod summary;

pub use args::Args;
pub use run::run;
