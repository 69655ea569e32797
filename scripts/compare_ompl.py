#!/usr/bin/env python3
"""Back-to-back RRT-Connect comparison on the 7-D arm problem: `holeplan bench rrt` against
OMPL 1.5's C++ RRTConnect (`bench_ompl.cpp` of the benchmark set-up, Debian libompl-dev), the
same seeds, in one sitting. Prints per-seed and pooled medians and their ratio.

usage: scripts/compare_ompl.py BENCH_DIR [--seeds 5] [--holeplan target/release/holeplan]
BENCH_DIR holds bench_ompl.cpp and arm_problem.txt; the C++ peer is built into /tmp if missing.
"""
import argparse
import json
import os
import re
import statistics
import subprocess

ap = argparse.ArgumentParser()
ap.add_argument("bench_dir")
ap.add_argument("--seeds", type=int, default=5)
ap.add_argument("--holeplan", default="target/release/holeplan")
a = ap.parse_args()

peer = "/tmp/bench_ompl_cpp"
if not os.path.exists(peer):
    subprocess.run(["g++", "-O2", "-std=c++17", "-I/usr/include/ompl-1.5", "-I/usr/include/eigen3",
                    os.path.join(a.bench_dir, "bench_ompl.cpp"), "-lompl", "-o", peer], check=True)
problem_txt = os.path.join(a.bench_dir, "arm_problem.txt")
ours_all, peer_all = [], []
print("| seed | ours solved | ours median ms | ours p90 ms | OMPL solved | OMPL median ms | OMPL p90 ms |")
print("|---|---:|---:|---:|---:|---:|---:|")
for seed in range(1, a.seeds + 1):
    # Ours: one seed per run so that the two alternate.
    out = subprocess.run([a.holeplan, "bench", "rrt", "--seeds", "1", "--first-seed", str(seed)],
                         check=True, capture_output=True, text=True).stdout
    r = json.loads(out)[0]
    ours_all += r["solve_ms"]
    txt = subprocess.run([peer, problem_txt, "10", str(seed)], check=True, capture_output=True,
                         text=True).stdout
    times = [float(m.group(2)) for m in re.finditer(r"query\s+\d+ ok (\d) solve_ms ([0-9.]+)", txt)]
    solved = sum(int(m.group(1)) for m in re.finditer(r"query\s+\d+ ok (\d)", txt))
    peer_all += times
    q = lambda v: statistics.quantiles(v, n=10, method="inclusive")[-1]
    print(f"| {seed} | {r['solved']}/50 | {r['solve_ms_median']:.2f} | {r['solve_ms_p90']:.1f} | "
          f"{solved}/50 | {statistics.median(times):.2f} | {q(times):.1f} |")
mo, mp = statistics.median(ours_all), statistics.median(peer_all)
print(f"\npooled over {len(ours_all)} queries: ours median {mo:.2f} ms, OMPL median {mp:.2f} ms, "
      f"ratio OMPL/ours {mp / mo:.2f}")
