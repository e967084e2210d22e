//! `ablate`: the paper's ablation tables as data, the (cell, seed) runs a preset implies, and
//! their report. The binary (`src/bin/ablate.rs`) collects datasets and trains each run with
//! the `collect` and `train` binaries, so every cell runs exactly what a user would run.

pub mod curves;
pub mod presets;
pub mod report;
pub mod tables;

use std::path::{Path, PathBuf};

pub use presets::{preset, Preset, PRESET_NAMES};
pub use tables::{table, Arg, Cell, Table, TABLE_NAMES};

/// One (cell, seed) of a table at a preset.
#[derive(Debug, Clone, PartialEq)]
pub struct Run {
    /// Index of the cell in its table.
    pub cell: usize,
    pub seed: u64,
}

impl Run {
    /// `<cell slug>-s<seed>`: the run's file stem.
    pub fn stem(&self, table: &Table) -> String {
        format!("{}-s{}", table.cells[self.cell].slug(), self.seed)
    }
}

/// Every (cell, seed) of `table` at `preset`, in a fixed order: seed-major, so a partial table
/// has whole seeds of every cell before the next seed starts.
pub fn plan(table: &Table, preset: &Preset) -> Vec<Run> {
    preset
        .seeds
        .iter()
        .flat_map(|&seed| (0..table.cells.len()).map(move |cell| Run { cell, seed }))
        .collect()
}

/// Shard `index` (1-based) of `count`: every count-th run from the index-th. Shards 1..=count
/// partition the plan.
pub fn shard(runs: Vec<Run>, index: usize, count: usize) -> Vec<Run> {
    runs.into_iter()
        .enumerate()
        .filter(|(i, _)| i % count == index - 1)
        .map(|(_, run)| run)
        .collect()
}

/// Parses `i/N` with 1 ≤ i ≤ N.
pub fn parse_shard(text: &str) -> Result<(usize, usize), String> {
    let err = || format!("--shard expects i/N with 1 ≤ i ≤ N, got `{text}`");
    let (i, n) = text.split_once('/').ok_or_else(err)?;
    let (i, n): (usize, usize) = (i.parse().map_err(|_| err())?, n.parse().map_err(|_| err())?);
    if i == 0 || n == 0 || i > n {
        return Err(err());
    }
    Ok((i, n))
}

/// Where a table's files live: `<results>/<table>/<preset>/`.
pub fn table_dir(results: &Path, table: &Table, preset: &Preset) -> PathBuf {
    results.join(table.name).join(&preset.name)
}

/// The dataset directory of `dataset` at `preset`: `<data>/<preset>/<dataset>`.
pub fn dataset_dir(data: &Path, preset: &Preset, dataset: &str) -> PathBuf {
    data.join(&preset.name).join(dataset)
}

/// `train`'s arguments for one run (the dataset, output and cache directories given); the
/// dataset's expert return resolves fixed-RTG cells.
pub fn train_args(
    cell: &Cell,
    seed: u64,
    preset: &Preset,
    dataset: &Path,
    out: &Path,
    cache: &Path,
    expert_return: f64,
) -> Vec<String> {
    let mut args: Vec<String> = vec![
        "--dataset".into(),
        dataset.display().to_string(),
        "--method".into(),
        cell.method.clone(),
        "--preset".into(),
        preset.network.clone(),
        "--steps".into(),
        preset.steps.to_string(),
        "--eval-every".into(),
        preset.eval_every.to_string(),
        "--eval-episodes".into(),
        preset.episodes(&cell.dataset).to_string(),
        "--seed".into(),
        seed.to_string(),
        "--out".into(),
        out.display().to_string(),
    ];
    if matches!(cell.method.as_str(), "cql" | "qdt") {
        args.extend(["--cache-dir".into(), cache.display().to_string()]);
    }
    for set in preset.train_overrides(&cell.method, &cell.dataset) {
        args.extend(["--set".into(), set]);
    }
    for arg in &cell.args {
        match arg {
            Arg::Plain(a) => args.push(a.clone()),
            Arg::RtgFraction(f) => {
                args.push("--set".into());
                args.push(format!("rtg_targets=[{:.1}]", f * expert_return));
            }
        }
    }
    args
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_partition_the_plan() {
        let t = table("stitching").unwrap();
        let p = preset("quick").unwrap();
        let all = plan(&t, &p);
        assert_eq!(all.len(), 32 * 3);
        let mut seen: Vec<(usize, u64)> = (1..=3)
            .flat_map(|i| shard(all.clone(), i, 3))
            .map(|r| (r.cell, r.seed))
            .collect();
        seen.sort();
        let mut expected: Vec<(usize, u64)> = all.iter().map(|r| (r.cell, r.seed)).collect();
        expected.sort();
        assert_eq!(seen, expected, "every (cell, seed) exactly once");
        assert_eq!(shard(all.clone(), 2, 3)[0], all[1]);
        assert_eq!(parse_shard("2/3"), Ok((2, 3)));
        for bad in ["0/3", "4/3", "3", "a/b", "1/0"] {
            assert!(parse_shard(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn train_arguments_carry_the_cell_and_resolve_fixed_rtgs() {
        let p = preset("quick").unwrap();
        let args_of = |name: &str, row: &str, column: &str, seed: u64, expert: f64| {
            let t = table(name).unwrap();
            let cell = t.cell(row, column).unwrap();
            let (d, o, c) = (Path::new("d"), Path::new("o"), Path::new("c"));
            train_args(cell, seed, &p, d, o, c, expert).join(" ")
        };
        let joined = args_of("rtg", "DT", "RTG 2000", 1, 4000.0);
        assert!(joined.contains("--method qt"), "{joined}");
        assert!(joined.contains("--no-train-q --no-infer-q"), "{joined}");
        // 2000 of D4RL's 4592.3 is 0.43551 of the expert: 1742.0 of this one's 4000.
        assert!(joined.ends_with("--set rtg_targets=[1742.0]"), "{joined}");
        assert!(joined.contains("--eval-episodes 10 --seed 1"), "{joined}");
        assert!(!joined.contains("--cache-dir"));
        // The quick preset widens QT's critic on the bodies only.
        assert!(joined.contains("--set critic_hidden=256"), "{joined}");
        let joined = args_of("stitching", "umaze", "QDT", 0, 1.0);
        assert!(joined.contains("--eval-episodes 50"), "{joined}");
        assert!(joined.contains("--cache-dir c"), "{joined}");
        let joined = args_of("stitching", "umaze", "QT", 0, 1.0);
        assert!(!joined.contains("critic_hidden"), "{joined}");
        let joined = args_of("sparse-reward", "hopper-medium dense", "DT", 0, 1.0);
        assert!(!joined.contains("critic_hidden"), "{joined}");
    }
}
