//! End-to-end learning checks: collect a small maze2d dataset, train on it with the `train`
//! binary, and require a normalised score well above a random policy's (0 by definition).
//!
//! The dataset is the dense-reward umaze and η is 1, not the paper's 5: the guard is that the
//! whole pipeline learns at a test's budget (100k transitions, 1500 small-preset steps), and
//! these are settings where it does. Both were chosen on evaluation returns, so this test only
//! guards learning and reports nothing. On D4RL's fly-through behaviour data the sparse umaze
//! does not learn at this budget (seed 0: QT −11.4, DT 0.2; see the tuning curves), while the dense one
//! does (QT 27.9 ± 2.0 with the official LR schedule; 20.9 ± 3.2 with the earlier cosine to 0).

use std::path::Path;
use std::process::{Command, Output};

fn train(data: &Path, out: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_train"))
        .args(["--method", "qt", "--steps", "1500", "--eval-every", "750"])
        .args(["--seed", "0", "--eta", "1"])
        .arg("--dataset")
        .arg(data)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

/// The dense umaze of the tests: 100k transitions, seed 1.
fn collect_dense_umaze(data: &Path) {
    let run = Command::new(env!("CARGO_BIN_EXE_collect"))
        .args([
            "maze2d-umaze-dense-v1",
            "--steps",
            "100000",
            "--seed",
            "1",
            "--out",
        ])
        .arg(data)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", stderr(&run));
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn result_of(out: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(out.join("result.json")).unwrap()).unwrap()
}

#[test]
fn qt_learns_umaze_from_a_small_dataset() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("umaze");
    collect_dense_umaze(&data);

    let out = tmp.path().join("run");
    let run = train(&data, &out);
    assert!(run.status.success(), "{}", stderr(&run));

    let result = result_of(&out);
    let summary = &result["summary"];
    let last = summary["last"][1]["mean_normalized"].as_f64().unwrap();
    let last_stderr = summary["last"][1]["stderr_normalized"].as_f64().unwrap();
    let best = summary["best"][1]["mean_normalized"].as_f64().unwrap();
    eprintln!("QT umaze-dense: last {last:.1} ± {last_stderr:.1}, best {best:.1}");
    assert!(best >= last);
    assert!(
        last > 10.0 && last > 2.0 * last_stderr,
        "QT's last normalised score {last} ± {last_stderr} is not clearly above random (0)"
    );

    // The behaviour-cloning loss falls over training.
    let log = std::fs::read_to_string(out.join("log.jsonl")).unwrap();
    let bc: Vec<f64> = log
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter(|v| v["kind"] == "train")
        .map(|v| v["metrics"]["bc_loss"].as_f64().unwrap())
        .collect();
    assert!(bc.len() >= 100);
    let head: f64 = bc[..10].iter().sum::<f64>() / 10.0;
    let tail: f64 = bc[bc.len() - 10..].iter().sum::<f64>() / 10.0;
    assert!(tail < 0.7 * head, "bc loss {head} -> {tail}");

    // Running again resumes from the finished checkpoint and trains no further.
    let again = train(&data, &out);
    assert!(again.status.success(), "{}", stderr(&again));
    assert!(stderr(&again).contains("resuming"), "{}", stderr(&again));
}

fn train_baseline(method: &str, data: &Path, cache: &Path, out: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_train"))
        .args(["--method", method, "--steps", "1500", "--eval-every", "750"])
        .args(["--seed", "0", "--dataset"])
        .arg(data)
        .arg("--cache-dir")
        .arg(cache)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

/// CQL and QDT through `train`, on the same data as the QT test. CQL's 1500 steps were chosen
/// on evaluation returns (at 3000 it falls to −23.9: its conservative Q is still drifting
/// down at CORL's learning rates), so this only guards that it learns at all.
/// QDT's DT does not beat random at this budget (neither does plain DT: −8.5), so for it the
/// test checks the pipeline: the shared CQL stage, relabelled returns that never lower the
/// true ones, and the result's fields.
#[test]
fn cql_learns_umaze_and_qdt_reuses_its_cql_stage() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("umaze");
    collect_dense_umaze(&data);
    let cache = tmp.path().join("cache");

    let cql_out = tmp.path().join("cql");
    let run = train_baseline("cql", &data, &cache, &cql_out);
    assert!(run.status.success(), "{}", stderr(&run));
    let result = result_of(&cql_out);
    let last = &result["summary"]["last"][1];
    let (score, se) = (
        last["mean_normalized"].as_f64().unwrap(),
        last["stderr_normalized"].as_f64().unwrap(),
    );
    eprintln!("CQL umaze-dense: last {score:.1} ± {se:.1}");
    assert!(
        score > 10.0 && score > 2.0 * se,
        "CQL's last normalised score {score} ± {se} is not clearly above random (0)"
    );
    assert_eq!(result["summary"]["method"], "cql");
    assert_eq!(
        result["config"]["lagrange"], true,
        "maze2d uses CORL's Lagrange CQL"
    );
    // CORL's diagnostics every 10 steps, and the critic probe after every evaluation.
    let log = std::fs::read_to_string(cql_out.join("log.jsonl")).unwrap();
    let lines: Vec<serde_json::Value> = log
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let train = lines.iter().find(|l| l["kind"] == "train").unwrap();
    for field in [
        "cql_q1_current_actions",
        "cql_q1_next_actions",
        "cql_q1_rand",
        "alpha_prime",
        "cql_qf1_diff",
    ] {
        assert!(train["metrics"][field].is_f64(), "{field}: {train}");
    }
    let probes: Vec<&serde_json::Value> = lines.iter().filter(|l| l["kind"] == "critic").collect();
    assert_eq!(probes.len(), 2, "one probe per evaluation");
    assert!(probes[1]["report"]["q_policy"].is_f64(), "{}", probes[1]);
    assert!(stderr(&run).contains("Q at data"), "{}", stderr(&run));

    let qdt_out = tmp.path().join("qdt");
    let run = train_baseline("qdt", &data, &cache, &qdt_out);
    assert!(run.status.success(), "{}", stderr(&run));
    assert!(stderr(&run).contains("CQL: reusing"), "{}", stderr(&run));
    let result = result_of(&qdt_out);
    assert_eq!(result["summary"]["method"], "qdt");
    assert_eq!(result["config"]["method"], "dt");
    let stage = Path::new(result["cql_stage"]["dir"].as_str().unwrap()).to_path_buf();
    assert!(stage.starts_with(&cache));
    // The relabelled returns-to-go are at least the true ones, transition by transition.
    let bytes =
        std::fs::read(stage.join("relabelled_rtg-mean-twin-q-10-policy-samples.f32le")).unwrap();
    let relabelled: Vec<f32> = bytes
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    let dataset = qtbench_datasets::load(&data).unwrap();
    assert_eq!(relabelled.len(), dataset.transitions.len());
    for range in dataset.trajectories() {
        let mut true_rtg = 0.0f32;
        for t in range.rev() {
            true_rtg += dataset.transitions.rewards[t];
            assert!(relabelled[t] >= true_rtg - 1e-3 * (1.0 + true_rtg.abs()));
        }
    }
    let fraction = result["cql_stage"]["raised_fraction"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&fraction), "{fraction}");
    let qdt = result["summary"]["last"][1]["mean_normalized"]
        .as_f64()
        .unwrap();
    eprintln!("QDT umaze-dense: last {qdt:.1}");
    assert!(qdt.is_finite());
}

/// Every configuration field is checked once, whichever flag set it: `--eta -1` and
/// `--set eta=-1` are the same error, and so is a CQL field through `--set`.
#[test]
fn an_out_of_range_field_is_refused_whether_a_flag_or_an_override_sets_it() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("umaze");
    let run = Command::new(env!("CARGO_BIN_EXE_collect"))
        .args(["maze2d-umaze-v1", "--steps", "3000", "--seed", "1", "--out"])
        .arg(&data)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", stderr(&run));
    let refused = |extra: &[&str], expected: &str| {
        let out = tmp.path().join("out");
        let run = Command::new(env!("CARGO_BIN_EXE_train"))
            .args(["--steps", "5", "--dataset"])
            .arg(&data)
            .arg("--out")
            .arg(&out)
            .args(extra)
            .output()
            .unwrap();
        assert!(!run.status.success(), "{extra:?} was accepted");
        let text = stderr(&run);
        assert!(text.contains(expected), "{extra:?}: {text}");
        assert!(
            !out.join("log.jsonl").exists(),
            "{extra:?} trained before refusing"
        );
    };
    let eta = "eta must be a finite non-negative number, got -1";
    refused(&["--eta=-1"], eta);
    refused(&["--set", "eta=-1"], eta);
    refused(
        &["--set", "dropout=1.5"],
        "dropout must be in [0, 1), got 1.5",
    );
    refused(
        &["--micro-batches", "0"],
        "micro_batches must be between 1 and the batch size",
    );
    refused(
        &["--method", "cql", "--set", "policy_lr=-0.1"],
        "policy_lr must be a finite positive number, got -0.1",
    );
    refused(
        &["--method", "dt", "--cql-steps", "10"],
        "--cql-steps sets QDT's CQL stage",
    );
}

#[test]
fn a_device_this_build_lacks_is_refused_with_the_feature_to_enable() {
    let dir = tempfile::tempdir().unwrap();
    let run = |device: &str| {
        Command::new(env!("CARGO_BIN_EXE_train"))
            .args(["--dataset", "does-not-matter", "--device", device])
            .arg("--out")
            .arg(dir.path())
            .output()
            .unwrap()
    };
    #[cfg(not(feature = "cuda"))]
    {
        let o = run("cuda:1");
        assert!(!o.status.success());
        assert!(stderr(&o).contains("`cuda` feature"), "{}", stderr(&o));
    }
    let o = run("tpu");
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("unknown device `tpu`"),
        "{}",
        stderr(&o)
    );
    // The device is checked before the dataset is read.
    let o = run("cpu");
    assert!(stderr(&o).contains("loading dataset"), "{}", stderr(&o));
}

/// What a Markovian method's end-to-end run left: its `result.json`, its log's lines, the
/// first invocation's stderr, and the dense umaze it trained on (under `tmp`).
struct MarkovianRun {
    result: serde_json::Value,
    lines: Vec<serde_json::Value>,
    stderr: String,
    data: std::path::PathBuf,
    _tmp: tempfile::TempDir,
}

/// Trains `method` through `train` on the QT test's dense umaze at CORL's batch (256) on the
/// small preset's 2×64 networks, 20k steps evaluated every 10k, and checks what every such
/// method owes: a last score clearly above the random policy (10 and two standard errors, over
/// 50 episodes: over 10, TD3+BC's 34.6 ± 17.8 on a CPU whose products round differently fell
/// short of two standard errors; 22.7 ± 6.7 over 50),
/// its log's training lines carrying `fields`, one critic probe per evaluation, and a second
/// invocation resuming the finished run instead of training.
fn markovian_learns_dense_umaze_and_resumes(method: &str, fields: &[&str]) -> MarkovianRun {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("umaze");
    collect_dense_umaze(&data);
    let out = tmp.path().join(method);
    let train_it = || {
        Command::new(env!("CARGO_BIN_EXE_train"))
            .args([
                "--method",
                method,
                "--steps",
                "20000",
                "--eval-every",
                "10000",
                "--eval-episodes",
                "50",
            ])
            .args(["--batch-size", "256", "--seed", "0", "--dataset"])
            .arg(&data)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap()
    };
    let run = train_it();
    assert!(run.status.success(), "{}", stderr(&run));
    let result = result_of(&out);
    let last = &result["summary"]["last"][1];
    let (score, se) = (
        last["mean_normalized"].as_f64().unwrap(),
        last["stderr_normalized"].as_f64().unwrap(),
    );
    eprintln!("{method} umaze-dense: last {score:.1} ± {se:.1}");
    assert!(
        score > 10.0 && score > 2.0 * se,
        "{method}'s last normalised score {score} ± {se} is not clearly above random (0)"
    );
    assert_eq!(result["summary"]["method"], method);
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(out.join("log.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let train = lines.iter().find(|l| l["kind"] == "train").unwrap();
    for field in fields {
        assert!(train["metrics"][field].is_f64(), "{field}: {train}");
    }
    let probes = lines.iter().filter(|l| l["kind"] == "critic").count();
    assert_eq!(probes, 2, "one probe per evaluation");

    let again = train_it();
    assert!(again.status.success(), "{}", stderr(&again));
    assert!(stderr(&again).contains("resuming"), "{}", stderr(&again));
    MarkovianRun {
        result,
        lines,
        stderr: stderr(&run),
        data,
        _tmp: tmp,
    }
}

/// TD3+BC at CORL's settings: it learns the dense umaze in 20k steps (a TD3+BC step of this
/// size costs about a millisecond) and logs its critic as CQL does. The budget and batch were
/// chosen on evaluation returns (seed 0: 41.9 ± 15.0 at 20k; at batch 64, −2.0 at 20k and 8.2
/// at 30k: its Q is nearly flat in the action until the critic has learnt, so the policy is
/// mostly behaviour cloning), so this only guards that it learns.
#[test]
fn td3bc_learns_umaze_and_resumes() {
    let run = markovian_learns_dense_umaze_and_resumes(
        "td3bc",
        &[
            "critic_loss",
            "actor_loss",
            "mean_q",
            "q_policy",
            "lambda",
            "bc_mse",
        ],
    );
    assert_eq!(run.result["config"]["alpha"], 2.5);
    assert!(run.stderr.contains("Q at data"), "{}", run.stderr);
    assert!(run.lines.iter().any(|l| l["kind"] == "eval"));
    // A transformer flag is refused by name.
    let refused = Command::new(env!("CARGO_BIN_EXE_train"))
        .args(["--method", "td3bc", "--eta", "1", "--dataset"])
        .arg(&run.data)
        .output()
        .unwrap();
    assert!(!refused.status.success());
    assert!(
        stderr(&refused).contains("--eta is a transformer setting; --method td3bc"),
        "{}",
        stderr(&refused)
    );
}

/// IQL at CORL's maze2d settings: it learns the dense umaze in 20k steps (seed 0: 26.2 ± 3.9,
/// chosen on evaluation returns, so this only guards that it learns) with the Gaussian actor
/// and logs CORL's fields.
#[test]
fn iql_learns_umaze_and_resumes() {
    let run = markovian_learns_dense_umaze_and_resumes(
        "iql",
        &[
            "value_loss",
            "q_loss",
            "actor_loss",
            "mean_v",
            "mean_advantage",
            "actor_lr",
        ],
    );
    assert_eq!(run.result["config"]["expectile"], 0.7);
    assert_eq!(
        run.result["config"]["deterministic"], false,
        "maze2d: the Gaussian actor"
    );
}

/// `--precision bf16` trains with bf16 products where the CPU has AVX512-BF16, says so in
/// result.json, and will not resume as f32; elsewhere it is refused before anything is written.
#[test]
fn bf16_runs_are_recorded_as_such_and_never_resumed_at_another_precision() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("umaze");
    collect_dense_umaze(&data);
    let out = tmp.path().join("run");
    let run = |precision: &str| {
        Command::new(env!("CARGO_BIN_EXE_train"))
            .args(["--method", "qt", "--steps", "4", "--eval-every", "4"])
            .args(["--eval-episodes", "1", "--precision", precision])
            .arg("--dataset")
            .arg(&data)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap()
    };
    let bf16 = run("bf16");
    if !qtbench_agent::bf16_gemm::available() {
        assert!(!bf16.status.success());
        assert!(stderr(&bf16).contains("AVX512-BF16"), "{}", stderr(&bf16));
        assert!(!out.join("result.json").exists());
        return;
    }
    assert!(bf16.status.success(), "{}", stderr(&bf16));
    let result = result_of(&out);
    assert_eq!(result["matmul_precision"], "bf16");
    assert_eq!(result["summary"]["matmul_precision"], "bf16");
    let f32_again = run("f32");
    assert!(!f32_again.status.success());
    let err = stderr(&f32_again);
    assert!(err.contains("was trained with --precision bf16"), "{err}");
    let unknown = run("fp8");
    assert!(!unknown.status.success());
    assert!(
        stderr(&unknown).contains("known: f32, bf16"),
        "{}",
        stderr(&unknown)
    );
}

/// `train --method METHOD` on `data` into `out`, small and short, with `extra` flags.
fn short_run(method: &str, data: &Path, out: &Path, steps: &str, extra: &[&str]) -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_train"));
    command
        .args(["--method", method, "--steps", steps, "--seed", "3"])
        .args(["--eval-episodes", "2"])
        .args(extra)
        .arg("--dataset")
        .arg(data)
        .arg("--out")
        .arg(out);
    command
}

fn log_lines(out: &Path, kind: &str) -> Vec<serde_json::Value> {
    std::fs::read_to_string(out.join("log.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter(|l| l["kind"] == kind)
        .collect()
}

/// The official schedule's evaluations sit beside the main ones without changing a step of
/// training: the same training log and main evaluations with and without them, for a
/// transformer and a one-step method; seven of them at ⌈30 i / 7⌉, each on its own episodes.
#[test]
fn the_paper_schedule_leaves_training_as_it_was() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("umaze");
    collect_dense_umaze(&data);
    for method in ["qt", "iql"] {
        let with = tmp.path().join(format!("{method}-with"));
        let without = tmp.path().join(format!("{method}-without"));
        let schedule = ["--paper-evals", "7", "--paper-eval-episodes", "2"];
        for (out, extra) in [(&with, &schedule[..]), (&without, &[][..])] {
            let mut flags = vec!["--eval-every", "15"];
            flags.extend(extra);
            let run = short_run(method, &data, out, "30", &flags)
                .output()
                .unwrap();
            assert!(run.status.success(), "{}", stderr(&run));
        }
        assert_eq!(log_lines(&with, "train"), log_lines(&without, "train"));
        assert_eq!(log_lines(&with, "eval"), log_lines(&without, "eval"));
        let (a, b) = (result_of(&with), result_of(&without));
        assert_eq!(a["summary"]["last"], b["summary"]["last"]);
        assert!(b["summary"].get("paper_evaluations").is_none());
        let paper = a["summary"]["paper_evaluations"].as_array().unwrap();
        let steps: Vec<u64> = paper.iter().map(|e| e[0].as_u64().unwrap()).collect();
        assert_eq!(steps, [5, 9, 13, 18, 22, 26, 30], "{method}");
        assert!(paper
            .iter()
            .all(|e| e[1]["returns"].as_array().unwrap().len() == 2));
        assert_eq!(log_lines(&with, "paper_eval").len(), 7);
        assert!(a["summary"]["paper_evaluation_seconds"].as_f64().unwrap() > 0.0);
    }
    // Out-of-range schedules are refused before anything trains.
    for bad in [
        &["--paper-evals", "0"][..],
        &["--paper-evals", "3", "--paper-eval-episodes", "0"],
    ] {
        let out = tmp.path().join("refused");
        let run = short_run("qt", &data, &out, "30", bad).output().unwrap();
        assert!(!run.status.success());
        assert!(
            stderr(&run).contains("must be positive"),
            "{}",
            stderr(&run)
        );
        assert!(!out.join("log.jsonl").exists());
    }
}

/// A run killed after a checkpoint and resumed has each of the official schedule's
/// evaluations once, and the same ones as a run never interrupted.
#[test]
fn a_resumed_run_evaluates_each_scheduled_step_once() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("umaze");
    collect_dense_umaze(&data);
    let flags = ["--eval-every", "40", "--paper-evals", "8"];
    let whole = tmp.path().join("whole");
    let run = short_run("qt", &data, &whole, "160", &flags)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", stderr(&run));

    let cut = tmp.path().join("cut");
    let mut child = short_run("qt", &data, &cut, "160", &flags)
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Killed once the first checkpoint's evaluation is logged (or at the end, on a fast CPU).
    let started = std::time::Instant::now();
    while child.try_wait().unwrap().is_none() {
        let logged = std::fs::read_to_string(cut.join("log.jsonl")).unwrap_or_default();
        if logged.contains(r#""kind":"eval""#) && cut.join("checkpoint").exists() {
            break;
        }
        assert!(
            started.elapsed().as_secs() < 300,
            "no checkpoint in 5 minutes"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let _ = child.kill();
    child.wait().unwrap();
    let resumed = short_run("qt", &data, &cut, "160", &flags)
        .output()
        .unwrap();
    assert!(resumed.status.success(), "{}", stderr(&resumed));
    let steps: Vec<u64> = log_lines(&cut, "paper_eval")
        .iter()
        .map(|l| l["step"].as_u64().unwrap())
        .collect();
    assert_eq!(steps, [20, 40, 60, 80, 100, 120, 140, 160]);
    let (a, b) = (result_of(&whole), result_of(&cut));
    assert_eq!(
        a["summary"]["paper_evaluations"],
        b["summary"]["paper_evaluations"]
    );
    assert_eq!(a["summary"]["last"], b["summary"]["last"]);
}

/// `--eval-env` judges D4RL-style data on the same maze's stitching tasks, with that
/// environment's reference scores; another maze or reward is refused before anything trains.
#[test]
fn a_run_is_judged_on_the_stitching_tasks_of_its_maze() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("umaze");
    collect_dense_umaze(&data);
    let out = tmp.path().join("tasks");
    let flags = [
        "--eval-every",
        "4",
        "--eval-env",
        "maze2d-umaze-stitch-dense-v0",
    ];
    let run = short_run("iql", &data, &out, "4", &flags).output().unwrap();
    assert!(run.status.success(), "{}", stderr(&run));
    let result = result_of(&out);
    assert_eq!(result["eval_env"], "maze2d-umaze-stitch-dense-v0");
    assert_eq!(result["summary"]["env_id"], "maze2d-umaze-stitch-dense-v0");
    for other in [
        "maze2d-large-stitch-dense-v0",
        "maze2d-umaze-stitch-v0",
        "hopper-like-v0",
    ] {
        let refused = tmp.path().join(other);
        let flags = ["--eval-env", other];
        let run = short_run("iql", &data, &refused, "4", &flags)
            .output()
            .unwrap();
        assert!(!run.status.success(), "{other}");
        assert!(stderr(&run).contains("--eval-env"), "{}", stderr(&run));
        assert!(!refused.join("log.jsonl").exists());
    }
}
