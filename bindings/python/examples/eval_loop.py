"""houghlo in a KISS-ICP-style evaluation loop: a dataset yields frames, the pipeline
registers each and keeps its poses, the poses are scored against the ground truth.

    python eval_loop.py KITTI_ROOT 00 [01 02 ...]
"""

import sys
import time

import numpy as np

import houghlo


class KittiDataset:
    """What KISS-ICP's datasets offer: len, and a frame (points, timestamps) by index."""

    def __init__(self, root, seq):
        self.seq = houghlo.KittiSequence(root, seq)
        self.gt_poses = self.seq.gt

    def __len__(self):
        return len(self.seq)

    def __getitem__(self, i):
        return self.seq[i], self.seq.stamp(i)


def run(dataset):
    odo = houghlo.Odometry()
    times = []
    for i in range(len(dataset)):
        points, stamp = dataset[i]
        t0 = time.perf_counter()
        odo.push(points, stamp=stamp)
        times.append(time.perf_counter() - t0)
    return houghlo.velo_to_cam(odo.poses, dataset.seq.tr), np.array(times)


def main():
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    root = sys.argv[1]
    print(f"{'seq':>4} {'frames':>6} {'ATE m':>8} {'t_err %':>8} {'r_err':>8} {'ms/sweep':>9}")
    for seq in sys.argv[2:]:
        ds = KittiDataset(root, seq)
        poses, times = run(ds)
        if ds.gt_poses is None:
            print(f"{seq:>4} {len(ds):6d} (no ground truth)")
            continue
        m = houghlo.eval_kitti(ds.gt_poses, poses)
        t, r = m["kitti"]["t_err_pct"], m["kitti"]["r_err_deg_per_100m"]
        fmt = lambda v: "-" if v is None else f"{v:.3f}"
        print(f"{seq:>4} {len(ds):6d} {m['ate_rmse_m']:8.3f} {fmt(t):>8} {fmt(r):>8} {times.mean() * 1e3:9.1f}")


if __name__ == "__main__":
    main()
