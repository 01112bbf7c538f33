//! The layering of `src/lib.rs` holds: every `crate::` path in a module names a module
//! of the same layer or one below it. A new import that runs upwards fails here.

use std::path::Path;

/// Top-level modules by layer, lowest first (as `src/lib.rs` describes them).
const LAYERS: &[&[&str]] = &[
    &["domain", "asterix", "infra"],
    &["geometry"],
    &["config"],
    &["output"],
    &["ingest"],
    &["alignment"],
    &["registration"],
    &["storage"],
    &["cluster"],
    &["tracks"],
    &["simulate"],
    &["pipeline"],
    &["api"],
    &["runtime"],
    &["cli"],
];

fn layer(module: &str) -> Option<usize> {
    LAYERS.iter().position(|l| l.contains(&module))
}

fn rust_files(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

#[test]
fn imports_run_downwards_only() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    files.sort();
    let mut upward = Vec::new();
    for file in &files {
        let rel = file.strip_prefix(&src).unwrap();
        let top = rel
            .components()
            .next()
            .unwrap()
            .as_os_str()
            .to_string_lossy()
            .trim_end_matches(".rs")
            .to_string();
        let Some(own) = layer(&top) else {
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
                if let Some(theirs) = layer(&name)
                    && theirs > own
                {
                    upward.push(format!("{}:{}: {top} -> {name}", rel.display(), n + 1));
                }
            }
        }
    }
    assert!(
        upward.is_empty(),
        "imports that run upwards:\n{}",
        upward.join("\n")
    );
    // Every module of lib.rs has a layer.
    let lib = std::fs::read_to_string(src.join("lib.rs")).unwrap();
    for m in lib.lines().filter_map(|l| l.strip_prefix("pub mod ")) {
        let m = m.trim_end_matches(';');
        assert!(layer(m).is_some(), "module {m} is in no layer");
    }
}
