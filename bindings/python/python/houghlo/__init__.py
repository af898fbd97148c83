"""houghlo: LiDAR odometry by sparse 6D Hough voting (DHVR) for small computers.

The Rust core of the ``houghlo`` command line (the same code), with numpy arrays in and out::

    import houghlo
    odo = houghlo.Odometry()  # or Odometry(houghlo.Config.from_toml("configs/kitti.toml"))
    for points, stamp in houghlo.KittiSequence("../shared/data/kitti-mini", "00"):
        est = odo.push(points, stamp=stamp)  # points: (N, 3) or (N, 4) float32 / float64
        print(est.status, est.pose[:3, 3])
    print(odo.poses.shape)  # (N, 4, 4), sensor frame, first sweep = identity
"""

from ._houghlo import (
    Config,
    Estimate,
    KittiSequence,
    Odometry,
    Registration,
    __version__,
    eval_kitti,
    read_kitti_bin,
    read_kitti_poses,
    read_pcd,
    register,
    velo_to_cam,
)

__all__ = [
    "Config",
    "Estimate",
    "KittiSequence",
    "Odometry",
    "Registration",
    "__version__",
    "eval_kitti",
    "read_kitti_bin",
    "read_kitti_poses",
    "read_pcd",
    "register",
    "velo_to_cam",
]
