//! The direction of dependence that docs/ARCHITECTURE.md draws, checked on
//! the source: every `crate::` path in the library's code (comments and
//! test modules left out) points to a module of a lower layer, so that no
//! module imports one to its right and no cycle creeps back in.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// The library's top-level modules by layer, lowest first: a module may
/// use the modules of lower layers only. `error` stands apart: it knows
/// every error type (it may use any module) and only `pipeline` and the
/// binary use it.
const LAYERS: &[&[&str]] = &[
    &["atomic_file", "srgb", "units", "builder"],
    &["memory"],
    &["scene"],
    &["mesh"],
    &["gpu"],
    &["formfactor"],
    &["matrix"],
    &["solve"],
    &["hierarchical", "study"],
    &["render"],
    &["export"],
    &["pipeline"],
];

fn layer(module: &str) -> Option<usize> {
    LAYERS.iter().position(|l| l.contains(&module))
}

/// Every `.rs` file under `dir`.
fn sources(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            sources(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// The top-level modules that the code of `text` names as `crate::NAME`,
/// up to its first `#[cfg(test)]` module and without comment lines.
fn crate_paths(text: &str) -> BTreeSet<String> {
    let mut used = BTreeSet::new();
    let lines: Vec<&str> = text.lines().collect();
    for (i, line) in lines.iter().enumerate() {
        let code = line.trim_start();
        if code.starts_with("#[cfg(test)]")
            && lines
                .get(i + 1)
                .is_some_and(|next| next.trim_start().starts_with("mod "))
        {
            break;
        }
        if code.starts_with("//") {
            continue;
        }
        let code = code.split("//").next().unwrap_or("");
        for (at, _) in code.match_indices("crate::") {
            // `rrv::crate::` does not occur; `$crate::` is a macro's own.
            if code[..at].ends_with('$') {
                continue;
            }
            let name: String = code[at + "crate::".len()..]
                .chars()
                .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                .collect();
            if !name.is_empty() {
                used.insert(name);
            }
        }
    }
    used
}

/// (module, module it uses, file) for every edge of the library.
fn edges() -> Vec<(String, String, PathBuf)> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    sources(&src, &mut files);
    let mut edges = Vec::new();
    for file in files {
        let relative = file.strip_prefix(&src).unwrap();
        let first = relative.components().next().unwrap();
        let module = first.as_os_str().to_str().unwrap().trim_end_matches(".rs");
        // The binary's modules name the library as `rrv::`.
        if module == "main" || module == "cli" || module == "lib" {
            continue;
        }
        let text = std::fs::read_to_string(&file).unwrap();
        for used in crate_paths(&text) {
            if used != module {
                edges.push((module.to_owned(), used, relative.to_owned()));
            }
        }
    }
    edges
}

#[test]
fn every_module_uses_only_the_layers_below_it() {
    let mut wrong = Vec::new();
    let mut seen = BTreeSet::new();
    for (module, used, file) in edges() {
        seen.insert(module.clone());
        let allowed = match (module.as_str(), used.as_str()) {
            ("error", _) => true,
            ("pipeline", "error") => true,
            (_, "error") => false,
            _ => match (layer(&module), layer(&used)) {
                (Some(a), Some(b)) => b < a,
                _ => false,
            },
        };
        if !allowed {
            wrong.push(format!("{} uses crate::{used}", file.display()));
        }
    }
    assert!(
        wrong.is_empty(),
        "edges against the order of docs/ARCHITECTURE.md:\n{}",
        wrong.join("\n")
    );
    // Every module with edges has a place in the order (a new module
    // must be given one), and the check saw the layers it guards.
    for module in &seen {
        assert!(
            module == "error" || layer(module).is_some(),
            "module {module} has no layer in LAYERS"
        );
    }
    for module in [
        "mesh",
        "formfactor",
        "matrix",
        "solve",
        "pipeline",
        "render",
    ] {
        assert!(seen.contains(module), "no edges found for {module}");
    }
}

#[test]
fn the_checker_finds_an_edge_in_code_and_not_in_comments_or_tests() {
    let text = "//! See crate::pipeline.\nuse crate::mesh::Mesh;\n\
                let x = crate::units::human_bytes(1); // crate::render\n\
                #[cfg(test)]\nmod tests {\n    use crate::solve::Solver;\n}\n";
    let used: Vec<String> = crate_paths(text).into_iter().collect();
    assert_eq!(used, ["mesh", "units"]);
}
