#!/usr/bin/env bash
# The whole test suite, from a fresh machine: installs what the tests need, then runs them.
# README names this script; CI (.ci/run) calls it.
set -euo pipefail
cd "$(dirname "$0")/.."
export XDG_RUNTIME_DIR=${XDG_RUNTIME_DIR:-/tmp/xdg}
mkdir -p "$XDG_RUNTIME_DIR" && chmod 700 "$XDG_RUNTIME_DIR"

# Rust is the machine's own toolchain (rustup).
command -v cargo >/dev/null || { echo "cargo not found: install Rust with rustup" >&2; exit 1; }

# Python side of the tests: a policy file must load with the `safetensors` package.
if ! python3 -c "import numpy, safetensors" 2>/dev/null; then
  python3 -m pip install --quiet --disable-pip-version-check numpy safetensors
fi
# Your own robot (tests/tests/own_robot.rs): the ONNX export is checked with onnx and onnxruntime,
# and the closed loop runs a KUKA iiwa in PyBullet (its wheel ships pybullet_data/kuka_iiwa).
if ! python3 -c "import onnx, onnxruntime, pybullet" 2>/dev/null; then
  python3 -m pip install --quiet --disable-pip-version-check onnx "onnxruntime==1.32.0" "pybullet==3.2.7"
fi
# The cluster test starts a real Ray head on 127.0.0.1 (cluster/ray_sweep.py is the driver).
if ! python3 -c "import ray" 2>/dev/null; then
  python3 -m pip install --quiet --disable-pip-version-check "ray==2.61.0"
fi

# GPU conformance runs on Mesa's lavapipe (Vulkan on the CPU) where there is no GPU; under
# CI=true a missing adapter fails the GPU tests.
if ! ls /usr/share/vulkan/icd.d/lvp_icd*.json >/dev/null 2>&1; then
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq mesa-vulkan-drivers libvulkan1 >/dev/null
fi

# Browser tests: Debian's Chromium, the wasm target, a wasm-bindgen-cli matching the pinned crate,
# and playwright-core from npm.
if ! command -v chromium >/dev/null; then
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
fi
rustup target list --installed | grep -q wasm32-unknown-unknown || rustup target add wasm32-unknown-unknown
WB=$(sed -n 's/^wasm-bindgen = "=\(.*\)"/\1/p' Cargo.toml)
if [ "$(wasm-bindgen --version 2>/dev/null | awk '{print $2}')" != "$WB" ]; then
  cargo install wasm-bindgen-cli --version "$WB" --no-default-features
fi
(cd web && npm install --no-audit --no-fund --silent)

for c in rustfmt clippy; do
  rustup component list --installed | grep -q "^$c" || rustup component add "$c"
done
cargo fmt --all -- --check
# Lints on every target (library code may not unwrap; see the workspace's [lints] and clippy.toml).
cargo clippy --workspace --all-targets --quiet -- -D warnings
bash web/build.sh
cargo test --workspace --no-fail-fast
node --test web/tests/
# Every reader of outside input, fuzzed briefly from its seed corpus (libFuzzer, nightly):
# about 20 s a target, two at a time. Longer runs: bash fuzz/run.sh 600.
rustup toolchain list | grep -q nightly || rustup toolchain install nightly --profile minimal
FUZZ_SEED=1 bash fuzz/run.sh 20
