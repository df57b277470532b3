"""README's npz recipe both ways with numpy: a visor `.npz` reads as D4RL arrays, and the same
data saved from Python (float64, np.savez_compressed, bool terminals, with or without
`offsets`) reads back in visor as the same dataset (argv: visor binary, scratch directory)."""
import json
import os
import subprocess
import sys

import numpy as np

visor, d = sys.argv[1], sys.argv[2]
src = os.path.join(d, "w.npz")
subprocess.run([visor, "dataset", "--arm", "wpr1", "--episodes", "3", "--steps", "60",
                "--offsets", "3", "--format", "npz", "--out", src], check=True,
               capture_output=True)


def inspect(path):
    r = subprocess.run([visor, "inspect", "dataset", path, "--json"], capture_output=True,
                       text=True)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


z = np.load(src)
meta = json.loads(bytes(z["visor_meta"]))
n, s, a = meta["count"], meta["state_dim"], meta["action_dim"]
assert z["observations"].shape == (n, s) and z["observations"].dtype == np.float32
assert z["next_observations"].shape == (n, s)
assert z["actions"].shape == (n, a) and z["rewards"].shape == (n,)
assert z["terminals"].shape == (n,) and z["offsets"].dtype == np.uint16
assert {1, 2, 3} <= set(z["offsets"].tolist())  # k = 1..3 (and the exact pairs' j, 0 for holds)
want = inspect(src)

arrays = {k: z[k] for k in z.files}
doubles = {k: (v.astype(np.float64) if v.dtype == np.float32 else v) for k, v in arrays.items()}
doubles["terminals"] = arrays["terminals"].astype(bool)
comp = os.path.join(d, "compressed.npz")
np.savez_compressed(comp, **doubles)
assert inspect(comp) == want, (inspect(comp), want)

# A plain D4RL file without `offsets`: every transition reads as k = 1, the rest unchanged.
plain = os.path.join(d, "d4rl.npz")
np.savez(plain, **{k: v for k, v in doubles.items() if k != "offsets"})
got = inspect(plain)
assert got["transitions"] == n and got["feature_range"] == want["feature_range"], got

# A float array of the wrong length is refused, naming the file and the array.
bad = os.path.join(d, "bad.npz")
np.savez(bad, **{**arrays, "rewards": arrays["rewards"][:-1]})
r = subprocess.run([visor, "inspect", "dataset", bad], capture_output=True, text=True)
assert r.returncode == 2 and "bad.npz" in r.stderr and "rewards" in r.stderr, r.stderr
print("npz ok:", n, "transitions")
