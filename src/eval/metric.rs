//! Trajectory evaluation: the KITTI odometry devkit metric, ATE and RPE.
//!
//! - **KITTI devkit metric** (`evaluate_odometry.cpp`, paraphrased in
//!   `../shared/data/kitti-trajectories/METRIC.md`): segments of 100..800 m of ground-truth
//!   path, a start every 10th frame, the end frame the first with `dist > dist[f] + L`,
//!   `E = inv(inv(EST_f) EST_l) * inv(GT_f) GT_l`, translational error `|t(E)| / L` and
//!   rotational error `acos(clamp((tr R(E) - 1) / 2)) / L`, mean over all segments pooled
//!   (across sequences too). Reported as % and deg/100 m.
//! - **Short variant** (NON-STANDARD): the same with L = 10..80 m, for sequences under
//!   100 m where the devkit metric has no segment at all. Always labelled non-standard.
//! - **ATE**: RMSE of positions after the least-squares rigid (SE(3), no scale) alignment of
//!   the estimated positions onto the ground-truth positions (Kabsch/Umeyama).
//! - **RPE**: mean error of the relative pose between consecutive frames.
//! - **Drift per axis** ([`Drift`]): the signed error of the consecutive relative poses,
//!   split into pitch, yaw, roll (deg/100 m), scale (%) and the growth of the height error
//!   (m/100 m), so a drifting estimate shows which way it drifts.
//!
//! Poses are camera-frame (KITTI) 4x4 matrices; like the devkit, nothing is assumed
//! orthonormal and inverses are full inverses.
//!
//! Use [`evaluate`] (or [`evaluate_files`]) for one sequence and [`Accumulator`] to pool
//! several sequences into one [`Metrics`]. A metric without any sample (0 segments,
//! fewer than 2 frames for RPE) is `None` and serialises as JSON `null`, never NaN.

use std::fmt::Write as _;
use std::path::Path;

use nalgebra::{Matrix3, Matrix4, Rotation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Poses of one sequence, frame order (KITTI camera convention).
pub type Trajectory = Vec<Matrix4<f64>>;

/// Segment lengths (m) of the official KITTI devkit metric.
pub const KITTI_LENGTHS: [f64; 8] = [100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0];
/// Segment lengths (m) of the non-standard short variant.
pub const SHORT_LENGTHS: [f64; 8] = [10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0];
/// Frames between segment starts (devkit `step_size`).
pub const START_STEP: usize = 10;
/// Label carried by every output of the short variant.
pub const SHORT_NOTE: &str = "non-standard: segments 10..80 m";

/// Sums of per-segment errors and their count: add these across sequences to get the
/// devkit's pooled mean (a mean over all segments, not a mean of per-sequence means).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SegmentErrors {
    /// Sum of `|t(E)| / L` (dimensionless).
    pub t_sum: f64,
    /// Sum of `angle(E) / L` (rad/m).
    pub r_sum: f64,
    /// Number of (start frame, length) segments kept.
    pub segments: usize,
}

impl std::ops::AddAssign for SegmentErrors {
    fn add_assign(&mut self, o: Self) {
        self.t_sum += o.t_sum;
        self.r_sum += o.r_sum;
        self.segments += o.segments;
    }
}

impl SegmentErrors {
    /// Mean translational error in % (devkit `mean_t_err * 100`), `None` without segments.
    pub fn t_err_pct(&self) -> Option<f64> {
        (self.segments > 0).then(|| self.t_sum / self.segments as f64 * 100.0)
    }

    /// Mean rotational error in deg/100 m, `None` without segments.
    pub fn r_err_deg_per_100m(&self) -> Option<f64> {
        (self.segments > 0).then(|| (self.r_sum / self.segments as f64).to_degrees() * 100.0)
    }

    fn summary(&self, note: Option<&str>) -> SegmentMetric {
        SegmentMetric {
            t_err_pct: self.t_err_pct(),
            r_err_deg_per_100m: self.r_err_deg_per_100m(),
            segments: self.segments,
            note: note.map(str::to_string),
        }
    }
}

/// One devkit-style segment metric as reported (JSON object `kitti` / `kitti_short`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SegmentMetric {
    /// Mean translational error, %; `null` when there are 0 segments.
    pub t_err_pct: Option<f64>,
    /// Mean rotational error, deg/100 m; `null` when there are 0 segments.
    pub r_err_deg_per_100m: Option<f64>,
    /// Segments evaluated (pairs of frames a fixed length apart on the ground truth).
    pub segments: usize,
    /// Present (and only present) on the non-standard short variant.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
}

/// Mean relative pose error between consecutive frames (JSON object `rpe`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Rpe {
    /// Mean translation error per frame pair, m; `null` with fewer than 2 frames.
    pub t_m: Option<f64>,
    /// Mean rotation error per frame pair, deg; `null` with fewer than 2 frames.
    pub r_deg: Option<f64>,
}

/// Signed drift per axis from the consecutive relative poses (JSON object `drift`).
///
/// Per frame pair k, k+1: `dG = inv(GT_k) GT_k+1`, `dE = inv(EST_k) EST_k+1` and the error
/// `E = inv(dG) dE` (the estimated motion seen from the true pose k+1). The rotation vector
/// of `E` is split along the camera axes (x right, y down, z forward), summed with its sign
/// and divided by the ground-truth path length. A drift that is not 0 is a bias of the
/// odometry: noise averages out, a consistent error grows with the distance. Signs:
///
/// - `pitch_deg_per_100m` (about x, the lateral axis): > 0 the estimate's nose turns up
///   relative to the truth, its trajectory bends upwards; < 0 nose down.
/// - `yaw_deg_per_100m` (about y, which points down): > 0 the estimate turns right
///   (clockwise seen from above) relative to the truth; < 0 it turns left.
/// - `roll_deg_per_100m` (about z, forward): > 0 the estimate banks right side down;
///   < 0 left side down.
/// - `scale_pct`: `(sum |t(dE)| - sum |t(dG)|) / sum |t(dG)|` in %: > 0 the estimate
///   travels farther than the truth (too long), < 0 too short.
/// - `vertical_m_per_100m`: the least-squares slope (through the origin) of the height
///   error `h_k` against the ground-truth distance travelled `d_k`, times 100. Heights are
///   `-y` (camera y points down) of each trajectory's positions in its own first frame, so
///   `h_0 = 0`. > 0 the estimate climbs above the truth, < 0 it sinks below it.
///
/// Every field is `None` (JSON `null`) with fewer than 2 frames or a ground-truth path of
/// length 0. Pooled over sequences: sums over all frame pairs, the slope as
/// `sum(h d) / sum(d d)` over all frames.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Drift {
    /// Pitch drift (deg per 100 m); > 0 the estimate's nose turns up.
    pub pitch_deg_per_100m: Option<f64>,
    /// Yaw drift (deg per 100 m); > 0 the estimate turns right.
    pub yaw_deg_per_100m: Option<f64>,
    /// Roll drift (deg per 100 m); > 0 the estimate banks right side down.
    pub roll_deg_per_100m: Option<f64>,
    /// Scale error of the distance travelled (%); > 0 the estimate travels too far.
    pub scale_pct: Option<f64>,
    /// Slope of the height error against the distance travelled (m per 100 m); > 0 the estimate
    /// climbs above the truth.
    pub vertical_m_per_100m: Option<f64>,
}

/// The sums behind [`Drift`]: add these across sequences to pool them.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DriftSums {
    /// Sum of the rotation vectors of `E` (camera axes x, y, z), rad.
    pub rot_sum: Vector3<f64>,
    /// Ground-truth path length, sum of `|t(dG)|`, m.
    pub gt_len: f64,
    /// Estimated path length, sum of `|t(dE)|`, m.
    pub est_len: f64,
    /// Sum of height error times ground-truth distance, m^2.
    pub hd_sum: f64,
    /// Sum of squared ground-truth distances, m^2.
    pub dd_sum: f64,
    /// Frame pairs added.
    pub pairs: usize,
}

impl std::ops::AddAssign for DriftSums {
    fn add_assign(&mut self, o: Self) {
        self.rot_sum += o.rot_sum;
        self.gt_len += o.gt_len;
        self.est_len += o.est_len;
        self.hd_sum += o.hd_sum;
        self.dd_sum += o.dd_sum;
        self.pairs += o.pairs;
    }
}

impl DriftSums {
    /// The sums of one sequence; `dist` is the ground truth's [`trajectory_distances`].
    fn of(
        gt: &[Matrix4<f64>],
        est: &[Matrix4<f64>],
        gt_inv: &[Matrix4<f64>],
        est_inv: &[Matrix4<f64>],
        dist: &[f64],
    ) -> Self {
        let mut s = Self::default();
        for k in 1..gt.len() {
            let d_gt = gt_inv[k - 1] * gt[k];
            let d_est = est_inv[k - 1] * est[k];
            // inv(dG) = inv(GT_k) GT_k-1 (full inverses, as the devkit).
            let e = (gt_inv[k] * gt[k - 1]) * d_est;
            s.rot_sum += rotation_vector(&e);
            s.gt_len += translation_norm(&d_gt);
            s.est_len += translation_norm(&d_est);
            s.pairs += 1;
        }
        // Heights in each trajectory's own first frame: -y of inv(P_0) P_k.
        let height = |inv0: &Matrix4<f64>, p: &Matrix4<f64>| -(inv0 * p)[(1, 3)];
        for k in 1..gt.len() {
            let h = height(&est_inv[0], &est[k]) - height(&gt_inv[0], &gt[k]);
            s.hd_sum += h * dist[k];
            s.dd_sum += dist[k] * dist[k];
        }
        s
    }

    fn sum(&self) -> f64 {
        self.rot_sum.sum() + self.gt_len + self.est_len + self.hd_sum + self.dd_sum
    }

    /// The drift these sums give (every field `None` without frame pairs or with a ground-truth
    /// path of length 0).
    pub fn drift(&self) -> Drift {
        let len = (self.pairs > 0 && self.gt_len > 0.0).then_some(self.gt_len);
        let per_100m = |rad: f64| len.map(|l| rad.to_degrees() / l * 100.0);
        Drift {
            pitch_deg_per_100m: per_100m(self.rot_sum.x),
            yaw_deg_per_100m: per_100m(self.rot_sum.y),
            roll_deg_per_100m: per_100m(self.rot_sum.z),
            scale_pct: len.map(|l| (self.est_len - l) / l * 100.0),
            vertical_m_per_100m: (len.is_some() && self.dd_sum > 0.0)
                .then(|| self.hd_sum / self.dd_sum * 100.0),
        }
    }
}

/// Everything `houghlo eval` reports; its JSON form is the contract later tools parse:
/// `{"frames", "kitti": {"t_err_pct", "r_err_deg_per_100m", "segments"},
///   "kitti_short": {..., "note"}, "ate_rmse_m", "rpe": {"t_m", "r_deg"},
///   "drift": {"pitch_deg_per_100m", "yaw_deg_per_100m", "roll_deg_per_100m", "scale_pct",
///   "vertical_m_per_100m"}}`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// Frames evaluated (summed over sequences when pooled).
    pub frames: usize,
    /// Official KITTI devkit metric (100..800 m).
    pub kitti: SegmentMetric,
    /// Non-standard short variant (10..80 m), carries `note`.
    pub kitti_short: SegmentMetric,
    /// RMSE of positions after rigid alignment, m (pooled: over all frames, each sequence
    /// aligned on its own).
    pub ate_rmse_m: f64,
    /// Mean relative pose error between consecutive frames.
    pub rpe: Rpe,
    /// Signed drift per axis (absent in JSON written before it existed: all `null`).
    #[serde(default)]
    pub drift: Drift,
}

/// Pools the metrics of several sequences: segment errors and squared ATE residuals are
/// summed, so the result is the devkit's pooled mean (and the RMSE over all frames).
#[derive(Clone, Copy, Debug, Default)]
pub struct Accumulator {
    /// Segment error sums of the official KITTI lengths.
    pub kitti: SegmentErrors,
    /// Segment error sums of the short lengths.
    pub short: SegmentErrors,
    /// Frames added.
    pub frames: usize,
    /// Sum of squared position residuals after per-sequence alignment, m^2.
    pub ate_sq_sum: f64,
    /// Sum of per-pair translation errors, m.
    pub rpe_t_sum: f64,
    /// Sum of per-pair rotation errors, rad.
    pub rpe_r_sum: f64,
    /// Consecutive frame pairs added.
    pub rpe_pairs: usize,
    /// The sums behind the signed drift.
    pub drift: DriftSums,
}

impl Accumulator {
    /// An empty accumulator.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds one sequence. Errors (and adds nothing) when the counts differ, the sequence is
    /// empty or a pose is singular.
    pub fn add(&mut self, gt: &[Matrix4<f64>], est: &[Matrix4<f64>]) -> Result<()> {
        check_counts(gt.len(), est.len(), "ground truth", "estimate")?;
        let gt_inv = inverses(gt, "ground-truth")?;
        let est_inv = inverses(est, "estimated")?;
        let dist = trajectory_distances(gt);
        let mut next = *self;
        next.kitti += segments_with(gt, est, &gt_inv, &est_inv, &dist, &KITTI_LENGTHS);
        next.short += segments_with(gt, est, &gt_inv, &est_inv, &dist, &SHORT_LENGTHS);
        next.frames += gt.len();
        next.ate_sq_sum += ate_sq_sum(gt, est);
        for i in 1..gt.len() {
            // Same error as a one-frame segment: inv(inv(EST_i-1) EST_i) * inv(GT_i-1) GT_i.
            let e = (est_inv[i] * est[i - 1]) * (gt_inv[i - 1] * gt[i]);
            next.rpe_t_sum += translation_norm(&e);
            next.rpe_r_sum += rotation_angle(&e);
            next.rpe_pairs += 1;
        }
        next.drift += DriftSums::of(gt, est, &gt_inv, &est_inv, &dist);
        next.check_finite()?;
        *self = next;
        Ok(())
    }

    /// Every sum behind a reported metric is finite: poses far enough out (or with entries
    /// large enough) overflow them, and a metric of `inf` or `NaN` would pass for a result.
    fn check_finite(&self) -> Result<()> {
        let sums = [
            ("KITTI segment errors", self.kitti.t_sum + self.kitti.r_sum),
            ("short-segment errors", self.short.t_sum + self.short.r_sum),
            ("ATE (squared position residuals)", self.ate_sq_sum),
            ("RPE translation errors", self.rpe_t_sum),
            ("RPE rotation errors", self.rpe_r_sum),
            ("drift sums", self.drift.sum()),
        ];
        match sums.iter().find(|(_, v)| !v.is_finite()) {
            Some((what, _)) => Err(Error::Input(format!(
                "the {what} overflowed (not finite): the poses are too far out or not rigid"
            ))),
            None => Ok(()),
        }
    }

    /// The pooled metrics of every sequence added.
    pub fn metrics(&self) -> Metrics {
        let pairs = (self.rpe_pairs > 0).then_some(self.rpe_pairs as f64);
        Metrics {
            frames: self.frames,
            kitti: self.kitti.summary(None),
            kitti_short: self.short.summary(Some(SHORT_NOTE)),
            ate_rmse_m: if self.frames > 0 {
                (self.ate_sq_sum / self.frames as f64).sqrt()
            } else {
                0.0
            },
            rpe: Rpe {
                t_m: pairs.map(|n| self.rpe_t_sum / n),
                r_deg: pairs.map(|n| (self.rpe_r_sum / n).to_degrees()),
            },
            drift: self.drift.drift(),
        }
    }
}

/// All metrics of one sequence. `gt` and `est` must have the same length (one estimate per
/// ground-truth frame, same indexing), as the devkit requires.
pub fn evaluate(gt: &[Matrix4<f64>], est: &[Matrix4<f64>]) -> Result<Metrics> {
    let mut acc = Accumulator::new();
    acc.add(gt, est)?;
    Ok(acc.metrics())
}

/// Reads two KITTI pose files and evaluates them; errors name the files.
pub fn evaluate_files(gt_path: &Path, est_path: &Path) -> Result<Metrics> {
    let (gt, est) = read_pair(gt_path, est_path)?;
    evaluate(&gt, &est)
}

/// Reads ground truth and estimate, checking that the counts match and that every pose is
/// invertible (errors name the file and, for a singular pose, its line).
pub fn read_pair(gt_path: &Path, est_path: &Path) -> Result<(Trajectory, Trajectory)> {
    let gt = crate::io::kitti::read_poses(gt_path)?;
    let est = crate::io::kitti::read_poses(est_path)?;
    check_counts(
        gt.len(),
        est.len(),
        &gt_path.display().to_string(),
        &est_path.display().to_string(),
    )?;
    for (path, poses) in [(gt_path, &gt), (est_path, &est)] {
        if let Some(i) = poses.iter().position(|p| p.try_inverse().is_none()) {
            return Err(Error::format(
                path,
                Some(i + 1),
                "pose is singular (not invertible)",
            ));
        }
    }
    Ok((gt, est))
}

fn check_counts(n_gt: usize, n_est: usize, gt: &str, est: &str) -> Result<()> {
    if n_gt != n_est {
        return Err(Error::Mismatch(format!(
            "pose counts differ: {gt} has {n_gt} poses, {est} has {n_est}; the metric needs \
             exactly one estimated pose per ground-truth frame (no truncation)"
        )));
    }
    if n_gt == 0 {
        return Err(Error::Input(format!("{gt} and {est} hold no poses")));
    }
    Ok(())
}

fn inverses(poses: &[Matrix4<f64>], what: &str) -> Result<Vec<Matrix4<f64>>> {
    poses
        .iter()
        .enumerate()
        .map(|(i, p)| {
            p.try_inverse()
                .ok_or_else(|| Error::Input(format!("{what} pose {i} is singular")))
        })
        .collect()
}

/// Cumulative path length of the positions (translation column), `dist[0] = 0`.
pub fn trajectory_distances(poses: &[Matrix4<f64>]) -> Vec<f64> {
    let mut dist = Vec::with_capacity(poses.len());
    let mut d = 0.0;
    for (i, p) in poses.iter().enumerate() {
        if i > 0 {
            d += (position(p) - position(&poses[i - 1])).norm();
        }
        dist.push(d);
    }
    dist
}

/// Devkit segment errors of one sequence for the given segment lengths (m), e.g.
/// [`KITTI_LENGTHS`]. Add the results of several sequences to pool them.
pub fn segment_errors(
    gt: &[Matrix4<f64>],
    est: &[Matrix4<f64>],
    lengths: &[f64],
) -> Result<SegmentErrors> {
    check_counts(gt.len(), est.len(), "ground truth", "estimate")?;
    let gt_inv = inverses(gt, "ground-truth")?;
    let est_inv = inverses(est, "estimated")?;
    let dist = trajectory_distances(gt);
    Ok(segments_with(gt, est, &gt_inv, &est_inv, &dist, lengths))
}

fn segments_with(
    gt: &[Matrix4<f64>],
    est: &[Matrix4<f64>],
    gt_inv: &[Matrix4<f64>],
    est_inv: &[Matrix4<f64>],
    dist: &[f64],
    lengths: &[f64],
) -> SegmentErrors {
    let mut acc = SegmentErrors::default();
    for f in (0..gt.len()).step_by(START_STEP) {
        for &len in lengths {
            // `dist` is non-decreasing, so the devkit's linear scan for the first frame with
            // dist > dist[f] + len is a binary search.
            let target = dist[f] + len;
            let l = dist.partition_point(|&d| d <= target);
            if l >= dist.len() {
                continue;
            }
            // As the devkit: E = inv(dEst) * dGT with dGT = inv(GT_f) GT_l and
            // dEst = inv(EST_f) EST_l, so inv(dEst) = inv(EST_l) EST_f (full inverses:
            // KITTI rotations are not exactly orthonormal).
            let d_gt = gt_inv[f] * gt[l];
            let inv_d_est = est_inv[l] * est[f];
            let e = inv_d_est * d_gt;
            acc.t_sum += translation_norm(&e) / len;
            acc.r_sum += devkit_rotation_error(&e) / len;
            acc.segments += 1;
        }
    }
    acc
}

fn position(p: &Matrix4<f64>) -> Vector3<f64> {
    Vector3::new(p[(0, 3)], p[(1, 3)], p[(2, 3)])
}

fn translation_norm(e: &Matrix4<f64>) -> f64 {
    position(e).norm()
}

/// The devkit's `rotationError`: `acos(clamp(0.5 * (trace - 1), -1, 1))`, rad.
fn devkit_rotation_error(e: &Matrix4<f64>) -> f64 {
    let d = 0.5 * (e[(0, 0)] + e[(1, 1)] + e[(2, 2)] - 1.0);
    d.clamp(-1.0, 1.0).acos()
}

/// Rotation angle of the 3x3 block, rad. `atan2(|skew|, cos)` stays accurate for the
/// small per-frame angles of RPE, where `acos` of the trace loses half the digits.
fn rotation_angle(e: &Matrix4<f64>) -> f64 {
    let cos = 0.5 * (e[(0, 0)] + e[(1, 1)] + e[(2, 2)] - 1.0);
    let sin = 0.5
        * Vector3::new(
            e[(2, 1)] - e[(1, 2)],
            e[(0, 2)] - e[(2, 0)],
            e[(1, 0)] - e[(0, 1)],
        )
        .norm();
    sin.atan2(cos)
}

/// Rotation vector (axis times angle, rad) of the 3x3 block, taken as the nearest rotation
/// (KITTI rotations are not exactly orthonormal). Exact for tiny angles: the quaternion's
/// angle is an `atan2`, unlike `Rotation3::scaled_axis`.
fn rotation_vector(e: &Matrix4<f64>) -> Vector3<f64> {
    let m: Matrix3<f64> = e.fixed_view::<3, 3>(0, 0).into_owned();
    if !m.iter().all(|v| v.is_finite()) {
        return Vector3::repeat(f64::NAN); // caught by `check_finite`
    }
    let r = Rotation3::from_matrix_eps(&m, f64::EPSILON, 100, Rotation3::identity());
    UnitQuaternion::from_rotation_matrix(&r).scaled_axis()
}

/// Least-squares rigid transform (R, t) minimising `sum |dst_i - (R src_i + t)|^2`
/// (Kabsch / Umeyama without scale). Points are centred first, so large coordinates keep
/// their precision. With fewer than 3 non-collinear points the rotation is one of the
/// minimisers.
pub fn align_rigid(src: &[Vector3<f64>], dst: &[Vector3<f64>]) -> (Matrix3<f64>, Vector3<f64>) {
    assert_eq!(src.len(), dst.len(), "align_rigid needs paired points");
    if src.is_empty() {
        return (Matrix3::identity(), Vector3::zeros());
    }
    let n = src.len() as f64;
    let mu_s = src.iter().sum::<Vector3<f64>>() / n;
    let mu_d = dst.iter().sum::<Vector3<f64>>() / n;
    let mut h = Matrix3::zeros();
    for (s, d) in src.iter().zip(dst) {
        h += (s - mu_s) * (d - mu_d).transpose();
    }
    if let Some(r) = polar_rotation(&h.transpose()) {
        return (r, mu_d - r * mu_s);
    }
    let svd = h.svd(true, true);
    let (u, v_t) = (svd.u.expect("svd u"), svd.v_t.expect("svd v_t"));
    let v = v_t.transpose();
    let mut dm = Matrix3::identity();
    if (v * u.transpose()).determinant() < 0.0 {
        // Reflection: flip the axis of the smallest singular value.
        dm[(2, 2)] = -1.0;
    }
    let r = v * dm * u.transpose();
    (r, mu_d - r * mu_s)
}

/// The orthogonal polar factor of `m` (= `V U^T` for `m = V S U^T`), which is the Kabsch
/// rotation when `det(m) > 0`; `None` otherwise (reflection or rank deficiency: use the SVD).
/// Scaled Newton iteration (Higham): accurate to rounding even for the ill-conditioned
/// cross-covariance of a nearly straight drive, where nalgebra's SVD leaves the weak
/// singular vectors ~1e-5 off (1e-6 m ATE for a perfect estimate).
fn polar_rotation(m: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    let det = m.determinant();
    if det.is_nan() || det <= 0.0 {
        return None;
    }
    let mut x = *m;
    for _ in 0..100 {
        let inv_t = x.try_inverse()?.transpose();
        let g = (inv_t.norm() / x.norm()).sqrt();
        let next = 0.5 * (x * g + inv_t / g);
        let step = (next - x).norm();
        x = next;
        if step < 1e-15 {
            return Some(x);
        }
    }
    // Not converged (cannot happen for det > 0 barring overflow): let the SVD decide.
    None
}

fn ate_sq_sum(gt: &[Matrix4<f64>], est: &[Matrix4<f64>]) -> f64 {
    let g: Vec<Vector3<f64>> = gt.iter().map(position).collect();
    let e: Vec<Vector3<f64>> = est.iter().map(position).collect();
    let (r, t) = align_rigid(&e, &g);
    e.iter()
        .zip(&g)
        .map(|(e, g)| (g - (r * e + t)).norm_squared())
        .sum()
}

/// ATE RMSE (m) of one sequence after rigid alignment of the estimated positions onto the
/// ground truth.
pub fn ate_rmse(gt: &[Matrix4<f64>], est: &[Matrix4<f64>]) -> Result<f64> {
    check_counts(gt.len(), est.len(), "ground truth", "estimate")?;
    Ok((ate_sq_sum(gt, est) / gt.len() as f64).sqrt())
}

fn fmt_opt(v: Option<f64>, prec: usize) -> String {
    v.map_or_else(|| "n/a".to_string(), |v| format!("{v:.prec$}"))
}

impl Drift {
    /// The (positive, negative) direction words, in table order: pitch, yaw, roll, scale,
    /// vertical.
    const WORDS: [(&str, &str); 5] = [
        ("nose up", "nose down"),
        ("turns right", "turns left"),
        ("right side down", "left side down"),
        ("estimate longer", "estimate shorter"),
        ("estimate climbs", "estimate sinks"),
    ];

    /// The direction of a value in words (see [`Drift`] for the conventions): `field` is
    /// one of the JSON names; `None` for a missing value, exactly 0 or an unknown field.
    pub fn direction(&self, field: &str) -> Option<&'static str> {
        let (i, v) = self
            .fields()
            .into_iter()
            .enumerate()
            .find(|(_, (n, _, _))| *n == field)?;
        let (pos, neg) = Self::WORDS[i];
        match v.1 {
            Some(x) if x > 0.0 => Some(pos),
            Some(x) if x < 0.0 => Some(neg),
            _ => None,
        }
    }

    /// (JSON name, value, unit) in table order.
    fn fields(&self) -> [(&'static str, Option<f64>, &'static str); 5] {
        [
            ("pitch_deg_per_100m", self.pitch_deg_per_100m, "deg/100m"),
            ("yaw_deg_per_100m", self.yaw_deg_per_100m, "deg/100m"),
            ("roll_deg_per_100m", self.roll_deg_per_100m, "deg/100m"),
            ("scale_pct", self.scale_pct, "%"),
            ("vertical_m_per_100m", self.vertical_m_per_100m, "m/100m"),
        ]
    }

    /// The table block: one line an axis, signed, with the direction in words (none for a
    /// value that rounds to 0).
    pub fn table(&self) -> String {
        let mut s = String::from("drift per axis (relative poses, signed)\n");
        let labels = ["pitch", "yaw", "roll", "scale", "vertical"];
        for (label, (name, v, unit)) in labels.into_iter().zip(self.fields()) {
            let value = v.map_or_else(|| "n/a".to_string(), |v| format!("{v:+.3}"));
            // No direction for a value that prints as 0.
            let word = match (v, self.direction(name)) {
                (Some(v), Some(w)) if v.abs() >= 0.0005 => format!("({w})"),
                _ => String::new(),
            };
            let line = format!("  {label:<9}{value:>8} {unit:<9} {word}");
            let _ = writeln!(s, "{}", line.trim_end());
        }
        s
    }
}

impl Metrics {
    /// Human-readable table (what `houghlo eval` prints without `--json`).
    pub fn table(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(s, "frames: {}", self.frames);
        let _ = writeln!(
            s,
            "{:<38} {:>9} {:>15} {:>9}",
            "metric", "t_err %", "r_err deg/100m", "segments"
        );
        for (name, m) in [
            ("KITTI devkit (100..800 m)", &self.kitti),
            ("KITTI short (10..80 m, NON-STANDARD)", &self.kitti_short),
        ] {
            let _ = writeln!(
                s,
                "{name:<38} {:>9} {:>15} {:>9}",
                fmt_opt(m.t_err_pct, 3),
                fmt_opt(m.r_err_deg_per_100m, 4),
                m.segments
            );
        }
        let _ = writeln!(
            s,
            "{:<38} {:.3} m",
            "ATE RMSE (rigid SE(3) alignment)", self.ate_rmse_m
        );
        let _ = writeln!(
            s,
            "{:<38} {} m, {} deg",
            "RPE (mean, consecutive frames)",
            fmt_opt(self.rpe.t_m, 4),
            fmt_opt(self.rpe.r_deg, 4)
        );
        if self.kitti.segments == 0 {
            let _ = writeln!(
                s,
                "note: no segment of 100 m or more (path too short): the devkit metric is n/a; \
                 the short variant is {SHORT_NOTE}"
            );
        }
        s.push_str(&self.drift.table());
        s
    }

    /// One line for plot titles and logs: the devkit metric, or the short variant (labelled
    /// non-standard) when the path is too short for it, plus ATE.
    pub fn headline(&self) -> String {
        let (m, label) = if self.kitti.segments > 0 {
            (&self.kitti, "KITTI")
        } else {
            (&self.kitti_short, "KITTI short (non-standard)")
        };
        format!(
            "{label}: t_err {} %, r_err {} deg/100m ({} seg) | ATE {:.3} m",
            fmt_opt(m.t_err_pct, 2),
            fmt_opt(m.r_err_deg_per_100m, 3),
            m.segments,
            self.ate_rmse_m
        )
    }
}
