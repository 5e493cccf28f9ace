//! The module layering of docs/design.md, checked on the sources: every `crate::X` path in a
//! top-level module's non-test code (comments and `#[cfg(test)]` tails skipped) must name a module
//! of the same or a lower layer, and the graph must have no cycle.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// Bottom up; a module may use modules of its own layer (acyclically) and of lower layers.
const LAYERS: &[&[&str]] = &[
    &["linalg", "cancel"],
    &["mesh"],
    &["correspondence", "formats"],
    &["spectral"],
    &[
        "descriptors",
        "fmap",
        "vectorfield",
        "flow",
        "bim",
        "metrics",
        "refine",
    ],
    &["pipeline"],
    &["eval", "service"],
    &["cli"],
];

fn layer_of(module: &str) -> Option<usize> {
    LAYERS.iter().position(|l| l.contains(&module))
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

fn crate_paths(code: &str) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    for (i, _) in code.match_indices("crate::") {
        let rest = &code[i + "crate::".len()..];
        let name: String = rest
            .chars()
            .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
            .collect();
        if !name.is_empty() {
            out.insert(name);
        }
    }
    out
}

fn collect(dir: &Path, files: &mut Vec<std::path::PathBuf>) {
    let entries = std::fs::read_dir(dir).expect("src/ is readable");
    for e in entries {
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

fn module_graph() -> BTreeMap<String, BTreeSet<String>> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    collect(&src, &mut files);
    let mut graph: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for f in files {
        let rel = f.strip_prefix(&src).expect("under src");
        let first = rel
            .components()
            .next()
            .and_then(|c| c.as_os_str().to_str())
            .unwrap_or("");
        let module = first.trim_end_matches(".rs").to_string();
        if module == "lib" || module == "main" {
            continue;
        }
        let text = std::fs::read_to_string(&f).expect("source is UTF-8");
        let deps = graph.entry(module.clone()).or_default();
        for m in crate_paths(&code_of(&text)) {
            if m != module {
                deps.insert(m);
            }
        }
    }
    graph
}

#[test]
fn every_module_has_a_layer_and_no_import_runs_upward() {
    let graph = module_graph();
    let mut bad = Vec::new();
    for (from, deps) in &graph {
        let Some(lf) = layer_of(from) else {
            bad.push(format!(
                "{from}: not in any layer (add it to docs/design.md and LAYERS)"
            ));
            continue;
        };
        for to in deps {
            match layer_of(to) {
                Some(lt) if lt > lf => bad.push(format!("{from} -> {to} runs upward")),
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
fn the_checker_sees_a_planted_upward_import() {
    let code = code_of(
        "#[cfg(test)]\nmod tests;\nuse crate::pipeline::X; // crate::service\n#[cfg(test)]\nmod tests {\nuse crate::cli;\n}",
    );
    let paths = crate_paths(&code);
    assert_eq!(paths, BTreeSet::from(["pipeline".to_string()]));
    assert!(layer_of("pipeline") > layer_of("metrics"));
}
