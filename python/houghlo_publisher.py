#!/usr/bin/env python3
"""A LiDAR process in Python: sends sweeps to `houghlo track` over iceoryx2 shared memory.

This is the Python counterpart of `houghlo publish` and the template for a driver written
in Python (a C++ driver does the same with iceoryx2's C++ API): it opens the services of a
houghlo prefix with the wire types and settings the tracker expects (docs/WIRE.md), writes
each sweep straight into a loaned shared-memory sample, notifies the tracker and reads the
pose it answers.

    python3 python/houghlo_publisher.py SEQUENCE_DIR [--prefix houghlo/v3] [--rate 10]

SEQUENCE_DIR is a KITTI sequence (`velodyne/*.bin`, optional `times.txt`) or a directory
of `.bin` files. Each pose is printed on stdout as one line:
`seq S status NAME points N t X Y Z` (the sensor position in the first sweep's frame);
progress and the summary go to stderr.

Use it as a library from a driver:

    pub = HoughloPublisher(Settings.load(config_path), prefix)
    pub.wait_for_tracker()
    seq = pub.send(points, stamp_ns)      # points: float32 array (n, 4): x, y, z, reflectance
    pose = pub.wait_for_pose(seq, 2.0)    # a PoseV3, or None on timeout
"""

import argparse
import ctypes
import math
import os
import sys
import time

import iceoryx2 as iox2
import numpy as np

# --- Wire types (docs/WIRE.md). iceoryx2 matches a service on type name, size and
# alignment, so each ctypes type returns the Rust type's name from `type_name()`.


class RawPoint(ctypes.Structure):
    """One element of the sweep payload: Rust `[f32; 4]`."""

    _fields_ = [("x", ctypes.c_float), ("y", ctypes.c_float), ("z", ctypes.c_float),
                ("reflectance", ctypes.c_float)]

    @staticmethod
    def type_name() -> str:
        return "[f32; 4]"


class SweepHeaderV2(ctypes.Structure):
    """User header of a sweep sample: Rust `houghlo::ipc::messages::SweepHeader`."""

    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("stamp_ns", ctypes.c_uint64),
        ("sent_ns", ctypes.c_uint64),
        ("point_count", ctypes.c_uint32),
        ("sensor_id", ctypes.c_uint32),
        ("flags", ctypes.c_uint32),
        ("time_count", ctypes.c_uint32),
        ("times_at", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name() -> str:
        return "houghlo::SweepHeaderV2"


class PoseV3(ctypes.Structure):
    """One pose per sweep: Rust `houghlo::ipc::messages::PoseMsg`."""

    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("stamp_ns", ctypes.c_uint64),
        ("segment", ctypes.c_uint64),
        ("sweep_sent_ns", ctypes.c_uint64),
        ("pose_sent_ns", ctypes.c_uint64),
        ("skipped_total", ctypes.c_uint64),
        ("rejected_total", ctypes.c_uint64),
        ("transform", ctypes.c_double * 16),
        ("odometry_ms", ctypes.c_float),
        ("peak_votes", ctypes.c_uint32),
        ("peak_ratio", ctypes.c_float),
        ("inliers", ctypes.c_uint32),
        ("icp_residual", ctypes.c_float),
        ("dropped_votes", ctypes.c_uint32),
        ("points", ctypes.c_uint32),
        ("cleaned_points", ctypes.c_uint32),
        ("skipped_before", ctypes.c_uint32),
        ("status", ctypes.c_uint8),
        ("reject", ctypes.c_uint8),
        ("flags", ctypes.c_uint8),
        ("deskew", ctypes.c_uint8),
        ("weak_axis", ctypes.c_float * 3),
        ("weak_source", ctypes.c_uint8),
        ("reserved", ctypes.c_uint8 * 3),
    ]

    @staticmethod
    def type_name() -> str:
        return "houghlo::PoseV3"


# `SweepHeaderV2.flags` bits.
SWEEP_TRUNCATED = 1
SWEEP_CLEANED = 1 << 1
SWEEP_DISCONTINUITY = 1 << 2
SWEEP_UNREADABLE = 1 << 3

STATUS_NAMES = {0: "ok", 1: "recovered", 2: "degenerate", 3: "fallback", 255: "rejected"}

WIRE_TYPES = (RawPoint, SweepHeaderV2, PoseV3)


def time_block_len(times: int) -> int:
    """Payload elements a block of `times` per-point times takes (4 per element)."""
    return (times + 3) // 4


class Settings:
    """The settings every process on a prefix must share: `capacity.max_points` and the
    `[ipc]` table of a houghlo config file (defaults = houghlo's built-in ones). They are the
    services' iceoryx2 attributes, so a process with other values is refused at open."""

    DEFAULTS = {
        "prefix": "houghlo/v3",
        "subscriber_buffer": 1,
        "max_subscribers": 2,
        "max_publishers": 2,
        "publisher_loans": 2,
        "pose_buffer": 64,
        "max_pose_subscribers": 8,
        "pose_output": "stream",
    }

    def __init__(self, max_points=200_000, **ipc):
        unknown = set(ipc) - set(self.DEFAULTS)
        if unknown:
            raise ValueError(f"unknown [ipc] keys: {sorted(unknown)}")
        self.max_points = max_points
        self.ipc = {**self.DEFAULTS, **ipc}

    @classmethod
    def load(cls, path=None):
        """Reads `[capacity] max_points` and `[ipc]` of a houghlo TOML config (Python 3.11+
        `tomllib`); no path: the defaults."""
        if path is None:
            return cls()
        import tomllib  # noqa: PLC0415 (only needed with a config file)

        with open(path, "rb") as f:
            doc = tomllib.load(f)
        max_points = doc.get("capacity", {}).get("max_points", 200_000)
        ipc = doc.get("ipc", {})
        return cls(max_points, **ipc)

    def sweep_attributes(self):
        q = self.ipc
        return [
            ("capacity.max_points", self.max_points),
            ("ipc.subscriber_buffer", q["subscriber_buffer"]),
            ("ipc.max_subscribers", q["max_subscribers"]),
            ("ipc.max_publishers", q["max_publishers"]),
            ("ipc.pose_output", q["pose_output"]),
        ]

    def pose_attributes(self):
        q = self.ipc
        return [
            ("capacity.max_points", self.max_points),
            ("ipc.pose_buffer", q["pose_buffer"]),
            ("ipc.max_pose_subscribers", q["max_pose_subscribers"]),
            ("ipc.max_publishers", q["max_publishers"]),
            ("ipc.pose_output", q["pose_output"]),
        ]


def verifier(attributes):
    v = iox2.AttributeVerifier.new()
    for key, value in attributes:
        v = v.require(iox2.AttributeKey.new(key), iox2.AttributeValue.new(str(value)))
    return v


def differing_setting(name, attributes):
    """The first of `attributes` whose value differs from the one the existing service
    `name` was created with, as a sentence; None when there is none or no service."""
    details = iox2.Service.details(iox2.ServiceName.new(name), iox2.config.default(),
                                   iox2.MessagingPattern.PublishSubscribe, iox2.ServiceType.Ipc)
    if details is None:
        return None
    theirs = details.attributes()
    for key, ours in attributes:
        values = theirs.key_values(iox2.AttributeKey.new(key))
        if not values:
            return f"`{name}` was created without {key} (an older houghlo?)"
        if values[0].to_string() != str(ours):
            return (f"{key} is {ours} here but {values[0].to_string()} in the process that "
                    f"created `{name}`")
    return None


def wall_ns() -> int:
    return time.time_ns()


class HoughloPublisher:
    """The LiDAR side of a houghlo prefix: a sweep publisher, its wake-up notifier and a
    pose subscriber (see `houghlo publish`, src/ipc/lidar.rs)."""

    def __init__(self, settings: Settings, prefix: str = None, sensor_id: int = 0):
        if settings.ipc["pose_output"] == "latest":
            raise ValueError(
                "ipc.pose_output = \"latest\" publishes poses on a blackboard only; this "
                "publisher reads the pose stream (use \"stream\" or \"both\")")
        self.settings = settings
        self.prefix = prefix or settings.ipc["prefix"]
        self.sensor_id = sensor_id
        self.max_points = settings.max_points
        q = settings.ipc
        # houghlo's processes use iceoryx2's built-in config (no global config file).
        self.node = (iox2.NodeBuilder.new()
                     .config(iox2.config.default())
                     .name(iox2.NodeName.new("houghlo-python-publisher"))
                     .create(iox2.ServiceType.Ipc))
        self.sweep_service_name = f"{self.prefix}/sweeps"
        # The QoS below equals the tracker's (src/ipc/channel.rs): whichever process comes
        # first creates the service, the other opens it.
        self.sweeps = self._open(
            self.sweep_service_name,
            self.node.service_builder(iox2.ServiceName.new(self.sweep_service_name))
            .publish_subscribe(iox2.Slice[RawPoint])
            .user_header(SweepHeaderV2)
            .enable_safe_overflow(True)
            .subscriber_max_buffer_size(q["subscriber_buffer"])
            .subscriber_max_borrowed_samples(1)
            .history_size(0)
            .max_subscribers(q["max_subscribers"])
            .max_publishers(q["max_publishers"]),
            settings.sweep_attributes())
        self.poses = self._open(
            f"{self.prefix}/poses",
            self.node.service_builder(iox2.ServiceName.new(f"{self.prefix}/poses"))
            .publish_subscribe(PoseV3)
            .enable_safe_overflow(True)
            .subscriber_max_buffer_size(q["pose_buffer"])
            .subscriber_max_borrowed_samples(2)
            .history_size(0)
            .max_subscribers(q["max_pose_subscribers"])
            .max_publishers(q["max_publishers"]),
            settings.pose_attributes())
        self.sweep_event = sweep_event = self._event(f"{self.prefix}/sweeps/event")
        pose_event = self._event(f"{self.prefix}/poses/event")

        # Room for the largest sweep and its per-point times, preallocated (no growth).
        self.publisher = (self.sweeps.publisher_builder()
                          .initial_max_slice_len(self.max_points + time_block_len(self.max_points))
                          .allocation_strategy(iox2.AllocationStrategy.Static)
                          .max_loaned_samples(q["publisher_loans"])
                          .backpressure_strategy(iox2.BackpressureStrategy.DiscardData)
                          .create())
        self.notifier = sweep_event.notifier_builder().create()
        self.pose_subscriber = self.poses.subscriber_builder().buffer_size(q["pose_buffer"]).create()
        self.pose_listener = pose_event.listener_builder().create()
        self.seq = 0
        self.start_wall = wall_ns()
        self.last_pose_seq = None

    def _open(self, name, builder, attributes):
        try:
            return builder.open_or_create_with_attributes(verifier(attributes))
        except iox2.PublishSubscribeOpenOrCreateError as e:
            which = differing_setting(name, attributes) or (
                f"{e}: the wire types or a queue setting differ from the service's (another "
                f"houghlo wire version?)")
            raise RuntimeError(
                f"prefix `{self.prefix}`: {which}: every process on a prefix must use the "
                f"same [ipc] settings and capacity.max_points (or use another --prefix)") from e

    def _event(self, name):
        return self.node.service_builder(iox2.ServiceName.new(name)).event().open_or_create()

    def trackers(self) -> int:
        """Sweep subscribers connected (the tracker, taps)."""
        return self.sweeps.dynamic_config.number_of_subscribers

    def wait_for_tracker(self, poll_s: float = 0.01):
        """Blocks until a tracker is connected: a sweep subscriber and a listener on the
        sweep event (the tracker creates the listener after the subscriber and reads only
        when notified: a sweep sent in between would wait in the queue unnoticed until the
        next one replaced it). Raises `iox2.NodeWaitFailure` on SIGINT/SIGTERM."""
        while self.trackers() == 0 or self.sweep_event.dynamic_config.number_of_listeners == 0:
            self.node.wait(iox2.Duration.from_secs_f64(poll_s))

    def loan(self, points: int):
        """A sample with room for `points` points and their times, and a numpy view
        (float32, shape (room, 4)) of its payload in shared memory."""
        room = points + time_block_len(points)
        sample = self.publisher.loan_slice_uninit(room)
        # The payload is a chunk of the mapped shared-memory segment; numpy views it in place.
        buf = (ctypes.c_float * (4 * room)).from_address(sample.payload_ptr)
        return sample, np.frombuffer(buf, dtype=np.float32).reshape(room, 4)

    def send_loaned(self, sample, points: int, stamp_ns: int, flags: int = 0,
                    times_at: int = None) -> int:
        """Fills the header of a loaned sample whose first `points` elements hold the
        sweep (and, when `times_at` is given, `points` times from element `times_at`),
        sends it and wakes the tracker. Returns the sweep's seq."""
        h = sample.user_header().contents
        h.seq = self.seq
        h.stamp_ns = stamp_ns
        h.point_count = points
        h.sensor_id = self.sensor_id
        h.flags = flags
        h.time_count = points if times_at is not None else 0
        h.times_at = times_at if times_at is not None else 0
        h.reserved = 0
        sample = sample.assume_init()
        sample.user_header().contents.sent_ns = wall_ns()
        sample.send()
        self.notifier.notify()
        self.seq += 1
        return self.seq - 1

    def send(self, points: np.ndarray, stamp_ns: int, times: np.ndarray = None,
             flags: int = 0) -> int:
        """Copies a sweep (float32 (n, 4), and optionally n per-point times in seconds from
        `stamp_ns`) into a sample and sends it; more than `capacity.max_points` points are
        truncated (flagged). A driver that can write into shared memory directly uses
        `loan` + `send_loaned` instead (as `publish_kitti` does)."""
        n = min(len(points), self.max_points)
        if len(points) > n:
            flags |= SWEEP_TRUNCATED
        sample, view = self.loan(n)
        view[:n] = points[:n]
        times_at = None
        if times is not None:
            if len(times) != len(points):
                raise ValueError(f"{len(times)} per-point times for {len(points)} points")
            times_at = n
            view[n:].reshape(-1)[:n] = times[:n]
        return self.send_loaned(sample, n, stamp_ns, flags, times_at)

    def poll_poses(self):
        """The poses received so far for sweeps of this run, in order (copies: each sample
        is released at once, the service lends only two at a time)."""
        poses = []
        while True:
            sample = self.pose_subscriber.receive()
            if sample is None:
                return poses
            pose = PoseV3()
            ctypes.memmove(ctypes.addressof(pose), sample.payload_ptr, ctypes.sizeof(PoseV3))
            sample.delete()
            if pose.sweep_sent_ns >= self.start_wall:
                self.last_pose_seq = pose.seq
                poses.append(pose)

    def wait_for_pose(self, seq: int, timeout_s: float, on_pose=None):
        """Waits on pose events until the pose of sweep `seq` arrived (returned) or
        `timeout_s` passed (None); every pose received meanwhile goes to `on_pose`."""
        deadline = time.monotonic() + timeout_s
        while True:
            for pose in self.poll_poses():
                if on_pose is not None:
                    on_pose(pose)
                if pose.seq == seq:
                    return pose
            now = time.monotonic()
            if now >= deadline or self.trackers() == 0:
                return None
            # Wake at the latest every 100 ms to notice a vanished tracker and signals.
            self.pose_listener.timed_wait(iox2.Duration.from_secs_f64(min(deadline - now, 0.1)))
            self.node.wait(iox2.Duration.from_nanos(0))


# --- KITTI sequences.


def kitti_frames(directory: str):
    """The `.bin` files of a KITTI sequence (`velodyne/`) or of a directory, by name, and
    their stamps (ns) from the sequence's `times.txt` (10 Hz without one), as houghlo's
    KITTI source reads them."""
    vel = os.path.join(directory, "velodyne")
    scans_dir = vel if os.path.isdir(vel) else directory
    scans = sorted(os.path.join(scans_dir, f) for f in os.listdir(scans_dir) if f.endswith(".bin"))
    if not scans:
        raise ValueError(f"{scans_dir}: no .bin files")
    times_path = os.path.join(directory, "times.txt")
    times = []
    if os.path.isfile(times_path):
        with open(times_path) as f:
            for lineno, line in enumerate(f, 1):
                if line.strip():
                    try:
                        times.append(float(line))
                    except ValueError:
                        raise ValueError(f"{times_path}:{lineno}: `{line.strip()}` is not a number")
    stamps = [round((times[i] if i < len(times) else i * 0.1) * 1e9) for i in range(len(scans))]
    return scans, stamps


def bin_points(path: str) -> int:
    """Points in a KITTI `.bin` (16-byte records), from its size."""
    size = os.path.getsize(path)
    if size % 16:
        raise ValueError(f"{path}: {size} bytes is not a whole number of 16-byte points")
    return size // 16


def read_bin_into(path: str, view: np.ndarray) -> int:
    """Reads the first `len(view)` points of a KITTI `.bin` (little-endian float32 x, y, z,
    reflectance records) into `view` (float32 (n, 4)) and drops non-finite ones as houghlo
    does. Returns the points kept (at the front of `view`)."""
    with open(path, "rb") as f:
        got = f.readinto(memoryview(view).cast("B"))
    if got != view.nbytes:
        raise ValueError(f"{path}: read {got} of {view.nbytes} bytes (truncated?)")
    if sys.byteorder == "big":
        view.byteswap(inplace=True)
    finite = np.isfinite(view[:, :3]).all(axis=1)
    kept = int(finite.sum())
    if kept < len(view):
        view[:kept] = view[finite]
    return kept


def publish_kitti(pub: HoughloPublisher, directory: str, rate_hz: float, pose_timeout_s: float,
                  count: int = None, on_pose=None) -> dict:
    """Sends the sweeps of `directory`, each read straight into its sample. Rate 0: the
    next sweep goes as soon as the previous one's pose is back (nothing is skipped);
    otherwise one sweep every 1/rate s. Returns counts."""
    scans, stamps = kitti_frames(directory)
    if count is not None:
        scans, stamps = scans[:count], stamps[:count]
    report = {"sent": 0, "poses": 0, "unreadable": 0, "truncated": 0, "cleaned": 0,
              "pose_timeouts": 0, "skipped_by_tracker": 0, "rejected_by_tracker": 0}

    def got(pose):
        report["poses"] += 1
        report["skipped_by_tracker"] = max(report["skipped_by_tracker"], pose.skipped_total)
        report["rejected_by_tracker"] = max(report["rejected_by_tracker"], pose.rejected_total)
        if on_pose is not None:
            on_pose(pose)

    period = 1.0 / rate_hz if rate_hz > 0 else None
    next_send = time.monotonic()
    for path, stamp in zip(scans, stamps):
        flags = 0
        try:
            n = bin_points(path)
            take = min(n, pub.max_points)
            sample, view = pub.loan(take)
            kept = read_bin_into(path, view[:take])
        except (OSError, ValueError) as e:
            # Sent empty and flagged, as `houghlo publish` does: the tracker answers it
            # `rejected`, so pose `seq` stays sweep `seq`.
            print(f"sweep seq {pub.seq}: {e}; sent empty (rejected by the tracker)",
                  file=sys.stderr)
            report["unreadable"] += 1
            sample, _ = pub.loan(0)
            n, take, kept, flags = 0, 0, 0, SWEEP_UNREADABLE
        if n > take:
            flags |= SWEEP_TRUNCATED
            report["truncated"] += 1
        if kept < take:
            flags |= SWEEP_CLEANED
            report["cleaned"] += 1
        if period is not None:
            delay = next_send - time.monotonic()
            while delay > 0:
                for pose in pub.poll_poses():
                    got(pose)
                pub.node.wait(iox2.Duration.from_secs_f64(min(delay, 0.01)))
                delay = next_send - time.monotonic()
            next_send = max(next_send + period, time.monotonic())
        seq = pub.send_loaned(sample, kept, stamp, flags)
        report["sent"] += 1
        # The queue is read before asking for trackers: a tracker that exits right after
        # its last pose (`track --count`) leaves that pose waiting there.
        if period is None:
            if pub.wait_for_pose(seq, pose_timeout_s, got) is None and pub.trackers() > 0:
                report["pose_timeouts"] += 1
                print(f"no pose for sweep seq {seq} in time, sending the next anyway",
                      file=sys.stderr)
    if report["unreadable"] == len(scans):
        raise ValueError(f"{directory}: no sweep could be read")
    # The last sweeps' poses (rate > 0 does not wait per sweep).
    if pub.seq > 0 and pub.last_pose_seq != pub.seq - 1:
        if pub.wait_for_pose(pub.seq - 1, pose_timeout_s, got) is None and pub.trackers() > 0:
            report["pose_timeouts"] += 1
    return report


def print_layout():
    """Each wire type's fields as `TYPE FIELD OFFSET SIZE`, then `TYPE size SIZE align
    ALIGN` (compared with docs/WIRE.md by houghlo's tests)."""
    for t in WIRE_TYPES:
        for name, _ in t._fields_:
            f = getattr(t, name)
            print(f"{t.type_name()} {name} {f.offset} {f.size}")
        print(f"{t.type_name()} size {ctypes.sizeof(t)} align {ctypes.alignment(t)}")


def pose_line(p: PoseV3) -> str:
    t = p.transform
    status = STATUS_NAMES.get(p.status, "unknown")
    return (f"seq {p.seq} status {status} points {p.points} "
            f"t {t[3]!r} {t[7]!r} {t[11]!r}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dir", nargs="?", help="KITTI sequence directory or directory of .bin files")
    ap.add_argument("--prefix", help="service prefix (default: the config's ipc.prefix)")
    ap.add_argument("--config", help="houghlo config file: [ipc] and capacity.max_points")
    ap.add_argument("--rate", type=float, default=10.0,
                    help="sweeps per second; 0 = as fast as the tracker answers (default 10)")
    ap.add_argument("--count", type=int, help="send at most this many sweeps")
    ap.add_argument("--pose-timeout", type=float, default=2.0,
                    help="longest wait for a sweep's pose at rate 0 (s)")
    ap.add_argument("--no-wait", action="store_true", help="do not wait for a tracker")
    ap.add_argument("--print-layout", action="store_true",
                    help="print the wire types' field offsets and sizes and exit")
    a = ap.parse_args(argv)
    if a.print_layout:
        print_layout()
        return 0
    if a.dir is None:
        ap.error("the sequence directory is required")
    try:
        pub = HoughloPublisher(Settings.load(a.config), a.prefix)
        if not a.no_wait:
            if pub.trackers() == 0:
                print(f"waiting for a subscriber on `{pub.sweep_service_name}`",
                      file=sys.stderr)
            pub.wait_for_tracker()
        print("ready: publishing", file=sys.stderr)
        r = publish_kitti(pub, a.dir, a.rate, a.pose_timeout, a.count,
                          on_pose=lambda p: print(pose_line(p), flush=True))
    except (OSError, ValueError, RuntimeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    except (KeyboardInterrupt, iox2.NodeWaitFailure):
        print("interrupted", file=sys.stderr)
        return 130
    print(f"sent {r['sent']} sweeps, {r['poses']} poses back, tracker skipped "
          f"{r['skipped_by_tracker']}, rejected {r['rejected_by_tracker']}, unreadable "
          f"{r['unreadable']}, pose timeouts {r['pose_timeouts']}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
