//! `ablate` end to end at the smoke preset: a whole table with every cell filled and a
//! picture, and a run killed mid-way that completes on a rerun without redoing finished runs;
//! `scripts/reproduce.sh`, which must name every table; and the tuning scripts
//! (`experiments/tuning-*.sh`), whose runs must be named as `ablate curves` groups them and use only
//! tuning seeds.

mod common;
#[cfg(feature = "rerun")]
use common::recorded_entities;

use std::collections::BTreeMap;
use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::{Command, Output};
use std::time::{Duration, Instant};

fn ablate(results: &Path, data: &Path) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_ablate"));
    cmd.args(["stitching", "--preset", "smoke", "--results"])
        .arg(results)
        .arg("--data")
        .arg(data)
        // A test binary built from a tree being edited is uncommitted code; its records say so.
        .env("QTBENCH_ALLOW_DIRTY", "1");
    cmd
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// The finished runs' record files and their contents.
fn records(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    std::fs::read_dir(dir)
        .map(|entries| {
            entries
                .filter_map(|e| e.ok())
                .map(|e| e.path())
                .filter(|p| p.extension().is_some_and(|x| x == "json"))
                .map(|p| {
                    (
                        p.file_name().unwrap().to_string_lossy().into_owned(),
                        std::fs::read(&p).unwrap(),
                    )
                })
                .collect()
        })
        .unwrap_or_default()
}

#[test]
fn the_smoke_stitching_table_fills_every_cell_and_draws_its_picture() {
    let tmp = tempfile::tempdir().unwrap();
    let (results, data) = (tmp.path().join("results"), tmp.path().join("data"));
    let out = ablate(&results, &data).output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let dir = results.join("stitching/smoke");
    assert_eq!(records(&dir).len(), 48, "one record per (cell, seed)");
    let md = std::fs::read_to_string(dir.join("report.md")).unwrap();
    assert!(md.contains("missing cells: 0 of 48"), "{md}");
    for method in ["CQL", "DT", "QDT", "QT", "IQL †", "TD3+BC †"] {
        assert!(md.contains(method));
    }
    assert!(
        md.contains("(paper 172.0)"),
        "the paper's numbers sit beside ours"
    );
    let csv = std::fs::read_to_string(dir.join("report.csv")).unwrap();
    assert_eq!(csv.lines().count(), 49);
    assert!(csv
        .lines()
        .skip(1)
        .all(|l| l.split(',').nth(5).is_some_and(|v| !v.is_empty())));
    let svg = std::fs::read_to_string(dir.join("report.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("<rect") && svg.contains("maze2d"));
    // A record carries what the run was: its config, dataset checksum, revision and curve.
    let record: serde_json::Value =
        serde_json::from_slice(&records(&dir)["medium--QT-s0.json"]).unwrap();
    assert_eq!(record["method"], "qt");
    assert_eq!(record["dataset_sha256"].as_str().unwrap().len(), 64);
    assert!(record["train_result"]["summary"]["evaluations"].is_array());
    // … and the code that made it: this build's revision and training code, also as `train`
    // recorded them.
    assert_eq!(
        record["git_revision"],
        qtbench::provenance::revision_label()
    );
    assert_eq!(record["training_code"], qtbench::provenance::TRAINING_CODE);
    assert_eq!(
        record["train_result"]["code"]["training_code_sha256"],
        qtbench::provenance::TRAINING_CODE
    );

    // Running again finds everything finished and only rewrites the report (and, asked, the
    // table's recording).
    let before = records(&dir);
    let rrd = tmp.path().join("stitching.rrd");
    let again = ablate(&results, &data)
        .arg("--record")
        .arg(&rrd)
        .output()
        .unwrap();
    assert!(again.status.success(), "{}", stderr(&again));
    assert!(stderr(&again).contains("0 to do"), "{}", stderr(&again));
    // What each maze run's last evaluation did, in moves from the goal.
    assert!(
        stderr(&again).contains("stitching/medium/QT/s0: last evaluation's 2 episodes start"),
        "{}",
        stderr(&again)
    );
    assert_eq!(records(&dir), before);
    // Table 1's sparse-maze cells are these runs: `list` counts them as copies, not work.
    let list = Command::new(env!("CARGO_BIN_EXE_ablate"))
        .args(["list", "main", "--preset", "smoke", "--results"])
        .arg(&results)
        .output()
        .unwrap();
    assert!(list.status.success(), "{}", stderr(&list));
    let listing = String::from_utf8_lossy(&list.stdout);
    assert!(
        listing.contains("84 runs at this preset (0 finished, 18 to copy"),
        "3 mazes × CQL, IQL, TD3+BC, DT, QDT, QT are the stitching table's: {listing}"
    );
    assert!(listing.contains("for the 66 runs left"), "{listing}");
    let list = Command::new(env!("CARGO_BIN_EXE_ablate"))
        .args(["list", "stitching", "--preset", "smoke", "--results"])
        .arg(&results)
        .output()
        .unwrap();
    let listing = String::from_utf8_lossy(&list.stdout);
    assert!(
        listing.contains("; 0.0 h for the 0 runs left"),
        "a finished table has nothing left, not minus nothing: {listing}"
    );
    #[cfg(feature = "rerun")]
    {
        let entities = recorded_entities(&rrd);
        for path in [
            "/stitching/medium/maze/walls",
            "/stitching/medium/QT/s0/eval/normalized_score",
            "/stitching/medium/QT/s0/train/bc_loss",
            "/stitching/medium/CQL/s0/train/cql_qf1_diff",
            "/stitching/medium/QT/s0/last_eval/paths",
            // The row's data, and CQL's paths kept from its stage.
            "/stitching/medium/data",
            "/stitching/medium/CQL/s0/last_eval/paths",
        ] {
            assert!(entities.contains(path), "{path} missing from {entities:?}");
        }
    }

    // A record made with settings its cell no longer has (here: fewer steps) is out of date:
    // the rerun moves it to superseded/ and runs that cell again, and only that one.
    // (Sealed again, as a record made at those settings would be: an edit alone reads as damage.)
    let stale = dir.join("umaze--DT-s0.json");
    let mut record =
        qtbench::ablate::report::RunRecord::parse(&std::fs::read(&stale).unwrap(), &stale).unwrap();
    record.preset.steps = 10;
    std::fs::write(&stale, serde_json::to_vec(&record.sealed()).unwrap()).unwrap();
    let report = Command::new(env!("CARGO_BIN_EXE_ablate"))
        .args(["report", "stitching", "--preset", "smoke", "--results"])
        .arg(&results)
        .output()
        .unwrap();
    assert!(report.status.success(), "{}", stderr(&report));
    assert!(
        stderr(&report).contains("1 of 48 records"),
        "the report leaves the stale record out: {}",
        stderr(&report)
    );
    let rerun = ablate(&results, &data).output().unwrap();
    assert!(rerun.status.success(), "{}", stderr(&rerun));
    assert!(stderr(&rerun).contains("1 to do"), "{}", stderr(&rerun));
    let superseded = records(&dir.join("superseded"));
    assert_eq!(superseded.len(), 1, "{superseded:?}");
    assert!(superseded.keys().all(|k| k.starts_with("umaze--DT-s0@")));
    let redone: serde_json::Value =
        serde_json::from_slice(&records(&dir)["umaze--DT-s0.json"]).unwrap();
    assert_eq!(redone["preset"]["steps"], 20);
    for (name, bytes) in &before {
        if name != "umaze--DT-s0.json" {
            assert_eq!(&records(&dir)[name], bytes, "{name} was redone");
        }
    }

    // An overridden preset keeps its runs apart from the named preset's.
    let other = ablate(&results, &data)
        .args(["--set", "steps=30", "--shard", "1/48"])
        .output()
        .unwrap();
    assert!(other.status.success(), "{}", stderr(&other));
    assert!(stderr(&other).contains("1 to do"), "{}", stderr(&other));
    assert_eq!(records(&results.join("stitching/smoke+steps=30")).len(), 1);
    assert_eq!(records(&dir).len(), 48);
}

#[test]
fn a_table_killed_mid_way_completes_on_a_rerun_without_redoing_finished_runs() {
    let tmp = tempfile::tempdir().unwrap();
    let (results, data) = (tmp.path().join("results"), tmp.path().join("data"));
    let dir = results.join("stitching/smoke");
    // Its own process group, so the kill takes the `train` it is running too.
    let mut child = ablate(&results, &data)
        .process_group(0)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while records(&dir).len() < 6 {
        assert!(start.elapsed() < Duration::from_secs(300), "no progress");
        std::thread::sleep(Duration::from_millis(100));
    }
    let status = Command::new("kill")
        .args(["-KILL", "--", &format!("-{}", child.id())])
        .status()
        .unwrap();
    assert!(status.success());
    child.wait().unwrap();
    let finished = records(&dir);
    assert!(finished.len() < 48, "killed before the end");
    // Every record on disk is whole.
    for bytes in finished.values() {
        serde_json::from_slice::<serde_json::Value>(bytes).unwrap();
    }

    let out = ablate(&results, &data).output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stderr(&out);
    assert!(
        text.contains(&format!("{} to do", 48 - finished.len())),
        "{text}"
    );
    let all = records(&dir);
    assert_eq!(all.len(), 48);
    for (name, bytes) in &finished {
        assert_eq!(&all[name], bytes, "{name} was redone");
    }
}

#[test]
fn the_help_and_an_unknown_table_error_name_every_table() {
    let help = Command::new(env!("CARGO_BIN_EXE_ablate"))
        .arg("--help")
        .output()
        .unwrap();
    assert!(help.status.success(), "{}", stderr(&help));
    let help = String::from_utf8_lossy(&help.stdout);
    let unknown = Command::new(env!("CARGO_BIN_EXE_ablate"))
        .arg("no-such-table")
        .output()
        .unwrap();
    assert!(!unknown.status.success());
    let unknown = stderr(&unknown);
    for name in qtbench::ablate::tables::TABLE_NAMES {
        assert!(
            help.contains(name),
            "--help does not name `{name}`:\n{help}"
        );
        assert!(
            unknown.contains(name),
            "the error does not name `{name}`:\n{unknown}"
        );
    }
}

/// `ablate list | head -0`: the reader is gone before `list` writes, and `list` ends
/// quietly, not in a panic.
#[test]
fn a_listing_whose_reader_is_gone_ends_quietly() {
    let results = tempfile::tempdir().unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_ablate"))
        .args(["list", "--preset", "smoke", "--results"])
        .arg(results.path())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Closed while the child is still starting: its first line already meets a closed pipe.
    drop(child.stdout.take());
    let done = child.wait_with_output().unwrap();
    assert!(done.status.success(), "{}", stderr(&done));
    assert!(!stderr(&done).contains("panicked"), "{}", stderr(&done));
}

/// Every table's records and reports are committed: `.gitignore` keeps each table's results
/// directory out of its `/results/*` rule.
#[test]
fn every_tables_results_are_tracked() {
    let ignore =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/.gitignore")).unwrap();
    for name in qtbench::ablate::tables::TABLE_NAMES {
        assert!(
            ignore.lines().any(|l| l == format!("!/results/{name}/")),
            ".gitignore ignores results/{name}/"
        );
    }
}

#[test]
fn reproduce_sh_runs_every_table() {
    let script =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/reproduce.sh"))
            .unwrap();
    let list = script
        .lines()
        .find_map(|l| l.trim().strip_prefix("for table in "))
        .and_then(|l| l.strip_suffix("; do"))
        .expect("reproduce.sh has a `for table in …; do` line");
    let listed: Vec<&str> = list.split_whitespace().collect();
    assert_eq!(
        listed,
        qtbench::ablate::tables::TABLE_NAMES,
        "reproduce.sh must run every table, in `ablate list` order"
    );
}

/// A tuning script's `--list` (`experiments/tuning-*.sh`): every run is named as `ablate curves`
/// groups it (`<dataset>-<variant>-s<seed>`, the variant saying what its flags do), trains on a
/// dataset `collect` knows, and uses a tuning seed (100 and up), never one the reported tables
/// use. Returns the run names.
fn tuning_runs(script: &str) -> std::collections::BTreeSet<String> {
    let out = Command::new("bash")
        .arg(format!(
            "{}/experiments/{script}",
            env!("CARGO_MANIFEST_DIR")
        ))
        .arg("--list")
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let known = qtbench_datasets::dataset_ids();
    let listing = String::from_utf8(out.stdout).unwrap();
    let mut names = std::collections::BTreeSet::new();
    for line in listing.lines() {
        let words: Vec<&str> = line.split_whitespace().collect();
        let (name, dataset, flags) = (words[0], words[1], &words[2..]);
        let flag = |f: &str| flags.iter().position(|w| *w == f).map(|i| flags[i + 1]);
        assert!(names.insert(name.to_string()), "{name} is listed twice");
        assert!(
            known.iter().any(|k| k == dataset),
            "{dataset} is no dataset id"
        );
        let seed: u64 = flag("--seed")
            .expect("every run names its seed")
            .parse()
            .unwrap();
        assert!(seed >= 100, "{name}: seed {seed} is not a tuning seed");
        let variant = name
            .strip_prefix(&format!("{dataset}-"))
            .and_then(|v| v.strip_suffix(&format!("-s{seed}")))
            .unwrap_or_else(|| panic!("{name} is not <{dataset}>-<variant>-s{seed}"));
        let method = flag("--method").expect("every run names its method");
        assert!(
            variant.starts_with(method),
            "{name} trains --method {method}"
        );
        let named_eta = variant.split('-').find_map(|part| part.strip_prefix("eta"));
        assert_eq!(
            named_eta,
            flag("--eta"),
            "{name}: its name and its --eta disagree"
        );
        assert_eq!(
            variant.contains("configA"),
            flags.contains(&"hidden=128"),
            "{name}: its name and its network disagree"
        );
    }
    names
}

#[test]
fn tuning_batch_sh_pairs_every_run_and_uses_only_tuning_seeds() {
    let runs = tuning_runs("tuning-batch.sh");
    assert_eq!(
        runs.len(),
        60,
        "5 datasets × 2 methods × 2 batches × 3 seeds"
    );
    // The rule pairs each batch-256 run with the batch-64 run of its dataset and seed.
    for name in runs.iter().filter(|n| n.contains("-b256-")) {
        assert!(
            runs.contains(&name.replace("-b256-", "-b64-")),
            "{name} has no partner"
        );
    }
}

/// `experiments/diagnose-td3bc-alpha.sh` runs the quick tables' TD3+BC cell with and without its
/// Q term on the six dense body datasets, each α 2.5 run beside the α 0 run of its dataset
/// and seed.
#[test]
fn diagnose_td3bc_alpha_sh_pairs_every_run_and_uses_only_tuning_seeds() {
    let runs = tuning_runs("diagnose-td3bc-alpha.sh");
    assert_eq!(runs.len(), 36, "6 datasets × 2 weights × 3 seeds");
    for name in runs.iter().filter(|n| n.contains("-a2.5-")) {
        assert!(
            runs.contains(&name.replace("-a2.5-", "-a0-")),
            "{name} has no partner"
        );
    }
}

#[test]
fn tuning_curves_sh_names_its_runs_and_uses_only_tuning_seeds() {
    assert_eq!(
        tuning_runs("tuning-curves.sh").len(),
        40,
        "the script's header and README say 40 runs"
    );
}

/// `experiments/tuning-quick-eta.sh` runs the quick preset's dense medium-replay cells as `ablate`
/// does (3000 steps, evaluated every 1500, 10 episodes, QT's critic 3×256): the paper's η,
/// η 0.1 and DT on both bodies and three tuning seeds.
#[test]
fn tuning_quick_eta_sh_runs_the_quick_cells_on_tuning_seeds() {
    let names = tuning_runs("tuning-quick-eta.sh");
    assert_eq!(names.len(), 18);
    for body in ["hopper", "walker2d"] {
        for variant in ["qt", "qt-eta0.1", "dt"] {
            for seed in 100..=102 {
                let name = format!("{body}-like-medium-replay-v0-{variant}-s{seed}");
                assert!(names.contains(&name), "{name} is missing");
            }
        }
    }
    let preset = qtbench::ablate::presets::preset("quick").unwrap();
    let listing = Command::new("bash")
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/experiments/tuning-quick-eta.sh"
        ))
        .arg("--list")
        .output()
        .unwrap()
        .stdout;
    let expected = format!(
        "--steps {} --eval-every {} --eval-episodes {}",
        preset.steps, preset.eval_every, preset.locomotion_episodes
    );
    for line in String::from_utf8(listing).unwrap().lines() {
        assert!(line.contains(&expected), "{line} is not the quick budget");
        // The preset's flags for that cell, η aside (η is what the script varies).
        let sparse = qtbench::ablate::table("sparse-reward").unwrap();
        let column = if line.contains("--method qt") {
            "QT"
        } else {
            "DT"
        };
        let cell = sparse.cell("hopper-medium-replay dense", column).unwrap();
        let flags = preset.train_flags(cell);
        for pair in flags.chunks(2).filter(|pair| pair[0] == "--set") {
            let pair = pair.join(" ");
            assert!(line.contains(&pair), "{line} lacks {pair}");
        }
    }
}

/// The runs each process's stderr says it trained ("trained <stem>: …").
fn trained(text: &str) -> Vec<String> {
    text.lines()
        .filter_map(|l| l.strip_prefix("trained "))
        .map(|l| l.split(':').next().unwrap().to_string())
        .collect()
}

/// What a record says a run learnt: every evaluation of its curve, last and best.
fn outcome(bytes: &[u8]) -> serde_json::Value {
    let record: serde_json::Value = serde_json::from_slice(bytes).unwrap();
    let summary = &record["train_result"]["summary"];
    serde_json::json!([summary["evaluations"], record["last"], record["best"]])
}

#[test]
fn two_processes_on_one_table_train_each_run_once_and_survive_either_dying() {
    // Two processes started together on empty directories: one collects each dataset while
    // the other waits for it, each run is trained by exactly one of them, and both exit 0.
    let tmp = tempfile::tempdir().unwrap();
    let (results, data) = (tmp.path().join("results"), tmp.path().join("data"));
    let dir = results.join("stitching/smoke");
    let first = ablate(&results, &data).spawn_piped();
    let second = ablate(&results, &data).output().unwrap();
    let first = first.wait_with_output().unwrap();
    for out in [&first, &second] {
        assert!(out.status.success(), "{}", stderr(out));
    }
    let mut runs = trained(&stderr(&first));
    runs.extend(trained(&stderr(&second)));
    let total = runs.len();
    runs.sort();
    runs.dedup();
    assert_eq!(total, 48, "every run trained exactly once: {runs:?}");
    assert_eq!(runs.len(), 48);
    let reference = records(&dir);
    assert_eq!(reference.len(), 48, "one record per (cell, seed)");

    // One of two killed with SIGKILL mid-table (its `train` too): the survivor takes over the
    // runs it held, resumes them from their checkpoints, and the table is what one
    // uninterrupted process makes.
    let tmp = tempfile::tempdir().unwrap();
    let (results, other_data) = (tmp.path().join("results"), tmp.path().join("data"));
    let dir = results.join("stitching/smoke");
    let mut doomed = ablate(&results, &other_data)
        .process_group(0)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while records(&dir).len() < 4 {
        assert!(start.elapsed() < Duration::from_secs(300), "no progress");
        std::thread::sleep(Duration::from_millis(50));
    }
    let survivor = ablate(&results, &other_data).spawn_piped();
    std::thread::sleep(Duration::from_millis(1500));
    let status = Command::new("kill")
        .args(["-KILL", "--", &format!("-{}", doomed.id())])
        .status()
        .unwrap();
    assert!(status.success());
    doomed.wait().unwrap();
    let survivor = survivor.wait_with_output().unwrap();
    assert!(survivor.status.success(), "{}", stderr(&survivor));
    let all = records(&dir);
    assert_eq!(all.len(), 48);
    for (name, bytes) in &all {
        assert_eq!(
            outcome(bytes),
            outcome(&reference[name]),
            "{name} differs from the uninterrupted table's"
        );
    }
}

/// `spawn` with stdout and stderr captured, for `wait_with_output`.
trait SpawnPiped {
    fn spawn_piped(&mut self) -> std::process::Child;
}

impl SpawnPiped for Command {
    fn spawn_piped(&mut self) -> std::process::Child {
        self.stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap()
    }
}

/// `scripts/slurm-ablate.sh` hands ablate its task's shard, the task's CPUs as `--jobs` (unless
/// the options give one) and every option after the preset.
#[test]
fn the_generic_slurm_script_passes_its_options_to_ablate() {
    let tmp = tempfile::tempdir().unwrap();
    let stub = tmp.path().join("ablate");
    std::fs::write(&stub, "#!/bin/sh\nprintf '%s\\n' \"$@\" > \"$ARGS_OUT\"\n").unwrap();
    std::fs::set_permissions(&stub, std::os::unix::fs::PermissionsExt::from_mode(0o755)).unwrap();
    let run = |extra: &[&str]| {
        let out = tmp.path().join("args");
        let status = Command::new("bash")
            .arg(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/scripts/slurm-ablate.sh"
            ))
            .args(["stitching", "smoke"])
            .args(extra)
            .env("QTBENCH_ABLATE", &stub)
            .env("ARGS_OUT", &out)
            .env("SLURM_ARRAY_TASK_COUNT", "4")
            .env("SLURM_ARRAY_TASK_ID", "13")
            .env("SLURM_ARRAY_TASK_MIN", "11")
            .env("SLURM_CPUS_PER_TASK", "2")
            .status()
            .unwrap();
        assert!(status.success());
        std::fs::read_to_string(out)
            .unwrap()
            .lines()
            .map(str::to_string)
            .collect::<Vec<_>>()
    };
    let options = ["--set", "steps=30", "--results", "/r", "--data", "/d"];
    let mut expected = vec![
        "stitching",
        "--preset",
        "smoke",
        "--shard",
        "3/4",
        "--jobs",
        "2",
    ];
    expected.extend(options);
    assert_eq!(run(&options), expected);
    // A `--jobs` of the user's own replaces the task's CPUs.
    let args = run(&["--jobs", "1"]);
    assert_eq!(
        args.iter().filter(|a| *a == "--jobs").count(),
        1,
        "{args:?}"
    );
    assert_eq!(args[args.len() - 1], "1");
}

/// `ablate slurm` prints an array script of the size and time asked for (or, with neither
/// and no finished run to time, says to give them), which bash reads, and whose tasks,
/// run one after another as the scheduler would run them, fill the table.
#[test]
fn ablate_slurm_prints_an_array_script_whose_tasks_fill_the_table() {
    let tmp = tempfile::tempdir().unwrap();
    let (results, data) = (tmp.path().join("results"), tmp.path().join("data"));
    let slurm = |extra: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_ablate"))
            .args([
                "slurm",
                "stitching",
                "--preset",
                "smoke",
                "--cpus-per-task",
                "1",
            ])
            .args(extra)
            .arg("--results")
            .arg(&results)
            .arg("--data")
            .arg(&data)
            .env("QTBENCH_ALLOW_DIRTY", "1")
            .output()
            .unwrap()
    };
    let unsized_ = slurm(&[]);
    assert!(!unsized_.status.success());
    assert!(
        stderr(&unsized_).contains("--shards and --time"),
        "{}",
        stderr(&unsized_)
    );
    let out = slurm(&["--shards", "3", "--time", "10", "--set", "steps=30"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let script = String::from_utf8(out.stdout).unwrap();
    for line in [
        "#SBATCH --array=1-3",
        "#SBATCH --time=0-00:10:00",
        "#SBATCH --cpus-per-task=1",
        "#SBATCH --requeue",
        "count=${SLURM_ARRAY_TASK_COUNT:-3}",
        "--shard \"$index/$count\" --jobs 1",
        "--set 'steps=30'",
        &format!("--results '{}'", results.display()),
        &format!("--data '{}'", data.display()),
        "scontrol requeue",
    ] {
        assert!(script.contains(line), "no `{line}` in\n{script}");
    }
    let path = tmp.path().join("array.sbatch");
    std::fs::write(&path, &script).unwrap();
    assert!(Command::new("bash")
        .arg("-n")
        .arg(&path)
        .status()
        .unwrap()
        .success());
    for task in 1..=3 {
        let out = Command::new("bash")
            .arg(&path)
            .env("SLURM_ARRAY_TASK_ID", task.to_string())
            .env("SLURM_ARRAY_TASK_MIN", "1")
            .env("SLURM_JOB_ID", "1")
            .env("QTBENCH_ALLOW_DIRTY", "1")
            .output()
            .unwrap();
        assert!(out.status.success(), "task {task}: {}", stderr(&out));
        assert!(
            stderr(&out).contains("16 in this shard"),
            "{}",
            stderr(&out)
        );
    }
    assert_eq!(records(&results.join("stitching/smoke+steps=30")).len(), 48);
    // Once runs have finished, the cost model sizes the array itself.
    let sized = slurm(&["--set", "steps=30"]);
    assert!(sized.status.success(), "{}", stderr(&sized));
    assert!(String::from_utf8(sized.stdout)
        .unwrap()
        .contains("#SBATCH --array=1-1"));
}
