//! The pure layers (model, mpc, sim) import no transport, runtime or serialization crate.

use std::path::Path;

const FORBIDDEN: [&str; 7] = ["tokio", "tonic", "axum", "prost", "serde_json", "serde::", "hyper"];

fn scan(dir: &Path, offenders: &mut Vec<String>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            scan(&path, offenders);
            continue;
        }
        if path.extension().is_none_or(|e| e != "rs") || path.file_name().is_some_and(|n| n == "tests.rs") {
            continue;
        }
        let text = std::fs::read_to_string(&path).unwrap();
        // Unit tests may read the reference JSON; only the code above them must stay pure.
        let code = text.split("#[cfg(test)]").next().unwrap_or("");
        for (n, line) in code.lines().enumerate() {
            let line = line.trim_start();
            if line.starts_with("//") {
                continue;
            }
            for crate_name in FORBIDDEN {
                if line.contains(crate_name) && (line.starts_with("use ") || line.contains(&format!("{crate_name}::")) || line.contains("serde(")) {
                    offenders.push(format!("{}:{}: {}", path.display(), n + 1, line));
                }
            }
        }
    }
}

#[test]
fn model_mpc_and_sim_are_pure() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut offenders = Vec::new();
    for layer in ["model", "mpc", "sim"] {
        scan(&root.join(layer), &mut offenders);
    }
    assert!(offenders.is_empty(), "impure imports:\n{}", offenders.join("\n"));
}
