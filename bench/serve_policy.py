#!/usr/bin/env python3
"""Latency and throughput of `visor serve-policy` from other processes on loopback.

    python3 bench/serve_policy.py --policy POLICY [--visor target/release/visor]
        [--clients 1,16] [--requests 5000]

Starts the server on a free port, then for each client count runs that many client processes
(each its own connection, as separate control loops would be), each sending --requests
single-state requests back to back after 200 warm-up ones. Prints requests/s over all clients
and p50/p99/max round-trip latency per request, as a Markdown table and as JSON.
"""

import argparse
import json
import multiprocessing as mp
import os
import random
import subprocess
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "clients", "python"))
from visor_client import PolicyClient  # noqa: E402


def client(port, n, state_dim, seed, barrier, out):
    rng = random.Random(seed)
    states = [[rng.uniform(100, 600) for _ in range(6)] + [rng.uniform(-0.5, 0.5) for _ in range(state_dim - 6)]
              for _ in range(64)]
    with PolicyClient("127.0.0.1", port) as pi:
        for i in range(200):
            pi.act(states[i % 64])
        barrier.wait()
        lat = []
        t0 = time.perf_counter()
        for i in range(n):
            s = time.perf_counter_ns()
            pi.act(states[i % 64])
            lat.append(time.perf_counter_ns() - s)
        out.put((lat, time.perf_counter() - t0))


def pct(sorted_ns, p):
    return sorted_ns[min(len(sorted_ns) - 1, int(p / 100 * len(sorted_ns)))] / 1000.0


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--policy", required=True)
    ap.add_argument("--visor", default="target/release/visor")
    ap.add_argument("--clients", default="1,16")
    ap.add_argument("--requests", type=int, default=5000)
    a = ap.parse_args()
    srv = subprocess.Popen([a.visor, "serve-policy", a.policy, "--port", "0"], stdout=subprocess.PIPE, text=True)
    try:
        first = srv.stdout.readline()
        port = int(first.rsplit(":", 1)[1])
        with PolicyClient("127.0.0.1", port) as pi:
            state_dim = pi.info()["state_dim"]
        rows = []
        for c in [int(x) for x in a.clients.split(",")]:
            barrier = mp.Barrier(c)
            q = mp.Queue()
            ps = [mp.Process(target=client, args=(port, a.requests, state_dim, k, barrier, q)) for k in range(c)]
            for p in ps:
                p.start()
            res = [q.get() for _ in ps]
            for p in ps:
                p.join()
            lat = sorted(x for r in res for x in r[0])
            wall = max(r[1] for r in res)
            rows.append({"clients": c, "requests": len(lat), "requests_per_s": len(lat) / wall,
                         "p50_us": pct(lat, 50), "p99_us": pct(lat, 99), "max_us": lat[-1] / 1000.0})
        print("| clients | requests/s | p50 (µs) | p99 (µs) | max (µs) |")
        print("|---|---|---|---|---|")
        for r in rows:
            print(f"| {r['clients']} | {r['requests_per_s']:,.0f} | {r['p50_us']:.0f} | {r['p99_us']:.0f} | {r['max_us']:.0f} |")
        print(json.dumps({"cpus": os.cpu_count(), "rows": rows}))
    finally:
        srv.kill()
        srv.wait()


if __name__ == "__main__":
    main()
