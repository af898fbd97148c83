"""Registers two sweeps (PCD, or KITTI .bin) and prints the source -> target transform.

    python register_pcd.py source.pcd target.pcd
"""

import sys

import numpy as np

import houghlo


def read(path):
    return houghlo.read_kitti_bin(path) if path.endswith(".bin") else houghlo.read_pcd(path)


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    source, target = read(sys.argv[1]), read(sys.argv[2])
    r = houghlo.register(source, target)
    print("registered" if r.success else f"FAILED: {r.failure or r.why}")
    np.set_printoptions(precision=6, suppress=True)
    print(r.transform)
    print(f"votes {r.votes}, inliers {r.inliers}, icp residual {r.icp_residual}, {r.time_ms:.1f} ms")
    sys.exit(0 if r.success else 1)


if __name__ == "__main__":
    main()
