#!/usr/bin/env bash
# The photo-textured room of BENCHMARKS.md (issue #46): the synthetic room with photographs on
# every surface (tools/photo_set.py's default set: scikit-image's CC0, public-domain and unrestricted
# photographs; four walls, floor, ceiling, objects), 640x480, 100 frames, colour supersampled
# 3x3, Kinect-like depth (0.4% multiplicative noise, 2% of the cells with holes); CPU backend,
# the defaults `motiongs run` takes for it (no --config), two threads.
# Runs: rgbd (the method), mono (--mode mono, Sim(3) ATE), no-compaction (mapping.mask = false
# and prune_contribution = 0: quality per byte without the compaction stage).
# Usage: bash benchmarks/slam_photo.sh [OUT_DIR [RUN...]]   (default: rgbd mono; PYTHON names an
# interpreter with scikit-image, default python3; MOTIONGS_LPIPS_WEIGHTS, when set, adds LPIPS;
# an rgbd run takes about 3 minutes on 2 cores)
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-target/slam-photo}
shift || true
runs=("$@")
[ ${#runs[@]} -gt 0 ] || runs=(rgbd mono)
python=${PYTHON:-python3}
mkdir -p "$out"
cargo build --release -p motiongs-cli
bin=target/release/motiongs
[ -f "$out/photos/SOURCES.txt" ] || "$python" tools/photo_set.py "$out/photos"
seq="$out/photo-640x480-100"
[ -f "$seq/rgb.txt" ] || $bin synth --out "$seq" --frames 100 --width 640 --height 480 \
    --photos "$out/photos" --depth-noise 0.004 --depth-holes 0.02
lpips=()
[ -n "${MOTIONGS_LPIPS_WEIGHTS:-}" ] && lpips=(--lpips-weights "$MOTIONGS_LPIPS_WEIGHTS")
printf '[mapping]\nmask = false\nprune_contribution = 0.0\n' > "$out/no-compaction.toml"
for r in "${runs[@]}"; do
    case $r in
        rgbd) $bin --quiet run "$seq" "${lpips[@]}" --out "$out/rgbd" --force ;;
        mono) $bin --quiet run "$seq" "${lpips[@]}" --mode mono --out "$out/mono" --force ;;
        no-compaction) $bin --quiet run "$seq" "${lpips[@]}" --config "$out/no-compaction.toml" --out "$out/no-compaction" --force ;;
        *) echo "unknown run $r (rgbd, mono, no-compaction)" >&2; exit 2 ;;
    esac
    echo "== photo $r"
    python3 benchmarks/summarise.py "$out/$r/metrics.json" --row "photo $r"
done
