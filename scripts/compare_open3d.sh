#!/usr/bin/env bash
# Back-to-back comparison of `holeplan bench perception` with the Open3D peer chain
# (../shared/bench/open3d_perception.py) on the same files, alternating runs, and the ratio of
# the medians of the whole chain (reading excluded on both sides).
#
# Usage: scripts/compare_open3d.sh PEER_SCRIPT PYTHON [ROUNDS]
#   PEER_SCRIPT  path to open3d_perception.py
#   PYTHON       a Python with open3d-cpu==0.20.0 and scipy
#                (python3 -m venv .venv && .venv/bin/pip install open3d-cpu==0.20.0 scipy)
#                (open3d imports libusb-1.0: on Debian, apt-get install libusb-1.0-0)
set -euo pipefail
peer=${1:?peer script}
py=${2:?python with open3d}
rounds=${3:-3}
cd "$(dirname "$0")/.."
cargo build --release --quiet
bin=target/release/holeplan
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
"$bin" synth --out "$tmp" --first-seed 1000 --count 1 2>/dev/null
files=("$tmp/1000.pcd" data/scans/mosd_test64.pcd)
for f in "${files[@]}"; do
  ours=(); theirs=()
  for _ in $(seq "$rounds"); do
    ours+=("$("$bin" bench perception --cloud "$f" --reps 30 | python3 -c 'import json,sys; print(json.load(sys.stdin)["total_median_ms"])')")
    theirs+=("$("$py" "$peer" "$f" --threads 2 --reps 5 | python3 -c 'import json,sys; print(json.load(sys.stdin)["total_median_ms"])')")
  done
  python3 - "$f" "${ours[*]}" "${theirs[*]}" <<'PY'
import statistics, sys
name, ours, theirs = sys.argv[1], [float(x) for x in sys.argv[2].split()], [float(x) for x in sys.argv[3].split()]
mo, mt = statistics.median(ours), statistics.median(theirs)
print(f"| {name.split('/')[-1]} | {mo:.2f} | {mt:.1f} | {mt/mo:.1f}x |  (runs: ours {ours}, Open3D {theirs})")
PY
done
