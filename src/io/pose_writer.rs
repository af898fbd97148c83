//! Trajectory files: segment 0 goes to `poses.txt`, segment `N > 0` to `poses_segN.txt`,
//! one KITTI line (cam0 frame, via `Tr`) per pose, in order ([`Trajectory`]).
//!
//! Two ways to write them:
//! - [`Trajectory::push`] on the calling thread, a write per pose (`houghlo track`: a pose
//!   is on disk before it is published, so whatever a listener saw survives a kill);
//! - [`write_in_background`]: the odometry thread hands each pose to a writer thread
//!   through a lock-free single-producer single-consumer queue (`heapless::spsc`, capacity
//!   [`QUEUE`], a compile-time bound: no allocation, no lock), and the writer appends it as
//!   it arrives, so file I/O never stalls a sweep and a crash loses at most the poses still
//!   queued. When the queue is full (the disk is slower than the sensor for [`QUEUE`]
//!   sweeps), the producer waits for room: no pose is dropped; the waits are counted
//!   ([`Producer::stalls`]).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use heapless::spsc;
use nalgebra::{Isometry3, Matrix4};

use crate::error::{Error, Result};
use crate::io::kitti;
use crate::io::lines::LineFile;

/// Poses the queue holds: at 10 Hz, 25 s of sweeps before the producer has to wait.
pub const QUEUE: usize = 256;

/// One pose handed to the writer.
#[derive(Clone, Copy, Debug)]
pub struct PoseRecord {
    /// The trajectory segment the pose belongs to (0 for `poses.txt`, `N` for `poses_segN.txt`).
    pub segment: u64,
    /// The sweep's sequence number.
    pub seq: u64,
    /// Velodyne frame of the sweep -> the segment's world frame.
    pub pose: Isometry3<f64>,
}

/// The queue's storage; [`write_in_background`] splits it into the two ends.
pub type Queue = spsc::Queue<PoseRecord, QUEUE>;

/// The odometry thread's end.
pub struct Producer<'q> {
    tx: spsc::Producer<'q, PoseRecord>,
    writer: std::thread::Thread,
    stalls: u64,
}

impl Producer<'_> {
    /// Queues a pose for the writer; waits (yielding) while the queue is full. Allocates
    /// nothing.
    pub fn send(&mut self, mut rec: PoseRecord) {
        loop {
            match self.tx.enqueue(rec) {
                Ok(()) => break,
                Err(back) => {
                    rec = back;
                    self.stalls += 1;
                    self.writer.unpark();
                    std::thread::yield_now();
                }
            }
        }
        self.writer.unpark();
    }

    /// Times `send` found the queue full.
    pub fn stalls(&self) -> u64 {
        self.stalls
    }
}

/// What the writer thread wrote.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Written {
    /// Files written, in segment order, with their pose counts.
    pub files: Vec<(PathBuf, u64)>,
}

/// The file of segment `segment` in `dir`.
pub fn segment_file(dir: &Path, segment: u64) -> PathBuf {
    if segment == 0 {
        dir.join("poses.txt")
    } else {
        dir.join(format!("poses_seg{segment}.txt"))
    }
}

/// Runs `work` with the producer end of `queue` while a scoped writer thread appends the
/// poses to files in `dir` (`tr`: velodyne -> cam0). When `work` returns, the writer
/// drains the queue and closes the files; the result of `work` and what was written are
/// returned. A write error stops the writer and is returned after `work` ends (the
/// producer then never blocks: a failed writer drains the queue and discards).
pub fn write_in_background<R: Send>(
    queue: &mut Queue,
    dir: &Path,
    tr: &Matrix4<f64>,
    work: impl FnOnce(&mut Producer<'_>) -> R + Send,
) -> (R, Result<Written>) {
    let (tx, rx) = queue.split();
    let done = AtomicBool::new(false);
    std::thread::scope(|s| {
        let writer = std::thread::Builder::new()
            .name("houghlo-writer".into())
            .spawn_scoped(s, || drain(rx, dir, tr, &done))
            .expect("spawning the pose writer thread");
        let mut producer = Producer {
            tx,
            writer: writer.thread().clone(),
            stalls: 0,
        };
        let r = work(&mut producer);
        done.store(true, Ordering::Release);
        writer.thread().unpark();
        let written = writer
            .join()
            .unwrap_or_else(|_| Err(Error::Input("the pose writer thread panicked".into())));
        (r, written)
    })
}

/// The writer thread: dequeue and append (each line one write), then wait for more.
fn drain(
    mut rx: spsc::Consumer<'_, PoseRecord>,
    dir: &Path,
    tr: &Matrix4<f64>,
    done: &AtomicBool,
) -> Result<Written> {
    let mut files = Trajectory::new(dir, tr);
    let mut failed: Option<Error> = None;
    loop {
        // Read `done` before draining: a pose queued before `done` was set is seen below.
        let finished = done.load(Ordering::Acquire);
        while let Some(rec) = rx.dequeue() {
            if failed.is_none()
                && let Err(e) = files.push(&rec)
            {
                failed = Some(e);
            }
        }
        if finished {
            break;
        }
        std::thread::park_timeout(Duration::from_millis(50));
    }
    match failed {
        Some(e) => Err(e),
        None => Ok(files.written()),
    }
}

/// The trajectory files of a run in one directory: segment 0 in `poses.txt`, segment
/// `N > 0` in `poses_segN.txt`, one KITTI line (cam0, via `Tr`) per pose, in order.
/// Appending a pose allocates nothing (the line is formatted on the stack and written
/// whole, one write per line, so a failure never leaves a torn last line): the process's allocation counters, which `houghlo track` reads around each
/// sweep, see nothing from it between segment changes.
pub struct Trajectory {
    dir: PathBuf,
    tr: Matrix4<f64>,
    /// (poses written, file) per segment seen, in order of first pose.
    open: Vec<(u64, LineFile)>,
    /// Segment and index into `open` of the last pose.
    current: Option<(u64, usize)>,
    /// File number of the run's segment 0: above every trajectory file of an earlier run in
    /// `dir` when continuing one (whose files are then never opened again).
    first: u64,
    /// Files are created only if absent (continuing a directory: nothing is truncated).
    create_new: bool,
}

impl Trajectory {
    /// Files in `dir` (an existing directory), `tr`: velodyne -> cam0; each segment's file
    /// is created at its first pose.
    pub fn new(dir: &Path, tr: &Matrix4<f64>) -> Trajectory {
        Trajectory {
            dir: dir.to_path_buf(),
            tr: *tr,
            open: Vec::new(),
            current: None,
            first: 0,
            create_new: false,
        }
    }

    /// As [`Trajectory::new`], and creates segment 0's `poses.txt` now: a path that cannot
    /// be written fails before any sweep is tracked.
    pub fn create(dir: &Path, tr: &Matrix4<f64>) -> Result<Trajectory> {
        let mut t = Trajectory::new(dir, tr);
        t.open_segment(0)?;
        Ok(t)
    }

    /// As [`Trajectory::create`] in a directory that may hold an earlier run's trajectory
    /// files: they are kept, and this run's segment `N` goes to the file of segment
    /// `first + N`, where `first` is one above the highest file there (0 when there is
    /// none). A restarted tracker thus continues the numbering instead of truncating
    /// `poses.txt`; every file is created only if absent.
    pub fn continuing(dir: &Path, tr: &Matrix4<f64>) -> Result<Trajectory> {
        let mut t = Trajectory::new(dir, tr);
        t.first = next_free_segment(dir)?;
        t.create_new = true;
        t.open_segment(0)?;
        Ok(t)
    }

    /// File number of the run's segment 0 (see [`Trajectory::continuing`]).
    pub fn first_file_segment(&self) -> u64 {
        self.first
    }

    /// Appends the pose to its segment's file in one unbuffered write ([`LineFile`]): once
    /// this returns, the line is in the kernel's hands and survives a kill of the process.
    pub fn push(&mut self, rec: &PoseRecord) -> Result<()> {
        let k = match self.current {
            Some((seg, k)) if seg == rec.segment => k,
            _ => self.open_segment(rec.segment)?,
        };
        let (n, w) = &mut self.open[k];
        // One write of a line formatted on the stack; a write that fails part-way (a full
        // disk) is cut back, so the file ends on a whole line.
        w.append_pose(&kitti::velo_to_cam(&rec.pose.to_homogeneous(), &self.tr))?;
        *n += 1;
        Ok(())
    }

    /// The files so far, in segment order, with their pose counts.
    pub fn written(&self) -> Written {
        Written {
            files: self
                .open
                .iter()
                .map(|(n, f)| (f.path().to_path_buf(), *n))
                .collect(),
        }
    }

    fn open_segment(&mut self, segment: u64) -> Result<usize> {
        let path = segment_file(&self.dir, self.first + segment);
        let k = match self.open.iter().position(|(_, f)| f.path() == path) {
            Some(k) => k,
            None => {
                let f = std::fs::OpenOptions::new()
                    .write(true)
                    .create(true)
                    .truncate(!self.create_new)
                    .create_new(self.create_new)
                    .open(&path)
                    .map_err(|e| Error::io(&path, e))?;
                let f = LineFile::new(f, &path)?;
                self.open.push((0, f));
                self.open.len() - 1
            }
        };
        self.current = Some((segment, k));
        Ok(k)
    }
}

/// One above the highest segment file (`poses.txt`, `poses_segN.txt`) in `dir`; 0 when it
/// holds none.
fn next_free_segment(dir: &Path) -> Result<u64> {
    let mut next = 0;
    for entry in std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))? {
        let name = entry.map_err(|e| Error::io(dir, e))?.file_name();
        let seg = match name.to_str() {
            Some("poses.txt") => Some(0),
            Some(n) => n
                .strip_prefix("poses_seg")
                .and_then(|n| n.strip_suffix(".txt"))
                .and_then(|n| n.parse::<u64>().ok()),
            None => None,
        };
        if let Some(s) = seg {
            next = next.max(s + 1);
        }
    }
    Ok(next)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn pose(x: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(x, 0.5 * x, -x),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 0.01 * x),
        )
    }

    #[test]
    fn every_pose_reaches_its_segment_file_in_order() {
        let dir = tempfile::tempdir().unwrap();
        let tr = kitti::default_tr();
        let mut q = Queue::new();
        // More poses than the queue holds: the producer must wait, never drop.
        let n = 3 * QUEUE as u64;
        let (stalls, written) = write_in_background(&mut q, dir.path(), &tr, |p| {
            for i in 0..n {
                let segment = u64::from(i >= 2 * QUEUE as u64);
                p.send(PoseRecord {
                    segment,
                    seq: i,
                    pose: pose(i as f64),
                });
            }
            p.stalls()
        });
        let written = written.unwrap();
        let s0 = segment_file(dir.path(), 0);
        let s1 = segment_file(dir.path(), 1);
        assert_eq!(
            written.files,
            vec![(s0.clone(), 2 * QUEUE as u64), (s1.clone(), QUEUE as u64)]
        );
        let a = kitti::read_poses(&s0).unwrap();
        let b = kitti::read_poses(&s1).unwrap();
        for (i, m) in a.iter().chain(&b).enumerate() {
            let want = kitti::velo_to_cam(&pose(i as f64).to_homogeneous(), &tr);
            assert!((m - want).abs().max() < 1e-12, "pose {i}");
        }
        eprintln!("{stalls} stalls");
    }

    #[test]
    fn an_unwritable_directory_is_reported_and_the_producer_never_blocks() {
        let tr = kitti::default_tr();
        let mut q = Queue::new();
        let missing = Path::new("/nonexistent/houghlo-writer-test");
        let (sent, written) = write_in_background(&mut q, missing, &tr, |p| {
            for i in 0..(2 * QUEUE as u64) {
                p.send(PoseRecord {
                    segment: 0,
                    seq: i,
                    pose: pose(0.0),
                });
            }
            2 * QUEUE
        });
        assert_eq!(sent, 2 * QUEUE);
        let err = written.unwrap_err().to_string();
        assert!(err.contains("houghlo-writer-test/poses.txt"), "{err}");
    }

    #[test]
    fn continuing_a_directory_keeps_an_earlier_run_and_numbers_after_it() {
        let tr = kitti::default_tr();
        let dir = tempfile::tempdir().unwrap();
        let rec = |segment, x| PoseRecord {
            segment,
            seq: 0,
            pose: pose(x),
        };
        // An empty directory: the run starts at poses.txt, as `create` does.
        let mut t = Trajectory::continuing(dir.path(), &tr).unwrap();
        assert_eq!(t.first_file_segment(), 0);
        t.push(&rec(0, 1.0)).unwrap();
        t.push(&rec(0, 2.0)).unwrap();
        drop(t);
        let first = std::fs::read_to_string(segment_file(dir.path(), 0)).unwrap();
        assert_eq!(first.lines().count(), 2);
        std::fs::write(segment_file(dir.path(), 2), "kept\n").unwrap();
        // A restart: segment 0 of the new run goes after the highest file (2), its segment
        // 1 after that; nothing earlier is truncated.
        let mut t = Trajectory::continuing(dir.path(), &tr).unwrap();
        assert_eq!(t.first_file_segment(), 3);
        t.push(&rec(0, 3.0)).unwrap();
        t.push(&rec(1, 4.0)).unwrap();
        assert_eq!(
            t.written().files,
            vec![
                (segment_file(dir.path(), 3), 1),
                (segment_file(dir.path(), 4), 1)
            ]
        );
        assert_eq!(
            std::fs::read_to_string(segment_file(dir.path(), 0)).unwrap(),
            first
        );
        assert_eq!(
            std::fs::read_to_string(segment_file(dir.path(), 2)).unwrap(),
            "kept\n"
        );
    }
}
