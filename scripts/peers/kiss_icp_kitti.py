#!/usr/bin/env python3
"""KISS-ICP (PyPI `kiss-icp`) on a KITTI-layout sequence, poses written as KITTI camera-frame
lines so `houghlo eval` scores it exactly as it scores houghlo.

    kiss_icp_kitti.py ROOT SEQ OUT.txt [--threads 2] [--beam-correction] [--deskew-azimuth]

ROOT holds sequences/SEQ/velodyne/*.bin (x y z reflectance float32), sequences/SEQ/calib.txt
(its `Tr:` maps the sensor to the ground truth's camera frame) and sequences/SEQ/times.txt.
The defaults are KISS-ICP's own (KISSConfig()): max range 100 m, voxel 1 m, adaptive
threshold; its generic file loader gives no per-point times, so nothing is deskewed unless
--deskew-azimuth (times from the azimuth, as its KITTI loader does). --beam-correction
applies its KITTI loader's fixed 0.205 deg elevation correction. Prints one JSON line with
the per-sweep latency (p50, p95) of register_frame.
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
    # KISS-ICP's KITTI loader: each point turned 0.205 deg about p x z (raises its elevation).
    off = np.radians(0.205)
    axis = np.cross(p, np.array([0.0, 0.0, 1.0]))
    n = np.linalg.norm(axis, axis=1, keepdims=True)
    axis = np.where(n > 0, axis / np.maximum(n, 1e-12), 0.0) * off
    from scipy.spatial.transform import Rotation

    return np.einsum("nij,nj->ni", Rotation.from_rotvec(axis).as_matrix(), p)


def azimuth_times(p):
    # KISS-ICP's KITTI loader: time from the azimuth in [0, 1], as its deskew expects.
    yaw = -np.arctan2(p[:, 1], p[:, 0])
    return 0.5 * (yaw / np.pi + 1.0)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("root")
    ap.add_argument("seq")
    ap.add_argument("out")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--beam-correction", action="store_true")
    ap.add_argument("--deskew-azimuth", action="store_true")
    a = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", str(a.threads))
    from kiss_icp.config import KISSConfig
    from kiss_icp.kiss_icp import KissICP

    cfg = KISSConfig()
    cfg.registration.max_num_threads = a.threads
    cfg.data.deskew = a.deskew_azimuth
    cfg.mapping.voxel_size = cfg.data.max_range / 100.0  # what its pipeline sets when unset
    odo = KissICP(cfg)
    seq = os.path.join(a.root, "sequences", a.seq)
    tr = read_tr(os.path.join(seq, "calib.txt"))
    tr_inv = np.linalg.inv(tr)
    files = sorted(f for f in os.listdir(os.path.join(seq, "velodyne")) if f.endswith(".bin"))
    lines, times = [], []
    for f in files:
        p = np.fromfile(os.path.join(seq, "velodyne", f), dtype=np.float32).reshape(-1, 4)
        p = p[:, :3].astype(np.float64)
        if a.beam_correction:
            p = beam_correction(p)
        ts = azimuth_times(p) if a.deskew_azimuth else np.array([])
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
