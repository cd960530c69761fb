#!/usr/bin/env bash
# The textured-room figures of BENCHMARKS.md (issue #16): the synthetic room with the
# `detailed` materials (bricks and mortar, gravel floor, ceiling tiles, fine noise; colour
# supersampled 3x3), RGB-D, CPU backend, the defaults `motiongs run` takes for it (no --config),
# two threads. Sizes: 640 (640x480, 100 frames: the issue's figure) and 320 (320x240, 100
# frames: quick). Runs: rgbd (the method) and no-mask (mapping.mask = false: the mask ablation).
# Usage: bash benchmarks/slam_textured.sh [OUT_DIR [SIZE [RUN...]]]   (default: 640, rgbd no-mask;
# a 640 run takes about 6-8 minutes on 2 cores)
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-target/slam-textured}
size=${2:-640}
shift 2 || shift $# || true
runs=("$@")
[ ${#runs[@]} -gt 0 ] || runs=(rgbd no-mask)
case $size in
    640) w=640; h=480 ;;
    320) w=320; h=240 ;;
    *) echo "unknown size $size (640 or 320)" >&2; exit 2 ;;
esac
mkdir -p "$out"
cargo build --release -p motiongs-cli
bin=target/release/motiongs
seq="$out/textured-${w}x${h}-100"
[ -f "$seq/rgb.txt" ] || $bin synth --out "$seq" --frames 100 --width $w --height $h --texture detailed
printf '[mapping]\nmask = false\n' > "$out/no-mask.toml"
for r in "${runs[@]}"; do
    case $r in
        rgbd) $bin --quiet run "$seq" --out "$out/$size-rgbd" --force ;;
        no-mask) $bin --quiet run "$seq" --config "$out/no-mask.toml" --out "$out/$size-no-mask" --force ;;
        *) echo "unknown run $r" >&2; exit 2 ;;
    esac
    echo "== $size $r"
    python3 benchmarks/summarise.py "$out/$size-$r/metrics.json"
done
