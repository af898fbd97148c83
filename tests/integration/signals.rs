//! The first SIGTERM or SIGINT ends `track`, `publish`, `poses` and `replay` after the sweep
//! in flight, with every output complete, and the process then ends by that signal (shell
//! status 143 / 130). Each scenario starts the processes, waits until the one under test
//! has written poses, sends the signal (and SIGCONT right after it, as systemd and GNU
//! `timeout` do) and checks the exit (by the signal, within [`BOUND`]) and the files.
#![cfg(feature = "cli")]

use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use houghlo::kitti;

use crate::common;

/// The longest a command may take from the signal to its exit: a generous multiple of
/// what it needs (the sweep in flight, a 100 ms wait, the summary), so a loaded machine
/// does not fail it; a lost signal never exits at all.
const BOUND: Duration = Duration::from_secs(5);

/// How long the processes may take to start and write their first poses.
const START: Duration = Duration::from_secs(120);

#[derive(Clone, Copy, Debug, PartialEq)]
enum Target {
    Track,
    Publish,
    Poses,
    Replay,
}

#[derive(Clone, Copy, Debug)]
struct Signal {
    sig: i32,
    /// SIGCONT right after `sig`.
    cont: bool,
}

const TERM_CONT: Signal = Signal {
    sig: libc::SIGTERM,
    cont: true,
};
const INT_CONT: Signal = Signal {
    sig: libc::SIGINT,
    cont: true,
};
const TERM: Signal = Signal {
    sig: libc::SIGTERM,
    cont: false,
};

/// A child killed when dropped (a failed assertion leaves no process behind).
struct Proc {
    name: &'static str,
    child: Child,
    dir: PathBuf,
}

impl Proc {
    fn spawn(name: &'static str, dir: &Path, args: &[&std::ffi::OsStr]) -> Proc {
        let child = Command::new(common::houghlo_bin())
            .args(args)
            .stdout(std::fs::File::create(dir.join(format!("{name}.out"))).unwrap())
            .stderr(std::fs::File::create(dir.join(format!("{name}.err"))).unwrap())
            .stdin(Stdio::null())
            .spawn()
            .unwrap_or_else(|e| panic!("spawn {name}: {e}"));
        Proc {
            name,
            child,
            dir: dir.to_path_buf(),
        }
    }

    fn stdout(&self) -> String {
        std::fs::read_to_string(self.dir.join(format!("{}.out", self.name))).unwrap()
    }

    fn stderr(&self) -> String {
        std::fs::read_to_string(self.dir.join(format!("{}.err", self.name))).unwrap()
    }

    fn send(&self, sig: i32) {
        let pid = self.child.id() as libc::pid_t;
        // SAFETY: `kill` has no memory effects in this process; the pid is this test's
        // child, not yet waited for (so not reused).
        let rc = unsafe { libc::kill(pid, sig) };
        assert_eq!(rc, 0, "kill({pid}, {sig})");
    }

    /// Sends `s`, then waits up to [`BOUND`] for the exit; returns the status and the time
    /// from the signal to the exit.
    fn stop(&mut self, s: Signal, what: &str) -> (ExitStatus, Duration) {
        let t0 = Instant::now();
        self.send(s.sig);
        if s.cont {
            self.send(libc::SIGCONT);
        }
        loop {
            if let Some(st) = self.child.try_wait().unwrap() {
                return (st, t0.elapsed());
            }
            if t0.elapsed() > BOUND {
                let _ = self.child.kill();
                let _ = self.child.wait();
                panic!(
                    "{what}: `{}` still running {BOUND:?} after {s:?}; stderr:\n{}",
                    self.name,
                    self.stderr()
                );
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    fn assert_running(&mut self, what: &str) {
        if let Some(st) = self.child.try_wait().unwrap() {
            panic!(
                "{what}: `{}` ended early ({st}): {}",
                self.name,
                self.stderr()
            );
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// A KITTI-layout sequence 00 of `n` sweeps: 8 distinct files, hard-linked in turn (a long
/// sequence at little cost), with calib and times.
fn write_sequence(root: &Path, n: usize) {
    let seq = root.join("sequences/00");
    std::fs::create_dir_all(seq.join("velodyne")).unwrap();
    for k in 0..n {
        let p = seq.join(format!("velodyne/{k:06}.bin"));
        if k < 8 {
            kitti::write_bin(&p, &common::street_sweep(k)).unwrap();
        } else {
            std::fs::hard_link(seq.join(format!("velodyne/{:06}.bin", k % 8)), &p).unwrap();
        }
    }
    kitti::write_calib(&seq.join("calib.txt"), &kitti::default_tr()).unwrap();
    let times: Vec<f64> = (0..n).map(|k| k as f64 * 0.1).collect();
    kitti::write_times(&seq.join("times.txt"), &times).unwrap();
}

/// Lines of a file, 0 when it does not exist yet.
fn lines(p: &Path) -> usize {
    std::fs::read_to_string(p).map_or(0, |t| t.lines().count())
}

/// A poses file is complete: it ends on a whole line and every line holds 12 numbers.
/// Returns its line count.
fn assert_whole_poses(p: &Path, what: &str) -> usize {
    let text = std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    assert!(
        text.ends_with('\n'),
        "{what}: {} ends mid-line",
        p.display()
    );
    for (i, l) in text.lines().enumerate() {
        let n = l
            .split_whitespace()
            .filter(|w| w.parse::<f64>().is_ok_and(f64::is_finite))
            .count();
        assert_eq!(n, 12, "{what}: {}:{}: `{l}`", p.display(), i + 1);
    }
    text.lines().count()
}

fn assert_by_signal(st: ExitStatus, s: Signal, p: &Proc, what: &str) {
    assert_eq!(
        st.signal(),
        Some(s.sig),
        "{what}: `{}` exited {st}, not by signal {}; stderr:\n{}",
        p.name,
        s.sig,
        p.stderr()
    );
}

fn wait_for(what: &str, procs: &mut [&mut Proc], mut ready: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !ready() {
        for p in procs.iter_mut() {
            p.assert_running(what);
        }
        assert!(t0.elapsed() < START, "{what}: not running after {START:?}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Sum of the lines of `poses.txt` and `poses_segN.txt` in a track output directory.
fn tracked_lines(out: &Path) -> usize {
    let mut n = 0;
    for e in std::fs::read_dir(out).unwrap() {
        let p = e.unwrap().path();
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        if name.starts_with("poses") && name.ends_with(".txt") {
            n += assert_whole_poses(&p, "track");
        }
    }
    n
}

/// One run: starts what `target` needs, signals it once running, checks its exit and
/// files. Returns the time from the signal to the exit.
fn scenario(target: Target, s: Signal, round: usize, root: &Path) -> Duration {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let what = format!("{target:?} {s:?} round {round}");
    if target == Target::Replay {
        let out = d.join("out");
        let png = d.join("plot.png");
        let mut replay = Proc::spawn(
            "replay",
            d,
            os![
                "replay", "--kitti", root, "--seq", "00", "--out", &out, "--plot", &png
            ],
        );
        let poses = out.join("00.txt");
        wait_for(&what, &mut [&mut replay], || lines(&poses) >= 3);
        let (st, took) = replay.stop(s, &what);
        assert_by_signal(st, s, &replay, &what);
        let n = assert_whole_poses(&poses, &what);
        assert!(n < 4000, "{what}: replay ran to the end ({n} poses)");
        assert_eq!(
            lines(&out.join("00_stats.csv")),
            n + 1,
            "{what}: a stats row per pose and the header"
        );
        let png_bytes = std::fs::read(&png).unwrap_or_else(|e| panic!("{what}: plot: {e}"));
        assert!(png_bytes.starts_with(b"\x89PNG"), "{what}: plot is no PNG");
        let stdout = replay.stdout();
        assert!(stdout.contains("wrote "), "{what}: no summary: {stdout}");
        assert!(
            replay
                .stderr()
                .contains(&format!("stopped after {n} of 4000 sweeps")),
            "{what}: {}",
            replay.stderr()
        );
        return took;
    }

    let prefix = format!(
        "houghlo-test/{}/signal-{target:?}-{round}",
        std::process::id()
    );
    let trk = d.join("trk");
    let pfile = d.join("poses.txt");
    let mut track = Proc::spawn("track", d, os!["track", "--prefix", &prefix, "--out", &trk]);
    let mut poses = Proc::spawn(
        "poses",
        d,
        os!["poses", "--prefix", &prefix, "--out", &pfile],
    );
    let mut publish = Proc::spawn(
        "publish",
        d,
        os![
            "publish", "--prefix", &prefix, "--kitti", root, "--seq", "00", "--frames", "8",
            "--loop", "--rate", "20"
        ],
    );
    wait_for(&what, &mut [&mut track, &mut poses, &mut publish], || {
        lines(&trk.join("poses.txt")) >= 3 && lines(&pfile) >= 2
    });
    let (st, took) = match target {
        Target::Track => track.stop(s, &what),
        Target::Publish => publish.stop(s, &what),
        Target::Poses => poses.stop(s, &what),
        Target::Replay => unreachable!(),
    };
    // The others end the same way (and their exit is checked too).
    let mut rest: Vec<&mut Proc> = Vec::new();
    for p in [&mut track, &mut publish, &mut poses] {
        if p.name != format!("{target:?}").to_lowercase() {
            rest.push(p);
        }
    }
    for p in rest {
        let (st, _) = p.stop(TERM, &what);
        assert_by_signal(st, TERM, p, &what);
    }
    let under_test = match target {
        Target::Track => &track,
        Target::Publish => &publish,
        _ => &poses,
    };
    assert_by_signal(st, s, under_test, &what);

    let text = std::fs::read_to_string(trk.join("track.json"))
        .unwrap_or_else(|e| panic!("{what}: track.json: {e}"));
    let counts: serde_json::Value =
        serde_json::from_str(&text).unwrap_or_else(|e| panic!("{what}: track.json: {e}"));
    let tracked = tracked_lines(&trk) as u64;
    assert_eq!(
        counts["poses"], tracked,
        "{what}: track.json vs poses files"
    );
    assert!(
        track.stdout().contains(&format!("track: {tracked} poses")),
        "{what}: track summary: {}",
        track.stdout()
    );
    assert!(
        publish.stdout().contains("(interrupted)"),
        "{what}: publish summary: {}",
        publish.stdout()
    );
    let received = assert_whole_poses(&pfile, &what);
    assert!(
        poses
            .stderr()
            .contains(&format!("poses: wrote {received} poses")),
        "{what}: poses summary: {}",
        poses.stderr()
    );
    took
}

/// `n` rounds per target, cycling through the signals; prints the exit times.
fn rounds(target: Target, n: usize, signals: &[Signal]) {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("kitti");
    write_sequence(&root, if target == Target::Replay { 4000 } else { 8 });
    let mut took: Vec<Duration> = (0..n)
        .map(|r| scenario(target, signals[r % signals.len()], r, &root))
        .collect();
    took.sort();
    eprintln!(
        "{target:?}: {n} rounds, signal -> exit median {:?}, max {:?}",
        took[n / 2],
        took[n - 1]
    );
}

const ALL: [Signal; 3] = [TERM_CONT, INT_CONT, TERM];

#[test]
fn track_ends_on_the_first_signal_with_its_outputs_complete() {
    rounds(Target::Track, 3, &ALL);
}

#[test]
fn publish_ends_on_the_first_signal_with_its_summary() {
    rounds(Target::Publish, 3, &ALL);
}

#[test]
fn poses_ends_on_the_first_signal_with_whole_lines() {
    rounds(Target::Poses, 3, &ALL);
}

#[test]
fn replay_ends_on_the_first_signal_with_its_outputs_complete() {
    rounds(Target::Replay, 3, &ALL);
}

/// 50 rounds per command (TERM+CONT and INT+CONT in turn): `cargo test --release --test
/// integration signal_soak -- --ignored`.
#[test]
#[ignore]
fn signal_soak() {
    for t in [
        Target::Track,
        Target::Publish,
        Target::Poses,
        Target::Replay,
    ] {
        rounds(t, 50, &[TERM_CONT, INT_CONT]);
    }
}
