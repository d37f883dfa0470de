//! Benchmarks of the controller step, missions and sweeps.
fn main() {}
