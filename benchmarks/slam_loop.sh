#!/usr/bin/env bash
# The loop sequence of BENCHMARKS.md (issue #45): the synthetic room, `motiongs synth
# --trajectory loop` (the camera circles the room twice, a lap in 300 frames), Kinect-like depth
# (0.4% multiplicative noise, 2% of the cells with holes); CPU backend, the synthetic defaults,
# two threads; loop closure off (`off`, the default) and on (`on`: `[loop] enabled = "on"`).
# Usage: bash benchmarks/slam_loop.sh [OUT_DIR [WIDTH HEIGHT FRAMES [RUN...]]]
#   (default target/slam-loop, 320 240 600, runs off on; the issue's sequence is 640 480 600)
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-target/slam-loop}
width=${2:-320}
height=${3:-240}
frames=${4:-600}
shift 4 || shift $#
runs=("$@")
[ ${#runs[@]} -gt 0 ] || runs=(off on)
mkdir -p "$out"
cargo build --release -p motiongs-cli
bin=target/release/motiongs
seq="$out/loop-${width}x${height}-${frames}"
[ -f "$seq/rgb.txt" ] || $bin synth --out "$seq" --trajectory loop --frames "$frames" --width "$width" --height "$height" \
    --depth-noise 0.004 --depth-holes 0.02
printf '[loop]\nenabled = "on"\n' > "$out/on.toml"
printf '[loop]\nenabled = "off"\n' > "$out/off.toml"
for r in "${runs[@]}"; do
    case $r in
        off|on) $bin --quiet run "$seq" --config "$out/$r.toml" --out "$out/$r" --force ;;
        *) echo "unknown run $r (off, on)" >&2; exit 2 ;;
    esac
    echo "== loop $r"
    python3 benchmarks/summarise.py "$out/$r/metrics.json" --row "loop $r"
    python3 benchmarks/summarise.py "$out/$r/metrics.json" | grep -E '^loop' || true
    # PSNR, SSIM of the held-out frames of each lap (a lap is half the frames), from
    # metrics.json's per-frame figures: the second lap's show a map doubled by drift.
    python3 - "$out/$r/metrics.json" "$frames" <<'PY'
import json, sys
m = json.load(open(sys.argv[1]))
half = int(sys.argv[2]) // 2
for name, lap in (("first lap", [e for e in m["eval_per_frame"] if e["frame"] < half]), ("second lap", [e for e in m["eval_per_frame"] if e["frame"] >= half])):
    if lap:
        print(f"{name}: {len(lap)} frames, PSNR {sum(e['psnr_db'] for e in lap) / len(lap):.2f} dB, SSIM {sum(e['ssim'] for e in lap) / len(lap):.3f}")
PY
done
