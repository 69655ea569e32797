#!/usr/bin/env python3
"""Worst-case memory of `holeplan serve` with the shipped manifest's settings.

Starts the server with deploy/k8s/configmap.yaml's limits, then 8 POST /v1/detect of a 12 MB
binary organized PCD (1000 x 1000, the manifest's max_points; 2 run, 4 queue, the rest are
refused) and,
a second later, 8 slow uploads that send 15 MiB of a 16 MiB body and stall (they hold bodies
in receipt up to max_inflight_body_bytes; the rest are refused). Samples the server's RSS every 20 ms until every
request has ended and prints the peak against the pod's 512 MiB.

usage: scripts/worst_case_memory.py [target/release/holeplan]
"""
import http.client
import os
import random
import re
import socket
import struct
import subprocess
import sys
import threading
import time

BIN = sys.argv[1] if len(sys.argv) > 1 else "target/release/holeplan"
HTTP_PORT, GRPC_PORT = 18651, 18650
env = dict(os.environ)
conf = open(os.path.join(os.path.dirname(__file__), "..", "deploy/k8s/configmap.yaml")).read()
for k, v in re.findall(r'^\s+(HOLEPLAN_[A-Z_]+): "([^"]*)"', conf, re.M):
    env[k] = v
env["HOLEPLAN_GRPC_ADDR"] = f"127.0.0.1:{GRPC_PORT}"
env["HOLEPLAN_HTTP_ADDR"] = f"127.0.0.1:{HTTP_PORT}"
env["HOLEPLAN_LOG_FORMAT"] = "json"
server = subprocess.Popen([BIN, "serve"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def rss_mb():
    with open(f"/proc/{server.pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return 0.0


for _ in range(100):
    try:
        socket.create_connection(("127.0.0.1", HTTP_PORT), 0.2).close()
        break
    except OSError:
        time.sleep(0.1)

side = 1000
n = side * side
rng = random.Random(1)
pts = bytearray()
for v in range(side):
    for u in range(side):
        # An organized 1000 x 1000 view of a tilted table with noise: the detector's grids
        # at the manifest's max_points.
        z = 1.2 + 0.6 * v / side + rng.gauss(0, 0.003)
        pts += struct.pack("<fff", (u - 500) / 700 * z, (v - 500) / 700 * z, z)
header = (
    "VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
    f"WIDTH {side}\nHEIGHT {side}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA binary\n"
).encode()
body = header + bytes(pts)
results = []


def detect():
    c = http.client.HTTPConnection("127.0.0.1", HTTP_PORT, timeout=120)
    try:
        c.request("POST", "/v1/detect", body=body)
        r = c.getresponse()
        text = r.read().decode(errors="replace")
        why = re.search(r'"message":\s*"([^"]{0,60})', text)
        err = re.search(r'"error":\s*"([^"]{0,50})', text)
        results.append(f"{r.status} {err.group(1) if err else ''}".strip())
    except Exception as e:  # noqa: BLE001
        results.append(str(e))


def slow_upload():
    s = socket.create_connection(("127.0.0.1", HTTP_PORT))
    total = 16 << 20
    s.sendall(f"POST /v1/detect HTTP/1.1\r\nHost: x\r\nContent-Length: {total}\r\n\r\n".encode())
    try:
        s.sendall(b"x" * (15 << 20))
        time.sleep(8)
    except OSError:
        pass
    s.close()


peak = [rss_mb()]
stop = threading.Event()


def sample():
    while not stop.is_set():
        peak[0] = max(peak[0], rss_mb())
        time.sleep(0.02)


threading.Thread(target=sample, daemon=True).start()
base = rss_mb()
# The detections first (so that they are received and become jobs), then the slow uploads
# on top of the running and queued jobs.
threads = [threading.Thread(target=detect) for _ in range(8)]
for t in threads:
    t.start()
time.sleep(1.0)
slow = [threading.Thread(target=slow_upload) for _ in range(8)]
for t in slow:
    t.start()
for t in threads + slow:
    t.join()
time.sleep(0.5)
stop.set()
server.terminate()
server.wait(timeout=30)
codes = {}
for r in results:
    codes[r] = codes.get(r, 0) + 1
print(f"RSS at start {base:.0f} MB, peak {peak[0]:.0f} MB (pod limit 512 MiB = 537 MB); detect answers: {codes}")
sys.exit(0 if peak[0] < 512 * 1.048576 else 1)
