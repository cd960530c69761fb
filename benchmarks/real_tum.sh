#!/usr/bin/env bash
# Real data in the loop (issue #43): the standard set of runs on a TUM RGB-D folder (TUM
# layout: rgb.txt, depth.txt, groundtruth.txt, rgb/, depth/), CPU backend, defaults of the
# `tum` preset (no --config), one summary row per run.
#
# Fetches nothing. The sequence of BENCHMARKS.md is TUM fr1_rpy (723 frames, Kinect v1,
# 640x480; TUM RGB-D, CC BY 4.0, Sturm et al. 2012), kept complete with its original names and
# timestamps under `data/` of the public GitHub repository jmstark/gpu_odometry. To get it:
#   git clone --depth 1 https://github.com/jmstark/gpu_odometry G
#   mkdir -p rgbd_dataset_freiburg1_rpy && git --git-dir=G/.git archive HEAD data |
#       tar -x --strip-components=1 -C rgbd_dataset_freiburg1_rpy
# (the folder's name must say freiburg1: it picks the fr1 intrinsics and distortion).
# Never commit the images (424 MB).
#
# Usage: bash benchmarks/real_tum.sh TUM_DIR [OUT_DIR [RUN...]]
#   runs: rgbd (two threads), rgbd-single (--threads single), mono (--mode mono, Sim(3));
#         default: rgbd
#   MAX_FRAMES=N limits every run to the first N frames (--max-frames).
# Each run writes OUT_DIR/RUN/ (metrics.json and the rest) and prints one summary row:
#   run, frames, tracked, keyframe / all-frame ATE (cm; evo's alignment: SE(3), Sim(3) mono),
#   PSNR, SSIM, LPIPS (when MOTIONGS_LPIPS_WEIGHTS names weights), Gaussians, MB, seconds per
#   stage, fps, lost spans.
set -euo pipefail
cd "$(dirname "$0")/.."
seq=${1:?usage: bash benchmarks/real_tum.sh TUM_DIR [OUT_DIR [RUN...]]}
out=${2:-target/real-tum}
shift 2 || shift $# || true
runs=("$@")
[ ${#runs[@]} -gt 0 ] || runs=(rgbd)
[ -f "$seq/rgb.txt" ] || { echo "$seq: no rgb.txt (not a TUM folder)" >&2; exit 2; }
mkdir -p "$out"
cargo build --release -p motiongs-cli
bin=target/release/motiongs
limit=()
[ -n "${MAX_FRAMES:-}" ] && limit=(--max-frames "$MAX_FRAMES")
lpips=()
[ -n "${MOTIONGS_LPIPS_WEIGHTS:-}" ] && lpips=(--lpips-weights "$MOTIONGS_LPIPS_WEIGHTS")
for r in "${runs[@]}"; do
    case $r in
        rgbd) args=(--threads dual) ;;
        rgbd-single) args=(--threads single) ;;
        mono) args=(--mode mono) ;;
        *) echo "unknown run $r (rgbd, rgbd-single, mono)" >&2; exit 2 ;;
    esac
    /usr/bin/time -v -o "$out/$r.time" $bin run "$seq" --dataset tum "${limit[@]}" "${lpips[@]}" "${args[@]}" \
        --out "$out/$r" --force 2> "$out/$r.log" > "$out/$r.stdout"
    rss=$(awk -F': ' '/Maximum resident/ {printf "%.0f", $2 / 1024}' "$out/$r.time")
    python3 benchmarks/summarise.py "$out/$r/metrics.json" --row "$r" --rss-mb "$rss"
done
