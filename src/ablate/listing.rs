//! `ablate list` (each table's cells, runs, per-method budgets and estimated time) and
//! `ablate curves`.

use std::path::Path;

use anyhow::{anyhow, Result};
use qtbench_datasets::format::write_atomic;

use crate::ablate::report::RunRecord;
use crate::ablate::runner::{self, current_records};
use crate::ablate::{self as plan, Preset, Table, PRESET_NAMES, TABLE_NAMES};

/// finished runs when there are some, else as measured on this 2-core machine on 2026-12-15
/// (small network, one job: QT ≈ 15, DT and BC ≈ 28 steps/s on maze2d-medium; CQL ≈ 130;
/// on 2026-12-21 IQL ≈ 700 and TD3+BC ≈ 1000 at batch 64, evaluations included; paper network
/// ≈ 8× slower).
pub(crate) fn steps_per_second(method: &str, network: &str, records: &[RunRecord]) -> f64 {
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
        "iql" => 700.0,
        "td3bc" => 1000.0,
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
pub(crate) fn run_seconds(
    table: &Table,
    cell: &plan::Cell,
    preset: &Preset,
    records: &[RunRecord],
) -> f64 {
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

pub(crate) fn list(results: &Path, only: Option<&str>, preset: &Preset) -> Result<()> {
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
        let seconds =
            |run: &plan::Run| run_seconds(&table, &table.cells[run.cell], preset, &records);
        let total: f64 = runs.iter().map(seconds).sum();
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
        println!(
            "\n{name}: {}\n  {} rows × {} columns = {} cells, {} runs at this preset ({} finished, {} to copy \
             from other tables' identical runs), about {:.1} h on one job; {:.1} h for the {} runs left",
            table.title,
            table.rows.len(),
            table.columns.len(),
            table.cells.len(),
            runs.len(),
            records.len(),
            copies,
            total / 3600.0,
            // Folded from +0: an empty `sum` of f64 is −0.0, printed "-0.0 h".
            left.iter().map(|r| seconds(r)).fold(0.0, |sum, s| sum + s) / 3600.0,
            left.len()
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
