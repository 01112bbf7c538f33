//! The layering of `src/lib.rs` and of the engine's `crates/gridlock-core/src/lib.rs`
//! holds: every `crate::` path in a module names a module of the same layer or one below
//! it. A new import that runs upwards fails here. The engine crate itself depends on no
//! runtime, storage or web crate (the compiler then holds that line; this checks the
//! manifest says so).

use std::path::{Path, PathBuf};

/// The engine's modules by layer, lowest first (as its lib.rs describes them).
const CORE_LAYERS: &[&[&str]] = &[
    &["domain"],
    &["geometry"],
    &["network"],
    &["alignment"],
    &["registration"],
    &["wire"],
    &["simulation"],
];

/// The service's modules by layer, lowest first; the first row is the engine's modules
/// the service re-exports, below everything of its own.
const SERVICE_LAYERS: &[&[&str]] = &[
    &["domain", "geometry", "network", "alignment", "registration"],
    &["asterix", "infra"],
    &["config"],
    &["output"],
    &["ingest"],
    &["storage"],
    &["cluster"],
    &["tracks"],
    &["simulate"],
    &["pipeline"],
    &["api"],
    &["runtime"],
    &["cli"],
];

/// Crates the engine must never depend on.
const NOT_IN_THE_ENGINE: &[&str] = &[
    "tokio", "sqlx", "axum", "hyper", "tower", "reqwest", "ureq", "tracing",
];

fn layer(layers: &[&[&str]], module: &str) -> Option<usize> {
    layers.iter().position(|l| l.contains(&module))
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// Every `crate::` path of `src` that runs to a higher layer than its file's.
fn upward_imports(src: &Path, layers: &[&[&str]]) -> Vec<String> {
    let mut files = Vec::new();
    rust_files(src, &mut files);
    files.sort();
    let mut upward = Vec::new();
    for file in &files {
        let rel = file.strip_prefix(src).unwrap();
        let top = rel
            .components()
            .next()
            .unwrap()
            .as_os_str()
            .to_string_lossy()
            .trim_end_matches(".rs")
            .to_string();
        let Some(own) = layer(layers, &top) else {
            // lib.rs and main.rs sit above every layer.
            assert!(matches!(top.as_str(), "lib" | "main"), "{top} has no layer");
            continue;
        };
        let text = std::fs::read_to_string(file).unwrap();
        for (n, line) in text.lines().enumerate() {
            let mut rest = line;
            while let Some(at) = rest.find("crate::") {
                rest = &rest[at + "crate::".len()..];
                let name: String = rest
                    .chars()
                    .take_while(|c| c.is_alphanumeric() || *c == '_')
                    .collect();
                if let Some(theirs) = layer(layers, &name)
                    && theirs > own
                {
                    upward.push(format!("{}:{}: {top} -> {name}", rel.display(), n + 1));
                }
            }
        }
    }
    // Every module of lib.rs has a layer.
    let lib = std::fs::read_to_string(src.join("lib.rs")).unwrap();
    for m in lib.lines().filter_map(|l| l.strip_prefix("pub mod ")) {
        let m = m.trim_end_matches(';');
        assert!(layer(layers, m).is_some(), "module {m} is in no layer");
    }
    upward
}

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn imports_run_downwards_only() {
    let upward = upward_imports(&root().join("src"), SERVICE_LAYERS);
    assert!(
        upward.is_empty(),
        "imports that run upwards:\n{}",
        upward.join("\n")
    );
}

#[test]
fn the_engines_imports_run_downwards_only() {
    let upward = upward_imports(&root().join("crates/gridlock-core/src"), CORE_LAYERS);
    assert!(
        upward.is_empty(),
        "imports that run upwards in the engine:\n{}",
        upward.join("\n")
    );
}

#[test]
fn the_engine_depends_on_no_runtime_storage_or_web_crate() {
    let manifest = std::fs::read_to_string(root().join("crates/gridlock-core/Cargo.toml")).unwrap();
    let mut section = "";
    let mut found = Vec::new();
    for line in manifest.lines() {
        let line = line.trim();
        if line.starts_with('[') {
            section = line;
            continue;
        }
        if section != "[dependencies]" {
            continue;
        }
        let name = line
            .split(['=', '.', ' '])
            .next()
            .unwrap_or_default()
            .trim();
        if NOT_IN_THE_ENGINE.contains(&name) {
            found.push(name.to_string());
        }
    }
    assert!(found.is_empty(), "the engine depends on {found:?}");
    assert!(
        manifest.contains("[dependencies]\n"),
        "the engine's manifest has no [dependencies] section to check"
    );
}
