//! The module layering of docs/design.md §2, checked on the sources at every `cargo test`.
//!
//! The layers are read from the design page itself (its lines `layer N  module module ...`), so
//! the page and the check cannot drift apart. Every path into another top-level module in a
//! module's non-test code — `crate::X`, `crate::{X, Y::Z}`, and `super::` chains that climb to
//! the crate root — must name a module of the same or a lower layer, every module must have a
//! layer, and the module graph must have no cycle. Comments and `#[cfg(test)] mod NAME { ... }`
//! tails are skipped, and so are files named `tests.rs`.
//!
//! `cargo test --test layers -- --nocapture` also prints the graph (module -> modules it uses).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The top-level modules: `src/X.rs` and `src/X/mod.rs`, without `lib` and `main`.
fn top_level_modules() -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    for e in std::fs::read_dir(root().join("src")).expect("src/ is readable") {
        let p = e.expect("directory entry").path();
        let name = p.file_stem().and_then(|s| s.to_str()).unwrap_or("");
        let is_mod = if p.is_dir() {
            p.join("mod.rs").is_file()
        } else {
            p.extension().is_some_and(|x| x == "rs")
        };
        if is_mod && name != "lib" && name != "main" {
            out.insert(name.to_string());
        }
    }
    out
}

/// Layers bottom up from the text of docs/design.md: on each line `layer N  a  b  description`,
/// the leading words that are top-level modules.
fn layers_of(design: &str, modules: &BTreeSet<String>) -> Vec<(usize, Vec<String>)> {
    let mut out = Vec::new();
    for line in design.lines() {
        let Some(rest) = line.trim_start().strip_prefix("layer ") else {
            continue;
        };
        let mut words = rest.split_whitespace();
        let Some(n) = words.next().and_then(|w| w.parse::<usize>().ok()) else {
            continue;
        };
        let names: Vec<String> = words
            .take_while(|w| modules.contains(*w))
            .map(str::to_string)
            .collect();
        if !names.is_empty() {
            out.push((n, names));
        }
    }
    out.sort();
    out
}

fn design_layers() -> BTreeMap<String, usize> {
    let design = std::fs::read_to_string(root().join("docs/design.md")).expect("docs/design.md");
    let mut map = BTreeMap::new();
    for (n, names) in layers_of(&design, &top_level_modules()) {
        for m in names {
            assert!(
                map.insert(m.clone(), n).is_none(),
                "{m} is in two layers of docs/design.md"
            );
        }
    }
    map
}

/// Non-test code of a file: without an inline `#[cfg(test)] mod NAME { ... }` tail (the rest of
/// the file from there) and without `//` comments.
fn code_of(text: &str) -> String {
    let mut head = text;
    for (i, _) in text.match_indices("#[cfg(test)]") {
        let after = text[i + "#[cfg(test)]".len()..].trim_start();
        let is_inline_mod = after.strip_prefix("mod ").is_some_and(|r| {
            let r = r.trim_start_matches(|c: char| c.is_ascii_alphanumeric() || c == '_');
            r.trim_start().starts_with('{')
        });
        if is_inline_mod {
            head = &text[..i];
            break;
        }
    }
    head.lines()
        .map(|l| l.split("//").next().unwrap_or(""))
        .collect::<Vec<_>>()
        .join("\n")
}

fn ident(s: &str) -> String {
    s.chars()
        .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
        .collect()
}

/// The first segments named by a path tail that starts just after `crate::` (or after enough
/// `super::` to reach the crate root): `X` for `X::...`, and every item's first segment for a
/// group `{X::a, Y, ...}`.
fn first_segments(rest: &str, out: &mut BTreeSet<String>) {
    let rest = rest.trim_start();
    if let Some(group) = rest.strip_prefix('{') {
        let mut depth = 0usize;
        let mut start = 0;
        for (i, c) in group.char_indices() {
            match c {
                '{' => depth += 1,
                '}' if depth == 0 => {
                    let name = ident(group[start..i].trim_start());
                    if !name.is_empty() {
                        out.insert(name);
                    }
                    return;
                }
                '}' => depth -= 1,
                ',' if depth == 0 => {
                    let name = ident(group[start..i].trim_start());
                    if !name.is_empty() {
                        out.insert(name);
                    }
                    start = i + 1;
                }
                _ => {}
            }
        }
    } else {
        let name = ident(rest);
        if !name.is_empty() && name != "self" {
            out.insert(name);
        }
    }
}

/// Top-level modules named by the code of the file at module path `module_path` (e.g.
/// `["mesh", "io", "ply"]` for src/mesh/io/ply.rs or src/mesh/io/ply/mod.rs).
fn crate_paths(code: &str, module_path: &[String]) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    for (i, _) in code.match_indices("crate::") {
        let before = code[..i].chars().next_back();
        if before.is_some_and(|c| c.is_ascii_alphanumeric() || c == '_' || c == '$') {
            continue; // `my_crate::` or `$crate::`
        }
        first_segments(&code[i + "crate::".len()..], &mut out);
    }
    let mut i = 0;
    while let Some(j) = code[i..].find("super::") {
        let at = i + j;
        let before = code[..at].chars().next_back();
        if before.is_some_and(|c| c.is_ascii_alphanumeric() || c == '_' || c == ':') {
            i = at + 1;
            continue; // inside a longer path; the chain's first `super::` was counted
        }
        let mut rest = &code[at..];
        let mut ups = 0;
        while let Some(r) = rest.strip_prefix("super::") {
            ups += 1;
            rest = r;
        }
        if ups >= module_path.len() {
            first_segments(rest, &mut out);
        }
        i = at + "super::".len() * ups;
    }
    out
}

fn collect(dir: &Path, files: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).expect("src/ is readable") {
        let p = e.expect("directory entry").path();
        if p.is_dir() {
            collect(&p, files);
        } else if p.extension().is_some_and(|x| x == "rs")
            && p.file_name().is_some_and(|n| n != "tests.rs")
        {
            files.push(p);
        }
    }
}

/// Module path of a source file: src/a/b.rs and src/a/b/mod.rs are `["a", "b"]`.
fn module_path(rel: &Path) -> Vec<String> {
    let mut parts: Vec<String> = rel
        .components()
        .filter_map(|c| c.as_os_str().to_str().map(str::to_string))
        .collect();
    if let Some(last) = parts.pop()
        && last != "mod.rs"
    {
        parts.push(last.trim_end_matches(".rs").to_string());
    }
    parts
}

fn module_graph() -> BTreeMap<String, BTreeSet<String>> {
    let src = root().join("src");
    let modules = top_level_modules();
    let mut files = Vec::new();
    collect(&src, &mut files);
    let mut graph: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for f in files {
        let rel = f.strip_prefix(&src).expect("under src");
        let path = module_path(rel);
        let Some(module) = path.first().cloned() else {
            continue;
        };
        if module == "lib" || module == "main" {
            continue;
        }
        let text = std::fs::read_to_string(&f).expect("source is UTF-8");
        let deps = graph.entry(module.clone()).or_default();
        for m in crate_paths(&code_of(&text), &path) {
            if m != module && modules.contains(&m) {
                deps.insert(m);
            }
        }
    }
    graph
}

#[test]
fn every_module_has_a_layer_and_no_import_runs_upward() {
    let layers = design_layers();
    let graph = module_graph();
    let mut bad = Vec::new();
    for (from, deps) in &graph {
        let Some(lf) = layers.get(from) else {
            bad.push(format!("{from}: not in any layer of docs/design.md"));
            continue;
        };
        println!("layer {lf} {from} -> {deps:?}");
        for to in deps {
            match layers.get(to) {
                Some(lt) if lt > lf => bad.push(format!(
                    "{from} (layer {lf}) -> {to} (layer {lt}) runs upward"
                )),
                None => bad.push(format!("{from} -> {to}: {to} is not in any layer")),
                _ => {}
            }
        }
    }
    assert!(bad.is_empty(), "layering violations:\n{}", bad.join("\n"));
}

#[test]
fn the_module_graph_has_no_cycle() {
    let graph = module_graph();
    // Kahn's algorithm: whatever cannot be removed lies on a cycle.
    let mut indegree: BTreeMap<&str, usize> = graph.keys().map(|k| (k.as_str(), 0)).collect();
    for deps in graph.values() {
        for d in deps {
            if let Some(n) = indegree.get_mut(d.as_str()) {
                *n += 1;
            }
        }
    }
    let mut ready: Vec<&str> = indegree
        .iter()
        .filter(|(_, n)| **n == 0)
        .map(|(k, _)| *k)
        .collect();
    let mut removed = 0;
    while let Some(m) = ready.pop() {
        removed += 1;
        for d in &graph[m] {
            if let Some(n) = indegree.get_mut(d.as_str()) {
                *n -= 1;
                if *n == 0 {
                    ready.push(d.as_str());
                }
            }
        }
    }
    let on_cycle: Vec<&str> = indegree
        .iter()
        .filter(|(_, n)| **n > 0)
        .map(|(k, _)| *k)
        .collect();
    assert_eq!(
        removed,
        graph.len(),
        "modules on an import cycle: {on_cycle:?}"
    );
}

#[test]
fn the_design_page_gives_every_module_a_layer() {
    let layers = design_layers();
    let missing: Vec<String> = top_level_modules()
        .into_iter()
        .filter(|m| !layers.contains_key(m))
        .collect();
    assert!(
        missing.is_empty(),
        "no layer in docs/design.md: {missing:?}"
    );
    assert_eq!(layers.get("linalg"), Some(&0));
    assert!(layers["cli"] > layers["pipeline"]);
}

#[test]
fn the_checker_sees_planted_upward_imports() {
    let code = code_of(
        "#[cfg(test)]\nmod tests;\nuse crate::pipeline::X; // crate::service\n#[cfg(test)]\nmod tests {\nuse crate::cli;\n}",
    );
    let at = |p: &[&str]| p.iter().map(|s| s.to_string()).collect::<Vec<_>>();
    assert_eq!(
        crate_paths(&code, &at(&["metrics"])),
        BTreeSet::from(["pipeline".to_string()])
    );
    // a group, and `super::` chains from a top-level file and from two levels down
    let code = "use crate::{mesh::Mesh, service};\nuse super::eval::X;\nuse super::super::cli;";
    assert_eq!(
        crate_paths(code, &at(&["spectral"])),
        BTreeSet::from(["mesh", "service", "eval", "cli"].map(String::from))
    );
    assert_eq!(
        crate_paths(code, &at(&["spectral", "eigen", "lanczos"])),
        BTreeSet::from(["mesh", "service"].map(String::from))
    );
    assert_eq!(
        crate_paths(code, &at(&["spectral", "eigen"])),
        BTreeSet::from(["mesh", "service", "cli"].map(String::from))
    );
    let modules = BTreeSet::from(["cli", "mesh", "linalg"].map(String::from));
    assert_eq!(
        layers_of(
            " layer 7  cli  parse, print\n layer 0  linalg  dense\nlayer 1 mesh\n",
            &modules
        ),
        vec![
            (0, vec!["linalg".to_string()]),
            (1, vec!["mesh".to_string()]),
            (7, vec!["cli".to_string()]),
        ]
    );
}
