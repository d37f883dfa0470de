//! The `payload-mpc` command line.
fn main() {}
