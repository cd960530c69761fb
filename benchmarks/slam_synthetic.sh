#!/usr/bin/env bash
# The SLAM figures of BENCHMARKS.md: synthetic room, 300 frames at 320x240, CPU backend, with the
# defaults `motiongs run` takes for it (the synthetic preset; no --config), two threads.
# Runs: rgbd (the method), adam (tracking.solver = "adam": the solver ablation), mono, no-mask,
# every-k; the paper-fidelity ablations of docs/paper.md: paper-pixels (tracking on all pixels),
# paper-map-loss (mapping colour only), paper-scale (the global-mean scale regulariser),
# paper-depth (opacity-weighted depth residual), paper-motion (the last motion applied once, the
# default 2026-12-16 to 12-25) and gap-motion (the motion scaled to the frame gap, the default),
# and mono-adam, mono-paper-pixels, mono-paper-scale, mono-paper-motion (the same in monocular
# mode); mono-seedN and rgbd-seedN run the defaults with `seed = N` (the random streams of the
# bootstrap's RANSAC and of mapping), for the spread of a result rather than one draw.
# Usage: bash benchmarks/slam_synthetic.sh [OUT_DIR [RUN...]]   (default: the first five;
# each takes several minutes to tens of minutes on 2 cores)
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-target/slam-bench}
shift || true
runs=("$@")
[ ${#runs[@]} -gt 0 ] || runs=(rgbd adam mono no-mask every-k)
mkdir -p "$out"
cargo build --release -p motiongs-cli
bin=target/release/motiongs
seq="$out/room-320x240-300"
[ -f "$seq/rgb.txt" ] || $bin synth --out "$seq" --frames 300 --width 320 --height 240
# One-field overrides of the preset (every other field is the preset's).
printf '[tracking]\nsolver = "adam"\n' > "$out/adam.toml"
printf '[mapping]\nmask = false\n' > "$out/no-mask.toml"
printf '[keyframes]\npolicy = "every-k"\n' > "$out/every-k.toml"
printf '[tracking]\ngradient_mask = false\n' > "$out/paper-pixels.toml"
printf '[mapping]\ncolor_weight = 1.0\n' > "$out/paper-map-loss.toml"
printf '[mapping]\nscale_regulariser = "global-mean"\n' > "$out/paper-scale.toml"
printf '[tracking]\ndepth_residual = "opacity-weighted"\n' > "$out/paper-depth.toml"
printf '[tracking]\nmotion_model = "last-motion"\n' > "$out/paper-motion.toml"
printf '[tracking]\nmotion_model = "scaled-to-gap"\n' > "$out/gap-motion.toml"
for r in "${runs[@]}"; do
    case $r in
        rgbd) $bin --quiet run "$seq" --out "$out/rgbd" --force ;;
        mono) $bin --quiet run "$seq" --mode mono --out "$out/mono" --force ;;
        adam|no-mask|every-k|paper-pixels|paper-map-loss|paper-scale|paper-depth|paper-motion|gap-motion) $bin --quiet run "$seq" --config "$out/$r.toml" --out "$out/$r" --force ;;
        mono-adam|mono-paper-pixels|mono-paper-scale|mono-paper-motion) $bin --quiet run "$seq" --mode mono --config "$out/${r#mono-}.toml" --out "$out/$r" --force ;;
        mono-seed[0-9]*|rgbd-seed[0-9]*)
            printf 'seed = %s\n' "${r#*-seed}" > "$out/$r.toml"
            mode=${r%%-seed*}
            $bin --quiet run "$seq" --mode "$mode" --config "$out/$r.toml" --out "$out/$r" --force ;;
        *) echo "unknown run $r" >&2; exit 2 ;;
    esac
    echo "== $r"
    python3 benchmarks/summarise.py "$out/$r/metrics.json"
done
