//! `ablate list` (each table's cells, runs, per-method budgets and estimated time) and
//! `ablate curves`.

use qtbench_agent::Method;
use std::io::Write;
use std::path::Path;

use anyhow::{anyhow, Result};
use qtbench_datasets::format::write_atomic;

use crate::ablate::report::{read_records, RunRecord};
use crate::ablate::runner::{self, current_records};
use crate::ablate::{self as plan, Preset, Table, PRESET_NAMES, TABLE_NAMES};

/// Training steps per second of `method` on `network`, the official schedule's evaluations
/// left out: the mean over the `records` that ran it; `None` when none did.
pub(crate) fn steps_per_second(
    method: Method,
    network: &str,
    records: &[&RunRecord],
) -> Option<f64> {
    mean_of(
        records
            .iter()
            .filter(|r| r.method == method && r.preset.network == network)
            .map(|r| (r, r.wall_seconds - r.paper_evaluation_seconds()))
            .filter(|(_, seconds)| *seconds > 0.0)
            .map(|(r, seconds)| r.preset.schedule(method).steps as f64 / seconds),
    )
}

/// The mean of `values`, None when there are none.
fn mean_of(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (sum, count) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    (count > 0).then(|| sum / count as f64)
}

/// Seconds of one official-schedule evaluation episode of `method` on `dataset` (episodes
/// differ in length between datasets): the mean over the finished runs that measured one on
/// that dataset, else on a dataset of the same family (maze2d or bodies); `None` before any.
pub(crate) fn paper_episode_seconds(
    method: Method,
    dataset: &str,
    network: &str,
    records: &[&RunRecord],
) -> Option<f64> {
    let family = qtbench_envs::EnvFamily::is_maze;
    let rate = |same: &dyn Fn(&RunRecord) -> bool| {
        mean_of(
            records
                .iter()
                .filter(|r| r.method == method && r.preset.network == network && same(r))
                .filter(|r| r.paper_evaluation_episodes() > 0)
                .map(|r| r.paper_evaluation_seconds() / r.paper_evaluation_episodes() as f64),
        )
    };
    rate(&|r| r.dataset == dataset).or_else(|| rate(&|r| family(&r.dataset) == family(dataset)))
}

/// The value a cell passes to `train` after `flag`, if it passes the flag.
fn flag_value<'a>(cell: &'a plan::Cell, flag: &str) -> Option<&'a str> {
    value_after(
        cell.args.iter().filter_map(|a| match a {
            plan::Arg::Plain(s) => Some(s.as_str()),
            plan::Arg::RtgFraction(_) => None,
        }),
        flag,
    )
}

/// The word after `flag` in `words`.
fn value_after<'a>(words: impl Iterator<Item = &'a str>, flag: &str) -> Option<&'a str> {
    let words: Vec<&str> = words.collect();
    words.windows(2).find(|w| w[0] == flag).map(|w| w[1])
}

/// The official-schedule episodes a cell asks each run for (`--paper-evals N` ×
/// `--paper-eval-episodes`, 10 unless it says otherwise), 0 when it asks for none.
fn paper_episodes(cell: &plan::Cell) -> usize {
    let value = |flag: &str| flag_value(cell, flag).and_then(|v| v.parse::<usize>().ok());
    value("--paper-evals").map_or(0, |n| n * value("--paper-eval-episodes").unwrap_or(10))
}

/// Whether `record` trained at the context length a cell asks for: `Some(K)` (`--context K`),
/// the context its result's configuration records; `None` (the method's default), a run whose
/// flags set none. A record older than run keys, whose flags are unknown, counts as one at
/// the default.
fn trained_at_context(record: &RunRecord, context: Option<&str>) -> bool {
    match context {
        Some(k) => {
            let trained = record
                .train_result
                .get("config")
                .and_then(|c| c.get("context"))
                .and_then(serde_json::Value::as_u64);
            trained.is_some_and(|t| k.parse() == Ok(t))
        }
        None => record
            .run_key
            .as_deref()
            .is_none_or(|key| value_after(key.split_whitespace(), "--context").is_none()),
    }
}

/// The `records` that trained at `context` ([`trained_at_context`]).
fn at_context<'r>(records: &'r [RunRecord], context: Option<&str>) -> Vec<&'r RunRecord> {
    records
        .iter()
        .filter(|r| trained_at_context(r, context))
        .collect()
}

/// Every readable record under `results` (`<results>/<table>/<preset>/*.json`), for speeds
/// where a table has no finished run of its own.
fn all_records(results: &Path) -> Vec<RunRecord> {
    let mut records = Vec::new();
    for table in TABLE_NAMES {
        let Ok(presets) = std::fs::read_dir(results.join(table)) else {
            continue;
        };
        let mut dirs: Vec<_> = presets.filter_map(|e| e.ok().map(|e| e.path())).collect();
        dirs.sort();
        for dir in dirs.iter().filter(|d| d.is_dir()) {
            records.extend(read_records(dir).unwrap_or_default());
        }
    }
    records
}

/// Estimated seconds of one run of `cell` on one job. A QDT cell adds its CQL stage unless
/// the table's CQL cell on the same dataset trains (and caches) it.
///
/// A step's cost grows with the context length (attention is quadratic in it), so a cell is
/// timed from the runs at its own context first: the table's, then any table's; only where
/// no run at that context has finished, from every run of the method.
pub(crate) fn run_seconds(
    table: &Table,
    cell: &plan::Cell,
    preset: &Preset,
    records: &[RunRecord],
    elsewhere: &[RunRecord],
) -> Option<f64> {
    let context = flag_value(cell, "--context");
    // Built only as far as a tier is needed: most cells stop at the first.
    let tier = |i: usize| match i {
        0 => at_context(records, context),
        1 => at_context(elsewhere, context),
        2 => records.iter().collect(),
        _ => elsewhere.iter().collect(),
    };
    let own = |method: Method| {
        let rate = (0..4).find_map(|i| steps_per_second(method, &preset.network, &tier(i)))?;
        let episodes = paper_episodes(cell);
        let evaluation = if episodes == 0 {
            0.0
        } else {
            let per_episode = (0..4).find_map(|i| {
                paper_episode_seconds(method, &cell.dataset, &preset.network, &tier(i))
            })?;
            episodes as f64 * per_episode
        };
        Some(preset.schedule(method).steps as f64 / rate + evaluation)
    };
    let shared_stage = table
        .cells
        .iter()
        .any(|c| c.method == Method::Cql && c.dataset == cell.dataset);
    match cell.method {
        Method::Qdt if !shared_stage => Some(own(Method::Qdt)? + own(Method::Cql)?),
        method => own(method),
    }
}

/// The runs of `table` at `preset` still to train (neither finished nor copyable from another
/// table's identical run), each with its estimated seconds on one job (None: unknown).
pub(crate) fn runs_left(
    results: &Path,
    table: &Table,
    preset: &Preset,
) -> Result<Vec<(plan::Run, Option<f64>)>> {
    let elsewhere = all_records(results);
    let records = current_records(&plan::table_dir(results, table, preset), table, preset)?;
    let shared = runner::shared_records(results, table, preset)?;
    Ok(plan::plan(table, preset)
        .into_iter()
        .filter(|run| {
            let cell = &table.cells[run.cell];
            let finished = records
                .iter()
                .any(|r| r.row == cell.row && r.column == cell.column && r.seed == run.seed);
            !finished && !shared.contains_key(&plan::run_key(cell, run.seed, preset))
        })
        .map(|run| {
            let seconds = run_seconds(table, &table.cells[run.cell], preset, &records, &elsewhere);
            (run, seconds)
        })
        .collect())
}

pub(crate) fn list(results: &Path, only: Option<&str>, preset: &Preset) -> Result<()> {
    match write_list(&mut std::io::stdout().lock(), results, only, preset) {
        // `ablate list | head` closes the pipe early: nothing is wrong.
        Err(e)
            if e.downcast_ref::<std::io::Error>().map(std::io::Error::kind)
                == Some(std::io::ErrorKind::BrokenPipe) =>
        {
            Ok(())
        }
        other => other,
    }
}

fn write_list(
    out: &mut impl Write,
    results: &Path,
    only: Option<&str>,
    preset: &Preset,
) -> Result<()> {
    writeln!(
        out,
        "preset {}: {}",
        preset.name,
        serde_json::to_string(preset)?
    )?;
    writeln!(out, "presets: {}", PRESET_NAMES.join(", "))?;
    writeln!(out, "budget rule: {}", preset.budget_description())?;
    let elsewhere = all_records(results);
    for name in TABLE_NAMES {
        if only.is_some_and(|o| o != name) {
            continue;
        }
        let table = plan::table(name).map_err(|e| anyhow!(e))?;
        let runs = plan::plan(&table, preset);
        let records = current_records(&plan::table_dir(results, &table, preset), &table, preset)?;
        let seconds = |run: &plan::Run| {
            run_seconds(&table, &table.cells[run.cell], preset, &records, &elsewhere)
        };
        let total: Option<f64> = runs.iter().map(seconds).sum();
        let shared = runner::shared_records(results, &table, preset)?;
        let finished = |run: &plan::Run| {
            let cell = &table.cells[run.cell];
            records
                .iter()
                .any(|r| r.row == cell.row && r.column == cell.column && r.seed == run.seed)
        };
        let copyable = |run: &plan::Run| {
            shared.contains_key(&plan::run_key(&table.cells[run.cell], run.seed, preset))
        };
        let copies = runs.iter().filter(|r| !finished(r) && copyable(r)).count();
        let left: Vec<&plan::Run> = runs
            .iter()
            .filter(|r| !finished(r) && !copyable(r))
            .collect();
        writeln!(
        out,
            "\n{name}: {}\n  {} rows × {} columns = {} cells, {} runs at this preset ({} finished, {} to copy \
             from other tables' identical runs), {} on one job; {} for the {} runs left",
            table.title,
            table.rows.len(),
            table.columns.len(),
            table.cells.len(),
            runs.len(),
            records.len(),
            copies,
            hours(total, "about "),
            // Folded from +0: an empty `sum` of f64 is −0.0, printed "-0.0 h".
            hours(
                left.iter()
                    .map(|r| seconds(r))
                    .try_fold(0.0, |sum, s| Some(sum + s?)),
                ""
            ),
            left.len()
        )?;
        let unpinned = runner::unpinned_cells(&table, &records);
        if !unpinned.is_empty() {
            let runs: Vec<&RunRecord> = records
                .iter()
                .filter(|r| {
                    unpinned
                        .iter()
                        .any(|&c| table.cells[c].row == r.row && table.cells[c].column == r.column)
                })
                .collect();
            let seconds: Option<f64> = runs
                .iter()
                .map(|r| {
                    let cell = table
                        .cell(&r.row, &r.column)
                        .expect("a current record's cell");
                    run_seconds(&table, cell, preset, &records, &elsewhere)
                })
                .sum();
            writeln!(
                out,
                "  {} cells marked ‡ (uncommitted code) or § (mixed training code), {} finished runs: \
                 {} for `--retrain-unpinned` to train them again with this build",
                unpinned.len(),
                runs.len(),
                hours(seconds, "about ")
            )?;
        }
        let mut methods: Vec<Method> = Vec::new();
        for cell in &table.cells {
            if !methods.contains(&cell.method) {
                methods.push(cell.method);
            }
        }
        let per_method: Vec<String> = methods
            .iter()
            .map(|&method| {
                let cells: Vec<&plan::Cell> =
                    table.cells.iter().filter(|c| c.method == method).collect();
                let mean = cells
                    .iter()
                    .map(|c| run_seconds(&table, c, preset, &records, &elsewhere))
                    .sum::<Option<f64>>()
                    .map(|s| s / cells.len() as f64);
                let schedule = preset.schedule(method);
                let stage = if method == Method::Qdt {
                    format!(" + CQL stage {}", preset.cql_stage_schedule().steps)
                } else {
                    String::new()
                };
                let cost = mean.map_or(
                    "time unknown: no finished run (of the official schedule, where cells ask \
                     for it)"
                        .into(),
                    |s| format!("≈ {s:.0} s a run"),
                );
                format!(
                    "{} {} steps{stage} ({cost})",
                    method.as_str().to_uppercase(),
                    schedule.steps,
                )
            })
            .collect();
        writeln!(out, "  per method: {}", per_method.join(", "))?;
        writeln!(out, "  datasets: {}", table.datasets().join(", "))?;
        for cell in &table.cells {
            let args: Vec<String> = preset
                .train_flags(cell)
                .into_iter()
                .chain(cell.args.iter().map(|a| match a {
                    plan::Arg::Plain(s) => s.clone(),
                    plan::Arg::RtgFraction(f) => format!("--set rtg_targets=[{f:.3} × expert]"),
                }))
                .collect();
            writeln!(
                out,
                "  {:<38} {:<14} {} --method {} {}",
                cell.row,
                cell.column,
                cell.dataset,
                cell.method,
                args.join(" ")
            )?;
        }
    }
    Ok(())
}

/// `seconds` as hours, or "unknown time" where some method has no finished run to time (the
/// per-method line names it).
fn hours(seconds: Option<f64>, prefix: &str) -> String {
    seconds.map_or("unknown time".into(), |s| {
        format!("{prefix}{:.1} h", s / 3600.0)
    })
}

/// DIR/curves.md and DIR/curves-<dataset>.svg from the `train` runs under DIR.
pub(crate) fn write_curves(dir: &Path, paired: &[String]) -> Result<()> {
    use crate::ablate::curves;
    let runs = curves::read_runs(dir).map_err(|e| anyhow!(e))?;
    let all = curves::aggregate(&runs);
    let mut text = curves::markdown(&all);
    for pair in paired.chunks_exact(2) {
        let (base, challenger) = (&pair[0], &pair[1]);
        let comparison = curves::paired(&runs, base, challenger).map_err(|e| anyhow!(e))?;
        let section = comparison.markdown();
        print!("{section}");
        text.push_str(&section);
    }
    let path = dir.join("curves.md");
    write_atomic(&path, text.as_bytes())?;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ablate::presets::preset;
    use crate::ablate::report::record_of;
    use crate::ablate::tables::table;

    /// A finished run of `table`'s (`row`, `column`) that took `wall_seconds`, keyed as
    /// `ablate` keys it, with the context length its configuration recorded.
    fn finished(table: &Table, row: &str, column: &str, wall_seconds: f64) -> RunRecord {
        let quick = preset("quick").unwrap();
        let cell = table.cell(row, column).unwrap();
        let mut r = record_of(table, row, column, 0, &quick);
        r.wall_seconds = wall_seconds;
        r.run_key = Some(plan::run_key(cell, 0, &quick));
        let context: u64 = flag_value(cell, "--context").map_or(10, |k| k.parse().unwrap());
        r.train_result = serde_json::json!({ "config": { "context": context } });
        r
    }

    #[test]
    fn a_run_is_timed_from_the_runs_at_its_own_context_length() {
        let quick = preset("quick").unwrap();
        let horizon = table("horizon").unwrap();
        let steps = quick.schedule(Method::Qt).steps as f64;
        let seconds = |column: &str, records: &[RunRecord], elsewhere: &[RunRecord]| {
            let cell = horizon.cell("QT", column).unwrap();
            run_seconds(&horizon, cell, &quick, records, elsewhere).unwrap()
        };
        let records = [
            finished(&horizon, "QT", "K 10", 100.0),
            finished(&horizon, "QT", "K 80", 4000.0),
        ];
        assert!((seconds("K 10", &records, &[]) - 100.0).abs() < 1e-6);
        assert!((seconds("K 80", &records, &[]) - 4000.0).abs() < 1e-6);
        // No run at K 20 anywhere: every QT run's mean speed.
        let mean_rate = (steps / 100.0 + steps / 4000.0) / 2.0;
        assert!((seconds("K 20", &records, &[]) - steps / mean_rate).abs() < 1e-6);
        // A run at K 20 in another table counts before this table's runs at other lengths.
        let elsewhere = [finished(&horizon, "QT", "K 20", 300.0)];
        assert!((seconds("K 20", &records, &elsewhere) - 300.0).abs() < 1e-6);
        // DT has no run: its time is unknown, not borrowed from QT.
        let dt = horizon.cell("DT", "K 80").unwrap();
        assert_eq!(run_seconds(&horizon, dt, &quick, &records, &[]), None);
        // A record without its run key still says what context it trained at.
        let mut keyless = finished(&horizon, "QT", "K 80", 50.0);
        keyless.run_key = None;
        assert!((seconds("K 80", &[keyless], &records) - 50.0).abs() < 1e-6);
    }

    #[test]
    fn a_run_at_the_default_context_is_not_timed_from_runs_that_set_one() {
        let quick = preset("quick").unwrap();
        let horizon = table("horizon").unwrap();
        let stitching = table("stitching").unwrap();
        let cell = stitching.cell("umaze", "QT").unwrap();
        let seconds = |records: &[RunRecord], elsewhere: &[RunRecord]| {
            run_seconds(&stitching, cell, &quick, records, elsewhere).unwrap()
        };
        let k80 = finished(&horizon, "QT", "K 80", 4000.0);
        let own = finished(&stitching, "umaze", "QT", 100.0);
        assert!((seconds(&[own], std::slice::from_ref(&k80)) - 100.0).abs() < 1e-6);
        // Elsewhere: the run that set no context, also one older than run keys, not K 80's.
        let mut keyless = finished(&stitching, "umaze", "QT", 200.0);
        keyless.run_key = None;
        assert!((seconds(&[], &[k80.clone(), keyless]) - 200.0).abs() < 1e-6);
        // With only the K 80 run, it is the last resort rather than "unknown".
        assert!((seconds(&[], &[k80]) - 4000.0).abs() < 1e-6);
    }

    #[test]
    fn the_listing_counts_the_runs_of_marked_cells() {
        let results = tempfile::tempdir().unwrap();
        let quick = preset("quick").unwrap();
        let stitching = table("stitching").unwrap();
        let dir = plan::table_dir(results.path(), &stitching, &quick);
        std::fs::create_dir_all(&dir).unwrap();
        let listing = || {
            let mut out = Vec::new();
            write_list(&mut out, results.path(), Some("stitching"), &quick).unwrap();
            String::from_utf8(out).unwrap()
        };
        for (seed, code) in [(0, "a"), (1, "a"), (2, "b")] {
            let mut r = record_of(&stitching, "umaze", "QT", seed, &quick);
            r.training_code = Some(code.into());
            r.wall_seconds = 100.0;
            let path = dir.join(format!("umaze--QT-s{seed}.json"));
            std::fs::write(path, serde_json::to_vec(&r.sealed()).unwrap()).unwrap();
        }
        let text = listing();
        assert!(
            text.contains(
                "1 cells marked ‡ (uncommitted code) or § (mixed training code), 3 finished runs"
            ),
            "{text}"
        );
        // One version: nothing to say.
        let mut r = record_of(&stitching, "umaze", "QT", 2, &quick);
        r.training_code = Some("a".into());
        r.wall_seconds = 100.0;
        std::fs::write(
            dir.join("umaze--QT-s2.json"),
            serde_json::to_vec(&r.sealed()).unwrap(),
        )
        .unwrap();
        assert!(!listing().contains("marked"), "{}", listing());
    }
}
