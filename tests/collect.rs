//! End-to-end checks of the `collect` binary.

mod common;
#[cfg(feature = "rerun")]
use common::recorded_entities;

use std::path::Path;
use std::process::{Command, Output};

fn collect(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_collect"))
        .args(args)
        .env("NO_COLOR", "1")
        .output()
        .expect("collect runs")
}

fn stdout(out: &Output) -> String {
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn sha_of(dir: &Path) -> String {
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("manifest.json")).unwrap()).unwrap();
    manifest["sha256"].as_str().unwrap().to_string()
}

/// `collect maze2d-umaze-v1 --steps 6000 --seed <seed> --out <out>`, asserted to succeed.
fn collect_umaze(seed: u64, out: &Path) -> String {
    let run = collect(&[
        "maze2d-umaze-v1",
        "--steps",
        "6000",
        "--seed",
        &seed.to_string(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(run.status.success(), "{}", stderr(&run));
    stdout(&run)
}

#[test]
fn collect_writes_a_loadable_dataset_and_regenerates_it_byte_identically() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("umaze");
    let summary = collect_umaze(3, &out);
    assert!(
        summary.contains("6000 transitions") && summary.contains("20 episodes"),
        "{summary}"
    );
    let sha = sha_of(&out);
    assert!(summary.contains(&sha), "{summary}");

    let dataset = qtbench_datasets::load(&out).unwrap();
    assert_eq!(dataset.transitions.len(), 6000);
    assert_eq!(dataset.manifest.seed, 3);

    // A second directory with the same arguments holds the same bytes; another seed does not.
    let again = tmp.path().join("again");
    collect_umaze(3, &again);
    assert_eq!(
        std::fs::read(out.join("data.npz")).unwrap(),
        std::fs::read(again.join("data.npz")).unwrap()
    );
    let other = tmp.path().join("other");
    collect_umaze(4, &other);
    assert_ne!(sha_of(&other), sha);

    // Collecting into a directory whose data was damaged replaces it with good data.
    let path = out.join("data.npz");
    let mut bytes = std::fs::read(&path).unwrap();
    bytes[1000] ^= 0xff;
    std::fs::write(&path, bytes).unwrap();
    let err = qtbench_datasets::load(&out).unwrap_err();
    assert!(err.to_string().contains("checksum"), "{err}");
    collect_umaze(3, &out);
    assert_eq!(sha_of(&out), sha);
    qtbench_datasets::load(&out).unwrap();
}

#[test]
fn a_collect_killed_mid_write_leaves_nothing_that_loads() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("umaze");
    collect_umaze(3, &out);
    // Regenerate with another seed (about 20 MB of data) and kill it while data.npz is written.
    let mut child = Command::new(env!("CARGO_BIN_EXE_collect"))
        .args([
            "maze2d-umaze-v1",
            "--steps",
            "400000",
            "--seed",
            "9",
            "--out",
        ])
        .arg(&out)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // write_atomic's temporary file: `.data.npz.<random>.partial`.
    let writing = || {
        std::fs::read_dir(&out).unwrap().any(|e| {
            let name = e.unwrap().file_name().to_string_lossy().into_owned();
            name.starts_with(".data.npz.") && name.ends_with(".partial")
        })
    };
    loop {
        if writing() {
            child.kill().unwrap();
            break;
        }
        if let Some(status) = child.try_wait().unwrap() {
            panic!("collect finished ({status}) before the write could be interrupted");
        }
        std::thread::sleep(std::time::Duration::from_micros(200));
    }
    child.wait().unwrap();
    // The old manifest was withdrawn before the write began: neither the old data nor the
    // partial new data loads.
    assert!(!out.join("manifest.json").exists());
    let err = qtbench_datasets::load(&out).unwrap_err();
    assert!(err.to_string().contains("manifest.json"), "{err}");
    // Collecting again finishes the job.
    collect_umaze(9, &out);
    assert_eq!(qtbench_datasets::load(&out).unwrap().manifest.seed, 9);
}

#[test]
fn unknown_ids_and_bad_flags_fail_with_clear_messages() {
    let run = collect(&["maze2d-atlantis-v1", "--steps", "10"]);
    assert!(!run.status.success());
    let err = stderr(&run);
    assert!(
        err.contains("maze2d-atlantis-v1") && err.contains("maze2d-umaze-v1"),
        "{err}"
    );

    let run = collect(&["maze2d-umaze-v1", "--noise", "-1"]);
    assert!(!run.status.success());
    assert!(stderr(&run).contains("--noise"));

    let help = collect(&["--help"]);
    assert!(help.status.success());
    assert!(stdout(&help).contains("--steps") && stdout(&help).contains("--record"));

    let list = collect(&["--list"]);
    for id in [
        "maze2d-large-dense-v1",
        "walker2d-like-medium-replay-v0-delayed",
    ] {
        assert!(stdout(&list).lines().any(|l| l == id), "{id} not listed");
    }
}

#[cfg(feature = "rerun")]
#[test]
fn the_recording_decodes_and_holds_the_maze_and_the_trajectories() {
    use std::collections::BTreeSet;

    let tmp = tempfile::tempdir().unwrap();
    let rrd = tmp.path().join("umaze.rrd");
    let out = tmp.path().join("data");
    let run = collect(&[
        "maze2d-umaze-v1",
        "--steps",
        "2000",
        "--out",
        out.to_str().unwrap(),
        "--record",
        rrd.to_str().unwrap(),
    ]);
    assert!(run.status.success(), "{}", stderr(&run));
    let reader = std::io::BufReader::new(std::fs::File::open(&rrd).unwrap());
    let mut entities = BTreeSet::new();
    let mut messages = 0;
    for msg in rerun::external::re_log_encoding::DecoderApp::decode_eager(reader).unwrap() {
        let msg = msg.expect("every message decodes");
        messages += 1;
        if let rerun::log::LogMsg::ArrowMsg(_, arrow) = &msg {
            let chunk = rerun::log::Chunk::from_arrow_msg(arrow).unwrap();
            entities.insert(chunk.entity_path().to_string());
        }
    }
    assert!(messages > 3, "{messages} messages");
    for path in [
        "/maze/walls",
        "/maze/goal",
        "/dataset/ball",
        "/dataset/segment",
        "/dataset/reward",
    ] {
        assert!(entities.contains(path), "{path} missing from {entities:?}");
    }
}

#[test]
fn collect_trains_caches_and_reuses_a_locomotion_behaviour_policy() {
    let tmp = tempfile::tempdir().unwrap();
    let cache = tmp.path().join("policies");
    let rrd = tmp.path().join("hopper.rrd");
    let run_once = |out: &Path| {
        let mut args = vec![
            "hopper-like-medium-v0-delayed",
            "--steps",
            "3000",
            "--ars-iterations",
            "4",
            "--policy-cache",
            cache.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ];
        if cfg!(feature = "rerun") {
            args.extend(["--record", rrd.to_str().unwrap(), "--record-steps", "300"]);
        }
        let run = collect(&args);
        assert!(run.status.success(), "{}", stderr(&run));
        stdout(&run)
    };
    let summary = run_once(&tmp.path().join("a"));
    assert!(summary.contains("3000 transitions"), "{summary}");
    assert!(cache.join("hopper-like-v0/ars-seed0.json").exists());
    // The second run reads the cached policies and writes the same bytes.
    run_once(&tmp.path().join("b"));
    assert_eq!(sha_of(&tmp.path().join("a")), sha_of(&tmp.path().join("b")));
    let dataset = qtbench_datasets::load(&tmp.path().join("a")).unwrap();
    assert_eq!(dataset.manifest.env_id, "hopper-like-v0-delayed");
    assert_eq!(
        dataset.manifest.reward_relabel,
        qtbench_datasets::RewardRelabel::Delayed
    );
    #[cfg(feature = "rerun")]
    {
        let entities = recorded_entities(&rrd);
        for path in ["/scene/floor", "/body/links", "/dataset/reward"] {
            assert!(entities.contains(path), "{path} missing from {entities:?}");
        }
    }
    let bad = collect(&["hopper-like-v0", "--steps", "10"]);
    assert!(!bad.status.success());
    assert!(
        stderr(&bad).contains("unknown dataset id `hopper-like-v0`"),
        "{}",
        stderr(&bad)
    );
}
