//! The LiDAR side (`houghlo publish`): fills each sweep straight into a loaned
//! shared-memory sample, sends it, notifies the sweep event, and paces the stream.
//!
//! Pacing (`PublishOptions::rate_hz`):
//! - `> 0`: one sweep every `1 / rate` s (deadline based; when late it sends at once and
//!   does not burst to catch up). The publisher never waits for the tracker: when the
//!   tracker is slower, the newest sweep replaces the queued one (safe overflow) and the
//!   tracker counts the gap.
//! - `0`: as fast as the tracker keeps up, with an in-flight window of one sweep: the next
//!   sweep is read into its sample while the tracker works, then sent as soon as the pose
//!   of the previous sweep arrives (event wake-up, no polling). Nothing is skipped. When no
//!   tracker is connected, or no pose comes within `pose_timeout`, it sends anyway.
//!
//! Poses arriving meanwhile give the end-to-end latency (sweep sent -> pose received).
//!
//! Sweeps come from any [`SweepSource`] (`crate::io::source`: a KITTI sequence, the
//! simulator); each is filled straight into its loaned sample, and so are its per-point
//! times when the source has them (raw sweeps: `SweepSource::fill_times`), into the time
//! block behind the points (layout: [`super::messages`]).

use std::time::{Duration, Instant};

use iceoryx2::port::listener::ListenerWaitError;

use super::channel::Endpoints;
use super::ipc_err;
use super::messages::*;
use crate::io::source::SweepSource;
use crate::{RawPoint, Result};

#[derive(Clone, Debug)]
/// How [`publish`] paces and labels the sweeps it sends.
pub struct PublishOptions {
    /// Sweeps per second; 0 = as fast as the tracker keeps up (see module docs).
    pub rate_hz: f64,
    /// Start over after the last frame (the first sweep of each pass is flagged
    /// `SWEEP_DISCONTINUITY`: a new track segment).
    pub looping: bool,
    /// Wait until a sweep subscriber is connected before the first sweep.
    pub wait_for_subscriber: bool,
    /// Rate 0: longest wait for the previous sweep's pose.
    pub pose_timeout: Duration,
    /// The sensor id every sweep header carries.
    pub sensor_id: u32,
    /// Stop after this many sweeps in total (with `looping`, across passes).
    pub max_sweeps: Option<u64>,
}

impl Default for PublishOptions {
    fn default() -> Self {
        PublishOptions {
            rate_hz: 10.0,
            looping: false,
            wait_for_subscriber: true,
            pose_timeout: Duration::from_secs(2),
            sensor_id: 0,
            max_sweeps: None,
        }
    }
}

/// What a publishing run did.
#[derive(Clone, Debug, Default)]
pub struct PublishReport {
    /// Sweeps sent.
    pub sent: u64,
    /// Passes over the source begun (more than one with `looping`).
    pub passes: u64,
    /// Sweeps with more points than `capacity.max_points` (truncated).
    pub truncated: u64,
    /// Sweeps from which non-finite points were dropped.
    pub cleaned: u64,
    /// Sweeps sent with per-point times.
    pub timed: u64,
    /// Sweeps the source could not read, sent empty with `SWEEP_UNREADABLE`.
    pub unreadable: u64,
    /// Sweeps whose source gave times that did not pair with its points (sent without).
    pub untimed: u64,
    /// Rate 0: sends that went ahead without the previous pose (timeout).
    pub pose_timeouts: u64,
    /// Poses received for this run's sweeps.
    pub poses: u64,
    /// Sweep -> pose latency of each received pose (ms; the first 65,536).
    pub latency_ms: Vec<f64>,
    /// The tracker's `Odometry::push` time of each received pose (ms).
    pub odometry_ms: Vec<f64>,
    /// Highest sweep seq the tracker reported as skipped in total.
    pub skipped_by_tracker: u64,
    /// Time spent waiting in `send` + `notify` (ms), max over the run: shows that the
    /// publisher never blocks on a slow tracker.
    pub max_send_ms: f64,
    /// The run ended on SIGINT/SIGTERM.
    pub interrupted: bool,
}

#[derive(Clone, Debug, PartialEq)]
/// What a publishing run reports as it goes (its `Display` is the log line).
pub enum PublishEvent {
    /// Waiting for a sweep subscriber before the first sweep.
    WaitingForSubscriber {
        /// The sweep service's name.
        service: String,
    },
    /// Publishing begins.
    Ready {
        /// Shared memory per publisher (bytes).
        shm_bytes: usize,
    },
    /// A sweep holds more points than `capacity.max_points`; the excess is cut off.
    Truncated {
        /// The sweep's sequence number.
        seq: u64,
        /// The points the source gives.
        points: usize,
    },
    /// The previous sweep's pose is late; the next sweep goes anyway.
    PoseTimeout {
        /// The sequence number of the sweep whose pose is missing.
        seq: u64,
    },
    /// The source's per-point times do not pair with its points; the sweep goes without
    /// times.
    TimesDropped {
        /// The sweep's sequence number.
        seq: u64,
        /// Per-point times the source gives.
        times: usize,
        /// Points the sweep holds.
        points: usize,
    },
}

impl std::fmt::Display for PublishEvent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PublishEvent::WaitingForSubscriber { service } => {
                write!(
                    f,
                    "waiting for a subscriber on `{service}` (--no-wait to skip)"
                )
            }
            PublishEvent::Ready { shm_bytes } => write!(
                f,
                "ready: publishing (about {:.1} MB of shared memory per publisher)",
                *shm_bytes as f64 / 1e6
            ),
            PublishEvent::Truncated { seq, points } => write!(
                f,
                "sweep seq {seq}: {points} points exceed capacity.max_points, truncated"
            ),
            PublishEvent::PoseTimeout { seq } => {
                write!(
                    f,
                    "no pose for sweep seq {seq} in time, sending the next anyway"
                )
            }
            PublishEvent::TimesDropped { seq, times, points } => write!(
                f,
                "sweep seq {seq}: the source gave {times} per-point times for {points} \
                 points, sent without times"
            ),
        }
    }
}

/// Publishes the frames of `source` on `ep` (see the module docs for pacing).
pub fn publish(
    ep: &Endpoints,
    source: &mut dyn SweepSource,
    opts: &PublishOptions,
    events: &mut dyn FnMut(PublishEvent),
) -> Result<PublishReport> {
    if source.is_empty() {
        return Err(crate::Error::Input("the sweep source has no frames".into()));
    }
    ep.ensure_sole(super::channel::Role::LidarPublisher)?;
    let publisher = ep.sweep_publisher()?;
    let notifier = ep.sweep_notifier()?;
    let mut poses = PoseTap::new(ep)?;
    let mut report = PublishReport {
        latency_ms: Vec::with_capacity(1 << 16),
        odometry_ms: Vec::with_capacity(1 << 16),
        ..PublishReport::default()
    };
    if opts.wait_for_subscriber && !ep.tracker_ready() {
        events(PublishEvent::WaitingForSubscriber {
            service: ep.names.sweeps.clone(),
        });
        while !ep.tracker_ready() {
            std::thread::sleep(Duration::from_millis(10));
            if stop_requested(ep) {
                report.interrupted = true;
                return Ok(report);
            }
        }
    }
    events(PublishEvent::Ready {
        shm_bytes: ep.sweep_publisher_shm_bytes(),
    });

    let period = (opts.rate_hz > 0.0).then(|| Duration::from_secs_f64(1.0 / opts.rate_hz));
    let start_wall = wall_ns();
    let mut next_send = Instant::now();
    let mut seq: u64 = 0;
    let mut awaiting: Option<u64> = None;
    'passes: loop {
        for i in 0..source.len() {
            if opts.max_sweeps.is_some_and(|m| report.sent >= m) {
                break 'passes;
            }
            let n = source.points_in(i);
            let take = n.as_ref().map_or(0, |&n| n.min(ep.max_points));
            // Room for the points and their times: whether the source has times is known
            // only after `fill`, and the chunk is preallocated for the largest sample anyway.
            let mut sample = publisher
                .loan_slice_uninit(take + time_block_len(take))
                .map_err(|e| ipc_err("loan sweep sample", e))?;
            // SAFETY: the payload is a chunk of an mmap'ed POSIX shared-memory segment: its
            // bytes are initialised as far as this process is concerned (zero-filled by the
            // kernel, later holding earlier samples), and every bit pattern is a valid f32,
            // so viewing `[MaybeUninit<[f32; 4]>]` as `[[f32; 4]]` (same layout) is sound. It
            // lets the source read file bytes straight into the sample (no zeroing pass).
            let buf: &mut [RawPoint] = unsafe {
                let p = sample.payload_mut();
                std::slice::from_raw_parts_mut(p.as_mut_ptr().cast::<RawPoint>(), p.len())
            };
            let read = n.and_then(|n| {
                let filled = source.fill(i, &mut buf[..take])?;
                Ok((n, filled, source.fill_times(i, times_mut(buf, take, take))?))
            });
            let mut flags = 0;
            let (n, filled, times) = match read {
                Ok(r) => r,
                Err(e) => {
                    // Sent empty and flagged rather than skipped: the tracker answers it
                    // `rejected` with the odometry's prediction, as `replay` does, so pose
                    // `seq` stays frame `seq` of the window (a gap would shift every later
                    // pose against the ground truth) and the trajectory equals replay's.
                    tracing::warn!(
                        "sweep seq {seq} could not be read, sent empty (rejected by the \
                         tracker), publishing goes on: {e}"
                    );
                    report.unreadable += 1;
                    flags |= SWEEP_UNREADABLE;
                    (0, crate::io::source::Filled::default(), None)
                }
            };
            let timed = match times {
                Some(t) if t == filled.kept => true,
                Some(t) => {
                    // Times that do not pair with the points would deskew the wrong points.
                    report.untimed += 1;
                    events(PublishEvent::TimesDropped {
                        seq,
                        times: t,
                        points: filled.kept,
                    });
                    false
                }
                None => false,
            };
            report.timed += timed as u64;
            if n > take {
                flags |= SWEEP_TRUNCATED;
                report.truncated += 1;
                events(PublishEvent::Truncated { seq, points: n });
            }
            if filled.cleaned {
                flags |= SWEEP_CLEANED;
                report.cleaned += 1;
            }
            if i == 0 && report.passes > 0 {
                flags |= SWEEP_DISCONTINUITY;
            }
            *sample.user_header_mut() = SweepHeader {
                seq,
                stamp_ns: source.stamp_ns(i),
                sent_ns: 0,
                point_count: filled.kept as u32,
                sensor_id: opts.sensor_id,
                flags,
                time_count: if timed { filled.kept as u32 } else { 0 },
                times_at: if timed { take as u32 } else { 0 },
                reserved: 0,
            };
            // SAFETY: all elements are initialised (see above; `fill` wrote the first `kept`
            // of them, `fill_times` the time block, the rest hold earlier bytes of the
            // segment).
            let mut sample = unsafe { sample.assume_init() };

            // Pacing: wait (on pose events, which also measures latency) until it is time.
            let interrupted = match period {
                Some(p) => {
                    let r = poses.wait_until(ep, next_send, None, start_wall, &mut report);
                    let now = Instant::now();
                    next_send = if now > next_send + p {
                        now
                    } else {
                        next_send + p
                    };
                    r
                }
                None => match awaiting {
                    Some(prev) if ep.sweep_subscribers() > 0 => {
                        let deadline = Instant::now() + opts.pose_timeout;
                        let r = poses.wait_until(ep, deadline, Some(prev), start_wall, &mut report);
                        if !r && poses.last_seq.is_none_or(|s| s < prev) {
                            report.pose_timeouts += 1;
                            events(PublishEvent::PoseTimeout { seq: prev });
                        }
                        r
                    }
                    _ => stop_requested(ep),
                },
            };
            if interrupted {
                report.interrupted = true;
                break 'passes;
            }
            let t = Instant::now();
            sample.user_header_mut().sent_ns = wall_ns();
            sample.send().map_err(|e| ipc_err("send sweep", e))?;
            notifier.notify().map_err(|e| ipc_err("notify sweep", e))?;
            report.max_send_ms = report.max_send_ms.max(t.elapsed().as_secs_f64() * 1e3);
            awaiting = Some(seq);
            report.sent += 1;
            seq += 1;
        }
        report.passes += 1;
        if report.passes == 1 && report.unreadable == source.len() as u64 {
            return Err(crate::Error::Input(format!(
                "{}: no sweep could be read (the first error is logged above)",
                source.describe()
            )));
        }
        if !opts.looping {
            break;
        }
    }
    // Collect the last pose (latency of the final sweep), unless nobody listens.
    if let Some(last) = awaiting
        && ep.sweep_subscribers() > 0
        && !report.interrupted
    {
        let deadline = Instant::now() + opts.pose_timeout;
        poses.wait_until(ep, deadline, Some(last), start_wall, &mut report);
    }
    Ok(report)
}

/// Whether the run should end: a stop request ([`crate::shutdown`]), or iceoryx2's own
/// SIGINT/SIGTERM flag where its handler saw the signal (then recorded as a request, since
/// reading iceoryx2's flag clears it).
fn stop_requested(ep: &Endpoints) -> bool {
    if crate::shutdown::requested() {
        return true;
    }
    let iceoryx_saw_it = matches!(
        ep.node.wait(Duration::ZERO),
        Err(iceoryx2::node::NodeWaitFailure::TerminationRequest)
    );
    if iceoryx_saw_it {
        crate::shutdown::request();
    }
    iceoryx_saw_it
}

/// The publisher's view of the pose stream (for rate-0 pacing and latency).
struct PoseTap {
    source: super::board::PoseSource,
    listener: iceoryx2::port::listener::Listener<iceoryx2::prelude::ipc::Service>,
    last_seq: Option<u64>,
}

impl PoseTap {
    fn new(ep: &Endpoints) -> Result<PoseTap> {
        Ok(PoseTap {
            source: super::board::PoseSource::open(ep)?,
            listener: ep.pose_listener()?,
            last_seq: None,
        })
    }

    fn drain(&mut self, ep: &Endpoints, start_wall: u64, report: &mut PublishReport) {
        let last_seq = &mut self.last_seq;
        let r = self.source.drain(ep, |p| {
            // Only poses of sweeps this run sent (a pose stream may carry older ones).
            if p.sweep_sent_ns >= start_wall {
                let now = wall_ns();
                // Bounded: the first 65,536 poses give the figures; no growth after that.
                if report.latency_ms.len() < report.latency_ms.capacity() {
                    report
                        .latency_ms
                        .push(now.saturating_sub(p.sweep_sent_ns) as f64 * 1e-6);
                    report.odometry_ms.push(p.odometry_ms as f64);
                }
                report.poses += 1;
                report.skipped_by_tracker = report.skipped_by_tracker.max(p.skipped_total);
                *last_seq = Some(last_seq.map_or(p.seq, |s| s.max(p.seq)));
            }
            true
        });
        // A broken pose channel only costs the pacing and the latency figures.
        if let Err(e) = r {
            tracing::warn!("pose tap: {e}");
        }
    }

    /// Blocks on pose events until `deadline`, or until a pose for `seq` arrived when
    /// given. Returns true when interrupted by SIGINT/SIGTERM.
    fn wait_until(
        &mut self,
        ep: &Endpoints,
        deadline: Instant,
        seq: Option<u64>,
        start_wall: u64,
        report: &mut PublishReport,
    ) -> bool {
        loop {
            self.drain(ep, start_wall, report);
            if seq.is_some_and(|s| self.last_seq.is_some_and(|l| l >= s)) {
                return false;
            }
            let now = Instant::now();
            if now >= deadline {
                return false;
            }
            // The tracker vanished: nobody will answer.
            if seq.is_some() && ep.sweep_subscribers() == 0 {
                return false;
            }
            // Wake at the latest every `shutdown::POLL` to notice a stop request and a
            // vanished tracker. A wait interrupted by a signal (SIGCONT included) is only an
            // early wake: the request, not the interruption, ends the run.
            let step = (deadline - now).min(crate::shutdown::POLL);
            match self.listener.timed_wait(|_| {}, step) {
                Ok(_) | Err(ListenerWaitError::InterruptSignal) => {}
                Err(e) => {
                    tracing::warn!("pose listener: {e:?}");
                    return true;
                }
            }
            if stop_requested(ep) {
                return true;
            }
        }
    }
}
