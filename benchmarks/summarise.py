"""Prints the figures BENCHMARKS.md records from a run's metrics.json (used by the benchmark scripts)."""
import json
import sys

m = json.load(open(sys.argv[1]))
keys = ["frames", "tracked_frames", "information_keyframes", "tracking_failures", "ate_keyframes_m",
        "ate_information_keyframes_m", "ate_all_frames_m", "rpe_keyframes_translation_m", "rpe_keyframes_rotation_deg", "psnr_db", "ssim", "gaussians", "map_bytes", "fps"]
print({k: m[k] for k in keys})
print("per_frame", m["per_frame"])
print("seconds", m["seconds"])
print("mapping", m["mapping"])
