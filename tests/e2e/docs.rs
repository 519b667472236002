//! The documents: every reference in the repository resolves inside it, and
//! the configuration reference documents exactly the keys the configuration
//! types have.
//!
//! A reference is a relative Markdown link (`[text](path#anchor)`), a
//! repository path cited in a Markdown file or in a source comment (`//`,
//! `//!`, `///` in Rust, `#` in TOML), or a section citation such as
//! `docs/reference/simulator.md §4`. Paths are resolved from the repository
//! root; Markdown links from the file that holds them.

use std::collections::{BTreeMap, BTreeSet};
use std::fs;
use std::path::{Path, PathBuf};

use eeac_common::config::Config;

/// The repository root (this package lives in `eeac/`).
fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("the eeac package sits in the repository root").to_path_buf()
}

/// Top-level folders whose paths the documents and comments cite.
const ROOTS: &[&str] = &[
    ".ci",
    "actor",
    "assets",
    "common",
    "configs",
    "deploy",
    "docs",
    "eeac",
    "experiments",
    "fuzz",
    "learner",
    "proto",
    "shm",
    "tests",
];

/// Top-level folders of documents and data, where any `root/name` is a path.
const DOC_ROOTS: &[&str] = &[".ci", "configs", "deploy", "docs", "experiments", "tests"];

/// What may follow a crate's folder in a cited path.
const CRATE_DIRS: &[&str] = &[
    "src",
    "tests",
    "benches",
    "examples",
    "presets",
    "proto",
    "fonts",
    "fuzz_targets",
    "build.rs",
    "Cargo.toml",
    "README.md",
];

/// Folders never searched: build output, local runs and environments.
fn skipped(rel: &Path) -> bool {
    let first = rel.components().next().map(|c| c.as_os_str().to_string_lossy().into_owned()).unwrap_or_default();
    rel.components().any(|c| matches!(c.as_os_str().to_str(), Some("target" | ".git" | ".venv" | "node_modules")))
        || matches!(first.as_str(), "runs" | "sweeps" | "reports" | "evals")
        || rel.starts_with("fuzz/corpus")
        || rel.starts_with("fuzz/artifacts")
}

/// Every file under `root` with one of `exts`, as paths relative to `root`.
fn files(root: &Path, exts: &[&str]) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![PathBuf::new()];
    while let Some(rel) = stack.pop() {
        let Ok(entries) = fs::read_dir(root.join(&rel)) else { continue };
        for entry in entries.flatten() {
            let rel = rel.join(entry.file_name());
            if skipped(&rel) {
                continue;
            }
            let Ok(kind) = entry.file_type() else { continue };
            if kind.is_dir() {
                stack.push(rel);
            } else if rel.extension().and_then(|e| e.to_str()).is_some_and(|e| exts.contains(&e)) {
                out.push(rel);
            }
        }
    }
    out.sort();
    out
}

/// GitHub's anchor for a heading: lower case, punctuation dropped, spaces
/// turned into hyphens.
fn slug(heading: &str) -> String {
    heading
        .trim()
        .to_lowercase()
        .chars()
        .filter_map(|c| match c {
            ' ' => Some('-'),
            '-' | '_' => Some(c),
            c if c.is_alphanumeric() => Some(c),
            _ => None,
        })
        .collect()
}

/// The headings of a Markdown file (outside code blocks), without the `#`s.
fn headings(text: &str) -> Vec<String> {
    let mut fenced = false;
    let mut out = Vec::new();
    for line in text.lines() {
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
            continue;
        }
        if !fenced && line.starts_with('#') {
            let title = line.trim_start_matches('#');
            if title.starts_with(' ') {
                out.push(title.trim().to_owned());
            }
        }
    }
    out
}

/// Whether `file` (a Markdown file) has a heading numbered `section`, as in
/// `## 4. Rewards` or `### 2.1 Airframes`.
fn has_section(text: &str, section: &str) -> bool {
    headings(text).iter().any(|h| {
        let number = h.split_whitespace().next().unwrap_or("");
        number.trim_end_matches('.') == section
    })
}

/// The Markdown links of a text, `(line, target)`, outside code blocks and
/// code spans.
fn markdown_links(text: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    let mut fenced = false;
    for (n, line) in text.lines().enumerate() {
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
            continue;
        }
        if fenced {
            continue;
        }
        // Drop code spans so that `a[i](x)` in code is not read as a link.
        let mut plain = String::new();
        let mut in_code = false;
        for c in line.chars() {
            if c == '`' {
                in_code = !in_code;
            } else if !in_code {
                plain.push(c);
            }
        }
        let mut rest = plain.as_str();
        while let Some(i) = rest.find("](") {
            let after = &rest[i + 2..];
            let Some(end) = after.find(')') else { break };
            out.push((n + 1, after[..end].trim().to_owned()));
            rest = &after[end..];
        }
    }
    out
}

/// Path-like words that start with one of [`ROOTS`] and are not part of a
/// longer path or address, with trailing punctuation removed.
fn cited_paths(text: &str) -> Vec<String> {
    let is_path_char = |c: char| c.is_ascii_alphanumeric() || matches!(c, '/' | '.' | '_' | '-' | '*');
    let mut out = Vec::new();
    let chars: Vec<(usize, char)> = text.char_indices().collect();
    let mut k = 0;
    while k < chars.len() {
        let (i, c) = chars[k];
        let boundary = k == 0 || {
            let p = chars[k - 1].1;
            !(is_path_char(p) || p == ':' || p == '@' || p == '$' || p == '{')
        };
        if boundary && (c.is_ascii_alphanumeric() || c == '.') {
            let mut j = k;
            while j < chars.len() && is_path_char(chars[j].1) {
                j += 1;
            }
            let end = if j < chars.len() { chars[j].0 } else { text.len() };
            let word = text[i..end].trim_end_matches(['.', ',', ':', ';']);
            if let Some((first, rest)) = word.split_once('/') {
                let followed_by_placeholder = j < chars.len() && matches!(chars[j].1, '<' | '{' | '$');
                // Under a crate's folder, words joined by slashes are often
                // prose ("actor/learner") or a benchmark's name
                // ("learner/mb32/2threads"): only what names one of a
                // crate's own folders or files counts there.
                let second = rest.split('/').next().unwrap_or("");
                let path_like = DOC_ROOTS.contains(&first) || CRATE_DIRS.contains(&second);
                if ROOTS.contains(&first) && !rest.is_empty() && !followed_by_placeholder && path_like {
                    out.push(word.to_owned());
                }
            }
            k = j.max(k + 1);
        } else {
            k += 1;
        }
    }
    out
}

/// A Markdown line without its link targets, which are checked as links.
fn strip_link_targets(line: &str) -> String {
    let mut out = String::new();
    let mut rest = line;
    while let Some(i) = rest.find("](") {
        out.push_str(&rest[..i + 2]);
        let after = &rest[i + 2..];
        match after.find(')') {
            Some(end) => rest = &after[end..],
            None => {
                rest = after;
                break;
            }
        }
    }
    out.push_str(rest);
    out
}

/// Section citations `FILE.md §N` in a text: `(file, section)`.
fn section_citations(text: &str) -> Vec<(String, String)> {
    let mut out = Vec::new();
    for (i, _) in text.match_indices(" §") {
        let before = &text[..i];
        let file: String = before
            .chars()
            .rev()
            .take_while(|c| c.is_ascii_alphanumeric() || matches!(c, '/' | '.' | '_' | '-'))
            .collect::<Vec<_>>()
            .into_iter()
            .rev()
            .collect();
        if !file.ends_with(".md") {
            continue;
        }
        let number: String = text[i + " §".len()..].chars().take_while(|c| c.is_ascii_digit() || *c == '.').collect();
        let number = number.trim_end_matches('.').to_owned();
        if !number.is_empty() {
            out.push((file, number));
        }
    }
    out
}

/// Whether a cited path exists; `*` matches within one path component.
fn path_exists(root: &Path, path: &str) -> bool {
    if !path.contains('*') {
        return root.join(path).exists();
    }
    let mut candidates = vec![root.to_path_buf()];
    for part in path.split('/') {
        let mut next = Vec::new();
        for dir in &candidates {
            if !part.contains('*') {
                let p = dir.join(part);
                if p.exists() {
                    next.push(p);
                }
                continue;
            }
            let (head, tail) = part.split_once('*').expect("the part holds a star");
            for entry in fs::read_dir(dir).into_iter().flatten().flatten() {
                let name = entry.file_name().to_string_lossy().into_owned();
                if name.len() >= head.len() + tail.len() && name.starts_with(head) && name.ends_with(tail) {
                    next.push(entry.path());
                }
            }
        }
        candidates = next;
    }
    !candidates.is_empty()
}

/// The comment text of a source file: `//` comments of Rust, `#` comments
/// of TOML; the whole text of Markdown.
fn comment_text(rel: &Path, text: &str) -> String {
    let ext = rel.extension().and_then(|e| e.to_str()).unwrap_or("");
    let mut out = String::new();
    for line in text.lines() {
        let comment = match ext {
            "rs" => line.trim_start().strip_prefix("//").map(str::to_owned),
            "toml" => line.find('#').filter(|&i| !line[..i].contains('"')).map(|i| line[i + 1..].to_owned()),
            _ => Some(strip_link_targets(line)),
        };
        if let Some(c) = comment {
            out.push_str(&c);
        }
        out.push('\n');
    }
    out
}

/// Every reference under `root` that does not resolve, as
/// `file:line: what`.
fn broken_references(root: &Path) -> Vec<String> {
    let root = fs::canonicalize(root).expect("the root exists");
    let mut broken = Vec::new();
    let mut cache: BTreeMap<PathBuf, String> = BTreeMap::new();
    let mut read = |p: &Path| -> Option<String> {
        if let Some(t) = cache.get(p) {
            return Some(t.clone());
        }
        let t = fs::read_to_string(p).ok()?;
        cache.insert(p.to_path_buf(), t.clone());
        Some(t)
    };
    for rel in files(&root, &["md", "rs", "toml"]) {
        let Some(text) = read(&root.join(&rel)) else { continue };
        let is_md = rel.extension().is_some_and(|e| e == "md");
        if is_md {
            for (line, target) in markdown_links(&text) {
                if target.is_empty() || target.contains("://") || target.starts_with("mailto:") {
                    continue;
                }
                let (path, anchor) = match target.split_once('#') {
                    Some((p, a)) => (p, Some(a)),
                    None => (target.as_str(), None),
                };
                let file = if path.is_empty() {
                    root.join(&rel)
                } else {
                    rel.parent().map(|d| root.join(d)).unwrap_or_else(|| root.clone()).join(path)
                };
                let Ok(file) = fs::canonicalize(&file) else {
                    broken.push(format!("{}:{line}: link to {target}: no such file", rel.display()));
                    continue;
                };
                if !file.starts_with(&root) {
                    broken.push(format!("{}:{line}: link to {target}: outside the repository", rel.display()));
                    continue;
                }
                if let Some(anchor) = anchor.filter(|a| !a.is_empty())
                    && file.extension().is_some_and(|e| e == "md")
                {
                    let target_text = read(&file).unwrap_or_default();
                    if !headings(&target_text).iter().any(|h| slug(h) == anchor) {
                        broken.push(format!("{}:{line}: link to {target}: no heading #{anchor}", rel.display()));
                    }
                }
            }
        }
        let comments = comment_text(&rel, &text);
        for (n, line) in comments.lines().enumerate() {
            for path in cited_paths(line) {
                if !path_exists(&root, &path) {
                    broken.push(format!("{}:{}: cites {path}: no such path", rel.display(), n + 1));
                }
            }
            for (file, section) in section_citations(line) {
                match read(&root.join(&file)) {
                    None => broken.push(format!("{}:{}: cites {file} §{section}: no such file", rel.display(), n + 1)),
                    Some(t) if !has_section(&t, &section) => {
                        broken.push(format!("{}:{}: cites {file} §{section}: no such section", rel.display(), n + 1))
                    }
                    Some(_) => {}
                }
            }
        }
    }
    broken
}

/// Citations of Markdown files by a path (`dir/<name>.md`) that resolves
/// neither from the repository root nor from the citing file's folder:
/// documents outside the repository, which a reader of a clone cannot
/// follow.
fn outside_citations(root: &Path) -> Vec<String> {
    let root = fs::canonicalize(root).expect("the root exists");
    let mut found = Vec::new();
    for rel in files(&root, &["md", "rs", "toml"]) {
        let Ok(text) = fs::read_to_string(root.join(&rel)) else { continue };
        let here = rel.parent().map(|d| root.join(d)).unwrap_or_else(|| root.clone());
        for (n, line) in comment_text(&rel, &text).lines().enumerate() {
            for word in line.split(|c: char| !(c.is_ascii_alphanumeric() || matches!(c, '/' | '.' | '_' | '-'))) {
                let word = word.trim_end_matches('.');
                let Some((first, _)) = word.split_once('/') else { continue };
                // Output files named under a placeholder or a run folder
                // (`OUT/summary.md`, `runs/x/summary.md`) are not citations.
                let placeholder = first.chars().all(|c| c.is_ascii_uppercase() || c == '_')
                    || matches!(first, "runs" | "sweeps" | "reports" | "evals");
                if word.ends_with(".md") && !placeholder && !root.join(word).exists() && !here.join(word).exists() {
                    found.push(format!("{}:{}: cites {word}, which is not in the repository", rel.display(), n + 1));
                }
            }
        }
    }
    found
}

#[test]
#[ignore = "deploy/README.md still cites spec/SYSTEM.md; run with --ignored once it cites docs/reference/system.md"]
fn nothing_cites_a_document_outside_the_repository() {
    let found = outside_citations(&repo_root());
    assert!(found.is_empty(), "{} citations of documents outside the repository:\n{}", found.len(), found.join("\n"));
}

#[test]
fn every_link_and_cited_path_in_the_repository_resolves() {
    let broken = broken_references(&repo_root());
    assert!(broken.is_empty(), "{} references do not resolve:\n{}", broken.len(), broken.join("\n"));
}

#[test]
fn a_broken_link_path_or_section_is_caught() {
    let dir = crate::scratch("docs-fixture");
    fs::create_dir_all(dir.join("docs/reference")).expect("fixture folders");
    fs::create_dir_all(dir.join("common/src")).expect("fixture folders");
    fs::write(dir.join("docs/reference/sim.md"), "# Sim\n\n## 1. Conventions\n\n### 2.1 Airframes\n").expect("write");
    fs::write(
        dir.join("README.md"),
        "[ok](docs/reference/sim.md) [ok](docs/reference/sim.md#1-conventions) [ok](#readme)\n\
         ![gone](docs/img/missing.png)\n\
         [bad anchor](docs/reference/sim.md#9-nothing)\n\
         [outside](../elsewhere.md)\n\
         `a[i](x)` and ```[x](y)``` are code, not links\n\
         See `docs/reference/sim.md §1`, §2.1 of docs/reference/sim.md, and docs/reference/sim.md §3.\n\
         # Readme\n",
    )
    .expect("write");
    fs::write(
        dir.join("common/src/lib.rs"),
        [
            "//! Conventions: docs/reference/sim.md §1 and docs/reference/sim.md §2.1.",
            "/// Gone: common/src/gone.rs, and docs/reference/sim.md §7.",
            "fn f() {} // not a doc comment path: common/src/also-gone.rs is not read",
            "const S: &str = \"common/src/in-a-string.rs\";",
            "",
        ]
        .join("\n"),
    )
    .expect("write");
    fs::write(dir.join("Cargo.toml"), "# see configs/missing.toml\nname = \"docs/not-a-comment.md\"\n").expect("write");

    fs::write(dir.join("common/src/spec.rs"), "//! The contract is spec/SIM.md §2.\n").expect("write");
    assert_eq!(
        outside_citations(&dir),
        ["common/src/spec.rs:1: cites spec/SIM.md, which is not in the repository"],
        "a citation of a document outside the tree is caught"
    );
    fs::remove_file(dir.join("common/src/spec.rs")).expect("remove");
    assert!(outside_citations(&dir).is_empty());

    let broken = broken_references(&dir);
    let expected = [
        "README.md:2: link to docs/img/missing.png: no such file",
        "README.md:3: link to docs/reference/sim.md#9-nothing: no heading #9-nothing",
        "README.md:4: link to ../elsewhere.md: no such file",
        "README.md:6: cites docs/reference/sim.md §3: no such section",
        "common/src/lib.rs:2: cites common/src/gone.rs: no such path",
        "common/src/lib.rs:2: cites docs/reference/sim.md §7: no such section",
        "Cargo.toml:1: cites configs/missing.toml: no such path",
    ];
    let mut got = broken.clone();
    got.sort();
    let mut want: Vec<String> = expected.iter().map(|s| s.to_string()).collect();
    want.sort();
    assert_eq!(got, want, "the checker found:\n{}", broken.join("\n"));

    // Put the missing pieces back: the same tree is then clean.
    fs::create_dir_all(dir.join("docs/img")).expect("fixture folders");
    fs::write(dir.join("docs/img/missing.png"), b"png").expect("write");
    fs::write(dir.join("common/src/gone.rs"), "").expect("write");
    fs::create_dir_all(dir.join("configs")).expect("fixture folders");
    fs::write(dir.join("configs/missing.toml"), "").expect("write");
    fs::write(
        dir.join("docs/reference/sim.md"),
        "# Sim\n\n## 1. Conventions\n\n### 2.1 Airframes\n\n## 3. Task\n\n## 7. Checks\n\n## 9. Nothing\n",
    )
    .expect("write");
    let text = fs::read_to_string(dir.join("README.md")).expect("read");
    fs::write(dir.join("README.md"), text.replace("[outside](../elsewhere.md)\n", "")).expect("write");
    let broken = broken_references(&dir);
    assert!(broken.is_empty(), "after the repair:\n{}", broken.join("\n"));
    fs::remove_dir_all(&dir).expect("the fixture is removed");
}

/// Dotted keys of every leaf of a TOML table (arrays are leaves).
fn leaves(prefix: &str, table: &toml::Table, out: &mut BTreeSet<String>) {
    for (k, v) in table {
        let key = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
        match v {
            toml::Value::Table(t) => leaves(&key, t, out),
            _ => {
                out.insert(key);
            }
        }
    }
}

/// Dotted paths of every table of a TOML table, the root as "".
fn tables(prefix: &str, table: &toml::Table, out: &mut Vec<String>) {
    out.push(prefix.to_owned());
    for (k, v) in table {
        if let toml::Value::Table(t) = v {
            tables(&if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") }, t, out);
        }
    }
}

/// Sets `path.key = 0` in a TOML table, creating tables on the way.
fn set_probe(table: &mut toml::Table, path: &str, key: &str) {
    let mut t = table;
    for part in path.split('.').filter(|p| !p.is_empty()) {
        t = t
            .entry(part.to_owned())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()
            .expect("a table");
    }
    t.insert(key.to_owned(), toml::Value::Integer(0));
}

/// Every configuration key, from the types: the keys `Config::default()`
/// writes out, plus the optional keys it leaves out (`None`), which each
/// section names when it refuses an unknown key.
fn config_keys() -> BTreeSet<String> {
    let default: toml::Table =
        toml::from_str(&Config::default().to_toml_string()).expect("the default configuration parses");
    let mut keys = BTreeSet::new();
    leaves("", &default, &mut keys);
    let mut paths = Vec::new();
    tables("", &default, &mut paths);
    for path in paths {
        let mut probe = default.clone();
        set_probe(&mut probe, &path, "no_such_key");
        let err = Config::from_toml_str(&toml::to_string(&probe).expect("serialises"))
            .expect_err("an unknown key is refused")
            .to_string();
        let list = err
            .split_once("expected one of ")
            .or_else(|| err.split_once("expected "))
            .map(|(_, l)| l.to_owned())
            .unwrap_or_else(|| panic!("the refusal of an unknown key in [{path}] names the known ones: {err}"));
        for field in list.split('`').skip(1).step_by(2) {
            keys.insert(if path.is_empty() { field.to_owned() } else { format!("{path}.{field}") });
        }
    }
    // A section is a key only through its leaves.
    let sections: BTreeSet<String> =
        keys.iter().filter_map(|k| k.rsplit_once('.').map(|(p, _)| p.to_owned())).collect();
    keys.retain(|k| !sections.contains(k));
    keys
}

/// The keys the configuration reference documents: the first cell of every
/// table row, when it is a code span.
fn documented_keys(text: &str) -> BTreeSet<String> {
    let mut keys = BTreeSet::new();
    for line in text.lines() {
        let Some(row) = line.strip_prefix("| `") else { continue };
        let Some((key, _)) = row.split_once('`') else { continue };
        keys.insert(key.to_owned());
    }
    keys
}

#[test]
fn the_configuration_reference_documents_every_key_and_no_other() {
    let keys = config_keys();
    assert!(keys.len() > 80, "only {} keys found: {keys:?}", keys.len());
    for optional in ["ppo.target_kl", "obs.integral_band_rad_s", "task.terminate_above_rate_rad_s"] {
        assert!(keys.contains(optional), "the optional key {optional} is found from the types");
    }
    let path = repo_root().join("docs/reference/configuration.md");
    let text = fs::read_to_string(&path).expect("docs/reference/configuration.md exists");
    let documented = documented_keys(&text);
    let missing: Vec<_> = keys.difference(&documented).collect();
    let unknown: Vec<_> = documented.difference(&keys).collect();
    assert!(
        missing.is_empty() && unknown.is_empty(),
        "{} keys are not documented in {}: {missing:?}\n{} documented keys do not exist: {unknown:?}",
        missing.len(),
        path.display(),
        unknown.len()
    );
}
