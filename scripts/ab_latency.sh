#!/usr/bin/env bash
# A/B latency of two houghlo binaries, interleaved in one window (the machine's speed
# drifts between windows): `houghlo bench --sim --frames N --json` on 2 threads, R rounds
# of A then B. Prints, per run: p50 / p95 / p99 of push (ms), allocations per sweep, and
# the p50 of each stage (ms).
#
# Usage: scripts/ab_latency.sh A_BIN B_BIN [N=200] [R=4]
# Env: A_ARGS, B_ARGS: extra `bench` arguments of each side (e.g. B_ARGS="--deskew off"
# with A_BIN = B_BIN compares two settings of one binary).
set -euo pipefail
A=$1 B=$2 N=${3:-200} R=${4:-4}
read -r -a A_EXTRA <<< "${A_ARGS:-}"
read -r -a B_EXTRA <<< "${B_ARGS:-}"
for r in $(seq 1 "$R"); do
  for x in A B; do
    extra="${x}_EXTRA[@]"
    "${!x}" bench --sim --frames "$N" --threads 2 --json "${!extra}" > "/tmp/ab_${x}_$r.json"
    python3 - "$x" "$r" "/tmp/ab_${x}_$r.json" <<'PY'
import json, sys
x, r, path = sys.argv[1:]
d = json.load(open(path))
t = d["latency_ms"]
st = {k: round(v["p50"], 2) for k, v in d["stages_ms"].items()}
print(x, r, round(t["p50"], 2), round(t["p95"], 2), round(t["p99"], 2), d["allocs_per_sweep"], st)
PY
  done
done
