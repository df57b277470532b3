#!/usr/bin/env bash
# Runs visor's CPU training benchmark and the PyTorch reference in one go, and prints the
# ratios (needs torch for python3). Usage: bash bench/compare.sh [STEPS]
set -euo pipefail
cd "$(dirname "$0")/.."
STEPS=${1:-2000}
cargo build --release -p visor-cli >/dev/null
./target/release/visor bench train --backend cpu --batch 8,256 --critics 3 --steps "$STEPS" --json > /tmp/visor-bench.json
python3 bench/torch_reference.py --batch 8,256 --critics 3 --steps "$STEPS" --compile --json > /tmp/torch-bench.json
python3 - <<'PY'
import json
v = {(r["batch"], r["critics"]): r for r in json.load(open("/tmp/visor-bench.json"))}
for t in json.load(open("/tmp/torch-bench.json")):
    r = v[(t["batch"], t["critics"])]
    print(f"batch {t['batch']:>4} M {t['critics']}: visor {r['steps_per_s']:8.1f} steps/s ({r['gflops']:.1f} GFLOP/s) "
          f"vs torch {t['variant']:<14} {t['steps_per_s']:8.1f}  ratio {r['steps_per_s'] / t['steps_per_s']:.2f}x")
PY
