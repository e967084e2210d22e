//! The code this build of qtbench was compiled from, as its build script found it, and the
//! training-code digest of any revision in git history (for records written before records
//! carried one).

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use anyhow::{bail, Context, Result};

#[path = "code_identity.rs"]
mod code_identity;

pub use code_identity::{
    is_training_code, training_code_digest, OUTSIDE_THE_CODE, TRAINING_CODE_PATHS,
};

/// `git rev-parse HEAD` of the tree this binary was built from ("unknown" outside git).
pub const GIT_REVISION: &str = env!("QTBENCH_GIT_REVISION");

/// `--version`'s long form: the package version, the revision (and whether the build had
/// uncommitted changes) and the training code's digest, abbreviated.
pub const LONG_VERSION: &str = env!("QTBENCH_LONG_VERSION");

/// sha256 of the training code this binary was built from ([`TRAINING_CODE_PATHS`]).
pub const TRAINING_CODE: &str = env!("QTBENCH_TRAINING_CODE");

/// The source files that differed from [`GIT_REVISION`] when this binary was built (results
/// and prose aside); empty for a build of a clean checkout.
pub fn uncommitted() -> Vec<&'static str> {
    env!("QTBENCH_UNCOMMITTED")
        .split('\u{1f}')
        .filter(|s| !s.is_empty())
        .collect()
}

/// The revision a record names: [`GIT_REVISION`], with "-dirty" when the build had
/// uncommitted changes.
pub fn revision_label() -> String {
    if uncommitted().is_empty() {
        GIT_REVISION.to_string()
    } else {
        format!("{GIT_REVISION}-dirty")
    }
}

/// What `train` writes into `result.json` of the code that made it.
pub fn code_json() -> serde_json::Value {
    serde_json::json!({
        "git_revision": revision_label(),
        "training_code_sha256": TRAINING_CODE,
        "uncommitted": uncommitted(),
    })
}

/// This running binary's path, for starting a copy of it or naming it in a script. A binary
/// rebuilt or removed while it runs keeps running, but its path then names nothing (Linux
/// reports it as "… (deleted)"), and a child started from it fails with a bare "No such file
/// or directory".
pub fn this_binary() -> Result<PathBuf> {
    let path = std::env::current_exe().context("locating this binary")?;
    running_binary_exists(path)
}

fn running_binary_exists(path: PathBuf) -> Result<PathBuf> {
    if !path.exists() {
        bail!(
            "this binary, {}, was replaced or removed while it ran (a rebuild in its target \
             directory?); run it again",
            path.display()
        );
    }
    Ok(path)
}

/// The training-code digest of `revision` as committed in the repository at `repo`: the same
/// function of the same files the build script hashes, read from git's objects.
pub fn training_code_at(repo: &Path, revision: &str) -> Result<String> {
    let git = |args: &[&str]| -> Result<Vec<u8>> {
        let out = Command::new("git")
            .args(args)
            .current_dir(repo)
            .output()
            .context("running git")?;
        if !out.status.success() {
            bail!(
                "git {}: {}",
                args.join(" "),
                String::from_utf8_lossy(&out.stderr).trim()
            );
        }
        Ok(out.stdout)
    };
    let mut args = vec!["ls-tree", "-r", "-z", revision, "--"];
    args.extend(TRAINING_CODE_PATHS);
    let listing = git(&args)?;
    // Each entry: "<mode> blob <oid>\t<path>".
    let mut entries: Vec<(String, String)> = Vec::new();
    for entry in listing.split(|b| *b == 0).filter(|e| !e.is_empty()) {
        let entry = String::from_utf8_lossy(entry);
        let Some((meta, path)) = entry.split_once('\t') else {
            bail!("git ls-tree: unexpected line {entry:?}");
        };
        let mut meta = meta.split(' ');
        if meta.nth(1) == Some("blob") {
            let oid = meta.next().unwrap_or_default().to_string();
            entries.push((path.to_string(), oid));
        }
    }
    let mut cat = Command::new("git")
        .args(["cat-file", "--batch"])
        .current_dir(repo)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .context("running git cat-file")?;
    let mut stdin = cat.stdin.take().expect("piped");
    let oids: String = entries.iter().map(|(_, oid)| format!("{oid}\n")).collect();
    let writer = std::thread::spawn(move || stdin.write_all(oids.as_bytes()));
    let mut output = Vec::new();
    cat.stdout
        .take()
        .expect("piped")
        .read_to_end(&mut output)
        .context("reading git cat-file")?;
    writer.join().expect("the writer does not panic")?;
    cat.wait()?;
    // Each object: "<oid> blob <size>\n<bytes>\n".
    let mut files = Vec::with_capacity(entries.len());
    let mut rest = output.as_slice();
    for (path, oid) in entries {
        let header_end = rest
            .iter()
            .position(|b| *b == b'\n')
            .context("git cat-file: truncated output")?;
        let header = String::from_utf8_lossy(&rest[..header_end]).to_string();
        let size: usize = match header.split(' ').collect::<Vec<_>>().as_slice() {
            [o, "blob", size] if *o == oid => size.parse()?,
            _ => bail!("git cat-file: unexpected header {header:?} for {path}"),
        };
        let body = rest
            .get(header_end + 1..header_end + 1 + size)
            .context("git cat-file: truncated object")?;
        files.push((path, body.to_vec()));
        rest = &rest[(header_end + 2 + size).min(rest.len())..];
    }
    Ok(training_code_digest(files))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_binary_replaced_while_it_runs_is_named_in_the_error() {
        let dir = tempfile::tempdir().unwrap();
        let gone = dir.path().join("bench (deleted)");
        let error = running_binary_exists(gone.clone()).unwrap_err().to_string();
        assert!(
            error.contains("replaced or removed while it ran"),
            "{error}"
        );
        assert!(error.contains(&gone.display().to_string()), "{error}");
        let here = dir.path().join("bench");
        std::fs::write(&here, b"").unwrap();
        assert_eq!(running_binary_exists(here.clone()).unwrap(), here);
        assert!(this_binary().unwrap().exists());
    }

    #[test]
    fn training_code_is_the_listed_paths_and_what_is_under_them() {
        assert!(is_training_code("agent/src/qt/trainer.rs"));
        assert!(is_training_code("Cargo.lock"));
        assert!(is_training_code("src/train/driver.rs"));
        assert!(!is_training_code("src/ablate/report.rs"));
        assert!(
            !is_training_code("src/trainer.rs"),
            "a prefix is not a folder"
        );
        assert!(!is_training_code("agent/tests/qt.rs"));
        assert!(!is_training_code("docs/findings.md"));
    }

    #[test]
    fn the_digest_covers_paths_and_contents_but_not_their_order() {
        let a = vec![
            ("a".to_string(), b"x".to_vec()),
            ("b".into(), b"y".to_vec()),
        ];
        let reordered = vec![a[1].clone(), a[0].clone()];
        assert_eq!(
            training_code_digest(a.clone()),
            training_code_digest(reordered)
        );
        let edited = vec![a[0].clone(), ("b".into(), b"z".to_vec())];
        assert_ne!(
            training_code_digest(a.clone()),
            training_code_digest(edited)
        );
        let renamed = vec![a[0].clone(), ("c".into(), b"y".to_vec())];
        assert_ne!(
            training_code_digest(a.clone()),
            training_code_digest(renamed)
        );
        // Length-prefixed: moving a byte across a file boundary changes the digest.
        let shifted = vec![
            ("a".to_string(), b"xy".to_vec()),
            ("b".into(), b"".to_vec()),
        ];
        assert_ne!(training_code_digest(a), training_code_digest(shifted));
    }

    /// On a clean build the embedded digest and the one read back from git agree: the build
    /// script and the history reader hash the same files the same way.
    #[test]
    fn a_clean_build_digest_matches_its_revision_in_git() {
        if !uncommitted().is_empty() || GIT_REVISION == "unknown" {
            eprintln!(
                "skipped: built with uncommitted changes ({:?})",
                uncommitted()
            );
            return;
        }
        let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
        assert_eq!(training_code_at(repo, GIT_REVISION).unwrap(), TRAINING_CODE);
    }

    #[test]
    fn a_revision_git_does_not_have_is_an_error() {
        let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
        if GIT_REVISION == "unknown" {
            return;
        }
        let err = training_code_at(repo, "0000000000000000000000000000000000000000").unwrap_err();
        assert!(err.to_string().contains("git ls-tree"), "{err}");
    }
}
