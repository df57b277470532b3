#!/usr/bin/env bash
# One short run for a machine with a real GPU: builds, runs the CPU/GPU conformance suite, then
# the training benchmark on both backends, so every figure in README comes from one run.
# Usage: bash bench/gpu.sh [STEPS]   (output also in bench/gpu-results.txt)
set -euo pipefail
cd "$(dirname "$0")/.."
STEPS=${1:-300}
export XDG_RUNTIME_DIR=${XDG_RUNTIME_DIR:-/tmp/xdg}; mkdir -p "$XDG_RUNTIME_DIR"; chmod 700 "$XDG_RUNTIME_DIR"
{
  echo "== $(date -u) $(uname -m)"
  command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,memory.total --format=csv,noheader || true
  cargo build --release -p visor-cli
  echo "== conformance (CPU vs GPU)"
  CI=true cargo test --release -p visor-gpu -- --nocapture 2>&1 | grep -E "GPU adapter|test result|panicked|FAILED"
  echo "== training benchmark, GPU"
  ./target/release/visor bench train --backend gpu --batch 8,256 --critics 3 --agents 1,8,64 --steps "$STEPS"
  echo "== training benchmark, CPU (same machine, same run)"
  ./target/release/visor bench train --backend cpu --batch 8,256 --critics 3 --agents 1,8 --steps "$STEPS"
} 2>&1 | tee bench/gpu-results.txt
