#!/usr/bin/env python3
"""Runs a `visor sweep` grid on an existing Ray cluster: one Ray task per (grid point, seed) job.

Ray schedules, retries and moves bytes; visor does the work. Each task runs
`visor sweep --job JOB.json --out TMP` on whichever node Ray picks (the job file carries the
resolved rig, the dataset recipe and the training config, so the node needs nothing but the
binary) and returns the job's two files, its policy and its result, through Ray's object store.
The driver writes them into the sweep directory under the names the local runner uses, then has
`visor sweep GRID --out DIR` assemble the same sweep.md and sweep.json a local run writes. No
shared filesystem is needed. Jobs already in the directory are skipped, so a driver that was
stopped and started again loses nothing; a task whose worker dies is retried by Ray.

    python3 cluster/ray_sweep.py GRID --out DIR [--address HOST:PORT] [--threads 1] [--ship]

`visor sweep GRID --out DIR --on ray` runs this same script.

How the binary reaches the nodes: by default every task runs `--visor` (default `visor` on the
node's PATH, so install it at the same place on every node); `--ship` instead uploads this
machine's binary with the job's runtime environment (Ray's `working_dir`), so the nodes need
only Ray and a compatible OS and CPU.
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("grid", help="the sweep's grid file (TOML or JSON)")
    p.add_argument("--out", required=True, help="the sweep directory")
    p.add_argument("--address", default=None,
                   help="Ray cluster address HOST:PORT (default: RAY_ADDRESS, else 'auto')")
    p.add_argument("--visor", default=None,
                   help="visor binary: on the driver, and on the nodes unless --ship (default: visor on PATH)")
    p.add_argument("--ship", action="store_true",
                   help="upload the driver's visor binary to the nodes in the runtime environment")
    p.add_argument("--threads", type=int, default=1, help="CPU threads per job (1 or 2); Ray reserves as many CPUs")
    p.add_argument("--backend", choices=["cpu", "gpu"], default="cpu",
                   help="tensor backend of each job; gpu reserves one GPU per task")
    p.add_argument("--simd", choices=["auto", "avx512", "avx2", "scalar"], default="auto",
                   help="CPU kernels of each job (visor sweep --simd): a named level must exist on every node")
    p.add_argument("--retries", type=int, default=3, help="Ray task retries after a worker or node dies")
    p.add_argument("--no-assemble", action="store_true",
                   help="only run the jobs (the caller assembles the report)")
    return p.parse_args(argv)


def die_with_parent():
    """Linux: the child gets SIGKILL when the worker that started it dies, so a killed task
    leaves no orphan training behind (Ray runs the retry elsewhere)."""
    try:
        import ctypes
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, 9)  # PR_SET_PDEATHSIG, SIGKILL
    except (OSError, AttributeError):
        pass


def run_visor(visor, args, tied=False):
    """Runs visor, raising with its stderr on failure (a job's error reaches the driver)."""
    r = subprocess.run([visor] + args, capture_output=True, text=True,
                       preexec_fn=die_with_parent if tied and sys.platform == "linux" else None)
    if r.returncode != 0:
        raise RuntimeError(f"visor {' '.join(args)} exited {r.returncode}: {r.stderr.strip()}")
    return r.stdout


def run_job(visor, ship, listing, threads, backend, simd):
    """One job on a Ray worker: returns (index, result bytes, policy bytes, seconds on the node)."""
    t0 = time.time()
    if ship:
        # The runtime environment's working_dir is the task's current directory.
        visor = os.path.abspath("visor")
    with tempfile.TemporaryDirectory(prefix="visor-job-") as d:
        spec = os.path.join(d, "job.json")
        with open(spec, "w") as f:
            json.dump(listing["job"], f)
        out = os.path.join(d, "out")
        run_visor(visor, ["sweep", "--job", spec, "--out", out,
                          "--threads", str(threads), "--backend", backend, "--simd", simd], tied=True)
        with open(os.path.join(out, listing["result_file"]), "rb") as f:
            result = f.read()
        with open(os.path.join(out, listing["policy_file"]), "rb") as f:
            policy = f.read()
    return listing["index"], result, policy, time.time() - t0


def write_atomic(path, data):
    """Writes through a temporary file and a rename, as visor does: never a torn file."""
    os.makedirs(os.path.dirname(path), exist_ok=True)
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def main(argv):
    a = parse_args(argv)
    visor = a.visor or shutil.which("visor") or "visor"
    listings = json.loads(run_visor(visor, ["sweep", a.grid, "--list-jobs", "--out", a.out]))
    todo = [j for j in listings if not j["done"]]
    print(f"ray sweep: {len(listings)} jobs, {len(listings) - len(todo)} already in {a.out}, "
          f"{len(todo)} to run", file=sys.stderr, flush=True)
    if todo:
        import ray

        env = {}
        ship_dir = None
        if a.ship:
            ship_dir = tempfile.mkdtemp(prefix="visor-ship-")
            shutil.copy2(visor, os.path.join(ship_dir, "visor"))
            env = {"working_dir": ship_dir}
        address = a.address or os.environ.get("RAY_ADDRESS") or "auto"
        t0 = time.time()
        ray.init(address=address, runtime_env=env or None, log_to_driver=False)
        print(f"ray: connected to {address} in {time.time() - t0:.2f} s", file=sys.stderr, flush=True)
        task = ray.remote(run_job).options(
            num_cpus=a.threads,
            num_gpus=1 if a.backend == "gpu" else 0,
            max_retries=a.retries,
            retry_exceptions=False,
        )
        submitted = time.time()
        by_ref = {task.remote(visor, a.ship, j, a.threads, a.backend, a.simd): j for j in todo}
        pending = list(by_ref)
        failures = []
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            ref = done[0]
            j = by_ref[ref]
            try:
                index, result, policy, secs = ray.get(ref)
            except Exception as e:  # a job that failed every try: report it, keep the rest
                failures.append((j["index"], str(e)))
                print(f"job {j['index']} failed: {e}", file=sys.stderr, flush=True)
                continue
            # The policy first, then the result that vouches for it (as the local runner).
            write_atomic(os.path.join(a.out, j["policy_file"]), policy)
            write_atomic(os.path.join(a.out, j["result_file"]), result)
            print(f"job {index} done: {secs:.2f} s on the node, "
                  f"{time.time() - submitted:.2f} s after submission", file=sys.stderr, flush=True)
        ray.shutdown()
        if ship_dir:
            shutil.rmtree(ship_dir, ignore_errors=True)
        if failures:
            print(f"{len(failures)} jobs failed; start the sweep again to rerun them", file=sys.stderr)
            return 1
    if not a.no_assemble:
        sys.stdout.write(run_visor(visor, ["sweep", a.grid, "--out", a.out]))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
