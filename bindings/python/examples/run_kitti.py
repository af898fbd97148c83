"""Runs a KITTI sequence through houghlo and plots the trajectory (top view, x-z in cam0).

    python run_kitti.py ../../../shared/data/kitti-mini 00 [--plot out.png]

matplotlib is optional (`pip install matplotlib`): without it the script prints the metric
and skips the plot.
"""

import argparse

import houghlo


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("root", help="KITTI root (holds sequences/ and poses/)")
    ap.add_argument("seq", help="sequence, e.g. 00")
    ap.add_argument("--config", help="a houghlo TOML config (default: the built-in one)")
    ap.add_argument("--plot", help="write the trajectory plot here (PNG)")
    a = ap.parse_args()

    seq = houghlo.KittiSequence(a.root, a.seq)
    odo = houghlo.Odometry(a.config)
    for points, stamp in seq:
        est = odo.push(points, stamp=stamp)
        t = est.pose[:3, 3]
        print(f"{est.seq:5d} {est.status:<10} {t[0]:8.2f} {t[1]:8.2f} {t[2]:6.2f}  {est.latency_ms:5.1f} ms")
    est_cam = houghlo.velo_to_cam(odo.poses, seq.tr)
    gt = seq.gt
    if gt is not None:
        m = houghlo.eval_kitti(gt, est_cam)
        t = m["kitti"]["t_err_pct"]
        t = "n/a (no 100 m segment)" if t is None else f"{t:.3f} %"
        print(f"ATE {m['ate_rmse_m']:.3f} m, KITTI t_err {t}")
    if a.plot:
        try:
            import matplotlib

            matplotlib.use("Agg")
            import matplotlib.pyplot as plt
        except ImportError:
            print("matplotlib is not installed: no plot")
            return
        fig, ax = plt.subplots(figsize=(6, 6))
        if gt is not None:
            ax.plot(gt[:, 0, 3], gt[:, 2, 3], "k--", label="ground truth")
        ax.plot(est_cam[:, 0, 3], est_cam[:, 2, 3], "b-", label="houghlo")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("z (m)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.legend()
        fig.savefig(a.plot, dpi=120)
        print(f"wrote {a.plot}")


if __name__ == "__main__":
    main()
