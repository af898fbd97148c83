//! The odometry service (`houghlo track`): wakes on the sweep event (WaitSet, no polling),
//! runs [`Odometry::push`] on each sample where it lies in shared memory, releases it and
//! publishes one [`PoseMsg`] per sweep with an event.
//!
//! Per-sweep rules ([`Tracker::handle`], transport-free so it is unit-tested):
//! - the header is validated against the sample ([`validate_sweep`]); a malformed sweep is
//!   not given to the odometry but still answered, with `STATUS_REJECTED` and the reason;
//! - a sweep whose stamp is not after the segment's previous one, or more than
//!   `input.max_gap` after it, is not given to the odometry and answered
//!   `STATUS_REJECTED` (`stamp_not_increasing`, `stamp_gap`): the rule every file source
//!   is held to when it opens (`crate::io::source::check_stamps`);
//! - a sweep with a per-point time farther from its stamp than `input.max_point_time` is
//!   answered `STATUS_REJECTED` (`point_time_out_of_range`), as `pipeline::run` rejects it;
//! - a sweep the publisher could not read (`SWEEP_UNREADABLE`) goes to the odometry empty,
//!   as in `replay`: answered `STATUS_REJECTED` with the prediction, the segment goes on;
//! - per-point times (`time_count > 0`) go to the odometry with the points (`Sweep::times`,
//!   read in place from the sample's time block), so a raw sweep is deskewed; the pose
//!   reports how (`PoseMsg::deskew`);
//! - non-finite points are the only thing that is copied: a dirty sweep is compacted into
//!   a buffer preallocated for `capacity.max_points` (counted in `cleaned_points`), its
//!   times with it (so they stay paired with their points); a clean sweep goes to the
//!   odometry untouched;
//! - a sweep whose `seq` does not increase, or that carries `SWEEP_DISCONTINUITY`, starts a
//!   new segment (the odometry is reset: new world frame); a gap in `seq` counts skipped
//!   sweeps (the newest sweep won in the subscriber queue).
//!
//! Every `reap_interval` (1 s) dead nodes are reaped; a publisher that vanished is
//! reported, and the tracker waits for the next one.
//!
//! Allocations per sweep: run the loop inside [`Tracker::in_pool`] (the ports are made on
//! the odometry's pool thread, so `push` hands no job across threads). After
//! `TrackOptions::warmup` sweeps every sweep is counted with the [`crate::eval::alloc`] counters
//! (`houghlo track` writes them to `track.json`): receive -> push -> release allocates
//! nothing (a test asserts 0); publishing the pose on the stream costs the one 48-byte box
//! that iceoryx2 0.10 makes in every `loan` (`ChunkMutSharedState`) and frees in `send`,
//! while the newest-pose blackboard (`ipc.pose_output = "latest"`) allocates nothing (a
//! test asserts 0 for the whole receive -> push -> publish path).

use std::time::Duration;

use iceoryx2::identifiers::UniquePublisherId;
use iceoryx2::prelude::*;

use super::channel::Endpoints;
use super::ipc_err;
use super::messages::*;
use crate::io::pose_writer::PoseRecord;
use crate::odometry::Odometry;
use crate::odometry::deskew::Deskewed;
use crate::{Config, RawPoint, Result, Sweep};

/// What the tracker tells its user (the CLI prints these).
#[derive(Clone, Debug, PartialEq)]
pub enum TrackEvent {
    /// Ports are up; sweeps are awaited.
    Ready {
        /// The service prefix the tracker listens under.
        prefix: String,
    },
    /// A new segment begins with sweep `seq`.
    NewSegment {
        /// The segment's number (0-based).
        segment: u64,
        /// The sequence number of the segment's first sweep.
        seq: u64,
        /// The sweep comes from a publisher other than the previous sweep's.
        new_publisher: bool,
    },
    /// Sweeps skipped right before `seq` (the tracker was slower than the sensor).
    Skipped {
        /// The sequence number of the sweep after the gap.
        seq: u64,
        /// Sweeps skipped.
        count: u64,
    },
    /// A received sweep is not given to the odometry; its pose message says `rejected`.
    Rejected {
        /// The sweep's sequence number.
        seq: u64,
        /// Why it is rejected.
        reason: Reject,
    },
    /// Non-finite points are dropped from a sweep before the odometry sees it.
    Cleaned {
        /// The sweep's sequence number.
        seq: u64,
        /// Points dropped.
        points: u32,
    },
    /// The number of sweep publishers dropped; this tracker reaped `reaped` dead nodes (any
    /// process creating a node also reaps dead ones, so 0 does not prove a clean exit).
    PublisherGone {
        /// Sweep publishers still connected.
        remaining: usize,
        /// Dead nodes this tracker reaped.
        reaped: u64,
    },
    /// A sweep publisher connected.
    PublisherJoined {
        /// Sweep publishers connected.
        publishers: usize,
    },
}

impl std::fmt::Display for TrackEvent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            TrackEvent::Ready { prefix } => write!(f, "ready: waiting for sweeps on `{prefix}`"),
            TrackEvent::NewSegment {
                segment,
                seq,
                new_publisher,
            } => write!(
                f,
                "segment {segment} starts at sweep seq {seq}{}",
                if *new_publisher {
                    " (new publisher)"
                } else {
                    ""
                }
            ),
            TrackEvent::Skipped { seq, count } => {
                write!(
                    f,
                    "skipped {count} sweep(s) before seq {seq} (odometry slower than the sensor)"
                )
            }
            TrackEvent::Rejected { seq, reason } => {
                write!(f, "rejected sweep seq {seq}: {reason}")
            }
            TrackEvent::Cleaned { seq, points } => {
                write!(f, "sweep seq {seq}: dropped {points} non-finite point(s)")
            }
            TrackEvent::PublisherGone { remaining, reaped } => {
                if *reaped > 0 {
                    write!(
                        f,
                        "publisher gone (dead, reaped {reaped} node(s)); {remaining} left, waiting for a publisher"
                    )
                } else {
                    write!(
                        f,
                        "publisher gone (left, or dead and reaped by another process); \
                         {remaining} left, waiting for a publisher"
                    )
                }
            }
            TrackEvent::PublisherJoined { publishers } => {
                write!(f, "publisher joined ({publishers} now)")
            }
        }
    }
}

/// Totals over a tracker's life.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct TrackCounts {
    /// Poses published.
    pub poses: u64,
    /// Heap allocations after the warm-up sweeps (`None` without the counting allocator):
    /// receive -> validate -> push -> release (ours), and the pose publish (iceoryx2 0.10's
    /// `loan` boxes one 48-byte shared state per sample, freed by `send`: one per sweep).
    pub allocs_receive_push: Option<u64>,
    /// Heap allocations of the pose publish after the warm-up sweeps (`None` without the counting
    /// allocator).
    pub allocs_publish: Option<u64>,
    /// Sweeps after warm-up whose receive -> push allocated at all.
    pub sweeps_allocating: u64,
    /// Sweeps given to the odometry.
    pub accepted: u64,
    /// Accepted sweeps that came with per-point times.
    pub timed: u64,
    /// Accepted sweeps the odometry deskewed (with the motion prior or the measured one).
    pub deskewed: u64,
    /// Sweeps the tracker never saw (gaps in `seq` within a segment).
    pub skipped: u64,
    /// Sweeps rejected ([`Reject`]).
    pub rejected: u64,
    /// Non-finite points dropped from accepted sweeps.
    pub cleaned_points: u64,
    /// Track segments begun.
    pub segments: u64,
    /// Sweep publishers that left or died.
    pub publishers_lost: u64,
}

/// Options of [`Tracker::run`].
#[derive(Clone, Debug)]
pub struct TrackOptions {
    /// Stop after this many poses.
    pub count: Option<u64>,
    /// Extra time per sweep while holding the sample (testing a slow odometry).
    pub delay: Duration,
    /// How often dead nodes are reaped and publishers counted.
    pub reap_interval: Duration,
    /// Sweeps before allocations are counted.
    pub warmup: u64,
}

impl Default for TrackOptions {
    fn default() -> Self {
        TrackOptions {
            count: None,
            delay: Duration::ZERO,
            reap_interval: Duration::from_secs(1),
            warmup: 5,
        }
    }
}

/// Per-sweep state of the odometry service.
pub struct Tracker {
    odometry: Odometry,
    max_points: usize,
    /// Compaction buffers for sweeps with non-finite points (capacity `max_points`): the
    /// finite points and their times.
    clean: Vec<RawPoint>,
    clean_times: Vec<f32>,
    last_seq: Option<u64>,
    /// Stamp of the segment's last sweep with a valid stamp (the reference of the next).
    last_stamp: Option<u64>,
    /// `input.max_gap` (ns).
    max_gap_ns: u64,
    last_pose: nalgebra::Isometry3<f64>,
    segment: u64,
    /// Totals over the tracker's life.
    pub counts: TrackCounts,
}

impl Tracker {
    /// A tracker with the odometry of `cfg` and buffers for `capacity.max_points` points; errors
    /// when `cfg` is invalid.
    pub fn new(cfg: &Config) -> Result<Tracker> {
        Ok(Tracker {
            odometry: Odometry::new(cfg)?,
            max_points: cfg.capacity.max_points,
            clean: Vec::with_capacity(cfg.capacity.max_points),
            clean_times: Vec::with_capacity(cfg.capacity.max_points),
            last_seq: None,
            last_stamp: None,
            max_gap_ns: (cfg.input.max_gap * 1e9).round() as u64,
            last_pose: nalgebra::Isometry3::identity(),
            segment: 0,
            counts: TrackCounts::default(),
        })
    }

    /// Runs `f` on a thread of the odometry's pool. Open the iceoryx2 ports and call
    /// [`Tracker::run`] inside it: the ports never leave that thread (they are not `Send`),
    /// and every `push` then runs inline, allocating nothing (see `Odometry::push`).
    pub fn in_pool<R: Send>(&mut self, f: impl FnOnce(&mut Tracker) -> R + Send) -> R {
        let pool = self.odometry.pool();
        pool.install(|| f(self))
    }

    /// Handles one received sweep (header + the sample's points, as they lie in shared
    /// memory) and returns the pose message to publish. `new_publisher`: the sample comes
    /// from a different publisher than the previous one. `hold` runs after the odometry,
    /// while the points are still borrowed (used to simulate a slow odometry).
    pub fn handle(
        &mut self,
        h: &SweepHeader,
        payload: &[RawPoint],
        new_publisher: bool,
        events: &mut dyn FnMut(TrackEvent),
        hold: &mut dyn FnMut(),
    ) -> PoseMsg {
        let mut msg = PoseMsg {
            seq: h.seq,
            stamp_ns: h.stamp_ns,
            sweep_sent_ns: h.sent_ns,
            ..PoseMsg::default()
        };
        if new_publisher {
            msg.flags |= POSE_NEW_PUBLISHER;
        }
        self.follow_sequence(h, new_publisher, &mut msg, events);
        match validate_sweep(h, payload.len(), self.max_points) {
            Ok(_) if let Some(reason) = self.stamp_fault(h, &msg) => {
                msg.set_pose(&self.last_pose);
                self.reject(h.seq, reason, &mut msg, events);
            }
            Err(reason) => {
                msg.set_pose(&self.last_pose);
                self.reject(h.seq, reason, &mut msg, events);
            }
            Ok(_) if h.flags & SWEEP_UNREADABLE != 0 => {
                // As `replay` does with a sweep it cannot read: the odometry gets it empty,
                // so its pose is the prediction and the motion model sees the time pass;
                // the trajectory stays the one `replay` writes for the same files.
                let est = self.odometry.push(&Sweep::new(h.seq, h.stamp_ns, &[]));
                msg.set_estimate(&est);
                self.last_pose = est.pose;
                self.reject(h.seq, Reject::Unreadable, &mut msg, events);
            }
            Ok(layout) => {
                let (points, times) = (layout.points(payload), layout.times(payload));
                match times.and_then(|t| self.odometry.point_time_fault(t)) {
                    Some(time) => {
                        msg.set_pose(&self.last_pose);
                        // `as` saturates: a time of any size gives a valid count.
                        let reason = Reject::PointTimeOutOfRange {
                            time_us: (time as f64 * 1e6) as i64,
                            max_us: (self.odometry.max_point_time() as f64 * 1e6) as i64,
                        };
                        self.reject(h.seq, reason, &mut msg, events);
                    }
                    None => self.track(h, points, times, &mut msg, events, hold),
                }
            }
        }
        self.counts.poses += 1;
        msg.skipped_total = self.counts.skipped;
        msg.rejected_total = self.counts.rejected;
        msg
    }

    /// The stamp rule of every source (`input.max_gap`, as `check_stamps` holds the file
    /// sources to): within a segment, a sweep's stamp must be after the previous one's and
    /// at most `max_gap` (times one plus the sweeps skipped between them) later. A sweep
    /// that breaks it is rejected; a gap's stamp becomes the reference of the next sweep
    /// (the stream goes on from there), a stamp that goes back does not.
    fn stamp_fault(&mut self, h: &SweepHeader, msg: &PoseMsg) -> Option<Reject> {
        let fault = match self.last_stamp {
            Some(prev) if h.stamp_ns <= prev => {
                return Some(Reject::StampNotIncreasing {
                    stamp_ns: h.stamp_ns,
                    prev_ns: prev,
                });
            }
            Some(prev) => {
                let max_ns = self
                    .max_gap_ns
                    .saturating_mul(1 + msg.skipped_before as u64);
                let gap_ns = h.stamp_ns - prev;
                (gap_ns > max_ns).then_some(Reject::StampGap { gap_ns, max_ns })
            }
            None => None,
        };
        self.last_stamp = Some(h.stamp_ns);
        fault
    }

    /// Marks `msg` rejected for `reason` and counts it.
    fn reject(
        &mut self,
        seq: u64,
        reason: Reject,
        msg: &mut PoseMsg,
        events: &mut dyn FnMut(TrackEvent),
    ) {
        self.counts.rejected += 1;
        msg.status = STATUS_REJECTED;
        msg.reject = reason.code();
        events(TrackEvent::Rejected { seq, reason });
    }

    /// Segment bookkeeping of a sweep by its `seq`: a sweep whose `seq` does not increase,
    /// or that carries `SWEEP_DISCONTINUITY`, starts a new segment (the odometry is reset);
    /// a gap counts skipped sweeps.
    fn follow_sequence(
        &mut self,
        h: &SweepHeader,
        new_publisher: bool,
        msg: &mut PoseMsg,
        events: &mut dyn FnMut(TrackEvent),
    ) {
        let restart = match self.last_seq {
            None => true,
            Some(last) => h.seq <= last || h.flags & SWEEP_DISCONTINUITY != 0,
        };
        if restart {
            if self.last_seq.is_some() {
                self.segment += 1;
                self.odometry.reset();
            }
            self.counts.segments += 1;
            self.last_pose = nalgebra::Isometry3::identity();
            self.last_stamp = None;
            msg.flags |= POSE_NEW_SEGMENT;
            events(TrackEvent::NewSegment {
                segment: self.segment,
                seq: h.seq,
                new_publisher,
            });
        } else if let Some(last) = self.last_seq {
            let gap = h.seq - last - 1;
            if gap > 0 {
                self.counts.skipped += gap;
                msg.skipped_before = gap.min(u32::MAX as u64) as u32;
                events(TrackEvent::Skipped {
                    seq: h.seq,
                    count: gap,
                });
            }
        }
        self.last_seq = Some(h.seq);
        msg.segment = self.segment;
    }

    /// Runs the odometry on a validated sweep's points (and times, one per point). Non-finite
    /// points are the only thing copied: a dirty sweep is compacted into the preallocated
    /// buffers, its times with it.
    fn track(
        &mut self,
        h: &SweepHeader,
        points: &[RawPoint],
        times: Option<&[f32]>,
        msg: &mut PoseMsg,
        events: &mut dyn FnMut(TrackEvent),
        hold: &mut dyn FnMut(),
    ) {
        let dirty = points.iter().filter(|p| !is_finite_point(p)).count();
        let (points, times): (&[RawPoint], Option<&[f32]>) = if dirty == 0 {
            (points, times)
        } else {
            // count <= max_points = the buffers' capacity: this never reallocates.
            self.clean.clear();
            self.clean_times.clear();
            match times {
                Some(t) => {
                    for (p, &t) in points.iter().zip(t).filter(|(p, _)| is_finite_point(p)) {
                        self.clean.push(*p);
                        self.clean_times.push(t);
                    }
                }
                None => self
                    .clean
                    .extend(points.iter().filter(|p| is_finite_point(p)).copied()),
            }
            msg.cleaned_points = dirty as u32;
            self.counts.cleaned_points += dirty as u64;
            events(TrackEvent::Cleaned {
                seq: h.seq,
                points: dirty as u32,
            });
            (&self.clean, times.map(|_| &self.clean_times[..]))
        };
        let sweep = Sweep::new(h.seq, h.stamp_ns, points);
        let sweep = match times {
            Some(t) => sweep.with_times(t),
            None => sweep,
        };
        let est = self.odometry.push(&sweep);
        hold();
        msg.points = points.len() as u32;
        msg.set_estimate(&est);
        self.last_pose = est.pose;
        self.counts.accepted += 1;
        self.counts.timed += times.is_some() as u64;
        self.counts.deskewed += (est.health.deskew != Deskewed::No) as u64;
    }

    /// The pose of the last handled sweep as a record for a trajectory file (a rejected
    /// sweep repeats the segment's last pose).
    pub fn last_record(&self) -> PoseRecord {
        PoseRecord {
            segment: self.segment,
            seq: self.last_seq.unwrap_or(0),
            pose: self.last_pose,
        }
    }

    /// Serves sweeps on `ep` until `opts.count` poses were published or a stop is requested
    /// ([`crate::shutdown`]; also iceoryx2's SIGINT/SIGTERM flag, where its handler sees the
    /// signal): within [`crate::shutdown::POLL`] of the request, or after the sweep in
    /// flight.
    /// `poses` gets every pose before it is published (e.g. [`Trajectory::push`], so a
    /// pose any listener saw is on disk); its error ends the run, that pose unpublished.
    /// It runs on the service thread: an allocating `poses` shows in `allocs_publish`.
    ///
    /// [`Trajectory::push`]: crate::io::pose_writer::Trajectory::push
    pub fn run(
        &mut self,
        ep: &Endpoints,
        opts: &TrackOptions,
        events: &mut dyn FnMut(TrackEvent),
        poses: &mut dyn FnMut(PoseRecord) -> Result<()>,
    ) -> Result<()> {
        let counting = crate::eval::alloc::is_installed();
        if counting {
            self.counts.allocs_receive_push = Some(0);
            self.counts.allocs_publish = Some(0);
        }
        ep.ensure_sole(super::channel::Role::Tracker)?;
        let subscriber = ep.sweep_subscriber()?;
        let listener = ep.sweep_listener()?;
        let output = ep.pose_output();
        let pose_pub = match output.stream() {
            true => Some(ep.pose_publisher()?),
            false => None,
        };
        let pose_board = match output.latest() {
            true => Some(super::board::PoseBoardWriter::create(ep)?),
            false => None,
        };
        let pose_notifier = ep.pose_notifier()?;
        let waitset = WaitSetBuilder::new()
            .create::<ipc::Service>()
            .map_err(|e| ipc_err("create waitset", e))?;
        let sweep_guard = waitset
            .attach_notification(&listener)
            .map_err(|e| ipc_err("attach sweep listener", e))?;
        let tick_guard = waitset
            .attach_interval(opts.reap_interval)
            .map_err(|e| ipc_err("attach reap interval", e))?;
        events(TrackEvent::Ready {
            prefix: ep.names.sweeps.clone(),
        });

        let mut publishers = ep.sweep_publishers();
        let mut last_origin: Option<UniquePublisherId> = None;
        let mut failure: Option<crate::Error> = None;
        let delay = opts.delay;
        let mut hold = move || {
            if !delay.is_zero() {
                std::thread::sleep(delay);
            }
        };

        let mut on_wake = |id: WaitSetAttachmentId<ipc::Service>| {
            if id.has_event_from(&tick_guard) {
                let reaped = ep.reap_dead_nodes();
                let now = ep.sweep_publishers();
                if now < publishers {
                    self.counts.publishers_lost += (publishers - now) as u64;
                    events(TrackEvent::PublisherGone {
                        remaining: now,
                        reaped,
                    });
                } else if now > publishers {
                    events(TrackEvent::PublisherJoined { publishers: now });
                }
                publishers = now;
            }
            if id.has_event_from(&sweep_guard) {
                // Consume the notifications, then every queued sample (in order).
                if let Err(e) = listener.try_wait(|_| {}) {
                    failure = Some(ipc_err("sweep listener", e));
                    return CallbackProgression::Stop;
                }
                loop {
                    let a0 = crate::eval::alloc::snapshot();
                    let sample = match subscriber.receive() {
                        Ok(Some(s)) => s,
                        Ok(None) => break,
                        Err(e) => {
                            failure = Some(ipc_err("receive sweep", e));
                            return CallbackProgression::Stop;
                        }
                    };
                    let origin = sample.origin();
                    let new_publisher = last_origin.is_some_and(|o| o != origin);
                    if last_origin != Some(origin) {
                        // A publisher that lives shorter than one reap interval must still
                        // be counted, or its death would go unnoticed.
                        let now = ep.sweep_publishers();
                        if now > publishers {
                            publishers = now;
                            events(TrackEvent::PublisherJoined { publishers: now });
                        }
                    }
                    last_origin = Some(origin);
                    let mut msg = self.handle(
                        sample.user_header(),
                        sample.payload(),
                        new_publisher,
                        events,
                        &mut hold,
                    );
                    // Release the shared-memory sample before answering.
                    drop(sample);
                    let a1 = crate::eval::alloc::snapshot();
                    if let Err(e) = poses(self.last_record()) {
                        failure = Some(e);
                        return CallbackProgression::Stop;
                    }
                    msg.pose_sent_ns = wall_ns();
                    if let Some(board) = &pose_board {
                        board.update(msg);
                    }
                    if let Some(Err(e)) = pose_pub.as_ref().map(|p| p.send_copy(msg)) {
                        failure = Some(ipc_err("send pose", e));
                        return CallbackProgression::Stop;
                    }
                    if let Err(e) = pose_notifier.notify() {
                        failure = Some(ipc_err("notify pose", e));
                        return CallbackProgression::Stop;
                    }
                    if counting && self.counts.poses > opts.warmup {
                        let a2 = crate::eval::alloc::snapshot();
                        let ours = a1.since(&a0).allocs;
                        let c = &mut self.counts;
                        c.allocs_receive_push = c.allocs_receive_push.map(|t| t + ours);
                        c.allocs_publish = c.allocs_publish.map(|t| t + a2.since(&a1).allocs);
                        c.sweeps_allocating += (ours > 0) as u64;
                    }
                    // A stop request ends the loop after the sweep in flight was answered.
                    if opts.count.is_some_and(|n| self.counts.poses >= n)
                        || crate::shutdown::requested()
                    {
                        return CallbackProgression::Stop;
                    }
                }
            }
            CallbackProgression::Continue
        };
        let run = super::wait_until_stopped(&waitset, &mut on_wake);
        if let Some(e) = failure {
            return Err(e);
        }
        run
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hdr(seq: u64, count: u32) -> SweepHeader {
        SweepHeader {
            seq,
            stamp_ns: seq * 100_000_000,
            point_count: count,
            ..Default::default()
        }
    }

    fn cloud(n: usize) -> Vec<RawPoint> {
        (0..n)
            .map(|i| [i as f32 * 0.1 + 5.0, (i % 7) as f32, 0.5, 0.1])
            .collect()
    }

    fn tracker() -> Tracker {
        Tracker::new(&Config::default()).unwrap()
    }

    #[test]
    fn gaps_are_counted_and_restarts_begin_segments() {
        let mut t = tracker();
        let pts = cloud(100);
        let mut ev = Vec::new();
        let push = |t: &mut Tracker, seq, newp, ev: &mut Vec<TrackEvent>| {
            t.handle(&hdr(seq, 100), &pts, newp, &mut |e| ev.push(e), &mut || {})
        };
        let a = push(&mut t, 0, false, &mut ev);
        assert_eq!(a.flags & POSE_NEW_SEGMENT, POSE_NEW_SEGMENT);
        push(&mut t, 1, false, &mut ev);
        let c = push(&mut t, 4, false, &mut ev);
        let r = t.last_record();
        assert_eq!((r.segment, r.seq), (0, 4));
        assert_eq!((c.skipped_before, c.skipped_total, c.segment), (2, 2, 0));
        let d = push(&mut t, 0, true, &mut ev);
        assert_eq!(d.segment, 1);
        assert_eq!(d.flags, POSE_NEW_SEGMENT | POSE_NEW_PUBLISHER);
        assert_eq!(d.skipped_before, 0);
        assert_eq!(t.counts.segments, 2);
        assert_eq!(t.last_record().segment, 1);
        assert!(ev.contains(&TrackEvent::Skipped { seq: 4, count: 2 }));
    }

    #[test]
    fn overlong_count_is_rejected_and_answered() {
        let mut t = tracker();
        let pts = cloud(10);
        let mut ev = Vec::new();
        let m = t.handle(&hdr(0, 11), &pts, false, &mut |e| ev.push(e), &mut || {});
        assert_eq!(m.status, STATUS_REJECTED);
        assert_eq!(Reject::name(m.reject), "count_above_len");
        assert_eq!(m.rejected_total, 1);
        assert!(
            matches!(ev[1], TrackEvent::Rejected { seq: 0, .. }),
            "{ev:?}"
        );
        // The next good sweep continues the segment.
        let m = t.handle(&hdr(1, 10), &pts, false, &mut |_| {}, &mut || {});
        assert_ne!(m.status, STATUS_REJECTED);
        assert_eq!((m.segment, m.points, m.rejected_total), (0, 10, 1));
    }

    #[test]
    fn non_finite_points_are_cleaned_and_counted() {
        let mut t = tracker();
        let mut pts = cloud(50);
        pts[3][0] = f32::NAN;
        pts[7][2] = f32::INFINITY;
        let m = t.handle(&hdr(0, 50), &pts, false, &mut |_| {}, &mut || {});
        assert_eq!((m.points, m.cleaned_points), (48, 2));
        assert_eq!(t.counts.cleaned_points, 2);
    }

    /// A raw simulated sweep whose every 10th point is non-finite: the tracker drops those
    /// points' times with them, so the odometry gets exactly what a caller who cleaned both
    /// gives it (a time left behind would shift every later time onto another point).
    #[cfg(feature = "sim")]
    #[test]
    fn times_of_non_finite_points_are_dropped_with_them() {
        let spec = crate::sim::SimSpec {
            frames: Some(4),
            ..crate::sim::SimSpec::default()
        }
        .raw(true);
        let mut sim = crate::sim::Simulator::new(&spec).unwrap();
        let cfg = Config::default();
        let mut t = Tracker::new(&cfg).unwrap();
        let mut reference = Odometry::new(&cfg).unwrap();
        let mut pts = Vec::new();
        for i in 0..sim.len() {
            sim.sweep_into(i, &mut pts);
            let times = sim.times().to_vec();
            let n = pts.len();
            assert_eq!(times.len(), n);
            for p in pts.iter_mut().step_by(10) {
                p[2] = f32::NAN;
            }
            let mut payload = pts.clone();
            payload.resize(n + time_block_len(n), [0.0; 4]);
            times_mut(&mut payload, n, n).copy_from_slice(&times);
            let h = SweepHeader {
                time_count: n as u32,
                times_at: n as u32,
                stamp_ns: sim.stamp_ns(i),
                ..hdr(i as u64, n as u32)
            };
            let m = t.handle(&h, &payload, false, &mut |_| {}, &mut || {});

            let (kept, kept_times): (Vec<RawPoint>, Vec<f32>) = pts
                .iter()
                .zip(&times)
                .filter(|(p, _)| is_finite_point(p))
                .map(|(p, t)| (*p, *t))
                .unzip();
            let e = reference.push(&Sweep::new(h.seq, h.stamp_ns, &kept).with_times(&kept_times));
            assert_eq!(
                (m.points, m.cleaned_points),
                (kept.len() as u32, n.div_ceil(10) as u32)
            );
            assert_eq!(m.matrix(), e.pose.to_homogeneous(), "sweep {i}");
            assert_eq!(m.deskewed(), e.health.deskew, "sweep {i}");
            if i >= 2 {
                assert_ne!(m.deskewed(), Deskewed::No, "sweep {i}: a velocity is known");
            }
        }
        assert_eq!(t.counts.timed, 4);
        assert!(t.counts.deskewed >= 2, "{:?}", t.counts);
    }

    #[test]
    fn bad_time_block_is_rejected_and_the_segment_goes_on() {
        let mut t = tracker();
        let mut pts = cloud(12);
        pts.resize(12 + time_block_len(12), [0.0; 4]);
        let timed = |seq, at| SweepHeader {
            time_count: 12,
            times_at: at,
            ..hdr(seq, 12)
        };
        let m = t.handle(&timed(0, 11), &pts, false, &mut |_| {}, &mut || {});
        assert_eq!(Reject::name(m.reject), "times_overlap_points");
        let m = t.handle(&timed(1, 13), &pts, false, &mut |_| {}, &mut || {});
        assert_eq!(Reject::name(m.reject), "times_outside_sample");
        assert_eq!((m.status, m.deskew), (STATUS_REJECTED, 0));
        let m = t.handle(&timed(2, 12), &pts, false, &mut |_| {}, &mut || {});
        assert_ne!(m.status, STATUS_REJECTED);
        assert_eq!((m.segment, m.rejected_total, m.points), (0, 2, 12));
        assert_eq!((t.counts.timed, t.counts.accepted), (1, 1));
    }

    #[test]
    fn unreadable_sweep_is_rejected_with_the_prediction_and_the_segment_goes_on() {
        let mut t = tracker();
        let pts = cloud(200);
        for seq in 0..3 {
            t.handle(&hdr(seq, 200), &pts, false, &mut |_| {}, &mut || {});
        }
        let mut reference = Odometry::new(&Config::default()).unwrap();
        for seq in 0..3 {
            reference.push(&Sweep::new(seq, seq * 100_000_000, &pts));
        }
        let want = reference.push(&Sweep::new(3, 300_000_000, &[]));
        let mut h = hdr(3, 0);
        h.flags = SWEEP_UNREADABLE;
        let mut ev = Vec::new();
        let m = t.handle(&h, &[], false, &mut |e| ev.push(e), &mut || {});
        assert_eq!(
            (m.status, Reject::name(m.reject)),
            (STATUS_REJECTED, "unreadable")
        );
        assert_eq!((m.segment, m.rejected_total, m.skipped_total), (0, 1, 0));
        assert_eq!(m.matrix(), want.pose.to_homogeneous());
        assert!(ev.contains(&TrackEvent::Rejected {
            seq: 3,
            reason: Reject::Unreadable
        }));
        let m = t.handle(&hdr(4, 200), &pts, false, &mut |_| {}, &mut || {});
        assert_ne!(m.status, STATUS_REJECTED);
        assert_eq!((m.segment, t.counts.accepted, t.counts.rejected), (0, 4, 1));
    }

    #[test]
    fn stamps_that_go_back_or_jump_are_rejected_and_the_segment_goes_on() {
        let mut cfg = Config::default();
        cfg.input.max_gap = 1.0;
        let mut t = Tracker::new(&cfg).unwrap();
        let pts = cloud(100);
        let at = |seq, stamp_ns| SweepHeader {
            stamp_ns,
            ..hdr(seq, 100)
        };
        let mut ev = Vec::new();
        let mut push = |t: &mut Tracker, h: SweepHeader| {
            t.handle(&h, &pts, false, &mut |e| ev.push(e), &mut || {})
        };
        push(&mut t, at(0, 1_000_000_000));
        push(&mut t, at(1, 1_100_000_000));
        // Back, and the same stamp again: rejected, the reference stays.
        let m = push(&mut t, at(2, 1_050_000_000));
        assert_eq!(Reject::name(m.reject), "stamp_not_increasing");
        let m = push(&mut t, at(3, 1_100_000_000));
        assert_eq!(Reject::name(m.reject), "stamp_not_increasing");
        let m = push(&mut t, at(4, 1_200_000_000));
        assert_eq!((m.status != STATUS_REJECTED, m.segment), (true, 0));
        // A jump of 5 s (input.max_gap = 1 s): rejected; the stream goes on from it.
        let m = push(&mut t, at(5, 6_200_000_000));
        assert_eq!(Reject::name(m.reject), "stamp_gap");
        let m = push(&mut t, at(6, 6_300_000_000));
        assert_ne!(m.status, STATUS_REJECTED);
        // Two skipped sweeps allow three gaps.
        let m = push(&mut t, at(9, 8_800_000_000));
        assert_ne!(m.status, STATUS_REJECTED, "{}", Reject::name(m.reject));
        assert_eq!((m.segment, m.rejected_total), (0, 3));
        assert_eq!((t.counts.rejected, t.counts.accepted), (3, 5));
        // A new segment starts its own stamps.
        let mut h = at(10, 100);
        h.flags = SWEEP_DISCONTINUITY;
        let m = push(&mut t, h);
        assert_eq!((m.segment, m.status != STATUS_REJECTED), (1, true));
    }

    #[test]
    fn per_point_times_beyond_the_max_point_time_are_rejected_and_the_segment_goes_on() {
        let mut t = tracker();
        let n = 40;
        let timed = |seq, scale: f32| {
            let mut pts = cloud(n);
            pts.resize(n + time_block_len(n), [0.0; 4]);
            let times: Vec<f32> = (0..n)
                .map(|i| (i as f32 / n as f32 - 0.5) * 0.1 * scale)
                .collect();
            times_mut(&mut pts, n, n).copy_from_slice(&times);
            let h = SweepHeader {
                time_count: n as u32,
                times_at: n as u32,
                ..hdr(seq, n as u32)
            };
            (h, pts)
        };
        let (h, p) = timed(0, 1.0);
        let m = t.handle(&h, &p, false, &mut |_| {}, &mut || {});
        assert_ne!(m.status, STATUS_REJECTED);
        // Nanoseconds in a seconds field.
        let (h, p) = timed(1, 1e9);
        let m = t.handle(&h, &p, false, &mut |_| {}, &mut || {});
        assert_eq!(Reject::name(m.reject), "point_time_out_of_range");
        let (h, p) = timed(2, 1.0);
        let m = t.handle(&h, &p, false, &mut |_| {}, &mut || {});
        assert_ne!(m.status, STATUS_REJECTED);
        assert_eq!((m.segment, t.counts.rejected, t.counts.timed), (0, 1, 2));
    }

    #[test]
    fn discontinuity_flag_starts_a_segment() {
        let mut t = tracker();
        let pts = cloud(20);
        t.handle(&hdr(0, 20), &pts, false, &mut |_| {}, &mut || {});
        let mut h = hdr(1, 20);
        h.flags = SWEEP_DISCONTINUITY;
        let m = t.handle(&h, &pts, false, &mut |_| {}, &mut || {});
        assert_eq!(m.segment, 1);
        assert_eq!(m.matrix(), nalgebra::Matrix4::identity());
    }
}
