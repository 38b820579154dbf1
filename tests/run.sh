#!/usr/bin/env bash
# Runs every test of the project from a fresh clone: formatting, lints, and the Rust
# test suites (core library, doc examples, CLI integration tests against the built
# binary). Python and Blender suites join here when their crates land.
set -euo pipefail
cd "$(dirname "$0")/.."

echo "== cargo fmt --check"
cargo fmt --all -- --check

echo "== cargo clippy"
cargo clippy --workspace --all-targets -- -D warnings

echo "== cargo test"
cargo test --workspace

echo "== all tests passed"
