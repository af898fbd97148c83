"""Type stubs of the compiled module (re-exported by ``houghlo``)."""

import os
from pathlib import Path
from typing import Any, Dict, Iterator, List, Optional, Tuple, Union

import numpy as np
import numpy.typing as npt

__version__: str

_Path = Union[str, "os.PathLike[str]"]
_Points = npt.ArrayLike  # (N, 3) or (N, 4), float32 or float64
_ConfigLike = Union["Config", Dict[str, Any], _Path, None]

class Config:
    """The odometry's configuration, validated as the CLI validates it.

    >>> cfg = Config.from_dict({"threads": 1, "odometry.map.voxel_size": 1.0})
    >>> cfg.threads
    1
    """

    def __init__(self) -> None:
        """The built-in defaults (the same as ``configs/kitti.toml``)."""
    @staticmethod
    def from_toml(path: _Path) -> "Config":
        """Loads a TOML file; a bad key raises ``ValueError`` naming its dotted key."""
    @staticmethod
    def from_toml_str(text: str) -> "Config":
        """Parses TOML text."""
    @staticmethod
    def from_dict(d: Dict[str, Any]) -> "Config":
        """Nested sections or dotted keys; missing keys take the defaults."""
    def to_dict(self) -> Dict[str, Any]: ...
    def to_toml(self) -> str: ...
    @property
    def threads(self) -> int: ...
    def __eq__(self, other: object) -> bool: ...

class Estimate:
    """One sweep's estimate: ``pose`` (4x4, world <- sensor), ``status`` and the health."""

    pose: npt.NDArray[np.float64]
    delta: npt.NDArray[np.float64]
    status: str  # "ok" | "recovered" | "degenerate" | "fallback"
    seq: int
    stamp_ns: int
    latency_ms: float
    peak_votes: int
    peak_ratio: float
    inliers: int
    icp_residual: float
    dropped_votes: int
    points: int
    icp_inlier_ratio: float
    degeneracy: float
    global_vote: bool
    voted: bool
    deskew: str
    weak_axis: Tuple[float, float, float]
    weak_source: str
    @property
    def stamp(self) -> float: ...
    @property
    def health(self) -> Dict[str, Any]: ...

class Odometry:
    """LiDAR odometry: one sweep in, one pose out.

    >>> odo = Odometry()
    >>> for points, stamp in KittiSequence("kitti", "00"):
    ...     est = odo.push(points, stamp=stamp)
    >>> odo.poses.shape  # (N, 4, 4)
    """

    def __init__(self, config: _ConfigLike = None) -> None: ...
    def push(
        self,
        points: _Points,
        times: Optional[npt.ArrayLike] = None,
        stamp: Optional[float] = None,
    ) -> Estimate:
        """Registers one sweep. ``points`` is read in place when it is a C-contiguous
        float32 (N, 4) array; ``times`` are per-point offsets (s) from ``stamp`` (s)."""
    def reset(self) -> None: ...
    @property
    def poses(self) -> npt.NDArray[np.float64]: ...
    @property
    def pose(self) -> npt.NDArray[np.float64]: ...
    @property
    def sweeps(self) -> int: ...
    @property
    def map_voxels(self) -> int: ...
    def __len__(self) -> int: ...

class Registration:
    """What ``register`` found; ``transform`` maps source points into the target frame."""

    transform: npt.NDArray[np.float64]
    success: bool
    failure: Optional[str]
    why: Optional[str]
    votes: int
    second_votes: int
    peak_ratio: float
    peak_triplets: int
    correspondences: int
    inliers: int
    icp_residual: Optional[float]
    icp_inliers: int
    icp_iterations: int
    icp_converged: bool
    time_ms: float
    evidence: Dict[str, Any]
    def __bool__(self) -> bool: ...

def register(
    source: _Points,
    target: _Points,
    prior: Optional[npt.ArrayLike] = None,
    config: _ConfigLike = None,
) -> Registration:
    """Registers ``source`` to ``target`` (Hough vote, then ICP).

    >>> r = register(read_kitti_bin("000001.bin"), read_kitti_bin("000000.bin"))
    >>> r.success, r.transform[:3, 3]
    """

def eval_kitti(
    gt: Union[npt.ArrayLike, _Path], est: Union[npt.ArrayLike, _Path]
) -> Dict[str, Any]:
    """The dict of ``houghlo eval --json``: KITTI devkit metric, short variant, ATE, RPE."""

def read_kitti_bin(path: _Path) -> npt.NDArray[np.float32]: ...
def read_pcd(path: _Path) -> npt.NDArray[np.float32]: ...
def read_kitti_poses(path: _Path) -> npt.NDArray[np.float64]: ...
def velo_to_cam(poses: npt.ArrayLike, tr: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """``Tr @ P @ inv(Tr)`` for each pose: the frame ``houghlo replay`` writes."""

class KittiSequence:
    """A KITTI odometry sequence; iterating yields ``(points, stamp)``."""

    def __init__(self, root: _Path, seq: str) -> None: ...
    def __len__(self) -> int: ...
    def __getitem__(self, i: int) -> npt.NDArray[np.float32]: ...
    def __iter__(self) -> Iterator[Tuple[npt.NDArray[np.float32], float]]: ...
    def stamp(self, i: int) -> float: ...
    @property
    def files(self) -> List[Path]: ...
    @property
    def tr(self) -> npt.NDArray[np.float64]: ...
    @property
    def gt(self) -> Optional[npt.NDArray[np.float64]]: ...

def _panic_for_test() -> None: ...
def _borrows(points: _Points) -> bool: ...
