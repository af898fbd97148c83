//! `houghlo publish` / `track` / `poses` as separate OS processes over iceoryx2. Each test
//! uses its own service prefix (pid + test name), so tests run in parallel in isolation;
//! every child is killed when its handle drops (a failed assertion leaves no process).
// Runs the `houghlo` binary (iceoryx2 processes).
#![cfg(feature = "cli")]

#[macro_use]
mod common;

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use houghlo::deskew::Deskewed;
use houghlo::ipc::messages::{
    STATUS_REJECTED, SweepHeader, time_block_len, times_mut, validate_sweep,
};
use houghlo::ipc::{Endpoints, PoseMsg, Reject};
use houghlo::sim::SimSpec;
use houghlo::source::{SimSource, SweepSource};
use houghlo::{Config, RawPoint, kitti};

const TIMEOUT: Duration = Duration::from_secs(120);

fn prefix(test: &str) -> String {
    format!("houghlo-test/{}/{test}", std::process::id())
}

/// A child process whose stdout and stderr lines are collected by reader threads.
struct Proc {
    name: String,
    child: Child,
    out: Arc<Mutex<Vec<String>>>,
    err: Arc<Mutex<Vec<String>>>,
    status: Option<ExitStatus>,
    /// [`Proc::terminate`] was called: an exit by SIGTERM is the clean stop.
    terminated: bool,
}

impl Proc {
    fn spawn(name: &str, args: &[&str]) -> Proc {
        Proc::spawn_program(name, &common::houghlo_bin(), args)
    }

    /// `houghlo track --prefix prefix --out out`, then `extra` (count, calib, config, ...).
    fn track(prefix: &str, out: &Path, extra: &[&str]) -> Proc {
        let mut args = vec!["track", "--prefix", prefix, "--out", out.to_str().unwrap()];
        args.extend_from_slice(extra);
        Proc::spawn("track", &args)
    }

    /// Any program (the Python publisher), collected as `houghlo` commands are.
    fn spawn_program(name: &str, program: &Path, args: &[&str]) -> Proc {
        let mut child = Command::new(program)
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("spawn {name}: {e}"));
        let collect = |r: Box<dyn std::io::Read + Send>| {
            let lines = Arc::new(Mutex::new(Vec::new()));
            let l2 = lines.clone();
            std::thread::spawn(move || {
                for line in BufReader::new(r).lines().map_while(Result::ok) {
                    l2.lock().unwrap().push(line);
                }
            });
            lines
        };
        let out = collect(Box::new(child.stdout.take().unwrap()));
        let err = collect(Box::new(child.stderr.take().unwrap()));
        Proc {
            name: name.to_string(),
            child,
            out,
            err,
            status: None,
            terminated: false,
        }
    }

    fn stdout(&self) -> Vec<String> {
        self.out.lock().unwrap().clone()
    }

    fn stderr(&self) -> String {
        self.err.lock().unwrap().join("\n")
    }

    /// Waits until `pred` holds for (stdout lines, stderr text); panics with the logs on
    /// timeout or when the process exits first.
    fn wait_for(&mut self, what: &str, timeout: Duration, pred: impl Fn(&[String], &str) -> bool) {
        let t0 = Instant::now();
        loop {
            if pred(&self.stdout(), &self.stderr()) {
                return;
            }
            if self.status.is_none()
                && let Some(s) = self.child.try_wait().unwrap()
            {
                self.status = Some(s);
                std::thread::sleep(Duration::from_millis(100)); // let readers drain
                if pred(&self.stdout(), &self.stderr()) {
                    return;
                }
            }
            assert!(
                self.status.is_none() && t0.elapsed() < timeout,
                "{}: no `{what}` ({:?}); stdout:\n{}\nstderr:\n{}",
                self.name,
                self.status,
                self.stdout().join("\n"),
                self.stderr()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    fn wait_ready(&mut self) {
        self.wait_for("ready", TIMEOUT, |_, e| e.contains("ready"));
    }

    fn wait_exit(&mut self, timeout: Duration) -> ExitStatus {
        let t0 = Instant::now();
        while self.status.is_none() {
            if let Some(s) = self.child.try_wait().unwrap() {
                self.status = Some(s);
                break;
            }
            assert!(
                t0.elapsed() < timeout,
                "{} did not exit; stdout:\n{}\nstderr:\n{}",
                self.name,
                self.stdout().join("\n"),
                self.stderr()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        std::thread::sleep(Duration::from_millis(100));
        self.status.unwrap()
    }

    fn assert_success(&mut self) {
        use std::os::unix::process::ExitStatusExt;
        let s = self.wait_exit(TIMEOUT);
        // After SIGTERM a command finishes its outputs and then ends by that signal.
        let stopped = self.terminated && s.signal() == Some(15);
        assert!(
            s.success() || stopped,
            "{} failed ({s}); stdout:\n{}\nstderr:\n{}",
            self.name,
            self.stdout().join("\n"),
            self.stderr()
        );
    }

    /// SIGTERM: a graceful stop (the tracker writes its output, then ends by the signal).
    fn terminate(&mut self) {
        self.terminated = true;
        let _ = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status();
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if self.status.is_none() && self.child.try_wait().ok().flatten().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Writes a KITTI-layout sequence `00` with `n` sweeps, calib and times.
fn write_sequence(root: &Path, n: usize) {
    let seq = root.join("sequences/00");
    std::fs::create_dir_all(seq.join("velodyne")).unwrap();
    for k in 0..n {
        kitti::write_bin(
            &seq.join(format!("velodyne/{k:06}.bin")),
            &common::street_sweep(k),
        )
        .unwrap();
    }
    kitti::write_calib(&seq.join("calib.txt"), &kitti::default_tr()).unwrap();
    let times: Vec<f64> = (0..n).map(|k| k as f64 * 0.1).collect();
    kitti::write_times(&seq.join("times.txt"), &times).unwrap();
}

fn dataset(n: usize) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("kitti");
    write_sequence(&root, n);
    (dir, root)
}

fn track_counts(out: &Path) -> serde_json::Value {
    let p = out.join("track.json");
    let text = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    serde_json::from_str(&text).unwrap()
}

fn field(line: &str, key: &str) -> String {
    let mut it = line.split_whitespace();
    while let Some(k) = it.next() {
        if k == key {
            return it.next().unwrap_or_default().to_string();
        }
    }
    panic!("no `{key}` in `{line}`")
}

/// The poses file `houghlo replay` (with `extra` arguments) writes for sequence 00 of the
/// dataset at `root`, its output under `dir`: the reference a tracked trajectory must
/// equal.
fn replay_poses(dir: &Path, root: &str, extra: &[&str]) -> String {
    let rout = dir.join("replay");
    let out = rout.to_str().unwrap();
    let mut args = vec!["replay", "--kitti", root, "--seq", "00", "--out", out];
    args.extend_from_slice(extra);
    Proc::spawn("replay", &args).assert_success();
    std::fs::read_to_string(rout.join("00.txt")).unwrap()
}

/// `houghlo poses` and `houghlo track --out OUT` for `n` sweeps on prefix `pre`, then
/// `houghlo publish` of `root`'s sequence 00 at `--rate 0`; all three have exited
/// successfully. Returns `poses` and `publish`, whose output the tests read.
fn publish_track(pre: &str, root: &Path, out: &Path, n: usize) -> (Proc, Proc) {
    let ns = n.to_string();
    let mut poses = Proc::spawn("poses", &["poses", "--prefix", pre, "--count", &ns]);
    poses.wait_ready();
    let mut track = Proc::track(pre, out, &["--count", &ns]);
    track.wait_ready();
    let root_s = root.to_str().unwrap();
    let mut publ = Proc::spawn(
        "publish",
        &[
            "publish", "--prefix", pre, "--kitti", root_s, "--seq", "00", "--rate", "0",
        ],
    );
    publ.assert_success();
    track.assert_success();
    poses.assert_success();
    (poses, publ)
}

#[test]
fn every_sweep_yields_one_pose_in_order() {
    let n = 30;
    let (tmp, root) = dataset(n);
    let pre = prefix("in_order");
    let out = tmp.path().join("track");
    // A second listener writes the stream as a KITTI file, a line per pose as it arrives.
    let file = tmp.path().join("listened.txt");
    let ns = n.to_string();
    let mut to_file = Proc::spawn(
        "poses",
        &[
            "poses",
            "--prefix",
            &pre,
            "--count",
            &ns,
            "--out",
            file.to_str().unwrap(),
        ],
    );
    to_file.wait_ready();
    let (poses, publ) = publish_track(&pre, &root, &out, n);
    to_file.assert_success();
    let root_s = root.to_str().unwrap();
    assert_eq!(
        std::fs::read_to_string(&file).unwrap(),
        std::fs::read_to_string(out.join("poses.txt")).unwrap(),
        "the listener's file and the tracker's trajectory"
    );

    let lines = poses.stdout();
    assert_eq!(lines.len(), n, "{lines:?}");
    for (k, l) in lines.iter().enumerate() {
        assert_eq!(field(l, "seq"), k.to_string(), "{l}");
        assert_eq!(field(l, "seg"), "0", "{l}");
        assert_eq!(field(l, "skipped"), "0", "{l}");
        assert_ne!(field(l, "points"), "0", "{l}");
    }
    let summary = publ.stdout().join("\n");
    assert!(summary.contains(&format!("sent {n} sweeps")), "{summary}");
    assert!(
        summary.contains(&format!("{n} poses back, tracker skipped 0")),
        "{summary}"
    );
    let c = track_counts(&out);
    assert_eq!(
        (c["poses"].as_u64(), c["skipped"].as_u64()),
        (Some(n as u64), Some(0))
    );
    assert_eq!(c["rejected"].as_u64(), Some(0));
    // Fixed capacity, end to end: after 5 warm-up sweeps, receive -> push -> release in
    // the tracker process allocated nothing (counting allocator of the `houghlo` binary);
    // the pose publish allocates only iceoryx2 0.10's one box per loaned sample.
    let measured = n as u64 - 5;
    assert_eq!(c["allocs_receive_push"].as_u64(), Some(0), "{c}");
    assert_eq!(c["sweeps_allocating"].as_u64(), Some(0), "{c}");
    assert!(c["allocs_publish"].as_u64().unwrap() <= measured, "{c}");
    let est = kitti::read_poses(&out.join("poses.txt")).unwrap();
    assert_eq!(est.len(), n);

    // The same data through `houghlo replay`: the tracked trajectory is bit-identical.
    let a = std::fs::read_to_string(out.join("poses.txt")).unwrap();
    let b = replay_poses(tmp.path(), root_s, &[]);
    assert_eq!(a, b, "track and replay trajectories differ");
}

/// `track --out D` started again on the same directory (a service restarted after a crash)
/// keeps the earlier run's trajectory and writes its own after it, naming the files it wrote
/// in `track.json`.
#[test]
fn a_restarted_tracker_keeps_the_earlier_trajectory_and_continues_the_numbering() {
    let n = 6;
    let (tmp, root) = dataset(n);
    let pre = prefix("restart_out");
    let out = tmp.path().join("track");
    publish_track(&pre, &root, &out, n);
    let first = std::fs::read_to_string(out.join("poses.txt")).unwrap();
    assert_eq!(first.lines().count(), n);
    publish_track(&pre, &root, &out, n);
    assert_eq!(
        std::fs::read_to_string(out.join("poses.txt")).unwrap(),
        first,
        "the first run's poses are kept"
    );
    let second = std::fs::read_to_string(out.join("poses_seg1.txt")).unwrap();
    assert_eq!(second, first, "the same sweeps tracked again");
    let c = track_counts(&out);
    let files = c["files"].as_array().unwrap();
    assert_eq!(files.len(), 1, "{c}");
    assert!(
        files[0]["path"]
            .as_str()
            .unwrap()
            .ends_with("poses_seg1.txt"),
        "{c}"
    );
    assert_eq!(files[0]["poses"].as_u64(), Some(n as u64));
}

#[test]
fn latest_pose_output_makes_the_whole_path_allocation_free() {
    // `ipc.pose_output = "latest"`: the tracker writes each pose into the blackboard entry
    // in place instead of loaning a publish-subscribe sample (which iceoryx2 0.10 boxes).
    let n = 30;
    let (tmp, root) = dataset(n);
    let cfg = tmp.path().join("latest.toml");
    std::fs::write(&cfg, "[ipc]\npose_output = \"latest\"\n").unwrap();
    let cfg_s = cfg.to_str().unwrap();
    let pre = prefix("latest");
    let out = tmp.path().join("track");
    let ns = n.to_string();
    let mut poses = Proc::spawn("poses", &["poses", "--prefix", &pre, "--config", cfg_s]);
    poses.wait_ready();
    let mut track = Proc::track(&pre, &out, &["--config", cfg_s, "--count", &ns]);
    track.wait_ready();
    let mut publ = Proc::spawn(
        "publish",
        &[
            "publish",
            "--prefix",
            &pre,
            "--config",
            cfg_s,
            "--kitti",
            root.to_str().unwrap(),
            "--seq",
            "00",
            "--rate",
            "0",
        ],
    );
    publ.assert_success();
    track.assert_success();
    // The rate-0 publisher paces on the board: it saw the pose of every sweep it sent.
    let summary = publ.stdout().join("\n");
    assert!(
        summary.contains(&format!("{n} poses back, tracker skipped 0")),
        "{summary}"
    );
    let c = track_counts(&out);
    assert_eq!(c["poses"].as_u64(), Some(n as u64), "{c}");
    assert_eq!(c["allocs_receive_push"].as_u64(), Some(0), "{c}");
    assert_eq!(c["allocs_publish"].as_u64(), Some(0), "{c}");
    assert_eq!(c["sweeps_allocating"].as_u64(), Some(0), "{c}");
    // A board reader sees poses in order and the last one is the tracker's last pose.
    poses.terminate();
    poses.wait_exit(TIMEOUT);
    let lines = poses.stdout();
    let seqs: Vec<u64> = lines
        .iter()
        .map(|l| field(l, "seq").parse().unwrap())
        .collect();
    assert!(seqs.windows(2).all(|w| w[0] < w[1]), "{seqs:?}");
    assert_eq!(seqs.last(), Some(&(n as u64 - 1)), "{seqs:?}");
    // poses.txt is in cam0 (KITTI), the pose lines in the velodyne frame.
    let est = kitti::read_poses(&out.join("poses.txt")).unwrap();
    let last = kitti::cam_to_velo(est.last().unwrap(), &kitti::default_tr());
    let l = lines.last().unwrap();
    for (key, k) in [("x", 0), ("y", 1), ("z", 2)] {
        let v: f64 = field(l, key).parse().unwrap();
        assert!(
            (v - last[(k, 3)]).abs() < 1e-3,
            "{key} {v} vs {}",
            last[(k, 3)]
        );
    }
}

#[test]
fn killed_publisher_is_reported_and_a_restart_begins_a_new_segment() {
    let (tmp, root) = dataset(40);
    let pre = prefix("restart");
    let out = tmp.path().join("track");
    let root_s = root.to_str().unwrap();
    let mut track = Proc::track(&pre, &out, &[]);
    track.wait_ready();
    let mut first = Proc::spawn(
        "publish A",
        &[
            "publish", "--prefix", &pre, "--kitti", root_s, "--seq", "00", "--rate", "20", "--loop",
        ],
    );
    track.wait_for("poses of A", TIMEOUT, |_, e| e.contains("segment 0 starts"));
    std::thread::sleep(Duration::from_millis(300));
    first.child.kill().unwrap(); // SIGKILL: no chance to clean up
    first.wait_exit(TIMEOUT);
    let killed = Instant::now();
    track.wait_for("publisher gone", Duration::from_secs(5), |_, e| {
        e.contains("publisher gone")
    });
    let detect = killed.elapsed();
    assert!(
        detect < Duration::from_millis(2500),
        "dead publisher noticed after {detect:?}"
    );

    let mut second = Proc::spawn(
        "publish B",
        &[
            "publish", "--prefix", &pre, "--kitti", root_s, "--seq", "00", "--rate", "0",
            "--frames", "10",
        ],
    );
    second.assert_success();
    track.terminate();
    track.assert_success();
    let err = track.stderr();
    assert!(
        err.contains("segment 1 starts at sweep seq 0 (new publisher)"),
        "{err}"
    );
    let seg1 = kitti::read_poses(&out.join("poses_seg1.txt")).unwrap();
    assert_eq!(seg1.len(), 10);
    assert!(kitti::read_poses(&out.join("poses.txt")).unwrap().len() >= 3);
    let c = track_counts(&out);
    assert_eq!(c["segments"].as_u64(), Some(2), "{c}");
    assert!(c["publishers_lost"].as_u64() >= Some(1), "{c}");
    let summary = second.stdout().join("\n");
    assert!(
        summary.contains("sent 10 sweeps") && summary.contains("10 poses back"),
        "{summary}"
    );
}

#[test]
fn slow_odometry_skips_sweeps_and_never_blocks_the_publisher() {
    let n = 40;
    let (tmp, root) = dataset(n);
    let pre = prefix("slow");
    let out = tmp.path().join("track");
    let mut track = Proc::track(&pre, &out, &["--delay-ms", "150"]);
    track.wait_ready();
    let t0 = Instant::now();
    let mut publ = Proc::spawn(
        "publish",
        &[
            "publish",
            "--prefix",
            &pre,
            "--kitti",
            root.to_str().unwrap(),
            "--seq",
            "00",
            "--rate",
            "50",
        ],
    );
    publ.assert_success();
    let took = t0.elapsed();
    // 40 sweeps at 50 Hz = 0.8 s; a blocked publisher would need 40 x 150 ms = 6 s.
    assert!(took < Duration::from_secs(4), "publisher took {took:?}");
    let summary = publ.stdout().join("\n");
    let send_ms: f64 = summary
        .split("longest send+notify ")
        .nth(1)
        .and_then(|s| s.split_whitespace().next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("{summary}"));
    assert!(send_ms < 50.0, "a send took {send_ms} ms: {summary}");
    std::thread::sleep(Duration::from_millis(500));
    track.terminate();
    track.assert_success();
    let c = track_counts(&out);
    let (poses, skipped) = (c["poses"].as_u64().unwrap(), c["skipped"].as_u64().unwrap());
    assert!(skipped >= 10, "only {skipped} skipped: {c}");
    assert!(
        poses + skipped <= n as u64 && poses + skipped >= n as u64 - 1,
        "{c}"
    );
    assert!(track.stderr().contains("odometry slower than the sensor"));
}

/// A `houghlo track` process and, in this process, a raw sweep publisher on its prefix
/// that sends crafted samples (malformed headers, bad time blocks) and reads the poses.
struct CraftedRig {
    track: Proc,
    out: PathBuf,
    _tmp: tempfile::TempDir,
    // Declared after the ports: dropped last.
    publisher: houghlo::ipc::channel::SweepPublisher,
    notifier: iceoryx2::port::notifier::Notifier<iceoryx2::prelude::ipc::Service>,
    pose_sub: houghlo::ipc::channel::PoseSubscriber,
    _ep: Endpoints,
}

impl CraftedRig {
    /// `track` on a fresh prefix for `test`, exiting after `count` poses; returns once it
    /// subscribed to the sweeps.
    fn start(test: &str, count: u32) -> CraftedRig {
        let pre = prefix(test);
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("track");
        let count = count.to_string();
        let args = ["track", "--prefix", &pre, "--count", &count, "--out"];
        let mut args: Vec<&str> = args.to_vec();
        args.push(out.to_str().unwrap());
        let mut track = Proc::spawn("track", &args);
        track.wait_ready();
        let mut cfg = Config::default();
        cfg.ipc.prefix = pre;
        let ep = Endpoints::open(&format!("houghlo-test-{test}"), &cfg).unwrap();
        let t0 = Instant::now();
        while ep.sweep_subscribers() == 0 {
            assert!(t0.elapsed() < TIMEOUT, "tracker never subscribed");
            std::thread::sleep(Duration::from_millis(10));
        }
        CraftedRig {
            track,
            out,
            _tmp: tmp,
            publisher: ep.sweep_publisher().unwrap(),
            notifier: ep.sweep_notifier().unwrap(),
            pose_sub: ep.pose_subscriber().unwrap(),
            _ep: ep,
        }
    }

    /// Waits for the next pose and appends it to `received`.
    fn await_pose(&self, received: &mut Vec<PoseMsg>) {
        let t0 = Instant::now();
        let want = received.len() + 1;
        while received.len() < want {
            if let Some(s) = self.pose_sub.receive().unwrap() {
                received.push(*s.payload());
            }
            assert!(t0.elapsed() < TIMEOUT, "no pose from the tracker");
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

#[test]
fn sample_claiming_more_points_than_it_holds_is_rejected_with_reason() {
    let mut rig = CraftedRig::start("malformed", 3);
    let (publisher, notifier) = (&rig.publisher, &rig.notifier);
    let pts = common::street_sweep(0);
    let send = |seq: u64, claimed: u32, dirty: bool| {
        let sample = publisher.loan_slice_uninit(pts.len()).unwrap();
        let mut sample = sample.write_from_fn(|i| {
            let mut p = pts[i];
            if dirty && i % 100 == 0 {
                p[1] = f32::NAN;
            }
            p
        });
        *sample.user_header_mut() = SweepHeader {
            seq,
            stamp_ns: seq * 100_000_000,
            point_count: claimed,
            ..SweepHeader::default()
        };
        sample.send().unwrap();
        notifier.notify().unwrap();
    };
    let mut received = Vec::new();
    let await_pose = |received: &mut Vec<PoseMsg>| rig.await_pose(received);
    send(0, pts.len() as u32 + 1000, false);
    await_pose(&mut received);
    send(1, pts.len() as u32, true);
    await_pose(&mut received);
    send(2, pts.len() as u32, false);
    await_pose(&mut received);
    rig.track.assert_success();

    assert_eq!(received[0].status, STATUS_REJECTED);
    assert_eq!(
        houghlo::ipc::Reject::name(received[0].reject),
        "count_above_len"
    );
    let dirty = pts.len().div_ceil(100) as u32;
    assert_eq!(
        (received[1].cleaned_points, received[1].points),
        (dirty, pts.len() as u32 - dirty)
    );
    assert_ne!(received[2].status, STATUS_REJECTED);
    assert_eq!(received[2].rejected_total, 1);
    let err = rig.track.stderr();
    let want = format!(
        "rejected sweep seq 0: header claims {} points but the sample holds only {}",
        pts.len() + 1000,
        pts.len()
    );
    assert!(err.contains(&want), "{err}");
    assert!(
        err.contains(&format!("dropped {dirty} non-finite")),
        "{err}"
    );
    let c = track_counts(&rig.out);
    assert_eq!(
        (c["rejected"].as_u64(), c["accepted"].as_u64()),
        (Some(1), Some(2)),
        "{c}"
    );
}

#[test]
fn different_prefixes_do_not_see_each_other() {
    let (tmp, root) = dataset(5);
    let (pa, pb) = (prefix("iso_a"), prefix("iso_b"));
    let (oa, ob) = (tmp.path().join("a"), tmp.path().join("b"));
    let mut ta = Proc::spawn(
        "track A",
        &[
            "track",
            "--prefix",
            &pa,
            "--count",
            "5",
            "--out",
            oa.to_str().unwrap(),
        ],
    );
    let mut tb = Proc::spawn(
        "track B",
        &["track", "--prefix", &pb, "--out", ob.to_str().unwrap()],
    );
    ta.wait_ready();
    tb.wait_ready();
    let mut publ = Proc::spawn(
        "publish A",
        &[
            "publish",
            "--prefix",
            &pa,
            "--kitti",
            root.to_str().unwrap(),
            "--seq",
            "00",
            "--rate",
            "0",
        ],
    );
    publ.assert_success();
    ta.assert_success();
    tb.terminate();
    tb.assert_success();
    assert_eq!(track_counts(&oa)["poses"].as_u64(), Some(5));
    assert_eq!(track_counts(&ob)["poses"].as_u64(), Some(0));
    assert!(!tb.stderr().contains("segment"), "{}", tb.stderr());
}

/// `houghlo demo --ipc`: the simulator and the odometry as two processes over iceoryx2;
/// every simulated sweep comes back as a pose and the track follows the ground truth.
#[test]
fn demo_over_ipc_tracks_every_simulated_sweep() {
    let dir = tempfile::tempdir().unwrap();
    common::ok(&common::houghlo(os![
        "demo",
        "--ipc",
        "--frames",
        "12",
        "--out",
        dir.path()
    ]));
    let est = kitti::read_poses(&dir.path().join("ipc/poses.txt")).unwrap();
    let gt = kitti::read_poses(&dir.path().join("ipc/demo_gt.txt")).unwrap();
    assert_eq!(est.len(), 12);
    let m = houghlo::eval::evaluate(&gt, &est).unwrap();
    assert!(m.ate_rmse_m < 0.05, "ATE {} m over 12 sweeps", m.ate_rmse_m);
}

/// Raw simulated sweeps through `lidar::publish` and a `Tracker` in this process (each on
/// its own thread and node): a tap on the sweep service reads back exactly the simulator's
/// points and per-point times, and the poses say the sweeps were deskewed once the
/// odometry knows a velocity.
#[test]
fn published_times_round_trip_exactly_and_poses_report_the_deskew() {
    use houghlo::ipc::lidar::{self, PublishOptions};
    use houghlo::ipc::tracker::{TrackOptions, Tracker};

    let n = 6;
    let mut cfg = Config::default();
    cfg.ipc.prefix = prefix("timed");
    // Every sweep fits in each queue: the tap must not lose one to safe overflow.
    cfg.ipc.subscriber_buffer = 8;
    let spec = SimSpec {
        frames: Some(n),
        ..SimSpec::default()
    }
    .raw(true);

    let tcfg = cfg.clone();
    let tracker = std::thread::spawn(move || {
        let mut t = Tracker::new(&tcfg).unwrap();
        let opts = TrackOptions {
            count: Some(n as u64),
            ..TrackOptions::default()
        };
        t.in_pool(|t| {
            let ep = Endpoints::open("houghlo-test-timed-track", &tcfg)?;
            t.run(&ep, &opts, &mut |_| {}, &mut |_| Ok(()))
        })
        .unwrap();
        t.counts
    });
    let ep = Endpoints::open("houghlo-test-timed-tap", &cfg).unwrap();
    let t0 = Instant::now();
    while ep.sweep_subscribers() == 0 {
        assert!(t0.elapsed() < TIMEOUT, "tracker never subscribed");
        std::thread::sleep(Duration::from_millis(10));
    }
    // The tap joins before the publisher starts, and reads while it runs.
    let tap = ep.sweep_subscriber().unwrap();
    let pose_sub = ep.pose_subscriber().unwrap();
    let (pcfg, pspec) = (cfg.clone(), spec.clone());
    let publisher = std::thread::spawn(move || {
        let ep = Endpoints::open("houghlo-test-timed-publish", &pcfg).unwrap();
        let mut source = SimSource::from_spec(&pspec).unwrap();
        let opts = PublishOptions {
            rate_hz: 0.0,
            ..PublishOptions::default()
        };
        lidar::publish(&ep, &mut source, &opts, &mut |e| eprintln!("publish: {e}")).unwrap()
    });

    // What the simulator made, frame by frame, against what the tap receives.
    let mut want = SimSource::from_spec(&spec).unwrap();
    let mut pts = vec![[0.0f32; 4]; cfg.capacity.max_points];
    let mut times = vec![0.0f32; cfg.capacity.max_points];
    let bits = |t: &[f32]| t.iter().map(|t| t.to_bits()).collect::<Vec<_>>();
    let mut poses: Vec<PoseMsg> = Vec::new();
    let t0 = Instant::now();
    let mut i = 0;
    while i < n || poses.len() < n {
        assert!(t0.elapsed() < TIMEOUT, "{i} sweeps, {} poses", poses.len());
        while let Some(p) = pose_sub.receive().unwrap() {
            poses.push(*p.payload());
        }
        let Some(s) = tap.receive().unwrap() else {
            std::thread::sleep(Duration::from_millis(1));
            continue;
        };
        let h = *s.user_header();
        assert_eq!(h.seq, i as u64, "the tap lost a sweep");
        let layout = validate_sweep(&h, s.payload().len(), cfg.capacity.max_points).unwrap();
        let kept = want.fill(i, &mut pts).unwrap().kept;
        let timed = want.fill_times(i, &mut times).unwrap();
        assert_eq!((timed, h.time_count as usize), (Some(kept), kept));
        assert_eq!(
            layout.points(s.payload()),
            &pts[..kept],
            "points of sweep {i}"
        );
        let got = layout.times(s.payload()).expect("a raw sweep has times");
        assert_eq!(bits(got), bits(&times[..kept]), "times of sweep {i}");
        i += 1;
    }
    let report = publisher.join().unwrap();
    let counts = tracker.join().unwrap();
    assert_eq!(
        (report.sent, report.timed, report.poses),
        (n as u64, n as u64, n as u64)
    );
    assert_eq!((counts.poses, counts.timed), (n as u64, n as u64));

    assert_eq!(poses.len(), n);
    for (i, p) in poses.iter().enumerate() {
        assert_eq!(p.seq, i as u64);
        assert_ne!(p.status, STATUS_REJECTED);
    }
    // The first sweep has no motion to deskew with; from the third on the constant-velocity
    // prior has one (the second pass may refine it with the measured motion).
    assert_eq!(poses[0].deskewed(), Deskewed::No);
    for p in &poses[2..] {
        assert!(
            matches!(p.deskewed(), Deskewed::Prior | Deskewed::Measured),
            "seq {}: deskew {:?}",
            p.seq,
            p.deskewed()
        );
    }
    // And each pose carries what the odometry decided: the same sweeps in process give
    // the same deskew, sweep by sweep.
    let mut odo = houghlo::Odometry::new(&cfg).unwrap();
    let mut buf = vec![[0.0f32; 4]; cfg.capacity.max_points];
    let mut source = SimSource::from_spec(&spec).unwrap();
    let run = houghlo::pipeline::run(&mut odo, &mut source, &mut buf, &mut |_, _, _| Ok(()));
    let local: Vec<Deskewed> = run
        .unwrap()
        .estimates
        .iter()
        .map(|e| e.health.deskew)
        .collect();
    let sent: Vec<Deskewed> = poses.iter().map(|p| p.deskewed()).collect();
    assert_eq!(sent, local);
}

/// Crafted time blocks: outside the sample, over the points, of the wrong count. Each is
/// rejected with its reason, the tracker stays up, and a good timed sweep with non-finite
/// points (and a NaN time) after them is tracked.
#[test]
fn bad_time_blocks_are_rejected_with_their_reason() {
    let mut rig = CraftedRig::start("bad_times", 4);
    let (publisher, notifier) = (&rig.publisher, &rig.notifier);
    let pts = common::street_sweep(0);
    let n = pts.len();
    // Sends the points with times -0.05..0.05 s at element `at` of a sample of `len`
    // elements (as much of the block as fits), claiming `count` times.
    let send = |seq: u64, len: usize, count: u32, at: u32, dirty: bool| {
        let sample = publisher.loan_slice_uninit(len).unwrap();
        let mut sample = sample.write_from_fn(|i| {
            let mut p = pts.get(i).copied().unwrap_or_default();
            if dirty && i < n && i % 100 == 0 {
                p[1] = f32::NAN;
            }
            p
        });
        let payload = sample.payload_mut();
        let at_ = (at as usize).min(payload.len());
        let fit = ((payload.len() - at_) * 4).min(n);
        for (k, t) in times_mut(payload, at_, fit).iter_mut().enumerate() {
            *t = if dirty && k == 1 {
                f32::NAN
            } else {
                k as f32 / n as f32 * 0.1 - 0.05
            };
        }
        *sample.user_header_mut() = SweepHeader {
            seq,
            stamp_ns: seq * 100_000_000,
            point_count: n as u32,
            time_count: count,
            times_at: at,
            ..SweepHeader::default()
        };
        sample.send().unwrap();
        notifier.notify().unwrap();
    };
    let mut received = Vec::new();
    let await_pose = |received: &mut Vec<PoseMsg>| rig.await_pose(received);
    let full = n + time_block_len(n);
    // The block would end 10 elements past the sample.
    send(0, full - 10, n as u32, n as u32, false);
    await_pose(&mut received);
    // The block starts on the last point.
    send(1, full, n as u32, n as u32 - 1, false);
    await_pose(&mut received);
    // One time short.
    send(2, full, n as u32 - 1, n as u32, false);
    await_pose(&mut received);
    send(3, full, n as u32, n as u32, true);
    await_pose(&mut received);
    rig.track.assert_success();

    let reasons: Vec<&str> = received.iter().map(|p| Reject::name(p.reject)).collect();
    assert_eq!(
        reasons,
        [
            "times_outside_sample",
            "times_overlap_points",
            "time_count_mismatch",
            "none"
        ]
    );
    assert!(received[..3].iter().all(|p| p.status == STATUS_REJECTED));
    let dirty = n.div_ceil(100) as u32;
    assert_ne!(received[3].status, STATUS_REJECTED);
    assert_eq!(
        (received[3].cleaned_points, received[3].points),
        (dirty, n as u32 - dirty)
    );
    assert_eq!(received[3].rejected_total, 3);
    let err = rig.track.stderr();
    for want in [
        format!(
            "rejected sweep seq 0: time block of {n} times at element {n} ends beyond the \
             sample of {} elements",
            full - 10
        ),
        format!(
            "rejected sweep seq 1: time block starts at element {}, inside the {n} points",
            n - 1
        ),
        format!(
            "rejected sweep seq 2: header claims {} per-point times for {n} points",
            n - 1
        ),
    ] {
        assert!(err.contains(&want), "no `{want}` in:\n{err}");
    }
    assert!(!err.contains("panicked"), "{err}");
    let c = track_counts(&rig.out);
    assert_eq!(
        (
            c["rejected"].as_u64(),
            c["accepted"].as_u64(),
            c["timed"].as_u64()
        ),
        (Some(3), Some(1), Some(1)),
        "{c}"
    );
}

/// `houghlo demo --ipc --motion-distortion`: raw sweeps with their times from `publish`
/// (`--motion-distortion`), deskewed by `track` (`--deskew timestamps`); with
/// `ipc.pose_output = "latest"` the tracker's receive -> push -> publish still allocates
/// nothing after the warm-up, and the track follows the ground truth.
#[test]
fn demo_over_ipc_deskews_raw_sweeps_without_allocating() {
    let n = 12;
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("latest.toml");
    std::fs::write(&cfg, "[ipc]\npose_output = \"latest\"\n").unwrap();
    common::ok(&common::houghlo(os![
        "demo",
        "--ipc",
        "--motion-distortion",
        "--deskew",
        "timestamps",
        "--frames",
        &n.to_string(),
        "--config",
        &cfg,
        "--out",
        dir.path()
    ]));
    let c = track_counts(&dir.path().join("ipc"));
    assert_eq!(
        (c["poses"].as_u64(), c["timed"].as_u64()),
        (Some(n), Some(n)),
        "{c}"
    );
    // All but the first sweep or two (no velocity known yet).
    assert!(c["deskewed"].as_u64().unwrap() >= n - 2, "{c}");
    assert_eq!(c["allocs_receive_push"].as_u64(), Some(0), "{c}");
    assert_eq!(c["allocs_publish"].as_u64(), Some(0), "{c}");
    assert_eq!(c["sweeps_allocating"].as_u64(), Some(0), "{c}");
    let est = kitti::read_poses(&dir.path().join("ipc/poses.txt")).unwrap();
    let gt = kitti::read_poses(&dir.path().join("ipc/demo_gt.txt")).unwrap();
    assert_eq!(est.len(), n as usize);
    let m = houghlo::eval::evaluate(&gt, &est).unwrap();
    assert!(
        m.ate_rmse_m < 0.05,
        "ATE {} m over {n} raw sweeps",
        m.ate_rmse_m
    );
}

/// A sweep service of wire version 1 on the prefix (its header type is
/// `houghlo::SweepHeaderV1`): iceoryx2 refuses to open it, and the error says why and what
/// to do.
#[test]
fn another_wire_version_on_the_prefix_is_named_in_the_error() {
    use iceoryx2::prelude::{NodeBuilder, ServiceName, ZeroCopySend, ipc};

    /// Version 1's sweep header, as a V1 process declares it.
    #[repr(C)]
    #[derive(Clone, Copy, Debug, Default, ZeroCopySend)]
    #[type_name("houghlo::SweepHeaderV1")]
    struct SweepHeaderV1 {
        seq: u64,
        stamp_ns: u64,
        sent_ns: u64,
        point_count: u32,
        sensor_id: u32,
        flags: u32,
        reserved: u32,
    }

    let pre = prefix("v1");
    let node = NodeBuilder::new()
        .config(&iceoryx2::config::Config::default())
        .create::<ipc::Service>()
        .unwrap();
    let name = ServiceName::new(&format!("{pre}/sweeps")).unwrap();
    let _v1 = node
        .service_builder(&name)
        .publish_subscribe::<[RawPoint]>()
        .user_header::<SweepHeaderV1>()
        .open_or_create()
        .unwrap();
    let mut cfg = Config::default();
    cfg.ipc.prefix = pre.clone();
    let err = Endpoints::open("houghlo-test-v2", &cfg)
        .err()
        .expect("a V1 service on the prefix")
        .to_string();
    assert!(
        err.contains(&format!("`{pre}/sweeps`"))
            && err.contains("another houghlo wire version (older?)")
            && err.contains("use a different --prefix or upgrade the other process")
            && err.contains("IncompatibleTypes"),
        "{err}"
    );
}

/// `kill -9` of the tracker mid-stream: every pose it had published is already in
/// `poses.txt` (written and flushed before the publish), each line a whole KITTI pose, and
/// the lines are the poses `replay` computes for the same sweeps.
#[test]
fn killed_tracker_leaves_every_published_pose_on_disk() {
    let n = 60;
    let (tmp, root) = dataset(n);
    let pre = prefix("kill9");
    let out = tmp.path().join("track");
    let mut poses = Proc::spawn("poses", &["poses", "--prefix", &pre]);
    poses.wait_ready();
    let mut track = Proc::track(&pre, &out, &[]);
    track.wait_ready();
    // Created before the first sweep.
    assert!(out.join("poses.txt").is_file());
    let root_s = root.to_str().unwrap();
    let _publ = Proc::spawn(
        "publish",
        &[
            "publish", "--prefix", &pre, "--kitti", root_s, "--seq", "00", "--rate", "0",
        ],
    );
    poses.wait_for("10 poses", TIMEOUT, |o, _| o.len() >= 10);
    track.child.kill().unwrap(); // SIGKILL: no chance to write anything more
    track.wait_exit(TIMEOUT);
    // Poses the listener prints from now on were published before the kill as well.
    std::thread::sleep(Duration::from_millis(300));
    let seen = poses.stdout();
    let last_seq: usize = seen
        .iter()
        .map(|l| field(l, "seq").parse::<usize>().unwrap())
        .max()
        .unwrap();
    assert!(last_seq < n, "the tracker was killed before the last sweep");

    let text = std::fs::read_to_string(out.join("poses.txt")).unwrap();
    assert!(text.ends_with('\n'), "a partial last line: {text:?}");
    let lines: Vec<&str> = text.lines().collect();
    for (k, l) in lines.iter().enumerate() {
        let v: Vec<f64> = l.split(' ').map(|x| x.parse().unwrap()).collect();
        assert!(
            v.len() == 12 && v.iter().all(|x| x.is_finite()),
            "line {k}: {l}"
        );
    }
    // Rate 0 skips nothing: pose seq k is line k.
    assert!(
        lines.len() > last_seq && lines.len() >= seen.len(),
        "{} lines on disk, the listener saw {} poses up to seq {last_seq}",
        lines.len(),
        seen.len()
    );

    let frames = lines.len().to_string();
    let want = replay_poses(tmp.path(), root_s, &["--frames", &frames]);
    assert_eq!(
        text, want,
        "the killed tracker's poses differ from replay's"
    );
}

/// `track --out FILE` where FILE is a regular file: refused at start, naming it.
#[test]
fn track_refuses_an_output_directory_that_is_a_file() {
    let tmp = tempfile::tempdir().unwrap();
    let file = tmp.path().join("a-file");
    std::fs::write(&file, "keep").unwrap();
    let stderr = common::failed(&common::houghlo(os![
        "track",
        "--prefix",
        &prefix("out_file"),
        "--out",
        &file
    ]));
    assert_eq!(
        stderr.trim(),
        format!("error: output directory {} is a file", file.display())
    );
    assert_eq!(std::fs::read_to_string(&file).unwrap(), "keep");
}

/// A 3-byte `.bin` in the middle of the sequence: `publish` warns, naming the file and
/// the reason, and goes on; the tracker answers that sweep `rejected` (reason
/// `unreadable`) and writes one pose per sweep, the same trajectory `replay` writes.
#[test]
fn publish_goes_on_past_an_unreadable_sweep() {
    let n = 12;
    let (tmp, root) = dataset(n);
    let bad = root.join("sequences/00/velodyne/000005.bin");
    std::fs::write(&bad, [1u8, 2, 3]).unwrap();
    let pre = prefix("unreadable");
    let out = tmp.path().join("track");
    let (poses, publ) = publish_track(&pre, &root, &out, n);
    let root_s = root.to_str().unwrap();

    let warn = publ.stderr();
    let line = warn
        .lines()
        .find(|l| l.contains("000005.bin"))
        .unwrap_or_else(|| panic!("no warning naming the file: {warn}"));
    assert!(
        line.contains("seq 5") && line.contains("not a multiple of 16"),
        "{line}"
    );
    let summary = publ.stdout().join("\n");
    assert!(summary.contains(&format!("sent {n} sweeps")), "{summary}");
    assert!(summary.contains("unreadable 1"), "{summary}");
    let lines = poses.stdout();
    assert_eq!(lines.len(), n, "{lines:?}");
    for (k, l) in lines.iter().enumerate() {
        assert_eq!(field(l, "seq"), k.to_string(), "{l}");
        assert_eq!(field(l, "seg"), "0", "{l}");
        let rejected = l.split_whitespace().nth(6) == Some("rejected");
        assert_eq!(rejected, k == 5, "{l}");
        if rejected {
            assert_eq!(field(l, "reason"), "unreadable", "{l}");
        }
    }
    let c = track_counts(&out);
    assert_eq!(
        (
            c["poses"].as_u64(),
            c["rejected"].as_u64(),
            c["skipped"].as_u64()
        ),
        (Some(n as u64), Some(1), Some(0)),
        "{c}"
    );

    let a = std::fs::read_to_string(out.join("poses.txt")).unwrap();
    let b = replay_poses(tmp.path(), root_s, &[]);
    assert_eq!(a.lines().count(), n);
    assert_eq!(a, b, "track and replay trajectories differ");
}

/// A process whose `capacity.max_points` or `[ipc]` settings differ from those of the
/// process that created the prefix's services is refused at start, the setting named.
#[test]
fn mismatched_settings_are_refused_with_the_setting_named() {
    let tmp = tempfile::tempdir().unwrap();
    let pre = prefix("mismatch");
    let mut track = Proc::spawn("track", &["track", "--prefix", &pre]);
    track.wait_ready();
    let cases = [
        (
            "[capacity]\nmax_points = 1000\n",
            "capacity.max_points is 1000 here but 200000",
            "sweeps",
        ),
        (
            "[ipc]\nsubscriber_buffer = 3\n",
            "ipc.subscriber_buffer is 3 here but 1",
            "sweeps",
        ),
        (
            "[ipc]\npose_buffer = 8\n",
            "ipc.pose_buffer is 8 here but 64",
            "poses",
        ),
    ];
    for (k, (toml, what, service)) in cases.iter().enumerate() {
        let cfg = tmp.path().join(format!("c{k}.toml"));
        std::fs::write(&cfg, toml).unwrap();
        let err = common::failed(&common::houghlo(os![
            "publish",
            "--sim",
            "--frames",
            "1",
            "--no-wait",
            "--prefix",
            &pre,
            "--config",
            &cfg
        ]));
        assert_eq!(
            err.trim(),
            format!(
                "error: ipc: prefix `{pre}`: {what} in the process that created \
                 `{pre}/{service}`: every process on a prefix must use the same [ipc] settings \
                 and capacity.max_points (or use another --prefix)"
            )
        );
    }
    track.terminate();
    track.assert_success();
}

/// A sequence none of whose sweeps can be read is an error after the first pass (with
/// `--loop` too), not an endless stream of empty sweeps.
#[test]
fn publish_fails_when_no_sweep_can_be_read() {
    let (_tmp, root) = dataset(3);
    for k in 0..3 {
        let bin = root.join(format!("sequences/00/velodyne/{k:06}.bin"));
        std::fs::write(bin, [0u8; 5]).unwrap();
    }
    let err = common::failed(&common::houghlo(os![
        "publish",
        "--no-wait",
        "--loop",
        "--rate",
        "0",
        "--seq",
        "00",
        "--prefix",
        &prefix("none_readable"),
        "--kitti",
        &root
    ]));
    let last = err.trim().lines().last().unwrap();
    assert!(
        last.starts_with("error: kitti ")
            && last.ends_with("no sweep could be read (the first error is logged above)"),
        "{err}"
    );
    assert_eq!(
        err.matches("could not be read, sent empty").count(),
        3,
        "{err}"
    );
}

/// `python/houghlo_publisher.py` of sequence 00 of `root` at `--rate 0` on prefix `pre`
/// (the poses on stdout, the summary on stderr).
fn python_publisher(python: &Path, pre: &str, root: &Path) -> Proc {
    let publisher = common::python_publisher();
    let seq = root.join("sequences/00");
    Proc::spawn_program(
        "python publisher",
        python,
        &[
            publisher.to_str().unwrap(),
            seq.to_str().unwrap(),
            "--prefix",
            pre,
            "--rate",
            "0",
            // Lockstep even on a loaded machine: a pose late beyond the timeout would let
            // the next sweep replace the queued one (safe overflow), a skipped sweep.
            "--pose-timeout",
            "60",
        ],
    )
}

#[test]
fn python_publisher_feeds_the_tracker_as_houghlo_publish_does() {
    // A LiDAR process in another language: the `iceoryx2` Python package, the wire types
    // of docs/WIRE.md. Every sweep gets its pose, in order, and the trajectory is replay's.
    let Some(python) = common::python() else {
        return;
    };
    let n = 30;
    let (tmp, root) = dataset(n);
    let pre = prefix("python");
    let out = tmp.path().join("track");
    let ns = n.to_string();
    let mut track = Proc::track(&pre, &out, &["--count", &ns]);
    track.wait_ready();
    let mut py = python_publisher(&python, &pre, &root);
    py.assert_success();
    track.assert_success();

    let summary = py.stderr();
    assert!(
        summary.contains(&format!(
            "sent {n} sweeps, {n} poses back, tracker skipped 0, rejected 0, unreadable 0, \
             pose timeouts 0"
        )),
        "{summary}"
    );
    let c = track_counts(&out);
    assert_eq!(
        (
            c["poses"].as_u64(),
            c["accepted"].as_u64(),
            c["skipped"].as_u64(),
            c["rejected"].as_u64()
        ),
        (Some(n as u64), Some(n as u64), Some(0), Some(0)),
        "{c}"
    );
    // The tracker's receive -> push path allocates nothing with a Python publisher either.
    assert_eq!(c["allocs_receive_push"].as_u64(), Some(0), "{c}");

    // The poses the Python side decoded (one line each, in order) are the tracker's.
    let est = kitti::read_poses(&out.join("poses.txt")).unwrap();
    assert_eq!(est.len(), n);
    let lines = py.stdout();
    assert_eq!(lines.len(), n, "{lines:?}");
    let tr = kitti::default_tr();
    for (k, l) in lines.iter().enumerate() {
        assert_eq!(field(l, "seq"), k.to_string(), "{l}");
        assert_eq!(field(l, "status"), "ok", "{l}");
        let points: usize = field(l, "points").parse().unwrap();
        assert_eq!(points, common::street_sweep(k).len(), "{l}");
        let velo = kitti::cam_to_velo(&est[k], &tr);
        let t: Vec<f64> = l
            .split_whitespace()
            .skip_while(|w| *w != "t")
            .skip(1)
            .map(|v| v.parse().unwrap())
            .collect();
        assert_eq!(t.len(), 3, "{l}");
        for (i, v) in t.iter().enumerate() {
            assert!((v - velo[(i, 3)]).abs() < 1e-9, "{l}: {velo}");
        }
    }

    // The same sweeps through `houghlo replay`: the tracked trajectory is bit-identical.
    let a = std::fs::read_to_string(out.join("poses.txt")).unwrap();
    let b = replay_poses(tmp.path(), root.to_str().unwrap(), &[]);
    assert_eq!(a, b, "track (fed by Python) and replay trajectories differ");
}

#[test]
fn python_publisher_started_first_creates_services_the_tracker_opens() {
    // The other order: the Python process creates the services (types, QoS, attributes)
    // and waits; `houghlo track` opens them and tracks.
    let Some(python) = common::python() else {
        return;
    };
    let n = 5;
    let (tmp, root) = dataset(n);
    let pre = prefix("python_first");
    let out = tmp.path().join("track");
    let mut py = python_publisher(&python, &pre, &root);
    py.wait_for("waiting for a subscriber", TIMEOUT, |_, e| {
        e.contains("waiting for a subscriber")
    });
    let ns = n.to_string();
    let mut track = Proc::track(&pre, &out, &["--count", &ns]);
    py.assert_success();
    track.assert_success();
    let seqs: Vec<String> = py.stdout().iter().map(|l| field(l, "seq")).collect();
    let want: Vec<String> = (0..n).map(|k| k.to_string()).collect();
    assert_eq!(seqs, want);
    let c = track_counts(&out);
    assert_eq!(c["accepted"].as_u64(), Some(n as u64), "{c}");
}

#[test]
fn python_publisher_with_other_settings_is_refused_with_the_setting_named() {
    let Some(python) = common::python() else {
        return;
    };
    let (tmp, root) = dataset(2);
    let cfg = tmp.path().join("small.toml");
    std::fs::write(&cfg, "[capacity]\nmax_points = 1000\n").unwrap();
    let pre = prefix("python_settings");
    let mut track = Proc::spawn(
        "track",
        &["track", "--prefix", &pre, "--config", cfg.to_str().unwrap()],
    );
    track.wait_ready();
    let mut py = python_publisher(&python, &pre, &root);
    let status = py.wait_exit(TIMEOUT);
    assert!(!status.success());
    let err = py.stderr();
    assert!(
        err.contains("capacity.max_points is 200000 here but 1000 in the process that created"),
        "{err}"
    );
    track.terminate();
    track.wait_exit(TIMEOUT);
}

#[test]
fn python_send_carries_per_point_times_to_the_tracker() {
    // The library call a driver with per-point times uses: `HoughloPublisher.send(points,
    // stamp_ns, times)` writes the time block behind the points (docs/WIRE.md).
    let Some(python) = common::python() else {
        return;
    };
    let n = 3;
    let (tmp, root) = dataset(n);
    let pre = prefix("python_times");
    let out = tmp.path().join("track");
    let ns = n.to_string();
    let mut track = Proc::track(&pre, &out, &["--count", &ns, "--deskew", "timestamps"]);
    track.wait_ready();
    let script = format!(
        r#"
import sys, numpy as np
sys.path.insert(0, {dir:?})
import houghlo_publisher as h
pub = h.HoughloPublisher(h.Settings(), {pre:?})
pub.wait_for_tracker()
for k in range({n}):
    pts = np.fromfile({root:?} + "/sequences/00/velodyne/%06d.bin" % k, dtype=np.float32).reshape(-1, 4)
    times = (np.arange(len(pts), dtype=np.float32) / len(pts)) * np.float32(0.1)
    seq = pub.send(pts, k * 100_000_000, times=times)
    p = pub.wait_for_pose(seq, 60)
    print("seq", p.seq, "status", p.status, "reject", p.reject, "points", p.points)
"#,
        dir = common::python_publisher()
            .parent()
            .unwrap()
            .to_str()
            .unwrap(),
        root = root.to_str().unwrap(),
    );
    let mut py = Proc::spawn_program("python send", &python, &["-c", &script]);
    py.assert_success();
    track.assert_success();
    let lines = py.stdout();
    assert_eq!(lines.len(), n, "{lines:?}");
    for (k, l) in lines.iter().enumerate() {
        assert_eq!(field(l, "seq"), k.to_string(), "{l}");
        assert_eq!(field(l, "reject"), "0", "{l}");
        assert_eq!(
            field(l, "points"),
            common::street_sweep(k).len().to_string(),
            "{l}"
        );
    }
    let c = track_counts(&out);
    assert_eq!(
        (c["timed"].as_u64(), c["rejected"].as_u64()),
        (Some(n as u64), Some(0)),
        "{c}"
    );
}

/// One tracker and one LiDAR publisher a prefix: a second of either is refused at start,
/// naming the prefix, and the first goes on undisturbed.
#[test]
fn a_second_tracker_or_publisher_on_one_prefix_is_refused() {
    // 60 sweeps at 10 Hz: the first publisher is still sending when the second starts.
    let n = 60;
    let (tmp, root) = dataset(n);
    let pre = prefix("sole");
    let (o1, o2) = (tmp.path().join("t1"), tmp.path().join("t2"));
    let mut t1 = Proc::spawn(
        "track 1",
        &["track", "--prefix", &pre, "--out", o1.to_str().unwrap()],
    );
    t1.wait_ready();
    let mut t2 = Proc::spawn(
        "track 2",
        &["track", "--prefix", &pre, "--out", o2.to_str().unwrap()],
    );
    assert!(!t2.wait_exit(TIMEOUT).success());
    let err = t2.stderr();
    assert!(
        err.contains(&format!(
            "another tracker is already running on prefix `{pre}`"
        )),
        "{err}"
    );
    let publish = |name: &str| {
        Proc::spawn(
            name,
            &[
                "publish",
                "--prefix",
                &pre,
                "--kitti",
                root.to_str().unwrap(),
                "--seq",
                "00",
                "--rate",
                "10",
            ],
        )
    };
    let mut p1 = publish("publish 1");
    p1.wait_ready();
    let mut p2 = publish("publish 2");
    assert!(!p2.wait_exit(TIMEOUT).success());
    let err = p2.stderr();
    assert!(
        err.contains(&format!(
            "another LiDAR publisher is already running on prefix `{pre}`"
        )),
        "{err}"
    );
    // The first pair is undisturbed: every sweep tracked (or skipped when the loaded
    // machine made the odometry slower than 10 Hz), all in one segment.
    p1.assert_success();
    let t0 = Instant::now();
    let lines = || std::fs::read_to_string(o1.join("poses.txt")).map_or(0, |s| s.lines().count());
    let mut seen = (lines(), Instant::now());
    while seen.1.elapsed() < Duration::from_secs(1) {
        assert!(t0.elapsed() < TIMEOUT, "{}", t1.stderr());
        std::thread::sleep(Duration::from_millis(50));
        if lines() != seen.0 {
            seen = (lines(), Instant::now());
        }
    }
    t1.terminate();
    t1.assert_success();
    // The refused publisher never joined: one publisher, one segment.
    let c = track_counts(&o1);
    let (poses, skipped) = (c["poses"].as_u64().unwrap(), c["skipped"].as_u64().unwrap());
    assert_eq!(poses + skipped, n as u64, "{c}");
    assert_eq!(c["segments"].as_u64(), Some(1), "{c}");
}

/// The allocation claim of docs/ipc.md at the publisher's default rate (10 Hz), with the
/// tracker slower than the sensor so that sweeps are skipped and the odometry sees gaps:
/// after the warm-up, receive -> push -> release allocates nothing.
#[test]
fn default_rate_with_skipped_sweeps_allocates_nothing_after_warm_up() {
    let tmp = tempfile::tempdir().unwrap();
    let pre = prefix("rate10");
    let out = tmp.path().join("track");
    let mut track = Proc::track(&pre, &out, &["--delay-ms", "150"]);
    track.wait_ready();
    let mut publ = Proc::spawn(
        "publish",
        &[
            "publish",
            "--prefix",
            &pre,
            "--sim",
            "--frames",
            "40",
            "--motion-distortion",
        ],
    );
    publ.assert_success();
    std::thread::sleep(Duration::from_millis(800));
    track.terminate();
    track.assert_success();
    let c = track_counts(&out);
    assert!(c["skipped"].as_u64().unwrap() >= 5, "{c}");
    assert!(c["poses"].as_u64().unwrap() >= 10, "{c}");
    assert_eq!(c["allocs_receive_push"].as_u64(), Some(0), "{c}");
    assert_eq!(c["sweeps_allocating"].as_u64(), Some(0), "{c}");
}

/// splitmix64: the soak test's seeded choices (when to kill which process, the rates).
struct SoakRng(u64);

impl SoakRng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `lo..=hi`.
    fn range(&mut self, lo: u64, hi: u64) -> u64 {
        lo + self.next() % (hi - lo + 1)
    }
}

/// Complete lines of a file that is being written (a partial last line is left out).
fn complete_lines(path: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let end = text.rfind('\n').map_or(0, |i| i + 1);
    text[..end].lines().map(str::to_string).collect()
}

/// One life of the tracker: `houghlo poses --out` listening first, then `houghlo track
/// --out` (its own directory: a restarted tracker starts its files anew).
struct TrackerLife {
    listener: Proc,
    track: Proc,
    heard: PathBuf,
    out: PathBuf,
}

impl TrackerLife {
    fn start(pre: &str, dir: &Path, life: usize) -> TrackerLife {
        let heard = dir.join(format!("heard-{life}.txt"));
        let out = dir.join(format!("track-{life}"));
        let mut listener = Proc::spawn(
            &format!("poses {life}"),
            &["poses", "--prefix", pre, "--out", heard.to_str().unwrap()],
        );
        listener.wait_ready();
        let mut track = Proc::spawn(
            &format!("track {life}"),
            &["track", "--prefix", pre, "--out", out.to_str().unwrap()],
        );
        track.wait_ready();
        TrackerLife {
            listener,
            track,
            heard,
            out,
        }
    }

    /// Poses the listener has written so far.
    fn heard(&self) -> usize {
        complete_lines(&self.heard).len()
    }

    /// `kill -9` of the tracker, or (`term`) SIGTERM then SIGCONT as systemd and GNU
    /// timeout stop a service, then the check: its trajectory files (segment order) hold
    /// every pose the listener received, in order, each a whole finite KITTI line; after
    /// SIGTERM the tracker exits by that signal and its `track.json` counts exactly the
    /// poses on disk. Returns the poses checked.
    fn kill_and_check(&mut self, term: bool) -> usize {
        if term {
            let pid = self.track.child.id() as libc::pid_t;
            for sig in [libc::SIGTERM, libc::SIGCONT] {
                // SAFETY: `kill` has no memory effects in this process; the pid is this
                // test's child, not yet waited for (so not reused).
                assert_eq!(unsafe { libc::kill(pid, sig) }, 0, "kill({pid}, {sig})");
            }
            let st = self.track.wait_exit(TIMEOUT);
            use std::os::unix::process::ExitStatusExt;
            assert!(
                st.signal() == Some(libc::SIGTERM) || st.code() == Some(143),
                "track after SIGTERM: {st}; stderr:\n{}",
                self.track.stderr()
            );
        } else {
            self.track.child.kill().unwrap();
            self.track.wait_exit(TIMEOUT);
        }
        // What the listener receives from now on was published before the kill.
        std::thread::sleep(Duration::from_millis(300));
        self.listener.terminate();
        self.listener.wait_exit(TIMEOUT);
        let heard = complete_lines(&self.heard);
        let mut on_disk = Vec::new();
        for seg in 0.. {
            let name = match seg {
                0 => "poses.txt".to_string(),
                n => format!("poses_seg{n}.txt"),
            };
            let path = self.out.join(name);
            let Ok(text) = std::fs::read_to_string(&path) else {
                break;
            };
            assert!(
                text.is_empty() || text.ends_with('\n'),
                "{}: a partial last line",
                path.display()
            );
            for l in text.lines() {
                let v: Vec<f64> = l.split(' ').map(|x| x.parse().unwrap()).collect();
                assert!(
                    v.len() == 12 && v.iter().all(|x| x.is_finite()),
                    "{}: {l}",
                    path.display()
                );
                on_disk.push(l.to_string());
            }
        }
        // The listener's poses, in order, among the tracker's: a pose queue that
        // overflowed would leave gaps in what the listener heard, never extra poses.
        let mut k = 0;
        for (i, h) in heard.iter().enumerate() {
            while k < on_disk.len() && on_disk[k] != *h {
                k += 1;
            }
            assert!(
                k < on_disk.len(),
                "{}: pose {i} the listener received is not on disk ({} poses heard, {} on disk); \
                 track stderr:\n{}",
                self.out.display(),
                heard.len(),
                on_disk.len(),
                self.track.stderr()
            );
            k += 1;
        }
        if term {
            let c = track_counts(&self.out);
            assert_eq!(c["poses"].as_u64(), Some(on_disk.len() as u64), "{c}");
        }
        heard.len()
    }
}

/// The publisher, `--loop`ing the sequence (each pass a new segment) at a seeded rate: 0
/// (a sweep when the previous pose is back, or after 300 ms without one) or 40 Hz.
fn soak_publisher(pre: &str, root: &Path, rng: &mut SoakRng, life: usize) -> Proc {
    let rate = if rng.next().is_multiple_of(2) {
        "0"
    } else {
        "40"
    };
    let root_s = root.to_str().unwrap();
    Proc::spawn(
        &format!("publish {life} (rate {rate})"),
        &[
            "publish",
            "--prefix",
            pre,
            "--kitti",
            root_s,
            "--seq",
            "00",
            "--rate",
            rate,
            "--loop",
            "--pose-timeout-ms",
            "300",
        ],
    )
}

/// Soak: about `sweeps` sweeps published over IPC while the publisher and the tracker are
/// stopped `kills` times at seeded random points (after a random number of poses, plus a
/// random delay inside a sweep) and restarted: the publisher by `kill -9`, the tracker by
/// `kill -9` or SIGTERM + SIGCONT (seeded); after each tracker stop its trajectory on disk
/// must hold every pose the `houghlo poses` listener received from it. Prints the
/// numbers for TESTING.md.
fn soak(sweeps: usize, kills: usize, seed: u64) {
    let t0 = Instant::now();
    let mut rng = SoakRng(seed);
    let (tmp, root) = dataset(100);
    let pre = prefix(&format!("soak{seed}"));
    let (mut tracker_lives, mut publisher_lives) = (0, 0);
    let mut tracker = TrackerLife::start(&pre, tmp.path(), tracker_lives);
    let mut publisher = soak_publisher(&pre, &root, &mut rng, publisher_lives);
    let (mut heard_before, mut checked) = (0, 0);
    let (mut tracker_kills, mut publisher_kills) = (0, 0);
    // Poses between kills: uniform around an even share, at least enough for the
    // restarted side to be running and its dead peer reaped (1 s) before the next kill.
    let share = (sweeps / (kills + 1)) as u64;
    // Half the kills hit the tracker, half the publisher, in a seeded order; a last kill
    // of the tracker ends the run with its check.
    let mut victims: Vec<bool> = (0..kills).map(|k| k % 2 == 0).collect();
    for i in (1..victims.len()).rev() {
        victims.swap(i, rng.range(0, i as u64) as usize);
    }
    for kill in 0..=kills {
        let last = kill == kills;
        let want = if last {
            sweeps.saturating_sub(heard_before + tracker.heard()).max(1)
        } else {
            rng.range((share / 2).max(20), (share * 3 / 2).max(40)) as usize
        };
        let start = tracker.heard();
        // A stall, not a slow machine, fails: the clock restarts at every new pose.
        let (mut t, mut seen) = (Instant::now(), start);
        while tracker.heard() < start + want {
            if tracker.heard() > seen {
                (t, seen) = (Instant::now(), tracker.heard());
            }
            for p in [&mut tracker.track, &mut tracker.listener, &mut publisher] {
                assert!(
                    p.child.try_wait().unwrap().is_none(),
                    "{} exited; stderr:\n{}",
                    p.name,
                    p.stderr()
                );
            }
            assert!(
                t.elapsed() < TIMEOUT,
                "no pose for {TIMEOUT:?}: {} of {want} poses; track stderr:\n{}\npublish \
                 stderr:\n{}",
                tracker.heard() - start,
                tracker.track.stderr(),
                publisher.stderr()
            );
            std::thread::sleep(Duration::from_millis(10));
        }
        std::thread::sleep(Duration::from_millis(rng.range(0, 50)));
        // The last kill (no entry) is the tracker's.
        if victims.get(kill).copied().unwrap_or(true) {
            tracker_kills += 1;
            let term = rng.next().is_multiple_of(2);
            let heard = tracker.kill_and_check(term);
            heard_before += heard;
            checked += heard;
            eprintln!(
                "soak: kill {kill}: tracker ({}), {heard} poses checked ({checked} in all, \
                 {:.0} s)",
                if term { "SIGTERM" } else { "kill -9" },
                t0.elapsed().as_secs_f64()
            );
            if !last {
                tracker_lives += 1;
                tracker = TrackerLife::start(&pre, tmp.path(), tracker_lives);
            }
        } else {
            publisher_kills += 1;
            publisher.child.kill().unwrap();
            publisher.wait_exit(TIMEOUT);
            std::thread::sleep(Duration::from_millis(rng.range(0, 500)));
            publisher_lives += 1;
            publisher = soak_publisher(&pre, &root, &mut rng, publisher_lives);
        }
    }
    eprintln!(
        "soak seed {seed}: {checked} poses checked on disk, {tracker_kills} kills of the \
         tracker (the last one ends the run), {publisher_kills} of the publisher, {:.1} s",
        t0.elapsed().as_secs_f64()
    );
    assert!(
        checked >= sweeps,
        "{checked} poses checked, {sweeps} wanted"
    );
}

/// The seed of the soak tests (`HOUGHLO_SOAK_SEED`, default 1).
fn soak_seed() -> u64 {
    std::env::var("HOUGHLO_SOAK_SEED")
        .map(|s| s.parse().expect("HOUGHLO_SOAK_SEED must be an integer"))
        .unwrap_or(1)
}

/// The CI soak: a few hundred sweeps, 4 kills.
#[test]
fn soak_stops_of_publisher_and_tracker_lose_no_published_pose() {
    soak(400, 4, soak_seed());
}

/// The full soak: 10,000 sweeps, 40 kills (several minutes; TESTING.md has the result).
#[test]
#[ignore = "several minutes: run with --ignored (TESTING.md)"]
fn soak_full_10000_sweeps() {
    soak(10_000, 40, soak_seed());
}

/// `publish --mcap` of a raw simulated bag (per-point `time`) to `track`: the tracked
/// trajectory (written with an identity Tr, the bag's sensor frame) is bit-identical to
/// `replay --mcap` of the same bag, and every sweep went out with its per-point times.
#[test]
fn publish_mcap_tracks_as_replay_mcap() {
    let n = 8;
    let tmp = tempfile::tempdir().unwrap();
    let bag = tmp.path().join("raw.mcap");
    let bag_s = bag.to_str().unwrap();
    let ns = n.to_string();
    Proc::spawn(
        "simulate",
        &[
            "simulate",
            "--format",
            "mcap",
            "--motion-distortion",
            "--frames",
            &ns,
            "--out",
            bag_s,
        ],
    )
    .assert_success();
    let calib = tmp.path().join("calib.txt");
    kitti::write_calib(&calib, &nalgebra::Matrix4::identity()).unwrap();
    let pre = prefix("mcap");
    let out = tmp.path().join("track");
    let mut track = Proc::track(
        &pre,
        &out,
        &["--count", &ns, "--calib", calib.to_str().unwrap()],
    );
    track.wait_ready();
    let mut publ = Proc::spawn(
        "publish",
        &["publish", "--prefix", &pre, "--mcap", bag_s, "--rate", "0"],
    );
    publ.assert_success();
    track.assert_success();
    let summary = publ.stdout().join("\n");
    assert!(
        summary.contains(&format!("with per-point times {n}")),
        "{summary}"
    );
    let rout = tmp.path().join("replay");
    Proc::spawn(
        "replay",
        &["replay", "--mcap", bag_s, "--out", rout.to_str().unwrap()],
    )
    .assert_success();
    let a = std::fs::read_to_string(out.join("poses.txt")).unwrap();
    let b = std::fs::read_to_string(rout.join("raw.txt")).unwrap();
    assert_eq!(a.lines().count(), n);
    assert_eq!(a, b, "track and replay trajectories differ");
}

/// `publish --pcd DIR --times FILE` of raw simulated PCD sweeps (binary_compressed, with a
/// per-point `time` field) to `track`: the tracked trajectory (identity Tr, the sensor
/// frame) is bit-identical to `replay --pcd` of the same directory, every sweep went out
/// with its per-point times, and the stamps are those of the times file.
#[test]
fn publish_pcd_tracks_as_replay_pcd() {
    let n = 8;
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("drive");
    let dir_s = dir.to_str().unwrap();
    let ns = n.to_string();
    Proc::spawn(
        "simulate",
        &[
            "simulate",
            "--format",
            "pcd",
            "--pcd-data",
            "binary_compressed",
            "--motion-distortion",
            "--frames",
            &ns,
            "--out",
            dir_s,
        ],
    )
    .assert_success();
    // Stamps other than the 10 Hz default, so the tracker's stamps show they were read.
    let times = tmp.path().join("times.txt");
    let stamps: Vec<f64> = (0..n).map(|k| 100.0 + k as f64 * 0.1).collect();
    kitti::write_times(&times, &stamps).unwrap();
    let times_s = times.to_str().unwrap();
    let calib = tmp.path().join("calib.txt");
    kitti::write_calib(&calib, &nalgebra::Matrix4::identity()).unwrap();
    let pre = prefix("pcd");
    let out = tmp.path().join("track");
    let mut poses = Proc::spawn("poses", &["poses", "--prefix", &pre, "--count", &ns]);
    poses.wait_ready();
    let mut track = Proc::track(
        &pre,
        &out,
        &["--count", &ns, "--calib", calib.to_str().unwrap()],
    );
    track.wait_ready();
    let mut publ = Proc::spawn(
        "publish",
        &[
            "publish", "--prefix", &pre, "--pcd", dir_s, "--times", times_s, "--rate", "0",
        ],
    );
    publ.assert_success();
    track.assert_success();
    poses.assert_success();
    let summary = publ.stdout().join("\n");
    assert!(summary.contains(&format!("sent {n} sweeps")), "{summary}");
    assert!(
        summary.contains(&format!("with per-point times {n}")),
        "{summary}"
    );
    let heard: Vec<String> = poses.stdout();
    let lines: Vec<&String> = heard.iter().filter(|l| l.starts_with("seq ")).collect();
    assert_eq!(lines.len(), n, "{heard:?}");
    for (k, l) in lines.iter().enumerate() {
        assert_eq!(field(l, "seq"), k.to_string(), "{l}");
        assert_eq!(field(l, "t"), format!("{:.3}", stamps[k]), "{l}");
    }
    let rout = tmp.path().join("replay");
    Proc::spawn(
        "replay",
        &[
            "replay",
            "--pcd",
            dir_s,
            "--times",
            times_s,
            "--out",
            rout.to_str().unwrap(),
        ],
    )
    .assert_success();
    let a = std::fs::read_to_string(out.join("poses.txt")).unwrap();
    let b = std::fs::read_to_string(rout.join("drive.txt")).unwrap();
    assert_eq!(a.lines().count(), n);
    assert_eq!(a, b, "track and replay trajectories differ");
}
