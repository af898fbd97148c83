//! The sweep as the odometry sees it ([`Sweep`]) and its points ([`RawPoint`]).

/// One LiDAR return: x, y, z in metres (sensor frame), reflectance. Same layout as a KITTI
/// `.bin` record and as the iceoryx2 sweep payload, so a sweep can be used where it lies.
pub type RawPoint = [f32; 4];

/// A sweep as the odometry sees it: borrowed points (a file buffer, a simulator buffer or a
/// shared-memory sample) plus its identity, and per-point times when the source has them.
#[derive(Clone, Copy, Debug)]
pub struct Sweep<'a> {
    /// The source's sweep counter.
    pub seq: u64,
    /// Acquisition time (ns): the moment the sensor faces forward (+x), mid-sweep. The
    /// constant-velocity model scales its prediction by the gap between stamps.
    pub stamp_ns: u64,
    /// The points ([`RawPoint`]: x, y, z in m, reflectance), in sensor order.
    pub points: &'a [RawPoint],
    /// Per-point time (s) as an offset from `stamp_ns` (negative for the first half of the
    /// turn), one per point; `None` for motion-compensated or untimed sweeps. Times of the
    /// wrong length are ignored (see [`crate::deskew`]).
    pub times: Option<&'a [f32]>,
}

impl<'a> Sweep<'a> {
    /// A sweep without per-point times.
    pub fn new(seq: u64, stamp_ns: u64, points: &'a [RawPoint]) -> Sweep<'a> {
        Sweep {
            seq,
            stamp_ns,
            points,
            times: None,
        }
    }

    /// This sweep with per-point times (offsets from the stamp, s).
    pub fn with_times(self, times: &'a [f32]) -> Sweep<'a> {
        Sweep {
            times: Some(times),
            ..self
        }
    }
}
