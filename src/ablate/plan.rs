//! The (cell, seed) runs a table implies at a preset, their directories, and the `train`
//! arguments and key of each run.

use qtbench_agent::Method;
use std::path::{Path, PathBuf};

use crate::ablate::presets::Preset;
use crate::ablate::report;
use crate::ablate::tables::{Arg, Cell, Table};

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

/// Where a table's files live: `<results>/<table>/<preset>/`, the preset named with its
/// overridden fields (`quick+steps=5000`), so runs at other settings never mix with these.
pub fn table_dir(results: &Path, table: &Table, preset: &Preset) -> PathBuf {
    results.join(table.name).join(preset.variant_name())
}

/// The dataset directory of `dataset` at `preset`: `<data>/<preset>/<dataset>` (the preset
/// named with its size override, if it has one for this dataset).
pub fn dataset_dir(data: &Path, preset: &Preset, dataset: &str) -> PathBuf {
    data.join(preset.dataset_variant(dataset)).join(dataset)
}

/// `train`'s arguments for one run, its directories aside (RTG targets still as fractions of
/// the expert return).
fn run_flags(cell: &Cell, seed: u64, preset: &Preset) -> Vec<Arg> {
    let schedule = preset.schedule(cell.method);
    let mut flags: Vec<String> = [
        "--method",
        cell.method.as_str(),
        "--preset",
        &preset.network,
        "--steps",
        &schedule.steps.to_string(),
        "--eval-every",
        &schedule.eval_every.to_string(),
    ]
    .into_iter()
    .map(str::to_string)
    .collect();
    if cell.method == Method::Qdt {
        let stage = preset.cql_stage_schedule();
        flags.extend([
            "--cql-steps".to_string(),
            stage.steps.to_string(),
            "--cql-eval-every".to_string(),
            stage.eval_every.to_string(),
        ]);
    }
    flags.extend([
        "--eval-episodes".to_string(),
        preset.episodes(&cell.dataset).to_string(),
        "--seed".to_string(),
        seed.to_string(),
    ]);
    let mut flags: Vec<Arg> = flags.into_iter().map(Arg::Plain).collect();
    flags.extend(preset.train_flags(cell).into_iter().map(Arg::Plain));
    flags.extend(cell.args.iter().cloned());
    flags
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
        "--out".into(),
        out.display().to_string(),
    ];
    if cell.method.reads_cql_stage() {
        args.extend(["--cache-dir".into(), cache.display().to_string()]);
    }
    for flag in run_flags(cell, seed, preset) {
        match flag {
            Arg::Plain(a) => args.push(a),
            Arg::RtgFraction(f) => {
                args.push("--set".into());
                args.push(format!("rtg_targets=[{:.1}]", f * expert_return));
            }
        }
    }
    args
}

/// What decides a run's outcome at `preset`: `train`'s arguments without its directories, and
/// the size of the data it trains on. A finished run whose key differs from the one its
/// cell has now (a preset or table changed in the code) is out of date.
pub fn run_key(cell: &Cell, seed: u64, preset: &Preset) -> String {
    let flags: Vec<String> = run_flags(cell, seed, preset)
        .into_iter()
        .map(|flag| match flag {
            Arg::Plain(a) => a,
            Arg::RtgFraction(f) => format!("rtg_targets=[{f} × expert return]"),
        })
        .collect();
    let size = preset.size_label(&cell.dataset);
    format!(
        "{} on {} ({size} transitions)",
        flags.join(" "),
        cell.dataset
    )
}

/// Whether `record` is what its cell of `table` runs at `preset` now: its cell still exists, the
/// preset it records gives the same [`run_key`], and so does what it was trained under.
pub fn is_current(record: &report::RunRecord, table: &Table, preset: &Preset) -> bool {
    table.cell(&record.row, &record.column).is_some_and(|cell| {
        let now = run_key(cell, record.seed, preset);
        cell.method == record.method
            && cell.dataset == record.dataset
            && run_key(cell, record.seed, &record.preset) == now
            && recorded_key(record, cell) == now
    })
}

/// The key `record` was trained under: the one it carries, or for a record from before records
/// carried it, the key its preset gives now, unless the steps it trained say otherwise (the
/// budget rule changed CQL's and QDT's CQL stage's steps without changing a preset field).
pub fn recorded_key(record: &report::RunRecord, cell: &Cell) -> String {
    if let Some(key) = &record.run_key {
        return key.clone();
    }
    let key = run_key(cell, record.seed, &record.preset);
    let trained = |config: &serde_json::Value| config["steps"].as_u64().map(|s| s as usize);
    let result = &record.train_result;
    let steps = trained(&result["config"]);
    let stage_steps = trained(&result["cql_stage"]["config"]);
    // The method the record names (a name this build no longer knows: the cell's).
    let method = record.method.parse::<Method>().unwrap_or(cell.method);
    let expected = record.preset.schedule(method).steps;
    let expected_stage = record.preset.cql_stage_schedule().steps;
    match (steps, stage_steps) {
        (Some(s), _) if s != expected => format!("{key} (but trained {s} steps)"),
        (_, Some(s)) if method == Method::Qdt && s != expected_stage => {
            format!("{key} (but its CQL stage trained {s} steps)")
        }
        _ => key,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ablate::presets::preset;
    use crate::ablate::report::record_of;
    use crate::ablate::tables::table;

    #[test]
    fn shards_partition_the_plan() {
        let t = table("stitching").unwrap();
        let p = preset("quick").unwrap();
        let all = plan(&t, &p);
        assert_eq!(all.len(), 48 * 3);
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

    #[test]
    fn every_method_trains_the_same_fraction_of_its_reference_budget() {
        let t = table("stitching").unwrap();
        let args_of = |preset: &Preset, column: &str| {
            let cell = t.cell("medium", column).unwrap();
            let (d, o, c) = (Path::new("d"), Path::new("o"), Path::new("c"));
            train_args(cell, 0, preset, d, o, c, 1.0).join(" ")
        };
        let quick = preset("quick").unwrap();
        assert!((quick.budget_fraction() - 0.03).abs() < 1e-12);
        // 3 % of the paper's 100k for the transformers, of CORL's 1M for CQL.
        for column in ["QT", "DT"] {
            let joined = args_of(&quick, column);
            assert!(
                joined.contains("--steps 3000 --eval-every 1500 "),
                "{joined}"
            );
            assert!(!joined.contains("--cql-steps"), "{joined}");
        }
        let joined = args_of(&quick, "CQL");
        assert!(
            joined.contains("--steps 30000 --eval-every 15000 "),
            "{joined}"
        );
        // QDT's DT as DT, its CQL stage as the CQL cell (so the two share one run).
        let joined = args_of(&quick, "QDT");
        assert!(
            joined.contains(
                "--steps 3000 --eval-every 1500 --cql-steps 30000 --cql-eval-every 15000 "
            ),
            "{joined}"
        );
        let paper = preset("paper").unwrap();
        assert_eq!(paper.schedule(Method::Cql).steps, 1_000_000);
        // IQL and TD3+BC: CORL's 1M steps too, so the same 30k at quick.
        assert_eq!(quick.schedule(Method::Iql), quick.schedule(Method::Cql));
        assert_eq!(quick.schedule(Method::Td3Bc).steps, 30_000);
        assert_eq!(paper.schedule(Method::Qt).steps, 100_000);
        // An override of the steps moves every method's budget with it.
        let longer = quick.with_overrides(&["steps=5000".into()]).unwrap();
        assert_eq!(longer.schedule(Method::Cql).steps, 50_000);
        assert_eq!(longer.cql_stage_schedule(), longer.schedule(Method::Cql));
        let text = longer.budget_description();
        assert!(text.contains("5%") && text.contains("50000"), "{text}");
        // A schedule never rounds down to nothing.
        let tiny = preset("smoke")
            .unwrap()
            .with_overrides(&["steps=1".into(), "eval_every=1".into()]);
        assert_eq!(tiny.unwrap().schedule(Method::Qt).steps, 1);
    }

    #[test]
    fn a_record_is_current_only_while_its_cell_runs_what_it_ran() {
        let t = table("stitching").unwrap();
        let quick = preset("quick").unwrap();
        let r = record_of(&t, "medium", "QT", 1, &quick);
        assert!(is_current(&r, &t, &quick));
        // Another seed list is the same table.
        let fewer_seeds = quick.clone().with_overrides(&["seeds=[1]".into()]).unwrap();
        assert!(is_current(&r, &t, &fewer_seeds));
        for changed in [
            "steps=5000",
            "eval_every=1000",
            "maze_episodes=10",
            "network=paper",
        ] {
            let other = quick.clone().with_overrides(&[changed.into()]).unwrap();
            assert!(!is_current(&r, &t, &other), "{changed}");
        }
        // The data's size is part of what a run was.
        let smaller = quick
            .clone()
            .with_overrides(&["maze_transitions=1000".into()])
            .unwrap();
        assert!(!is_current(&r, &t, &smaller));
        // A locomotion-only field leaves maze runs current.
        let narrow = quick
            .clone()
            .with_overrides(&["locomotion_critic_hidden=64".into()])
            .unwrap();
        assert!(is_current(&r, &t, &narrow));
        let body = table("sparse-reward").unwrap();
        let r = record_of(&body, "hopper-medium dense", "QT", 0, &quick);
        assert!(is_current(&r, &body, &quick));
        assert!(!is_current(&r, &body, &narrow));
        // A record of a cell the table no longer has, or of another method, is not current.
        let mut gone = record_of(&t, "medium", "QT", 1, &quick);
        gone.row = "no-such-row".into();
        assert!(!is_current(&gone, &t, &quick));
        let mut other_method = record_of(&t, "medium", "QT", 1, &quick);
        other_method.method = "dt".into();
        assert!(!is_current(&other_method, &t, &quick));
    }

    #[test]
    fn a_record_trained_under_another_budget_is_out_of_date() {
        let t = table("stitching").unwrap();
        let quick = preset("quick").unwrap();
        let cell = t.cell("medium", "CQL").unwrap();
        // A record carries the key it was trained under.
        let mut r = record_of(&t, "medium", "CQL", 0, &quick);
        r.run_key = Some(run_key(cell, 0, &quick));
        assert!(is_current(&r, &t, &quick));
        r.run_key = Some(run_key(cell, 0, &quick).replace("30000", "3000"));
        assert!(!is_current(&r, &t, &quick));
        // The preset it records must give the same key too.
        let mut edited = record_of(&t, "medium", "CQL", 0, &quick);
        edited.run_key = Some(run_key(cell, 0, &quick));
        edited.preset.steps = 10;
        assert!(!is_current(&edited, &t, &quick));
        // One from before keys were stored, with the same preset fields: its trained steps
        // decide (a CQL cell that trained QT's 3000 steps predates the budget rule).
        let mut old = record_of(&t, "medium", "CQL", 0, &quick);
        old.train_result = serde_json::json!({"config": {"steps": 3000}});
        assert!(!is_current(&old, &t, &quick));
        assert!(recorded_key(&old, cell).ends_with("(but trained 3000 steps)"));
        old.train_result = serde_json::json!({"config": {"steps": 30000}});
        assert!(is_current(&old, &t, &quick));
        // QDT: its DT's steps are unchanged, its CQL stage's are not.
        let mut qdt = record_of(&t, "medium", "QDT", 0, &quick);
        qdt.train_result = serde_json::json!({"config": {"steps": 3000}, "cql_stage": {"config": {"steps": 3000}}});
        assert!(!is_current(&qdt, &t, &quick));
        qdt.train_result["cql_stage"]["config"]["steps"] = serde_json::json!(30000);
        assert!(is_current(&qdt, &t, &quick));
        let mut qt = record_of(&t, "medium", "QT", 0, &quick);
        qt.train_result = serde_json::json!({"config": {"steps": 3000}});
        assert!(is_current(&qt, &t, &quick));
    }

    #[test]
    fn an_overridden_preset_names_its_own_directories() {
        let t = table("stitching").unwrap();
        let quick = preset("quick").unwrap();
        let (results, data) = (Path::new("r"), Path::new("d"));
        assert_eq!(
            table_dir(results, &t, &quick),
            Path::new("r/stitching/quick")
        );
        let seeds = quick.clone().with_overrides(&["seeds=[7]".into()]).unwrap();
        assert_eq!(
            table_dir(results, &t, &seeds),
            Path::new("r/stitching/quick")
        );
        let longer = quick
            .clone()
            .with_overrides(&["steps=5000".into(), "eval_every=2500".into()])
            .unwrap();
        assert_eq!(
            table_dir(results, &t, &longer),
            Path::new("r/stitching/quick+eval_every=2500+steps=5000")
        );
        assert_eq!(
            dataset_dir(data, &longer, "maze2d-umaze-v1"),
            Path::new("d/quick/maze2d-umaze-v1"),
            "steps do not change the data"
        );
        let small = quick
            .clone()
            .with_overrides(&["maze_transitions=1000".into()])
            .unwrap();
        assert_eq!(
            dataset_dir(data, &small, "maze2d-umaze-v1"),
            Path::new("d/quick+transitions=1000/maze2d-umaze-v1")
        );
        assert_eq!(
            dataset_dir(data, &small, "hopper-like-medium-v0"),
            Path::new("d/quick/hopper-like-medium-v0")
        );
        let paper_size = quick
            .clone()
            .with_overrides(&["maze_transitions=null".into()])
            .unwrap();
        assert_eq!(
            dataset_dir(data, &paper_size, "maze2d-umaze-v1"),
            Path::new("d/quick+transitions=default/maze2d-umaze-v1")
        );
    }

    #[test]
    fn the_quick_preset_sets_eta_only_where_the_paper_eta_would_train_the_policy() {
        let quick = preset("quick").unwrap();
        let flags = |name: &str, row: &str, column: &str| {
            let t = table(name).unwrap();
            quick.train_flags(t.cell(row, column).unwrap()).join(" ")
        };
        let eta = |name: &str, row: &str, column: &str| {
            let t = table(name).unwrap();
            let cell = t.cell(row, column).unwrap();
            let (d, o, c) = (Path::new("d"), Path::new("o"), Path::new("c"));
            let args = train_args(cell, 0, &quick, d, o, c, 1.0);
            let etas: Vec<&String> = args
                .iter()
                .zip(args.iter().skip(1))
                .filter(|(flag, _)| *flag == "--eta")
                .map(|(_, value)| value)
                .collect();
            assert!(etas.len() <= 1, "{name}/{row}/{column}: {args:?}");
            etas.first().map(|v| v.to_string())
        };
        let tuned = Some("0.1".to_string());
        assert_eq!(
            eta("sparse-reward", "hopper-medium-replay dense", "QT"),
            tuned
        );
        assert_eq!(
            flags("sparse-reward", "walker2d-medium dense", "QT"),
            "--set critic_hidden=256 --eta 0.1"
        );
        // Delayed reward keeps train's default; the mazes and the baselines take no η.
        assert_eq!(
            eta("sparse-reward", "hopper-medium-replay delayed", "QT"),
            None
        );
        assert_eq!(eta("stitching", "medium", "QT"), None);
        assert_eq!(
            eta("sparse-reward", "hopper-medium-replay dense", "DT"),
            None
        );
        assert_eq!(
            eta("sparse-reward", "hopper-medium-replay dense", "CQL"),
            None
        );
        // A cell that sets its own η keeps it; one whose policy trains without Q gets none.
        assert_eq!(eta("eta", "dense", "η 2"), Some("2".to_string()));
        assert_eq!(eta("eta", "delayed", "η 3"), Some("3".to_string()));
        assert_eq!(
            eta("components", "3 CTP, no Q", "walker2d-medium-replay"),
            None
        );
        assert_eq!(
            eta(
                "components",
                "4 CTP + n-step Q, infer only",
                "walker2d-medium-replay"
            ),
            None
        );
        assert_eq!(
            eta(
                "components",
                "7 CTP + n-step Q, train and infer (QT)",
                "walker2d-medium-replay"
            ),
            tuned
        );
        assert_eq!(eta("horizon", "QT", "K 80"), tuned);
        assert_eq!(eta("rtg", "QT*", "RTG 3000"), tuned);
        assert_eq!(eta("rtg", "DT", "RTG 3000"), None);
        // The other presets keep the paper's η everywhere.
        for name in ["smoke", "paper"] {
            let p = preset(name).unwrap();
            let t = table("sparse-reward").unwrap();
            let cell = t.cell("hopper-medium-replay dense", "QT").unwrap();
            assert!(
                !p.train_flags(cell).contains(&"--eta".to_string()),
                "{name}"
            );
        }
    }
}
