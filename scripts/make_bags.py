#!/usr/bin/env python3
"""Writes ROS bags (ROS 1 `.bag`, and MCAP as `ros2 bag record -s mcap` writes it) from PCD
scans, with the pure-Python `rosbags` package: an independent writer for holeplan's bag reader.

Each frame is a window of an organized scan, sent as a Kinect driver sends it:
`sensor_msgs/PointCloud2` with x y z rgb at point_step 32 on /camera/depth_registered/points,
the same window as a 32FC1 depth `sensor_msgs/Image` on /camera/depth_registered/image_raw
(depth = the points' z), its `sensor_msgs/CameraInfo`, Baxter's `/robot/joint_states`, and
`/tf_static` + `/tf` from `base` to the camera's frame. The windows are written beside the bags
(`frames.json`), so a test can cut the same window from the PCD and compare.

    python3 scripts/make_bags.py --out tests/fixtures/bags          # the committed fixtures
    python3 scripts/make_bags.py --out /tmp/b --full --repeat 300 data/scans/mosd_test64.pcd

Needs `pip install rosbags==0.10.9` (and nothing of holeplan). The PCD reader here handles
ascii, binary and binary_compressed (LZF) organized clouds with float x y z.
"""

import argparse
import json
import math
import struct
import sys
from pathlib import Path

from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore, get_types_from_msg

CLOUD_TOPIC = "/camera/depth_registered/points"
IMAGE_TOPIC = "/camera/depth_registered/image_raw"
INFO_TOPIC = "/camera/depth_registered/camera_info"
CAMERA_FRAME = "camera_rgb_optical_frame"
# Baxter's head camera in its base frame (x y z, qx qy qz qw), as in the README's examples.
BASE_FROM_CAMERA = (0.043, 0.0, 0.557, -0.653281, 0.653281, -0.270598, 0.270598)
JOINTS = {
    "left_s0": -0.08, "left_s1": -1.0, "left_e0": -1.19, "left_e1": 1.94,
    "left_w0": 0.67, "left_w1": 1.03, "left_w2": -0.50,
    "right_s0": 0.08, "right_s1": -1.0, "right_e0": 1.19, "right_e1": 1.94,
    "right_w0": -0.67, "right_w1": 1.03, "right_w2": 0.50,
}
# The committed fixtures: windows (u0, v0, width, height) of the repository's scans around
# their mugs, with table all round.
FIXTURE_WINDOWS = [
    ("data/scans/mosd_test64.pcd", (168, 288, 176, 132)),
    ("data/scans/pcl_table_scene_mug_stereo_textured.pcd", (304, 200, 224, 184)),
    ("data/scans/mosd_learn33.pcd", (140, 290, 176, 132)),
]


def lzf_decompress(src, out_len):
    """LZF (liblzf's format): literal runs and back references."""
    out = bytearray()
    i = 0
    n = len(src)
    while i < n:
        ctrl = src[i]
        i += 1
        if ctrl < 32:
            run = ctrl + 1
            out += src[i:i + run]
            i += run
        else:
            length = ctrl >> 5
            if length == 7:
                length += src[i]
                i += 1
            ref = len(out) - ((ctrl & 0x1F) << 8) - src[i] - 1
            i += 1
            if ref < 0:
                raise ValueError("LZF back reference before the start")
            for _ in range(length + 2):
                out.append(out[ref])
                ref += 1
    if len(out) != out_len:
        raise ValueError(f"LZF gave {len(out)} bytes, expected {out_len}")
    return bytes(out)


def read_pcd(path):
    """Returns (width, height, [(x, y, z)] row by row) of an organized float x y z PCD."""
    raw = Path(path).read_bytes()
    head = {}
    at = 0
    while True:
        end = raw.index(b"\n", at)
        line = raw[at:end].decode("ascii").strip()
        at = end + 1
        if not line or line.startswith("#"):
            continue
        key, _, rest = line.partition(" ")
        head[key.upper()] = rest.split()
        if key.upper() == "DATA":
            break
    fields = head["FIELDS"]
    sizes = [int(s) for s in head["SIZE"]]
    types = head["TYPE"]
    counts = [int(c) for c in head.get("COUNT", ["1"] * len(fields))]
    width, height = int(head["WIDTH"][0]), int(head["HEIGHT"][0])
    n = width * height
    data = head["DATA"][0]
    fmt = {("F", 4): "f", ("F", 8): "d", ("U", 4): "I", ("I", 4): "i", ("U", 1): "B",
           ("I", 1): "b", ("U", 2): "H", ("I", 2): "h"}
    idx = {f: k for k, f in enumerate(fields)}
    for f in "xyz":
        if f not in idx or types[idx[f]] != "F":
            raise ValueError(f"{path}: no float field {f}")
    xyz = []
    if data == "ascii":
        offs = [sum(counts[:k]) for k in range(len(fields))]
        for line in raw[at:].decode("ascii").split("\n"):
            if line.strip():
                v = line.split()
                xyz.append(tuple(float(v[offs[idx[f]]]) for f in "xyz"))
    elif data == "binary":
        step = sum(s * c for s, c in zip(sizes, counts))
        offs = [sum(sizes[j] * counts[j] for j in range(k)) for k in range(len(fields))]
        for p in range(n):
            base = at + p * step
            xyz.append(tuple(struct.unpack_from("<" + fmt[(types[idx[f]], sizes[idx[f]])],
                                                raw, base + offs[idx[f]])[0] for f in "xyz"))
    elif data == "binary_compressed":
        comp, uncomp = struct.unpack_from("<II", raw, at)
        body = lzf_decompress(raw[at + 8:at + 8 + comp], uncomp)
        # Structure of arrays: each field's values for every point, one field after another.
        starts = []
        s = 0
        for k in range(len(fields)):
            starts.append(s)
            s += sizes[k] * counts[k] * n
        cols = {}
        for f in "xyz":
            k = idx[f]
            code = fmt[(types[k], sizes[k])]
            cols[f] = struct.unpack_from(f"<{n}{code}", body, starts[k])
        xyz = list(zip(cols["x"], cols["y"], cols["z"]))
    else:
        raise ValueError(f"{path}: DATA {data}")
    return width, height, xyz


def window(width, height, xyz, box):
    u0, v0, w, h = box
    if u0 < 0 or v0 < 0 or u0 + w > width or v0 + h > height:
        raise ValueError(f"window {box} outside {width}x{height}")
    return [xyz[(v0 + r) * width + u0 + c] for r in range(h) for c in range(w)]


def fit_intrinsics(width, xyz):
    """fx, fy, cx, cy from u = fx x/z + cx (least squares over the measured points)."""
    su = [[0.0] * 5 for _ in range(2)]
    for i, (x, y, z) in enumerate(xyz):
        if not (math.isfinite(z) and z > 0):
            continue
        u, v = i % width, i // width
        for k, (a, t) in enumerate(((x / z, u), (y / z, v))):
            s = su[k]
            s[0] += 1
            s[1] += a
            s[2] += a * a
            s[3] += t
            s[4] += a * t
    out = []
    for s in su:
        n, sa, saa, st, sat = s
        f = (n * sat - sa * st) / (n * saa - sa * sa)
        out.append((f, (st - f * sa) / n))
    (fx, cx), (fy, cy) = out
    return fx, fy, cx, cy


def cloud_bytes(points):
    nan = float("nan")
    rgb = struct.unpack("<f", struct.pack("<I", 0x00808080))[0]
    out = bytearray()
    for x, y, z in points:
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            x = y = z = nan
        out += struct.pack("<ffff f 12x".replace(" ", ""), x, y, z, 1.0, rgb)
    return bytes(out)


def depth_bytes(points):
    return b"".join(struct.pack("<f", z if math.isfinite(z) else float("nan"))
                    for _, _, z in points)


class Msgs:
    """Builds the messages of one store (ROS 1 Noetic or ROS 2 Humble)."""

    def __init__(self, ros2):
        self.ros2 = ros2
        self.ts = get_typestore(Stores.ROS2_HUMBLE if ros2 else Stores.ROS1_NOETIC)
        if "tf2_msgs/msg/TFMessage" not in self.ts.types:
            self.ts.register(get_types_from_msg(
                "geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
        self.t = self.ts.types

    def header(self, t_ns, frame):
        stamp = self.t["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9)
        if self.ros2:
            return self.t["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)
        return self.t["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)

    def cloud(self, t_ns, w, h, data):
        import numpy as np
        pf = self.t["sensor_msgs/msg/PointField"]
        fields = [pf(name=n, offset=o, datatype=7, count=1)
                  for n, o in (("x", 0), ("y", 4), ("z", 8), ("rgb", 16))]
        return self.t["sensor_msgs/msg/PointCloud2"](
            header=self.header(t_ns, CAMERA_FRAME), height=h, width=w, fields=fields,
            is_bigendian=False, point_step=32, row_step=32 * w,
            data=np.frombuffer(data, dtype=np.uint8), is_dense=False)

    def image(self, t_ns, w, h, data):
        import numpy as np
        return self.t["sensor_msgs/msg/Image"](
            header=self.header(t_ns, CAMERA_FRAME), height=h, width=w, encoding="32FC1",
            is_bigendian=0, step=4 * w, data=np.frombuffer(data, dtype=np.uint8))

    def info(self, t_ns, w, h, k):
        import numpy as np
        fx, fy, cx, cy = k
        kk = np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1], dtype=np.float64)
        rr = np.array([1, 0, 0, 0, 1, 0, 0, 0, 1], dtype=np.float64)
        pp = np.array([fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0], dtype=np.float64)
        roi = self.t["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        names = ("d", "k", "r", "p") if self.ros2 else ("D", "K", "R", "P")
        args = dict(zip(names, (np.zeros(5), kk, rr, pp)))
        return self.t["sensor_msgs/msg/CameraInfo"](
            header=self.header(t_ns, CAMERA_FRAME), height=h, width=w,
            distortion_model="plumb_bob", binning_x=0, binning_y=0, roi=roi, **args)

    def joints(self, t_ns):
        import numpy as np
        names = list(JOINTS)
        pos = np.array([JOINTS[n] for n in names], dtype=np.float64)
        return self.t["sensor_msgs/msg/JointState"](
            header=self.header(t_ns, ""), name=names, position=pos,
            velocity=np.zeros(len(names)), effort=np.zeros(len(names)))

    def tf(self, t_ns, parent, child, pose):
        x, y, z, qx, qy, qz, qw = pose
        tr = self.t["geometry_msgs/msg/Transform"](
            translation=self.t["geometry_msgs/msg/Vector3"](x=x, y=y, z=z),
            rotation=self.t["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw))
        ts = self.t["geometry_msgs/msg/TransformStamped"](
            header=self.header(t_ns, parent), child_frame_id=child, transform=tr)
        return self.t["tf2_msgs/msg/TFMessage"](transforms=[ts])

    def ser(self, msg):
        if self.ros2:
            return self.ts.serialize_cdr(msg, msg.__msgtype__)
        return self.ts.serialize_ros1(msg, msg.__msgtype__)


# base -> head (static) -> camera frame (on /tf): the two compose to BASE_FROM_CAMERA.
HEAD_FROM_BASE_STATIC = (0.0, 0.0, 0.5, 0.0, 0.0, 0.0, 1.0)


def head_to_camera():
    x, y, z, qx, qy, qz, qw = BASE_FROM_CAMERA
    return (x, y, z - 0.5, qx, qy, qz, qw)


def write_bags(out, frames, repeat, compress):
    """frames: [(w, h, cloud_data, depth_data, intrinsics)]; each written `repeat` times."""
    out.mkdir(parents=True, exist_ok=True)
    bag1 = out / "frames.bag"
    mcap_dir = out / "frames_mcap"
    for p in (bag1,):
        if p.exists():
            p.unlink()
    if mcap_dir.exists():
        for f in mcap_dir.iterdir():
            f.unlink()
        mcap_dir.rmdir()
    t0 = 1_700_000_000 * 10**9
    period = 10**8  # 10 Hz
    for ros2 in (False, True):
        m = Msgs(ros2)
        if ros2:
            w = Writer2(mcap_dir, version=8, storage_plugin=StoragePlugin.MCAP)
            if compress:
                # zstd-compressed MCAP chunks.
                w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        else:
            w = Writer1(bag1)
            if compress:
                w.set_compression(Writer1.CompressionFormat.LZ4)
        with w:
            def conn(topic, tp):
                return w.add_connection(topic, tp, typestore=m.ts)
            c_cloud = conn(CLOUD_TOPIC, "sensor_msgs/msg/PointCloud2")
            c_image = conn(IMAGE_TOPIC, "sensor_msgs/msg/Image")
            c_info = conn(INFO_TOPIC, "sensor_msgs/msg/CameraInfo")
            c_joints = conn("/robot/joint_states", "sensor_msgs/msg/JointState")
            c_static = conn("/tf_static", "tf2_msgs/msg/TFMessage")
            c_tf = conn("/tf", "tf2_msgs/msg/TFMessage")
            w.write(c_static, t0, m.ser(m.tf(t0, "base", "head", HEAD_FROM_BASE_STATIC)))
            k = 0
            for _ in range(repeat):
                for (fw, fh, cdata, ddata, intr) in frames:
                    t = t0 + (k + 1) * period
                    w.write(c_joints, t - 2000, m.ser(m.joints(t - 2000)))
                    w.write(c_tf, t - 1000, m.ser(m.tf(t - 1000, "head", CAMERA_FRAME,
                                                       head_to_camera())))
                    w.write(c_info, t, m.ser(m.info(t, fw, fh, intr)))
                    w.write(c_cloud, t, m.ser(m.cloud(t, fw, fh, cdata)))
                    w.write(c_image, t, m.ser(m.image(t, fw, fh, ddata)))
                    k += 1
    mcaps = sorted(mcap_dir.glob("*.mcap"))
    target = out / "frames.mcap"
    if target.exists():
        target.unlink()
    mcaps[0].rename(target)
    for f in mcap_dir.iterdir():
        f.unlink()
    mcap_dir.rmdir()
    return bag1, target


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--full", action="store_true",
                    help="whole 640x480 frames of the PCDs given, not the fixture windows")
    ap.add_argument("--repeat", type=int, default=1, help="write the frame list N times")
    ap.add_argument("--uncompressed", action="store_true",
                    help="plain chunks (the default: lz4 in the ROS 1 bag, zstd in the MCAP)")
    ap.add_argument("pcds", nargs="*", type=Path)
    a = ap.parse_args()
    root = Path(__file__).resolve().parent.parent
    if a.full:
        jobs = [(p, None) for p in a.pcds]
    else:
        jobs = [(root / p, box) for p, box in FIXTURE_WINDOWS]
    frames = []
    meta = []
    for path, box in jobs:
        width, height, xyz = read_pcd(path)
        fx, fy, cx, cy = fit_intrinsics(width, xyz)
        if box is None:
            box = (0, 0, width, height)
        pts = window(width, height, xyz, box)
        u0, v0, w, h = box
        intr = (fx, fy, cx - u0, cy - v0)
        frames.append((w, h, cloud_bytes(pts), depth_bytes(pts), intr))
        meta.append({"pcd": str(Path(path).resolve().relative_to(root))
                     if Path(path).resolve().is_relative_to(root) else str(path),
                     "window": list(box), "intrinsics": list(intr)})
        print(f"{path}: window {box}, fx {fx:.2f} fy {fy:.2f}", file=sys.stderr)
    bag1, mcap = write_bags(a.out, frames, a.repeat, not a.uncompressed)
    (a.out / "frames.json").write_text(json.dumps({
        "topics": {"cloud": CLOUD_TOPIC, "image": IMAGE_TOPIC, "camera_info": INFO_TOPIC},
        "base_from_camera": list(BASE_FROM_CAMERA), "joints": JOINTS, "repeat": a.repeat,
        "frames": meta}, indent=1) + "\n")
    print(f"wrote {bag1} ({bag1.stat().st_size} bytes), {mcap} ({mcap.stat().st_size} bytes)",
          file=sys.stderr)


if __name__ == "__main__":
    main()
