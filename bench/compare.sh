#!/usr/bin/env bash
# Runs visor's CPU training benchmark and the PyTorch reference (plain, fused, fused +
# torch.compile; 2 threads) on this machine, and prints the ratios.
# Needs torch for $PYTHON (default python3): `pip install torch numpy` (the CUDA wheel works on a
# CPU-only machine). Usage: [PYTHON=...] bash bench/compare.sh [STEPS] [ROUNDS]
#
# With ROUNDS > 1 the two benchmarks take turns, ROUNDS times each, in ABBA order (visor first in
# odd rounds, torch first in even ones), and the summary gives each round's ratio of visor on both
# cores to the fastest torch variant, with their median and range: on a shared host the rates of
# both drift by more than the ratio, so a ratio is only worth its pair, timed minutes apart.
set -euo pipefail
cd "$(dirname "$0")/.."
STEPS=${1:-2000}
ROUNDS=${2:-1}
for arg in STEPS ROUNDS; do
    if ! [[ "${!arg}" =~ ^[1-9][0-9]*$ ]]; then
        echo "bench/compare.sh: $arg must be a positive whole number, got '${!arg}'" >&2
        exit 2
    fi
done
OUT=$(mktemp -d)
export OUT ROUNDS
cargo build --release -p visor-cli >/dev/null
run_visor() {
    ./target/release/visor bench train --backend cpu --batch 8,256 --critics 3 --threads 1,2 \
        --steps "$STEPS" --json > "$OUT/visor-$1.json"
}
run_torch() {
    "${PYTHON:-python3}" bench/torch_reference.py --batch 8,256 --critics 3 --steps "$STEPS" \
        --threads 2 --compile --json > "$OUT/torch-$1.json"
}
for r in $(seq 1 "$ROUNDS"); do
    if (( r % 2 == 1 )); then
        run_visor "$r"
        run_torch "$r"
    else
        run_torch "$r"
        run_visor "$r"
    fi
done
python3 - <<'PY'
import json, os, statistics
out, rounds = os.environ["OUT"], int(os.environ["ROUNDS"])
ratios = {}
for r in range(1, rounds + 1):
    rows = json.load(open(f"{out}/visor-{r}.json"))
    if rounds > 1:
        print(f"round {r}:")
    for row in rows:
        print(f"visor {row['backend']:<16} batch {row['batch']:>4} M {row['critics']}: "
              f"{row['steps_per_s']:8.1f} steps/s, {row['gflops']:.1f} GFLOP/s")
    # Ratios against visor on both cores (the last row per configuration: --threads 1,2).
    v = {(row["batch"], row["critics"]): row for row in rows}
    best = {}
    for t in json.load(open(f"{out}/torch-{r}.json")):
        row = v[(t["batch"], t["critics"])]
        key = (t["batch"], t["critics"])
        best[key] = max(best.get(key, 0), t["steps_per_s"])
        print(f"batch {t['batch']:>4} M {t['critics']}: visor {row['steps_per_s']:8.1f} steps/s "
              f"vs torch {t['variant']:<14} {t['steps_per_s']:8.1f}  "
              f"ratio {row['steps_per_s'] / t['steps_per_s']:.2f}x")
    for (b, m), s in sorted(best.items()):
        ratio = v[(b, m)]["steps_per_s"] / s
        ratios.setdefault((b, m), []).append((v[(b, m)]["steps_per_s"], s, ratio))
        print(f"batch {b:>4} M {m}: visor / fastest torch variant = {ratio:.2f}x")
if rounds > 1:
    print(f"over {rounds} rounds (visor on 2 threads / fastest torch variant, each round's pair):")
    for (b, m), rs in sorted(ratios.items()):
        each = ", ".join(f"{x:.2f}" for _, _, x in rs)
        med = statistics.median(x for _, _, x in rs)
        lo, hi = min(x for _, _, x in rs), max(x for _, _, x in rs)
        vis = statistics.median(x for x, _, _ in rs)
        tor = statistics.median(x for _, x, _ in rs)
        print(f"batch {b:>4} M {m}: median {med:.2f}x [{lo:.2f}, {hi:.2f}] "
              f"(rounds: {each}; median rates visor {vis:.1f}, torch {tor:.1f} steps/s)")
PY
