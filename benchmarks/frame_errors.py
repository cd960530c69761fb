#!/usr/bin/env python3
"""Frame-to-frame pose errors of a run (issue #43): for each pose of TRAJECTORY (a TUM-format
`trajectory.txt`, world_from_camera) after the first, the translation error (cm) of its motion
from the previous pose against the ground truth's motion between the same stamps (interpolated:
linear in position, slerp in rotation, as benchmarks/real_pairs.py does). Where an ATE averages
over a run, this shows the single frames where tracking slipped.

Usage:
  python3 benchmarks/frame_errors.py TRAJECTORY GROUNDTRUTH [--over CM]

Prints the mean, median, 95th percentile and largest error, and every frame (index into
TRAJECTORY) whose error is above CM (default 2.5). Needs numpy only.
"""

import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from real_pairs import gt_at, pose, rows  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("trajectory")
    ap.add_argument("groundtruth")
    ap.add_argument("--over", type=float, default=2.5, help="list the frames above this error (cm)")
    a = ap.parse_args()
    est = np.array([[float(v) for v in r[:8]] for r in rows(a.trajectory)])
    gt = np.array([[float(v) for v in r[:8]] for r in rows(a.groundtruth)])
    errors, frames = [], []
    for k in range(1, len(est)):
        g0, g1 = gt_at(gt, est[k - 1, 0]), gt_at(gt, est[k, 0])
        if g0 is None or g1 is None:
            continue
        truth = np.linalg.inv(g0) @ g1
        moved = np.linalg.inv(pose(est[k - 1, 1:4], est[k - 1, 4:8])) @ pose(est[k, 1:4], est[k, 4:8])
        err = np.linalg.inv(truth) @ moved
        errors.append(100.0 * np.linalg.norm(err[:3, 3]))
        frames.append(k)
    if not errors:
        sys.exit(f"no pose of {a.trajectory} lies within the ground truth's stamps")
    e = np.array(errors)
    print(f"{len(e)} steps: mean {e.mean():.3f} cm, median {np.median(e):.3f} cm, p95 {np.percentile(e, 95):.2f} cm, max {e.max():.2f} cm")
    over = [(f, v) for f, v in zip(frames, e) if v > a.over]
    print(f"above {a.over} cm: " + (", ".join(f"{f} ({v:.1f})" for f, v in over) if over else "none"))


if __name__ == "__main__":
    main()
