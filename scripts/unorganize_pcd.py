#!/usr/bin/env python3
"""Writes an organized binary PCD (x y z float32, as `holeplan synth --pcd-encoding binary`
writes) as an unorganized one (HEIGHT 1), for measuring the organize stage:

    scripts/unorganize_pcd.py IN.pcd OUT.pcd            # the finite points only
    scripts/unorganize_pcd.py IN.pcd OUT.pcd --keep-nan # every point, missing ones as NaN

Pure Python (no NumPy): a 640x480 scene takes a few seconds."""
import math
import struct
import sys


def main(argv):
    if len(argv) < 3:
        sys.exit(__doc__)
    src, dst, keep_nan = argv[1], argv[2], "--keep-nan" in argv[3:]
    data = open(src, "rb").read()
    marker = b"DATA binary\n"
    at = data.find(marker)
    if at < 0:
        sys.exit(f"{src}: not a binary PCD (write it with --pcd-encoding binary)")
    header = data[:at].decode("ascii").splitlines()
    fields = next(line.split()[1:] for line in header if line.startswith("FIELDS"))
    if fields != ["x", "y", "z"]:
        sys.exit(f"{src}: fields {fields}, expected x y z")
    body = data[at + len(marker):]
    count = len(body) // 12
    values = struct.unpack(f"<{3 * count}f", body[: 12 * count])
    kept = bytearray()
    n = 0
    for i in range(count):
        if keep_nan or all(math.isfinite(v) for v in values[3 * i : 3 * i + 3]):
            kept += body[12 * i : 12 * i + 12]
            n += 1
    out = []
    for line in header:
        key = line.split()[0] if line.split() else ""
        if key == "WIDTH":
            line = f"WIDTH {n}"
        elif key == "HEIGHT":
            line = "HEIGHT 1"
        elif key == "POINTS":
            line = f"POINTS {n}"
        out.append(line)
    with open(dst, "wb") as f:
        f.write(("\n".join(out) + "\n").encode("ascii") + marker + bytes(kept))
    print(f"{dst}: {n} points")


if __name__ == "__main__":
    main(sys.argv)
