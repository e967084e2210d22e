//! Embeds which code this build is: the git revision, the tracked source files that differ from
//! it, and the training code's digest (see `src/code_identity.rs`), so that every record a
//! binary writes names the code that made it, whatever state the tree is in when it runs.

use std::path::{Path, PathBuf};
use std::process::Command;

#[path = "src/code_identity.rs"]
#[allow(dead_code)]
mod code_identity;

use code_identity::{training_code_digest, OUTSIDE_THE_CODE, TRAINING_CODE_PATHS};

fn git(root: &Path, args: &[&str]) -> Option<Vec<u8>> {
    Command::new("git")
        .arg("--no-optional-locks")
        .args(args)
        .current_dir(root)
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| o.stdout)
}

fn text(bytes: Vec<u8>) -> String {
    String::from_utf8_lossy(&bytes).trim().to_string()
}

fn nul_separated(bytes: &[u8]) -> Vec<String> {
    bytes
        .split(|b| *b == 0)
        .filter(|s| !s.is_empty())
        .map(|s| String::from_utf8_lossy(s).into_owned())
        .collect()
}

/// Every file under `path` (a file or a directory), relative to `root`.
fn walk(root: &Path, path: &Path, out: &mut Vec<String>) {
    let full = root.join(path);
    if full.is_file() {
        out.push(path.to_string_lossy().replace('\\', "/"));
    } else if let Ok(entries) = std::fs::read_dir(&full) {
        for entry in entries.flatten() {
            walk(root, &path.join(entry.file_name()), out);
        }
    }
}

fn main() {
    let root = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets it"));
    let revision = git(&root, &["rev-parse", "HEAD"]).map(text);
    let mut training_files: Vec<String> = Vec::new();
    let mut uncommitted: Vec<String> = Vec::new();
    match &revision {
        Some(_) => {
            // Tracked and untracked-but-not-ignored: a new file `train` compiles counts.
            let mut args = vec![
                "ls-files",
                "-z",
                "--cached",
                "--others",
                "--exclude-standard",
                "--",
            ];
            args.extend(TRAINING_CODE_PATHS);
            training_files = nul_separated(&git(&root, &args).unwrap_or_default());
            let excludes: Vec<String> = OUTSIDE_THE_CODE
                .iter()
                .map(|p| format!(":(exclude){p}"))
                .collect();
            let mut args = vec![
                "status",
                "--porcelain=v1",
                "-z",
                "--untracked-files=no",
                "--",
                ".",
            ];
            args.extend(excludes.iter().map(String::as_str));
            for entry in nul_separated(&git(&root, &args).unwrap_or_default()) {
                if let Some(path) = entry.get(3..) {
                    uncommitted.push(path.to_string());
                }
            }
            let mut args = vec!["ls-files", "-z", "--others", "--exclude-standard", "--"];
            args.extend(TRAINING_CODE_PATHS);
            uncommitted.extend(nul_separated(&git(&root, &args).unwrap_or_default()));
            uncommitted.sort();
            uncommitted.dedup();
            // A commit moves HEAD or its branch; the sources' own changes are watched below.
            for name in ["HEAD", "packed-refs"] {
                watch_git_path(&root, name);
            }
            if let Some(branch) = git(&root, &["symbolic-ref", "-q", "HEAD"]).map(text) {
                watch_git_path(&root, &branch);
            }
        }
        None => {
            for p in TRAINING_CODE_PATHS {
                walk(&root, Path::new(p), &mut training_files);
            }
            uncommitted.push("(not built from a git checkout)".into());
        }
    }
    let files: Vec<(String, Vec<u8>)> = training_files
        .into_iter()
        .filter_map(|p| std::fs::read(root.join(&p)).ok().map(|bytes| (p, bytes)))
        .collect();
    let digest = training_code_digest(files);
    // Every tracked source a commit could change: the dirty flag must follow them all (without
    // git, the training code alone).
    let watched = match git(&root, &["ls-tree", "-z", "--name-only", "HEAD"]) {
        Some(names) => nul_separated(&names),
        None => TRAINING_CODE_PATHS.iter().map(|p| p.to_string()).collect(),
    };
    for name in watched {
        if !OUTSIDE_THE_CODE.contains(&name.as_str()) && !name.ends_with(".md") {
            println!("cargo:rerun-if-changed={name}");
        }
    }
    let revision = revision.unwrap_or_else(|| "unknown".into());
    println!(
        "cargo:rustc-env=QTBENCH_LONG_VERSION={} (revision {revision}{}, training code {})",
        std::env::var("CARGO_PKG_VERSION").unwrap_or_default(),
        if uncommitted.is_empty() {
            String::new()
        } else {
            format!(" with {} uncommitted files", uncommitted.len())
        },
        &digest[..16]
    );
    println!("cargo:rustc-env=QTBENCH_GIT_REVISION={revision}");
    println!("cargo:rustc-env=QTBENCH_TRAINING_CODE={digest}");
    println!(
        "cargo:rustc-env=QTBENCH_UNCOMMITTED={}",
        uncommitted.join("\u{1f}")
    );
}

fn watch_git_path(root: &Path, name: &str) {
    if let Some(path) = git(root, &["rev-parse", "--git-path", name]).map(text) {
        let path = root.join(path);
        if path.exists() {
            println!("cargo:rerun-if-changed={}", path.display());
        }
    }
}
