#!/usr/bin/env python3
"""Real frame pairs (issue #43): the relative pose of the second frame of two-frame TUM folders
cut from a TUM RGB-D sequence, against the motion-capture ground truth interpolated at the two
frames' stamps (linear in position, slerp in rotation).

Fetches nothing: SEQ is a TUM-layout folder whose name says its camera (freiburg1 for fr1_rpy;
benchmarks/real_tum.sh says where fr1_rpy comes from). Never commit the images.

Usage:
  python3 benchmarks/real_pairs.py SEQ OUT [--pairs 100:101,165:166,...] [--config C.toml]
         [--bin target/release/motiongs] [--self]

For each pair A:B (indices into rgb.txt) it writes OUT/SEQNAME_pair_A_B/ (rgb.txt, depth.txt with the
depth image nearest in time to each colour image, groundtruth.txt, the two images of each),
runs `motiongs run ... --dataset tum --threads single --quiet` into OUT/run_A_B/, and prints one
row: translation error (cm), rotation error (deg), and the true motion. The last row is the
mean. The default pairs are BENCHMARKS.md's nine ("Frame pairs from fr1_rpy"). With the config
`[mapping] optimised_poses = 0` and `final_iterations = 0` the reported pose is the tracker's
alone. Needs numpy only.

With --self each pair's second frame is a copy of its first (colour and depth, under the second
frame's names and stamps): the true motion is none, so the reported pose is the bias of the
system on one real view (a map of one keyframe, and mapping's pose optimisation over it).
"""

import argparse
import os
import shutil
import subprocess
import sys

import numpy as np

DEFAULT_PAIRS = "40:41,100:101,165:166,200:201,273:274,321:322,500:501,600:601,700:701"


def rows(path):
    with open(path) as f:
        return [line.split() for line in f if line.strip() and not line.startswith("#")]


def quat_to_matrix(q):
    """(qx, qy, qz, qw) -> 3x3 rotation."""
    x, y, z, w = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def slerp(q0, q1, s):
    q0, q1 = q0 / np.linalg.norm(q0), q1 / np.linalg.norm(q1)
    d = float(np.dot(q0, q1))
    if d < 0.0:
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + s * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = np.arccos(d)
    return (np.sin((1 - s) * theta) * q0 + np.sin(s * theta) * q1) / np.sin(theta)


def pose(p, q):
    m = np.eye(4)
    m[:3, :3] = quat_to_matrix(np.asarray(q, dtype=float))
    m[:3, 3] = p
    return m


def gt_at(gt, t):
    """world_from_camera of the ground truth at stamp t (interpolated; None outside)."""
    stamps = gt[:, 0]
    k = int(np.searchsorted(stamps, t))
    if k == 0 or k >= len(stamps):
        return None
    a, b = gt[k - 1], gt[k]
    s = (t - a[0]) / (b[0] - a[0])
    return pose(a[1:4] + s * (b[1:4] - a[1:4]), slerp(a[4:8], b[4:8], s))


def rotation_deg(m):
    c = np.clip((np.trace(m[:3, :3]) - 1) / 2, -1.0, 1.0)
    return float(np.degrees(np.arccos(c)))


def make_pair(seq, out, a, b, rgb, depth, self_pair=False):
    # The folder's name picks the camera (freiburg1 ...): the pair's keeps the sequence's.
    kind = "self" if self_pair else "pair"
    d = os.path.join(out, f"{os.path.basename(os.path.normpath(seq))}_{kind}_{a}_{b}")
    shutil.rmtree(d, ignore_errors=True)
    os.makedirs(os.path.join(d, "rgb"))
    os.makedirs(os.path.join(d, "depth"))
    rgb_lines, depth_lines = [], []
    depth_stamps = np.array([float(r[0]) for r in depth])

    def nearest(i):
        return depth[int(np.argmin(np.abs(depth_stamps - float(rgb[i][0]))))]

    for i in (a, b):
        t, f = rgb[i][0], rgb[i][1]
        dt, df = nearest(i)
        source = a if self_pair else i
        shutil.copy(os.path.join(seq, rgb[source][1]), os.path.join(d, f))
        shutil.copy(os.path.join(seq, nearest(source)[1]), os.path.join(d, df))
        rgb_lines.append(f"{t} {f}\n")
        depth_lines.append(f"{dt} {df}\n")
    with open(os.path.join(d, "rgb.txt"), "w") as f:
        f.writelines(rgb_lines)
    with open(os.path.join(d, "depth.txt"), "w") as f:
        f.writelines(depth_lines)
    shutil.copy(os.path.join(seq, "groundtruth.txt"), d)
    return d


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("seq")
    ap.add_argument("out")
    ap.add_argument("--pairs", default=DEFAULT_PAIRS)
    ap.add_argument("--config")
    ap.add_argument("--bin", default="target/release/motiongs")
    ap.add_argument("--self", dest="self_pairs", action="store_true", help="the second frame a copy of the first (true motion: none)")
    args = ap.parse_args()
    rgb, depth = rows(os.path.join(args.seq, "rgb.txt")), rows(os.path.join(args.seq, "depth.txt"))
    gt = np.array([[float(x) for x in r] for r in rows(os.path.join(args.seq, "groundtruth.txt"))])
    os.makedirs(args.out, exist_ok=True)
    errors = []
    for spec in args.pairs.split(","):
        a, b = (int(x) for x in spec.split(":"))
        if not (0 <= a < b < len(rgb)):
            sys.exit(f"pair {spec}: indices must satisfy 0 <= A < B < {len(rgb)}")
        d = make_pair(args.seq, args.out, a, b, rgb, depth, args.self_pairs)
        run = os.path.join(args.out, f"run_{a}_{b}")
        cmd = [args.bin, "run", d, "--dataset", "tum", "--threads", "single", "--quiet", "--out", run, "--force"]
        if args.config:
            cmd += ["--config", args.config]
        done = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        if done.returncode != 0:
            sys.exit(f"pair {spec}: motiongs failed:\n{done.stderr[-2000:]}")
        est = rows(os.path.join(run, "trajectory.txt"))
        if len(est) != 2:
            sys.exit(f"pair {spec}: {len(est)} poses in {run}/trajectory.txt, want 2")
        e = [pose([float(x) for x in r[1:4]], [float(x) for x in r[4:8]]) for r in est]
        g = [gt_at(gt, float(r[0])) for r in est]
        if any(x is None for x in g):
            sys.exit(f"pair {spec}: a frame lies outside the ground truth")
        rel_e = np.linalg.inv(e[0]) @ e[1]
        rel_g = np.eye(4) if args.self_pairs else np.linalg.inv(g[0]) @ g[1]
        err = np.linalg.inv(rel_g) @ rel_e
        t_cm, r_deg = 100 * np.linalg.norm(err[:3, 3]), rotation_deg(err)
        errors.append((t_cm, r_deg))
        print(f"{a}:{b}  translation error {t_cm:.2f} cm  rotation error {r_deg:.3f} deg  "
              f"(true motion {100 * np.linalg.norm(rel_g[:3, 3]):.2f} cm, {rotation_deg(rel_g):.2f} deg)", flush=True)
    t, r = np.mean(errors, axis=0)
    within = sum(1 for x in errors if x[0] <= 0.5)
    print(f"mean  translation error {t:.3f} cm  rotation error {r:.3f} deg  over {len(errors)} pairs, {within} within 0.5 cm")


if __name__ == "__main__":
    main()
