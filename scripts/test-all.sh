#!/usr/bin/env bash
# Runs every test of the project: the Rust workspace (unit, integration, CLI, doc tests).
# This is the README's test command; .ci/run calls exactly this script.
set -euo pipefail
cd "$(dirname "$0")/.."
# The reference numbers live in ../shared/reference (MODEL.md §3); tests fail loudly without them.
cargo test --workspace --locked
