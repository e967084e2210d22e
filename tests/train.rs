//! End-to-end learning check: collect a small maze2d dataset, train QT on it with the `train`
//! binary, and require a normalised score well above a random policy's (0 by definition).

use std::process::Command;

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
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );

    let out = tmp.path().join("run");
    let run = Command::new(env!("CARGO_BIN_EXE_train"))
        .args([
            "--method",
            "qt",
            "--steps",
            "1500",
            "--eval-every",
            "750",
            "--seed",
            "0",
        ])
        .arg("--dataset")
        .arg(&data)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&run.stderr)
    );

    let result: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("result.json")).unwrap()).unwrap();
    let summary = &result["summary"];
    let last = summary["last"][1]["mean_normalized"].as_f64().unwrap();
    let best = summary["best"][1]["mean_normalized"].as_f64().unwrap();
    assert!(best >= last);
    assert!(
        last > 40.0,
        "QT's last normalised score {last} is not clearly above random (0)"
    );

    // The training log falls: behaviour-cloning loss at the end is below the start.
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

    // Running again resumes from the finished checkpoint and changes nothing.
    let again = Command::new(env!("CARGO_BIN_EXE_train"))
        .args([
            "--method",
            "qt",
            "--steps",
            "1500",
            "--eval-every",
            "750",
            "--seed",
            "0",
        ])
        .arg("--dataset")
        .arg(&data)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("resuming"));
}
