#!/usr/bin/env bash
# The whole test suite, from a fresh machine: installs what the tests need, then runs them.
# README names this script; CI (.ci/run) calls it.
set -euo pipefail
cd "$(dirname "$0")/.."

# Rust is the machine's own toolchain (rustup).
command -v cargo >/dev/null || { echo "cargo not found: install Rust with rustup" >&2; exit 1; }

# Python side of the tests: a policy file must load with the `safetensors` package.
if ! python3 -c "import numpy, safetensors" 2>/dev/null; then
  python3 -m pip install --quiet --disable-pip-version-check numpy safetensors
fi

cargo fmt --all -- --check
cargo test --workspace --no-fail-fast
