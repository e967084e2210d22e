//! A table's report from its finished runs: mean ± standard error over seeds of the normalised
//! score, last and best evaluation side by side, the paper's number beside ours; Markdown, CSV
//! and a grouped-bar picture.

use std::fs;
use std::path::Path;

use qtbench_agent::eval::mean_stderr;
use qtbench_agent::Method;
use serde::{Deserialize, Serialize};

use super::{Preset, Table};

/// What `ablate` writes for one finished (cell, seed), atomically, beside the table's others.
/// Sealed with the sha256 of its own content ([`RunRecord::sealed`]), and no field it does not
/// know, so a damaged record is an error that names it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunRecord {
    pub table: String,
    pub row: String,
    pub column: String,
    pub method: String,
    pub dataset: String,
    pub dataset_sha256: String,
    pub seed: u64,
    pub preset: Preset,
    pub git_revision: String,
    /// sha256 of the training code that made the run (`qtbench::provenance`): two revisions
    /// with the same digest trained with the same code. Absent in records written before
    /// records carried it, until `ablate stamp` derives it from git history.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub training_code: Option<String>,
    /// Normalised score of the last evaluation (mean over its episodes).
    pub last: f64,
    /// The best evaluation's, selected on evaluation returns.
    pub best: f64,
    pub wall_seconds: f64,
    /// `train`'s whole `result.json`: configuration, every evaluation (the curve).
    pub train_result: serde_json::Value,
    /// The [`super::run_key`] the run was trained under (absent in records written before
    /// records carried it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub run_key: Option<String>,
    /// `table/row/column` of the run this record was copied from: another table's cell with
    /// the same run key, trained once for both (absent when this table trained it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shared_from: Option<String>,
    /// sha256 of the record's JSON without this field (absent in records written before
    /// records were sealed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sha256: Option<String>,
}

impl RunRecord {
    fn digest(&self) -> String {
        let unsealed = RunRecord {
            sha256: None,
            ..self.clone()
        };
        qtbench_datasets::format::sha256_hex(
            &serde_json::to_vec(&unsealed).expect("a record serialises"),
        )
    }

    /// The best of the official schedule's evaluations (`train --paper-evals`): the paper's
    /// statistic, measured; None for a run evaluated on qtbench's schedule alone.
    pub fn paper_best(&self) -> Option<f64> {
        self.paper_evaluations()?
            .iter()
            .filter_map(|e| e.get(1)?.get("mean_normalized")?.as_f64())
            .reduce(f64::max)
    }

    /// The official schedule's evaluations as `result.json` keeps them: (step, result) pairs.
    fn paper_evaluations(&self) -> Option<&Vec<serde_json::Value>> {
        self.train_result
            .get("summary")?
            .get("paper_evaluations")?
            .as_array()
            .filter(|e| !e.is_empty())
    }

    /// Seconds the run spent in the official schedule's evaluations (0: none).
    pub fn paper_evaluation_seconds(&self) -> f64 {
        self.train_result
            .get("summary")
            .and_then(|s| s.get("paper_evaluation_seconds"))
            .and_then(serde_json::Value::as_f64)
            .unwrap_or(0.0)
    }

    /// Episodes the official schedule played in this run.
    pub fn paper_evaluation_episodes(&self) -> usize {
        self.paper_evaluations().map_or(0, |evaluations| {
            evaluations
                .iter()
                .filter_map(|e| e.get(1)?.get("returns")?.as_array().map(Vec::len))
                .sum()
        })
    }

    /// How many evaluations the official schedule made in this run (0: none).
    pub fn paper_evaluation_count(&self) -> usize {
        self.paper_evaluations().map_or(0, Vec::len)
    }

    /// The record with the sha256 of its content.
    pub fn sealed(self) -> Self {
        let sha256 = Some(self.digest());
        RunRecord { sha256, ..self }
    }

    /// A record from the bytes of `path`: an error naming the file if they do not parse or do
    /// not match the record's seal.
    pub fn parse(bytes: &[u8], path: &Path) -> Result<RunRecord, String> {
        let record: RunRecord =
            serde_json::from_slice(bytes).map_err(|e| format!("{}: {e}", path.display()))?;
        match &record.sha256 {
            Some(sealed) if *sealed != record.digest() => Err(format!(
                "{}: the record does not match its sha256 (damaged; delete it to run it again)",
                path.display()
            )),
            _ => Ok(record),
        }
    }
}

/// Every run record under `dir` (`*.json`), unreadable files named in the error.
pub fn read_records(dir: &Path) -> Result<Vec<RunRecord>, String> {
    let Ok(entries) = fs::read_dir(dir) else {
        return Ok(Vec::new());
    };
    let mut paths: Vec<_> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    paths.sort();
    paths
        .iter()
        .map(|p| {
            let bytes = fs::read(p).map_err(|e| format!("{}: {e}", p.display()))?;
            RunRecord::parse(&bytes, p)
        })
        .collect()
}

/// One cell over its seeds.
#[derive(Debug, Clone, PartialEq)]
pub struct CellStats {
    pub seeds: Vec<u64>,
    pub last_mean: f64,
    pub last_stderr: f64,
    pub best_mean: f64,
    pub best_stderr: f64,
    /// Mean and standard error of the paper-style best ([`RunRecord::paper_best`]), when
    /// every seed has one.
    pub paper_best: Option<(f64, f64)>,
    pub wall_seconds: f64,
    /// Seeds trained from a build with uncommitted changes (revision "…-dirty").
    pub uncommitted_seeds: usize,
    /// Versions of the training code among the seeds (`RunRecord::training_code`; a record
    /// without one counts as its revision's own version): above 1, the seeds ran different code.
    pub code_versions: usize,
}

/// The statistics of the records of (row, column), None when it has none.
pub fn cell_stats(records: &[RunRecord], row: &str, column: &str) -> Option<CellStats> {
    let mine: Vec<&RunRecord> = records
        .iter()
        .filter(|r| r.row == row && r.column == column)
        .collect();
    if mine.is_empty() {
        return None;
    }
    let last: Vec<f64> = mine.iter().map(|r| r.last).collect();
    let best: Vec<f64> = mine.iter().map(|r| r.best).collect();
    let (last_mean, last_stderr) = mean_stderr(&last);
    let (best_mean, best_stderr) = mean_stderr(&best);
    let paper_best: Option<Vec<f64>> = mine.iter().map(|r| r.paper_best()).collect();
    let mut seeds: Vec<u64> = mine.iter().map(|r| r.seed).collect();
    seeds.sort_unstable();
    let mut versions: Vec<String> = mine.iter().map(|r| code_version(r)).collect();
    versions.sort_unstable();
    versions.dedup();
    Some(CellStats {
        seeds,
        last_mean,
        last_stderr,
        best_mean,
        best_stderr,
        paper_best: paper_best.map(|p| mean_stderr(&p)),
        wall_seconds: mine.iter().map(|r| r.wall_seconds).sum(),
        uncommitted_seeds: mine.iter().filter(|r| is_uncommitted(r)).count(),
        code_versions: versions.len(),
    })
}

impl CellStats {
    /// Marked ‡: a seed was trained from uncommitted code.
    pub fn has_uncommitted_code(&self) -> bool {
        self.uncommitted_seeds > 0
    }

    /// Marked §: the seeds ran more than one version of the training code.
    pub fn mixes_code(&self) -> bool {
        self.code_versions > 1
    }
}

/// Whether the record's run was trained by a build with uncommitted changes (or one whose
/// revision is unknown).
pub fn is_uncommitted(record: &RunRecord) -> bool {
    record.git_revision.ends_with("-dirty") || record.git_revision == "unknown"
}

/// The version of the training code a record names: its digest, or failing one its revision.
fn code_version(record: &RunRecord) -> String {
    match &record.training_code {
        Some(digest) => digest.clone(),
        None => format!("revision {}", record.git_revision),
    }
}

/// The fraction of returns-to-go QDT's relabelling raised in a run, from its record (None:
/// not a QDT run, or one recorded before the fraction was).
pub fn raised_fraction(record: &RunRecord) -> Option<f64> {
    let stage = record.train_result.get("cql_stage")?;
    stage.get("raised_fraction")?.as_f64()
}

/// What a QDT cell is to DT's cell of its row: identical (its relabelling raised no
/// return-to-go on any seed, so its DT saw DT's batches, and every seed scored exactly as DT's
/// did), unrelabelled but not identical (returns-to-go that differ from DT's within the
/// raise's tolerance, or seeds of other code or CPUs), or neither (not a QDT cell, or one whose
/// relabelling raised returns-to-go).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AgainstDt {
    Identical,
    Unrelabelled,
    Other,
}

/// [`AgainstDt`] of (row, column).
pub fn against_dt(records: &[RunRecord], row: &str, column: &str) -> AgainstDt {
    let qdt: Vec<&RunRecord> = records
        .iter()
        .filter(|r| r.row == row && r.column == column && r.method == Method::Qdt)
        .collect();
    if qdt.is_empty() || !qdt.iter().all(|r| raised_fraction(r) == Some(0.0)) {
        return AgainstDt::Other;
    }
    let mut dt_columns: Vec<&str> = records
        .iter()
        .filter(|r| r.row == row && r.method == Method::Dt)
        .map(|r| r.column.as_str())
        .collect();
    dt_columns.sort_unstable();
    dt_columns.dedup();
    let matches = |dt_column: &str| {
        qdt.iter().all(|q| {
            records.iter().any(|d| {
                d.row == row
                    && d.column == dt_column
                    && d.seed == q.seed
                    && d.dataset == q.dataset
                    && d.last == q.last
                    && d.best == q.best
            })
        })
    };
    if dt_columns.into_iter().any(matches) {
        AgainstDt::Identical
    } else {
        AgainstDt::Unrelabelled
    }
}

fn fmt_paper(p: Option<f64>) -> String {
    p.map_or("–".into(), |v| format!("{v:.1}"))
}

/// The Markdown report: one line per row, each cell "last ± se / best ± se (paper p)", the row's
/// best last mean in bold.
pub fn markdown(table: &Table, preset: &Preset, records: &[RunRecord]) -> String {
    let mut out = format!("## {}\n\n", table.title);
    out.push_str(&format!(
        "Preset `{}` ({} network{}, {} maze / {} locomotion evaluation episodes), seeds {:?}. Budget rule: {}. \
         Each cell: normalised score, mean ± standard error over seeds, of the **last** evaluation / of the **best** \
         evaluation (selected on evaluation returns, as the paper reports), then the paper's number (mean of 3 seeds, \
         D4RL; qtbench's environments are re-creations, so only orderings compare). Bold: the {} best last score.{}\n\n",
        preset.name,
        preset.network,
        [
            preset
                .locomotion_critic_hidden
                .map(|w| format!(", QT's critic {w} wide on the bodies")),
            preset
                .dense_locomotion_eta
                .map(|eta| format!(", QT's η {eta} on the dense bodies where a cell sets none")),
        ]
        .into_iter()
        .flatten()
        .collect::<String>(),
        preset.maze_episodes,
        preset.locomotion_episodes,
        preset.seeds,
        preset.budget_description(),
        if table.columns.len() == 1 {
            "column's"
        } else {
            "row's"
        },
        if table.cells.iter().any(|c| c.method == Method::Qdt) {
            " \"≡ DT\": a QDT cell whose CQL value raised no return-to-go on any seed (beyond a 0.1 % \
             tolerance) and whose every seed scored exactly as DT's, so its DT saw DT's batches; \
             \"(RTG as DT's)\": raised none either, but its seeds did not score as DT's (returns-to-go \
             that differ from DT's within the tolerance, or cells of other code or CPUs)."
        } else {
            ""
        }
    ));
    if let Some(counts) = paper_schedule_counts(records) {
        out.push_str(&format!(
            "A third number, *paper-style*: the best of the official QT code's schedule, {counts} \
             evaluations of 10 episodes spread evenly over the run (as many as the official run of \
             that dataset makes), each on new start states: the statistic the paper reports, \
             measured. Last and best are the main evaluations', as in every table.\n\n"
        ));
    }
    if !table.beyond_paper.is_empty() {
        out.push_str(&format!(
            "†: beyond the paper, whose table has no {} column.\n\n",
            table.beyond_paper.join(" or ")
        ));
    }
    if let Some(legend) = code_legend(table, records) {
        out.push_str(&legend);
    }
    let shared: Vec<&str> = records
        .iter()
        .filter_map(|r| r.shared_from.as_deref())
        .collect();
    if !shared.is_empty() {
        let mut from: Vec<&str> = shared
            .iter()
            .map(|s| s.split('/').next().unwrap_or(s))
            .collect();
        from.sort_unstable();
        from.dedup();
        out.push_str(&format!(
            "{} of the {} runs are another table's identical runs (the same `train` arguments \
             and data), trained once and copied from the {} {}.\n\n",
            shared.len(),
            records.len(),
            from.join(" and "),
            if from.len() == 1 { "table" } else { "tables" }
        ));
    }
    let headers: Vec<String> = table
        .columns
        .iter()
        .map(|c| {
            if table.beyond_paper.contains(c) {
                format!("{c} †")
            } else {
                c.clone()
            }
        })
        .collect();
    out.push_str(&format!("| | {} |\n", headers.join(" | ")));
    out.push_str(&format!("|---|{}\n", "---|".repeat(table.columns.len())));
    let mut wall = 0.0;
    let mut missing = 0;
    let grid: Vec<Vec<Option<CellStats>>> = table
        .rows
        .iter()
        .map(|row| {
            table
                .columns
                .iter()
                .map(|c| cell_stats(records, row, c))
                .collect()
        })
        .collect();
    let best_of = |cells: &mut dyn Iterator<Item = &Option<CellStats>>| {
        cells
            .flatten()
            .map(|s| s.last_mean)
            .fold(f64::NEG_INFINITY, f64::max)
    };
    // A one-column table (the components ablation) compares its rows.
    let column_top = best_of(&mut grid.iter().flatten());
    for (row, stats) in table.rows.iter().zip(&grid) {
        let top = if table.columns.len() == 1 {
            column_top
        } else {
            best_of(&mut stats.iter())
        };
        let cells: Vec<String> = table
            .columns
            .iter()
            .zip(stats)
            .map(|(column, s)| {
                let paper = table.cell(row, column).and_then(|c| c.paper);
                match s {
                    None => {
                        missing += 1;
                        format!("missing (paper {})", fmt_paper(paper))
                    }
                    Some(s) => {
                        wall += s.wall_seconds;
                        let last = format!("{:.1} ± {:.1}", s.last_mean, s.last_stderr);
                        let last = if s.last_mean == top {
                            format!("**{last}**")
                        } else {
                            last
                        };
                        let partial = match s.seeds.len().cmp(&preset.seeds.len()) {
                            std::cmp::Ordering::Less => {
                                format!(" [{} of {} seeds]", s.seeds.len(), preset.seeds.len())
                            }
                            std::cmp::Ordering::Equal => String::new(),
                            std::cmp::Ordering::Greater => format!(" [{} seeds]", s.seeds.len()),
                        };
                        let same_as_dt = match against_dt(records, row, column) {
                            AgainstDt::Identical => " ≡ DT",
                            AgainstDt::Unrelabelled => " (RTG as DT's)",
                            AgainstDt::Other => "",
                        };
                        let code = format!(
                            "{}{}",
                            if s.has_uncommitted_code() { " ‡" } else { "" },
                            if s.mixes_code() { " §" } else { "" }
                        );
                        let paper_style = s
                            .paper_best
                            .map_or(String::new(), |(m, se)| format!(" / *{m:.1} ± {se:.1}*"));
                        format!(
                            "{last} / {:.1} ± {:.1}{paper_style} (paper {}){same_as_dt}{partial}{code}",
                            s.best_mean,
                            s.best_stderr,
                            fmt_paper(paper)
                        )
                    }
                }
            })
            .collect();
        out.push_str(&format!("| {row} | {} |\n", cells.join(" | ")));
    }
    for (part, rows) in &table.parts {
        let cells: Vec<String> = table
            .columns
            .iter()
            .map(|column| {
                let ours = part_average(rows, |row| {
                    cell_stats(records, row, column).map(|s| s.last_mean)
                });
                let paper = part_average(rows, |row| table.cell(row, column).and_then(|c| c.paper));
                match ours {
                    Some(mean) => format!("{mean:.1} (paper {})", fmt_paper(paper)),
                    None => format!("incomplete (paper {})", fmt_paper(paper)),
                }
            })
            .collect();
        out.push_str(&format!(
            "| **average, {part}** (last) | {} |\n",
            cells.join(" | ")
        ));
    }
    out.push_str(&format!(
        "\nWall time of the finished runs: {:.1} h; missing cells: {missing} of {}.\n",
        wall / 3600.0,
        table.cells.len()
    ));
    out
}

/// The legend of the cells the code that made them marks (‡ uncommitted, § mixed), None when
/// every cell's seeds ran one committed version of the training code.
fn code_legend(table: &Table, records: &[RunRecord]) -> Option<String> {
    let stats: Vec<CellStats> = table
        .cells
        .iter()
        .filter_map(|c| cell_stats(records, &c.row, &c.column))
        .collect();
    let uncommitted = stats.iter().filter(|s| s.has_uncommitted_code()).count();
    let mixed = stats.iter().filter(|s| s.mixes_code()).count();
    let mut parts = Vec::new();
    if uncommitted > 0 {
        parts.push(format!(
            "‡ ({uncommitted} of {} cells): a seed was trained from uncommitted code (its record's \
             revision ends in \"-dirty\"), which no one can rebuild.",
            stats.len()
        ));
    }
    if mixed > 0 {
        parts.push(format!(
            "§ ({mixed} of {} cells): the seeds were trained by different versions of the training \
             code (the digest of the files `train` compiles; docs/ablations.md#which-code-made-a-run).",
            stats.len()
        ));
    }
    (!parts.is_empty()).then(|| format!("{}\n\n", parts.join(" ")))
}

/// The official schedule's evaluation counts among `records` ("51", or "51 and 101"), None
/// when no run was evaluated on it.
pub fn paper_schedule_counts(records: &[RunRecord]) -> Option<String> {
    let mut counts: Vec<usize> = records
        .iter()
        .map(RunRecord::paper_evaluation_count)
        .filter(|&n| n > 0)
        .collect();
    counts.sort_unstable();
    counts.dedup();
    let counts: Vec<String> = counts.iter().map(usize::to_string).collect();
    match counts.as_slice() {
        [] => None,
        [one] => Some(one.clone()),
        [init @ .., last] => Some(format!("{} and {last}", init.join(", "))),
    }
}

/// The mean over `rows` of a value every one of them has (None if one lacks it), as the
/// paper's Table 1 averages each part.
fn part_average(rows: &[String], value: impl Fn(&str) -> Option<f64>) -> Option<f64> {
    let values: Option<Vec<f64>> = rows.iter().map(|r| value(r)).collect();
    values
        .filter(|v| !v.is_empty())
        .map(|v| v.iter().sum::<f64>() / v.len() as f64)
}

/// The CSV report: one line per cell, quoted by the `csv` crate where a field needs it.
pub fn csv(table: &Table, preset: &Preset, records: &[RunRecord]) -> String {
    let mut out = csv::Writer::from_writer(Vec::new());
    let header = [
        "table",
        "preset",
        "row",
        "column",
        "seeds",
        "last_mean",
        "last_stderr",
        "best_mean",
        "best_stderr",
        "paper_style_best_mean",
        "paper_style_best_stderr",
        "paper",
        "wall_seconds",
        "uncommitted_seeds",
        "training_code_versions",
    ];
    out.write_record(header).expect("writing to memory");
    for cell in &table.cells {
        let paper = cell.paper.map_or(String::new(), |p| p.to_string());
        let stats = cell_stats(records, &cell.row, &cell.column);
        let (seeds, last_mean, last_stderr, best_mean, best_stderr, wall) = match &stats {
            Some(s) => (
                s.seeds
                    .iter()
                    .map(u64::to_string)
                    .collect::<Vec<_>>()
                    .join(" "),
                s.last_mean.to_string(),
                s.last_stderr.to_string(),
                s.best_mean.to_string(),
                s.best_stderr.to_string(),
                format!("{:.1}", s.wall_seconds),
            ),
            None => Default::default(),
        };
        let (uncommitted, versions) = stats.as_ref().map_or((String::new(), String::new()), |s| {
            (s.uncommitted_seeds.to_string(), s.code_versions.to_string())
        });
        let (paper_style_mean, paper_style_stderr) = stats
            .and_then(|s| s.paper_best)
            .map_or((String::new(), String::new()), |(m, se)| {
                (m.to_string(), se.to_string())
            });
        out.write_record([
            table.name,
            &preset.name,
            &cell.row,
            &cell.column,
            &seeds,
            &last_mean,
            &last_stderr,
            &best_mean,
            &best_stderr,
            &paper_style_mean,
            &paper_style_stderr,
            &paper,
            &wall,
            &uncommitted,
            &versions,
        ])
        .expect("writing to memory");
    }
    String::from_utf8(out.into_inner().expect("writing to memory")).expect("UTF-8 fields")
}

/// One bar per (row, column): a mean and, for qtbench's panel, its standard error.
type Bars<'a> = dyn Fn(&str, &str) -> Option<(f64, Option<f64>)> + 'a;

/// The picture: qtbench's scores (last evaluation ± s.e.) on their own scale above the paper's
/// numbers on theirs, rows aligned, the legend above both panels and clear of the data.
pub fn svg(table: &Table, preset: &Preset, records: &[RunRecord]) -> Result<String, String> {
    use plotters::prelude::*;

    let groups = table.rows.len();
    let width = (120 + groups * (table.columns.len() * 22 + 30)).max(640) as u32;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (width, 760)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let (header, panels) = root.split_vertically(56);
        header
            .draw(&Text::new(
                format!("{} — preset {}", table.title, preset.name),
                (10, 6),
                ("sans-serif", 16),
            ))
            .map_err(|e| e.to_string())?;
        for (c, column) in table.columns.iter().enumerate() {
            let x = 60 + c as i32 * 110;
            header
                .draw(&Rectangle::new(
                    [(x, 32), (x + 14, 46)],
                    Palette99::pick(c).to_rgba().filled(),
                ))
                .map_err(|e| e.to_string())?;
            header
                .draw(&Text::new(column.clone(), (x + 18, 33), ("sans-serif", 13)))
                .map_err(|e| e.to_string())?;
        }
        let (ours, paper) = panels.split_vertically(360);
        let measured = |row: &str, column: &str| {
            cell_stats(records, row, column).map(|s| (s.last_mean, Some(s.last_stderr)))
        };
        let published = |row: &str, column: &str| {
            table
                .cell(row, column)
                .and_then(|c| c.paper)
                .map(|p| (p, None))
        };
        draw_panel(
            &ours,
            table,
            "qtbench: last evaluation, mean ± s.e. over seeds",
            &measured,
        )?;
        draw_panel(
            &paper,
            table,
            "the paper (D4RL; its own scale: only orderings compare)",
            &published,
        )?;
        root.present().map_err(|e| e.to_string())?;
    }
    Ok(svg)
}

/// One panel of grouped bars, its y-axis fitted to its own bars.
fn draw_panel<DB: plotters::prelude::DrawingBackend>(
    area: &plotters::prelude::DrawingArea<DB, plotters::coord::Shift>,
    table: &Table,
    caption: &str,
    bars: &Bars,
) -> Result<(), String> {
    use plotters::prelude::*;

    let (groups, columns) = (table.rows.len(), table.columns.len());
    let mut values: Vec<f64> = vec![0.0];
    for row in &table.rows {
        for column in &table.columns {
            if let Some((mean, se)) = bars(row, column) {
                let se = se.unwrap_or(0.0);
                values.extend([mean + se, mean - se]);
            }
        }
    }
    let high = values.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    let low = values.iter().cloned().fold(f64::INFINITY, f64::min);
    let pad = 0.08 * (high - low).max(1.0);
    let mut chart = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", 14))
        .margin(10)
        .x_label_area_size(70)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..groups as f64, (low - pad).min(0.0)..high + pad)
        .map_err(|e| e.to_string())?;
    let rows = table.rows.clone();
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(groups * 2 + 1)
        .x_label_formatter(&|x| {
            let i = x.floor() as usize;
            if (x - i as f64 - 0.5).abs() < 1e-6 && i < rows.len() {
                rows[i].clone()
            } else {
                String::new()
            }
        })
        .y_desc("normalised score")
        .draw()
        .map_err(|e| e.to_string())?;
    let width = 0.8 / columns as f64;
    for (g, row) in table.rows.iter().enumerate() {
        for (c, column) in table.columns.iter().enumerate() {
            let Some((mean, se)) = bars(row, column) else {
                continue;
            };
            let x0 = g as f64 + 0.1 + c as f64 * width;
            let x1 = x0 + width * 0.9;
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(x0, 0.0), (x1, mean)],
                    Palette99::pick(c).to_rgba().filled(),
                )))
                .map_err(|e| e.to_string())?;
            if let Some(se) = se {
                let mid = (x0 + x1) / 2.0;
                chart
                    .draw_series(std::iter::once(PathElement::new(
                        vec![(mid, mean - se), (mid, mean + se)],
                        BLACK.stroke_width(1),
                    )))
                    .map_err(|e| e.to_string())?;
            }
        }
    }
    Ok(())
}

/// A record of `row`, `column` and `seed` of `table` at `p`, scoring 0, for tests.
#[cfg(test)]
pub(crate) fn record_of(
    table: &Table,
    row: &str,
    column: &str,
    seed: u64,
    p: &Preset,
) -> RunRecord {
    let cell = table.cell(row, column).unwrap();
    RunRecord {
        table: table.name.into(),
        row: row.into(),
        column: column.into(),
        method: cell.method.to_string(),
        dataset: cell.dataset.clone(),
        dataset_sha256: "0".into(),
        seed,
        preset: p.clone(),
        git_revision: "test".into(),
        training_code: None,
        last: 0.0,
        best: 0.0,
        wall_seconds: 1.0,
        train_result: serde_json::Value::Null,
        run_key: None,
        shared_from: None,
        sha256: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ablate::{preset, table};

    /// The Markdown report's line of `row`.
    fn row_line(md: &str, row: &str) -> String {
        md.lines()
            .find(|l| l.starts_with(&format!("| {row} |")))
            .unwrap_or_else(|| panic!("no row {row} in\n{md}"))
            .to_string()
    }

    fn record(row: &str, column: &str, seed: u64, last: f64, best: f64) -> RunRecord {
        RunRecord {
            table: "stitching".into(),
            row: row.into(),
            column: column.into(),
            method: "qt".into(),
            dataset: "maze2d-umaze-v1".into(),
            dataset_sha256: "0".into(),
            seed,
            preset: preset("smoke").unwrap(),
            git_revision: "test".into(),
            training_code: None,
            last,
            best,
            wall_seconds: 60.0,
            train_result: serde_json::Value::Null,
            run_key: None,
            shared_from: None,
            sha256: None,
        }
    }

    #[test]
    fn cell_statistics_are_the_mean_and_standard_error_over_seeds() {
        let records = vec![
            record("umaze", "QT", 0, 10.0, 20.0),
            record("umaze", "QT", 1, 20.0, 20.0),
            record("umaze", "QT", 2, 60.0, 80.0),
            record("umaze", "DT", 0, 5.0, 7.0),
        ];
        let s = cell_stats(&records, "umaze", "QT").unwrap();
        // mean 30; sample variance ((−20)² + (−10)² + 30²)/2 = 700; se = √(700/3).
        assert_eq!(s.last_mean, 30.0);
        assert!((s.last_stderr - (700.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert_eq!(s.best_mean, 40.0);
        assert!((s.best_stderr - (1200.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert_eq!(s.seeds, vec![0, 1, 2]);
        let one = cell_stats(&records, "umaze", "DT").unwrap();
        assert_eq!((one.last_mean, one.last_stderr), (5.0, 0.0));
        assert!(cell_stats(&records, "medium", "QT").is_none());

        let t = table("stitching").unwrap();
        let p = preset("smoke").unwrap();
        let md = markdown(&t, &p, &records);
        assert!(
            md.contains("**30.0 ± 15.3** / 40.0 ± 20.0 (paper 105.4)"),
            "{md}"
        );
        assert!(
            md.contains("| umaze | missing (paper 94.7) | 5.0 ± 0.0 / 7.0 ± 0.0 (paper 31.0)"),
            "{md}"
        );
        assert!(md.contains("missing cells: 46 of 48"), "{md}");
        // The one-step methods are columns the paper's stitching table lacks.
        assert!(
            md.contains("| | CQL | DT | QDT | QT | IQL † | TD3+BC † |"),
            "{md}"
        );
        assert!(md.contains("†: beyond the paper"), "{md}");
        let csv = csv(&t, &p, &records);
        assert!(
            csv.contains("stitching,smoke,umaze,QT,0 1 2,30,15.275"),
            "{csv}"
        );
        assert!(
            csv.contains("stitching,smoke,medium,QT,,,,,,,,172,"),
            "{csv}"
        );
    }

    #[test]
    fn a_cell_evaluated_on_the_official_schedule_shows_the_paper_style_best() {
        let t = table("protocol").unwrap();
        let p = preset("smoke").unwrap();
        let records: Vec<RunRecord> = [(0, 20.0, 70.0), (1, 30.0, 90.0)]
            .into_iter()
            .map(|(seed, last, paper_style)| {
                let mut r = record("umaze", "QT", seed, last, last + 5.0);
                r.train_result = serde_json::json!({"summary": {
                    "paper_evaluations": [
                        [59, {"mean_normalized": paper_style, "returns": [1.0, 2.0]}],
                        [118, {"mean_normalized": 0.0, "returns": [0.0, 0.0]}],
                    ],
                    "paper_evaluation_seconds": 4.0,
                }});
                r
            })
            .collect();
        assert_eq!(records[0].paper_evaluation_episodes(), 4);
        assert_eq!(records[0].paper_evaluation_seconds(), 4.0);
        let stats = cell_stats(&records, "umaze", "QT").unwrap();
        assert_eq!(stats.paper_best, Some((80.0, 10.0)));
        let md = markdown(&t, &p, &records);
        assert!(
            md.contains("best of the official QT code's schedule, 2 evaluations"),
            "{md}"
        );
        assert!(
            md.contains("**25.0 ± 5.0** / 30.0 ± 5.0 / *80.0 ± 10.0* (paper 105.4)"),
            "{md}"
        );
        let csv = csv(&t, &p, &records);
        assert!(
            csv.contains("protocol,smoke,umaze,QT,0 1,25,5,30,5,80,10,105.4,"),
            "{csv}"
        );
        // A seed without the schedule leaves the cell without the paper-style best.
        let mut mixed = records.clone();
        mixed[1].train_result = serde_json::Value::Null;
        assert_eq!(cell_stats(&mixed, "umaze", "QT").unwrap().paper_best, None);
        assert_eq!(paper_schedule_counts(&mixed).as_deref(), Some("2"));
        assert_eq!(paper_schedule_counts(&mixed[1..]), None);
    }

    #[test]
    fn a_one_column_table_bolds_its_best_row() {
        let t = table("components").unwrap();
        let column = "walker2d-medium-replay";
        let records = vec![
            record("1 BC, no Q", column, 0, 12.0, 12.0),
            record("3 CTP, no Q", column, 0, 40.0, 41.0),
            record(
                "7 CTP + n-step Q, train and infer (QT)",
                column,
                0,
                35.0,
                50.0,
            ),
        ];
        let md = markdown(&t, &preset("smoke").unwrap(), &records);
        assert!(md.contains("| 3 CTP, no Q | **40.0 ± 0.0** /"), "{md}");
        assert!(md.contains("| 1 BC, no Q | 12.0 ± 0.0 /"), "{md}");
        assert!(md.contains("(QT) | 35.0 ± 0.0 /"), "{md}");
        assert!(md.contains("Bold: the column's best"), "{md}");
        let bold_rows = md
            .lines()
            .filter(|l| l.starts_with("| ") && l.contains("**"));
        assert_eq!(bold_rows.count(), 1, "{md}");
    }
    #[test]
    fn table_one_averages_each_part_only_once_every_row_has_the_cell() {
        let t = table("main").unwrap();
        let mut records = vec![
            record("maze2d-umaze", "QT", 0, 30.0, 40.0),
            record("maze2d-medium", "QT", 0, 60.0, 60.0),
            record("maze2d-large", "QT", 0, 90.0, 95.0),
            record("maze2d-large", "QT", 1, 0.0, 95.0),
            record("maze2d-umaze", "DT", 0, 10.0, 10.0),
        ];
        let md = markdown(&t, &preset("quick").unwrap(), &records);
        let average = md
            .lines()
            .find(|l| l.starts_with("| **average, Maze2D**"))
            .unwrap_or_else(|| panic!("{md}"));
        let cells: Vec<&str> = average.split(" | ").collect();
        // Columns: BC, CQL, IQL, TD3+BC, DT, QDT, QT. QT: (30 + 60 + 45) / 3 over the rows'
        // means; DT lacks two rows. The paper's Maze2D averages: DT 13.8 (rounded from
        // 13.83), QT 172.5.
        assert_eq!(
            cells[7].trim_end_matches(" |"),
            "45.0 (paper 172.5)",
            "{md}"
        );
        assert_eq!(cells[5], "incomplete (paper 13.8)", "{md}");
        assert!(
            md.contains("| **average, Gym** (last) | incomplete (paper 52.6)"),
            "{md}"
        );
        assert!(!md.contains("†"), "{md}");
        // A record copied from another table says so in the header.
        records[0].shared_from = Some("stitching/umaze/QT".into());
        let md = markdown(&t, &preset("quick").unwrap(), &records);
        assert!(
            md.contains("1 of the 5 runs are another table's identical runs"),
            "{md}"
        );
        assert!(md.contains("copied from the stitching table."), "{md}");
        records[1].shared_from = Some("sparse-reward/x/QT".into());
        let md = markdown(&t, &preset("quick").unwrap(), &records);
        assert!(
            md.contains("copied from the sparse-reward and stitching tables."),
            "{md}"
        );
    }

    #[test]
    fn a_qdt_cell_that_raised_no_return_reads_as_dt_and_the_header_states_the_budgets() {
        let t = table("stitching").unwrap();
        let qdt = |row: &str, seed: u64, fraction: Option<f64>| {
            let mut r = record(row, "QDT", seed, 1.0, 2.0);
            r.method = "qdt".into();
            r.train_result = match fraction {
                Some(f) => serde_json::json!({"cql_stage": {"raised_fraction": f}}),
                None => serde_json::json!({}),
            };
            r
        };
        let dt = |row: &str, seed: u64, last: f64| {
            let mut r = record(row, "DT", seed, last, 2.0);
            r.method = "dt".into();
            r
        };
        let records = vec![
            qdt("umaze", 0, Some(0.0)),
            qdt("umaze", 1, Some(0.0)),
            qdt("medium", 0, Some(0.0)),
            qdt("medium", 1, Some(0.25)),
            qdt("open", 0, None),
            // Relabelled nothing, but DT's seed scored otherwise (other code or CPU).
            qdt("large", 0, Some(0.0)),
            dt("umaze", 0, 1.0),
            dt("umaze", 1, 1.0),
            dt("large", 0, 1.5),
        ];
        assert_eq!(raised_fraction(&records[3]), Some(0.25));
        assert_eq!(raised_fraction(&records[4]), None);
        assert_eq!(against_dt(&records, "umaze", "QDT"), AgainstDt::Identical);
        assert_eq!(
            against_dt(&records, "large", "QDT"),
            AgainstDt::Unrelabelled
        );
        assert_eq!(against_dt(&records, "medium", "QDT"), AgainstDt::Other);
        assert_eq!(against_dt(&records, "umaze", "DT"), AgainstDt::Other);
        // One DT seed short of the QDT cell's: not shown identical.
        assert_eq!(
            against_dt(&records[..7], "umaze", "QDT"),
            AgainstDt::Unrelabelled
        );
        let md = markdown(&t, &preset("quick").unwrap(), &records);
        let line = |row: &str| row_line(&md, row);
        assert!(line("umaze").contains("(paper 57.3) ≡ DT"), "{md}");
        // One seed raised a quarter: not DT's. A record without the field says nothing.
        assert!(!line("medium").contains("≡ DT"), "{md}");
        assert!(!line("open").contains("≡ DT"), "{md}");
        assert!(!line("large").contains("≡ DT"), "{md}");
        assert!(line("large").contains("(RTG as DT's)"), "{md}");
        assert!(
            md.contains("CQL, QDT's CQL stage, IQL and TD3+BC 30000 steps"),
            "{md}"
        );
        assert!(md.contains("QT, DT, BC and QDT's DT 3000 steps"), "{md}");
        assert!(md.contains("3% of its reference budget"), "{md}");
    }

    #[test]
    fn cells_of_uncommitted_or_mixed_code_are_marked_and_counted() {
        let t = table("stitching").unwrap();
        let coded = |row: &str, seed: u64, revision: &str, code: Option<&str>| {
            let mut r = record(row, "QT", seed, 1.0, 1.0);
            r.git_revision = revision.into();
            r.training_code = code.map(str::to_string);
            r
        };
        let records = vec![
            // One version over two revisions: fine.
            coded("umaze", 0, "aaa", Some("c1")),
            coded("umaze", 1, "bbb", Some("c1")),
            // Two versions.
            coded("medium", 0, "aaa", Some("c1")),
            coded("medium", 1, "bbb", Some("c2")),
            // A seed of uncommitted code, whose version nothing else shares.
            coded("large", 0, "aaa", Some("c1")),
            coded("large", 1, "bbb-dirty", None),
            // Unstamped records of one revision are one version; of two, two.
            coded("open", 0, "aaa", None),
            coded("open", 1, "aaa", None),
            coded("open-dense", 0, "aaa", None),
            coded("open-dense", 1, "bbb", None),
        ];
        let stats = |row: &str| cell_stats(&records, row, "QT").unwrap();
        assert_eq!(
            (
                stats("umaze").uncommitted_seeds,
                stats("umaze").code_versions
            ),
            (0, 1)
        );
        assert_eq!(
            (
                stats("medium").uncommitted_seeds,
                stats("medium").code_versions
            ),
            (0, 2)
        );
        assert_eq!(
            (
                stats("large").uncommitted_seeds,
                stats("large").code_versions
            ),
            (1, 2)
        );
        assert_eq!(stats("open").code_versions, 1);
        assert_eq!(stats("open-dense").code_versions, 2);
        let md = markdown(&t, &preset("quick").unwrap(), &records);
        let line = |row: &str| row_line(&md, row);
        assert!(
            !line("umaze").contains('‡') && !line("umaze").contains('§'),
            "{md}"
        );
        assert!(
            line("medium").contains(" §") && !line("medium").contains('‡'),
            "{md}"
        );
        assert!(line("large").contains(" ‡ §"), "{md}");
        assert!(md.contains("‡ (1 of 5 cells)"), "{md}");
        assert!(md.contains("§ (3 of 5 cells)"), "{md}");
        let csv = csv(&t, &preset("quick").unwrap(), &records);
        let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
        let at = |name: &str| header.iter().position(|h| *h == name).unwrap();
        let large = csv.lines().find(|l| l.contains(",large,QT,")).unwrap();
        let fields: Vec<&str> = large.split(',').collect();
        assert_eq!(fields[at("uncommitted_seeds")], "1");
        assert_eq!(fields[at("training_code_versions")], "2");
        // One committed version everywhere: no legend at all.
        let clean = vec![records[0].clone(), records[1].clone()];
        let md = markdown(&t, &preset("quick").unwrap(), &clean);
        assert!(!md.contains('‡') && !md.contains('§'), "{md}");
    }

    /// A seal hashes the record as it re-serialises, so every float must parse back to the bit:
    /// scores computed here (not read from `train`'s JSON) with 17 significant digits are the
    /// case a best-effort float parser gets wrong about one time in ten.
    #[test]
    fn a_sealed_record_with_any_floats_reads_back_as_written() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("umaze--QT-s0.json");
        for trial in 0..200 {
            let mut fresh = || {
                let scale = 10f64.powi(rng.random_range(-3..4));
                rng.random_range(-1.0..1.0) * scale
            };
            let mut written = record("umaze", "QT", 0, fresh(), fresh());
            written.wall_seconds = fresh().abs();
            let curve: Vec<f64> = (0..20).map(|_| fresh()).collect();
            written.train_result = serde_json::json!({ "returns": curve });
            let written = written.sealed();
            fs::write(&path, serde_json::to_vec_pretty(&written).unwrap()).unwrap();
            let read = read_records(dir.path()).unwrap_or_else(|e| panic!("trial {trial}: {e}"));
            assert_eq!(read, vec![written], "trial {trial}");
        }
    }

    #[test]
    fn a_damaged_record_is_an_error_naming_it_never_a_silently_different_record() {
        use rand::{Rng, SeedableRng};
        let mut original = record("umaze", "QT", 0, 12.5, 30.25);
        original.train_result = serde_json::json!({"summary": {"evaluations": [[1500, 3.5]]}});
        let original = original.sealed();
        let bytes = serde_json::to_vec_pretty(&original).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("umaze--QT-s0.json");
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for trial in 0..400 {
            let mut damaged = bytes.clone();
            if trial % 4 == 0 {
                damaged.truncate(rng.random_range(0..bytes.len()));
            } else {
                let at = rng.random_range(0..bytes.len());
                damaged[at] ^= rng.random_range(1..=255u8);
            }
            fs::write(&path, &damaged).unwrap();
            match read_records(dir.path()) {
                Err(e) => assert!(e.contains("umaze--QT-s0.json"), "trial {trial}: {e}"),
                // A flip that leaves the same content (say, one blank for another) loses nothing.
                Ok(records) => assert_eq!(records, vec![original.clone()], "trial {trial}"),
            }
        }
        // An unsealed record (written before seals) still reads.
        let unsealed = RunRecord {
            sha256: None,
            ..original.clone()
        };
        fs::write(&path, serde_json::to_vec(&unsealed).unwrap()).unwrap();
        assert_eq!(read_records(dir.path()).unwrap(), vec![unsealed]);
    }

    /// A row name with a comma ("1 BC, no Q") stays one field: every line reads back with the
    /// header's field count and the table's own row and column names.
    #[test]
    fn csv_quotes_a_row_name_with_a_comma() {
        let t = table("components").unwrap();
        let p = preset("quick").unwrap();
        assert!(
            t.cells.iter().any(|c| c.row.contains(',')),
            "a row name with a comma"
        );
        let text = csv(&t, &p, &[]);
        let mut reader = csv::Reader::from_reader(text.as_bytes());
        let width = reader.headers().unwrap().len();
        let rows: Vec<csv::StringRecord> = reader.records().map(Result::unwrap).collect();
        assert_eq!(rows.len(), t.cells.len());
        for (row, cell) in rows.iter().zip(&t.cells) {
            assert_eq!(row.len(), width, "{row:?}");
            assert_eq!(
                (&row[2], &row[3]),
                (cell.row.as_str(), cell.column.as_str())
            );
        }
    }
}
