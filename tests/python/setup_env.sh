#!/usr/bin/env bash
# Makes the Python test environment from a fresh clone: .venv at the repository root
# (CPython >= 3.11), the pinned build and test tools from PyPI, and the reachpose wheel
# built from rust/reachpose-py and installed into it. Then:
#     .venv/bin/python -m pytest tests/python
# Safe to rerun: the venv is reused, the wheel rebuilt and reinstalled.
set -euo pipefail
cd "$(dirname "$0")/../.."

# Versions known to work here with CPython 3.11. numpy 1.26 is what Blender 4.2-5.0 ship
# and what bpy 5.0.1 requires; the abi3 wheel also runs on numpy 2.
readonly MATURIN_VERSION=1.16.0
readonly NUMPY_VERSION=1.26.4
readonly PYTEST_VERSION=9.2.0

python=${PYTHON:-}
if [[ -z "$python" ]]; then
    if command -v python3.11 >/dev/null; then python=python3.11; else python=python3; fi
fi
if ! "$python" -c 'import sys; sys.exit(sys.version_info < (3, 11))'; then
    echo "setup_env.sh: $python is $("$python" --version 2>&1); reachpose needs CPython >= 3.11" >&2
    exit 1
fi

if [[ ! -x .venv/bin/python ]]; then
    echo "== creating .venv with $("$python" --version)"
    "$python" -m venv .venv
fi
echo "== installing maturin, numpy and pytest"
.venv/bin/python -m pip install --quiet --disable-pip-version-check \
    "maturin==$MATURIN_VERSION" "numpy==$NUMPY_VERSION" "pytest==$PYTEST_VERSION"

echo "== building the reachpose wheel"
rm -f dist/reachpose-*.whl
# maturin reads rust/reachpose-py/pyproject.toml beside the crate's Cargo.toml.
.venv/bin/maturin build --release -m rust/reachpose-py/Cargo.toml --out dist/
wheels=(dist/reachpose-*.whl)
if [[ ${#wheels[@]} -ne 1 || "${wheels[0]}" != *-abi3-* ]]; then
    echo "setup_env.sh: expected one abi3 wheel in dist/, found: ${wheels[*]}" >&2
    exit 1
fi
echo "== installing ${wheels[0]}"
.venv/bin/python -m pip install --quiet --disable-pip-version-check \
    --force-reinstall --no-deps "${wheels[0]}"
