"""The binding's cost: Python `Odometry.push` against the core's own time for the same sweeps.

    python bench_overhead.py KITTI_ROOT SEQ [--frames N] [--cli target/release/houghlo]

For each sweep: the wall time of `push` from Python, the core's `latency_ms` inside it (the
Rust `Odometry::push`), their difference (the binding: checks, GIL release, the Estimate's
arrays), and the same sweeps as float64 (converted into the binding's buffer). With
`--cli`, `houghlo replay` on the same frames gives the Rust-only push time (`total_ms` of
its stats CSV).
"""

import argparse
import csv
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

import houghlo


def pushes(seq, n, layout):
    odo = houghlo.Odometry()
    wall, core = [], []
    for i in range(n):
        pts = layout(seq[i])
        t0 = time.perf_counter()
        est = odo.push(pts, stamp=seq.stamp(i))
        wall.append((time.perf_counter() - t0) * 1e3)
        core.append(est.latency_ms)
    return np.array(wall), np.array(core)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("root")
    ap.add_argument("seq")
    ap.add_argument("--frames", type=int, default=None)
    ap.add_argument("--cli", help="the houghlo binary, for the Rust-only replay")
    a = ap.parse_args()
    seq = houghlo.KittiSequence(a.root, a.seq)
    n = min(a.frames or len(seq), len(seq))

    rows = []
    for name, layout in [
        ("float32 (N, 4), in place", lambda p: p),
        ("float64 (N, 4), converted", lambda p: p.astype(np.float64)),
    ]:
        wall, core = pushes(seq, n, layout)
        rows.append((name, wall, core))
    print(f"{n} sweeps of {a.root} {a.seq}; times in ms per sweep (mean / median)")
    print(f"{'input':<28} {'Python push':>14} {'core latency':>14} {'overhead':>14}")
    for name, wall, core in rows:
        over = wall - core
        print(
            f"{name:<28} {wall.mean():7.2f} /{np.median(wall):6.2f} {core.mean():7.2f} /{np.median(core):6.2f} "
            f"{over.mean():7.3f} /{np.median(over):6.3f}"
        )
    if a.cli:
        with tempfile.TemporaryDirectory() as out:
            subprocess.run(
                [a.cli, "replay", "--kitti", a.root, "--seq", a.seq, "--frames", str(n), "--out", out],
                check=True, capture_output=True,
            )
            stats = next(Path(out).glob("*_stats.csv"))
            with open(stats) as f:
                total = np.array([float(r["total_ms"]) for r in csv.DictReader(f)])
        print(f"{'CLI replay (Rust push)':<28} {total.mean():7.2f} /{np.median(total):6.2f}")


if __name__ == "__main__":
    main()
