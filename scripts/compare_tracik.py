#!/usr/bin/env python3
"""TRAC-IK (pytracik 0.0.3) on the TRAC-IK README protocol, for comparison with
`holeplan bench ik`: uniformly random joint vectors within limits, FK to a pose, solve from the
mid-range seed, 1e-5 tolerance, 5 ms timeout. Prints one JSON line per arm.

Set-up: python3 -m venv .venv && .venv/bin/pip install pytracik numpy
Use:    .venv/bin/python scripts/compare_tracik.py [--samples 10000] [--urdf data/baxter/baxter_electric_gripper.urdf]
Run it back to back with `holeplan bench ik` and compare the means (ratio).
"""
import argparse
import json
import time

import numpy as np
from trac_ik import TracIK

ap = argparse.ArgumentParser()
ap.add_argument("--samples", type=int, default=10000)
ap.add_argument("--urdf", default="data/baxter/baxter_electric_gripper.urdf")
ap.add_argument("--timeout", type=float, default=0.005)
args = ap.parse_args()

rng = np.random.default_rng(42)
for arm in ("left", "right"):
    ik = TracIK("base", f"{arm}_gripper", args.urdf, timeout=args.timeout, epsilon=1e-5, solver_type="Speed")
    lo, hi = ik.joint_limits
    seed = 0.5 * (lo + hi)
    times, solved = [], 0
    for _ in range(args.samples):
        q = rng.uniform(lo, hi)
        p, r = ik.fk(q)
        t0 = time.perf_counter()
        sol = ik.ik(p, r, seed_jnt_values=seed)
        times.append((time.perf_counter() - t0) * 1e6)
        if sol is not None:
            solved += 1
    times.sort()
    print(json.dumps({"chain": f"base -> {arm}_gripper", "samples": args.samples, "solved": solved,
                      "solve_rate": solved / args.samples, "mean_us": sum(times) / len(times),
                      "median_us": times[len(times) // 2]}))
