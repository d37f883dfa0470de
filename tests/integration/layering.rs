//! The layers keep their directions: which crate modules and which external crates each may use.
//!
//! The rules, for the code of `src/` above its unit tests (`#[cfg(test)]` and `tests.rs` are
//! free to use anything):
//!
//! - `model` uses no other module of the crate; `sim` uses `model`; `mpc` uses `model` and `sim`
//!   (the simulator's policy interface); `service` does not use `doc`, `api` or `server`; `doc`
//!   uses the core and `service`, never `api` or `server`.
//! - `doc` (the documents) uses no transport or runtime crate: the transports map to it, not the
//!   other way.
//! - `model`, `mpc` and `sim` use no runtime, transport, store or JSON crate, and serde only
//!   behind the `serde` feature (`cfg_attr(feature = "serde", …)` or an item under
//!   `#[cfg(feature = "serde")]`).
//! - Clarabel is used only by its wrapper, `src/mpc/clarabel_qp.rs`.
//! - In `Cargo.toml`, every dependency outside the core's is optional (feature `server`), so
//!   `--no-default-features` builds the core alone.
//!
//! `planted_violations_are_caught` shows that each rule can fail.

use std::path::{Path, PathBuf};

/// Crates the pure layers must not name.
const IMPURE: [&str; 19] = [
    "tokio", "tonic", "axum", "prost", "serde_json", "hyper", "redb", "tower", "tower_http", "tracing", "postcard",
    "sha2", "subtle", "utoipa", "plotters", "metrics", "clap", "futures", "reqwest",
];

/// Crates the document layer must not name: the transports and runtimes it is neutral of.
const TRANSPORTS: [&str; 10] = ["tokio", "tonic", "axum", "prost", "hyper", "hyper_util", "tower", "tower_http", "redb", "futures"];

/// Crate modules each layer may use (besides itself).
fn allowed_modules(layer: &str) -> Option<&'static [&'static str]> {
    Some(match layer {
        "model" => &[],
        "sim" => &["model"],
        "mpc" => &["model", "sim"],
        "service" => &["model", "mpc", "sim"],
        "doc" => &["model", "mpc", "sim", "service"],
        _ => return None,
    })
}

/// The file that wraps Clarabel (relative to `src/`).
const CLARABEL_WRAPPER: &str = "mpc/clarabel_qp.rs";

/// Dependencies the core itself needs (the only non-optional ones).
const CORE_DEPENDENCIES: [&str; 8] = ["nalgebra", "clarabel", "thiserror", "rayon", "rand", "rand_chacha", "rand_distr", "libm"];

/// Whether `line` names `name` as a path root (`name::…`, `use name`), on an identifier boundary.
fn names_crate(line: &str, name: &str) -> bool {
    let bytes = line.as_bytes();
    let ident = |b: u8| b.is_ascii_alphanumeric() || b == b'_';
    line.match_indices(name).any(|(i, _)| {
        let before_ok = i == 0 || !ident(bytes[i - 1]);
        let rest = &line[i + name.len()..];
        let path_ok = rest.starts_with("::") || (line.trim_start().starts_with("use ") && rest.trim_start().starts_with(';'));
        // `crate::x::tokio::…` is a crate-internal path, not the external crate.
        let not_internal = i < 2 || &line[i - 2..i] != "::";
        before_ok && path_ok && not_internal
    })
}

/// The crate modules a line uses: `crate::m…` and `crate::{m, n…}` (on one line).
fn crate_modules(line: &str) -> Vec<String> {
    let mut found = Vec::new();
    for (i, _) in line.match_indices("crate::") {
        let rest = &line[i + "crate::".len()..];
        let names: Vec<&str> = match rest.strip_prefix('{') {
            Some(group) => group.split('}').next().unwrap_or("").split(',').collect(),
            None => vec![rest],
        };
        for n in names {
            let n = n.trim();
            let end = n.find(|c: char| !(c.is_ascii_alphanumeric() || c == '_')).unwrap_or(n.len());
            if end > 0 {
                found.push(n[..end].to_string());
            }
        }
    }
    found
}

/// Every rule broken by `source`, the text of `src/<rel>` (`rel` like `sim/run.rs`).
fn violations(rel: &str, source: &str) -> Vec<String> {
    let layer = rel.split('/').next().unwrap_or("").trim_end_matches(".rs");
    let pure = matches!(layer, "model" | "mpc" | "sim");
    let code = source.split("#[cfg(test)]").next().unwrap_or("");
    let mut out = Vec::new();
    let mut previous = "";
    for (n, raw) in code.lines().enumerate() {
        let line = raw.trim();
        if line.starts_with("//") || line.is_empty() {
            continue;
        }
        let at = format!("src/{rel}:{}: {line}", n + 1);
        if let Some(allowed) = allowed_modules(layer) {
            for m in crate_modules(line) {
                if m != layer && !allowed.contains(&m.as_str()) {
                    out.push(format!("{at}  ({layer} must not use crate::{m})"));
                }
            }
        }
        if pure {
            for c in IMPURE {
                if names_crate(line, c) {
                    out.push(format!("{at}  ({layer} must not use {c})"));
                }
            }
            let gated = line.contains("cfg_attr(feature = \"serde\"") || previous == "#[cfg(feature = \"serde\")]";
            if (names_crate(line, "serde") || line.starts_with("#[serde(")) && !gated {
                out.push(format!("{at}  (serde in {layer} only behind the `serde` feature)"));
            }
        }
        if layer == "doc" {
            for c in TRANSPORTS {
                if names_crate(line, c) {
                    out.push(format!("{at}  (doc must not use {c})"));
                }
            }
        }
        if names_crate(line, "clarabel") && rel != CLARABEL_WRAPPER {
            out.push(format!("{at}  (Clarabel only in src/{CLARABEL_WRAPPER})"));
        }
        previous = line;
    }
    out
}

/// Every non-optional dependency of `Cargo.toml`'s `[dependencies]` that is not a core one.
fn required_non_core(manifest: &str) -> Vec<String> {
    let Some(section) = manifest.split("\n[dependencies]\n").nth(1) else {
        return vec!["no [dependencies] section".into()];
    };
    let section = section.split("\n[").next().unwrap_or("");
    section
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .filter_map(|l| {
            let (name, spec) = l.split_once('=')?;
            let name = name.trim().replace('-', "_");
            let optional = spec.contains("optional = true");
            (!optional && !CORE_DEPENDENCIES.contains(&name.as_str())).then_some(name)
        })
        .collect()
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") && path.file_name().is_none_or(|n| n != "tests.rs") {
            out.push(path);
        }
    }
}

#[test]
fn the_layers_keep_their_directions() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&root, &mut files);
    assert!(files.len() > 40, "found only {} source files under {}", files.len(), root.display());
    let mut offenders = Vec::new();
    for path in files {
        let rel = path.strip_prefix(&root).unwrap().to_string_lossy().replace('\\', "/");
        offenders.extend(violations(&rel, &std::fs::read_to_string(&path).unwrap()));
    }
    assert!(offenders.is_empty(), "layering violations:\n{}", offenders.join("\n"));
}

#[test]
fn only_core_dependencies_are_required() {
    let manifest = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("Cargo.toml")).unwrap();
    let extra = required_non_core(&manifest);
    assert!(extra.is_empty(), "dependencies the core would pull in (make them optional, under `server`): {extra:?}");
}

#[test]
fn planted_violations_are_caught() {
    let caught = |rel: &str, src: &str| !violations(rel, src).is_empty();
    // Directions between the crate's own modules, single and grouped imports, and full paths.
    assert!(caught("sim/run.rs", "use crate::mpc::Controller;"));
    assert!(caught("sim/run.rs", "use crate::{model, mpc::Settings};"));
    assert!(caught("model/params.rs", "let s = crate::sim::Mission::paper();"));
    assert!(caught("mpc/qp.rs", "use crate::service::Sessions;"));
    assert!(caught("service/mission.rs", "use crate::api::grpc;"));
    assert!(caught("service/mission.rs", "use crate::doc::parse_mission;"));
    assert!(caught("doc/mission.rs", "use crate::api::rest::ApiError;"));
    assert!(caught("doc/result.rs", "use axum::Json;"));
    assert!(caught("doc/controller.rs", "    let s = tonic::Status::ok(\"\");"));
    assert!(caught("service/mod.rs", "pub use crate::server::run;"));
    // External crates in the pure layers.
    assert!(caught("mpc/controller.rs", "    tokio::spawn(async {});"));
    assert!(caught("sim/run.rs", "use serde_json::Value;"));
    assert!(caught("model/dynamics.rs", "use redb;"));
    // serde without its feature gate.
    assert!(caught("mpc/settings.rs", "#[derive(Debug, serde::Serialize)]"));
    assert!(caught("mpc/settings.rs", "#[serde(rename = \"x\")]"));
    // Clarabel outside its wrapper, in any layer.
    assert!(caught("mpc/controller.rs", "use clarabel::solver::DefaultSolver;"));
    assert!(caught("api/rest/dto.rs", "let s = clarabel::solver::DefaultSettings::default();"));
    // A required dependency outside the core.
    assert_eq!(required_non_core("[package]\n\n[dependencies]\ntokio = \"1\"\nrand = \"0.9\"\n"), ["tokio"]);

    // What is allowed stays allowed.
    let clean = |rel: &str, src: &str| violations(rel, src);
    assert_eq!(clean("sim/run.rs", "use crate::model::{self, State};"), Vec::<String>::new());
    assert_eq!(clean("mpc/policy.rs", "use crate::sim::{Action, Policy};"), Vec::<String>::new());
    assert_eq!(
        clean("mpc/settings.rs", "#[cfg_attr(feature = \"serde\", derive(serde::Serialize, serde::Deserialize))]"),
        Vec::<String>::new()
    );
    assert_eq!(
        clean("mpc/settings.rs", "#[cfg(feature = \"serde\")]\n#[derive(serde::Serialize, serde::Deserialize)]\nstruct R;"),
        Vec::<String>::new()
    );
    assert_eq!(clean("mpc/clarabel_qp.rs", "use clarabel::solver::*;"), Vec::<String>::new());
    assert_eq!(clean("doc/mission.rs", "use crate::service::MissionSpec;\nuse serde_json::Value;"), Vec::<String>::new());
    assert_eq!(clean("mpc/qp.rs", "// tokio::spawn is not used here\nuse crate::model::NY;"), Vec::<String>::new());
    assert_eq!(clean("mpc/qp.rs", "fn f() {}\n#[cfg(test)]\nmod tests { use clarabel::solver::*; }"), Vec::<String>::new());
    let optional_tokio = "\n[dependencies]\nnalgebra = \"0.35\"\ntokio = { version = \"1\", optional = true }\n";
    assert_eq!(required_non_core(optional_tokio), Vec::<String>::new());
}
