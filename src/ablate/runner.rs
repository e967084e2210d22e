//! Running a table: its datasets collected, each (cell, seed) trained by `train` as a user
//! would run it, records written atomically, out-of-date ones superseded, the report written.

use std::collections::HashMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use qtbench_agent::DeviceChoice;
use qtbench_datasets::format::write_atomic;

use crate::ablate::options::Options;
use crate::ablate::queue::{self, RunQueue, StageKey, Staged};
use crate::ablate::report::{self, RunRecord};
use crate::ablate::{self as plan, Preset, Run, Table};
use crate::ablate::{report_aggregate, report_protocol};
use crate::provenance;

/// A sibling binary of this one (`collect`, `train`). Under `cargo run --bin ablate`, which
/// builds only this binary, the siblings are built on first use with the same cargo, profile
/// and target directory.
pub(crate) fn sibling(name: &str) -> Result<PathBuf> {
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

/// An OS lock on a file (created if missing), held until dropped. The kernel releases it when
/// its holder dies, so a killed process leaves no stale claim; `train`'s CQL stage cache locks
/// the same way.
pub(crate) struct Claim(#[allow(dead_code)] fs::File);

impl Claim {
    fn open(path: &Path) -> Result<fs::File> {
        fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(path)
            .with_context(|| format!("opening the lock {}", path.display()))
    }

    /// The lock now, or None while another process holds it.
    pub(crate) fn try_take(path: &Path) -> Result<Option<Claim>> {
        let file = Self::open(path)?;
        match file.try_lock() {
            Ok(()) => Ok(Some(Claim(file))),
            Err(fs::TryLockError::WouldBlock) => Ok(None),
            Err(fs::TryLockError::Error(e)) => {
                Err(e).with_context(|| format!("locking {}", path.display()))
            }
        }
    }

    /// The lock, once whoever holds it lets go.
    pub(crate) fn wait(path: &Path) -> Result<Claim> {
        let file = Self::open(path)?;
        file.lock()
            .with_context(|| format!("locking {}", path.display()))?;
        Ok(Claim(file))
    }
}

/// Collects `dataset` at `preset` unless it is already there; returns its manifest.
pub(crate) fn ensure_dataset(
    data: &Path,
    preset: &Preset,
    dataset: &str,
) -> Result<qtbench_datasets::Manifest> {
    let dir = plan::dataset_dir(data, preset, dataset);
    // One process collects a dataset; another waits for it and then loads what it wrote.
    let parent = dir.parent().expect("a dataset directory has a parent");
    fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    let lock = parent.join(format!("{dataset}.lock"));
    let _claim = match Claim::try_take(&lock)? {
        Some(claim) => claim,
        None => {
            eprintln!(
                "waiting for another process collecting {dataset} into {}",
                dir.display()
            );
            Claim::wait(&lock)?
        }
    };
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
    // Under the lock no one else is writing it: a dataset that does not load is damaged.
    let loaded = qtbench_datasets::load(&dir)
        .with_context(|| format!("loading {} (delete it to collect it again)", dir.display()))?;
    Ok(loaded.manifest)
}

/// Refuses to train from a build of uncommitted code unless the user allows it: a record must
/// name code someone can check out and build again.
pub(crate) fn refuse_unpinned(uncommitted: &[&str], allow_dirty: bool) -> Result<()> {
    if uncommitted.is_empty() || allow_dirty {
        return Ok(());
    }
    let shown: Vec<&str> = uncommitted.iter().take(8).copied().collect();
    bail!(
        "this build of qtbench was compiled from a tree with uncommitted changes ({}{}), so its \
         records could not be reproduced: commit them and rebuild, or pass --allow-dirty (the \
         records then say \"-dirty\" and the reports mark their cells)",
        shown.join(", "),
        if uncommitted.len() > shown.len() {
            format!(" and {} more", uncommitted.len() - shown.len())
        } else {
            String::new()
        }
    )
}

/// Refuses a `train` beside this ablate that was built from other training code, before any
/// run trains (each record also checks it, for a binary replaced mid-table): its
/// `--version` names the digest's first 16 digits, as this build's does.
fn refuse_train_of_other_code() -> Result<()> {
    let train = sibling("train")?;
    let out = Command::new(&train)
        .arg("--version")
        .output()
        .with_context(|| format!("running {} --version", train.display()))?;
    let version = String::from_utf8_lossy(&out.stdout);
    if !version.contains(&format!(
        "training code {}",
        &provenance::TRAINING_CODE[..16]
    )) {
        bail!(
            "{} was built from other training code than this ablate ({}: `{}`); rebuild both \
             (cargo build --release --bins)",
            train.display(),
            provenance::LONG_VERSION,
            version.trim()
        );
    }
    Ok(())
}

/// Steps done so far by the `train` run writing `log`, from its last line.
pub(crate) fn steps_done(log: &Path) -> Option<u64> {
    let text = fs::read_to_string(log).ok()?;
    text.lines().rev().find_map(|line| {
        let v: serde_json::Value = serde_json::from_str(line).ok()?;
        v["metrics"]["step"].as_u64().map(|s| s + 1)
    })
}

/// Tells the queue, when dropped, that the run holding this stage has ended.
struct StageRelease<'q, T: Staged>(&'q Mutex<RunQueue<T>>, Option<StageKey>);

impl<T: Staged> Drop for StageRelease<'_, T> {
    fn drop(&mut self) {
        if let Ok(mut queue) = self.0.lock() {
            queue.finished(self.1.take());
        }
    }
}

impl Staged for Job<'_> {
    fn stage(&self) -> Option<StageKey> {
        let cell = &self.table.cells[self.run.cell];
        cell.method
            .reads_cql_stage()
            .then(|| (cell.dataset.clone(), self.run.seed))
    }

    fn trains_stage(&self) -> bool {
        queue::trains_stage(self.table.cells[self.run.cell].method)
    }
}

pub(crate) struct Job<'a> {
    table: &'a Table,
    preset: &'a Preset,
    device: DeviceChoice,
    run: Run,
    manifest: qtbench_datasets::Manifest,
    dataset_dir: PathBuf,
}

pub(crate) fn run_table(args: &Options, table: &Table, preset: &Preset) -> Result<()> {
    let dir = plan::table_dir(&args.results, table, preset);
    let runs_dir = dir.join("runs");
    fs::create_dir_all(&runs_dir).with_context(|| format!("creating {}", runs_dir.display()))?;
    let pending = pending_runs(args, table, preset, &dir)?;
    if !pending.is_empty() && !args.collect_only {
        refuse_unpinned(&provenance::uncommitted(), args.allow_dirty)?;
        refuse_train_of_other_code()?;
    }
    let manifests = collect_datasets(args, table, preset, &pending)?;
    if args.collect_only {
        return Ok(());
    }
    let jobs = pending.into_iter().map(|run| {
        let dataset = &table.cells[run.cell].dataset;
        Job {
            table,
            preset,
            device: args.device,
            manifest: manifests[dataset].clone(),
            dataset_dir: plan::dataset_dir(&args.data, preset, dataset),
            run,
        }
    });
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let jobs_side_by_side = args.jobs.unwrap_or(cores).max(1);
    let workers = Workers::new(
        table,
        preset,
        jobs,
        WorkerSettings {
            dir: &dir,
            runs_dir: &runs_dir,
            cache: args.results.join("cache"),
            threads: (cores / jobs_side_by_side).max(1),
            revision: provenance::revision_label(),
        },
    );
    // Each run is claimed before it trains, so two processes on one table (a second terminal,
    // a job array without --shard) never train one run twice: a run claimed elsewhere waits
    // for the second pass, which takes each claim once its holder lets go (or dies) and trains
    // only what the holder did not finish.
    workers.train(jobs_side_by_side, false);
    if workers.wait_for_others(table, args.no_wait) {
        workers.train(jobs_side_by_side, true);
    }
    workers.finish(&runs_dir)
}

/// The shard's runs that have no current record: records of settings their cells no longer
/// have move to `superseded/`, and runs another table trained identically are copied in.
fn pending_runs(args: &Options, table: &Table, preset: &Preset, dir: &Path) -> Result<Vec<Run>> {
    let mut runs = plan::plan(table, preset);
    let total_planned = runs.len();
    if let Some(shard) = &args.shard {
        let (i, n) = plan::parse_shard(shard).map_err(|e| anyhow!(e))?;
        runs = plan::shard(runs, i, n);
    }
    let mut pending: Vec<Run> = Vec::new();
    let mut out_of_date: Vec<(Run, RunRecord)> = Vec::new();
    let mut unpinned: Vec<(Run, RunRecord)> = Vec::new();
    // Marked from all of a cell's current records, whichever shard trains which seed.
    // Only cells `--columns`/`--rows` select, which this process then trains.
    let selected = selection(table, &args.columns, &args.rows)?;
    let unpinned_cells: Vec<usize> = if args.retrain_unpinned {
        unpinned_cells(table, &current_records(dir, table, preset)?)
            .into_iter()
            .filter(|&cell| selected(cell))
            .collect()
    } else {
        Vec::new()
    };
    for run in &runs {
        let path = dir.join(format!("{}.json", run.stem(table)));
        let record = match fs::read(&path) {
            Ok(bytes) => match RunRecord::parse(&bytes, &path) {
                Ok(record) => Some(record),
                // Trained again, its replacement written over it.
                Err(e) => {
                    eprintln!("warning: {e}; the run trains again");
                    None
                }
            },
            Err(_) => None,
        };
        match record {
            Some(record)
                if args.retrain_unpinned
                    && unpinned_cells.contains(&run.cell)
                    && record.training_code.as_deref() != Some(provenance::TRAINING_CODE) =>
            {
                unpinned.push((run.clone(), record));
                pending.push(run.clone());
            }
            Some(record) if plan::is_current(&record, table, preset) => {}
            Some(record) => {
                out_of_date.push((run.clone(), record));
                pending.push(run.clone());
            }
            None => pending.push(run.clone()),
        }
    }
    if let Some((run, record)) = out_of_date.first() {
        let moved = supersede(dir, table, &out_of_date)?;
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
    if !unpinned.is_empty() {
        let moved = supersede(dir, table, &unpinned)?;
        eprintln!(
            "{} finished runs of {} cells were trained by other code than this build's (uncommitted, \
             or another version of the training code than their cell's other seeds); their records \
             move to {} and they train again",
            unpinned.len(),
            unpinned_cells.len(),
            moved.display()
        );
    }
    // After superseding, so a copy is never moved away as out of date; a cell retrained for
    // its code copies only runs of this build's code.
    let only_code = args.retrain_unpinned.then_some(provenance::TRAINING_CODE);
    let (pending, adopted) = adopt_shared(&args.results, dir, table, preset, pending, only_code)?;
    let pending: Vec<Run> = pending
        .into_iter()
        .filter(|run| selected(run.cell))
        .collect();
    eprintln!(
        "{}: {} runs planned at preset {}, {} in this shard, {} to do{}",
        table.name,
        total_planned,
        preset.variant_name(),
        runs.len(),
        pending.len(),
        if adopted > 0 {
            format!(" ({adopted} copied from other tables' identical runs)")
        } else {
            String::new()
        }
    );
    Ok(pending)
}

/// The manifests of the datasets `pending` trains on, collected first (collection is itself
/// parallel) in the table's order; with `--collect-only`, every dataset of the table.
fn collect_datasets(
    args: &Options,
    table: &Table,
    preset: &Preset,
    pending: &[Run],
) -> Result<HashMap<String, qtbench_datasets::Manifest>> {
    let mut manifests = HashMap::new();
    let mut datasets: Vec<String> = pending
        .iter()
        .map(|run| table.cells[run.cell].dataset.clone())
        .collect();
    if args.collect_only {
        datasets.extend(table.datasets());
    }
    for dataset in datasets {
        if let std::collections::hash_map::Entry::Vacant(slot) = manifests.entry(dataset) {
            let manifest = ensure_dataset(&args.data, preset, slot.key())?;
            slot.insert(manifest);
        }
    }
    Ok(manifests)
}

/// What every worker of a table shares but its queue.
struct WorkerSettings<'a> {
    dir: &'a Path,
    runs_dir: &'a Path,
    cache: PathBuf,
    threads: usize,
    revision: String,
}

/// The workers of one table: its queue, the progress bars, and what failed or waits on
/// another process.
struct Workers<'a> {
    queue: Mutex<RunQueue<Job<'a>>>,
    bars: MultiProgress,
    overall: ProgressBar,
    failures: Mutex<Vec<String>>,
    elsewhere: Mutex<Vec<Job<'a>>>,
    settings: WorkerSettings<'a>,
}

impl<'a> Workers<'a> {
    fn new(
        table: &Table,
        preset: &Preset,
        jobs: impl IntoIterator<Item = Job<'a>>,
        settings: WorkerSettings<'a>,
    ) -> Self {
        let queue = RunQueue::new(jobs);
        let bars = MultiProgress::new();
        let overall = bars.add(ProgressBar::new(queue.len() as u64));
        overall.set_style(
            ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} runs, eta {eta} {msg}")
                .expect("valid template")
                .progress_chars("=> "),
        );
        overall.set_prefix(format!("{} ({})", table.name, preset.name));
        Self {
            queue: Mutex::new(queue),
            bars,
            overall,
            failures: Mutex::new(Vec::new()),
            elsewhere: Mutex::new(Vec::new()),
            settings,
        }
    }

    /// `jobs` workers take runs off the queue until it is empty. In the first pass a run
    /// claimed by another process is set aside; in the second (`blocking`) each waits for its
    /// claim.
    fn train(&self, jobs: usize, blocking: bool) {
        std::thread::scope(|scope| {
            for _ in 0..jobs {
                scope.spawn(|| loop {
                    let Some((job, stage)) = self.queue.lock().expect("queue").take() else {
                        break;
                    };
                    // The stage counts as in training until this iteration ends, however.
                    let _stage = StageRelease(&self.queue, stage);
                    if self.train_claimed(job, blocking) {
                        self.overall.inc(1);
                    }
                });
            }
        });
    }

    /// Claims `job`'s run and trains it, unless another process holds it (first pass: set
    /// aside, and false, since it is not done) or finished it meanwhile.
    fn train_claimed(&self, job: Job<'a>, blocking: bool) -> bool {
        let stem = job.run.stem(job.table);
        let claim_path = self.settings.runs_dir.join(format!("{stem}.claim"));
        let claim = if blocking {
            Claim::wait(&claim_path).map(Some)
        } else {
            Claim::try_take(&claim_path)
        };
        let _claim = match claim {
            Ok(Some(claim)) => claim,
            Ok(None) => {
                self.elsewhere.lock().expect("elsewhere").push(job);
                return false;
            }
            Err(e) => {
                self.failed(format!("{stem}: {e:#}"));
                return true;
            }
        };
        // Finished by whoever held the claim since this process planned it.
        if is_finished(self.settings.dir, &job) {
            return true;
        }
        let steps = job
            .preset
            .schedule(job.table.cells[job.run.cell].method)
            .steps;
        let bar = self
            .bars
            .insert_before(&self.overall, ProgressBar::new(steps as u64));
        bar.set_style(
            ProgressStyle::with_template("  {prefix:40} [{bar:20}] {pos}/{len} {per_sec}")
                .expect("valid template")
                .progress_chars("=> "),
        );
        bar.set_prefix(stem.clone());
        let s = &self.settings;
        let result = execute(
            &job,
            s.dir,
            s.runs_dir,
            &s.cache,
            s.threads,
            &s.revision,
            &bar,
        );
        bar.finish_and_clear();
        self.bars.remove(&bar);
        match result {
            Ok(score) => {
                self.bars
                    .suspend(|| eprintln!("trained {stem}: last {score:.1}"));
                self.overall.set_message(format!("{stem}: last {score:.1}"));
            }
            Err(e) => self.failed(format!("{stem}: {e:#}")),
        }
        true
    }

    fn failed(&self, message: String) {
        self.failures.lock().expect("failures").push(message);
    }

    /// After the first pass: the runs another process was training go back on the queue for
    /// the blocking pass (true), or with `no_wait` are reported and left (false).
    fn wait_for_others(&self, table: &Table, no_wait: bool) -> bool {
        let waiting = std::mem::take(&mut *self.elsewhere.lock().expect("elsewhere"));
        if waiting.is_empty() {
            return false;
        }
        let names: Vec<String> = waiting.iter().map(|j| j.run.stem(table)).collect();
        if no_wait {
            self.bars.suspend(|| {
                eprintln!(
                    "{} runs are training in another process (--no-wait): {}",
                    names.len(),
                    names.join(", ")
                )
            });
            self.overall.inc(names.len() as u64);
            return false;
        }
        self.bars.suspend(|| {
            eprintln!(
                "waiting for {} runs another process is training: {}",
                names.len(),
                names.join(", ")
            )
        });
        self.queue.lock().expect("queue").refill(waiting);
        true
    }

    /// The table's outcome: an error listing every run that failed.
    fn finish(self, runs_dir: &Path) -> Result<()> {
        self.overall.finish();
        let failures = self.failures.into_inner().expect("failures");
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
}

/// Whether `--columns` and `--rows` select `cell` (an empty list selects every one); an unknown
/// label is an error that lists the table's.
fn selection<'t>(
    table: &'t Table,
    columns: &'t [String],
    rows: &'t [String],
) -> Result<impl Fn(usize) -> bool + 't> {
    for (flag, asked, known) in [
        ("--columns", columns, &table.columns),
        ("--rows", rows, &table.rows),
    ] {
        if let Some(unknown) = asked.iter().find(|c| !known.contains(c)) {
            let what = if flag == "--rows" { "row" } else { "column" };
            anyhow::bail!(
                "{flag}: the {} table has no {what} `{unknown}`; its {what}s: {}",
                table.name,
                known.join(", ")
            );
        }
    }
    Ok(move |cell: usize| {
        let cell = &table.cells[cell];
        (columns.is_empty() || columns.contains(&cell.column))
            && (rows.is_empty() || rows.contains(&cell.row))
    })
}

/// Every current record of the tables other than `table` at `preset`, by the key it was
/// trained under (the first found where two tables hold the same run).
pub(crate) fn shared_records(
    results: &Path,
    table: &Table,
    preset: &Preset,
) -> Result<HashMap<String, RunRecord>> {
    let mut shared = HashMap::new();
    for name in plan::TABLE_NAMES.iter().filter(|n| **n != table.name) {
        let other = plan::table(name).map_err(|e| anyhow!(e))?;
        let other_dir = plan::table_dir(results, &other, preset);
        let records = report::read_records(&other_dir).map_err(|e| {
            anyhow!(
                "{e} (reading the {name} table's records, which {} shares)",
                table.name
            )
        })?;
        for record in records {
            if !plan::is_current(&record, &other, preset) {
                continue;
            }
            let cell = other
                .cell(&record.row, &record.column)
                .expect("a current record has its cell");
            shared
                .entry(plan::recorded_key(&record, cell))
                .or_insert(record);
        }
    }
    Ok(shared)
}

/// The `pending` runs of `table` no other table at `preset` has trained, and how many others
/// had: a run whose key (every `train` argument and the data's size) another table's finished
/// run has is that run, so its record is copied into `dir` under this table's row and column
/// (with where it came from) rather than trained twice. Table 1's maze cells are the stitching
/// table's, its dense-body cells the sparse-reward table's.
pub(crate) fn adopt_shared(
    results: &Path,
    dir: &Path,
    table: &Table,
    preset: &Preset,
    pending: Vec<Run>,
    only_code: Option<&str>,
) -> Result<(Vec<Run>, usize)> {
    if pending.is_empty() {
        return Ok((pending, 0));
    }
    let shared = shared_records(results, table, preset)?;
    let mut left = Vec::new();
    let mut adopted = 0;
    for run in pending {
        let cell = &table.cells[run.cell];
        let Some(source) = shared
            .get(&plan::run_key(cell, run.seed, preset))
            .filter(|r| r.method == cell.method && r.dataset == cell.dataset && r.seed == run.seed)
            .filter(|r| only_code.is_none() || r.training_code.as_deref() == only_code)
        else {
            left.push(run);
            continue;
        };
        let origin = format!("{}/{}/{}", source.table, source.row, source.column);
        let copy = RunRecord {
            table: table.name.to_string(),
            row: cell.row.clone(),
            column: cell.column.clone(),
            shared_from: Some(source.shared_from.clone().unwrap_or(origin)),
            sha256: None,
            ..source.clone()
        }
        .sealed();
        write_atomic(
            &dir.join(format!("{}.json", run.stem(table))),
            &serde_json::to_vec_pretty(&copy)?,
        )?;
        adopted += 1;
    }
    Ok((left, adopted))
}

/// The cells (indices into `table.cells`) whose current records ran uncommitted code or more
/// than one version of the training code: those the report marks ‡ or §.
pub(crate) fn unpinned_cells(table: &Table, records: &[RunRecord]) -> Vec<usize> {
    table
        .cells
        .iter()
        .enumerate()
        .filter(|(_, c)| {
            report::cell_stats(records, &c.row, &c.column)
                .is_some_and(|s| s.has_uncommitted_code() || s.mixes_code())
        })
        .map(|(i, _)| i)
        .collect()
}

/// Whether `job`'s record exists and is what its cell runs now.
fn is_finished(dir: &Path, job: &Job) -> bool {
    fs::read(dir.join(format!("{}.json", job.run.stem(job.table))))
        .ok()
        .and_then(|bytes| RunRecord::parse(&bytes, &dir.join(job.run.stem(job.table))).ok())
        .is_some_and(|record| plan::is_current(&record, job.table, job.preset))
}

/// Trains one (cell, seed) with `train` and writes its record; returns its last score.
pub(crate) fn execute(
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
    // A half-done run of other settings, or of other training code, cannot resume (train
    // refuses its checkpoint): start it over. A working directory without a key predates keys;
    // train checks its checkpoint.
    let key = plan::run_key(cell, job.run.seed, job.preset);
    let stamp = format!("{key}\ntraining code {}", provenance::TRAINING_CODE);
    let key_path = out.join("run-key.txt");
    if fs::read_to_string(&key_path).is_ok_and(|k| k != stamp) {
        fs::remove_dir_all(&out)
            .with_context(|| format!("clearing {} (other settings or code)", out.display()))?;
    }
    fs::create_dir_all(&out)?;
    write_atomic(&key_path, stamp.as_bytes())?;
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
            bar.set_position(done.min(bar.length().unwrap_or(done)));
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
    // `train` is a sibling binary: one built from other code would make a record that names
    // the wrong code.
    let train_code = train_result["code"]["training_code_sha256"].as_str();
    if train_code != Some(provenance::TRAINING_CODE) {
        bail!(
            "{} was built from other training code ({}) than this ablate ({}); rebuild both \
             (cargo build --release --bins)",
            sibling("train")?.display(),
            train_code.unwrap_or("none recorded"),
            provenance::TRAINING_CODE
        );
    }
    let score = |key: &str| {
        train_result["summary"][key][1]["mean_normalized"]
            .as_f64()
            .ok_or_else(|| anyhow!("train's result.json has no {key} evaluation"))
    };
    let record = RunRecord {
        table: job.table.name.to_string(),
        row: cell.row.clone(),
        column: cell.column.clone(),
        method: cell.method.to_string(),
        dataset: cell.dataset.clone(),
        dataset_sha256: job.manifest.sha256.clone(),
        seed: job.run.seed,
        preset: job.preset.clone(),
        git_revision: revision.to_string(),
        training_code: Some(provenance::TRAINING_CODE.to_string()),
        last: score("last")?,
        best: score("best")?,
        // Training and evaluation of this process (a resumed run counts only its own part).
        wall_seconds: train_result["summary"]["train_seconds"]
            .as_f64()
            .unwrap_or_else(|| start.elapsed().as_secs_f64()),
        train_result,
        run_key: Some(key.clone()),
        shared_from: None,
        sha256: None,
    }
    .sealed();
    write_atomic(
        &dir.join(format!("{stem}.json")),
        &serde_json::to_vec_pretty(&record)?,
    )?;
    Ok(record.last)
}

/// Moves the records of `runs` (finished with other settings) to `<dir>/superseded/`, named
/// by their git revision, so nothing finished is lost; returns that directory.
pub(crate) fn supersede(dir: &Path, table: &Table, runs: &[(Run, RunRecord)]) -> Result<PathBuf> {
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
        match fs::rename(&from, &path) {
            // Another process on this table moved it first.
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            other => {
                other.with_context(|| format!("moving {} to {}", from.display(), path.display()))?
            }
        }
    }
    Ok(target)
}

/// The records under the table's directory that its cells run now (a record of settings a
/// cell no longer has is left out and counted).
pub(crate) fn current_records(
    dir: &Path,
    table: &Table,
    preset: &Preset,
) -> Result<Vec<RunRecord>> {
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

pub(crate) fn write_report(results: &Path, table: &Table, preset: &Preset) -> Result<()> {
    let dir = plan::table_dir(results, table, preset);
    let records = current_records(&dir, table, preset)?;
    fs::create_dir_all(&dir)?;
    let mut md = report::markdown(table, preset, &records);
    md.push_str(&report_aggregate::markdown(table, &records));
    md.push_str(&report_protocol::markdown(table, &records));
    write_atomic(&dir.join("report.md"), md.as_bytes())?;
    write_atomic(
        &dir.join("report.csv"),
        report::csv(table, preset, &records).as_bytes(),
    )?;
    write_atomic(
        &dir.join("report-aggregate.csv"),
        report_aggregate::csv(table, preset, &records).as_bytes(),
    )?;
    let svg = report::svg(table, preset, &records).map_err(|e| anyhow!(e))?;
    write_atomic(&dir.join("report.svg"), svg.as_bytes())?;
    let profile = report_aggregate::profile_svg(table, preset, &records).map_err(|e| anyhow!(e))?;
    write_atomic(&dir.join("report-profile.svg"), profile.as_bytes())?;
    println!("{md}");
    println!(
        "-> {}",
        [
            "report.md",
            "report.csv",
            "report-aggregate.csv",
            "report.svg",
            "report-profile.svg"
        ]
        .map(|f| dir.join(f).display().to_string())
        .join(", ")
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ablate::plan::{is_current, plan, table_dir, Run};
    use crate::ablate::presets::preset;
    use crate::ablate::report::{self, record_of, RunRecord};
    use crate::ablate::tables::table;

    /// The runs of `pending` whose cells `--columns` and `--rows` select.
    fn only_cells(
        table: &Table,
        columns: &[String],
        rows: &[String],
        pending: Vec<Run>,
    ) -> Result<Vec<Run>> {
        let selected = selection(table, columns, rows)?;
        Ok(pending
            .into_iter()
            .filter(|run| selected(run.cell))
            .collect())
    }

    #[test]
    fn more_seeds_keep_the_seeds_a_table_has_and_train_only_the_columns_asked_for() {
        let results = tempfile::tempdir().unwrap();
        let quick = preset("quick").unwrap();
        let stitching = table("stitching").unwrap();
        let quick_dir = table_dir(results.path(), &stitching, &quick);
        std::fs::create_dir_all(&quick_dir).unwrap();
        let record = record_of(&stitching, "umaze", "QT", 0, &quick);
        std::fs::write(
            quick_dir.join("umaze--QT-s0.json"),
            serde_json::to_vec(&record.sealed()).unwrap(),
        )
        .unwrap();
        // Two more seeds are the same table directory: its finished seeds stay finished.
        let five = quick
            .clone()
            .with_overrides(&["seeds=[0,1,2,3,4]".into()])
            .unwrap();
        assert_eq!(table_dir(results.path(), &stitching, &five), quick_dir);
        #[derive(clap::Parser)]
        struct Command {
            #[command(flatten)]
            options: Options,
        }
        let options = <Command as clap::Parser>::try_parse_from([
            "ablate",
            "--results",
            results.path().to_str().unwrap(),
            "--columns",
            "QT,IQL",
        ])
        .unwrap()
        .options;
        let pending = pending_runs(&options, &stitching, &five, &quick_dir).unwrap();
        assert_eq!(pending.len(), 8 * 2 * 5 - 1);
        assert!(pending
            .iter()
            .all(|r| ["QT", "IQL"].contains(&stitching.cells[r.cell].column.as_str())));
        let unknown = only_cells(&stitching, &["BC".to_string()], &[], Vec::new()).unwrap_err();
        assert!(unknown.to_string().contains("no column `BC`"), "{unknown}");
        let unknown = only_cells(&stitching, &[], &["huge".to_string()], Vec::new()).unwrap_err();
        assert!(unknown.to_string().contains("no row `huge`"), "{unknown}");
        let both = only_cells(
            &stitching,
            &["QT".to_string()],
            &["umaze".to_string(), "large".to_string()],
            plan(&stitching, &five),
        )
        .unwrap();
        assert_eq!(both.len(), 2 * 5);
        assert!(both.iter().all(|r| {
            let cell = &stitching.cells[r.cell];
            cell.column == "QT" && ["umaze", "large"].contains(&cell.row.as_str())
        }));
        let runs = plan(&stitching, &five);
        assert_eq!(
            only_cells(&stitching, &[], &[], runs.clone()).unwrap(),
            runs
        );
    }

    #[test]
    fn a_build_of_uncommitted_code_trains_only_when_allowed() {
        assert!(refuse_unpinned(&[], false).is_ok());
        assert!(refuse_unpinned(&["src/train/run.rs"], true).is_ok());
        let err = refuse_unpinned(&["src/train/run.rs"], false).unwrap_err();
        let err = err.to_string();
        assert!(
            err.contains("src/train/run.rs") && err.contains("--allow-dirty"),
            "{err}"
        );
        let many: Vec<String> = (0..11).map(|i| format!("f{i}.rs")).collect();
        let many: Vec<&str> = many.iter().map(String::as_str).collect();
        let err = refuse_unpinned(&many, false).unwrap_err().to_string();
        assert!(
            err.contains("f7.rs and 3 more") && !err.contains("f8.rs"),
            "{err}"
        );
    }

    /// `--retrain-unpinned` supersedes, in a cell of mixed or uncommitted code, exactly the
    /// seeds this build did not train, and leaves a cell of one committed version alone.
    #[test]
    fn retraining_unpinned_cells_takes_only_their_seeds_of_other_code() {
        let results = tempfile::tempdir().unwrap();
        let quick = preset("quick").unwrap();
        let stitching = table("stitching").unwrap();
        let dir = table_dir(results.path(), &stitching, &quick);
        std::fs::create_dir_all(&dir).unwrap();
        let write = |row: &str, seed: u64, revision: &str, code: Option<&str>| {
            let mut r = record_of(&stitching, row, "QT", seed, &quick);
            r.git_revision = revision.into();
            r.training_code = code.map(str::to_string);
            let path = dir.join(format!("{row}--QT-s{seed}.json"));
            std::fs::write(path, serde_json::to_vec(&r.sealed()).unwrap()).unwrap();
        };
        let this = provenance::TRAINING_CODE;
        for seed in 0..3 {
            // Mixed: seed 0 is this build's code, 1 another version, 2 uncommitted.
            let (revision, code) = match seed {
                0 => ("aaa", Some(this)),
                1 => ("bbb", Some("other")),
                _ => ("ccc-dirty", None),
            };
            write("umaze", seed, revision, code);
            // One committed version, not this build's: left alone.
            write("medium", seed, "bbb", Some("other"));
        }
        #[derive(clap::Parser)]
        struct Command {
            #[command(flatten)]
            options: Options,
        }
        let options = |extra: &[&str]| {
            let mut args = vec!["ablate", "--results", results.path().to_str().unwrap()];
            args.extend(extra);
            <Command as clap::Parser>::try_parse_from(args)
                .unwrap()
                .options
        };
        let stems = |runs: Vec<Run>| -> Vec<String> {
            runs.iter()
                .map(|r| r.stem(&stitching))
                .filter(|s| s.starts_with("umaze--QT") || s.starts_with("medium--QT"))
                .collect()
        };
        let plain = pending_runs(&options(&[]), &stitching, &quick, &dir).unwrap();
        assert!(
            stems(plain).is_empty(),
            "without the flag nothing finished trains"
        );
        let retrain =
            pending_runs(&options(&["--retrain-unpinned"]), &stitching, &quick, &dir).unwrap();
        assert_eq!(stems(retrain), ["umaze--QT-s1", "umaze--QT-s2"]);
        // Not selected by --rows: nothing moves (what moves must train in this process).
        let other_row = pending_runs(
            &options(&["--retrain-unpinned", "--rows", "medium"]),
            &stitching,
            &quick,
            &dir,
        )
        .unwrap();
        assert!(stems(other_row).is_empty());
        let moved: Vec<String> = std::fs::read_dir(dir.join("superseded"))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(moved.len(), 2, "{moved:?}");
        assert!(dir.join("umaze--QT-s0.json").exists());
        assert!(dir.join("medium--QT-s1.json").exists());
    }

    #[test]
    fn a_run_another_table_trained_with_the_same_key_is_copied_not_trained_again() {
        let results = tempfile::tempdir().unwrap();
        let quick = preset("quick").unwrap();
        let stitching = table("stitching").unwrap();
        let main = table("main").unwrap();
        let stitching_dir = table_dir(results.path(), &stitching, &quick);
        std::fs::create_dir_all(&stitching_dir).unwrap();
        let write = |record: RunRecord, stem: &str| {
            let path = stitching_dir.join(format!("{stem}.json"));
            std::fs::write(path, serde_json::to_vec(&record.sealed()).unwrap()).unwrap();
        };
        let mut trained = record_of(&stitching, "umaze", "QT", 0, &quick);
        trained.last = 42.0;
        write(trained, "umaze--QT-s0");
        // A stitching record of other settings is not this run.
        let mut stale = record_of(&stitching, "medium", "QT", 0, &quick);
        stale.run_key = Some("--method qt --steps 1".into());
        write(stale, "medium--QT-s0");
        let main_dir = table_dir(results.path(), &main, &quick);
        std::fs::create_dir_all(&main_dir).unwrap();
        let pending: Vec<Run> = plan(&main, &quick)
            .into_iter()
            .filter(|r| {
                r.seed == 0 && qtbench_envs::EnvFamily::is_maze(&main.cells[r.cell].dataset)
            })
            .collect();
        let before = pending.len();
        assert_eq!(before, 3 * 7);
        let (left, adopted) =
            adopt_shared(results.path(), &main_dir, &main, &quick, pending, None).unwrap();
        assert_eq!((left.len(), adopted), (before - 1, 1));
        let stem = |r: &Run| r.stem(&main);
        assert!(left.iter().all(|r| stem(r) != "maze2d-umaze--QT-s0"));
        assert!(left.iter().any(|r| stem(r) == "maze2d-medium--QT-s0"));
        let copied = report::read_records(&main_dir).unwrap();
        assert_eq!(copied.len(), 1);
        let copy = &copied[0];
        assert_eq!(
            (copy.row.as_str(), copy.column.as_str(), copy.last),
            ("maze2d-umaze", "QT", 42.0)
        );
        assert_eq!(copy.table, "main");
        assert_eq!(copy.shared_from.as_deref(), Some("stitching/umaze/QT"));
        assert!(is_current(copy, &main, &quick));
        // The other seeds of that cell, and the same cell at another preset, are not shared.
        let seed1 = vec![Run {
            cell: main
                .cells
                .iter()
                .position(|c| c.row == "maze2d-umaze" && c.column == "QT")
                .unwrap(),
            seed: 1,
        }];
        let (left, adopted) =
            adopt_shared(results.path(), &main_dir, &main, &quick, seed1, None).unwrap();
        assert_eq!((left.len(), adopted), (1, 0));
        let longer = quick
            .clone()
            .with_overrides(&["steps=5000".into()])
            .unwrap();
        let seed0 = vec![Run {
            cell: left[0].cell,
            seed: 0,
        }];
        let (left, adopted) =
            adopt_shared(results.path(), &main_dir, &main, &longer, seed0, None).unwrap();
        assert_eq!((left.len(), adopted), (1, 0));
    }
}
