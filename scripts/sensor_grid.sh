#!/usr/bin/env bash
# The sensor accuracy grid of BENCHMARKS.md ("Sensors"): every simulator preset
# (configs/sensors/<s>.toml) driven along KITTI ground-truth trajectories in the urban scene,
# replayed with its odometry config (configs/<s>.toml; configs/kitti.toml for the HDL-64E),
# at steps 1 and 5; prints one Markdown row per run: sensor, trajectory, step, sweeps,
# devkit t_err (%), r_err (deg/100 m), the devkit's segment count (none below ~100 m of
# path: '-') and the status counts.
# usage: scripts/sensor_grid.sh  (from the repository root, after cargo build --release)
#   env: SWEEPS (default 200), SEQS (default "00 01 02 03 04 05 06 07"),
#        SENSORS (default all six), STEPS (default "1 5"), JOBS (parallel runs, default 1),
#        DATA (default ../shared/data/kitti-trajectories), WORK (default /tmp/houghlo-grid),
#        BIN (default target/release/houghlo). Runs under `nice`: accuracy only, no timing.
set -euo pipefail
SWEEPS=${SWEEPS:-200}
SEQS=${SEQS:-"00 01 02 03 04 05 06 07"}
SENSORS=${SENSORS:-"vlp16 hdl32e os1-64 hdl64e os1-128 vls128"}
STEPS=${STEPS:-"1 5"}
JOBS=${JOBS:-1}
DATA=${DATA:-../shared/data/kitti-trajectories}
WORK=${WORK:-/tmp/houghlo-grid}
BIN=${BIN:-target/release/houghlo}
mkdir -p "$WORK"

one() {
    local s=$1 q=$2 k=$3 cfg=configs/$1.toml
    [ "$s" = hdl64e ] && cfg=configs/kitti.toml
    local d="$WORK/d_${s}_${q}_${k}"
    rm -rf "$d" "$WORK/o_${s}_${q}_${k}"
    nice -n 10 "$BIN" simulate --config "configs/sensors/$s.toml" --scene urban \
        --trajectory "$DATA/poses/$q.txt" --step "$k" --frames "$SWEEPS" --seq "$q" \
        --out "$d" --json >/dev/null
    nice -n 10 "$BIN" replay --kitti "$d" --seq "$q" --config "$cfg" \
        --out "$WORK/o_${s}_${q}_${k}" --json 2>/dev/null | python3 -c "
import json, sys
v = json.load(sys.stdin); k = v['kitti']
f = lambda x: '-' if x is None else '%.3f' % x
c = v['status_counts']
print('| $s | $q | $k | %d | %s | %s | %d | %s |' % (v['frames'],
      f(k['t_err_pct']), f(k['r_err_deg_per_100m']), k['segments'],
      ' '.join('%s %d' % (n, c[n]) for n in sorted(c) if c[n])))"
    rm -rf "$d"
}
export -f one
export SWEEPS DATA WORK BIN

echo "| sensor | KITTI trajectory | step | sweeps | t_err % | r_err deg/100m | segments | status |"
echo "|---|---|---|---|---|---|---|---|"
for s in $SENSORS; do for k in $STEPS; do for q in $SEQS; do echo "$s $q $k"; done; done; done |
    xargs -P "$JOBS" -L 1 bash -c 'one "$@"' _
