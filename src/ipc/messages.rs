//! Wire types of the iceoryx2 services and the checks a received sweep must pass.
//!
//! Both types are `#[repr(C)]`, free of pointers and padding-explicit, and carry a versioned
//! type name: iceoryx2 checks compatibility by type name + size + alignment only, so a
//! layout change must bump the `V<n>` in the name (and the service prefix `houghlo/v<n>`).

use iceoryx2::prelude::ZeroCopySend;
use nalgebra::{Isometry3, Matrix4};

use crate::RawPoint;
use crate::odometry::{PoseEstimate, Status};

/// `SweepHeader::flags`: the source had more points than `capacity.max_points`; the first
/// `max_points` (sensor order) were sent.
pub const SWEEP_TRUNCATED: u32 = 1;
/// `SweepHeader::flags`: the publisher dropped non-finite points before sending.
pub const SWEEP_CLEANED: u32 = 1 << 1;
/// `SweepHeader::flags`: this sweep does not continue the previous one (the source
/// restarted or looped): the tracker starts a new segment.
pub const SWEEP_DISCONTINUITY: u32 = 1 << 2;

/// User header of a sweep sample; the payload is a slice of `[f32; 4]` (x, y, z in metres,
/// reflectance), of which the first `point_count` are the sweep.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("houghlo::SweepHeaderV1")]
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
    pub reserved: u32,
}

/// `PoseMsg::status` for a sweep that was rejected (see `PoseMsg::reject`); the transform is
/// the segment's last pose.
pub const STATUS_REJECTED: u8 = 255;

/// `PoseMsg::flags`: first pose of a new segment (world frame = this sweep).
pub const POSE_NEW_SEGMENT: u8 = 1;
/// `PoseMsg::flags`: the sweep came from a publisher other than the previous sweep's.
pub const POSE_NEW_PUBLISHER: u8 = 1 << 1;

/// One pose per received sweep, in order.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, ZeroCopySend)]
#[type_name("houghlo::PoseV1")]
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
    pub peak_votes: u32,
    pub peak_ratio: f32,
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
    pub reserved: u8,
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
            reserved: 0,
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
    }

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
    CountAboveMax { count: u32, max: usize },
    /// `point_count` exceeds the number of points the sample actually holds.
    CountAboveLen { count: u32, len: usize },
}

impl Reject {
    /// Wire code (`PoseMsg::reject`); 0 means accepted.
    pub fn code(&self) -> u8 {
        match self {
            Reject::CountAboveMax { .. } => 1,
            Reject::CountAboveLen { .. } => 2,
        }
    }

    /// Name of a wire code.
    pub fn name(code: u8) -> &'static str {
        match code {
            0 => "none",
            1 => "count_above_max",
            2 => "count_above_len",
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
        }
    }
}

/// Checks a sweep header against the sample it came with; returns the number of points to
/// use. Never trusts `point_count` beyond what the sample holds.
pub fn validate_sweep(
    h: &SweepHeader,
    payload_len: usize,
    max_points: usize,
) -> Result<usize, Reject> {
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
    Ok(count)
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

    #[test]
    fn count_within_sample_and_max_is_accepted() {
        assert_eq!(validate_sweep(&header(10), 10, 100), Ok(10));
        assert_eq!(validate_sweep(&header(0), 0, 100), Ok(0));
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
        assert_eq!(std::mem::size_of::<SweepHeader>(), 40);
        assert_eq!(std::mem::size_of::<PoseMsg>(), 7 * 8 + 16 * 8 + 9 * 4 + 4);
    }
}
