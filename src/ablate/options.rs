//! The options every `ablate` subcommand shares, read by the runner, the listing and the
//! recordings as well as the command line.

use std::path::PathBuf;

use clap::Args as ClapArgs;
use qtbench_agent::DeviceChoice;

/// The options every subcommand shares (before or after it).
#[derive(Debug, Clone, ClapArgs)]
pub struct Options {
    /// smoke (a table in about a minute, for tests), quick (2 CPU cores) or paper.
    #[arg(long, default_value = "quick", global = true)]
    pub preset: String,
    /// Override a preset field, FIELD=VALUE with VALUE in JSON (e.g. `--set steps=1000`,
    /// `--set seeds=[0,1]`); the fields are those `list` prints. Repeatable.
    #[arg(long = "set", value_name = "FIELD=VALUE", global = true)]
    pub overrides: Vec<String>,
    /// Run only shard i of N (1-based) of the table's (cell, seed) runs; shards 1..N cover
    /// every run exactly once, so any scheduler can spread a table.
    #[arg(long, value_name = "i/N", global = true)]
    pub shard: Option<String>,
    /// Train only the cells of these columns (labels as `list` prints them, comma-separated,
    /// e.g. `--columns QT,IQL`): more seeds where a table's ordering is still open. Runs other
    /// tables already have are still copied for every column.
    #[arg(long, value_name = "LABEL,…", value_delimiter = ',', global = true)]
    pub columns: Vec<String>,
    /// Train only the cells of these rows (labels as `list` prints them, comma-separated,
    /// e.g. `--rows large_stitch`); with `--columns`, the cells in both.
    #[arg(long, value_name = "LABEL,…", value_delimiter = ',', global = true)]
    pub rows: Vec<String>,
    /// Runs side by side, each on cores/J threads [default: the core count, one thread each,
    /// which measured faster than one run on every core: docs/ablations.md#records-resume-and-shards].
    #[arg(long, global = true)]
    pub jobs: Option<usize>,
    /// Collect the datasets the table needs, then stop (collection is locked per dataset, so
    /// shards and concurrent processes may also collect as they go).
    #[arg(long, global = true)]
    pub collect_only: bool,
    /// Do not wait for runs another `ablate` process on the same results is training: report
    /// them and finish (by default this process waits, and trains any the other did not finish).
    #[arg(long, global = true)]
    pub no_wait: bool,
    /// Train even though this build of qtbench was compiled from a tree with uncommitted
    /// changes to its sources: its records then say "-dirty" and the reports mark their cells
    /// (without it, `ablate` refuses, since no one could rebuild that code).
    #[arg(
        long,
        global = true,
        env = "QTBENCH_ALLOW_DIRTY",
        value_parser = clap::builder::BoolishValueParser::new()
    )]
    pub allow_dirty: bool,
    /// In every cell whose seeds ran uncommitted code or different versions of the training
    /// code (marked ‡ or § in the report), move the seeds this build's training code did not
    /// train to superseded/ and train them again, so the cell names one version.
    #[arg(long, global = true)]
    pub retrain_unpinned: bool,
    /// Write one rerun recording of the table: every run's training curves and evaluations
    /// on a `step` timeline, and its last evaluation's paths (maze2d: over the maze; bodies:
    /// torso height and pitch on an `env_step` timeline), under
    /// `<table>/<row>/<column>/s<seed>/…`.
    #[arg(long, value_name = "FILE.rrd", global = true)]
    pub record: Option<PathBuf>,
    /// Where every run computes (`train --device`): cpu, ndarray, cuda[:N], vulkan[:N],
    /// vulkan:cpu, wgpu[:N] or wgpu:cpu; all but cpu need qtbench built with the cargo feature
    /// of that name.
    #[arg(long, default_value = "cpu", global = true)]
    pub device: DeviceChoice,
    #[arg(long, default_value = "results", global = true)]
    pub results: PathBuf,
    #[arg(long, default_value = "data", global = true)]
    pub data: PathBuf,
}
