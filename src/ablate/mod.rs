//! `ablate`: the paper's ablation tables as data, the (cell, seed) runs a preset implies, their
//! running ([`cli::run`]: datasets collected and each run trained with the `collect` and `train`
//! binaries, so every cell runs exactly what a user would run) and their report.

pub mod aggregate;
pub mod cli;
pub mod curves;
mod listing;
pub mod options;
pub mod plan;
pub mod presets;
mod queue;
mod recording;
pub mod report;
pub mod report_aggregate;
pub mod report_protocol;
mod runner;
pub mod slurm;
pub mod stamp;
pub mod tables;

pub use plan::*;
pub use presets::{preset, Preset, PRESET_NAMES};
pub use tables::{table, Arg, ArmAxis, Cell, Table, TABLE_NAMES};
