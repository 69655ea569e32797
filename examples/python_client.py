#!/usr/bin/env python3
"""A robot-controller-style client of holeplan (grpcio): sends a PCD file to PlanInsertion (or
DetectHoles) and prints each streamed event.

Setup:  python3 -m venv .venv && .venv/bin/pip install grpcio grpcio-tools numpy
Run:    .venv/bin/python examples/python_client.py CLOUD.pcd [--server localhost:50051] [--detect]

The stubs are generated from proto/holeplan/v1/holeplan.proto at start (grpcio-tools). The PCD
reader here handles `DATA ascii` and `binary` float x y z (what most drivers write); for
binary_compressed files use `holeplan client`, or convert with PCL first.
"""
import argparse
import os
import struct
import sys
import tempfile

import grpc
from grpc_tools import protoc

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def load_stubs():
    out = tempfile.mkdtemp(prefix="holeplan-py-")
    import grpc_tools
    include = os.path.join(os.path.dirname(grpc_tools.__file__), "_proto")
    rc = protoc.main(["protoc", f"-I{ROOT}/proto", f"-I{include}", f"--python_out={out}",
                      f"--grpc_python_out={out}", "holeplan/v1/holeplan.proto"])
    if rc != 0:
        sys.exit("protoc failed")
    sys.path.insert(0, out)
    from holeplan.v1 import holeplan_pb2, holeplan_pb2_grpc
    return holeplan_pb2, holeplan_pb2_grpc


def read_pcd(path):
    data = open(path, "rb").read()
    header, fields, sizes, types, counts = {}, [], [], [], []
    pos = 0
    while True:
        end = data.index(b"\n", pos)
        line = data[pos:end].decode("ascii").strip()
        pos = end + 1
        if not line or line.startswith("#"):
            continue
        key, *vals = line.split()
        header[key] = vals
        if key == "DATA":
            break
    fields, sizes = header["FIELDS"], [int(s) for s in header["SIZE"]]
    types, counts = header["TYPE"], [int(c) for c in header.get("COUNT", ["1"] * len(fields))]
    width, height = int(header["WIDTH"][0]), int(header["HEIGHT"][0])
    n = width * height
    kind = header["DATA"][0]
    idx = [fields.index(a) for a in ("x", "y", "z")]
    pts = []
    if kind == "ascii":
        for line in data[pos:].decode("ascii").split("\n")[:n]:
            v = line.split()
            col, vals = 0, []
            for f, c in enumerate(counts):
                vals.append(v[col]); col += c
            pts.append([float(vals[i]) for i in idx])
    elif kind == "binary":
        offs, o = [], 0
        for s, c in zip(sizes, counts):
            offs.append(o); o += s * c
        for k in range(n):
            base = pos + k * o
            pts.append([struct.unpack_from("<f", data, base + offs[i])[0] for i in idx])
    else:
        sys.exit(f"DATA {kind}: use `holeplan client` for this file")
    return width, height, b"".join(struct.pack("<3f", *p) for p in pts)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("cloud")
    ap.add_argument("--server", default="localhost:50051")
    ap.add_argument("--detect", action="store_true", help="DetectHoles instead of PlanInsertion")
    a = ap.parse_args()
    pb, rpc = load_stubs()
    width, height, xyz = read_pcd(a.cloud)
    sensor = pb.SensorInput(cloud=pb.PointCloud(width=width, height=height, xyz_f32_le=xyz))
    camera = pb.Pose(x=0.043, y=0.0, z=0.557, qx=-0.653281, qy=0.653281, qz=-0.270598, qw=0.270598)
    opts = [("grpc.max_send_message_length", 64 << 20), ("grpc.max_receive_message_length", 64 << 20)]
    stub = rpc.InsertionPlannerStub(grpc.insecure_channel(a.server, options=opts))
    try:
        if a.detect:
            r = stub.DetectHoles(pb.DetectRequest(sensor=sensor, base_from_camera=camera), timeout=30)
            print({"holes": [(h.id, round(h.width_m, 4)) for h in r.holes], "request_id": r.request_id})
            return
        names = [f"{arm}_{j}" for arm in ("left", "right") for j in ("s0", "s1", "e0", "e1", "w0", "w1", "w2")]
        pos = [-0.08, -1.0, -1.19, 1.94, 0.67, 1.03, -0.50, 0.08, -1.0, 1.19, 1.94, -0.67, 1.03, 0.50]
        req = pb.PlanRequest(sensor=sensor, robot=pb.RobotState(joint_names=names, positions=pos,
                                                                 base_from_camera=camera))
        for ev in stub.PlanInsertion(req, timeout=60):
            kind = ev.WhichOneof("event")
            if kind == "progress":
                print("progress", ev.progress.stage, pb.Progress.Phase.Name(ev.progress.phase))
            elif kind == "holes":
                print("holes", [(h.id, round(h.width_m, 4)) for h in ev.holes.holes])
            elif kind == "trajectory":
                t = ev.trajectory
                print("trajectory", t.arm, "chosen" if t.chosen else "", len(t.points), "points",
                      round(t.duration_s, 2), "s", [s.name for s in t.segments])
            elif kind == "summary":
                print("summary", ev.summary.chosen_arm, ev.summary.arm_reason)
    except grpc.RpcError as e:
        print("error", e.code().name, e.details())
        sys.exit(1)


if __name__ == "__main__":
    main()
