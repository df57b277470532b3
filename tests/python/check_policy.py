"""Loads a visor policy with the `safetensors` package, runs it in numpy exactly as README's
torch module does, and checks the action against `visor act` (argv: visor binary, policy file)."""
import json
import subprocess
import sys

import numpy as np
from safetensors import safe_open
from safetensors.numpy import load_file

visor, policy = sys.argv[1], sys.argv[2]
t = load_file(policy)
with safe_open(policy, "np") as f:
    meta = f.metadata()
assert meta["format"] == "visor" and meta["kind"] == "policy", meta
bound = float(meta["action_bound"])
states = [
    np.array([600.0, 610.0, 900.0, 605.0, 600.0, 905.0, 0.1, 1.0, -2.5], dtype=np.float32),
    # a target far beyond one step: exercises the error clip
    np.array([600.0, 610.0, 900.0, 760.0, 450.0, 990.0, 0.1, 1.0, -2.5], dtype=np.float32),
]
for state in states:
    x = state.copy()
    if json.loads(meta["config"]).get("encoding", "raw") == "error" and meta["format_version"] != "1":
        x[3:6] -= x[0:3]                                   # [f, f* - f, q]
        clip = float(meta["error_clip"])                   # ||f* - f|| shortened to the data's reach
        n = np.linalg.norm(x[3:6])
        if n > clip:
            x[3:6] *= clip / n
    x = (x - t["obs_mean"]) / t["obs_std"]
    layers = sorted({int(k.split(".")[1]) for k in t if k.startswith("actor.")})
    for i, idx in enumerate(layers):
        x = x @ t[f"actor.{idx}.weight"].T + t[f"actor.{idx}.bias"]  # nn.Linear: weight is [out, in]
        x = np.tanh(x) if i == len(layers) - 1 else np.maximum(x, 0.0)
    ours = bound * x

    out = subprocess.run([visor, "act", "--policy", policy, "--state", ",".join(map(str, state))],
                         check=True, capture_output=True, text=True).stdout
    theirs = np.array(json.loads(out)["action"])
    assert np.allclose(ours, theirs, atol=1e-6), (ours, theirs)
    print(f"python policy check: ok ({ours})")
