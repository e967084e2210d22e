//! `ablate stamp`: the training-code digest added to records written before records carried
//! one, derived from git history at each record's revision, so reports can tell a cell whose
//! seeds ran one version of the training code from one whose seeds did not.

use std::collections::HashMap;
use std::fs;
use std::path::Path;

use anyhow::{anyhow, Context, Result};
use qtbench_datasets::format::write_atomic;

use crate::ablate::report::{is_uncommitted, RunRecord};
use crate::ablate::{self as plan, Preset, Table};
use crate::provenance::training_code_at;

/// What `stamp` did to a table's records.
#[derive(Debug, Default, PartialEq, Eq)]
pub struct Stamped {
    pub stamped: usize,
    pub already: usize,
    /// Records of uncommitted code: nothing in git says what it was.
    pub uncommitted: usize,
}

/// Stamps the records of `table` at `preset` under `results` with the digest of their
/// revision's training code in the git repository at `repo`; each record is resealed and
/// written atomically, and a revision git does not have is an error that names it.
pub fn stamp(repo: &Path, results: &Path, table: &Table, preset: &Preset) -> Result<Stamped> {
    let dir = plan::table_dir(results, table, preset);
    let mut digests: HashMap<String, String> = HashMap::new();
    let mut outcome = Stamped::default();
    let mut paths: Vec<_> = match fs::read_dir(&dir) {
        Ok(entries) => entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "json"))
            .collect(),
        Err(_) => Vec::new(),
    };
    paths.sort();
    for path in paths {
        let bytes = fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
        let record = RunRecord::parse(&bytes, &path).map_err(|e| anyhow!(e))?;
        if record.training_code.is_some() {
            outcome.already += 1;
            continue;
        }
        if is_uncommitted(&record) {
            outcome.uncommitted += 1;
            continue;
        }
        let digest = match digests.get(&record.git_revision) {
            Some(d) => d.clone(),
            None => {
                let d = training_code_at(repo, &record.git_revision).with_context(|| {
                    format!(
                        "the training code of {} ({})",
                        record.git_revision,
                        path.display()
                    )
                })?;
                digests.insert(record.git_revision.clone(), d.clone());
                d
            }
        };
        let stamped = RunRecord {
            training_code: Some(digest),
            sha256: None,
            ..record
        }
        .sealed();
        write_atomic(&path, &serde_json::to_vec_pretty(&stamped)?)?;
        outcome.stamped += 1;
    }
    Ok(outcome)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ablate::presets::preset;
    use crate::ablate::report::record_of;
    use crate::ablate::tables::table;
    use crate::provenance::training_code_digest;
    use std::process::Command;

    fn git(repo: &Path, args: &[&str]) -> String {
        let out = Command::new("git")
            .args([
                "-c",
                "user.name=t",
                "-c",
                "user.email=t@t",
                "-c",
                "commit.gpgsign=false",
            ])
            .args(args)
            .current_dir(repo)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8(out.stdout).unwrap().trim().to_string()
    }

    #[test]
    fn records_get_their_revisions_training_code_and_nothing_else_changes() {
        let repo = tempfile::tempdir().unwrap();
        let root = repo.path();
        git(root, &["init", "-q"]);
        for (path, text) in [
            ("Cargo.lock", "lock"),
            ("agent/src/lib.rs", "fn a() {}"),
            ("docs/notes.md", "prose"),
            ("src/ablate/report.rs", "not training code"),
        ] {
            std::fs::create_dir_all(root.join(path).parent().unwrap()).unwrap();
            std::fs::write(root.join(path), text).unwrap();
        }
        git(root, &["add", "."]);
        git(root, &["commit", "-q", "-m", "one"]);
        let revision = git(root, &["rev-parse", "HEAD"]);
        let expected = training_code_digest(vec![
            ("Cargo.lock".into(), b"lock".to_vec()),
            ("agent/src/lib.rs".into(), b"fn a() {}".to_vec()),
        ]);

        let quick = preset("quick").unwrap();
        let stitching = table("stitching").unwrap();
        let results = root.join("results");
        let dir = plan::table_dir(&results, &stitching, &quick);
        std::fs::create_dir_all(&dir).unwrap();
        let write = |seed: u64, revision: &str, code: Option<&str>| {
            let mut r = record_of(&stitching, "umaze", "QT", seed, &quick);
            r.git_revision = revision.into();
            r.training_code = code.map(str::to_string);
            let path = dir.join(format!("umaze--QT-s{seed}.json"));
            std::fs::write(&path, serde_json::to_vec_pretty(&r.sealed()).unwrap()).unwrap();
            path
        };
        let clean = write(0, &revision, None);
        let dirty = write(1, &format!("{revision}-dirty"), None);
        let carried = write(2, "elsewhere", Some("kept"));
        let dirty_bytes = std::fs::read(&dirty).unwrap();
        let done = stamp(root, &results, &stitching, &quick).unwrap();
        assert_eq!(
            done,
            Stamped {
                stamped: 1,
                already: 1,
                uncommitted: 1
            }
        );
        let read = |path: &Path| RunRecord::parse(&std::fs::read(path).unwrap(), path).unwrap();
        let stamped = read(&clean);
        assert_eq!(stamped.training_code.as_deref(), Some(expected.as_str()));
        assert_eq!(stamped.git_revision, revision);
        assert_eq!(read(&carried).training_code.as_deref(), Some("kept"));
        assert_eq!(std::fs::read(&dirty).unwrap(), dirty_bytes);
        // Stamping again changes nothing.
        let again = stamp(root, &results, &stitching, &quick).unwrap();
        assert_eq!((again.stamped, again.already), (0, 2));

        // A revision this repository does not have is an error naming the record.
        let lost = write(3, "0123456789012345678901234567890123456789", None);
        let err = stamp(root, &results, &stitching, &quick).unwrap_err();
        assert!(
            format!("{err:#}").contains(&lost.display().to_string()),
            "{err:#}"
        );
    }
}
