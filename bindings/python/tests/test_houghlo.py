"""Tests of the houghlo Python package: the API, its errors, the no-copy promise, threads,
and equality with the CLI's poses, metric and registration on the same sweeps.

The CLI binary is `$HOUGHLO_BIN` or the repository's `target/release/houghlo`; the real
sweeps are `../shared/data/kitti-mini` beside the repository. Tests that need either skip
without them, unless HOUGHLO_REQUIRE_CLI=1 / HOUGHLO_REQUIRE_DATA=1 (CI), where they fail.
"""

import csv
import json
import os
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import houghlo

REPO = Path(__file__).resolve().parents[3]
KITTI_MINI = REPO.parent / "shared" / "data" / "kitti-mini"
# 22 real raw (not motion-compensated) sweeps: the deskew's path through the odometry.
KITTI_RAW = REPO.parent / "shared" / "data" / "kitti-raw-22"


def _need(ok, what, env):
    if not ok:
        if os.environ.get(env) == "1":
            pytest.fail(f"{what} is missing ({env}=1)")
        pytest.skip(f"{what} is missing")


@pytest.fixture(scope="session")
def cli():
    exe = Path(os.environ.get("HOUGHLO_BIN", REPO / "target" / "release" / "houghlo"))
    _need(exe.is_file(), f"the houghlo CLI ({exe})", "HOUGHLO_REQUIRE_CLI")
    return exe


@pytest.fixture(scope="session")
def kitti_mini():
    _need((KITTI_MINI / "sequences" / "00").is_dir(), str(KITTI_MINI), "HOUGHLO_REQUIRE_DATA")
    return KITTI_MINI


@pytest.fixture(scope="session")
def simulated(cli, tmp_path_factory):
    """A 20-sweep simulated KITTI sequence written by the CLI."""
    root = tmp_path_factory.mktemp("sim")
    run(cli, "simulate", "--frames", "20", "--out", root)
    return root


def run(cli, *args):
    r = subprocess.run([str(cli), *map(str, args)], capture_output=True, text=True)
    assert r.returncode == 0, f"houghlo {' '.join(map(str, args))}: {r.stderr}"
    return r.stdout


def replay(cli, root, out, config=None):
    """The CLI's cam0 poses and per-sweep statuses of sequence 00 under `root`."""
    extra = ["--config", config] if config else []
    run(cli, "replay", "--kitti", root, "--seq", "00", "--out", out, *extra)
    with open(out / "00_stats.csv") as f:
        statuses = [row["status"] for row in csv.DictReader(f)]
    return houghlo.read_kitti_poses(out / "00.txt"), statuses


def python_run(root, config=None):
    seq = houghlo.KittiSequence(root, "00")
    odo = houghlo.Odometry(config)
    statuses = [odo.push(points, stamp=stamp).status for points, stamp in seq]
    return houghlo.velo_to_cam(odo.poses, seq.tr), statuses, odo.poses


def sweeps(root, n=None):
    seq = houghlo.KittiSequence(root, "00")
    n = len(seq) if n is None else n
    return [(seq[i], seq.stamp(i)) for i in range(n)]


# --- equality with the CLI ----------------------------------------------------------------


def test_poses_equal_cli_on_kitti_mini(cli, kitti_mini, tmp_path):
    cli_poses, cli_status = replay(cli, kitti_mini, tmp_path)
    py_poses, py_status, _ = python_run(kitti_mini)
    assert py_poses.shape == cli_poses.shape == (3, 4, 4)
    # The same code on the same floats: bit for bit (the CLI writes round-trip decimals).
    assert np.array_equal(py_poses, cli_poses), np.abs(py_poses - cli_poses).max()
    assert py_status == cli_status


def test_poses_equal_cli_on_raw_sweeps(cli, tmp_path):
    _need((KITTI_RAW / "sequences" / "00").is_dir(), str(KITTI_RAW), "HOUGHLO_REQUIRE_DATA")
    cli_poses, cli_status = replay(cli, KITTI_RAW, tmp_path)
    py_poses, py_status, _ = python_run(KITTI_RAW)
    assert py_poses.shape == cli_poses.shape == (22, 4, 4)
    assert np.array_equal(py_poses, cli_poses), np.abs(py_poses - cli_poses).max()
    assert py_status == cli_status
    # About 0.8 m a sweep along a straight street.
    assert 12.0 < np.linalg.norm(py_poses[-1][:3, 3]) < 22.0


def test_poses_equal_cli_on_simulated_sequence(cli, simulated, tmp_path):
    cli_poses, cli_status = replay(cli, simulated, tmp_path)
    py_poses, py_status, velo = python_run(simulated)
    assert py_poses.shape == (20, 4, 4)
    assert np.array_equal(py_poses, cli_poses), np.abs(py_poses - cli_poses).max()
    assert py_status == cli_status
    # The conversion is Tr P Tr^-1: numpy's own product agrees to rounding.
    tr = houghlo.KittiSequence(simulated, "00").tr
    assert np.allclose(tr @ velo @ np.linalg.inv(tr), py_poses, rtol=0, atol=1e-9)
    # And the odometry tracks the simulated drive (not a vacuous equality of two zeros).
    gt = houghlo.KittiSequence(simulated, "00").gt
    assert np.linalg.norm(gt[-1][:3, 3]) > 5.0
    assert np.linalg.norm(py_poses[-1][:3, 3] - gt[-1][:3, 3]) < 0.5


def test_poses_equal_cli_with_a_config_file(cli, kitti_mini, tmp_path):
    cfg = tmp_path / "one-thread.toml"
    cfg.write_text("threads = 1\n[odometry.map]\nvoxel_size = 1.2\n")
    cli_poses, _ = replay(cli, kitti_mini, tmp_path, config=cfg)
    py_poses, _, _ = python_run(kitti_mini, config=houghlo.Config.from_toml(cfg))
    assert np.array_equal(py_poses, cli_poses)
    # A TOML path is accepted where a Config is.
    assert np.array_equal(python_run(kitti_mini, config=str(cfg))[0], cli_poses)


def test_eval_equals_cli_eval_json(cli, simulated, tmp_path):
    est, _, _ = python_run(simulated)
    est_path = tmp_path / "est.txt"
    np.savetxt(est_path, est[:, :3, :].reshape(-1, 12), fmt="%.17g")
    gt_path = simulated / "poses" / "00.txt"
    expected = json.loads(run(cli, "eval", "--gt", gt_path, "--est", est_path, "--json"))
    assert houghlo.eval_kitti(gt_path, est_path) == expected
    assert houghlo.eval_kitti(houghlo.read_kitti_poses(gt_path), est) == expected
    assert houghlo.eval_kitti(str(gt_path), est[:, :3, :]) == expected
    assert expected["frames"] == 20 and expected["ate_rmse_m"] < 0.5


def test_register_equals_cli(cli, kitti_mini):
    velo = kitti_mini / "sequences" / "00" / "velodyne"
    src, tgt = velo / "000001.bin", velo / "000000.bin"
    cli_out = subprocess.run(
        [str(cli), "register", str(src), str(tgt), "--json"], capture_output=True, text=True
    )
    expected = json.loads(cli_out.stdout)
    r = houghlo.register(houghlo.read_kitti_bin(src), houghlo.read_kitti_bin(tgt))
    assert r.success == expected["success"] is True and bool(r)
    assert np.array_equal(r.transform.reshape(-1), np.array(expected["transform"]))
    assert r.evidence == expected["evidence"]
    assert r.votes == expected["votes"] and r.inliers == expected["inliers"]
    assert 0.5 < r.transform[0, 3] < 0.9  # about 0.69 m forward between the sweeps


def test_config_errors_are_the_cli_messages(cli, kitti_mini, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[icp.map]\nmax_iterations = 0\n")
    with pytest.raises(ValueError) as e:
        houghlo.Config.from_toml(bad)
    r = subprocess.run(
        [str(cli), "replay", "--kitti", str(kitti_mini), "--seq", "00", "--out",
         str(tmp_path / "o"), "--config", str(bad)],
        capture_output=True, text=True,
    )
    assert r.returncode != 0
    assert "config key `icp.map.max_iterations`" in str(e.value)
    assert str(e.value) in r.stderr


# --- API ----------------------------------------------------------------------------------


def test_config_defaults_and_sources():
    default = houghlo.Config()
    assert default == houghlo.Config.from_toml(REPO / "configs" / "kitti.toml")
    assert default.threads == 2 and default.to_dict()["threads"] == 2
    nested = houghlo.Config.from_dict({"threads": 1, "icp": {"map": {"max_iterations": 7}}})
    dotted = houghlo.Config.from_dict({"threads": 1, "icp.map.max_iterations": 7})
    assert nested == dotted != default
    assert dotted.to_dict()["icp"]["map"]["max_iterations"] == 7
    assert houghlo.Config.from_toml_str(dotted.to_toml()) == dotted


@pytest.mark.parametrize(
    "d, key",
    [
        ({"icp.map.max_iterationz": 3}, "icp.map.max_iterationz"),
        ({"threads": 0}, "threads"),
        ({"threads": "two"}, "threads"),
        ({"deskew": {"mode": "sideways"}}, "deskew.mode"),
        ({"preprocess": {"min_range": 50.0, "max_range": 10.0}}, "preprocess"),
    ],
)
def test_config_from_dict_errors_name_the_key(d, key):
    with pytest.raises(ValueError, match=r"<dict>: config key `" + key.replace(".", r"\.")):
        houghlo.Config.from_dict(d)


def test_config_file_errors():
    with pytest.raises(OSError, match="no-such.toml"):
        houghlo.Config.from_toml("/nonexistent/no-such.toml")
    with pytest.raises(ValueError, match="config"):
        houghlo.Odometry(config=42)


def test_push_estimate_and_reset(kitti_mini):
    odo = houghlo.Odometry({"threads": 1})
    data = sweeps(kitti_mini)
    ests = [odo.push(p, stamp=s) for p, s in data]
    assert [e.seq for e in ests] == [0, 1, 2]
    assert all(e.status in ("ok", "recovered", "degenerate", "fallback") for e in ests)
    assert ests[1].pose.shape == (4, 4) and ests[1].pose.dtype == np.float64
    assert np.array_equal(ests[0].pose, np.eye(4))
    assert ests[1].inliers > 0 and ests[1].health["points"] == ests[1].points > 1000
    assert ests[1].stamp_ns == round(data[1][1] * 1e9)
    assert odo.poses.shape == (3, 4, 4) and len(odo) == 3 and odo.sweeps == 3
    assert np.array_equal(odo.poses[2], ests[2].pose) and np.array_equal(odo.pose, ests[2].pose)
    assert odo.map_voxels > 0
    odo.reset()
    assert odo.poses.shape == (0, 4, 4) and odo.sweeps == 0
    # After a reset the run starts over: the same poses again.
    again = [odo.push(p, stamp=s).pose for p, s in data]
    assert all(np.array_equal(a, e.pose) for a, e in zip(again, ests))


def test_layouts_agree_and_copy_only_where_said(kitti_mini):
    data = sweeps(kitti_mini)
    pts = data[0][0]
    assert pts.dtype == np.float32 and pts.shape[1] == 4 and pts.flags.c_contiguous
    assert houghlo._houghlo._borrows(pts)
    for converted in [
        pts.astype(np.float64),
        np.asfortranarray(pts),
        np.ascontiguousarray(pts[:, :3]),
        pts[::2],  # strided rows
    ]:
        assert not houghlo._houghlo._borrows(converted)

    def poses(layout):
        odo = houghlo.Odometry({"threads": 1})
        for p, s in data:
            odo.push(layout(p), stamp=s)
        return odo.poses

    ref = poses(lambda p: p)
    assert np.array_equal(poses(lambda p: p.astype(np.float64)), ref)
    assert np.array_equal(poses(np.asfortranarray), ref)
    assert np.array_equal(poses(lambda p: p.tolist()), ref)
    # (N, 3): reflectance 0, the same as a float32 (N, 4) array with a zero last column.
    zeroed = poses(lambda p: np.c_[p[:, :3], np.zeros(len(p), np.float32)])
    assert np.array_equal(poses(lambda p: p[:, :3].astype(np.float64)), zeroed)


def test_times_and_default_stamps(kitti_mini):
    p = sweeps(kitti_mini, 1)[0][0]
    odo = houghlo.Odometry()
    assert odo.push(p).stamp_ns == 0 and odo.push(p).stamp_ns == 100_000_000
    e = odo.push(p, times=np.zeros(len(p)), stamp=0.25)
    assert e.stamp_ns == 250_000_000


@pytest.mark.parametrize(
    "points, match",
    [
        (np.zeros(5, np.float32), r"points: expected an \(N, 3\) or \(N, 4\) array.*\(5,\)"),
        (np.zeros((5, 5), np.float32), r"points: .*got shape \(5, 5\)"),
        (np.zeros((2, 5, 4), np.float32), r"points: .*got shape \(2, 5, 4\)"),
        (np.zeros((0, 4), np.float32), r"points: empty"),
        (np.array([[0, 0, 0, 0], [1, np.nan, 0, 0]], np.float32), r"points: point 1 .*non-finite"),
        (np.array([[np.inf, 0, 0]], np.float64), r"points: point 0 .*non-finite"),
        (np.zeros((5, 4), np.int64), r"points: expected float32 or float64"),
        ("not points", r"points:"),
    ],
)
def test_bad_points_raise_value_error(points, match):
    with pytest.raises(ValueError, match=match):
        houghlo.Odometry().push(points)


def test_bad_times_stamp_prior():
    pts = np.random.default_rng(0).uniform(-20, 20, (500, 4)).astype(np.float32)
    odo = houghlo.Odometry()
    with pytest.raises(ValueError, match=r"times: expected shape \(500,\)"):
        odo.push(pts, times=np.zeros(3))
    with pytest.raises(ValueError, match=r"times: time 2 is not finite"):
        odo.push(pts, times=np.r_[0.0, 0.0, np.nan, np.zeros(497)])
    with pytest.raises(ValueError, match="stamp:"):
        odo.push(pts, stamp=-1.0)
    assert odo.sweeps == 0  # nothing was pushed by the refused calls
    with pytest.raises(ValueError, match="source:"):
        houghlo.register(np.zeros((0, 4)), pts)
    with pytest.raises(ValueError, match="target:"):
        houghlo.register(pts, np.zeros((3, 2)))
    with pytest.raises(ValueError, match=r"prior: expected a 4x4"):
        houghlo.register(pts, pts, prior=np.eye(3))
    with pytest.raises(ValueError, match=r"prior: not a rigid transform"):
        houghlo.register(pts, pts, prior=2 * np.eye(4))


def test_register_failure_is_reported_not_raised():
    pts = np.random.default_rng(1).uniform(-1, 1, (20, 4)).astype(np.float32)
    prior = np.eye(4)
    prior[0, 3] = 0.5
    r = houghlo.register(pts, pts, prior=prior)
    assert not r.success and not r
    assert r.failure == "too few points after preprocessing"
    assert np.array_equal(r.transform, prior)  # a failed pair reports the prior


def test_eval_errors():
    with pytest.raises(ValueError, match="gt: expected an"):
        houghlo.eval_kitti(np.eye(4), np.eye(4)[None])
    with pytest.raises(ValueError):
        houghlo.eval_kitti(np.tile(np.eye(4), (3, 1, 1)), np.tile(np.eye(4), (2, 1, 1)))
    with pytest.raises(OSError):
        houghlo.eval_kitti("/nonexistent/gt.txt", "/nonexistent/est.txt")


def test_readers(kitti_mini, tmp_path):
    f = kitti_mini / "sequences" / "00" / "velodyne" / "000000.bin"
    pts = houghlo.read_kitti_bin(f)
    raw = np.fromfile(f, dtype="<f4").reshape(-1, 4)
    assert np.array_equal(pts, raw[np.isfinite(raw[:, :3]).all(axis=1)])
    pcd = tmp_path / "a.pcd"
    body = "\n".join(f"{x} {y} {z} {i}" for x, y, z, i in pts[:100])
    pcd.write_text(
        "VERSION .7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
        f"WIDTH 100\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 100\nDATA ascii\n{body}\n"
    )
    back = houghlo.read_pcd(pcd)
    assert back.shape == (100, 4) and np.array_equal(back[:, :3], pts[:100, :3])
    with pytest.raises(OSError):
        houghlo.read_kitti_bin(tmp_path / "missing.bin")
    (tmp_path / "short.bin").write_bytes(b"\0" * 10)
    with pytest.raises(ValueError, match="not a multiple of 16"):
        houghlo.read_kitti_bin(tmp_path / "short.bin")
    seq = houghlo.KittiSequence(kitti_mini, "00")
    assert len(seq) == 3 and np.array_equal(seq[-1], seq[2])
    assert seq.gt.shape == (3, 4, 4) and np.allclose(seq.gt[0], np.eye(4))
    times = np.loadtxt(kitti_mini / "sequences" / "00" / "times.txt")
    assert [seq.stamp(i) for i in range(3)] == pytest.approx(times, abs=1e-9)
    with pytest.raises(IndexError):
        seq[3]
    with pytest.raises((ValueError, OSError)):
        houghlo.KittiSequence(tmp_path, "00")


def test_panic_becomes_runtime_error():
    with pytest.raises(RuntimeError, match="internal error.*a deliberate panic"):
        houghlo._houghlo._panic_for_test()
    assert houghlo.Config().threads == 2  # the interpreter and the module carry on


# --- threads and the GIL ------------------------------------------------------------------


def test_two_odometries_in_two_threads(kitti_mini):
    data = sweeps(kitti_mini)
    alone = houghlo.Odometry({"threads": 1})
    for p, s in data:
        alone.push(p, stamp=s)
    results, errors = {}, []

    def work(name):
        try:
            odo = houghlo.Odometry({"threads": 1})
            for _ in range(2):
                odo.reset()
                for p, s in data:
                    odo.push(p, stamp=s)
            results[name] = odo.poses
        except Exception as e:  # reported below, a thread's exception is not raised
            errors.append(e)

    threads = [threading.Thread(target=work, args=(n,)) for n in "ab"]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert np.array_equal(results["a"], alone.poses)
    assert np.array_equal(results["b"], alone.poses)


def test_push_releases_the_gil(kitti_mini):
    """While `push` runs, another Python thread runs: its ticks fill the push's time."""
    p, s = sweeps(kitti_mini, 1)[0]
    odo = houghlo.Odometry({"threads": 1})
    ticks, stop = [], threading.Event()

    def ticker():
        while not stop.is_set():
            ticks.append(time.perf_counter())
            time.sleep(0.0005)

    t = threading.Thread(target=ticker)
    t.start()
    try:
        time.sleep(0.01)
        t0 = time.perf_counter()
        est = odo.push(p, stamp=s)  # the first sweep: features and map, tens of ms
        t1 = time.perf_counter()
    finally:
        stop.set()
        t.join()
    window_ms = (t1 - t0) * 1e3
    assert est.latency_ms > 10 and window_ms >= est.latency_ms
    # Held GIL: ticks only outside the core's time (before and after, a few ms at most).
    # Released: a tick in most milliseconds of it.
    busy_ms = {int((x - t0) * 1e3) for x in ticks if t0 <= x <= t1}
    assert len(busy_ms) > 0.3 * est.latency_ms, (len(busy_ms), est.latency_ms)


def test_one_odometry_from_two_threads_raises_instead_of_interleaving(kitti_mini):
    data = sweeps(kitti_mini)
    odo = houghlo.Odometry({"threads": 1})
    busy = threading.Event()

    def work():
        busy.set()
        for _ in range(3):
            for p, s in data:
                odo.push(p, stamp=s)
            odo.reset()

    t = threading.Thread(target=work)
    t.start()
    busy.wait()
    refused = 0
    try:
        while t.is_alive():
            try:
                odo.push(data[0][0])
            except RuntimeError as e:
                assert "borrow" in str(e).lower()
                refused += 1
            time.sleep(0.005)
    finally:
        t.join()
    assert refused > 0
