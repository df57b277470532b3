#!/usr/bin/env bash
# Runs visor's CPU training benchmark and the PyTorch reference (plain, fused, fused +
# torch.compile; 2 threads) one after the other on this machine, and prints the ratios.
# Needs torch for $PYTHON (default python3): `pip install torch numpy` (the CUDA wheel works on a
# CPU-only machine). Usage: [PYTHON=...] bash bench/compare.sh [STEPS]
set -euo pipefail
cd "$(dirname "$0")/.."
STEPS=${1:-2000}
OUT=$(mktemp -d)
export OUT
cargo build --release -p visor-cli >/dev/null
./target/release/visor bench train --backend cpu --batch 8,256 --critics 3 --threads 1,2 \
    --steps "$STEPS" --json > "$OUT/visor-bench.json"
"${PYTHON:-python3}" bench/torch_reference.py --batch 8,256 --critics 3 --steps "$STEPS" \
    --threads 2 --compile --json > "$OUT/torch-bench.json"
python3 - <<'PY'
import json, os
out = os.environ["OUT"]
rows = json.load(open(f"{out}/visor-bench.json"))
for r in rows:
    print(f"visor {r['backend']:<16} batch {r['batch']:>4} M {r['critics']}: "
          f"{r['steps_per_s']:8.1f} steps/s, {r['gflops']:.1f} GFLOP/s")
# Ratios against visor on both cores (the last row per configuration: --threads 1,2).
v = {(r["batch"], r["critics"]): r for r in rows}
best = {}
for t in json.load(open(f"{out}/torch-bench.json")):
    r = v[(t["batch"], t["critics"])]
    key = (t["batch"], t["critics"])
    best[key] = max(best.get(key, 0), t["steps_per_s"])
    print(f"batch {t['batch']:>4} M {t['critics']}: visor {r['steps_per_s']:8.1f} steps/s "
          f"vs torch {t['variant']:<14} {t['steps_per_s']:8.1f}  ratio {r['steps_per_s'] / t['steps_per_s']:.2f}x")
for (b, m), s in sorted(best.items()):
    r = v[(b, m)]
    print(f"batch {b:>4} M {m}: visor / fastest torch variant = {r['steps_per_s'] / s:.2f}x")
PY
