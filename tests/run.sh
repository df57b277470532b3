#!/usr/bin/env bash
# The whole test suite, from a fresh machine: installs what the tests need, then runs them.
# README names this script; CI (.ci/run) calls it.
set -euo pipefail
cd "$(dirname "$0")/.."

# Rust is the machine's own toolchain (rustup); nothing else is needed yet.
command -v cargo >/dev/null || { echo "cargo not found: install Rust with rustup" >&2; exit 1; }

cargo fmt --all -- --check
cargo test --workspace --no-fail-fast
