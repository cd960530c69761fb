"""Where a monocular run's error comes from: rotation drift and the map's inverse-depth offset.

Usage: python3 benchmarks/mono_geometry.py RUN_DIR SEQUENCE_DIR
  RUN_DIR: the output of `motiongs run` (keyframes.txt, map.ply);
  SEQUENCE_DIR: a sequence in the TUM layout with groundtruth.txt, depth.txt and
  calibration.json (what `motiongs synth` writes).
Needs numpy and Pillow (pip install numpy pillow).

Prints:
- the Sim(3) keyframe ATE (Umeyama with scale; it should match metrics.json) and its scale;
- rotation: the angle between the first and the last keyframe, estimated against the ground
  truth's, and the same for the sum of the keyframe-to-keyframe angles. A ratio above 1 is a
  camera that over-rotates;
- the map against the ground-truth depth at five keyframes: the Gaussians with opacity above
  0.5, moved by the trajectory's Sim(3) alignment and projected with the true pose, against the
  true depth at their pixel (points within 30% of it, the visible surface). Reported: the median
  depth ratio, and a robust fit rho_map = a rho_true + b of the inverse depths. `b` (1/m) is the
  signature of a monocular map whose rotation is off: a constant inverse-depth offset is what
  two-view geometry with a rotation error of b times the baseline produces, and against such a
  map photometric tracking rotates by b times its translation too much (or too little).
"""
import json
import sys

import numpy as np
from PIL import Image


def read_tum(path):
    rows = {}
    for line in open(path):
        if line.startswith("#") or not line.strip():
            continue
        v = [float(x) for x in line.split()]
        rows[round(v[0], 4)] = np.array(v[1:8])
    return rows


def rotation(q):
    x, y, z, w = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def angle_deg(r):
    return np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1)))


def umeyama(a, b):
    """s, R, t with b ~ s R a + t."""
    ma, mb = a.mean(0), b.mean(0)
    u, sv, vt = np.linalg.svd((b - mb).T @ (a - ma) / len(a))
    d = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        d[2, 2] = -1
    r = u @ d @ vt
    s = np.trace(np.diag(sv) @ d) / (a - ma).var(0).sum()
    return s, r, mb - s * r @ ma


def read_ply(path):
    f = open(path, "rb")
    header = b""
    while not header.endswith(b"end_header\n"):
        header += f.readline()
    lines = header.split(b"\n")
    n = int(next(l for l in lines if l.startswith(b"element vertex")).split()[2])
    props = [l.split()[2].decode() for l in lines if l.startswith(b"property")]
    data = np.frombuffer(f.read(), dtype="<f4")[: n * len(props)].reshape(n, len(props))
    return data[:, :3], 1 / (1 + np.exp(-data[:, props.index("opacity")]))


def inverse_depth_fit(rho_map, rho_true):
    """Robust a, b of rho_map = a rho_true + b (reweighted least squares)."""
    x = np.stack([rho_true, np.ones_like(rho_true)], 1)
    w = np.ones_like(rho_true)
    for _ in range(10):
        c = np.linalg.lstsq(x * w[:, None], rho_map * w, rcond=None)[0]
        r = np.abs(rho_map - x @ c) / rho_map
        w = (r < 0.3) / np.maximum(r, 0.02)
    return c


def main(run, seq):
    est, gt = read_tum(f"{run}/keyframes.txt"), read_tum(f"{seq}/groundtruth.txt")
    ts = sorted(t for t in est if t in gt)
    a = np.array([est[t][:3] for t in ts])
    b = np.array([gt[t][:3] for t in ts])
    s, r, t = umeyama(a, b)
    err = np.linalg.norm((s * (r @ a.T)).T + t - b, axis=1)
    print(f"keyframes {len(ts)}, Sim(3) ATE {100 * np.sqrt((err ** 2).mean()):.3f} cm, scale {s:.4f}")

    re = [rotation(est[t][3:7]) for t in ts]
    rg = [rotation(gt[t][3:7]) for t in ts]
    first_last = angle_deg(re[0].T @ re[-1]) / angle_deg(rg[0].T @ rg[-1])
    steps_est = sum(angle_deg(re[i - 1].T @ re[i]) for i in range(1, len(ts)))
    steps_gt = sum(angle_deg(rg[i - 1].T @ rg[i]) for i in range(1, len(ts)))
    drift = angle_deg((rg[0].T @ rg[-1]).T @ (re[0].T @ re[-1]))
    print(f"rotation first-last: {angle_deg(rg[0].T @ rg[-1]):.1f} deg true, ratio {first_last:.4f}, "
          f"error {drift:.2f} deg; summed keyframe steps ratio {steps_est / steps_gt:.4f}")

    cal = json.load(open(f"{seq}/calibration.json"))
    depth_files = {}
    for line in open(f"{seq}/depth.txt"):
        if not line.startswith("#") and line.strip():
            stamp, name = line.split()[:2]
            depth_files[float(stamp)] = name
    points, opacity = read_ply(f"{run}/map.ply")
    world = (s * (r @ points[opacity > 0.5].T)).T + t
    for stamp in [ts[0], ts[len(ts) // 4], ts[len(ts) // 2], ts[3 * len(ts) // 4], ts[-1]]:
        g = gt[stamp]
        in_cam = (rotation(g[3:7]).T @ (world - g[:3]).T).T
        z = in_cam[:, 2]
        u = cal["fx"] * in_cam[:, 0] / np.maximum(z, 1e-9) + cal["cx"]
        v = cal["fy"] * in_cam[:, 1] / np.maximum(z, 1e-9) + cal["cy"]
        ok = (z > 0.05) & (u >= 0) & (u <= cal["width"] - 1) & (v >= 0) & (v <= cal["height"] - 1)
        name = depth_files[min(depth_files, key=lambda k: abs(k - stamp))]
        true_depth = np.array(Image.open(f"{seq}/{name}")).astype(float) / cal["depth_factor"]
        zt = true_depth[np.round(v[ok]).astype(int), np.round(u[ok]).astype(int)]
        zm = z[ok]
        seen = (zt > 0) & (np.abs(zm - zt) < 0.3 * zt)
        if seen.sum() < 100:
            print(f"  keyframe {stamp}: {seen.sum()} map points on the visible surface, too few")
            continue
        fa, fb = inverse_depth_fit(1 / zm[seen], 1 / zt[seen])
        print(f"  keyframe {stamp}: {seen.sum()} points, median depth ratio {np.median(zm[seen] / zt[seen]):.3f}, "
              f"inverse depth fit a {fa:.3f} b {fb:+.4f} 1/m")


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2])
