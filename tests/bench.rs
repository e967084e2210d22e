//! `bench train --anchors`: what the anchor harness is asked to run, through a stand-in Python
//! that records its arguments, so no PyTorch is needed.

use std::path::Path;
use std::process::{Command, Output};

/// A `python` that appends its arguments to `calls.txt` and prints an anchor's JSON line.
fn fake_python(dir: &Path) -> std::path::PathBuf {
    let python = dir.join("python");
    let calls = dir.join("calls.txt");
    std::fs::write(
        &python,
        format!(
            "#!/bin/sh\necho \"$@\" >> '{}'\necho '{{\"ms_per_step\": 12.5}}'\n",
            calls.display()
        ),
    )
    .unwrap();
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&python, std::fs::Permissions::from_mode(0o755)).unwrap();
    }
    python
}

/// `bench train` on config B for one step, with the anchors of `scripts` run by a stand-in;
/// `extra` before the subcommand, `train_extra` after it.
fn bench_b_with(dir: &Path, scripts: &Path, extra: &[&str], train_extra: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_bench"))
        .arg("--anchors")
        .arg(fake_python(dir))
        .arg("--anchor-root")
        .arg(dir)
        .arg("--anchor-scripts")
        .arg(scripts)
        .args(extra)
        .args(["train", "--configs", "b", "--threads", "1", "--steps", "1"])
        .args(train_extra)
        .output()
        .unwrap()
}

fn bench_b(dir: &Path, scripts: &Path, extra: &[&str]) -> Output {
    bench_b_with(dir, scripts, extra, &[])
}

fn harnesses(dir: &Path) -> std::path::PathBuf {
    let scripts = dir.join("harnesses");
    std::fs::create_dir_all(&scripts).unwrap();
    std::fs::write(scripts.join("qt_step.py"), "").unwrap();
    scripts
}

#[test]
fn anchors_run_on_the_device_bench_measures_unless_told_otherwise() {
    let dir = tempfile::tempdir().unwrap();
    let scripts = harnesses(dir.path());

    let out = bench_b(dir.path(), &scripts, &[]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let calls = std::fs::read_to_string(dir.path().join("calls.txt")).unwrap();
    let lines: Vec<&str> = calls.lines().collect();
    assert_eq!(lines.len(), 2, "one anchor call per round: {calls}");
    for line in &lines {
        assert!(line.contains("harnesses/qt_step.py --qt"), "{line}");
        assert!(
            line.contains("--config b --threads 1 --device cpu"),
            "{line}"
        );
    }
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(
        table.contains("official QT in PyTorch on cpu (12.5 ms/step"),
        "{table}"
    );
    // Beside each reference step, the bound at the CPU's measured multiply-add peak.
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("fma") && std::arch::is_x86_feature_detected!("avx2") {
        let rows = table.lines().filter(|l| l.starts_with("b "));
        for row in rows {
            assert!(row.contains("; at the CPU's f32 FMA peak ("), "{row}");
            assert!(
                row.contains(" FMA) with no other work the step would be "),
                "{row}"
            );
        }
        assert!(
            table.contains("FMA peak: this CPU's f32 multiply-adds"),
            "{table}"
        );
    }

    std::fs::remove_file(dir.path().join("calls.txt")).unwrap();
    let out = bench_b(dir.path(), &scripts, &["--anchor-device", "cuda:0"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let calls = std::fs::read_to_string(dir.path().join("calls.txt")).unwrap();
    assert!(
        calls.lines().all(|l| l.contains("--device cuda:0")),
        "{calls}"
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("in PyTorch on cuda:0"));
}

#[test]
fn a_folder_without_the_harnesses_is_refused_before_anything_runs() {
    let dir = tempfile::tempdir().unwrap();
    let empty = dir.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let out = bench_b(dir.path(), &empty, &[]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no anchor harnesses in"), "{err}");
    assert!(err.contains("--anchor-scripts"), "{err}");
    assert!(!dir.path().join("calls.txt").exists());
}

/// `bench kernels` times each fused kernel beside the burn ops it replaces, two rounds, and
/// refuses an empty measurement.
#[test]
fn kernels_prints_both_sides_of_every_fused_kernel_twice() {
    let out = Command::new(env!("CARGO_BIN_EXE_bench"))
        .args([
            "kernels",
            "--calls",
            "2",
            "--rows",
            "16",
            "--cols",
            "8",
            "--policy-rows",
            "12",
            "--policy-width",
            "5",
            "--tokens",
            "4",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    for kernel in [
        "Mish, forward and backward (a trained critic) [16 × 8]",
        "Mish, value only (targets, inference) [16 × 8]",
        "layer norm, forward and backward (training) [12 × 5]",
        "layer norm, forward (targets, inference) [12 × 5]",
        "linear + bias, forward and backward (training) [12 × 5 → 20]",
        "linear + bias, forward (targets, inference) [12 × 5 → 20]",
        "attention weights, dropout and backward (training) [3 × 4 × 4]",
        "attention weights, forward (targets, inference) [3 × 4 × 4]",
        "Adam, one step of a 3 × 8 critic (209 parameters)",
    ] {
        let rows: Vec<&str> = text.lines().filter(|l| l.contains(kernel)).collect();
        assert_eq!(rows.len(), 2, "{kernel}: one row per round\n{text}");
        assert!(rows.iter().all(|r| r.contains('x')), "{text}");
    }
    for flag in ["--calls", "--policy-width", "--tokens"] {
        let refused = Command::new(env!("CARGO_BIN_EXE_bench"))
            .args(["kernels", flag, "0"])
            .output()
            .unwrap();
        assert!(!refused.status.success(), "{flag} 0");
        assert!(String::from_utf8_lossy(&refused.stderr).contains("at least 1"));
    }
}

/// The config B rows of a successful `bench train` of two rounds with two measurements each.
fn two_rows_a_round(out: &Output) -> Vec<String> {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let table = String::from_utf8_lossy(&out.stdout);
    let rows: Vec<String> = table
        .lines()
        .filter(|l| l.starts_with("b "))
        .map(str::to_string)
        .collect();
    assert_eq!(rows.len(), 4, "two rows per round\n{table}");
    rows
}

/// `--compare-kernels` measures burn's tensor ops and then the fused kernels in every round,
/// and sets the anchor beside the fused row.
#[test]
fn compare_kernels_measures_both_kernel_sets_in_every_round() {
    let dir = tempfile::tempdir().unwrap();
    let scripts = harnesses(dir.path());
    let out = bench_b_with(dir.path(), &scripts, &[], &["--compare-kernels"]);
    for (i, row) in two_rows_a_round(&out).iter().enumerate() {
        let round = format!("round {}", i / 2 + 1);
        assert!(row.contains(&round), "{row}");
        if i % 2 == 0 {
            assert!(row.ends_with("burn's tensor ops"), "{row}");
        } else {
            assert!(row.contains("fused kernels at f32, "), "{row}");
            assert!(row.contains("x burn's tensor ops; "), "{row}");
            assert!(row.contains("official QT in PyTorch"), "{row}");
        }
    }
}

/// `--precision f32,bf16` measures both precisions in every round, the anchor at the same
/// precision each time (PyTorch's bf16 autocast for bf16); a CPU without AVX512-BF16 is told so
/// before anything runs.
#[test]
fn precisions_are_measured_side_by_side_with_the_anchor_at_each() {
    let dir = tempfile::tempdir().unwrap();
    let scripts = harnesses(dir.path());
    let out = bench_b_with(dir.path(), &scripts, &[], &["--precision", "f32,bf16"]);
    if !qtbench_agent::bf16_gemm::available() {
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("AVX512-BF16"), "{err}");
        assert!(!dir.path().join("calls.txt").exists());
        return;
    }
    for (i, row) in two_rows_a_round(&out).iter().enumerate() {
        assert!(row.contains(&format!("round {}", i / 2 + 1)), "{row}");
        if i % 2 == 0 {
            assert!(row.contains("fused kernels at f32; "), "{row}");
            assert!(row.contains("official QT in PyTorch on cpu"), "{row}");
        } else {
            assert!(row.contains("fused kernels at bf16, "), "{row}");
            assert!(row.contains("x the fused step at f32; "), "{row}");
            assert!(
                row.contains("in PyTorch under bf16 autocast on cpu"),
                "{row}"
            );
        }
    }
    let calls = std::fs::read_to_string(dir.path().join("calls.txt")).unwrap();
    let precisions: Vec<&str> = calls
        .lines()
        .map(|l| l.split("--precision ").nth(1).unwrap_or("none"))
        .collect();
    assert_eq!(precisions, ["f32", "bf16", "f32", "bf16"], "{calls}");
}

/// `bench eval` times every method's evaluation, batched and one episode at a time, with its
/// cost per episode.
#[test]
fn bench_eval_times_every_method_per_episode() {
    let out = Command::new(env!("CARGO_BIN_EXE_bench"))
        .args(["eval", "--episodes", "2"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("ms / episode"), "{text}");
    for method in [
        "QT (6 candidates",
        "DT (1 candidate)",
        "CQL (",
        "TD3+BC (",
        "IQL (",
    ] {
        let line = text
            .lines()
            .find(|l| l.starts_with(method))
            .unwrap_or_else(|| panic!("no line for {method}: {text}"));
        // env steps, batched ms, one-by-one ms, speed-up, ms per episode.
        let fields: Vec<&str> = line[28..].split_whitespace().collect();
        assert_eq!(fields.len(), 5, "{line}");
        let steps: usize = fields[0].parse().unwrap();
        assert!(steps > 0, "{line}");
        let per_episode: f64 = fields[4].parse().unwrap();
        let batched: f64 = fields[1].parse().unwrap();
        // Both printed rounded: batched to 0.1 ms, the cost per episode to 0.01 ms.
        assert!((per_episode - batched / 2.0).abs() < 0.05, "{line}");
    }
}
