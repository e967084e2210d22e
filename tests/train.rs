//! End-to-end learning check: collect a small maze2d dataset, train QT on it with the `train`
//! binary, and require a normalised score well above a random policy's (0 by definition).
//!
//! η is 1 here, not the paper's 5 for umaze: with only 1500 steps of the small preset, η 5
//! lets an immature critic dominate the actor and the last evaluation swings widely (measured
//! on the 1M umaze dataset: 36 at step 1000, −17 at step 1500), while η 1 learned steadily
//! (25 → 39). Both choices were made on evaluation returns; this test only guards learning.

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

#[test]
fn qt_learns_umaze_from_a_small_dataset() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("umaze");
    let run = Command::new(env!("CARGO_BIN_EXE_collect"))
        .args([
            "maze2d-umaze-v1",
            "--steps",
            "100000",
            "--seed",
            "1",
            "--out",
        ])
        .arg(&data)
        .output()
        .unwrap();
    let stderr = |o: &Output| String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(run.status.success(), "{}", stderr(&run));

    let out = tmp.path().join("run");
    let run = train(&data, &out);
    assert!(run.status.success(), "{}", stderr(&run));

    let result: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("result.json")).unwrap()).unwrap();
    let summary = &result["summary"];
    let last = summary["last"][1]["mean_normalized"].as_f64().unwrap();
    let last_stderr = summary["last"][1]["stderr_normalized"].as_f64().unwrap();
    let best = summary["best"][1]["mean_normalized"].as_f64().unwrap();
    eprintln!("QT umaze: last {last:.1} ± {last_stderr:.1}, best {best:.1}");
    assert!(best >= last);
    assert!(
        last > 20.0 && last > 2.0 * last_stderr,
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
