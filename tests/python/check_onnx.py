"""Checks an exported policy: the ONNX checker accepts it, and onnxruntime's actions match
`visor act` on random states (near the data and far from it) within 1e-6.

    python3 tests/python/check_onnx.py VISOR POLICY.safetensors POLICY.onnx
Prints a JSON line: {"max_abs_diff": .., "states": .., "metadata": {..}}.
"""

import json
import subprocess
import sys

import numpy as np
import onnx
import onnxruntime as ort

visor, policy, path = sys.argv[1:4]
model = onnx.load(path)
onnx.checker.check_model(model, full_check=True)
meta = {p.key: p.value for p in model.metadata_props}
assert model.opset_import[0].version == 17, model.opset_import
s_dim, n = int(meta["state_dim"]), int(meta["action_dim"])
sess = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
inp = sess.get_inputs()[0]
assert inp.name == "state" and inp.type == "tensor(double)" and inp.shape[1] == s_dim, inp
assert isinstance(inp.shape[0], str), "the batch dimension must be dynamic"

rng = np.random.default_rng(7)
N = 24
f = np.concatenate([rng.uniform(50, 900, (N, 2)), rng.uniform(300, 2500, (N, 1))], 1)
err = rng.normal(0, 1, (N, 3)) * rng.choice([0.5, 5.0, 50.0, 500.0], (N, 1))
q = rng.uniform(-1.5, 1.5, (N, s_dim - 6))
states = np.concatenate([f, f + err, q], 1)
states[0, 3:6] = states[0, 0:3]  # on the target: the clip's 0 / 0 case
actions = sess.run(None, {"state": states})[0]
assert actions.shape == (N, n) and actions.dtype == np.float32
worst = 0.0
for i in range(N):
    out = subprocess.run([visor, "act", "--policy", policy, "--state", ",".join(repr(float(x)) for x in states[i])],
                         check=True, capture_output=True, text=True).stdout
    want = np.array(json.loads(out)["action"])
    worst = max(worst, float(np.abs(want - actions[i]).max()))
# One state alone (batch 1) gives the same as in the batch.
one = sess.run(None, {"state": states[3:4]})[0]
assert np.abs(one[0] - actions[3]).max() <= 1e-7
assert worst <= 1e-6, f"onnxruntime differs from visor act by {worst}"
print(json.dumps({"max_abs_diff": worst, "states": N, "metadata": meta}))
