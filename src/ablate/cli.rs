//! `ablate`'s command line: one subcommand per table (which runs it) beside `list`, `report`
//! and `curves`, and the options they share.

use std::path::{Path, PathBuf};

use anyhow::{anyhow, Result};
use clap::{Parser, Subcommand};

use crate::ablate::options::Options;
use crate::ablate::{self as plan, listing, recording, runner, slurm, stamp, TABLE_NAMES};

/// Run one of the paper's ablation tables (or `list` them, or `report` one, or plot the
/// learning `curves` of a directory of `train` runs).
///
/// `ablate stitching` collects the datasets the table needs (under <data>/<preset>/), trains
/// and evaluates every (cell, seed) with `train` (resumable: a rerun skips finished runs and
/// resumes a half-done one from its checkpoint), writes one JSON file per finished run under
/// <results>/<table>/<preset>/, then the report (report.md, report.csv, report.svg) beside
/// them. Every method trains the same fraction of its reference budget (`list` prints each
/// method's steps). A preset with `--set` overrides writes its own directory
/// (<preset>+<field>=<value>); records a preset or cell no longer matches move to superseded/
/// and run again.
#[derive(Debug, Parser)]
#[command(version, long_version = crate::provenance::LONG_VERSION, about, long_about)]
pub struct Args {
    #[command(subcommand)]
    pub command: Action,
    #[command(flatten)]
    pub options: Options,
}

/// What `ablate` does.
#[derive(Debug, Clone, Subcommand)]
pub enum Action {
    /// Table 1: BC, CQL, IQL, TD3+BC, DT, QDT and QT on the bodies' medium-expert, medium and
    /// medium-replay data and the sparse mazes (runs another table already has are copied).
    Main,
    /// Table 4: stitching on maze2d open, umaze, medium, large, sparse and dense (CQL, DT, QDT,
    /// QT; IQL and TD3+BC beyond the paper).
    Stitching,
    /// Table 5: delayed against dense reward on the bodies' medium and medium-replay data.
    SparseReward,
    /// The paper's protocol beside ours: the stitching table's mazes and Table 5's dense bodies
    /// (QT, DT, IQL), every run also evaluated on the official code's schedule (51 or 101
    /// evaluations of 10 episodes), each cell reporting last, best and the paper-style best.
    Protocol,
    /// Stitching that only stitching solves: each of umaze, medium and large with its D4RL-style
    /// data and with its stitch data (short pieces), every run judged on the maze's stitching
    /// tasks (CQL, DT, QDT, QT, IQL, TD3+BC).
    StitchData,
    /// Table 3: BC or the conditional transformer policy with and without each Q component.
    Components,
    /// Table 10: η 0.01 … 3 on walker2d-like medium-replay, dense and delayed.
    Eta,
    /// Figure 3: context length K 10, 20, 40, 80 for DT and QT.
    Horizon,
    /// Table 13: fixed returns-to-go against inference with Q.
    Rtg,
    /// The tables (or one), their cells, runs, each method's steps and estimated time.
    List {
        /// Only this table.
        table: Option<String>,
    },
    /// Rewrite a table's report (report.md, .csv, .svg) from its finished runs.
    Report {
        /// The table.
        table: String,
    },
    /// Print the sbatch job-array script of a table: one shard per task, the array size and
    /// each task's time from `list`'s cost model (or as given), a task near its time limit
    /// requeued to resume where it stopped. The script runs this ablate binary with these
    /// options (preset, --set, --results, --data, …).
    Slurm(slurm::SlurmArgs),
    /// Add the training-code digest to a table's records written before records carried one,
    /// computed from git history at each record's revision (run it in the repository that
    /// made them), then rewrite its report. Records of uncommitted code stay as they are.
    Stamp {
        /// The table.
        table: String,
    },
    /// Plot learning curves: DIR/curves.md and DIR/curves-<dataset>.svg from every `train` run
    /// under DIR (a directory with a result.json), the seeds of a variant
    /// (`<dataset>-<variant>-s<seed>`) grouped: mean ± standard error against step.
    Curves {
        /// A directory of `train` runs (e.g. results/tuning/curves-20k).
        dir: PathBuf,
        /// Also compare two variants seed by seed (labels as curves.md names them, e.g.
        /// `--paired cql-corl cql-d3rlpy`): CHALLENGER − BASE at the last evaluation, pooled over
        /// the mazes and over the bodies, appended to curves.md. Repeatable.
        #[arg(long, num_args = 2, value_names = ["BASE", "CHALLENGER"], action = clap::ArgAction::Append)]
        paired: Vec<String>,
    },
    /// Anything else: refused with the list of tables.
    #[command(external_subcommand)]
    Unknown(Vec<String>),
}

impl Action {
    /// The table this action runs, if it runs one.
    pub fn table(&self) -> Option<&'static str> {
        let name = match self {
            Action::Main => "main",
            Action::Stitching => "stitching",
            Action::SparseReward => "sparse-reward",
            Action::Protocol => "protocol",
            Action::StitchData => "stitch-data",
            Action::Components => "components",
            Action::Eta => "eta",
            Action::Horizon => "horizon",
            Action::Rtg => "rtg",
            Action::List { .. }
            | Action::Report { .. }
            | Action::Stamp { .. }
            | Action::Slurm(_)
            | Action::Curves { .. }
            | Action::Unknown(_) => return None,
        };
        debug_assert!(TABLE_NAMES.contains(&name));
        Some(name)
    }
}

/// Runs what `args` asks for.
pub fn run(args: &Args) -> Result<()> {
    let options = &args.options;
    let preset = plan::preset(&options.preset)
        .map_err(|e| anyhow!(e))?
        .with_overrides(&options.overrides)
        .map_err(|e| anyhow!(e))?;
    let table_named = |name: &str| plan::table(name).map_err(|e| anyhow!(e));
    match &args.command {
        Action::List { table } => listing::list(&options.results, table.as_deref(), &preset),
        Action::Curves { dir, paired } => listing::write_curves(Path::new(dir), paired),
        Action::Unknown(words) => {
            let name = words.first().map_or("", String::as_str);
            Err(anyhow!(
                "{}; or `list`, `report TABLE`, `slurm TABLE`, `stamp TABLE` or `curves DIR` (see --help)",
                plan::table(name).expect_err("not a table's subcommand")
            ))
        }
        Action::Slurm(slurm_args) => {
            let table = table_named(&slurm_args.table)?;
            runner::refuse_unpinned(&crate::provenance::uncommitted(), options.allow_dirty)?;
            print!("{}", slurm::script(slurm_args, options, &table, &preset)?);
            Ok(())
        }
        Action::Stamp { table } => {
            let table = table_named(table)?;
            let done = stamp::stamp(Path::new("."), &options.results, &table, &preset)?;
            eprintln!(
                "{}: {} records stamped, {} already carried a digest, {} of uncommitted code left \
                 as they are",
                table.name, done.stamped, done.already, done.uncommitted
            );
            runner::write_report(&options.results, &table, &preset)
        }
        Action::Report { table } => {
            let table = table_named(table)?;
            runner::write_report(&options.results, &table, &preset)?;
            recording::record(options, &table, &preset)
        }
        action => {
            let table = table_named(action.table().expect("a table's action"))?;
            if !options.collect_only {
                // A device this build or machine cannot open fails here, not in every run.
                options.device.device().map_err(|e| anyhow!(e))?;
            }
            runner::run_table(options, &table, &preset)?;
            if options.collect_only {
                return Ok(());
            }
            runner::write_report(&options.results, &table, &preset)?;
            recording::record(options, &table, &preset)
        }
    }
}
