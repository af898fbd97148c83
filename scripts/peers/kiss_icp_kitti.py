#!/usr/bin/env python3
"""KISS-ICP (PyPI `kiss-icp`) on a KITTI-layout sequence, poses written as KITTI camera-frame
lines so `houghlo eval` scores it exactly as it scores houghlo.

    kiss_icp_kitti.py ROOT SEQ OUT.txt [--threads 2] [--start K] [--frames N]
                      [--beam-correction]

ROOT holds sequences/SEQ/velodyne/*.bin (x y z reflectance float32), sequences/SEQ/calib.txt
(its `Tr:` maps the sensor to the ground truth's camera frame) and sequences/SEQ/times.txt.
The defaults are KISS-ICP's own (KISSConfig()): max range 100 m, voxel 1 m, adaptive
threshold; neither its generic file loader nor its KITTI loader gives per-point times, so
nothing is deskewed. --beam-correction applies what its KITTI loader adds: the fixed
0.205 deg elevation correction. Prints one JSON line with the per-sweep latency (p50, p95)
of register_frame.
"""
import argparse
import json
import os
import sys
import time

import numpy as np


def read_tr(path):
    for line in open(path):
        if line.startswith("Tr:"):
            v = np.array([float(x) for x in line.split()[1:13]]).reshape(3, 4)
            t = np.eye(4)
            t[:3, :] = v
            return t
    sys.exit(f"{path}: no `Tr:` line")


def beam_correction(p):
    # KISS-ICP's own KITTI loader correction (0.205 deg, each point turned about p x z).
    from kiss_icp.pybind import kiss_icp_pybind

    return np.asarray(kiss_icp_pybind._correct_kitti_scan(kiss_icp_pybind._Vector3dVector(p)))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("root")
    ap.add_argument("seq")
    ap.add_argument("out")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--start", type=int, default=0, help="first sweep (as replay --start)")
    ap.add_argument("--frames", type=int, default=None, help="at most this many sweeps")
    ap.add_argument("--beam-correction", action="store_true")
    a = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", str(a.threads))
    from kiss_icp.config import KISSConfig
    from kiss_icp.kiss_icp import KissICP

    cfg = KISSConfig()
    cfg.registration.max_num_threads = a.threads
    cfg.data.deskew = False  # no per-point times to deskew with
    cfg.mapping.voxel_size = cfg.data.max_range / 100.0  # what its pipeline sets when unset
    odo = KissICP(cfg)
    seq = os.path.join(a.root, "sequences", a.seq)
    tr = read_tr(os.path.join(seq, "calib.txt"))
    tr_inv = np.linalg.inv(tr)
    files = sorted(f for f in os.listdir(os.path.join(seq, "velodyne")) if f.endswith(".bin"))
    files = files[a.start :][: a.frames]
    lines, times = [], []
    for f in files:
        p = np.fromfile(os.path.join(seq, "velodyne", f), dtype=np.float32).reshape(-1, 4)
        p = p[:, :3].astype(np.float64)
        if a.beam_correction:
            p = beam_correction(p)
        ts = np.array([])
        t0 = time.perf_counter()
        odo.register_frame(p, ts)
        times.append((time.perf_counter() - t0) * 1e3)
        cam = tr @ odo.last_pose @ tr_inv
        lines.append(" ".join(f"{v:.9e}" for v in cam[:3, :].ravel()))
    with open(a.out, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    ms = np.array(times)
    print(json.dumps({"peer": "kiss-icp", "sweeps": len(files), "push_ms_p50": float(np.median(ms)),
                      "push_ms_p95": float(np.percentile(ms, 95)), "out": a.out}))


if __name__ == "__main__":
    main()
