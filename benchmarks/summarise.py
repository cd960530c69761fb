"""Prints the figures BENCHMARKS.md records from a run's metrics.json (used by the benchmark scripts)."""
import json
import sys

m = json.load(open(sys.argv[1]))
if "--row" in sys.argv:
    # One summary row (benchmarks/real_tum.sh): run, frames, tracked, ATE keyframes / all
    # frames (cm), PSNR, SSIM, LPIPS, Gaussians, MB, seconds per stage, fps, lost spans, RSS.
    run = sys.argv[sys.argv.index("--row") + 1]
    rss = sys.argv[sys.argv.index("--rss-mb") + 1] if "--rss-mb" in sys.argv else "n/a"
    cm = lambda v: "n/a" if v is None else f"{100 * v:.2f}"
    f = lambda v, d: "n/a" if v is None else f"{v:.{d}f}"
    s = m["seconds"]
    stages = " ".join(f"{k} {s[k]:.1f}" for k in ["loading", "keyframe_policy", "tracking", "mapping", "final_refinement", "evaluation", "total"])
    spans = m.get("lost_spans", [])
    lost = ", ".join(f"{x['first_frame']}-{x['last_frame']} ({x['frames']})" for x in spans) or "none"
    print(f"| {run} | {m['frames']} | {m['tracked_frames']} | {m['information_keyframes']} | {cm(m['ate_keyframes_m'])} | {cm(m['ate_all_frames_m'])} "
          f"| {f(m['psnr_db'], 2)} | {f(m['ssim'], 3)} | {f(m['lpips'], 3)} | {m['gaussians']} | {m['map_bytes'] / 1e6:.2f} | {stages} | {m['fps']:.3f} | {lost} | {rss} |")
    sys.exit(0)
keys = ["frames", "tracked_frames", "information_keyframes", "tracking_failures", "ate_keyframes_m",
        "ate_information_keyframes_m", "ate_all_frames_m", "rpe_keyframes_translation_m", "rpe_keyframes_rotation_deg", "psnr_db", "ssim", "gaussians", "map_bytes", "fps"]
print({k: m[k] for k in keys})
print("per_frame", m["per_frame"])
print("seconds", m["seconds"])
print("mapping", m["mapping"])
if "loop_closure" in m and m["loop_closure"]["enabled"]:
    lc = {k: v for k, v in m["loop_closure"].items() if k != "events"}
    print("loop_closure", lc)
    for e in m["loop_closure"]["events"]:
        print("  loop", e)
