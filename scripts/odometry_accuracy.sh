#!/usr/bin/env bash
# Long accuracy runs of the odometry: simulated sweeps along the real KITTI
# ground-truth trajectories 00-07, at step 1 / 5 / 10 (dropped frames), plus the highway
# preset. Each run is `houghlo demo --json`; one JSON line per run goes to
# $OUT/accuracy.jsonl, with the sequence, step and preset added.
#
# Usage: scripts/odometry_accuracy.sh [FRAMES] [SEQS...]
#   FRAMES  sweeps per run (default 1000; fewer when the trajectory is shorter)
#   SEQS    default: 00 01 02 03 04 05 06 07
# Env: OUT (default target/odometry-accuracy), STEPS (default "1 5 10"),
#      PRESETS (default "urban"), DATA (default ../shared/data/kitti-trajectories),
#      BIN (a prebuilt houghlo; default: build target/release/houghlo),
#      CONFIG (a config file; default: the built-in defaults = configs/kitti.toml),
#      RAW=1 (raw sweeps: `--motion-distortion`, deskewed by the default `deskew.mode`;
#      the JSON line gets "raw":true).
set -euo pipefail
cd "$(dirname "$0")/.."
FRAMES=${1:-1000}
shift || true
SEQS=${*:-"00 01 02 03 04 05 06 07"}
OUT=${OUT:-target/odometry-accuracy}
STEPS=${STEPS:-"1 5 10"}
PRESETS=${PRESETS:-urban}
DATA=${DATA:-../shared/data/kitti-trajectories}
mkdir -p "$OUT"
[ -n "${BIN:-}" ] || cargo build --release --quiet
BIN=${BIN:-target/release/houghlo}
conf=()
[ -z "${CONFIG:-}" ] || conf=(--config "$CONFIG")
raw=false
[ -z "${RAW:-}" ] || { conf+=(--motion-distortion); raw=true; }
for preset in $PRESETS; do
  for seq in $SEQS; do
    for step in $STEPS; do
      calib=()
      case $seq in 00|01|02) calib=(--calib "$DATA/calib_00-02.txt") ;; esac
      dir="$OUT/${preset}_${seq}_step${step}"
      json=$("$BIN" demo --trajectory "$DATA/poses/$seq.txt" "${calib[@]}" \
        --preset "$preset" --step "$step" --frames "$FRAMES" --out "$dir" "${conf[@]}" --json)
      line="{\"preset\":\"$preset\",\"seq\":\"$seq\",\"step\":$step,\"raw\":$raw,${json#\{}"
      echo "$line" | tee -a "$OUT/accuracy.jsonl"
    done
  done
done
