//! Wire types of the iceoryx2 services and the checks a received sweep must pass.
//!
//! Both types are `#[repr(C)]`, free of pointers and padding-explicit, and carry a versioned
//! type name: iceoryx2 checks compatibility by type name + size + alignment only, so a
//! layout change must bump the `V<n>` in the name (and the service prefix `houghlo/v<n>`).
//!
//! # Version 3 (`houghlo::SweepHeaderV2`, `houghlo::PoseV3`, prefix `houghlo/v3`)
//!
//! The pose says which translation direction a degenerate sweep could not observe and
//! where its motion along it came from (`PoseMsg::weak_axis`, `PoseMsg::weak_source`);
//! the sweep layout is version 2's:
//!
//! A sweep sample may carry per-point times for deskew. The payload stays a slice of
//! [`RawPoint`] (so the tracker hands the points to the odometry where they lie), of up to
//! `max_points + max_points.div_ceil(4)` elements ([`sweep_slice_len`]). A sample is laid
//! out as
//!
//! ```text
//! element 0 .. point_count                   the points (x, y, z, reflectance)
//! element times_at .. times_at + ceil(n / 4) the times, 4 f32 per element (n = time_count)
//! ```
//!
//! (`houghlo publish` loans room for the source's points and their times and puts the
//! block right behind the room for the points, so a sweep it cleaned leaves a gap), and
//! time `k` is `payload[times_at..].as_flattened()[k]` ([`SweepLayout::times`]):
//! seconds from `stamp_ns`, as [`crate::Sweep::times`]. `time_count` is 0 (no times: a
//! motion-compensated sweep) or `point_count`; [`validate_sweep`] rejects a time block that
//! overlaps the points, leaves the sample or has another count. The pose message reports
//! how the sweep was deskewed (`PoseMsg::deskew`).
//!
//! # A process of an older version
//!
//! - On the default prefixes (`houghlo/v1`, `houghlo/v2` there, `houghlo/v3` here) the
//!   services are different ones: a V3 tracker never sees a V2 publisher's sweeps, and the
//!   reverse.
//! - On a prefix both are given explicitly (`--prefix`), iceoryx2 refuses to open the
//!   service whose types differ (`PublishSubscribeOpenError::IncompatibleTypes`): the
//!   process that comes second fails at start with an error saying that a service of
//!   another houghlo wire version exists on the prefix (see `channel::Endpoints::open`).
//!   Nothing of one version is ever read as the other.

use iceoryx2::prelude::ZeroCopySend;
use nalgebra::{Isometry3, Matrix4};

use crate::RawPoint;
use crate::odometry::deskew::Deskewed;
use crate::odometry::{PoseEstimate, Status, WeakSource};

/// `SweepHeader::flags`: the source had more points than `capacity.max_points`; the first
/// `max_points` (sensor order) were sent.
pub const SWEEP_TRUNCATED: u32 = 1;
/// `SweepHeader::flags`: the publisher dropped non-finite points before sending.
pub const SWEEP_CLEANED: u32 = 1 << 1;
/// `SweepHeader::flags`: this sweep does not continue the previous one (the source
/// restarted or looped): the tracker starts a new segment.
pub const SWEEP_DISCONTINUITY: u32 = 1 << 2;

/// `SweepHeader::flags`: the publisher could not read this sweep (an unreadable or
/// truncated file; its log names the file and the reason) and sends it with no points:
/// the tracker answers it `rejected` ([`Reject::Unreadable`]) with the odometry's
/// prediction, so sweep `seq` still gets pose `seq`.
pub const SWEEP_UNREADABLE: u32 = 1 << 3;

/// User header of a sweep sample; the payload is a slice of `[f32; 4]`: the first
/// `point_count` are the sweep's points (x, y, z in metres, reflectance), followed, when
/// `time_count > 0`, by a block of per-point times at `times_at` (see the module docs).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("houghlo::SweepHeaderV2")]
pub struct SweepHeader {
    /// Publisher's sweep counter: +1 per sweep sent; a restarted publisher starts again.
    pub seq: u64,
    /// Acquisition time (ns, sensor clock / dataset time).
    pub stamp_ns: u64,
    /// Wall clock (ns since the UNIX epoch) right before the send, for latency figures.
    pub sent_ns: u64,
    /// Points of the sweep: the first `point_count` elements of the payload.
    pub point_count: u32,
    /// Which sensor (several LiDARs may share a prefix in the future).
    pub sensor_id: u32,
    /// `SWEEP_*` bits.
    pub flags: u32,
    /// Per-point times in the sample: 0 (none) or `point_count`.
    pub time_count: u32,
    /// Payload element where the time block starts (4 times per element), at or after
    /// `point_count`; ignored when `time_count` is 0.
    pub times_at: u32,
    /// Unused, written as 0: pads the header to a multiple of its alignment.
    pub reserved: u32,
}

/// Payload elements (`[f32; 4]`) a block of `times` per-point times takes.
#[inline]
pub const fn time_block_len(times: usize) -> usize {
    times.div_ceil(4)
}

/// Payload elements of the largest sweep sample: `max_points` points and their times.
#[inline]
pub const fn sweep_slice_len(max_points: usize) -> usize {
    max_points + time_block_len(max_points)
}

/// The `count` times of a block starting at element `at` of `payload`, for writing (the
/// publisher). Panics when the block does not fit, as slicing does.
pub fn times_mut(payload: &mut [RawPoint], at: usize, count: usize) -> &mut [f32] {
    &mut payload[at..at + time_block_len(count)].as_flattened_mut()[..count]
}

/// `PoseMsg::status` for a sweep that was rejected (see `PoseMsg::reject`); the transform is
/// the segment's last pose for a malformed sample, the odometry's prediction for a sweep
/// the publisher could not read ([`SWEEP_UNREADABLE`]).
pub const STATUS_REJECTED: u8 = 255;

/// `PoseMsg::flags`: first pose of a new segment (world frame = this sweep).
pub const POSE_NEW_SEGMENT: u8 = 1;
/// `PoseMsg::flags`: the sweep came from a publisher other than the previous sweep's.
pub const POSE_NEW_PUBLISHER: u8 = 1 << 1;

/// One pose per received sweep, in order.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, ZeroCopySend)]
#[type_name("houghlo::PoseV3")]
pub struct PoseMsg {
    /// `SweepHeader::seq` of the sweep this pose belongs to.
    pub seq: u64,
    /// `SweepHeader::stamp_ns` of the sweep.
    pub stamp_ns: u64,
    /// Track segment (0-based): a restarted or looped source starts a new one, with its own
    /// world frame.
    pub segment: u64,
    /// `SweepHeader::sent_ns` of the sweep (echoed for end-to-end latency).
    pub sweep_sent_ns: u64,
    /// Wall clock (ns since the UNIX epoch) right before the pose was sent.
    pub pose_sent_ns: u64,
    /// Sweeps the tracker never saw (gaps in `seq` within a segment), total so far.
    pub skipped_total: u64,
    /// Sweeps rejected as malformed, total so far.
    pub rejected_total: u64,
    /// Pose of this sweep in the segment's world frame (= its first sweep), velodyne
    /// convention, row-major 4x4 homogeneous.
    pub transform: [f64; 16],
    /// Time in `Odometry::push` (ms).
    pub odometry_ms: f32,
    /// Votes in the winning Hough bin ([`Health::peak_votes`](crate::Health::peak_votes)).
    pub peak_votes: u32,
    /// Peak votes over second peak votes ([`Health::peak_ratio`](crate::Health::peak_ratio)).
    pub peak_ratio: f32,
    /// Correspondences re-fitted from the peak.
    pub inliers: u32,
    /// RMS point-to-plane residual of the final ICP (m).
    pub icp_residual: f32,
    /// Hough votes dropped (bounded table full / outside its region).
    pub dropped_votes: u32,
    /// Points given to the odometry (after cleaning).
    pub points: u32,
    /// Non-finite points removed from this sweep by the tracker.
    pub cleaned_points: u32,
    /// Sweeps skipped right before this one (its `seq` gap).
    pub skipped_before: u32,
    /// `odometry::Status as u8` (0 ok, 1 recovered, 2 degenerate, 3 fallback) or
    /// [`STATUS_REJECTED`].
    pub status: u8,
    /// [`Reject`] code (0 = accepted).
    pub reject: u8,
    /// `POSE_*` bits.
    pub flags: u8,
    /// How the sweep was deskewed: [`Deskewed::code`] (0 no, 1 with the motion prior, 2
    /// with the motion measured on the sweep); 0 for a rejected sweep.
    pub deskew: u8,
    /// A degenerate sweep's weakest translation direction, unit, in its sensor frame
    /// (`Health::weak_axis`); zero when no direction was weak.
    pub weak_axis: [f32; 3],
    /// Where the motion along the weak direction came from: [`WeakSource::code`] (0 none,
    /// 1 the Hough vote: measured, 2 the motion prior: not measured).
    pub weak_source: u8,
    /// Zero; keeps the size a multiple of the alignment with no implicit padding.
    pub reserved: [u8; 3],
}

impl Default for PoseMsg {
    fn default() -> Self {
        PoseMsg {
            seq: 0,
            stamp_ns: 0,
            segment: 0,
            sweep_sent_ns: 0,
            pose_sent_ns: 0,
            skipped_total: 0,
            rejected_total: 0,
            transform: identity16(),
            odometry_ms: 0.0,
            peak_votes: 0,
            peak_ratio: 0.0,
            inliers: 0,
            icp_residual: 0.0,
            dropped_votes: 0,
            points: 0,
            cleaned_points: 0,
            skipped_before: 0,
            status: 0,
            reject: 0,
            flags: 0,
            deskew: 0,
            weak_axis: [0.0; 3],
            weak_source: 0,
            reserved: [0; 3],
        }
    }
}

fn identity16() -> [f64; 16] {
    let mut t = [0.0; 16];
    for i in 0..4 {
        t[i * 5] = 1.0;
    }
    t
}

/// Wire code of an odometry status. Exhaustive on purpose: a new `Status` variant must get
/// a code here (and a bump of the type name if the meaning of codes changes).
pub fn status_code(s: Status) -> u8 {
    match s {
        Status::Ok => 0,
        Status::Recovered => 1,
        Status::Degenerate => 2,
        Status::Fallback => 3,
    }
}

/// Name of a `PoseMsg::status` code.
pub fn status_name(code: u8) -> &'static str {
    match code {
        0 => "ok",
        1 => "recovered",
        2 => "degenerate",
        3 => "fallback",
        STATUS_REJECTED => "rejected",
        _ => "unknown",
    }
}

impl PoseMsg {
    /// The transform as a matrix (velodyne frame of this sweep -> segment world).
    pub fn matrix(&self) -> Matrix4<f64> {
        Matrix4::from_row_slice(&self.transform)
    }

    /// Fills transform, status and health from an odometry estimate.
    pub fn set_estimate(&mut self, e: &PoseEstimate) {
        self.set_pose(&e.pose);
        self.status = status_code(e.status);
        self.odometry_ms = e.latency_ms as f32;
        self.peak_votes = e.health.peak_votes;
        self.peak_ratio = e.health.peak_ratio;
        self.inliers = e.health.inliers;
        self.icp_residual = e.health.icp_residual;
        self.dropped_votes = e.health.dropped_votes;
        self.deskew = e.health.deskew.code();
        self.weak_axis = e.health.weak_axis;
        self.weak_source = e.health.weak_source.code();
    }

    /// `weak_source` as the odometry's value.
    pub fn weak(&self) -> WeakSource {
        WeakSource::from_code(self.weak_source)
    }

    /// `deskew` as the odometry's value (an unknown code reads as not deskewed).
    pub fn deskewed(&self) -> Deskewed {
        Deskewed::from_code(self.deskew)
    }

    /// Writes `pose` into `transform` (row-major 4x4 homogeneous).
    pub fn set_pose(&mut self, pose: &Isometry3<f64>) {
        let m = pose.to_homogeneous();
        for r in 0..4 {
            for c in 0..4 {
                self.transform[r * 4 + c] = m[(r, c)];
            }
        }
    }
}

/// Why a received sweep was not given to the odometry.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reject {
    /// `point_count` exceeds `capacity.max_points`.
    CountAboveMax {
        /// The sweep's `point_count`.
        count: u32,
        /// `capacity.max_points`.
        max: usize,
    },
    /// `point_count` exceeds the number of points the sample actually holds.
    CountAboveLen {
        /// The sweep's `point_count`.
        count: u32,
        /// Points the sample holds.
        len: usize,
    },
    /// `time_count` is neither 0 nor `point_count`.
    TimeCountMismatch {
        /// The sweep's `time_count`.
        times: u32,
        /// The sweep's `point_count`.
        points: u32,
    },
    /// The time block starts inside the points.
    TimesOverlapPoints {
        /// The sweep's `times_at`.
        at: u32,
        /// The sweep's `point_count`.
        points: u32,
    },
    /// The time block ends beyond the sample.
    TimesOutsideSample {
        /// The sweep's `times_at`.
        at: u32,
        /// The sweep's `time_count`.
        times: u32,
        /// Payload elements the sample holds.
        len: usize,
    },
    /// The publisher could not read the sweep ([`SWEEP_UNREADABLE`]).
    Unreadable,
    /// The stamp is not after the previous sweep's of the segment.
    StampNotIncreasing {
        /// The sweep's stamp (ns).
        stamp_ns: u64,
        /// The previous sweep's stamp (ns).
        prev_ns: u64,
    },
    /// The stamp is more than `input.max_gap` (times the sweeps skipped before it, plus
    /// one) after the previous sweep's.
    StampGap {
        /// The gap to the previous sweep's stamp (ns).
        gap_ns: u64,
        /// The largest gap allowed (ns).
        max_ns: u64,
    },
    /// A per-point time lies farther from the stamp than `input.max_point_time` (both in
    /// µs, saturated).
    PointTimeOutOfRange {
        /// The farthest per-point time from the stamp (µs).
        time_us: i64,
        /// `input.max_point_time` (µs).
        max_us: i64,
    },
}

impl Reject {
    /// Wire code (`PoseMsg::reject`); 0 means accepted.
    pub fn code(&self) -> u8 {
        match self {
            Reject::CountAboveMax { .. } => 1,
            Reject::CountAboveLen { .. } => 2,
            Reject::TimeCountMismatch { .. } => 3,
            Reject::TimesOverlapPoints { .. } => 4,
            Reject::TimesOutsideSample { .. } => 5,
            Reject::Unreadable => 6,
            Reject::StampNotIncreasing { .. } => 7,
            Reject::StampGap { .. } => 8,
            Reject::PointTimeOutOfRange { .. } => 9,
        }
    }

    /// Name of a wire code.
    pub fn name(code: u8) -> &'static str {
        match code {
            0 => "none",
            1 => "count_above_max",
            2 => "count_above_len",
            3 => "time_count_mismatch",
            4 => "times_overlap_points",
            5 => "times_outside_sample",
            6 => "unreadable",
            7 => "stamp_not_increasing",
            8 => "stamp_gap",
            9 => "point_time_out_of_range",
            _ => "unknown",
        }
    }
}

impl std::fmt::Display for Reject {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Reject::CountAboveMax { count, max } => write!(
                f,
                "header claims {count} points, above capacity.max_points = {max}"
            ),
            Reject::CountAboveLen { count, len } => write!(
                f,
                "header claims {count} points but the sample holds only {len}"
            ),
            Reject::TimeCountMismatch { times, points } => write!(
                f,
                "header claims {times} per-point times for {points} points (0 or one per point)"
            ),
            Reject::TimesOverlapPoints { at, points } => write!(
                f,
                "time block starts at element {at}, inside the {points} points"
            ),
            Reject::TimesOutsideSample { at, times, len } => write!(
                f,
                "time block of {times} times at element {at} ends beyond the sample of {len} \
                 elements"
            ),
            Reject::Unreadable => write!(
                f,
                "the publisher could not read this sweep (its log names the file); the pose \
                 is the odometry's prediction"
            ),
            Reject::StampNotIncreasing { stamp_ns, prev_ns } => write!(
                f,
                "stamp {:.9} s is not after the previous sweep's ({:.9} s)",
                *stamp_ns as f64 * 1e-9,
                *prev_ns as f64 * 1e-9
            ),
            Reject::StampGap { gap_ns, max_ns } => write!(
                f,
                "stamp is {:.3} s after the previous sweep's, more than input.max_gap allows \
                 ({:.3} s)",
                *gap_ns as f64 * 1e-9,
                *max_ns as f64 * 1e-9
            ),
            Reject::PointTimeOutOfRange { time_us, max_us } => write!(
                f,
                "a per-point time is {:.6} s from the stamp, more than input.max_point_time = \
                 {:.6} s (times in other units than the header says?)",
                *time_us as f64 * 1e-6,
                *max_us as f64 * 1e-6
            ),
        }
    }
}

/// Where a validated sweep lies in its sample ([`validate_sweep`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SweepLayout {
    /// Points at the front of the payload.
    pub points: usize,
    /// First element and length (in times) of the time block, when the sweep has times.
    pub times: Option<(usize, usize)>,
}

impl SweepLayout {
    /// The sweep's points in `payload` (the sample this layout was validated against).
    pub fn points<'a>(&self, payload: &'a [RawPoint]) -> &'a [RawPoint] {
        &payload[..self.points]
    }

    /// The sweep's per-point times in `payload`, when it has them.
    pub fn times<'a>(&self, payload: &'a [RawPoint]) -> Option<&'a [f32]> {
        self.times
            .map(|(at, n)| &payload[at..at + time_block_len(n)].as_flattened()[..n])
    }
}

/// Checks a sweep header against the sample it came with; returns where its points and
/// times lie. Never trusts `point_count`, `time_count` or `times_at` beyond what the sample
/// holds, so slicing with the layout cannot fail.
pub fn validate_sweep(
    h: &SweepHeader,
    payload_len: usize,
    max_points: usize,
) -> Result<SweepLayout, Reject> {
    let count = h.point_count as usize;
    if count > max_points {
        return Err(Reject::CountAboveMax {
            count: h.point_count,
            max: max_points,
        });
    }
    if count > payload_len {
        return Err(Reject::CountAboveLen {
            count: h.point_count,
            len: payload_len,
        });
    }
    let times = match h.time_count {
        0 => None,
        n if n != h.point_count => {
            return Err(Reject::TimeCountMismatch {
                times: n,
                points: h.point_count,
            });
        }
        n => {
            if h.times_at < h.point_count {
                return Err(Reject::TimesOverlapPoints {
                    at: h.times_at,
                    points: h.point_count,
                });
            }
            // u64: `times_at + ceil(n / 4)` cannot overflow, whatever the header says.
            let end = h.times_at as u64 + time_block_len(n as usize) as u64;
            if end > payload_len as u64 {
                return Err(Reject::TimesOutsideSample {
                    at: h.times_at,
                    times: n,
                    len: payload_len,
                });
            }
            Some((h.times_at as usize, n as usize))
        }
    };
    Ok(SweepLayout {
        points: count,
        times,
    })
}

/// Whether all coordinates of a point are finite (reflectance is not used for geometry).
#[inline]
pub fn is_finite_point(p: &RawPoint) -> bool {
    p[0].is_finite() && p[1].is_finite() && p[2].is_finite()
}

/// Wall clock in ns since the UNIX epoch (same clock in every process of the machine, so
/// differences across processes are latencies).
pub fn wall_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header(count: u32) -> SweepHeader {
        SweepHeader {
            point_count: count,
            ..Default::default()
        }
    }

    /// A header of `count` points with `times` times at element `at`.
    fn timed(count: u32, times: u32, at: u32) -> SweepHeader {
        SweepHeader {
            time_count: times,
            times_at: at,
            ..header(count)
        }
    }

    fn points(n: usize) -> SweepLayout {
        SweepLayout {
            points: n,
            times: None,
        }
    }

    #[test]
    fn count_within_sample_and_max_is_accepted() {
        assert_eq!(validate_sweep(&header(10), 10, 100), Ok(points(10)));
        assert_eq!(validate_sweep(&header(0), 0, 100), Ok(points(0)));
    }

    #[test]
    fn count_above_sample_length_is_rejected_with_reason() {
        let r = validate_sweep(&header(11), 10, 100).unwrap_err();
        assert_eq!(r, Reject::CountAboveLen { count: 11, len: 10 });
        assert_eq!(Reject::name(r.code()), "count_above_len");
        assert!(r.to_string().contains("holds only 10"), "{r}");
    }

    #[test]
    fn count_above_max_is_rejected_even_if_sample_is_larger() {
        let r = validate_sweep(&header(u32::MAX), usize::MAX, 200_000).unwrap_err();
        assert_eq!(
            r,
            Reject::CountAboveMax {
                count: u32::MAX,
                max: 200_000
            }
        );
    }

    #[test]
    fn time_block_after_the_points_is_accepted_and_read_back() {
        // 10 points, 10 times in 3 elements at 10..13 (the last element half used).
        let mut payload = vec![[0.0f32; 4]; 13];
        let t: Vec<f32> = (0..10).map(|k| k as f32 * 0.01 - 0.05).collect();
        times_mut(&mut payload, 10, 10).copy_from_slice(&t);
        let layout = validate_sweep(&timed(10, 10, 10), payload.len(), 100).unwrap();
        assert_eq!(layout.times, Some((10, 10)));
        assert_eq!(layout.points(&payload).len(), 10);
        assert_eq!(layout.times(&payload), Some(&t[..]));
        // A gap between points and times is fine; so is a NaN time (the deskew clamps it).
        let layout = validate_sweep(&timed(10, 10, 11), 14, 100).unwrap();
        assert_eq!(layout.times, Some((11, 10)));
        payload[10][0] = f32::NAN;
        let layout = validate_sweep(&timed(10, 10, 10), payload.len(), 100).unwrap();
        assert!(layout.times(&payload).unwrap()[0].is_nan());
        // No times: `times_at` means nothing.
        let layout = validate_sweep(&timed(10, 0, 3), 10, 100).unwrap();
        assert_eq!(layout, points(10));
        assert_eq!(layout.times(&payload), None);
    }

    #[test]
    fn time_block_overlapping_the_points_is_rejected_with_reason() {
        let r = validate_sweep(&timed(10, 10, 9), 100, 100).unwrap_err();
        assert_eq!(r, Reject::TimesOverlapPoints { at: 9, points: 10 });
        assert_eq!(Reject::name(r.code()), "times_overlap_points");
        assert!(r.to_string().contains("inside the 10 points"), "{r}");
        let r = validate_sweep(&timed(10, 10, 0), 100, 100).unwrap_err();
        assert_eq!(Reject::name(r.code()), "times_overlap_points");
    }

    #[test]
    fn time_block_outside_the_sample_is_rejected_with_reason() {
        // 10 times need 3 elements: 10..13 does not fit in 12.
        let r = validate_sweep(&timed(10, 10, 10), 12, 100).unwrap_err();
        assert_eq!(
            r,
            Reject::TimesOutsideSample {
                at: 10,
                times: 10,
                len: 12
            }
        );
        assert_eq!(Reject::name(r.code()), "times_outside_sample");
        assert!(r.to_string().contains("beyond the sample of 12"), "{r}");
        // No overflow on hostile values.
        let r = validate_sweep(&timed(10, 10, u32::MAX), u32::MAX as usize + 2, 100).unwrap_err();
        assert_eq!(Reject::name(r.code()), "times_outside_sample");
        let r = validate_sweep(&timed(100, 100, u32::MAX), 200, 100).unwrap_err();
        assert_eq!(Reject::name(r.code()), "times_outside_sample");
    }

    #[test]
    fn time_count_other_than_point_count_is_rejected_with_reason() {
        for n in [1, 9, 11, u32::MAX] {
            let r = validate_sweep(&timed(10, n, 10), 100, 100).unwrap_err();
            assert_eq!(
                r,
                Reject::TimeCountMismatch {
                    times: n,
                    points: 10
                }
            );
            assert_eq!(Reject::name(r.code()), "time_count_mismatch");
        }
        let r = validate_sweep(&timed(10, 11, 10), 100, 100).unwrap_err();
        assert!(
            r.to_string().contains("11 per-point times for 10 points"),
            "{r}"
        );
    }

    #[test]
    fn reject_codes_are_distinct_and_named() {
        let all = [
            Reject::CountAboveMax { count: 0, max: 0 },
            Reject::CountAboveLen { count: 0, len: 0 },
            Reject::TimeCountMismatch {
                times: 0,
                points: 0,
            },
            Reject::TimesOverlapPoints { at: 0, points: 0 },
            Reject::TimesOutsideSample {
                at: 0,
                times: 0,
                len: 0,
            },
            Reject::Unreadable,
        ];
        let mut codes: Vec<u8> = all.iter().map(|r| r.code()).collect();
        assert!(
            codes
                .iter()
                .all(|&c| c != 0 && Reject::name(c) != "unknown")
        );
        codes.dedup();
        assert_eq!(codes.len(), all.len());
    }

    #[test]
    fn slice_length_holds_the_points_and_their_times() {
        assert_eq!(sweep_slice_len(200_000), 250_000);
        assert_eq!(sweep_slice_len(5), 7);
        assert_eq!(time_block_len(0), 0);
        let mut payload = vec![[0.0f32; 4]; sweep_slice_len(5)];
        times_mut(&mut payload, 5, 5).fill(1.0);
        assert_eq!(payload[6], [1.0, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn pose_round_trips_the_transform() {
        let iso = Isometry3::new(
            nalgebra::Vector3::new(1.0, -2.0, 0.5),
            nalgebra::Vector3::new(0.1, 0.2, -0.3),
        );
        let mut m = PoseMsg::default();
        m.set_pose(&iso);
        assert_eq!(m.matrix(), iso.to_homogeneous());
        assert_eq!(PoseMsg::default().matrix(), Matrix4::identity());
    }

    #[test]
    fn layouts_have_no_implicit_padding() {
        // The sum of the fields' sizes, and the last field ends the struct.
        assert_eq!(std::mem::size_of::<SweepHeader>(), 3 * 8 + 6 * 4);
        assert_eq!(std::mem::offset_of!(SweepHeader, reserved), 44);
        assert_eq!(
            std::mem::size_of::<PoseMsg>(),
            7 * 8 + 16 * 8 + 9 * 4 + 4 + 3 * 4 + 4
        );
        assert_eq!(std::mem::offset_of!(PoseMsg, deskew), 223);
        assert_eq!(std::mem::offset_of!(PoseMsg, weak_axis), 224);
        assert_eq!(std::mem::offset_of!(PoseMsg, reserved), 237);
    }

    #[test]
    fn pose_carries_the_deskew_of_the_estimate() {
        let mut m = PoseMsg::default();
        assert_eq!(m.deskewed(), Deskewed::No);
        for d in [Deskewed::Prior, Deskewed::Measured, Deskewed::No] {
            let e = PoseEstimate {
                seq: 0,
                stamp_ns: 0,
                pose: Isometry3::identity(),
                delta: Isometry3::identity(),
                status: Status::Ok,
                health: crate::Health {
                    deskew: d,
                    ..Default::default()
                },
                latency_ms: 0.0,
                stages: Default::default(),
            };
            m.set_estimate(&e);
            assert_eq!((m.deskewed(), m.deskew), (d, d as u8));
        }
    }

    #[test]
    fn pose_carries_the_weak_direction_and_its_source() {
        let mut m = PoseMsg::default();
        assert_eq!((m.weak(), m.weak_axis), (WeakSource::None, [0.0; 3]));
        for (w, code) in [
            (WeakSource::Vote, 1),
            (WeakSource::Prior, 2),
            (WeakSource::None, 0),
        ] {
            let e = PoseEstimate {
                seq: 0,
                stamp_ns: 0,
                pose: Isometry3::identity(),
                delta: Isometry3::identity(),
                status: Status::Degenerate,
                health: crate::Health {
                    weak_axis: [0.99, -0.1, 0.05],
                    weak_source: w,
                    ..Default::default()
                },
                latency_ms: 0.0,
                stages: Default::default(),
            };
            m.set_estimate(&e);
            assert_eq!((m.weak(), m.weak_source), (w, code));
            assert_eq!(m.weak_axis, [0.99, -0.1, 0.05]);
            assert_eq!(m.reserved, [0; 3]);
        }
    }
}
