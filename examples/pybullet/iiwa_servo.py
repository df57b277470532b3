#!/usr/bin/env python3
"""visor's learned controller driving a KUKA LBR iiwa in PyBullet, an engine nobody here wrote.

    python3 examples/pybullet/iiwa_servo.py --out runs/pybullet [--visor target/release/visor]
        [--steps 100000] [--experiments circle,static-random]

1. visor builds an iiwa rig from PyBullet's own `pybullet_data/kuka_iiwa/model.urdf` (with the
   camera and workspace of examples/kuka_iiwa/rig.toml), collects the dataset in its simulator and
   trains MN-MD3+BC.
2. visor's URDF forward kinematics is checked against PyBullet's `getLinkState` on random poses.
3. PyBullet loads the same URDF (fixed base, gravity on). Every control period (0.05 s, 12 physics
   steps of 1/240 s) the loop reads the joint angles from PyBullet, computes the tool point's
   (u, v, depth) with the rig's camera model (below, the same as visor's), asks
   `visor serve-policy` for Δq over TCP, and sends q + Δq to PyBullet's position controllers.
   With `--data pybullet` the training data are not visor's at all: random motion is recorded
   in PyBullet (measured joints and features, a CSV as a robot logger writes it) and turned into
   a dataset by `visor dataset import`; the default trains one policy on each and reports both.
4. The targets are visor's own experiments (`visor inspect episodes`), and `visor eval` runs the
   same policy on them in visor's simulator, so the two columns of the report compare like with
   like: the same start joints, the same per-step targets, the same metrics.

Camera model (visor's `camera::pinhole`): world-from-camera pose T = [R | e]; a world point p is
p_c = Rᵀ (p − e) in the camera frame (+z forward, +y down in the image), and its features are
u = fx·x/z + cx, v = fy·y/z + cy, depth = 1000·z (mm). A `look_at` pose has z = (target − eye)/|·|,
x = (−up) × z normalised, y = z × x.

Writes report.md and report.json to --out; prints the table.
"""

import argparse
import json
import math
import os
import random
import subprocess
import sys
import time

import numpy as np
import pybullet as pb
import pybullet_data

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.normpath(os.path.join(HERE, "..", ".."))
sys.path.insert(0, os.path.join(ROOT, "clients", "python"))
from visor_client import PolicyClient  # noqa: E402

DT = 0.05  # visor's DT_SIM: control period of the tracking experiments (s)
PHYSICS_HZ = 240
TOOL = [0.0, 0.0, 0.045]
TOOL_LINK = 6  # lbr_iiwa_link_7 is the child of joint index 6


def run(cmd, **kw):
    r = subprocess.run(cmd, capture_output=True, text=True, **kw)
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({r.returncode}):\n{r.stderr}")
    return r.stdout


def rig_file(out, urdf, controlled=True, tool=TOOL):
    """examples/kuka_iiwa/rig.toml with PyBullet's URDF (and optionally every joint controlled)."""
    text = open(os.path.join(ROOT, "examples", "kuka_iiwa", "rig.toml")).read()
    text = text.replace('urdf = "model.urdf"', f'urdf = "{urdf}"')
    if not controlled:
        text = "\n".join(l for l in text.splitlines() if not l.startswith("controlled ="))
    text = text.replace("tool = [0.0, 0.0, 0.045]", f"tool = [{tool[0]}, {tool[1]}, {tool[2]}]")
    path = os.path.join(out, "rig.toml" if controlled else "rig_all_joints.toml")
    with open(path, "w") as f:
        f.write(text)
    return path


class Camera:
    def __init__(self, spec):
        i = spec["intrinsics"]
        self.fx, self.fy, self.cx, self.cy = i["fx"], i["fy"], i["cx"], i["cy"]
        pose = spec["pose"]
        if "look_at" in pose:
            la = pose["look_at"]
            eye, target, up = (np.array(la[k], float) for k in ("eye", "target", "up"))
            z = target - eye
            z /= np.linalg.norm(z)
            x = np.cross(-up, z)
            x /= np.linalg.norm(x)
            y = np.cross(z, x)
            self.R, self.e = np.stack([x, y, z], axis=1), eye
        elif "matrix" in pose:
            m = np.array(pose["matrix"], float)
            self.R, self.e = m[:3, :3], m[:3, 3]
        else:
            t = pose["translation_rpy"]
            r, p, yw = (math.radians(a) for a in t["rpy_deg"])
            rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
            ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
            rz = np.array([[math.cos(yw), -math.sin(yw), 0], [math.sin(yw), math.cos(yw), 0], [0, 0, 1]])
            self.R, self.e = rz @ ry @ rx, np.array(t["xyz"], float)

    def features(self, p):
        c = self.R.T @ (np.asarray(p, float) - self.e)
        return [self.fx * c[0] / c[2] + self.cx, self.fy * c[1] / c[2] + self.cy, 1000.0 * c[2]]


class Iiwa:
    """The iiwa in PyBullet: joint angles in, tool point out, position control."""

    def __init__(self, urdf, gain):
        self.gain = gain
        self.cid = pb.connect(pb.DIRECT)
        pb.setGravity(0, 0, -9.81, physicsClientId=self.cid)
        pb.setTimeStep(1.0 / PHYSICS_HZ, physicsClientId=self.cid)
        self.body = pb.loadURDF(urdf, useFixedBase=True, physicsClientId=self.cid)
        self.n = pb.getNumJoints(self.body, physicsClientId=self.cid)
        self.joints = list(range(self.n))
        self.forces = [pb.getJointInfo(self.body, j, physicsClientId=self.cid)[10] for j in self.joints]

    def reset(self, q_full):
        for j, v in zip(self.joints, q_full):
            pb.resetJointState(self.body, j, v, 0.0, physicsClientId=self.cid)
        self.command(q_full)

    def q(self):
        return [s[0] for s in pb.getJointStates(self.body, self.joints, physicsClientId=self.cid)]

    def tool_point(self, tool=TOOL):
        s = pb.getLinkState(self.body, TOOL_LINK, computeForwardKinematics=True, physicsClientId=self.cid)
        pos, orn = np.array(s[4]), s[5]  # the URDF link frame (not the centre of mass)
        R = np.array(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)
        return pos + R @ np.array(tool)

    def command(self, q_full):
        pb.setJointMotorControlArray(self.body, self.joints, pb.POSITION_CONTROL, targetPositions=list(q_full),
                                     forces=self.forces, positionGains=[self.gain] * self.n,
                                     physicsClientId=self.cid)

    def step(self, seconds):
        for _ in range(round(seconds * PHYSICS_HZ)):
            pb.stepSimulation(physicsClientId=self.cid)


def fk_check(visor, out, urdf, robot, limits, poses, seed=1):
    """visor's URDF FK against PyBullet's getLinkState on random poses within the limits (m)."""
    rig_all = rig_file(out, urdf, controlled=False, tool=[0.0, 0.0, 0.0])
    rng = random.Random(seed)
    worst = 0.0
    for _ in range(poses):
        q = [rng.uniform(lo, hi) for lo, hi in limits]
        robot.reset(q)
        fk = json.loads(run([visor, "inspect", "fk", "--arm", rig_all, "--q", ",".join(repr(v) for v in q)]))
        worst = max(worst, float(np.abs(np.array(fk["tool_point"]) - robot.tool_point([0.0, 0.0, 0.0])).max()))
    return worst


def metrics(f, t, threshold):
    """visor's run metrics (eval::metrics): e_k = |f_k − f*_k| after the k-th action."""
    e = [math.dist(a, b) for a, b in zip(f, t)]
    conv = len(e) + 1
    for k in range(len(e), 0, -1):
        if e[k - 1] >= threshold:
            break
        conv = k
    mae = sum(abs(a - b) for a, b in zip(f[-1], t[-1])) / 3.0
    return {"mean_error": sum(e) / len(e), "convergence_steps": conv, "final_mae": mae}


def servo(robot, cam, client, ep, controlled, bound, limits_c):
    """One episode in PyBullet under the served policy; returns the features when control starts
    (after the arm settled) and those reached per step."""
    q_full = list(ep["start_q_full"])
    robot.reset(q_full)
    robot.step(0.5)  # settle under gravity at the start pose, as the robot would
    start = cam.features(robot.tool_point())
    reached = []
    for target in ep["targets"]:
        q = robot.q()
        qc = [q[j] for j in controlled]
        f = cam.features(robot.tool_point())
        dq = client.act(f + list(target) + qc)
        cmd = list(q_full)
        for k, j in enumerate(controlled):
            # visor's StepLimits: |Δq| ≤ bound and q + Δq inside the joint limits.
            d = max(-bound, min(bound, dq[k]))
            lo, hi = limits_c[k]
            cmd[j] = max(lo, min(hi, qc[k] + d))
        robot.command(cmd)
        robot.step(DT)
        reached.append(cam.features(robot.tool_point()))
    return start, reached


def record(robot, cam, spec, controlled, limits, episodes, steps, seed, path):
    """Random joint motion recorded in PyBullet, as a robot logger would: the same motion law as
    `visor dataset` (an Ornstein-Uhlenbeck joint velocity, |step| < 0.05 rad, a weak spring to
    the start pose, bouncing off the limits), commanded through position control; the log holds
    the *measured* joints and features, with empty features where the tool leaves the view.
    Returns (rows, rows that lost the feature)."""
    rng = random.Random(seed)
    home = [math.radians(h) for h in spec["arm"]["home_deg"]]
    lim_c = [limits[j] for j in controlled]
    w, h = spec["camera"]["intrinsics"]["width"], spec["camera"]["intrinsics"]["height"]
    d_lo, d_hi = spec["camera"]["depth_range_mm"]
    vmax, sigma, persistence, spring, margin = 0.05 * (1 - 1e-6), 0.006, 0.9, 0.02, 0.15

    def visible(f, m=0.0):
        return m * w <= f[0] < (1 - m) * w and m * h <= f[1] < (1 - m) * h and d_lo <= f[2] <= d_hi

    rows = lost = 0
    with open(path, "w") as out:
        out.write("episode,t," + ",".join(f"q{k + 1}" for k in range(len(controlled))) + ",u,v,depth\n")
        for e in range(episodes):
            while True:  # a random start with the tool well inside the image
                q0 = [rng.uniform(lo, hi) for lo, hi in lim_c]
                full = list(home)
                for k, j in enumerate(controlled):
                    full[j] = q0[k]
                robot.reset(full)
                if visible(cam.features(robot.tool_point()), margin):
                    break
            robot.step(0.5)
            cmd, v = list(q0), [0.0] * len(q0)
            for t in range(steps + 1):
                q = robot.q()
                f = [float(x) for x in cam.features(robot.tool_point())]
                qs = ",".join(repr(float(q[j])) for j in controlled)
                if visible(f):
                    out.write(f"{e},{t * DT:.3f},{qs},{f[0]!r},{f[1]!r},{f[2]!r}\n")
                else:
                    out.write(f"{e},{t * DT:.3f},{qs},,,\n")
                    lost += 1
                rows += 1
                for k in range(len(cmd)):
                    v[k] = max(-vmax, min(vmax, persistence * v[k] - spring * (cmd[k] - q0[k]) + sigma * rng.gauss(0, 1)))
                    lo, hi = lim_c[k]
                    if not lo <= cmd[k] + v[k] <= hi:
                        v[k] = -v[k]
                    cmd[k] = max(lo, min(hi, cmd[k] + v[k]))
                for k, j in enumerate(controlled):
                    full[j] = cmd[k]
                robot.command(full)
                robot.step(DT)
    return rows, lost


def evaluate(a, rig, policy, robot, cam, controlled, limits, label):
    """The policy in PyBullet and in visor's simulator on visor's experiments: one row each."""
    rows = []
    cmd = [a.visor, "serve-policy", policy, "--port", "0"] + (["--controller"] if a.controller else [])
    server = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    try:
        port = int(server.stdout.readline().rsplit(":", 1)[1])
        with PolicyClient("127.0.0.1", port) as client:
            bound = client.info()["action_bound"]
            limits_c = [limits[j] for j in controlled]
            for exp in a.experiments.split(","):
                eps = json.loads(run([a.visor, "inspect", "episodes", "--arm", rig, "--experiment", exp]))
                thr = eps["convergence_threshold"]
                runs = []
                for ep in eps["episodes"]:
                    if a.controller:
                        client.reset()
                    start, f = servo(robot, cam, client, ep, controlled, bound, limits_c)
                    start_err = math.dist(start, ep["targets"][-1])
                    m = metrics(f, ep["targets"], thr)
                    m["start_error"] = start_err
                    m["end_error"] = math.dist(f[-1], ep["targets"][-1])
                    runs.append(m)
                ev_dir = os.path.join(a.out, f"visor_eval_{label}_{exp}")
                run([a.visor, "eval", "--policy", policy, "--arm", rig, "--experiment", exp,
                     "--controllers", "mnmd3bc,ibvs", "--out", ev_dir])
                res = json.load(open(os.path.join(ev_dir, "results.json")))[0]
                own = {c["controller"]: c for c in res["controllers"]}
                keys = ("mean_error", "convergence_steps", "final_mae")
                rows.append({
                    "data": label,
                    "experiment": exp,
                    "episodes": len(runs),
                    "pybullet": {k: sum(r[k] for r in runs) / len(runs) for k in keys},
                    "pybullet_diverged": sum(r["end_error"] > r["start_error"] for r in runs),
                    "pybullet_diverged_runs": [(i, r["start_error"], r["end_error"]) for i, r in enumerate(runs)
                                               if r["end_error"] > r["start_error"]],
                    "visor": {k: own["MN-MD3+BC"][k]["mean"] for k in keys},
                    "visor_ibvs": {k: own["IBVS (calibrated)"][k]["mean"] for k in keys},
                })
    finally:
        server.kill()
        server.wait()
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--visor", default=os.path.join(ROOT, "target", "release", "visor"))
    ap.add_argument("--steps", type=int, default=100000, help="training steps")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--experiments", default="spiral,circle,static-random")
    ap.add_argument("--fk-poses", type=int, default=50)
    ap.add_argument("--position-gain", type=float, default=0.3,
                    help="PyBullet position-control gain (its default 0.1 reaches 70%% of a step in one "
                         "0.05 s period, 0.3 about 98%%, closer to a stiff industrial joint controller)")
    ap.add_argument("--data", default="visor,pybullet",
                    help="where the training data come from: `visor` (visor's simulator, `visor dataset`), "
                         "`pybullet` (recorded in PyBullet, then `visor dataset import`), or both")
    ap.add_argument("--controller", action="store_true",
                    help="serve visor's whole learned controller (step guard, static-target aids, step "
                         "limits; `serve-policy --controller`) instead of the bare policy")
    ap.add_argument("--record-episodes", type=int, default=256)
    ap.add_argument("--record-steps", type=int, default=125)
    ap.add_argument("--policy", help="evaluate this trained policy instead of collecting and training")
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    urdf = os.path.join(pybullet_data.getDataPath(), "kuka_iiwa", "model.urdf")
    rig = rig_file(a.out, urdf)
    spec = json.loads(run([a.visor, "inspect", "rig", "--arm", rig]))
    cam = Camera(spec["camera"])
    joints = spec["arm"]["joints"]
    controlled = spec["arm"]["controlled"]
    limits = [(j["lower"], j["upper"]) for j in joints]
    robot = Iiwa(urdf, a.position_gain)
    fk_err = fk_check(a.visor, a.out, urdf, robot, limits, a.fk_poses)

    rows, imports, timing = [], {}, {}
    sources = ["given"] if a.policy else a.data.split(",")
    for src in sources:
        t0 = time.time()
        if src == "given":
            policy = a.policy
        else:
            data = os.path.join(a.out, f"iiwa_{src}.visor")
            if src == "visor":
                run([a.visor, "dataset", "--arm", rig, "--out", data, "--seed", str(a.seed)])
            elif src == "pybullet":
                csv = os.path.join(a.out, "recorded_in_pybullet.csv")
                n_rows, n_lost = record(robot, cam, spec, controlled, limits, a.record_episodes,
                                        a.record_steps, a.seed, csv)
                imp = json.loads(run([a.visor, "dataset", "import", csv, "--rig", rig, "--out", data,
                                      "--feature-loss", "split", "--json"]))
                imports[src] = imp["import"]
            else:
                raise SystemExit(f"--data: unknown source `{src}` (visor, pybullet)")
            policy = os.path.join(a.out, f"iiwa_{src}.safetensors")
            run([a.visor, "train", "--dataset", data, "--out", policy, "--steps", str(a.steps),
                 "--seed", str(a.seed)])
        timing[src] = time.time() - t0
        rows += evaluate(a, rig, policy, robot, cam, controlled, limits, src)

    lines = [
        f"PyBullet 3.2.7, KUKA LBR iiwa from pybullet_data; MN-MD3+BC trained {a.steps} steps (seed {a.seed}), "
        f"served by `visor serve-policy{' --controller' if a.controller else ''}`; "
        f"position-control gain {a.position_gain}.",
        f"visor URDF FK vs PyBullet getLinkState, {a.fk_poses} random poses: max error {fk_err:.2e} m.",
    ]
    for src, imp in imports.items():
        lines.append(f"Recorded in PyBullet: {imp['rows']} rows in {imp['episodes_in_file']} episodes, "
                     f"{imp['feature_lost_rows']} lost the feature, {imp['steps_over_bound']} steps over the bound; "
                     f"kept {imp['rows_kept']} rows in {imp['episodes_kept']} runs.")
    lines += [
        "",
        "| training data | experiment | episodes | PyBullet: mean error / conv. steps / final MAE | "
        "visor's simulator: same | visor, calibrated IBVS | PyBullet runs ending further than they started |",
        "|---|---|---|---|---|---|---|",
    ]
    fmt = lambda m: f"{m['mean_error']:.2f} / {m['convergence_steps']:.1f} / {m['final_mae']:.2f}"  # noqa: E731
    for r in rows:
        lines.append(f"| {r['data']} | {r['experiment']} | {r['episodes']} | {fmt(r['pybullet'])} | "
                     f"{fmt(r['visor'])} | {fmt(r['visor_ibvs'])} | {r['pybullet_diverged']} |")
    report = "\n".join(lines) + "\n"
    open(os.path.join(a.out, "report.md"), "w").write(report)
    json.dump({"fk_max_error_m": fk_err, "position_gain": a.position_gain, "seconds": timing,
               "steps": a.steps, "imports": imports, "rows": rows},
              open(os.path.join(a.out, "report.json"), "w"), indent=2)
    print(report)


if __name__ == "__main__":
    main()
