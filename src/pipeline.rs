//! The offline run behind `houghlo replay` and `houghlo demo`: every sweep of a
//! [`SweepSource`] through [`Odometry::push`] in order, with what is needed to write and
//! score the trajectory afterwards (cam0 conversion, ground truth, dataset frame indices).
//!
//! It is the same `push` the IPC tracker runs; reading a sweep is outside `push`'s timing
//! (`PoseEstimate::latency_ms`), and the sweep buffer is the caller's, reused.

use nalgebra::Matrix4;

use crate::io::kitti;
use crate::io::source::SweepSource;
use crate::odometry::record::Report;
use crate::odometry::{Odometry, PoseEstimate};
use crate::{Error, RawPoint, Result, Sweep};

/// What an offline run produced, frame by frame.
#[derive(Clone, Debug)]
pub struct Run {
    /// One estimate per sweep (`seq` = index in the source's window).
    pub estimates: Vec<PoseEstimate>,
    /// Frame of each sweep in the underlying recording (the stats CSV's `frame`).
    pub frames: Vec<usize>,
    /// Ground truth (cam0, first = identity) when the source knows it for every frame.
    pub gt_cam: Option<Vec<Matrix4<f64>>>,
    /// velodyne -> cam0 of the source.
    pub tr: Matrix4<f64>,
    /// Sweeps with more points than the buffer (the rest was ignored).
    pub truncated: usize,
    /// Sweeps from which non-finite points were dropped.
    pub cleaned: usize,
    /// Per sweep: it could not be read (a truncated or unreadable file, the reason logged):
    /// the odometry got an empty sweep, so its estimate is the prediction, and the run went
    /// on.
    pub rejected: Vec<bool>,
    /// The run ended early on a stop request ([`crate::shutdown`]): `estimates` holds the
    /// sweeps before it (at least the first).
    pub interrupted: bool,
}

impl Run {
    /// The estimated poses in KITTI's cam0 convention (`Tr T Tr^-1`).
    pub fn est_cam(&self) -> Vec<Matrix4<f64>> {
        self.estimates
            .iter()
            .map(|e| kitti::velo_to_cam(&e.pose.to_homogeneous(), &self.tr))
            .collect()
    }

    /// Metric (when ground truth exists), latency and status counts; `est_cam` is
    /// [`Run::est_cam`].
    pub fn report(&self, est_cam: &[Matrix4<f64>]) -> Result<Report> {
        Report::new(self.gt_cam.as_deref(), est_cam, &self.estimates)
    }
}

/// Pushes every frame of `src` through `odo`, each read into `buf` (its length is the
/// largest sweep used; `capacity.max_points` is the natural size). `on_sweep` sees each
/// estimate as it comes, with whether its sweep was rejected (to write it out, a progress
/// bar); its error ends the run. A sweep that cannot be read is logged, pushed empty (the
/// prediction is its pose) and flagged `rejected`: one bad file does not lose the rest;
/// a source none of whose sweeps can be read is an error. A stop request
/// ([`crate::shutdown`]) ends the run after the sweep in flight (`Run::interrupted`).
pub fn run(
    odo: &mut Odometry,
    src: &mut dyn SweepSource,
    buf: &mut [RawPoint],
    on_sweep: &mut dyn FnMut(usize, &PoseEstimate, bool) -> Result<()>,
) -> Result<Run> {
    run_with(odo, src, buf, &mut |i, e, bad, _| on_sweep(i, e, bad))
}

/// [`run`], whose `on_sweep` also sees the odometry after each `push` (its
/// [`Odometry::last_cloud`]: what a loop-closure back end keeps of a keyframe).
pub fn run_with(
    odo: &mut Odometry,
    src: &mut dyn SweepSource,
    buf: &mut [RawPoint],
    on_sweep: &mut dyn FnMut(usize, &PoseEstimate, bool, &Odometry) -> Result<()>,
) -> Result<Run> {
    if src.is_empty() {
        return Err(Error::Input(format!("{}: no frames", src.describe())));
    }
    let n = src.len();
    let mut estimates = Vec::with_capacity(n);
    let mut frames = Vec::with_capacity(n);
    let (mut truncated, mut cleaned) = (0, 0);
    let mut rejected = Vec::with_capacity(n);
    let mut times = vec![0.0f32; buf.len()];
    let mut interrupted = false;
    for i in 0..n {
        let read = src
            .fill(i, buf)
            .and_then(|f| Ok((f, src.fill_times(i, &mut times)?)))
            .and_then(
                |(f, timed)| match timed.and_then(|k| odo.point_time_fault(&times[..k])) {
                    None => Ok((f, timed)),
                    Some(t) => Err(Error::Input(format!(
                        "{}: a per-point time is {t} s from the sweep's stamp, more than \
                     input.max_point_time = {} s (times in other units than the field says?)",
                        src.stamp_origin(i),
                        odo.max_point_time()
                    ))),
                },
            );
        let (kept, timed, bad) = match read {
            Ok((filled, timed)) => {
                truncated += usize::from(filled.truncated > 0);
                cleaned += usize::from(filled.cleaned);
                (filled.kept, timed, false)
            }
            Err(e) => {
                tracing::warn!("sweep {i} rejected, the run goes on: {e}");
                (0, None, true)
            }
        };
        let sweep = Sweep::new(i as u64, src.stamp_ns(i), &buf[..kept]);
        let est = match timed {
            Some(k) => odo.push(&sweep.with_times(&times[..k])),
            None => odo.push(&sweep),
        };
        rejected.push(bad);
        on_sweep(i, &est, bad, odo)?;
        estimates.push(est);
        frames.push(src.frame_index(i));
        // Checked after the sweep: a stop ends the run with the sweep in flight done and
        // written, and with at least one estimate.
        if i + 1 < n && crate::shutdown::requested() {
            interrupted = true;
            break;
        }
    }
    if rejected.iter().all(|&r| r) {
        return Err(Error::Input(format!(
            "{}: no sweep could be read (the first error is logged above)",
            src.describe()
        )));
    }
    Ok(Run {
        estimates,
        frames,
        gt_cam: (0..rejected.len()).map(|i| src.gt_cam(i)).collect(),
        tr: src.tr(),
        truncated,
        cleaned,
        rejected,
        interrupted,
    })
}
