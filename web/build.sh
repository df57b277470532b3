#!/usr/bin/env bash
# Builds the wasm crate and its JS bindings into web/pkg/ (needs the wasm32 target and a
# wasm-bindgen-cli matching the wasm-bindgen pinned in Cargo.toml; tests/run.sh installs both).
set -euo pipefail
cd "$(dirname "$0")/.."
RUSTFLAGS="-C target-feature=+simd128" cargo build -p visor-wasm --target wasm32-unknown-unknown --profile wasm-release
wasm-bindgen --target web --no-typescript --out-dir web/pkg target/wasm32-unknown-unknown/wasm-release/visor_wasm.wasm
ls -l web/pkg/visor_wasm_bg.wasm
