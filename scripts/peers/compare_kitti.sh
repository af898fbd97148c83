#!/usr/bin/env bash
# houghlo and KISS-ICP 1.3 on the same KITTI-layout sequence, in one run, on 2 threads, both
# scored by `houghlo eval` (devkit t_err / r_err, ATE, drift per axis) and timed per sweep.
#
# Usage: scripts/peers/compare_kitti.sh ROOT SEQ [CONFIG...]
#   ROOT     holds sequences/SEQ/{velodyne,calib.txt,times.txt} and poses/SEQ.txt
#   CONFIG   houghlo configs to run (default: the built-in defaults and configs/kitti-real.toml);
#            `default` names the built-in defaults
# Env: OUT (default target/peers/SEQ), BIN (a prebuilt houghlo; default: build it),
#      START / FRAMES (a window of the sequence, as replay --start / --frames),
#      KISS_VARIANTS (default "default loader": `default` = KISS-ICP's generic loader;
#      `loader` = with its KITTI loader's 0.205 deg beam correction; neither deskews).
# Prints a Markdown table; each run's files stay in OUT.
set -euo pipefail
cd "$(dirname "$0")/../.."
ROOT=${1:?KITTI root}
SEQ=${2:?sequence}
shift 2
CONFIGS=${*:-"default configs/kitti-real.toml"}
OUT=${OUT:-target/peers/$SEQ}
START=${START:-0}
FRAMES=${FRAMES:-}
mkdir -p "$OUT"
[ -n "${BIN:-}" ] || cargo build --release --quiet
BIN=${BIN:-target/release/houghlo}
VENV=target/peers-venv
if [ ! -x "$VENV/bin/python3" ]; then
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install --quiet --disable-pip-version-check -r scripts/peers/requirements.txt
fi
export OMP_NUM_THREADS=2 RAYON_NUM_THREADS=2
window=(--start "$START")
[ -z "$FRAMES" ] || window+=(--frames "$FRAMES")
# The ground truth of the window, for the peer's poses (replay cuts its own).
GT="$OUT/gt.txt"
tail -n +"$((START + 1))" "$ROOT/poses/$SEQ.txt" | head -n "${FRAMES:-1000000000}" > "$GT"
row() { # name est.txt p50
  local j
  j=$("$BIN" eval --gt "$GT" --est "$2" --json)
  python3 - "$1" "$3" "$j" <<'PY'
import json, sys
name, p50, m = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
k, d = m["kitti"], m["drift"]
f = lambda v, p: "n/a" if v is None else f"{v:.{p}f}"
print(f"| {name} | {f(k['t_err_pct'],3)} | {f(k['r_err_deg_per_100m'],3)} | {m['ate_rmse_m']:.3f} | "
      f"{f(d['pitch_deg_per_100m'],3)} | {f(d['yaw_deg_per_100m'],3)} | {f(d['scale_pct'],3)} | {p50} |")
PY
}
echo "| run | t_err % | r_err deg/100m | ATE m | pitch deg/100m | yaw deg/100m | scale % | push p50 ms |"
echo "|---|---|---|---|---|---|---|---|"
for c in $CONFIGS; do
  name=houghlo-$(basename "$c" .toml)
  conf=()
  [ "$c" = default ] || conf=(--config "$c")
  "$BIN" replay --kitti "$ROOT" --seq "$SEQ" "${window[@]}" --out "$OUT/$name" "${conf[@]}" --json > "$OUT/$name.json"
  p50=$(python3 -c "import json,sys; print(round(json.load(open(sys.argv[1]))['latency_ms']['p50'],1))" "$OUT/$name.json")
  row "houghlo $c" "$OUT/$name/$SEQ.txt" "$p50"
done
for v in ${KISS_VARIANTS:-default loader}; do
  flags=()
  [ "$v" = loader ] && flags=(--beam-correction)
  j=$("$VENV/bin/python3" scripts/peers/kiss_icp_kitti.py "$ROOT" "$SEQ" "$OUT/kiss-$v.txt" \
      --threads 2 --start "$START" ${FRAMES:+--frames "$FRAMES"} "${flags[@]}")
  p50=$(python3 -c "import json,sys; print(round(json.loads(sys.argv[1])['push_ms_p50'],1))" "$j")
  row "KISS-ICP 1.3 ($v)" "$OUT/kiss-$v.txt" "$p50"
done
