//! Test-only access to the reference numbers in `tests/data/paper-vectors.json`.
//!
//! The file is compiled into the test binary (`include_str!`), so the unit tests need nothing
//! outside the repository. Where the numbers come from is in `tests/data/README.md`.

/// The parsed reference file: matrices `A_c`, `B_c`, `A_d`, `B_d`, `H`, the unconstrained first
/// move and the first inputs of the unconstrained law on the linear plant.
pub(crate) fn paper_vectors() -> serde_json::Value {
    const TEXT: &str = include_str!("../tests/data/paper-vectors.json");
    serde_json::from_str(TEXT).expect("tests/data/paper-vectors.json is valid JSON")
}
