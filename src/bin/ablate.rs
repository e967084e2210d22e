//! `ablate`: the paper's ablation tables in one command — datasets collected on demand, each
//! (cell, seed) trained and evaluated by `train`, results written atomically per run, a
//! report in Markdown, CSV and SVG.

use std::collections::VecDeque;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use clap::Parser;
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use qtbench::ablate::report::{self, RunRecord};
use qtbench::ablate::{self as plan, Preset, Run, Table, PRESET_NAMES, TABLE_NAMES};
use qtbench_agent::DeviceChoice;
use qtbench_datasets::format::write_atomic;

/// Run one of the paper's ablation tables (or `list` them, or `report` one, or plot the
/// learning `curves` of a directory of `train` runs).
///
/// `ablate stitching` collects the datasets the table needs (under <data>/<preset>/), trains
/// and evaluates every (cell, seed) with `train` (resumable: a rerun skips finished runs and
/// resumes a half-done one from its checkpoint), writes one JSON file per finished run under
/// <results>/<table>/<preset>/, then the report (report.md, report.csv, report.svg) beside
/// them. A preset with `--set` overrides writes its own directory (<preset>+<field>=<value>);
/// records a preset or cell no longer matches move to superseded/ and run again.
///
/// `ablate curves DIR` reads every `train` run under DIR (a directory with a result.json),
/// groups seeds of a variant (`<dataset>-<variant>-s<seed>`) and writes DIR/curves.md and one
/// DIR/curves-<dataset>.svg: evaluation score against step, mean ± standard error over seeds.
#[derive(Debug, Parser)]
#[command(version, about, long_about)]
struct Args {
    /// A table (stitching, sparse-reward, components, eta, horizon, rtg), `list`, `report`
    /// or `curves`.
    #[arg(value_name = "TABLE | list | report | curves")]
    what: String,
    /// With `report` (and `list`): the table; with `curves`: the directory of runs.
    #[arg(value_name = "TABLE | DIR")]
    table: Option<String>,
    /// smoke (a table in about a minute, for tests), quick (2 CPU cores) or paper.
    #[arg(long, default_value = "quick")]
    preset: String,
    /// Override a preset field, FIELD=VALUE with VALUE in JSON (e.g. `--set steps=1000`,
    /// `--set seeds=[0,1]`); the fields are those `list` prints. Repeatable.
    #[arg(long = "set", value_name = "FIELD=VALUE")]
    overrides: Vec<String>,
    /// Run only shard i of N (1-based) of the table's (cell, seed) runs; shards 1..N cover
    /// every run exactly once, so any scheduler can spread a table.
    #[arg(long, value_name = "i/N")]
    shard: Option<String>,
    /// Runs side by side, each on cores/J threads [default: the core count, one thread each:
    /// on this 2-core machine two 1-thread runs (QT and DT, 1000 steps on maze2d-medium) took
    /// 48.6 s and 62.5 s side by side against 74.6 s and 70.7 s one after the other on 2 threads].
    #[arg(long)]
    jobs: Option<usize>,
    /// Collect the datasets the table needs, then stop (before spreading a table over
    /// shards, which would otherwise race to collect the same dataset).
    #[arg(long)]
    collect_only: bool,
    /// Write one rerun recording of the table: every run's training curves and evaluations
    /// on a `step` timeline, and its last evaluation's paths (maze2d: over the maze; bodies:
    /// torso height and pitch on an `env_step` timeline), under
    /// `<table>/<row>/<column>/s<seed>/…`.
    #[arg(long, value_name = "FILE.rrd")]
    record: Option<PathBuf>,
    /// Where every run computes (`train --device`): cpu, ndarray, cuda[:N], vulkan[:N],
    /// vulkan:cpu, wgpu[:N] or wgpu:cpu; all but cpu need qtbench built with the cargo feature of that name.
    #[arg(long, default_value = "cpu")]
    device: DeviceChoice,
    #[arg(long, default_value = "results")]
    results: PathBuf,
    #[arg(long, default_value = "data")]
    data: PathBuf,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let preset = plan::preset(&args.preset)
        .map_err(|e| anyhow!(e))?
        .with_overrides(&args.overrides)
        .map_err(|e| anyhow!(e))?;
    match args.what.as_str() {
        "list" => list(&args.results, args.table.as_deref(), &preset),
        "curves" => {
            let dir = args.table.as_deref().ok_or_else(|| {
                anyhow!("`ablate curves` needs a directory of `train` runs (e.g. results/tuning/quick-preset)")
            })?;
            write_curves(Path::new(dir))
        }
        "report" => {
            let name = args.table.as_deref().ok_or_else(|| {
                anyhow!("`ablate report` needs a table: {}", TABLE_NAMES.join(", "))
            })?;
            let table = plan::table(name).map_err(|e| anyhow!(e))?;
            write_report(&args.results, &table, &preset)?;
            record(&args, &table, &preset)
        }
        name => {
            let table = plan::table(name).map_err(|e| anyhow!(e))?;
            if !args.collect_only {
                // A device this build or machine cannot open fails here, not in every run.
                args.device.device().map_err(|e| anyhow!(e))?;
            }
            run_table(&args, &table, &preset)?;
            if args.collect_only {
                return Ok(());
            }
            write_report(&args.results, &table, &preset)?;
            record(&args, &table, &preset)
        }
    }
}

/// Steps per second of one run of `method` at `network` (QDT: its DT), from this table's
/// finished runs when there are some, else as measured on this 2-core machine on 2026-12-15
/// (small network, one job: QT ≈ 15, DT and BC ≈ 28 steps/s on maze2d-medium; CQL ≈ 130;
/// paper network ≈ 8× slower).
fn steps_per_second(method: &str, network: &str, records: &[RunRecord]) -> f64 {
    let measured: Vec<f64> = records
        .iter()
        .filter(|r| r.method == method && r.preset.network == network && r.wall_seconds > 0.0)
        .map(|r| r.preset.schedule(method).steps as f64 / r.wall_seconds)
        .collect();
    if !measured.is_empty() {
        return measured.iter().sum::<f64>() / measured.len() as f64;
    }
    let small = match method {
        "qt" => 15.0,
        "cql" => 130.0,
        _ => 28.0,
    };
    if network == "paper" {
        small / 8.0
    } else {
        small
    }
}

/// Estimated seconds of one run of `cell` on one job. A QDT cell adds its CQL stage unless
/// the table's CQL cell on the same dataset trains (and caches) it.
fn run_seconds(table: &Table, cell: &plan::Cell, preset: &Preset, records: &[RunRecord]) -> f64 {
    let own = |method: &str| {
        preset.schedule(method).steps as f64 / steps_per_second(method, &preset.network, records)
    };
    let shared_stage = table
        .cells
        .iter()
        .any(|c| c.method == "cql" && c.dataset == cell.dataset);
    match cell.method.as_str() {
        "qdt" if !shared_stage => own("qdt") + own("cql"),
        method => own(method),
    }
}

fn list(results: &Path, only: Option<&str>, preset: &Preset) -> Result<()> {
    println!("preset {}: {}", preset.name, serde_json::to_string(preset)?);
    println!("presets: {}", PRESET_NAMES.join(", "));
    println!("budget rule: {}", preset.budget_description());
    for name in TABLE_NAMES {
        if only.is_some_and(|o| o != name) {
            continue;
        }
        let table = plan::table(name).map_err(|e| anyhow!(e))?;
        let runs = plan::plan(&table, preset);
        let records = current_records(&plan::table_dir(results, &table, preset), &table, preset)?;
        let seconds: f64 = runs
            .iter()
            .map(|r| run_seconds(&table, &table.cells[r.cell], preset, &records))
            .sum();
        println!(
            "\n{name}: {}\n  {} rows × {} columns = {} cells, {} runs at this preset ({} finished), about {:.1} h on one job",
            table.title,
            table.rows.len(),
            table.columns.len(),
            table.cells.len(),
            runs.len(),
            records.len(),
            seconds / 3600.0
        );
        let mut methods: Vec<&str> = Vec::new();
        for cell in &table.cells {
            if !methods.contains(&cell.method.as_str()) {
                methods.push(&cell.method);
            }
        }
        let per_method: Vec<String> = methods
            .iter()
            .map(|&method| {
                let cells: Vec<&plan::Cell> =
                    table.cells.iter().filter(|c| c.method == method).collect();
                let mean = cells
                    .iter()
                    .map(|c| run_seconds(&table, c, preset, &records))
                    .sum::<f64>()
                    / cells.len() as f64;
                let schedule = preset.schedule(method);
                let stage = if method == "qdt" {
                    format!(" + CQL stage {}", preset.cql_stage_schedule().steps)
                } else {
                    String::new()
                };
                format!(
                    "{} {} steps{stage} (≈ {:.0} s a run)",
                    method.to_uppercase(),
                    schedule.steps,
                    mean
                )
            })
            .collect();
        println!("  per method: {}", per_method.join(", "));
        println!("  datasets: {}", table.datasets().join(", "));
        for cell in &table.cells {
            let args: Vec<String> = preset
                .train_flags(cell)
                .into_iter()
                .chain(cell.args.iter().map(|a| match a {
                    plan::Arg::Plain(s) => s.clone(),
                    plan::Arg::RtgFraction(f) => format!("--set rtg_targets=[{f:.3} × expert]"),
                }))
                .collect();
            println!(
                "  {:<38} {:<14} {} --method {} {}",
                cell.row,
                cell.column,
                cell.dataset,
                cell.method,
                args.join(" ")
            );
        }
    }
    Ok(())
}

/// DIR/curves.md and DIR/curves-<dataset>.svg from the `train` runs under DIR.
fn write_curves(dir: &Path) -> Result<()> {
    use qtbench::ablate::curves;
    let runs = curves::read_runs(dir).map_err(|e| anyhow!(e))?;
    let all = curves::aggregate(&runs);
    let path = dir.join("curves.md");
    write_atomic(&path, curves::markdown(&all).as_bytes())?;
    eprintln!(
        "wrote {} ({} runs, {} curves)",
        path.display(),
        runs.len(),
        all.len()
    );
    for dataset in curves::datasets(&all) {
        let mine: Vec<&curves::Curve> = all.iter().filter(|c| c.dataset == dataset).collect();
        let picture = curves::svg(dataset, &mine).map_err(|e| anyhow!(e))?;
        let path = dir.join(format!("curves-{dataset}.svg"));
        write_atomic(&path, picture.as_bytes())?;
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}

/// A sibling binary of this one (`collect`, `train`). Under `cargo run --bin ablate`, which
/// builds only this binary, the siblings are built on first use with the same cargo, profile
/// and target directory.
fn sibling(name: &str) -> Result<PathBuf> {
    let exe = std::env::current_exe()?;
    let path = exe.with_file_name(format!("{name}{}", std::env::consts::EXE_SUFFIX));
    if path.exists() {
        return Ok(path);
    }
    let Ok(cargo) = std::env::var("CARGO") else {
        bail!(
            "{} not found beside {}; build it (cargo build --release --bins)",
            path.display(),
            exe.display()
        );
    };
    eprintln!("building collect and train beside ablate");
    let mut build = Command::new(cargo);
    build
        .args(["build", "--bin", "collect", "--bin", "train"])
        .current_dir(env!("CARGO_MANIFEST_DIR"));
    if !cfg!(debug_assertions) {
        build.arg("--release");
    }
    let status = build.status().context("running cargo build")?;
    if !status.success() || !path.exists() {
        bail!("building {name} failed ({status})");
    }
    Ok(path)
}

/// Collects `dataset` at `preset` unless it is already there; returns its manifest.
fn ensure_dataset(
    data: &Path,
    preset: &Preset,
    dataset: &str,
) -> Result<qtbench_datasets::Manifest> {
    let dir = plan::dataset_dir(data, preset, dataset);
    if !dir.join("manifest.json").exists() {
        eprintln!("collecting {dataset} into {}", dir.display());
        let mut cmd = Command::new(sibling("collect")?);
        cmd.arg(dataset).arg("--out").arg(&dir);
        if let Some(n) = preset.transitions(dataset) {
            cmd.args(["--steps", &n.to_string()]);
        }
        let status = cmd.status().context("running collect")?;
        if !status.success() {
            bail!("collect {dataset} failed ({status})");
        }
    }
    let loaded = qtbench_datasets::load(&dir)
        .with_context(|| format!("loading {} (delete it to collect it again)", dir.display()))?;
    Ok(loaded.manifest)
}

fn git_revision() -> String {
    let run = |args: &[&str]| {
        Command::new("git")
            .args(args)
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    match run(&["rev-parse", "HEAD"]) {
        Some(rev) => {
            let dirty = run(&["status", "--porcelain", "--untracked-files=no"])
                .is_some_and(|s| !s.is_empty());
            if dirty {
                format!("{rev}-dirty")
            } else {
                rev
            }
        }
        None => "unknown".into(),
    }
}

/// Steps done so far by the `train` run writing `log`, from its last line.
fn steps_done(log: &Path) -> Option<u64> {
    let text = fs::read_to_string(log).ok()?;
    text.lines().rev().find_map(|line| {
        let v: serde_json::Value = serde_json::from_str(line).ok()?;
        v["metrics"]["step"].as_u64().map(|s| s + 1)
    })
}

struct Job<'a> {
    table: &'a Table,
    preset: &'a Preset,
    device: DeviceChoice,
    run: Run,
    manifest: qtbench_datasets::Manifest,
    dataset_dir: PathBuf,
}

fn run_table(args: &Args, table: &Table, preset: &Preset) -> Result<()> {
    let dir = plan::table_dir(&args.results, table, preset);
    let runs_dir = dir.join("runs");
    fs::create_dir_all(&runs_dir).with_context(|| format!("creating {}", runs_dir.display()))?;
    let mut runs = plan::plan(table, preset);
    let total_planned = runs.len();
    if let Some(shard) = &args.shard {
        let (i, n) = plan::parse_shard(shard).map_err(|e| anyhow!(e))?;
        runs = plan::shard(runs, i, n);
    }
    let mut pending: Vec<Run> = Vec::new();
    let mut out_of_date: Vec<(Run, RunRecord)> = Vec::new();
    for run in &runs {
        let path = dir.join(format!("{}.json", run.stem(table)));
        match fs::read(&path)
            .ok()
            .and_then(|b| serde_json::from_slice::<RunRecord>(&b).ok())
        {
            Some(record) if plan::is_current(&record, table, preset) => {}
            Some(record) => {
                out_of_date.push((run.clone(), record));
                pending.push(run.clone());
            }
            None => pending.push(run.clone()),
        }
    }
    eprintln!(
        "{}: {} runs planned at preset {}, {} in this shard, {} to do",
        table.name,
        total_planned,
        preset.variant_name(),
        runs.len(),
        pending.len()
    );
    if let Some((run, record)) = out_of_date.first() {
        let moved = supersede(&dir, table, &out_of_date)?;
        let cell = &table.cells[run.cell];
        eprintln!(
            "{} finished runs were made with settings their cells no longer have; their records \
             move to {} and they run again (e.g. {}: was `{}`, is `{}`)",
            out_of_date.len(),
            moved.display(),
            run.stem(table),
            plan::recorded_key(record, cell),
            plan::run_key(cell, run.seed, preset),
        );
    }
    // Datasets first (collection is itself parallel), in the table's order.
    let mut manifests = std::collections::HashMap::new();
    for run in &pending {
        let dataset = &table.cells[run.cell].dataset;
        if !manifests.contains_key(dataset) {
            manifests.insert(
                dataset.clone(),
                ensure_dataset(&args.data, preset, dataset)?,
            );
        }
    }
    if args.collect_only {
        for dataset in table.datasets() {
            if !manifests.contains_key(&dataset) {
                ensure_dataset(&args.data, preset, &dataset)?;
            }
        }
        return Ok(());
    }
    let jobs: VecDeque<Job> = pending
        .into_iter()
        .map(|run| {
            let dataset = &table.cells[run.cell].dataset;
            Job {
                table,
                preset,
                device: args.device,
                manifest: manifests[dataset].clone(),
                dataset_dir: plan::dataset_dir(&args.data, preset, dataset),
                run,
            }
        })
        .collect();
    let count = jobs.len();
    let queue = Mutex::new(jobs);
    let bars = MultiProgress::new();
    let overall = bars.add(ProgressBar::new(count as u64));
    overall.set_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} runs, eta {eta} {msg}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    overall.set_prefix(format!("{} ({})", table.name, preset.name));
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let jobs = args.jobs.unwrap_or(cores).max(1);
    let threads = (cores / jobs).max(1);
    let revision = git_revision();
    let cache = args.results.join("cache");
    let failures = Mutex::new(Vec::new());
    std::thread::scope(|scope| {
        for _ in 0..jobs {
            scope.spawn(|| loop {
                let Some(job) = queue.lock().expect("queue").pop_front() else {
                    break;
                };
                let stem = job.run.stem(job.table);
                let bar = bars.insert_before(&overall, ProgressBar::new(job.preset.steps as u64));
                bar.set_style(
                    ProgressStyle::with_template("  {prefix:40} [{bar:20}] {pos}/{len} {per_sec}")
                        .expect("valid template")
                        .progress_chars("=> "),
                );
                bar.set_prefix(stem.clone());
                let result = execute(&job, &dir, &runs_dir, &cache, threads, &revision, &bar);
                bar.finish_and_clear();
                bars.remove(&bar);
                match result {
                    Ok(score) => overall.set_message(format!("{stem}: last {score:.1}")),
                    Err(e) => failures
                        .lock()
                        .expect("failures")
                        .push(format!("{stem}: {e:#}")),
                }
                overall.inc(1);
            });
        }
    });
    overall.finish();
    let failures = failures.into_inner().expect("failures");
    if !failures.is_empty() {
        bail!(
            "{} runs failed (their logs are under {}):\n{}",
            failures.len(),
            runs_dir.display(),
            failures.join("\n")
        );
    }
    Ok(())
}

/// Trains one (cell, seed) with `train` and writes its record; returns its last score.
fn execute(
    job: &Job,
    dir: &Path,
    runs_dir: &Path,
    cache: &Path,
    threads: usize,
    revision: &str,
    bar: &ProgressBar,
) -> Result<f64> {
    let cell = &job.table.cells[job.run.cell];
    let stem = job.run.stem(job.table);
    let out = runs_dir.join(&stem);
    // A half-done run of other settings cannot resume (train refuses its checkpoint): start it
    // over. A working directory without a key predates keys; train checks its checkpoint.
    let key = plan::run_key(cell, job.run.seed, job.preset);
    let key_path = out.join("run-key.txt");
    if fs::read_to_string(&key_path).is_ok_and(|k| k != key) {
        fs::remove_dir_all(&out)
            .with_context(|| format!("clearing {} (other settings)", out.display()))?;
    }
    fs::create_dir_all(&out)?;
    write_atomic(&key_path, key.as_bytes())?;
    let args = plan::train_args(
        cell,
        job.run.seed,
        job.preset,
        &job.dataset_dir,
        &out,
        cache,
        job.manifest.reference_scores.expert,
    );
    let mut args = args;
    if job.device != DeviceChoice::Cpu {
        args.extend(["--device".to_string(), job.device.to_string()]);
    }
    let log = fs::File::create(out.join("train.log"))?;
    let start = Instant::now();
    let mut child = Command::new(sibling("train")?)
        .args(&args)
        .env("RAYON_NUM_THREADS", threads.to_string())
        .stdout(log.try_clone()?)
        .stderr(log)
        .stdin(Stdio::null())
        .spawn()
        .context("starting train")?;
    let status = loop {
        if let Some(status) = child.try_wait()? {
            break status;
        }
        if let Some(done) = steps_done(&out.join("log.jsonl")) {
            bar.set_position(done.min(job.preset.steps as u64));
        }
        std::thread::sleep(Duration::from_millis(500));
    };
    if !status.success() {
        let log = fs::read_to_string(out.join("train.log")).unwrap_or_default();
        let tail: Vec<&str> = log.lines().rev().take(5).collect();
        bail!(
            "train {} failed ({status}): {}",
            args.join(" "),
            tail.into_iter().rev().collect::<Vec<_>>().join(" | ")
        );
    }
    let train_result: serde_json::Value =
        serde_json::from_slice(&fs::read(out.join("result.json"))?)?;
    let score = |key: &str| {
        train_result["summary"][key][1]["mean_normalized"]
            .as_f64()
            .ok_or_else(|| anyhow!("train's result.json has no {key} evaluation"))
    };
    let record = RunRecord {
        table: job.table.name.to_string(),
        row: cell.row.clone(),
        column: cell.column.clone(),
        method: cell.method.clone(),
        dataset: cell.dataset.clone(),
        dataset_sha256: job.manifest.sha256.clone(),
        seed: job.run.seed,
        preset: job.preset.clone(),
        git_revision: revision.to_string(),
        last: score("last")?,
        best: score("best")?,
        // Training and evaluation of this process (a resumed run counts only its own part).
        wall_seconds: train_result["summary"]["train_seconds"]
            .as_f64()
            .unwrap_or_else(|| start.elapsed().as_secs_f64()),
        train_result,
        run_key: Some(key.clone()),
    };
    write_atomic(
        &dir.join(format!("{stem}.json")),
        &serde_json::to_vec_pretty(&record)?,
    )?;
    Ok(record.last)
}

/// Moves the records of `runs` (finished with other settings) to `<dir>/superseded/`, named
/// by their git revision, so nothing finished is lost; returns that directory.
fn supersede(dir: &Path, table: &Table, runs: &[(Run, RunRecord)]) -> Result<PathBuf> {
    let target = dir.join("superseded");
    fs::create_dir_all(&target)?;
    for (run, record) in runs {
        let stem = run.stem(table);
        let revision: String = record.git_revision.chars().take(12).collect();
        let mut path = target.join(format!("{stem}@{revision}.json"));
        let mut n = 1;
        while path.exists() {
            n += 1;
            path = target.join(format!("{stem}@{revision}-{n}.json"));
        }
        let from = dir.join(format!("{stem}.json"));
        fs::rename(&from, &path)
            .with_context(|| format!("moving {} to {}", from.display(), path.display()))?;
    }
    Ok(target)
}

/// The records under the table's directory that its cells run now (a record of settings a
/// cell no longer has is left out and counted).
fn current_records(dir: &Path, table: &Table, preset: &Preset) -> Result<Vec<RunRecord>> {
    let mut records = report::read_records(dir).map_err(|e| anyhow!(e))?;
    let before = records.len();
    records.retain(|r| plan::is_current(r, table, preset));
    if records.len() < before {
        eprintln!(
            "{}: {} of {} records in {} were made with settings their cells no longer have; \
             left out (`ablate {}` moves them to superseded/ and reruns them)",
            table.name,
            before - records.len(),
            before,
            dir.display(),
            table.name
        );
    }
    Ok(records)
}

fn write_report(results: &Path, table: &Table, preset: &Preset) -> Result<()> {
    let dir = plan::table_dir(results, table, preset);
    let records = current_records(&dir, table, preset)?;
    fs::create_dir_all(&dir)?;
    let md = report::markdown(table, preset, &records);
    write_atomic(&dir.join("report.md"), md.as_bytes())?;
    write_atomic(
        &dir.join("report.csv"),
        report::csv(table, preset, &records).as_bytes(),
    )?;
    let svg = report::svg(table, preset, &records).map_err(|e| anyhow!(e))?;
    write_atomic(&dir.join("report.svg"), svg.as_bytes())?;
    println!("{md}");
    println!(
        "-> {}",
        ["report.md", "report.csv", "report.svg"]
            .map(|f| dir.join(f).display().to_string())
            .join(", ")
    );
    Ok(())
}

/// An entity-path part: letters, digits, `-` and `_` only.
fn part(text: &str) -> String {
    text.chars()
        .map(|c| {
            if c.is_alphanumeric() || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

#[cfg(not(feature = "rerun"))]
fn record(args: &Args, _: &Table, _: &Preset) -> Result<()> {
    if args.record.is_some() {
        bail!("this build has no rerun support; rebuild with the default `rerun` feature");
    }
    let _ = part;
    Ok(())
}

#[cfg(feature = "rerun")]
fn record(args: &Args, table: &Table, preset: &Preset) -> Result<()> {
    let Some(path) = &args.record else {
        return Ok(());
    };
    let dir = plan::table_dir(&args.results, table, preset);
    let records = current_records(&dir, table, preset)?;
    let rec = rerun::RecordingStreamBuilder::new("qtbench-ablate").save(path)?;
    let mut mazes_drawn = std::collections::HashSet::new();
    for r in &records {
        let root = format!(
            "{}/{}/{}/s{}",
            part(table.name),
            part(&r.row),
            part(&r.column),
            r.seed
        );
        let maze = r.dataset.starts_with("maze2d-");
        if maze && mazes_drawn.insert(r.row.clone()) {
            let env_id = r.train_result["summary"]["env_id"]
                .as_str()
                .unwrap_or_default()
                .to_string();
            if let Ok(env) = qtbench_envs::make_maze2d(&env_id) {
                qtbench_envs::rerun_scene::log_maze(
                    &rec,
                    &format!("{}/{}/maze", part(table.name), part(&r.row)),
                    env.layout(),
                )?;
            }
        }
        if let Some(evaluations) = r.train_result["summary"]["evaluations"].as_array() {
            for e in evaluations {
                let (Some(step), Some(score)) = (e[0].as_i64(), e[1]["mean_normalized"].as_f64())
                else {
                    continue;
                };
                rec.set_time_sequence("step", step);
                rec.log(
                    format!("{root}/eval/normalized_score"),
                    &rerun::Scalars::single(score),
                )?;
            }
        }
        let run_dir = dir
            .join("runs")
            .join(format!("{}-s{}", plan_slug(table, r), r.seed));
        if let Ok(log) = fs::read_to_string(run_dir.join("log.jsonl")) {
            for line in log.lines() {
                let Ok(v) = serde_json::from_str::<serde_json::Value>(line) else {
                    continue;
                };
                if v["kind"] != "train" {
                    continue;
                }
                let Some(metrics) = v["metrics"].as_object() else {
                    continue;
                };
                let Some(step) = metrics.get("step").and_then(|s| s.as_i64()) else {
                    continue;
                };
                rec.set_time_sequence("step", step + 1);
                for (name, value) in metrics.iter().filter(|(k, _)| *k != "step") {
                    if let Some(value) = value.as_f64() {
                        rec.log(
                            format!("{root}/train/{}", part(name)),
                            &rerun::Scalars::single(value),
                        )?;
                    }
                }
            }
        }
        if let Ok(bytes) = fs::read(run_dir.join("last_eval_paths.json")) {
            let paths: serde_json::Value = serde_json::from_slice(&bytes)?;
            let episodes: Vec<Vec<[f32; 2]>> =
                serde_json::from_value(paths["episodes"].clone()).unwrap_or_default();
            if maze {
                rec.set_time_sequence("step", paths["step"].as_i64().unwrap_or(0));
                let strips: Vec<Vec<[f32; 3]>> = episodes
                    .iter()
                    .map(|p| p.iter().map(|q| [q[0], q[1], 0.0]).collect())
                    .collect();
                rec.log(
                    format!("{root}/last_eval/paths"),
                    &rerun::LineStrips3D::new(strips),
                )?;
            } else {
                for (e, episode) in episodes.iter().enumerate() {
                    for (t, o) in episode.iter().enumerate() {
                        rec.set_time_sequence("env_step", t as i64);
                        rec.log(
                            format!("{root}/last_eval/episode{e}/obs0"),
                            &rerun::Scalars::single(o[0] as f64),
                        )?;
                        rec.log(
                            format!("{root}/last_eval/episode{e}/obs1"),
                            &rerun::Scalars::single(o[1] as f64),
                        )?;
                    }
                }
            }
        }
    }
    rec.flush_blocking()?;
    eprintln!("recording -> {}", path.display());
    Ok(())
}

/// The slug of the cell a record belongs to.
#[cfg(feature = "rerun")]
fn plan_slug(table: &Table, r: &RunRecord) -> String {
    table
        .cell(&r.row, &r.column)
        .map(|c| c.slug())
        .unwrap_or_else(|| part(&format!("{}--{}", r.row, r.column)))
}
