"""Makes the committed real-frame fixture `crates/slam/tests/fixtures/fr1_rpy_fast/` from a
TUM fr1_rpy folder (see benchmarks/real_tum.sh for where the sequence comes from).

The fixture: frames FIRST, FIRST+STRIDE, ... (COUNT of them) of TUM RGB-D fr1_rpy (Kinect v1;
TUM RGB-D, CC BY 4.0, Sturm et al. 2012), where the camera turns 2-4 degrees a frame, reduced
to 160x120 (colour: 4x4 area mean of the 8-bit values, rounded; depth: mean of the valid
values of each 4x4 block when they lie within 5% of the block's nearest and at least half are
valid, else 0, as motiongs_core's edge-aware downsampling), with the original timestamps, the
ground-truth lines of the whole span, and a calibration.json whose intrinsics are the fr1
camera's at 1/4 (pixel centres kept: c' = (c + 0.5) / 4 - 0.5) and the same distortion
coefficients (they act on normalised coordinates).

Usage: python3 tools/real_fixture.py TUM_FR1_RPY_DIR OUT_DIR   (needs numpy and Pillow)
"""
import json
import os
import sys

import numpy as np
from PIL import Image

FIRST, STRIDE, COUNT, FACTOR = 22, 2, 8, 4
# TUM's fr1 camera (the values motiongs_core uses for freiburg1 folders).
FX, FY, CX, CY = 517.3, 516.5, 318.6, 255.3
DIST = dict(k1=0.2624, k2=-0.9531, p1=-0.0054, p2=0.0026, k3=1.1633)


def listing(path):
    rows = []
    for line in open(path):
        if line.startswith("#") or not line.strip():
            continue
        t, name = line.split()[:2]
        rows.append((float(t), t, name))
    return rows


def main(src, dst):
    rgb = listing(os.path.join(src, "rgb.txt"))
    depth = listing(os.path.join(src, "depth.txt"))
    os.makedirs(os.path.join(dst, "rgb"), exist_ok=True)
    os.makedirs(os.path.join(dst, "depth"), exist_ok=True)
    picked = rgb[FIRST: FIRST + STRIDE * COUNT: STRIDE]
    rgb_lines, depth_lines = [], []
    for t, ts, name in picked:
        img = np.asarray(Image.open(os.path.join(src, name)).convert("RGB"), dtype=np.float64)
        h, w = img.shape[0] // FACTOR, img.shape[1] // FACTOR
        small = img[: h * FACTOR, : w * FACTOR].reshape(h, FACTOR, w, FACTOR, 3).mean(axis=(1, 3))
        Image.fromarray(np.round(small).astype(np.uint8)).save(os.path.join(dst, name), optimize=True)
        rgb_lines.append(f"{ts} {name}")
        dt, dts, dname = min(depth, key=lambda d: abs(d[0] - t))
        raw = np.asarray(Image.open(os.path.join(src, dname)), dtype=np.float64)
        blocks = raw[: h * FACTOR, : w * FACTOR].reshape(h, FACTOR, w, FACTOR).transpose(0, 2, 1, 3).reshape(h, w, -1)
        valid = blocks > 0
        n = valid.sum(axis=2)
        lo = np.where(valid, blocks, np.inf).min(axis=2)
        hi = np.where(valid, blocks, 0).max(axis=2)
        mean = np.where(n > 0, (blocks * valid).sum(axis=2) / np.maximum(n, 1), 0)
        keep = (n >= (FACTOR * FACTOR + 1) // 2) & (hi - lo <= 0.05 * lo)
        out = np.where(keep, np.round(mean), 0).astype(np.uint16)
        Image.fromarray(out).save(os.path.join(dst, dname), optimize=True)
        depth_lines.append(f"{dts} {dname}")
    t0, t1 = picked[0][0] - 0.05, picked[-1][0] + 0.05
    gt = [l for l in open(os.path.join(src, "groundtruth.txt")) if not l.startswith("#") and t0 <= float(l.split()[0]) <= t1]
    head = "# TUM RGB-D fr1_rpy (CC BY 4.0), frames {}..{} step {}, reduced by tools/real_fixture.py\n"
    note = head.format(FIRST, FIRST + STRIDE * (COUNT - 1), STRIDE)
    open(os.path.join(dst, "rgb.txt"), "w").write(note + "\n".join(rgb_lines) + "\n")
    open(os.path.join(dst, "depth.txt"), "w").write(note + "\n".join(depth_lines) + "\n")
    open(os.path.join(dst, "groundtruth.txt"), "w").write(note + "".join(gt))
    cal = dict(width=w, height=h, fx=FX / FACTOR, fy=FY / FACTOR, cx=(CX + 0.5) / FACTOR - 0.5, cy=(CY + 0.5) / FACTOR - 0.5, depth_factor=5000.0, **DIST)
    json.dump(cal, open(os.path.join(dst, "calibration.json"), "w"), indent=1)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
