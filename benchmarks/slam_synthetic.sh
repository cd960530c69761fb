#!/usr/bin/env bash
# The SLAM figures of BENCHMARKS.md: synthetic room, 300 frames at 320x240, CPU backend.
# RGB-D, monocular, without the compact mask, and with the every-k policy.
# Usage: bash benchmarks/slam_synthetic.sh [OUT_DIR]   (about half an hour on 2 cores)
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-target/slam-bench}
mkdir -p "$out"
cargo build --release -p motiongs-cli
bin=target/release/motiongs
seq="$out/room-320x240-300"
[ -f "$seq/rgb.txt" ] || $bin synth --out "$seq" --frames 300 --width 320 --height 240
cfg=benchmarks/synthetic-fast.toml
sed 's/^mask = true/mask = false/' "$cfg" > "$out/no-mask.toml"
sed 's/^policy = "dual"/policy = "every-k"/' "$cfg" > "$out/every-k.toml"
$bin --quiet run "$seq" --config "$cfg" --out "$out/rgbd" --force
$bin --quiet run "$seq" --config "$cfg" --mode mono --out "$out/mono" --force
$bin --quiet run "$seq" --config "$out/no-mask.toml" --out "$out/no-mask" --force
$bin --quiet run "$seq" --config "$out/every-k.toml" --out "$out/every-k" --force
for r in rgbd mono no-mask every-k; do
    echo "== $r"
    python3 - "$out/$r/metrics.json" <<'PY'
import json, sys
m = json.load(open(sys.argv[1]))
keys = ["frames", "tracked_frames", "information_keyframes", "tracking_failures", "ate_keyframes_m",
        "ate_all_frames_m", "psnr_db", "ssim", "gaussians", "map_bytes", "fps"]
print({k: m[k] for k in keys})
print("seconds", m["seconds"])
PY
done
