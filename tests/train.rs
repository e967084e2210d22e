//! End-to-end learning check: collect a small maze2d dataset, train QT on it with the `train`
//! binary, and require a normalised score well above a random policy's (0 by definition).
//!
//! The dataset is the dense-reward umaze and η is 1, not the paper's 5: the guard is that the
//! whole pipeline learns at a test's budget (100k transitions, 1500 small-preset steps), and
//! these are settings where it does. Both were chosen on evaluation returns, so this test only
//! guards learning and reports nothing. On D4RL's fly-through behaviour data the sparse umaze
//! does not learn at this budget (seed 0: QT −11.4, DT 0.2; see issue 11), while the dense one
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

#[test]
fn qt_learns_umaze_from_a_small_dataset() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("umaze");
    let run = Command::new(env!("CARGO_BIN_EXE_collect"))
        .args([
            "maze2d-umaze-dense-v1",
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
