//! The module graph of every crate of the workspace has no circle.
//!
//! Each crate's modules are read from its `src/` files (`a.rs` and
//! `a/mod.rs` are module `a`, `a/b.rs` is `a::b`); comments, string
//! literals and `#[cfg(test)] mod tests` blocks are left out, and so are
//! files named `tests.rs`: test code may reach anywhere. A module uses
//! another when its code names it through `crate::`, `super::` or
//! `self::`, in a path (`crate::a::b::f()`) or in a `use` tree
//! (`use crate::{a, b::{c, d}}`); a path through a re-export (`pub use
//! inner::Item`) leads to the module that defines the item.
//!
//! A module and the modules inside it form one room: children may use
//! their parent's shared items (`super::State`) and the parent calls its
//! children. What must point one way are the arrows between siblings, at
//! every level: a file of `a` using a file of `b`, where `a` and `b` are
//! children of the same parent, is an arrow `a -> b` of that parent's
//! graph, and no such graph may hold a circle.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Circles known today, each as `crate: module module ...` (the sibling
/// modules of one circle, sorted, `::`-joined paths). The check fails on any
/// other circle, and on an entry here that is no longer a circle, so that
/// it is removed as soon as the circle is broken.
const KNOWN_CIRCLES: &[&str] = &[];

/// A module path inside one crate (`[]` is the crate root).
type Module = Vec<String>;

/// The modules of one crate and what each one's code names.
struct Crate {
    /// Every module of the crate, with the file it is read from.
    files: BTreeMap<Module, String>,
    /// `(module, name) -> path`: what a name a module imports stands for
    /// (`use a::b as c` in the root makes `crate::c::X` the path `a::b::X`).
    aliases: BTreeMap<(Module, String), Vec<String>>,
    /// Per module, the paths its code names, resolved to absolute segment
    /// lists (`crate::a::b::C` is `[a, b, C]`).
    paths: BTreeMap<Module, Vec<Vec<String>>>,
}

/// A file's path below `src/` as a module path, or `None` for a file that
/// holds only tests, or that is a crate root of its own (`bin/`).
fn module_of(relative: &str) -> Option<Module> {
    let relative = relative.strip_suffix(".rs")?;
    let mut parts: Vec<String> = relative.split('/').map(str::to_owned).collect();
    if parts.first().is_some_and(|p| p == "bin") || parts.iter().any(|p| p == "tests") {
        return None;
    }
    if parts == ["lib"] || parts == ["main"] {
        return Some(Vec::new());
    }
    if parts.last().is_some_and(|p| p == "mod") {
        parts.pop();
    }
    Some(parts)
}

/// The text of a source file without comments, string and character
/// literals (each replaced by a space), and without its
/// `#[cfg(test)] mod tests` block.
fn code_of(text: &str) -> String {
    let text = match text.find("#[cfg(test)]\nmod tests") {
        Some(at) => &text[..at],
        None => text,
    };
    let chars: Vec<char> = text.chars().collect();
    let mut out = String::with_capacity(text.len());
    let mut i = 0;
    while i < chars.len() {
        let (c, next) = (chars[i], chars.get(i + 1).copied());
        if c == '/' && next == Some('/') {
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
            out.push(' ');
        } else if c == 'r' && (next == Some('#') || next == Some('"')) && !ident_before(&chars, i) {
            // A raw string: r"..." or r#"..."#.
            let mut j = i + 1;
            let mut hashes = 0;
            while chars.get(j) == Some(&'#') {
                hashes += 1;
                j += 1;
            }
            if chars.get(j) != Some(&'"') {
                out.push(c);
                i += 1;
                continue;
            }
            j += 1;
            while j < chars.len() {
                if chars[j] == '"' && (0..hashes).all(|h| chars.get(j + 1 + h) == Some(&'#')) {
                    j += 1 + hashes;
                    break;
                }
                j += 1;
            }
            out.push(' ');
            i = j;
        } else if c == '"' {
            i += 1;
            while i < chars.len() && chars[i] != '"' {
                i += if chars[i] == '\\' { 2 } else { 1 };
            }
            i += 1;
            out.push(' ');
        } else if c == '\'' {
            // A character literal ('x', '\n', '"'), or a lifetime ('a).
            if next == Some('\\') {
                i += 2;
                while i < chars.len() && chars[i] != '\'' {
                    i += 1;
                }
                i += 1;
                out.push(' ');
            } else if chars.get(i + 2) == Some(&'\'') {
                i += 3;
                out.push(' ');
            } else {
                out.push(c);
                i += 1;
            }
        } else {
            out.push(c);
            i += 1;
        }
    }
    out
}

/// Whether the character before `i` continues an identifier (so an `r`
/// at `i` is not the start of a raw string).
fn ident_before(chars: &[char], i: usize) -> bool {
    i > 0 && (chars[i - 1].is_alphanumeric() || chars[i - 1] == '_')
}

/// The tokens of code: identifiers, `::`, and single punctuation
/// characters; white space dropped.
fn tokens(code: &str) -> Vec<String> {
    let chars: Vec<char> = code.chars().collect();
    let mut out = Vec::new();
    let mut i = 0;
    while i < chars.len() {
        let c = chars[i];
        if c.is_alphanumeric() || c == '_' {
            let start = i;
            while i < chars.len() && (chars[i].is_alphanumeric() || chars[i] == '_') {
                i += 1;
            }
            out.push(chars[start..i].iter().collect());
        } else if c == ':' && chars.get(i + 1) == Some(&':') {
            out.push("::".to_owned());
            i += 2;
        } else {
            if !c.is_whitespace() {
                out.push(c.to_string());
            }
            i += 1;
        }
    }
    out
}

/// A path a `use` tree names, and the name it binds (`None` for a glob).
type Import = (Vec<String>, Option<String>);

/// Expands the `use` tree that starts at `tokens[*at]` into its paths,
/// each prefixed by `prefix`; `*at` ends after the tree.
fn use_tree(tokens: &[String], at: &mut usize, prefix: &[String], out: &mut Vec<Import>) {
    let mut path = prefix.to_vec();
    loop {
        match tokens.get(*at).map(String::as_str) {
            Some("{") => {
                *at += 1;
                loop {
                    use_tree(tokens, at, &path, out);
                    match tokens.get(*at).map(String::as_str) {
                        Some(",") => {
                            *at += 1;
                            if tokens.get(*at).map(String::as_str) == Some("}") {
                                *at += 1;
                                return;
                            }
                        }
                        Some("}") => {
                            *at += 1;
                            return;
                        }
                        _ => return,
                    }
                }
            }
            Some("*") => {
                *at += 1;
                out.push((path, None));
                return;
            }
            Some(word) if is_ident(word) => {
                // `self` inside a group names the group's prefix itself.
                if word != "self" || path.is_empty() {
                    path.push(word.to_owned());
                }
                *at += 1;
                match tokens.get(*at).map(String::as_str) {
                    Some("::") => *at += 1,
                    Some("as") => {
                        let name = tokens.get(*at + 1).cloned();
                        *at += 2;
                        out.push((path, name));
                        return;
                    }
                    _ => {
                        let name = path.last().cloned();
                        out.push((path, name));
                        return;
                    }
                }
            }
            _ => {
                let name = path.last().cloned();
                out.push((path, name));
                return;
            }
        }
    }
}

/// Whether a token is an identifier.
fn is_ident(token: &str) -> bool {
    token.chars().next().is_some_and(|c| c.is_alphabetic() || c == '_')
}

/// The paths a module's code names, as written: every `use` tree, and
/// every path outside one that starts with `crate`, `super` or `self`.
/// The second list holds the imports, with the names they bind.
fn written_paths(code: &str) -> (Vec<Vec<String>>, Vec<Import>) {
    let tokens = tokens(code);
    let (mut all, mut imports) = (Vec::new(), Vec::new());
    let mut i = 0;
    while i < tokens.len() {
        let token = tokens[i].as_str();
        let after_separator = i == 0 || tokens[i - 1] != "::";
        if token == "use" && after_separator {
            let mut at = i + 1;
            let mut paths = Vec::new();
            use_tree(&tokens, &mut at, &[], &mut paths);
            all.extend(paths.iter().map(|(p, _)| p.clone()));
            imports.extend(paths);
            i = at;
        } else if matches!(token, "crate" | "super" | "self")
            && after_separator
            && tokens.get(i + 1).is_some_and(|t| t == "::")
        {
            let mut path = vec![token.to_owned()];
            let mut at = i + 1;
            while tokens.get(at).is_some_and(|t| t == "::") && tokens.get(at + 1).is_some_and(|t| is_ident(t)) {
                path.push(tokens[at + 1].clone());
                at += 2;
            }
            all.push(path);
            i = at;
        } else {
            i += 1;
        }
    }
    (all, imports)
}

/// A written path as absolute segments, seen from `module`; `None` for a
/// path into another crate. A bare first segment names a module only when
/// it is a child of `module`.
fn absolute(path: &[String], module: &Module, modules: &BTreeSet<Module>) -> Option<Vec<String>> {
    let mut here = module.clone();
    let mut rest = path;
    match rest.first().map(String::as_str) {
        Some("crate") => {
            here.clear();
            rest = &rest[1..];
        }
        Some("self") => rest = &rest[1..],
        Some("super") => {
            while rest.first().is_some_and(|s| s == "super") {
                here.pop();
                rest = &rest[1..];
            }
        }
        Some(first) => {
            let mut child = module.clone();
            child.push(first.to_owned());
            if !modules.contains(&child) {
                return None;
            }
        }
        None => return None,
    }
    here.extend(rest.iter().cloned());
    Some(here)
}

impl Crate {
    /// Reads a crate from `(path below src/, text)` pairs.
    fn read(sources: &[(String, String)]) -> Crate {
        let mut files = BTreeMap::new();
        let mut codes = BTreeMap::new();
        for (relative, text) in sources {
            if let Some(module) = module_of(relative) {
                files.insert(module.clone(), relative.clone());
                codes.insert(module, code_of(text));
            }
        }
        let modules: BTreeSet<Module> = files.keys().cloned().collect();
        let mut aliases = BTreeMap::new();
        let mut paths = BTreeMap::new();
        for (module, code) in &codes {
            let (all, imports) = written_paths(code);
            for (path, name) in imports {
                if let (Some(path), Some(name)) = (absolute(&path, module, &modules), name) {
                    aliases.insert((module.clone(), name), path);
                }
            }
            paths.insert(module.clone(), all.iter().filter_map(|p| absolute(p, module, &modules)).collect());
        }
        Crate { files, aliases, paths }
    }

    /// Reads the crate whose sources are under `src`.
    fn read_dir(src: &Path) -> Crate {
        let mut sources = Vec::new();
        let mut stack = vec![src.to_path_buf()];
        while let Some(dir) = stack.pop() {
            for entry in std::fs::read_dir(&dir).unwrap_or_else(|e| panic!("cannot list {}: {e}", dir.display())) {
                let path = entry.expect("a directory entry").path();
                if path.is_dir() {
                    stack.push(path);
                } else if path.extension().is_some_and(|e| e == "rs") {
                    let relative = path.strip_prefix(src).expect("below src").to_string_lossy().replace('\\', "/");
                    let text = std::fs::read_to_string(&path).expect("a readable source file");
                    sources.push((relative, text));
                }
            }
        }
        Crate::read(&sources)
    }

    /// The module a resolved path leads to: the modules it walks down,
    /// through the names that modules import (`pub use inner::Item`, `use
    /// a::b as c`), as far as they go.
    fn target(&self, path: &[String]) -> Module {
        let mut module: Module = Vec::new();
        let mut rest: Vec<String> = path.to_vec();
        // Imports that name one another (which the compiler refuses) end
        // the walk where they meet again.
        let mut followed = BTreeSet::new();
        while let Some(segment) = rest.first().cloned() {
            let mut child = module.clone();
            child.push(segment.clone());
            if self.files.contains_key(&child) {
                module = child;
                rest.remove(0);
            } else if let Some(to) = self.aliases.get(&(module.clone(), segment.clone())) {
                if !followed.insert((module.clone(), segment)) {
                    break;
                }
                rest = to.iter().chain(&rest[1..]).cloned().collect();
                module.clear();
            } else {
                break;
            }
        }
        module
    }

    /// The arrows of the crate: `(from, to, what)` per sibling pair, where
    /// `from` and `to` are children of one parent (the modules themselves
    /// or the ancestors of the files that use one another) and `what` says
    /// which file named which path.
    fn arrows(&self) -> BTreeMap<(Module, Module), String> {
        let mut arrows = BTreeMap::new();
        for (from, paths) in &self.paths {
            for path in paths {
                let to = self.target(path);
                let common = from.iter().zip(&to).take_while(|(a, b)| a == b).count();
                if common == from.len() || common == to.len() {
                    continue; // the same module, an ancestor or a descendant
                }
                let key = (from[..=common].to_vec(), to[..=common].to_vec());
                arrows.entry(key).or_insert_with(|| format!("{} names {}", self.files[from], path.join("::")));
            }
        }
        arrows
    }

    /// The circles of the crate: each a set of sibling modules that reach
    /// one another, with the arrows that tie them.
    fn circles(&self) -> Vec<(BTreeSet<Module>, Vec<String>)> {
        let arrows = self.arrows();
        let mut graph: BTreeMap<Module, BTreeSet<Module>> = BTreeMap::new();
        for (from, to) in arrows.keys() {
            graph.entry(from.clone()).or_default().insert(to.clone());
            graph.entry(to.clone()).or_default();
        }
        let reach = |start: &Module| -> BTreeSet<Module> {
            let mut seen = BTreeSet::new();
            let mut stack = vec![start.clone()];
            while let Some(m) = stack.pop() {
                for next in &graph[&m] {
                    if seen.insert(next.clone()) {
                        stack.push(next.clone());
                    }
                }
            }
            seen
        };
        let reaches: BTreeMap<&Module, BTreeSet<Module>> = graph.keys().map(|m| (m, reach(m))).collect();
        let mut circles: Vec<(BTreeSet<Module>, Vec<String>)> = Vec::new();
        for m in graph.keys() {
            if !reaches[m].contains(m) || circles.iter().any(|(c, _)| c.contains(m)) {
                continue;
            }
            let members: BTreeSet<Module> =
                graph.keys().filter(|o| reaches[m].contains(*o) && reaches[*o].contains(m)).cloned().collect();
            let ties = arrows
                .iter()
                .filter(|((a, b), _)| members.contains(a) && members.contains(b))
                .map(|((a, b), what)| format!("{} -> {} ({what})", a.join("::"), b.join("::")))
                .collect();
            circles.push((members, ties));
        }
        circles
    }
}

/// A circle as [`KNOWN_CIRCLES`] writes it.
fn label(krate: &str, members: &BTreeSet<Module>) -> String {
    let names: Vec<String> = members.iter().map(|m| m.join("::")).collect();
    format!("{krate}: {}", names.join(" "))
}

/// The member crates of the workspace: `(name, src directory)`.
fn workspace_crates() -> Vec<(String, PathBuf)> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let manifest = std::fs::read_to_string(root.join("Cargo.toml")).expect("the workspace manifest");
    let table: toml::Table = toml::from_str(&manifest).expect("the workspace manifest is TOML");
    let members = table["workspace"]["members"].as_array().expect("workspace.members is a list");
    members
        .iter()
        .map(|m| {
            let name = m.as_str().expect("a member is a path").to_owned();
            let src = root.join(&name).join("src");
            (name, src)
        })
        .collect()
}

/// The circles of sources given as `(path below src/, text)` pairs.
fn circles_of(sources: &[(&str, &str)]) -> Vec<String> {
    let sources: Vec<(String, String)> = sources.iter().map(|(p, t)| ((*p).to_owned(), (*t).to_owned())).collect();
    Crate::read(&sources).circles().iter().map(|(m, _)| label("x", m)).collect()
}

#[test]
fn the_module_graph_of_every_crate_has_no_circle() {
    let crates = workspace_crates();
    assert!(crates.len() >= 6, "{crates:?}");
    let mut found = BTreeSet::new();
    let mut unexpected = Vec::new();
    for (name, src) in &crates {
        let krate = Crate::read_dir(src);
        assert!(krate.files.len() > 1 || name == "proto", "{name}: only {} modules read", krate.files.len());
        for (members, ties) in krate.circles() {
            let label = label(name, &members);
            if !KNOWN_CIRCLES.contains(&label.as_str()) {
                unexpected.push(format!("{label}\n    {}", ties.join("\n    ")));
            }
            found.insert(label);
        }
    }
    assert!(unexpected.is_empty(), "module circles:\n  {}", unexpected.join("\n  "));
    let gone: Vec<&&str> = KNOWN_CIRCLES.iter().filter(|c| !found.contains(**c)).collect();
    assert!(gone.is_empty(), "{gone:?} is no longer a circle: remove it from KNOWN_CIRCLES");
}

#[test]
fn a_circle_through_a_use_group_is_found() {
    let circles = circles_of(&[
        ("lib.rs", "mod a;\nmod b;\nmod c;\n"),
        ("a.rs", "use crate::{b, c::Thing};\nfn f() { b::g(); }\n"),
        ("b.rs", "pub fn g() {}\n"),
        ("c.rs", "pub struct Thing;\nfn h() { crate::a::f(); }\n"),
    ]);
    assert_eq!(circles, ["x: a c"]);
}

#[test]
fn nested_groups_super_paths_and_re_exports_are_read() {
    // `top::x` reaches `low` through a nested group and a re-export of its
    // parent; `low` reaches `top` through `super::super`.
    let circles = circles_of(&[
        ("lib.rs", "mod low;\nmod top;\n"),
        ("top/mod.rs", "mod x;\n"),
        ("top/x.rs", "use crate::{low::{self, Item as I}};\n"),
        ("low.rs", "mod inner;\npub use inner::Item;\n"),
        ("low/inner.rs", "pub struct Item;\nfn f() { let _ = super::super::top::marker; }\n"),
    ]);
    assert_eq!(circles, ["x: low top"]);
}

#[test]
fn children_using_their_parent_and_comments_make_no_circle() {
    let circles = circles_of(&[
        ("lib.rs", "pub mod service;\npub use service::Shared;\n"),
        ("service.rs", "mod rpc;\npub struct Shared;\nfn f() { rpc::g(); }\n"),
        ("service/rpc.rs", "use super::Shared;\nuse crate::Shared as S;\npub fn g() {}\n"),
        ("other.rs", "// crate::service::f\nconst A: &str = \"crate::service\";\nconst B: char = '\"';\n"),
        ("more.rs", "use crate::other;\n#[cfg(test)]\nmod tests {\n    use crate::more;\n}\n"),
    ]);
    assert!(circles.is_empty(), "{circles:?}");
}

#[test]
fn both_circles_of_the_past_are_caught_when_put_back() {
    // `common` as it was: the metrics imported the environment's step record.
    let common = Path::new(env!("CARGO_MANIFEST_DIR")).join("../common/src");
    let mut sources: Vec<(String, String)> = ["lib.rs", "config.rs", "env.rs", "metrics.rs"]
        .iter()
        .map(|f| ((*f).to_owned(), std::fs::read_to_string(common.join(f)).expect("a common source")))
        .collect();
    assert!(Crate::read(&sources).circles().is_empty());
    assert!(sources[2].1.contains("use crate::metrics::StepInfo;\n"));
    sources[2].1 = sources[2].1.replace("use crate::metrics::StepInfo;\n", "");
    sources[3].1.insert_str(0, "use crate::env::StepInfo;\n");
    let circles: Vec<String> = Crate::read(&sources).circles().iter().map(|(m, _)| label("common", m)).collect();
    assert_eq!(circles, ["common: config env metrics"]);
    // `eeac`'s export: the command's file held the model its writers use.
    let circles = circles_of(&[
        ("main.rs", "mod csource;\nmod export;\nmod onnx;\n"),
        ("export.rs", "use crate::{csource, onnx};\npub struct PolicyModel;\n"),
        ("csource.rs", "use crate::export::PolicyModel;\n"),
        ("onnx.rs", "use crate::export::PolicyModel;\n"),
    ]);
    assert_eq!(circles, ["x: csource export onnx"]);
}
