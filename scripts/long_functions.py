#!/usr/bin/env python3
"""Lists the Rust functions longer than a limit (default 150 lines), longest first.

usage: scripts/long_functions.py [DIR] [LIMIT]     (DIR defaults to src)

A function runs from its `fn` line to the brace that closes its body (braces inside strings
and line comments are not counted). The count the structure issue uses: how many functions of
src/ are over 150 lines.
"""
import os
import re
import sys


def long_functions(root, limit):
    found = []
    for folder, _, files in os.walk(root):
        for name in files:
            if not name.endswith(".rs"):
                continue
            path = os.path.join(folder, name)
            lines = open(path, encoding="utf-8").read().split("\n")
            i = 0
            while i < len(lines):
                m = re.match(r"\s*(pub(\([^)]*\))?\s+)?(async\s+)?fn\s+(\w+)", lines[i])
                if m:
                    depth, started, j = 0, False, i
                    while j < len(lines):
                        text = re.sub(r'"([^"\\]|\\.)*"', '""', lines[j])
                        text = re.sub(r"//.*", "", text)
                        for ch in text:
                            if ch == "{":
                                depth += 1
                                started = True
                            elif ch == "}":
                                depth -= 1
                        if started and depth <= 0:
                            break
                        if not started and text.strip().endswith(";"):
                            break
                        j += 1
                    if j - i + 1 > limit:
                        found.append((j - i + 1, path, i + 1, m.group(4)))
                i += 1
    return sorted(found, reverse=True)


if __name__ == "__main__":
    root = sys.argv[1] if len(sys.argv) > 1 else "src"
    limit = int(sys.argv[2]) if len(sys.argv) > 2 else 150
    rows = long_functions(root, limit)
    for n, path, line, name in rows:
        print(f"{n:5d}  {path}:{line}  {name}")
    print(f"{len(rows)} functions over {limit} lines")
