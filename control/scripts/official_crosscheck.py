#!/usr/bin/env python3
"""Cross-check `neat-rt control` against the *official* NEAT controller code.

Loads `PIDController` and `AttentionField.control_pid` unchanged from a
checkout of the official repository (read at run time, nothing is copied into
this project), runs random step sequences through both implementations and
reports the largest differences and the number of brake disagreements.

    python3 control/scripts/official_crosscheck.py \
        --official /work/.mirror/autonomousvision+neat/repo \
        [--cmd "target/debug/neat-rt control"] [--steps 20000] [--seed 1]

Needs numpy and torch (the official code takes tensors). The official agent's
post-processing (brake < 0.05 -> 0, throttle > brake -> brake 0) is applied
to the official output before comparing.
"""

import argparse
import ast
import json
import math
import subprocess
import sys
import tempfile
import types

import numpy as np
import torch


def git_show(repo, path):
    return subprocess.run(
        ["git", "-C", repo, "show", f"HEAD:{path}"], check=True, capture_output=True, text=True
    ).stdout


def load_official(repo):
    """Returns (PIDController class, control_pid function) from the official sources."""
    ns = {}
    exec(compile(git_show(repo, "neat/architectures/controller.py"), "controller.py", "exec"), ns)
    src = git_show(repo, "neat/architectures/__init__.py")
    tree = ast.parse(src)
    fn = None
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef) and node.name == "control_pid":
            fn = node
    if fn is None:
        sys.exit("control_pid not found in the official sources")
    mod = ast.Module(body=[fn], type_ignores=[])
    fns = {"np": np, "torch": torch}
    exec(compile(mod, "__init__.py:control_pid", "exec"), fns)
    return ns["PIDController"], fns["control_pid"]


def official_controller(PID):
    # Official GlobalConfig defaults (neat/config.py).
    c = types.SimpleNamespace(
        aim_dist=4.0, angle_thresh=0.3, dist_thresh=10, red_light_mult=0.0,
        max_throttle=0.75, brake_speed=0.4, brake_ratio=1.1, clip_delta=0.25,
    )
    c.turn_controller = PID(K_P=0.75, K_I=0.75, K_D=0.3, n=40)
    c.speed_controller = PID(K_P=5.0, K_I=0.5, K_D=1.0, n=40)
    return c


def random_steps(rng, n):
    steps = []
    for _ in range(n):
        p = np.array([rng.uniform(-2, 2), rng.uniform(-3, 1)])
        wps = [p.copy()]
        for _ in range(3):
            length = rng.uniform(0, 3.5)
            h = rng.uniform(-0.7, 0.7) if rng.random() < 0.75 else rng.uniform(-math.pi, math.pi)
            p = p + np.array([length * math.sin(h), -length * math.cos(h)])
            wps.append(p.copy())
        speed = rng.uniform(0, 8) if rng.random() < 0.75 else rng.uniform(0, 0.6)
        steps.append({
            "waypoints": [[float(np.float32(v)) for v in w] for w in wps],
            "speed": float(np.float32(speed)),
            "target": [float(np.float32(rng.uniform(-40, 40))), float(np.float32(rng.uniform(-60, 20)))],
            "red_light": bool(rng.random() < 0.1),
        })
    return steps


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--official", required=True)
    ap.add_argument("--cmd", default="target/debug/neat-rt control",
                    help="command that takes `--input FILE` and prints one JSON line per step")
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    PID, control_pid = load_official(a.official)
    ctl = official_controller(PID)
    steps = random_steps(np.random.default_rng(a.seed), a.steps)
    with tempfile.NamedTemporaryFile("w", suffix=".jsonl", delete=False) as f:
        for s in steps:
            f.write(json.dumps(s) + "\n")
        path = f.name
    out = subprocess.run(a.cmd.split() + ["--input", path], check=True,
                         capture_output=True, text=True).stdout.splitlines()
    if len(out) != len(steps):
        sys.exit(f"neat-rt printed {len(out)} lines for {len(steps)} steps")
    over = 0
    worst = {"steer": 0.0, "throttle": 0.0, "desired_speed": 0.0, "angle_final": 0.0}
    brake_diff = 0
    for k, (s, line) in enumerate(zip(steps, out)):
        ours = json.loads(line)
        wp = torch.tensor([s["waypoints"]], dtype=torch.float32)
        vel = torch.tensor([s["speed"]], dtype=torch.float32)
        tgt = torch.tensor([s["target"]], dtype=torch.float32)
        steer, throttle, brake, meta = control_pid(ctl, wp, vel, tgt, s["red_light"])
        steer, throttle, brake = float(steer), float(throttle), float(brake)
        if brake < 0.05:
            brake = 0.0
        if throttle > brake:
            brake = 0.0
        for key, ref in (("steer", steer), ("throttle", throttle),
                         ("desired_speed", meta["desired_speed"]), ("angle_final", meta["angle_final"])):
            worst[key] = max(worst[key], abs(ours[key] - ref))
        if abs(ours["steer"] - steer) > 2e-3 or abs(ours["throttle"] - throttle) > 2e-3:
            if over == 0:
                keys = ("angle", "angle_last", "angle_target", "angle_final", "desired_speed")
                print(f"first step beyond 2e-3: {k}: {s}\n  ours     "
                      + " ".join(f"{q}={ours[q]:.6f}" for q in keys) + "\n  official "
                      + " ".join(f"{q}={float(meta[q]):.6f}" for q in keys), file=sys.stderr)
            over += 1
        if ours["brake"] != brake:
            brake_diff += 1
            print(f"step {k}: brake {ours['brake']} vs official {brake}: {s}", file=sys.stderr)
    print(f"{len(steps)} steps against the official control_pid: "
          + ", ".join(f"max |{k} diff| {v:.3e}" for k, v in worst.items())
          + f"; {over} steps beyond 2e-3, brake disagreements {brake_diff}")
    # No threshold margins here (unlike the property tests): a decision taken
    # differently right at a threshold shows up as a disagreement.
    sys.exit(0 if over == 0 and brake_diff == 0 else 1)


if __name__ == "__main__":
    main()
