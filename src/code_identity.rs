//! Which code made a run: the git revision a binary was built from, whether that tree had
//! uncommitted changes, and a digest of the *training code* (the files `train` compiles and the
//! dependency lock), so that two revisions whose training code is identical count as one.
//!
//! The build script includes this file too, so the digest it embeds and the one
//! [`training_code_at`] computes from git history for an older record are one function.

use sha2::{Digest, Sha256};

/// The paths whose files `train` compiles into its numbers: the three library crates'
/// sources and manifests, the suite's train loop and the workspace's manifest and lock. The
/// tests, docs, results, scripts and the `ablate`/`bench` code are not in it: `ablate` records
/// every argument it passes to `train` beside the run.
pub const TRAINING_CODE_PATHS: &[&str] = &[
    "Cargo.lock",
    "Cargo.toml",
    "agent/Cargo.toml",
    "agent/src",
    "datasets/Cargo.toml",
    "datasets/src",
    "envs/Cargo.toml",
    "envs/src",
    "src/bin/train.rs",
    "src/lib.rs",
    "src/overrides.rs",
    "src/train",
];

/// Tracked paths whose changes do not make a tree "uncommitted" for the records: what `ablate`
/// itself writes (results) and prose.
pub const OUTSIDE_THE_CODE: &[&str] = &["results", "docs", "*.md"];

/// Whether `path` (relative to the repository root, `/`-separated) is training code.
pub fn is_training_code(path: &str) -> bool {
    TRAINING_CODE_PATHS.iter().any(|p| {
        path == *p
            || path
                .strip_prefix(p)
                .is_some_and(|rest| rest.starts_with('/'))
    })
}

/// sha256 (hex) over the files, taken in path order, each as its path, its length and its
/// bytes; the same set of files with the same contents always gives the same digest.
pub fn training_code_digest(mut files: Vec<(String, Vec<u8>)>) -> String {
    files.sort_by(|a, b| a.0.cmp(&b.0));
    let mut hasher = Sha256::new();
    for (path, bytes) in &files {
        hasher.update(path.as_bytes());
        hasher.update([0]);
        hasher.update((bytes.len() as u64).to_le_bytes());
        hasher.update(bytes);
    }
    hasher
        .finalize()
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}
