//! `ablate slurm`: the sbatch job-array script for a table, its array size and per-task time
//! computed from `list`'s cost model, and a task that nears its time limit requeued, so a
//! cluster user never guesses either and a killed task loses nothing.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context, Result};

use crate::ablate::listing::runs_left;
use crate::ablate::options::Options;
use crate::ablate::queue;
use crate::ablate::{self as plan, Preset, Table};

/// Seconds added to every task for starting, loading data and writing the report.
const TASK_OVERHEAD_SECONDS: f64 = 60.0;
/// Each task's time is the cost model's estimate of its slowest shard times this.
const TIME_MARGIN: f64 = 1.5;
/// With neither `--shards` nor `--time`, tasks of at most this long.
const DEFAULT_TASK_SECONDS: u64 = 4 * 3600;

/// What `ablate slurm` asks for besides the shared options.
#[derive(Debug, Clone, clap::Args)]
pub struct SlurmArgs {
    /// The table.
    pub table: String,
    /// Array tasks (shards); by default the fewest whose tasks fit `--time`.
    #[arg(long)]
    pub shards: Option<usize>,
    /// Each task's time limit in Slurm's format (`MM`, `HH:MM:SS`, `D-HH:MM:SS`, …); by default
    /// the cost model's estimate of the slowest shard, with a margin.
    #[arg(long)]
    pub time: Option<String>,
    /// CPUs of each task; it trains this many runs side by side, one thread each.
    #[arg(long, default_value_t = 2)]
    pub cpus_per_task: usize,
}

/// The array `ablate slurm` sizes.
#[derive(Debug, Clone, PartialEq)]
pub struct ArrayPlan {
    pub shards: usize,
    pub task_seconds: u64,
    /// The cost model's estimate of the slowest shard's runs, before the margin.
    pub slowest_shard_seconds: f64,
    pub runs_left: usize,
}

/// Parses a Slurm time limit: `M`, `M:S`, `H:M:S`, `D-H`, `D-H:M`, `D-H:M:S`.
pub fn parse_slurm_time(text: &str) -> Result<u64, String> {
    let err = || format!("--time expects a Slurm time (MM, HH:MM:SS, D-HH:MM:SS, …), got `{text}`");
    let number = |s: &str| s.parse::<u64>().map_err(|_| err());
    let (days, rest) = match text.split_once('-') {
        Some((d, rest)) => (Some(number(d)?), rest),
        None => (None, text),
    };
    let parts: Vec<u64> = rest.split(':').map(number).collect::<Result<_, _>>()?;
    let seconds = match (days, parts.as_slice()) {
        (None, [m]) => m * 60,
        (None, [m, s]) => m * 60 + s,
        (None, [h, m, s]) => h * 3600 + m * 60 + s,
        (Some(d), [h]) => d * 86400 + h * 3600,
        (Some(d), [h, m]) => d * 86400 + h * 3600 + m * 60,
        (Some(d), [h, m, s]) => d * 86400 + h * 3600 + m * 60 + s,
        _ => return Err(err()),
    };
    if seconds == 0 {
        return Err(err());
    }
    Ok(seconds)
}

/// `seconds` as Slurm writes a time: `D-HH:MM:SS`.
pub fn slurm_time(seconds: u64) -> String {
    let (d, rest) = (seconds / 86400, seconds % 86400);
    format!(
        "{d}-{:02}:{:02}:{:02}",
        rest / 3600,
        rest % 3600 / 60,
        rest % 60
    )
}

/// The estimated seconds of each of `count` shards' runs left, `jobs` workers side by side
/// taking them as `ablate`'s do: in `left`'s order, each run to the first worker free. A
/// shard lasts at least its longest run, however many workers it has.
fn shard_seconds(
    left: &[(plan::Run, f64)],
    all: &[plan::Run],
    count: usize,
    jobs: usize,
) -> Vec<f64> {
    (1..=count)
        .map(|index| {
            let mine = plan::shard(all.to_vec(), index, count);
            let mut free_at = vec![0.0_f64; jobs];
            for (_, seconds) in left.iter().filter(|(run, _)| mine.contains(run)) {
                let first_free = free_at
                    .iter_mut()
                    .min_by(|a, b| a.total_cmp(b))
                    .expect("at least one job");
                *first_free += seconds;
            }
            free_at.into_iter().fold(0.0, f64::max)
        })
        .collect()
}

/// Sizes the array from the runs left and their estimated seconds; `trains_stage` says which
/// runs a task's queue takes first (CQL's, whose stage QDT reads).
pub fn size_array(
    all: &[plan::Run],
    left: &[(plan::Run, Option<f64>)],
    shards: Option<usize>,
    time: Option<u64>,
    cpus: usize,
    trains_stage: impl Fn(&plan::Run) -> bool,
) -> Result<ArrayPlan> {
    if cpus == 0 {
        bail!("--cpus-per-task must be at least 1");
    }
    if shards == Some(0) {
        bail!("--shards must be at least 1");
    }
    let known: Option<Vec<(plan::Run, f64)>> = left
        .iter()
        .map(|(r, s)| s.map(|s| (r.clone(), s)))
        .collect();
    // In the order a task's queue takes them.
    let known = known.map(|runs| {
        Vec::from(queue::stage_trainers_first(runs, |(run, _)| {
            trains_stage(run)
        }))
    });
    let task_time = |slowest: f64| {
        let seconds = (slowest * TIME_MARGIN + TASK_OVERHEAD_SECONDS).ceil() as u64;
        seconds.div_ceil(60) * 60
    };
    let Some(known) = known else {
        // Nothing finished to time some method by: only a user's own sizes will do.
        return match (shards, time) {
            (Some(shards), Some(task_seconds)) => Ok(ArrayPlan {
                shards,
                task_seconds,
                slowest_shard_seconds: f64::NAN,
                runs_left: left.len(),
            }),
            _ => bail!(
                "the cost model cannot time every run left (`ablate list` says which method has \
                 no finished run at this network): pass both --shards and --time"
            ),
        };
    };
    let most = all.len().max(1);
    let shards = match (shards, time) {
        (Some(n), _) => n,
        (None, limit) => {
            let limit = limit.unwrap_or(DEFAULT_TASK_SECONDS);
            (1..=most)
                .find(|&n| {
                    let slowest = shard_seconds(&known, all, n, cpus)
                        .into_iter()
                        .fold(0.0, f64::max);
                    task_time(slowest) <= limit
                })
                .ok_or_else(|| {
                    let longest = known.iter().map(|(_, s)| *s).fold(0.0, f64::max);
                    anyhow!(
                        "no array fits --time {}: the longest run left takes ≈ {} by the cost \
                         model, so a task needs --time {} or more (× {TIME_MARGIN} + {} min)",
                        slurm_time(limit),
                        slurm_time(longest.round() as u64),
                        slurm_time(task_time(longest)),
                        TASK_OVERHEAD_SECONDS / 60.0
                    )
                })?
        }
    };
    let slowest = shard_seconds(&known, all, shards, cpus)
        .into_iter()
        .fold(0.0, f64::max);
    Ok(ArrayPlan {
        shards,
        task_seconds: time.unwrap_or_else(|| task_time(slowest)),
        slowest_shard_seconds: slowest,
        runs_left: left.len(),
    })
}

fn absolute(path: &Path) -> Result<PathBuf> {
    std::path::absolute(path).with_context(|| format!("resolving {}", path.display()))
}

/// Single-quoted for bash.
fn quoted(text: &str) -> String {
    format!("'{}'", text.replace('\'', r"'\''"))
}

/// The sbatch script of `table` at `preset` under `args`, sized by [`size_array`].
pub fn script(
    args: &SlurmArgs,
    options: &Options,
    table: &Table,
    preset: &Preset,
) -> Result<String> {
    let time = args
        .time
        .as_deref()
        .map(parse_slurm_time)
        .transpose()
        .map_err(|e| anyhow!(e))?;
    let left = runs_left(&options.results, table, preset)?;
    let all = plan::plan(table, preset);
    let array = size_array(&all, &left, args.shards, time, args.cpus_per_task, |run| {
        queue::trains_stage(table.cells[run.cell].method)
    })?;
    let ablate = crate::provenance::this_binary()?;
    let mut command = vec![
        quoted(&ablate.display().to_string()),
        table.name.to_string(),
        "--preset".into(),
        quoted(&options.preset),
        "--results".into(),
        quoted(&absolute(&options.results)?.display().to_string()),
        "--data".into(),
        quoted(&absolute(&options.data)?.display().to_string()),
    ];
    for field in &options.overrides {
        command.extend(["--set".into(), quoted(field)]);
    }
    if !options.columns.is_empty() {
        command.extend(["--columns".into(), quoted(&options.columns.join(","))]);
    }
    if options.device != qtbench_agent::DeviceChoice::Cpu {
        command.extend(["--device".into(), quoted(&options.device.to_string())]);
    }
    if options.allow_dirty {
        command.push("--allow-dirty".into());
    }
    if options.retrain_unpinned {
        command.push("--retrain-unpinned".into());
    }
    // The warning comes early enough for the scheduler's coarse clock (it may signal up to a
    // minute before the time asked).
    let warning = (array.task_seconds / 5).clamp(30, 600);
    let estimate = if array.slowest_shard_seconds.is_nan() {
        "not estimated (given)".to_string()
    } else {
        format!(
            "slowest shard ≈ {} by `ablate list`'s cost model, × {TIME_MARGIN} + {} min",
            slurm_time(array.slowest_shard_seconds.ceil() as u64),
            TASK_OVERHEAD_SECONDS / 60.0
        )
    };
    let mut out = String::new();
    writeln!(out, "#!/usr/bin/env bash")?;
    writeln!(
        out,
        "# `ablate slurm {}`: the {} table at preset {}, {} runs left in {} array tasks.",
        table.name,
        table.name,
        preset.variant_name(),
        array.runs_left,
        array.shards
    )?;
    writeln!(out, "# Per-task time: {estimate}.")?;
    writeln!(
        out,
        "# Collect the data once first (`{} {} --preset {} --collect-only --data …`), then",
        ablate.display(),
        table.name,
        options.preset
    )?;
    writeln!(
        out,
        "# `sbatch` this file. Shards cover every run once; a rerun skips finished runs."
    )?;
    writeln!(
        out,
        "# A task near its limit requeues itself and resumes where it stopped."
    )?;
    writeln!(out, "#SBATCH --job-name=qtbench-{}", table.name)?;
    writeln!(out, "#SBATCH --array=1-{}", array.shards)?;
    writeln!(out, "#SBATCH --cpus-per-task={}", args.cpus_per_task)?;
    writeln!(out, "#SBATCH --time={}", slurm_time(array.task_seconds))?;
    writeln!(out, "#SBATCH --requeue")?;
    writeln!(out, "#SBATCH --open-mode=append")?;
    writeln!(out, "#SBATCH --signal=B:USR1@{warning}")?;
    writeln!(out, "#SBATCH --output=%x-%A_%a.out")?;
    writeln!(out, "set -uo pipefail")?;
    writeln!(
        out,
        "index=$(( SLURM_ARRAY_TASK_ID - ${{SLURM_ARRAY_TASK_MIN:-1}} + 1 ))"
    )?;
    writeln!(
        out,
        "# The array's own size: `sbatch --array=1-N` on the command line resizes it."
    )?;
    writeln!(out, "count=${{SLURM_ARRAY_TASK_COUNT:-{}}}", array.shards)?;
    writeln!(out, "requeue() {{")?;
    writeln!(
        out,
        "  echo \"qtbench: task $index of $count near its time limit: requeued\" >&2"
    )?;
    writeln!(out, "  scontrol requeue \"$SLURM_JOB_ID\"")?;
    writeln!(out, "}}")?;
    writeln!(out, "trap requeue USR1")?;
    writeln!(
        out,
        "{} --shard \"$index/$count\" --jobs {} &",
        command.join(" "),
        args.cpus_per_task
    )?;
    writeln!(out, "child=$!")?;
    writeln!(
        out,
        "# `wait` returns when a signal arrives; wait again until ablate itself ends."
    )?;
    writeln!(out, "while :; do")?;
    writeln!(out, "  wait \"$child\"; status=$?")?;
    writeln!(out, "  kill -0 \"$child\" 2>/dev/null || exit \"$status\"")?;
    writeln!(out, "done")?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ablate::plan::Run;

    #[test]
    fn slurm_times_parse_in_every_form_and_print_back() {
        assert_eq!(parse_slurm_time("90"), Ok(5400));
        assert_eq!(parse_slurm_time("1:30"), Ok(90));
        assert_eq!(parse_slurm_time("02:00:05"), Ok(7205));
        assert_eq!(parse_slurm_time("1-2"), Ok(93600));
        assert_eq!(parse_slurm_time("1-02:30"), Ok(95400));
        assert_eq!(parse_slurm_time("1-00:00:01"), Ok(86401));
        for bad in ["", "0", "1:2:3:4", "a", "1-", "-5", "1-2:3:4:5"] {
            assert!(parse_slurm_time(bad).is_err(), "{bad}");
        }
        assert_eq!(slurm_time(95400), "1-02:30:00");
        assert_eq!(parse_slurm_time(&slurm_time(7205)), Ok(7205));
    }

    fn runs(n: usize) -> Vec<Run> {
        (0..n).map(|cell| Run { cell, seed: 0 }).collect()
    }

    /// No run trains a stage.
    fn none(_: &Run) -> bool {
        false
    }

    #[test]
    fn a_shard_lasts_as_its_workers_take_its_runs_and_at_least_its_longest_run() {
        let timed = |all: &[Run], seconds: &[f64]| -> Vec<(Run, Option<f64>)> {
            all.iter()
                .cloned()
                .zip(seconds.iter().map(|&s| Some(s)))
                .collect()
        };
        // One long run on two CPUs takes as long as on one: it trains on one worker.
        let one = runs(1);
        let plan = size_array(&one, &timed(&one, &[5750.0]), Some(1), None, 2, none).unwrap();
        assert_eq!(plan.slowest_shard_seconds, 5750.0);
        // Three long runs on two workers: two side by side, then the third alone.
        let three = runs(3);
        let left = timed(&three, &[5750.0; 3]);
        let plan = size_array(&three, &left, Some(1), None, 2, none).unwrap();
        assert_eq!(plan.slowest_shard_seconds, 11500.0);
        // A stage-training run goes first: the 200 s one starts at once, the two 100 s ones
        // follow on the other worker.
        let left = timed(&three, &[100.0, 100.0, 200.0]);
        let plan = size_array(&three, &left, Some(1), None, 2, none).unwrap();
        assert_eq!(plan.slowest_shard_seconds, 300.0);
        let plan = size_array(&three, &left, Some(1), None, 2, |r: &Run| r.cell == 2).unwrap();
        assert_eq!(plan.slowest_shard_seconds, 200.0);
    }

    #[test]
    fn the_array_is_the_fewest_tasks_that_fit_and_each_tasks_time_covers_its_shard() {
        let all = runs(8);
        // Eight runs of 900 s, two side by side: one task is 3600 s of runs.
        let left: Vec<(Run, Option<f64>)> = all.iter().map(|r| (r.clone(), Some(900.0))).collect();
        let one = size_array(&all, &left, Some(1), None, 2, none).unwrap();
        assert_eq!(one.slowest_shard_seconds, 3600.0);
        assert_eq!(one.task_seconds, 3600 * 3 / 2 + 60);
        // At most 90 min a task: one shard needs 3600 × 1.5 + 60 = 5460 s, two (1800 s) fit.
        let fit = size_array(&all, &left, None, Some(5400), 2, none).unwrap();
        assert_eq!((fit.shards, fit.task_seconds), (2, 5400));
        assert_eq!(fit.slowest_shard_seconds, 1800.0);
        // Finished runs cost nothing: only the left ones count.
        let some_left = vec![left[0].clone(), left[1].clone()];
        let small = size_array(&all, &some_left, Some(4), None, 1, none).unwrap();
        assert_eq!(small.slowest_shard_seconds, 900.0);
        assert_eq!(small.runs_left, 2);
        // A time no single run fits is refused, naming the time that would do, as is an
        // unknown cost without both sizes.
        let err = size_array(&all, &left, None, Some(60), 2, none).unwrap_err();
        assert!(
            err.to_string().contains("≈ 0-00:15:00")
                && err.to_string().contains("--time 0-00:24:00 or more"),
            "{err}"
        );
        assert!(size_array(&all, &left, None, Some(1440), 2, none).is_ok());
        let unknown = vec![(all[0].clone(), None)];
        let err = size_array(&all, &unknown, Some(2), None, 2, none).unwrap_err();
        assert!(err.to_string().contains("--shards and --time"), "{err}");
        let given = size_array(&all, &unknown, Some(2), Some(600), 2, none).unwrap();
        assert_eq!((given.shards, given.task_seconds), (2, 600));
        assert!(size_array(&all, &left, Some(0), None, 2, none).is_err());
        assert!(size_array(&all, &left, Some(1), None, 0, none).is_err());
    }
}
