//! The back end on a thread of its own, so that verifying a candidate (a global vote) or
//! optimising the pose graph never holds up the odometry.
//!
//! ```text
//! odometry thread                          back-end thread (lowest CPU priority)
//!   observe(sweep, odom, points)
//!     gate: due as a keyframe?   --------->  LoopClosure::keyframe: store, candidates,
//!     copy into a free message   <---------    verify, optimise; the message comes back
//! ```
//!
//! The two threads pass a fixed set of messages back and forth (each holds a keyframe's
//! points, sized once from `capacity.max_points`), so a hand-over allocates nothing. When
//! every message is with the back end, [`Backpressure`] decides: `Wait` (offline replay:
//! every keyframe is processed, in order, so the result is the one the same back end
//! gives on the caller's thread) or `Drop` (a live sensor: the keyframe is skipped and
//! counted, the next due sweep is offered instead). The back end's threads run at the
//! lowest priority (Linux: nice 19), so on a 2-core computer the odometry keeps the cores
//! it needs and the back end takes what is left.

use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;
use std::time::Instant;

use serde::Serialize;

use super::LoopClosure;
use super::keyframes::Spacing;
use crate::cloud::Point;
use crate::config::Config;
use crate::geometry::Pose;
use crate::{Error, Pool, Result};

/// Messages in flight between the two threads: one being processed, one queued.
const MESSAGES: usize = 2;

/// What [`Background::observe`] does with a due keyframe when every message is with the
/// back end.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Backpressure {
    /// Wait for the back end: every keyframe is processed (offline).
    Wait,
    /// Skip the keyframe and count it (live: the odometry never waits).
    Drop,
}

/// The odometry thread's side of the hand-over: counts and the time it spent in
/// [`Background::observe`].
#[derive(Clone, Debug, Default, Serialize)]
pub struct Handover {
    /// Sweeps observed.
    pub sweeps: u64,
    /// Keyframes handed to the back end.
    pub keyframes_sent: u64,
    /// Due keyframes skipped because the back end was busy (`Backpressure::Drop`).
    pub keyframes_dropped: u64,
    /// Time (ms) spent in `observe`, in all.
    pub total_ms: f64,
    /// The longest single call (ms).
    pub max_ms: f64,
}

/// A keyframe on its way to the back end.
struct Message {
    sweep: usize,
    odom: Pose,
    travelled: f64,
    points: Vec<Point>,
}

/// The back end running on its own thread (see the module documentation).
pub struct Background {
    to_back: Option<SyncSender<Message>>,
    free: Receiver<Message>,
    worker: Option<JoinHandle<LoopClosure>>,
    policy: Backpressure,
    capacity: usize,
    spacing: Spacing,
    last_odom: Option<Pose>,
    last_keyframe: Option<Pose>,
    travelled: f64,
    handover: Handover,
}

impl Background {
    /// Builds the back end of `cfg` (`[loop]`; everything allocated now, on this thread)
    /// and starts its thread. Its verifying registration runs on a pool of `threads`
    /// threads of its own at the lowest priority.
    pub fn spawn(cfg: &Config, policy: Backpressure) -> Result<Background> {
        let l = &cfg.r#loop;
        let pool = Pool::background(cfg.threads)?;
        let mut lc = LoopClosure::with_pool(cfg, pool.clone())?;
        let (to_back, inbox) = sync_channel::<Message>(MESSAGES);
        let (to_free, free) = sync_channel::<Message>(MESSAGES);
        let capacity = cfg.capacity.max_points;
        for _ in 0..MESSAGES {
            let m = Message {
                sweep: 0,
                odom: Pose::identity(),
                travelled: 0.0,
                points: Vec::with_capacity(capacity),
            };
            to_free.send(m).expect("the free list holds every message");
        }
        let worker = std::thread::Builder::new()
            .name("houghlo-loop".into())
            .spawn(move || {
                // The loop runs on one of the pool's own threads: the verification's
                // parallel stages then hand nothing through rayon's injector queue, which
                // allocates (see `crate::pool`), and this launcher only waits.
                pool.install(move || {
                    while let Ok(m) = inbox.recv() {
                        lc.keyframe(m.sweep, &m.odom, m.travelled, &m.points);
                        // The odometry side may be gone (finishing): then the message is
                        // dropped with the channel.
                        let _ = to_free.send(m);
                    }
                    lc
                })
            })
            .map_err(|e| Error::Input(format!("cannot start the loop-closure thread: {e}")))?;
        Ok(Background {
            to_back: Some(to_back),
            free,
            worker: Some(worker),
            policy,
            capacity,
            spacing: Spacing::new(l),
            last_odom: None,
            last_keyframe: None,
            travelled: 0.0,
            handover: Handover::default(),
        })
    }

    /// Takes one sweep's odometry pose and voxelised points (sensor frame, as
    /// `Odometry::last_cloud`), as [`LoopClosure::observe`] does, and hands it to the back
    /// end when it is due as a keyframe. Allocates nothing.
    pub fn observe(&mut self, sweep: usize, odom: &Pose, points: &[Point]) {
        let start = Instant::now();
        if let Some(last) = self.last_odom {
            self.travelled += (odom.translation.vector - last.translation.vector).norm();
        }
        self.last_odom = Some(*odom);
        self.handover.sweeps += 1;
        if self.spacing.is_due(self.last_keyframe.as_ref(), odom) {
            let message = match self.policy {
                Backpressure::Wait => self.free.recv().ok(),
                Backpressure::Drop => self.free.try_recv().ok(),
            };
            match (message, &self.to_back) {
                (Some(mut m), Some(tx)) => {
                    m.sweep = sweep;
                    m.odom = *odom;
                    m.travelled = self.travelled;
                    m.points.clear();
                    let n = points.len().min(self.capacity);
                    m.points.extend_from_slice(&points[..n]);
                    if tx.send(m).is_ok() {
                        self.last_keyframe = Some(*odom);
                        self.handover.keyframes_sent += 1;
                    }
                }
                _ => self.handover.keyframes_dropped += 1,
            }
        }
        let ms = start.elapsed().as_secs_f64() * 1e3;
        self.handover.total_ms += ms;
        self.handover.max_ms = self.handover.max_ms.max(ms);
    }

    /// Waits for the back end to process every keyframe handed to it and returns it, with
    /// the hand-over's counts.
    pub fn finish(mut self) -> Result<(LoopClosure, Handover)> {
        drop(self.to_back.take());
        let worker = self.worker.take().expect("finish runs once");
        let mut lc = worker
            .join()
            .map_err(|_| Error::Input("the loop-closure thread panicked".into()))?;
        lc.report.handover = Some(self.handover.clone());
        Ok((lc, self.handover.clone()))
    }
}

impl Drop for Background {
    fn drop(&mut self) {
        // Closing the channel ends the back end's loop; its thread is joined so that none
        // outlives the owner.
        drop(self.to_back.take());
        if let Some(w) = self.worker.take() {
            let _ = w.join();
        }
    }
}
