#!/usr/bin/env python3
"""Compares two holeplan JSON outputs field by field, leaving out what is timing.

usage: scripts/compare_json.py BEFORE.json AFTER.json

Used to check that a refactor leaves outputs identical (`holeplan detect`, `plan`, `eval
--json`, `eval --insertion-json`): keys ending in `_ms` (and `timings_ms`) are dropped, and
"in N ms" inside messages is normalised; floats must agree to 1e-9 relative. Prints each
difference with its path and the count; exits 1 when there is any.
"""
import json
import re
import sys


def strip(o):
    if isinstance(o, dict):
        return {k: strip(v) for k, v in o.items() if not k.endswith("_ms")}
    if isinstance(o, list):
        return [strip(x) for x in o]
    if isinstance(o, str):
        return re.sub(r"in \d+ ms", "in N ms", o)
    return o


def load(path):
    text = open(path, encoding="utf-8").read()
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return [json.loads(line) for line in text.splitlines() if line.strip().startswith("{")]


def diff(x, y, path=""):
    if type(x) is not type(y):
        print(path, "type", str(x)[:200], "|", str(y)[:200])
        return 1
    if isinstance(x, dict):
        n = 0
        for k in sorted(set(x) | set(y)):
            if k not in x or k not in y:
                print(f"{path}/{k} missing on one side")
                n += 1
            else:
                n += diff(x[k], y[k], f"{path}/{k}")
        return n
    if isinstance(x, list):
        if len(x) != len(y):
            print(path, "lengths", len(x), len(y))
            return 1
        return sum(diff(u, v, f"{path}/{i}") for i, (u, v) in enumerate(zip(x, y)))
    if x != y:
        if isinstance(x, float) and abs(x - y) <= 1e-9 * max(1.0, abs(x)):
            return 0
        print(path, str(x)[:300], "|", str(y)[:300])
        return 1
    return 0


if __name__ == "__main__":
    n = diff(strip(load(sys.argv[1])), strip(load(sys.argv[2])))
    print("differences:", n)
    sys.exit(1 if n else 0)
