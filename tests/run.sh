#!/usr/bin/env bash
# Runs every test of the project from a fresh clone: formatting, lints, the Rust test
# suites (core, exporters, CLI against the built binary), then the Python suites in a
# virtualenv it makes itself (the abi3 wheel, bpy, usd-core, the Khronos glTF validator
# from npm), all installed from the package registries.
set -euo pipefail
cd "$(dirname "$0")/.."

echo "== cargo fmt --check"
cargo fmt --all -- --check

echo "== cargo clippy"
cargo clippy --workspace --all-targets -- -D warnings

echo "== cargo test"
cargo test --workspace

echo "== cargo build --release (the CLI the export tests run)"
cargo build --release -p reachpose-cli

echo "== Python environment (.venv, the reachpose wheel)"
tests/python/setup_env.sh
# bpy 5.0.1 (Blender's Python module, CPython 3.11) pins numpy < 2, as Blender does; the
# reachpose wheel is abi3 and runs on both.
.venv/bin/python -m pip install --quiet --disable-pip-version-check \
    "bpy==5.0.1" "usd-core==26.11" "pygltflib==1.16.5" "pillow==13.0.0" "tqdm==4.70.1" "mypy==2.5.0"

echo "== the Blender extension zip (dist/reachpose-<version>.zip)"
.venv/bin/python addon/build.py

echo "== the Khronos glTF validator (npm)"
npm ci --silent --prefix tests/exports

echo "== pytest"
.venv/bin/python -m pytest -q tests/python tests/exports tests/blender tests/batch

echo "== all tests passed"
