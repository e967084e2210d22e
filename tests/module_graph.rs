//! The workspace's module graph: no import circles inside any crate, and the agent crate's
//! layers depending one way only.
//!
//! Cargo already forbids circles between crates; inside a crate nothing does. This check reads
//! every library source file, finds each path it names (`use` trees and `crate::`, `super::`,
//! `self::` paths in code), resolves re-exports to the module that defines the item, and looks
//! for strongly connected components in the file-level graph. Inline test modules count as
//! part of their file, so a test reaching into a neighbour is an edge like any other.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// A module path inside one crate: `[]` is the crate root, `["ops", "linear"]` a file.
type ModPath = Vec<String>;

/// What one source file declares and names.
#[derive(Debug, Default)]
struct FileFacts {
    /// Every absolute path the file names (already made absolute against its module).
    paths: Vec<ModPath>,
    /// `pub use` re-exports: exported name → the absolute path it stands for.
    reexports: BTreeMap<String, ModPath>,
    /// Glob re-exports (`pub use x::*`): the absolute module paths.
    glob_reexports: Vec<ModPath>,
}

#[derive(Debug, Clone, PartialEq)]
enum Token {
    Ident(String),
    PathSep,
    Open,
    Close,
    Comma,
    Star,
    Semi,
    Other,
}

/// Strips comments, strings and character literals, then splits into the few tokens paths need.
fn tokenize(source: &str) -> Vec<Token> {
    let chars: Vec<char> = source.chars().collect();
    let mut tokens = Vec::new();
    let mut i = 0;
    while i < chars.len() {
        let c = chars[i];
        let next = chars.get(i + 1).copied();
        if c.is_whitespace() {
            i += 1;
        } else if c == '/' && next == Some('/') {
            while i < chars.len() && chars[i] != '\n' {
                i += 1;
            }
        } else if c == '/' && next == Some('*') {
            let mut depth = 0;
            while i < chars.len() {
                if chars[i] == '/' && chars.get(i + 1) == Some(&'*') {
                    depth += 1;
                    i += 2;
                } else if chars[i] == '*' && chars.get(i + 1) == Some(&'/') {
                    depth -= 1;
                    i += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    i += 1;
                }
            }
        } else if c == 'r' && (next == Some('"') || next == Some('#')) && raw_string_at(&chars, i) {
            i = skip_raw_string(&chars, i);
            tokens.push(Token::Other);
        } else if c == '"' {
            i += 1;
            while i < chars.len() && chars[i] != '"' {
                if chars[i] == '\\' {
                    i += 1;
                }
                i += 1;
            }
            i += 1;
            tokens.push(Token::Other);
        } else if c == '\'' {
            // A char literal ('a', '\n', '\u{..}') or a lifetime ('a): skip only the former.
            if next == Some('\\') {
                i += 2;
                while i < chars.len() && chars[i] != '\'' {
                    i += 1;
                }
                i += 1;
            } else if chars.get(i + 2) == Some(&'\'') {
                i += 3;
            } else {
                i += 1;
                while i < chars.len() && (chars[i].is_alphanumeric() || chars[i] == '_') {
                    i += 1;
                }
            }
            tokens.push(Token::Other);
        } else if c.is_alphabetic() || c == '_' {
            let start = i;
            while i < chars.len() && (chars[i].is_alphanumeric() || chars[i] == '_') {
                i += 1;
            }
            tokens.push(Token::Ident(chars[start..i].iter().collect()));
        } else if c.is_ascii_digit() {
            while i < chars.len()
                && (chars[i].is_alphanumeric() || chars[i] == '_' || chars[i] == '.')
            {
                i += 1;
            }
            tokens.push(Token::Other);
        } else {
            tokens.push(match (c, next) {
                (':', Some(':')) => {
                    i += 1;
                    Token::PathSep
                }
                ('{', _) => Token::Open,
                ('}', _) => Token::Close,
                (',', _) => Token::Comma,
                ('*', _) => Token::Star,
                (';', _) => Token::Semi,
                _ => Token::Other,
            });
            i += 1;
        }
    }
    tokens
}

fn raw_string_at(chars: &[char], i: usize) -> bool {
    let mut j = i + 1;
    while chars.get(j) == Some(&'#') {
        j += 1;
    }
    chars.get(j) == Some(&'"')
        && (i == 0 || !(chars[i - 1].is_alphanumeric() || chars[i - 1] == '_'))
}

fn skip_raw_string(chars: &[char], i: usize) -> usize {
    let mut j = i + 1;
    let mut hashes = 0;
    while chars[j] == '#' {
        hashes += 1;
        j += 1;
    }
    j += 1;
    loop {
        if j >= chars.len() {
            return j;
        }
        if chars[j] == '"' && (0..hashes).all(|h| chars.get(j + 1 + h) == Some(&'#')) {
            return j + 1 + hashes;
        }
        j += 1;
    }
}

/// Expands a `use` tree starting at `tokens[*at]` into its leaf paths, each with its alias
/// (`None` for a glob).
fn use_tree(
    tokens: &[Token],
    at: &mut usize,
    prefix: &[String],
    out: &mut Vec<(ModPath, Option<String>)>,
) {
    let mut path = prefix.to_vec();
    loop {
        match tokens.get(*at) {
            Some(Token::Ident(name)) if name == "as" => {
                *at += 1;
                let alias = match tokens.get(*at) {
                    Some(Token::Ident(a)) => a.clone(),
                    _ => String::from("_"),
                };
                *at += 1;
                out.push((path, Some(alias)));
                return;
            }
            Some(Token::Ident(name)) => {
                path.push(name.clone());
                *at += 1;
                if tokens.get(*at) == Some(&Token::PathSep) {
                    *at += 1;
                    continue;
                }
                if tokens.get(*at) == Some(&Token::Ident("as".into())) {
                    continue;
                }
                let alias = path.last().cloned();
                if path.last().map(String::as_str) == Some("self") {
                    path.pop();
                }
                let alias = alias
                    .filter(|a| a != "self")
                    .or_else(|| path.last().cloned());
                out.push((path, alias));
                return;
            }
            Some(Token::Star) => {
                *at += 1;
                out.push((path, None));
                return;
            }
            Some(Token::Open) => {
                *at += 1;
                loop {
                    match tokens.get(*at) {
                        Some(Token::Close) => {
                            *at += 1;
                            return;
                        }
                        Some(Token::Comma) => *at += 1,
                        None => return,
                        _ => use_tree(tokens, at, &path, out),
                    }
                }
            }
            _ => return,
        }
    }
}

/// Makes a path absolute against the module `here` (the file's module plus inline modules).
fn absolute(path: &[String], here: &[String], children: &BTreeSet<String>) -> Option<ModPath> {
    let first = path.first()?;
    match first.as_str() {
        "crate" => Some(path[1..].to_vec()),
        "self" => Some([here, &path[1..]].concat()),
        "super" => {
            let mut base = here.to_vec();
            let mut rest = path;
            while rest.first().map(String::as_str) == Some("super") {
                base.pop()?;
                rest = &rest[1..];
            }
            Some([base.as_slice(), rest].concat())
        }
        name if children.contains(name) => Some([here, path].concat()),
        _ => None,
    }
}

fn facts_of(source: &str, module: &[String]) -> FileFacts {
    let tokens = tokenize(source);
    let mut facts = FileFacts::default();
    // Children declared with `mod name;` and inline `mod name {`, by nesting depth.
    let children: BTreeSet<String> = tokens
        .windows(3)
        .filter_map(|w| match w {
            [Token::Ident(m), Token::Ident(name), Token::Semi | Token::Open] if m == "mod" => {
                Some(name.clone())
            }
            _ => None,
        })
        .collect();
    // Inline module stack: (name, brace depth at which it opened).
    let mut inline: Vec<(String, usize)> = Vec::new();
    let mut depth = 0usize;
    let mut i = 0;
    while i < tokens.len() {
        let here: ModPath = module
            .iter()
            .cloned()
            .chain(inline.iter().map(|(n, _)| n.clone()))
            .collect();
        match &tokens[i] {
            Token::Open => {
                depth += 1;
                i += 1;
            }
            Token::Close => {
                if inline.last().map(|(_, d)| *d) == Some(depth) {
                    inline.pop();
                }
                depth = depth.saturating_sub(1);
                i += 1;
            }
            Token::Ident(m) if m == "mod" => {
                if let (Some(Token::Ident(name)), Some(Token::Open)) =
                    (tokens.get(i + 1), tokens.get(i + 2))
                {
                    depth += 1;
                    inline.push((name.clone(), depth));
                    i += 3;
                } else {
                    i += 1;
                }
            }
            Token::Ident(u) if u == "use" => {
                let public = i > 0 && matches!(&tokens[i - 1], Token::Ident(p) if p == "pub")
                    || i > 3 && matches!(&tokens[i - 4], Token::Ident(p) if p == "pub");
                i += 1;
                if tokens.get(i) == Some(&Token::PathSep) {
                    i += 1;
                }
                let mut leaves = Vec::new();
                use_tree(&tokens, &mut i, &[], &mut leaves);
                for (path, alias) in leaves {
                    let Some(abs) = absolute(&path, &here, &children) else {
                        continue;
                    };
                    if public && inline.is_empty() {
                        match alias {
                            Some(name) => {
                                facts.reexports.insert(name, abs.clone());
                            }
                            None => facts.glob_reexports.push(abs.clone()),
                        }
                    }
                    facts.paths.push(abs);
                }
            }
            Token::Ident(first) => {
                // A path in code: `crate::a::b`, `super::x`, `self::y`, `child::z`.
                let preceded_by_sep = i > 0 && tokens[i - 1] == Token::PathSep;
                let mut path = vec![first.clone()];
                let mut j = i + 1;
                while tokens.get(j) == Some(&Token::PathSep) {
                    match tokens.get(j + 1) {
                        Some(Token::Ident(seg)) => {
                            path.push(seg.clone());
                            j += 2;
                        }
                        _ => break,
                    }
                }
                if !preceded_by_sep && path.len() > 1 {
                    if let Some(abs) = absolute(&path, &here, &children) {
                        facts.paths.push(abs);
                    }
                }
                i = j.max(i + 1);
            }
            _ => i += 1,
        }
    }
    facts
}

/// One crate's library sources: module path → facts.
struct Crate {
    name: String,
    files: BTreeMap<ModPath, FileFacts>,
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let mut entries: Vec<_> = std::fs::read_dir(dir)
        .expect("source folder")
        .map(|e| e.unwrap().path())
        .collect();
    entries.sort();
    for path in entries {
        if path.is_dir() {
            if path.file_name().unwrap() != "bin" {
                rust_files(&path, out);
            }
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

fn module_of(src: &Path, file: &Path) -> ModPath {
    let relative = file.strip_prefix(src).unwrap().with_extension("");
    let mut parts: ModPath = relative
        .iter()
        .map(|p| p.to_string_lossy().into_owned())
        .collect();
    if matches!(
        parts.last().map(String::as_str),
        Some("mod" | "lib" | "main")
    ) {
        parts.pop();
    }
    parts
}

fn load_crate(name: &str, src: &Path) -> Crate {
    let mut paths = Vec::new();
    rust_files(src, &mut paths);
    let files = paths
        .iter()
        .map(|file| {
            let module = module_of(src, file);
            let source = std::fs::read_to_string(file).expect("readable source");
            let facts = facts_of(&source, &module);
            (module, facts)
        })
        .collect();
    Crate {
        name: name.into(),
        files,
    }
}

impl Crate {
    /// The file that defines what `path` names, following re-exports.
    fn resolve(&self, path: &[String], hops: usize) -> Option<ModPath> {
        let file = (0..=path.len())
            .rev()
            .map(|n| path[..n].to_vec())
            .find(|p| self.files.contains_key(p))?;
        if hops > 16 || file.len() == path.len() {
            return Some(file);
        }
        let facts = &self.files[&file];
        let item = &path[file.len()];
        if let Some(target) = facts.reexports.get(item) {
            let target = [target.as_slice(), &path[file.len() + 1..]].concat();
            return self.resolve(&target, hops + 1).or(Some(file));
        }
        for glob in &facts.glob_reexports {
            let target = [glob.as_slice(), &path[file.len()..]].concat();
            if let Some(found) = self.resolve(&target, hops + 1) {
                if found != file && found.len() > glob.len() - 1 {
                    return Some(found);
                }
            }
        }
        Some(file)
    }

    /// File-level dependency edges, re-exports resolved; a file's own names and its
    /// re-export lines in `mod.rs`/`lib.rs` do not count.
    fn edges(&self) -> BTreeMap<ModPath, BTreeSet<ModPath>> {
        let mut edges: BTreeMap<ModPath, BTreeSet<ModPath>> = BTreeMap::new();
        for (module, facts) in &self.files {
            let set = edges.entry(module.clone()).or_default();
            let reexported: BTreeSet<&ModPath> = facts
                .reexports
                .values()
                .chain(facts.glob_reexports.iter())
                .collect();
            for path in &facts.paths {
                if reexported.contains(path) && path.starts_with(module) {
                    continue; // `pub use child::Item` is structure, not use
                }
                if let Some(target) = self.resolve(path, 0) {
                    if &target != module {
                        set.insert(target);
                    }
                }
            }
        }
        edges
    }
}

/// Strongly connected components with more than one file (Tarjan).
fn circles(edges: &BTreeMap<ModPath, BTreeSet<ModPath>>) -> Vec<Vec<ModPath>> {
    struct State<'a> {
        edges: &'a BTreeMap<ModPath, BTreeSet<ModPath>>,
        index: BTreeMap<&'a ModPath, usize>,
        low: BTreeMap<&'a ModPath, usize>,
        stack: Vec<&'a ModPath>,
        on_stack: BTreeSet<&'a ModPath>,
        found: Vec<Vec<ModPath>>,
    }
    fn visit<'a>(s: &mut State<'a>, v: &'a ModPath) {
        let n = s.index.len();
        s.index.insert(v, n);
        s.low.insert(v, n);
        s.stack.push(v);
        s.on_stack.insert(v);
        for w in s.edges.get(v).into_iter().flatten() {
            let Some((w, _)) = s.edges.get_key_value(w) else {
                continue;
            };
            if !s.index.contains_key(w) {
                visit(s, w);
                let low = s.low[w].min(s.low[v]);
                s.low.insert(v, low);
            } else if s.on_stack.contains(w) {
                let low = s.index[w].min(s.low[v]);
                s.low.insert(v, low);
            }
        }
        if s.low[v] == s.index[v] {
            let mut component = Vec::new();
            while let Some(w) = s.stack.pop() {
                s.on_stack.remove(w);
                component.push(w.clone());
                if w == v {
                    break;
                }
            }
            if component.len() > 1 {
                component.sort();
                s.found.push(component);
            }
        }
    }
    let mut s = State {
        edges,
        index: BTreeMap::new(),
        low: BTreeMap::new(),
        stack: Vec::new(),
        on_stack: BTreeSet::new(),
        found: Vec::new(),
    };
    for v in edges.keys() {
        if !s.index.contains_key(v) {
            visit(&mut s, v);
        }
    }
    s.found
}

fn workspace_crates() -> Vec<Crate> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    [
        ("qtbench", "src"),
        ("qtbench-envs", "envs/src"),
        ("qtbench-datasets", "datasets/src"),
        ("qtbench-agent", "agent/src"),
    ]
    .iter()
    .map(|(name, dir)| load_crate(name, &root.join(dir)))
    .collect()
}

fn show(path: &ModPath) -> String {
    if path.is_empty() {
        "crate".into()
    } else {
        path.join("::")
    }
}

#[test]
fn no_crate_has_an_import_circle() {
    let mut report = String::new();
    for krate in workspace_crates() {
        for circle in circles(&krate.edges()) {
            let names: Vec<String> = circle.iter().map(show).collect();
            report.push_str(&format!("{}: {}\n", krate.name, names.join(" <-> ")));
        }
    }
    assert!(report.is_empty(), "import circles:\n{report}");
}

/// The agent crate's layers, lowest first: a file may use its own layer and those before it.
const AGENT_LAYERS: [&str; 7] = ["runtime", "ops", "nets", "optim", "data", "eval", "methods"];

#[test]
fn the_agent_layers_depend_one_way() {
    let agent = workspace_crates()
        .into_iter()
        .find(|c| c.name == "qtbench-agent")
        .unwrap();
    let layer = |m: &ModPath| {
        m.first()
            .and_then(|top| AGENT_LAYERS.iter().position(|l| l == top))
    };
    let mut report = String::new();
    for (from, targets) in agent.edges() {
        if from.is_empty() {
            continue; // lib.rs only re-exports
        }
        let Some(own) = layer(&from) else {
            report.push_str(&format!("{} is in no layer\n", show(&from)));
            continue;
        };
        for to in targets
            .iter()
            .filter(|to| layer(to).is_none_or(|l| l > own))
        {
            report.push_str(&format!("{} uses {}\n", show(&from), show(to)));
        }
    }
    assert!(
        report.is_empty(),
        "layer order {AGENT_LAYERS:?} broken:\n{report}"
    );
}

#[test]
fn the_checker_finds_a_circle_through_a_reexport() {
    let mut files = BTreeMap::new();
    let module = |s: &str| -> ModPath {
        s.split("::")
            .filter(|p| !p.is_empty())
            .map(String::from)
            .collect()
    };
    files.insert(
        module(""),
        facts_of("pub mod a; pub mod b; pub use b::Thing;", &[]),
    );
    files.insert(
        module("a"),
        facts_of("use crate::Thing; pub struct Other;", &module("a")),
    );
    files.insert(
        module("b"),
        facts_of("pub struct Thing(super::a::Other);", &module("b")),
    );
    let krate = Crate {
        name: "toy".into(),
        files,
    };
    assert_eq!(
        circles(&krate.edges()),
        vec![vec![module("a"), module("b")]]
    );

    // The same two files without the back edge: no circle, and a string naming one is no edge.
    let mut files = BTreeMap::new();
    files.insert(
        module(""),
        facts_of("pub mod a; pub mod b; pub use b::Thing;", &[]),
    );
    files.insert(
        module("a"),
        facts_of("use crate::Thing; pub struct Other;", &module("a")),
    );
    files.insert(
        module("b"),
        facts_of("// super::a::Other\npub struct Thing(&'static str);\nconst X: &str = \"crate::a::Other\";", &module("b")),
    );
    let krate = Crate {
        name: "toy".into(),
        files,
    };
    assert!(circles(&krate.edges()).is_empty());
}
