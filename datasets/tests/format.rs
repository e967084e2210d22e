//! The loader must reject every kind of damaged dataset with an error naming file and problem.

use std::fs;
use std::path::Path;

use qtbench_datasets::format::{
    sha256_hex, GeneratorInfo, Manifest, ReferenceScores, TrajectorySplit, DATA_FILE,
    FORMAT_VERSION, MANIFEST_FILE,
};
use qtbench_datasets::{load, save, DatasetError, Transitions};

fn sample_transitions(n: usize) -> Transitions {
    let mut data = Transitions::new(4, 2);
    for t in 0..n {
        let x = t as f32 * 0.01 + 1.0;
        data.observations.extend([x, 2.0, 0.1, -0.1]);
        data.next_observations.extend([x + 0.01, 2.0, 0.1, -0.1]);
        data.actions.extend([0.5, -0.5]);
        data.rewards.push((t % 3) as f32);
        data.terminals.push(false);
        data.timeouts.push(t % 10 == 9);
        data.goal_switches.push(t % 4 == 3);
        data.goals.extend([1.0, 1.0]);
    }
    data
}

fn manifest(n: usize) -> Manifest {
    Manifest {
        format_version: FORMAT_VERSION,
        dataset: "test-v0".into(),
        env_id: "maze2d-umaze-v1".into(),
        generator: GeneratorInfo {
            name: "hand-made".into(),
            version: 0,
            params: serde_json::json!({}),
        },
        seed: 0,
        transitions: n,
        observation_dim: 4,
        action_dim: 2,
        episodes: 1,
        goal_segments: 1,
        trajectory_split: TrajectorySplit::GoalSwitches,
        reference_scores: ReferenceScores {
            random: 1.0,
            expert: 11.0,
            episodes: 1,
            seed: 0,
        },
        reward_relabel: Default::default(),
        data_file: String::new(),
        sha256: String::new(),
        created_by: "test".into(),
        manifest_sha256: None,
    }
}

fn saved(dir: &Path, data: &Transitions) {
    save(dir, manifest(data.len()), data).unwrap();
}

/// Edits `manifest.json` as `collect` would have written it: re-sealed when the edit still
/// parses as a manifest, so the test reaches the check it aims at rather than the seal.
fn rewrite_manifest(dir: &Path, edit: impl FnOnce(&mut serde_json::Value)) {
    let path = dir.join(MANIFEST_FILE);
    let mut value: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(&path).unwrap()).unwrap();
    edit(&mut value);
    value.as_object_mut().unwrap().remove("manifest_sha256");
    let text = match serde_json::from_value::<Manifest>(value.clone()) {
        Ok(manifest) => serde_json::to_string(&manifest.sealed()).unwrap(),
        Err(_) => serde_json::to_string(&value).unwrap(),
    };
    fs::write(path, text).unwrap();
}

#[test]
fn round_trip_is_exact_and_checksummed() {
    let dir = tempfile::tempdir().unwrap();
    let data = sample_transitions(50);
    saved(dir.path(), &data);
    let loaded = load(dir.path()).unwrap();
    assert_eq!(loaded.transitions, data);
    assert_eq!(loaded.manifest.transitions, 50);
    let bytes = fs::read(dir.path().join(DATA_FILE)).unwrap();
    assert_eq!(loaded.manifest.sha256, sha256_hex(&bytes));
    // Trajectories under the manifest's split (goal switches or timeouts).
    let ranges = loaded.trajectories();
    assert_eq!(ranges[0], 0..4);
    assert_eq!(ranges.last().unwrap().end, 50);
    assert_eq!(
        loaded.transitions.trajectories(TrajectorySplit::Timeouts)[0],
        0..10
    );
    // No partial files are left behind.
    let names: Vec<_> = fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names.len(), 2, "{names:?}");
}

#[test]
fn a_flipped_byte_fails_the_checksum() {
    let dir = tempfile::tempdir().unwrap();
    saved(dir.path(), &sample_transitions(20));
    let path = dir.path().join(DATA_FILE);
    let mut bytes = fs::read(&path).unwrap();
    let middle = bytes.len() / 2;
    bytes[middle] ^= 0x01;
    fs::write(&path, bytes).unwrap();
    let err = load(dir.path()).unwrap_err();
    assert!(matches!(err, DatasetError::Checksum { .. }), "{err}");
    assert!(err.to_string().contains("data.npz") && err.to_string().contains("checksum"));
}

#[test]
fn a_truncated_file_is_rejected_even_with_a_matching_checksum() {
    let dir = tempfile::tempdir().unwrap();
    saved(dir.path(), &sample_transitions(20));
    let path = dir.path().join(DATA_FILE);
    let bytes = fs::read(&path).unwrap();
    let truncated = &bytes[..bytes.len() * 2 / 3];
    fs::write(&path, truncated).unwrap();
    assert!(matches!(
        load(dir.path()).unwrap_err(),
        DatasetError::Checksum { .. }
    ));
    // Someone "fixed" the checksum: the archive itself is still broken.
    let sha = sha256_hex(truncated);
    rewrite_manifest(dir.path(), |m| m["sha256"] = sha.into());
    let err = load(dir.path()).unwrap_err();
    assert!(matches!(err, DatasetError::Npz { .. }), "{err}");
}

#[test]
fn manifest_and_data_shapes_must_agree() {
    let dir = tempfile::tempdir().unwrap();
    saved(dir.path(), &sample_transitions(20));
    rewrite_manifest(dir.path(), |m| m["transitions"] = 21.into());
    let err = load(dir.path()).unwrap_err();
    match &err {
        DatasetError::Shape {
            key,
            expected,
            found,
            ..
        } => {
            assert_eq!(key, "observations");
            assert_eq!(
                (expected.as_slice(), found.as_slice()),
                (&[21u64, 4][..], &[20u64, 4][..])
            );
        }
        other => panic!("expected a shape error, got {other}"),
    }
    rewrite_manifest(dir.path(), |m| {
        m["transitions"] = 20.into();
        m["action_dim"] = 3.into();
    });
    let err = load(dir.path()).unwrap_err();
    assert!(
        matches!(&err, DatasetError::Shape { key, .. } if key == "actions"),
        "{err}"
    );
}

#[test]
fn all_zero_observation_rows_are_rejected() {
    let dir = tempfile::tempdir().unwrap();
    let mut data = sample_transitions(20);
    data.observations[4 * 7..4 * 8].fill(0.0);
    saved(dir.path(), &data);
    let err = load(dir.path()).unwrap_err();
    assert!(
        matches!(&err, DatasetError::ZeroRow { key, row: 7, .. } if key == "observations"),
        "{err}"
    );
}

#[test]
fn non_finite_values_are_rejected() {
    for (field, row) in [
        ("rewards", 3usize),
        ("actions", 5),
        ("next_observations", 9),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let mut data = sample_transitions(20);
        match field {
            "rewards" => data.rewards[row] = f32::NAN,
            "actions" => data.actions[2 * row + 1] = f32::INFINITY,
            _ => data.next_observations[4 * row] = f32::NAN,
        }
        saved(dir.path(), &data);
        let err = load(dir.path()).unwrap_err();
        assert!(
            matches!(&err, DatasetError::NonFinite { key, row: r, .. } if key == field && *r == row),
            "{field}: {err}"
        );
    }
}

#[test]
fn missing_files_and_bad_manifests_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let err = load(dir.path()).unwrap_err();
    assert!(err.to_string().contains("manifest.json"), "{err}");
    saved(dir.path(), &sample_transitions(5));
    rewrite_manifest(dir.path(), |m| m["format_version"] = 99.into());
    assert!(matches!(
        load(dir.path()).unwrap_err(),
        DatasetError::UnsupportedVersion { found: 99, .. }
    ));
    fs::write(dir.path().join(MANIFEST_FILE), "{ not json").unwrap();
    assert!(matches!(
        load(dir.path()).unwrap_err(),
        DatasetError::Manifest { .. }
    ));
}

/// An npz holding `arrays` as given (name, npy bytes), with the manifest's sha256 updated.
fn replace_npz(dir: &Path, arrays: Vec<(&str, Vec<u8>)>) {
    use std::io::Write;
    let mut zip = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let options =
        zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    for (key, bytes) in arrays {
        zip.start_file(format!("{key}.npy"), options).unwrap();
        zip.write_all(&bytes).unwrap();
    }
    let bytes = zip.finish().unwrap().into_inner();
    let sha = sha256_hex(&bytes);
    fs::write(dir.join(DATA_FILE), bytes).unwrap();
    rewrite_manifest(dir, |m| m["sha256"] = sha.into());
}

fn npy<T: npyz::AutoSerialize + Copy>(shape: &[u64], data: &[T]) -> Vec<u8> {
    use npyz::WriterBuilder;
    let mut bytes = Vec::new();
    let mut writer = npyz::WriteOptions::<T>::new()
        .default_dtype()
        .shape(shape)
        .writer(&mut bytes)
        .begin_nd()
        .unwrap();
    writer.extend(data.iter().copied()).unwrap();
    writer.finish().unwrap();
    bytes
}

/// Every array of `data` as the writer stores it, keyed by name.
fn arrays(data: &Transitions) -> Vec<(&'static str, Vec<u8>)> {
    let n = data.len() as u64;
    vec![
        ("observations", npy(&[n, 4], &data.observations)),
        ("actions", npy(&[n, 2], &data.actions)),
        ("rewards", npy(&[n], &data.rewards)),
        ("next_observations", npy(&[n, 4], &data.next_observations)),
        ("terminals", npy(&[n], &data.terminals)),
        ("timeouts", npy(&[n], &data.timeouts)),
        ("goal_switches", npy(&[n], &data.goal_switches)),
        ("infos/goal", npy(&[n, 2], &data.goals)),
    ]
}

#[test]
fn every_loader_error_is_raised_by_the_damage_it_names() {
    let data = sample_transitions(12);
    // The hand-built archive of unchanged arrays loads: the cases below differ only in the
    // damage each one names.
    let dir = tempfile::tempdir().unwrap();
    saved(dir.path(), &data);
    replace_npz(dir.path(), arrays(&data));
    assert_eq!(load(dir.path()).unwrap().transitions, data);

    // Rewards stored as float64.
    let mut damaged = arrays(&data);
    let rewards: Vec<f64> = data.rewards.iter().map(|&r| r as f64).collect();
    damaged[2].1 = npy(&[12], &rewards);
    replace_npz(dir.path(), damaged);
    let err = load(dir.path()).unwrap_err();
    assert!(
        matches!(&err, DatasetError::Dtype { key, expected, found, .. }
            if key == "rewards" && expected.contains("<f4") && found.contains("<f8")),
        "{err}"
    );

    // No actions array.
    let mut damaged = arrays(&data);
    damaged.remove(1);
    replace_npz(dir.path(), damaged);
    let err = load(dir.path()).unwrap_err();
    assert!(
        matches!(&err, DatasetError::MissingArray { key, .. } if key == "actions"),
        "{err}"
    );
    assert!(err.to_string().contains("data.npz"), "{err}");

    // A non-finite behaviour goal.
    let mut goals = data.clone();
    goals.goals[2 * 6 + 1] = f32::NAN;
    saved(dir.path(), &goals);
    let err = load(dir.path()).unwrap_err();
    assert!(
        matches!(&err, DatasetError::NonFinite { key, row: 6, .. } if key == "infos/goal"),
        "{err}"
    );

    // The manifest without its data file.
    saved(dir.path(), &data);
    fs::remove_file(dir.path().join(DATA_FILE)).unwrap();
    let err = load(dir.path()).unwrap_err();
    assert!(
        matches!(&err, DatasetError::Io { path, .. } if path.ends_with(DATA_FILE)),
        "{err}"
    );
}

#[test]
fn data_from_an_older_generator_is_refused_as_stale() {
    use qtbench_datasets::format::generator_version;
    let dir = tempfile::tempdir().unwrap();
    let current = generator_version("maze2d-waypoint-planner").unwrap();
    let mut m = manifest(10);
    m.generator = GeneratorInfo::current("maze2d-waypoint-planner", serde_json::json!({}));
    save(dir.path(), m, &sample_transitions(10)).unwrap();
    assert!(load(dir.path()).is_ok());
    // A manifest from before versions were recorded, and one from an older generator.
    for edit in [None, Some(current - 1)] {
        rewrite_manifest(dir.path(), |m| match edit {
            None => {
                m["generator"].as_object_mut().unwrap().remove("version");
            }
            Some(v) => m["generator"]["version"] = v.into(),
        });
        let err = load(dir.path()).unwrap_err();
        assert!(
            matches!(&err, DatasetError::StaleGenerator { found, current: c, .. }
                if *found == edit.unwrap_or(0) && *c == current),
            "{err}"
        );
        assert!(err.to_string().contains("collect"), "{err}");
    }
    // Generators this build does not know (hand-made data) carry no version to compare.
    let other = tempfile::tempdir().unwrap();
    saved(other.path(), &sample_transitions(10));
    assert!(load(other.path()).is_ok());
}

/// Over many random byte flips and truncations of `data.npz` the loader never panics and never
/// loads: each is an error that names the file.
#[test]
fn random_damage_to_the_data_file_is_always_an_error_naming_it() {
    use rand::{Rng, SeedableRng};
    let dir = tempfile::tempdir().unwrap();
    saved(dir.path(), &sample_transitions(40));
    let path = dir.path().join(DATA_FILE);
    let original = fs::read(&path).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    for trial in 0..200 {
        let mut damaged = original.clone();
        if trial % 4 == 0 {
            damaged.truncate(rng.random_range(0..original.len()));
        } else {
            let at = rng.random_range(0..original.len());
            damaged[at] ^= rng.random_range(1..=255u8);
        }
        fs::write(&path, &damaged).unwrap();
        let err = load(dir.path())
            .err()
            .unwrap_or_else(|| panic!("trial {trial} loaded"));
        assert!(err.to_string().contains(DATA_FILE), "trial {trial}: {err}");
    }
    fs::write(&path, &original).unwrap();
    load(dir.path()).unwrap();
}

/// The same for `manifest.json`, whose seal covers what the data's checksum does not (the
/// reference scores, the seed, the generator's parameters): no flip or truncation loads, each
/// is an error naming the manifest, and an edit that keeps the JSON valid is caught by the seal.
#[test]
fn random_damage_to_the_manifest_is_always_an_error_naming_it() {
    use rand::{Rng, SeedableRng};
    let dir = tempfile::tempdir().unwrap();
    saved(dir.path(), &sample_transitions(40));
    let path = dir.path().join(MANIFEST_FILE);
    let original = fs::read(&path).unwrap();
    let original_value: serde_json::Value = serde_json::from_slice(&original).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(6);
    let mut still_json = 0;
    for trial in 0..300 {
        let mut damaged = original.clone();
        if trial % 4 == 0 {
            damaged.truncate(rng.random_range(0..original.len()));
        } else {
            let at = rng.random_range(0..original.len());
            damaged[at] ^= rng.random_range(1..=255u8);
        }
        fs::write(&path, &damaged).unwrap();
        // Whitespace turned into other whitespace, or the final newline cut, leaves the same
        // manifest: that one loads.
        let parsed = serde_json::from_slice::<serde_json::Value>(&damaged).ok();
        if parsed.as_ref() == Some(&original_value) {
            load(dir.path()).unwrap_or_else(|e| panic!("trial {trial}: {e}"));
            continue;
        }
        still_json += usize::from(parsed.is_some());
        let err = load(dir.path()).err().unwrap_or_else(|| {
            panic!(
                "trial {trial} loaded: {}",
                String::from_utf8_lossy(&damaged)
            )
        });
        assert!(
            err.to_string().contains(MANIFEST_FILE),
            "trial {trial}: {err}"
        );
    }
    // Flips inside digits and strings keep the JSON valid; those are the seal's to catch.
    assert!(
        still_json >= 30,
        "only {still_json} damaged manifests were valid JSON"
    );
    fs::write(&path, &original).unwrap();
    load(dir.path()).unwrap();
}

/// A reference score edited by hand (valid JSON, plausible number) is refused by the seal, and
/// a manifest written before manifests were sealed still loads.
#[test]
fn an_edited_reference_score_is_refused_and_an_unsealed_manifest_loads() {
    let dir = tempfile::tempdir().unwrap();
    saved(dir.path(), &sample_transitions(10));
    let path = dir.path().join(MANIFEST_FILE);
    let mut value: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(&path).unwrap()).unwrap();
    assert!(value["manifest_sha256"]
        .as_str()
        .is_some_and(|s| s.len() == 64));
    // A misspelt key the struct would not see (the generator's version then takes its default).
    let generator = value["generator"].as_object().unwrap().clone();
    let mut misspelt = value.clone();
    let version = misspelt["generator"]
        .as_object_mut()
        .unwrap()
        .remove("version")
        .unwrap();
    misspelt["generator"]["versien"] = version;
    fs::write(&path, serde_json::to_string(&misspelt).unwrap()).unwrap();
    let err = load(dir.path()).unwrap_err();
    assert!(err.to_string().contains("sha256"), "{err}");
    assert_eq!(value["generator"].as_object().unwrap(), &generator);
    value["reference_scores"]["random"] = (-1.5).into();
    fs::write(&path, serde_json::to_string(&value).unwrap()).unwrap();
    let err = load(dir.path()).unwrap_err();
    assert!(
        matches!(&err, DatasetError::Manifest { message, .. } if message.contains("sha256")),
        "{err}"
    );
    value.as_object_mut().unwrap().remove("manifest_sha256");
    fs::write(&path, serde_json::to_string(&value).unwrap()).unwrap();
    let loaded = load(dir.path()).unwrap();
    assert_eq!(loaded.manifest.reference_scores.random, -1.5);
}
