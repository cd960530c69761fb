#!/usr/bin/env python3
"""Writes a TUM-layout folder into ROS bags with the PyPI package `rosbags` (an independent
writer: none of MotionGS's code), for the tests and benchmarks of the `motiongs-bag` crate.

    python tools/rosbag_fixture.py TUM_DIR OUT_DIR [--only mcap-raw]

TUM_DIR: rgb.txt, depth.txt, optional groundtruth.txt, calibration.json (or the fr1 camera with
--fr1). OUT_DIR receives:

- `folder_mm/`: the same frames as a TUM folder whose depth PNGs are in millimetres
  (`calibration.json` depth_factor 1000): ROS's 16UC1 depth is millimetres (REP 118), so this
  is the folder a bag's frames must equal bit for bit.
- `mcap_raw/` (ROS 2 MCAP): Image rgb8 and 16UC1, CameraInfo (plumb_bob), PoseStamped.
- `mcap_compressed/` (ROS 2 MCAP): CompressedImage png colour (the folder's PNG bytes) and
  compressedDepth png depth, CameraInfo, ground truth on /tf (world -> kinect).
- `mcap_lagged/` (ROS 2 MCAP): as `mcap_raw`, but each colour image recorded 1 s after its
  stamp, so all depth images come before the colour images they pair with.
- `db3/` (ROS 2 SQLite): Image bgr8 and 16UC1, CameraInfo, Odometry, and an IMU-like topic the
  reader must ignore.
- `ros1.bag` (ROS 1): Image rgb8 and 16UC1, CameraInfo, PoseStamped.

Every bag also holds one depth image 0.5 s after the last frame, which pairs with no colour
image (a reader must report it). Log times are the header stamps.
"""
import argparse
import io
import json
import shutil
from pathlib import Path

import numpy as np
from PIL import Image as PilImage
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin, Writer as Writer2
from rosbags.typesys import Stores, get_typestore

# Recording delay of the colour images in the `mcap_lagged` bag, ns (longer than the fixture).
LAG_NS = 1_000_000_000

FR1 = {"width": 640, "height": 480, "fx": 517.3, "fy": 516.5, "cx": 318.6, "cy": 255.3,
       "k1": 0.2624, "k2": -0.9531, "p1": -0.0054, "p2": 0.0026, "k3": 1.1633}


def read_list(path):
    out = []
    for line in path.read_text().splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            parts = line.split()
            out.append((parts[0], parts[1:]))
    return out


def stamp_of(text):
    """(sec, nanosec) of a decimal timestamp, exactly as written."""
    sec, _, frac = text.partition(".")
    return int(sec), int((frac + "000000000")[:9])


def nearest(stamps, t, tol):
    best = None
    for i, s in enumerate(stamps):
        d = abs(s - t)
        if d <= tol and (best is None or d < best[1]):
            best = (i, d)
    return None if best is None else best[0]


class Msgs:
    """Message constructors for one type store (ROS 2 Humble or ROS 1 Noetic)."""

    def __init__(self, store):
        self.ts = get_typestore(store)
        self.ros1 = store == Stores.ROS1_NOETIC
        self.T = self.ts.types

    def header(self, stamp, frame):
        Time = self.T["builtin_interfaces/msg/Time"]
        kw = {"stamp": Time(sec=stamp[0], nanosec=stamp[1]), "frame_id": frame}
        if self.ros1:
            kw["seq"] = 0
        return self.T["std_msgs/msg/Header"](**kw)

    def image(self, stamp, frame, arr, encoding):
        h, w = arr.shape[:2]
        data = np.ascontiguousarray(arr).view(np.uint8).reshape(-1)
        return self.T["sensor_msgs/msg/Image"](header=self.header(stamp, frame), height=h, width=w, encoding=encoding,
                                                 is_bigendian=0, step=data.size // h, data=data)

    def compressed(self, stamp, frame, fmt, data):
        return self.T["sensor_msgs/msg/CompressedImage"](header=self.header(stamp, frame), format=fmt,
                                                           data=np.frombuffer(data, dtype=np.uint8))

    def camera_info(self, stamp, frame, c):
        roi = self.T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        k = np.array([c["fx"], 0, c["cx"], 0, c["fy"], c["cy"], 0, 0, 1], dtype=np.float64)
        d = np.array([c.get(n, 0.0) for n in ("k1", "k2", "p1", "p2", "k3")], dtype=np.float64)
        r = np.eye(3).reshape(-1)
        p = np.array([c["fx"], 0, c["cx"], 0, 0, c["fy"], c["cy"], 0, 0, 0, 1, 0], dtype=np.float64)
        names = ("D", "K", "R", "P") if self.ros1 else ("d", "k", "r", "p")
        kw = dict(zip(names, (d, k, r, p)))
        return self.T["sensor_msgs/msg/CameraInfo"](header=self.header(stamp, frame), height=c["height"], width=c["width"],
                                                      distortion_model="plumb_bob", binning_x=0, binning_y=0, roi=roi, **kw)

    def pose(self, v):
        P, Q = self.T["geometry_msgs/msg/Point"], self.T["geometry_msgs/msg/Quaternion"]
        return self.T["geometry_msgs/msg/Pose"](position=P(x=v[0], y=v[1], z=v[2]), orientation=Q(x=v[3], y=v[4], z=v[5], w=v[6]))

    def pose_stamped(self, stamp, v):
        return self.T["geometry_msgs/msg/PoseStamped"](header=self.header(stamp, "world"), pose=self.pose(v))

    def odometry(self, stamp, v):
        V3 = self.T["geometry_msgs/msg/Vector3"]
        twist = self.T["geometry_msgs/msg/Twist"](linear=V3(x=0.0, y=0.0, z=0.0), angular=V3(x=0.0, y=0.0, z=0.0))
        return self.T["nav_msgs/msg/Odometry"](
            header=self.header(stamp, "world"), child_frame_id="kinect",
            pose=self.T["geometry_msgs/msg/PoseWithCovariance"](pose=self.pose(v), covariance=np.zeros(36)),
            twist=self.T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)))

    def tf(self, stamp, v):
        V3, Q = self.T["geometry_msgs/msg/Vector3"], self.T["geometry_msgs/msg/Quaternion"]
        tr = self.T["geometry_msgs/msg/Transform"](translation=V3(x=v[0], y=v[1], z=v[2]), rotation=Q(x=v[3], y=v[4], z=v[5], w=v[6]))
        other = self.T["geometry_msgs/msg/Transform"](translation=V3(x=9.0, y=9.0, z=9.0), rotation=Q(x=0.0, y=0.0, z=0.0, w=1.0))
        # A second transform of other frames in the same message: the reader must pick by name.
        return self.T["tf2_msgs/msg/TFMessage"](transforms=[
            self.T["geometry_msgs/msg/TransformStamped"](header=self.header(stamp, "base"), child_frame_id="arm", transform=other),
            self.T["geometry_msgs/msg/TransformStamped"](header=self.header(stamp, "world"), child_frame_id="kinect", transform=tr),
        ])

    def serialize(self, msg):
        if self.ros1:
            return self.ts.serialize_ros1(msg, msg.__msgtype__)
        return self.ts.serialize_cdr(msg, msg.__msgtype__)


def png_bytes(arr):
    buf = io.BytesIO()
    PilImage.fromarray(arr).save(buf, format="PNG")
    return buf.getvalue()


def load(tum, args):
    calib_path = tum / "calibration.json"
    calib = json.loads(calib_path.read_text()) if calib_path.exists() else dict(FR1, depth_factor=5000.0)
    factor = calib.get("depth_factor", 5000.0)
    rgb = read_list(tum / "rgb.txt")
    depth = read_list(tum / "depth.txt")
    gt = read_list(tum / "groundtruth.txt") if (tum / "groundtruth.txt").exists() else []
    if args.max_frames:
        rgb = rgb[: args.max_frames]
        last = float(rgb[-1][0]) + 0.05
        depth = [d for d in depth if float(d[0]) <= last]
        gt = [g for g in gt if float(g[0]) <= last + 0.05]
    return calib, factor, rgb, depth, gt


def mm_depth(path, factor):
    raw = np.asarray(PilImage.open(path)).astype(np.float64)
    return np.clip(np.round(raw * (1000.0 / factor)), 0, 65535).astype(np.uint16)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("tum", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--only", choices=["mcap-raw"], help="write only this bag (and the folder)")
    ap.add_argument("--max-frames", type=int, default=0)
    ap.add_argument("--no-folder", action="store_true", help="do not write folder_mm")
    ap.add_argument("--depth-encoding", choices=["16UC1", "32FC1"], default="16UC1",
                    help="raw depth images: 16UC1 millimetres (REP 118; the frames of folder_mm) or 32FC1 metres, "
                         "raw / depth_factor exactly as MotionGS reads the folder's PNGs (the frames of TUM_DIR itself)")
    args = ap.parse_args()
    tum, out = args.tum, args.out
    out.mkdir(parents=True, exist_ok=True)
    calib, factor, rgb, depth, gt = load(tum, args)

    # Depth in millimetres, and the folder that holds exactly these frames.
    depth_mm = {name[0]: mm_depth(tum / name[0], factor) for _, name in depth}
    if not args.no_folder:
        folder = out / "folder_mm"
        if folder.exists():
            shutil.rmtree(folder)
        (folder / "rgb").mkdir(parents=True)
        (folder / "depth").mkdir()
        for _, name in rgb:
            shutil.copyfile(tum / name[0], folder / "rgb" / Path(name[0]).name)
        for _, name in depth:
            (folder / "depth" / Path(name[0]).name).write_bytes(png_bytes(depth_mm[name[0]]))
        (folder / "rgb.txt").write_text("".join(f"{t} rgb/{Path(n[0]).name}\n" for t, n in rgb))
        (folder / "depth.txt").write_text("".join(f"{t} depth/{Path(n[0]).name}\n" for t, n in depth))
        if gt:
            (folder / "groundtruth.txt").write_text("".join(f"{t} {' '.join(v)}\n" for t, v in gt))
        (folder / "calibration.json").write_text(json.dumps(dict(calib, depth_factor=1000.0)))

    extra_depth_stamp = stamp_of(f"{float(rgb[-1][0]) + 0.5:.6f}")
    colours = {n[0]: np.asarray(PilImage.open(tum / n[0]).convert("RGB")) for _, n in rgb}

    def events(m, variant):
        """(stamp, topic, msgtype, message) in time order."""
        ev = []
        cam_frame = "kinect"
        for t, n in rgb:
            s = stamp_of(t)
            if variant == "compressed":
                ev.append((s, "/camera/rgb/image_color/compressed", m.compressed(s, cam_frame, "rgb8; png compressed rgb8", (tum / n[0]).read_bytes())))
            elif variant == "bgr":
                ev.append((s, "/camera/rgb/image_color", m.image(s, cam_frame, colours[n[0]][:, :, ::-1], "bgr8")))
            else:
                ev.append((s, "/camera/rgb/image_color", m.image(s, cam_frame, colours[n[0]], "rgb8")))
            ev.append((s, "/camera/rgb/camera_info", m.camera_info(s, cam_frame, calib)))
        depth_items = [(stamp_of(t), depth_mm[n[0]]) for t, n in depth] + [(extra_depth_stamp, depth_mm[depth[-1][1][0]])]
        depth_m = {}
        if args.depth_encoding == "32FC1":
            # The folder's own values: (raw * (1 / factor)) in float64, then float32, as
            # DepthImage::read_png16 computes them.
            for (t, n), (_, arr) in zip(depth + [depth[-1]], depth_items):
                raw = np.asarray(PilImage.open(tum / n[0])).astype(np.float64)
                depth_m[id(arr)] = (raw * (1.0 / factor)).astype(np.float32)
        for s, arr in depth_items:
            if variant == "compressed":
                header = np.array([0], dtype=np.int32).tobytes() + np.array([0.0, 0.0], dtype=np.float32).tobytes()
                ev.append((s, "/camera/depth/image/compressedDepth", m.compressed(s, cam_frame, "16UC1; compressedDepth png", header + png_bytes(arr))))
            elif args.depth_encoding == "32FC1":
                ev.append((s, "/camera/depth/image", m.image(s, cam_frame, depth_m[id(arr)], "32FC1")))
            else:
                ev.append((s, "/camera/depth/image", m.image(s, cam_frame, arr, "16UC1")))
        for t, v in gt:
            s = stamp_of(t)
            vals = [float(x) for x in v]
            if variant == "compressed":
                ev.append((s, "/tf", m.tf(s, vals)))
            elif variant == "bgr":
                ev.append((s, "/odom", m.odometry(s, vals)))
            else:
                ev.append((s, "/groundtruth", m.pose_stamped(s, vals)))
        if variant == "bgr":
            for t, _ in rgb:
                s = stamp_of(t)
                ev.append((s, "/imu/temperature", m.T["sensor_msgs/msg/Temperature"](header=m.header(s, "imu"), temperature=21.0, variance=0.0)))
        if variant == "lagged":
            # Colour recorded LAG_NS after its stamp (a slow encoder): the bag's order is not the
            # frames' order, and depth runs ahead of its colour by many messages.
            ev = [(e[0], e[1], e[2], LAG_NS if e[1] == "/camera/rgb/image_color" else 0) for e in ev]
        else:
            ev = [(e[0], e[1], e[2], 0) for e in ev]
        ev.sort(key=lambda e: (e[0][0] * 1_000_000_000 + e[0][1] + e[3], e[1]))
        return ev

    def write2(name, plugin, variant):
        path = out / name
        if path.exists():
            shutil.rmtree(path)
        m = Msgs(Stores.ROS2_HUMBLE)
        with Writer2(path, version=9, storage_plugin=plugin) as w:
            conns = {}
            for s, topic, msg, lag in events(m, variant):
                if topic not in conns:
                    conns[topic] = w.add_connection(topic, msg.__msgtype__, typestore=m.ts)
                w.write(conns[topic], s[0] * 1_000_000_000 + s[1] + lag, m.serialize(msg))

    write2("mcap_raw", StoragePlugin.MCAP, "raw")
    if args.only:
        return
    write2("mcap_compressed", StoragePlugin.MCAP, "compressed")
    write2("mcap_lagged", StoragePlugin.MCAP, "lagged")
    write2("db3", StoragePlugin.SQLITE3, "bgr")
    path = out / "ros1.bag"
    if path.exists():
        path.unlink()
    m = Msgs(Stores.ROS1_NOETIC)
    with Writer1(path) as w:
        conns = {}
        for s, topic, msg, lag in events(m, "raw"):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msg.__msgtype__, typestore=m.ts)
            w.write(conns[topic], s[0] * 1_000_000_000 + s[1] + lag, m.serialize(msg))


if __name__ == "__main__":
    main()
