//! Point-to-plane ICP against a [`VoxelMap`], Gauss-Newton on SE(3) with a Geman-McClure
//! robust kernel.
//!
//! Residual of a source point `p` (moved to `p' = T p`) and its nearest map point `q` with
//! normal `n`: `r = n . (p' - q)`. With the left perturbation `T <- exp(w, v) T`,
//! `dr/dw = p' x n`, `dr/dv = n`. Matches with an unknown (zero) normal use the 3-D
//! point-to-point residual instead. Each iteration re-associates (nearest within
//! `max_distance`) the points that moved more than `reuse_within` since their last search,
//! weights by `k^4 / (k^2 + r^2)^2` (Geman-McClure IRLS weight, scale `k`), accumulates the
//! 6x6 normal equations over the source points (split over the rayon pool with `join`, no
//! allocation) and solves by Cholesky. A run converges on a small step solved from mostly
//! fresh correspondences.

use nalgebra::{Matrix3, Matrix6, Point3, Translation3, UnitQuaternion, Vector3, Vector6};

use crate::cloud::{Normal, Point};
use crate::config::IcpCost;
use crate::geometry::Pose;
use crate::registration::map::VoxelMap;

/// ICP settings: one solver configured in `[icp]`, used for a pair ([`IcpParams::pair`])
/// and scan-to-map ([`IcpParams::map`]).
#[derive(Clone, Debug)]
pub struct IcpParams {
    pub max_iterations: usize,
    /// Association radius (m); at most the map's voxel size.
    pub max_distance: f64,
    /// Geman-McClure scale k (m).
    pub kernel: f64,
    /// Converged when an update rotates less than this (rad) and moves less than
    /// `min_trans_step` (m).
    pub min_rot_step: f64,
    pub min_trans_step: f64,
    /// At most this many source points are used (an even stride over the cloud).
    pub max_points: usize,
    /// Parts the source is split into for the parallel accumulation (1 = serial).
    pub threads: usize,
    /// Translation directions whose information is below this fraction of the largest are
    /// left out of the convergence test (0 = none): Gauss-Newton creeps along a direction
    /// the geometry hardly constrains (an open road's axis) for many iterations, and the
    /// odometry takes the motion along it from elsewhere (`odometry.degeneracy_ratio`).
    pub weak_ratio: f64,
    /// The residual (`icp.map.cost`; a pair is always point-to-plane).
    pub cost: IcpCost,
    /// A source point within this distance (m) of where its correspondence was searched
    /// from in this run keeps it (`icp.reuse_within`; 0 = always search).
    pub reuse_within: f64,
}

/// Outcome of an alignment.
#[derive(Clone, Copy, Debug)]
pub struct IcpResult {
    /// Refined transform (source -> map frame).
    pub pose: Pose,
    /// RMS residual (m) of the matched points at the final pose.
    pub residual: f64,
    /// Source points matched within `max_distance` at the final pose.
    pub inliers: usize,
    /// Source points used (after the stride).
    pub used: usize,
    pub iterations: usize,
    /// Accumulations that searched the map for at least one correspondence (the final
    /// statistics count as one), and the points searched over all of them: a point
    /// within `reuse_within` of where its correspondence was searched from reuses it.
    pub searches: usize,
    pub searched_points: usize,
    pub converged: bool,
    /// Weighted Gauss-Newton information (J^T W J) of the last iteration: its eigenvalues
    /// show geometric degeneracy (rotation first, then translation).
    pub information: Matrix6<f64>,
}

impl IcpResult {
    /// Smallest over largest eigenvalue of the translation block of [`information`]
    /// (0..1): 0 when some direction of translation is not observed at all (a plane, a
    /// corridor's axis), 0 too when there is no information.
    ///
    /// [`information`]: IcpResult::information
    pub fn translation_observability(&self) -> f64 {
        let (min, max) = self.translation_information();
        observability(min, max)
    }

    /// Smallest and largest eigenvalue of the translation block of [`information`]: the
    /// kernel-weighted matches along the least and the best observed direction.
    ///
    /// [`information`]: IcpResult::information
    pub fn translation_information(&self) -> (f64, f64) {
        let h = self.information.fixed_view::<3, 3>(3, 3).into_owned();
        let eig = h.symmetric_eigen().eigenvalues;
        (eig.min(), eig.max())
    }
}

/// [`IcpResult::translation_observability`] from the eigenvalues of
/// [`IcpResult::translation_information`].
pub fn observability(min: f64, max: f64) -> f64 {
    if max.is_nan() || max <= 0.0 {
        return 0.0;
    }
    (min / max).max(0.0)
}

impl IcpParams {
    /// A pair: the source cloud against the target cloud (`[icp]` + `[icp.pair]`).
    pub fn pair(cfg: &crate::Config) -> IcpParams {
        let (i, p) = (&cfg.icp, &cfg.icp.pair);
        IcpParams {
            max_iterations: p.max_iterations,
            max_distance: p.max_distance,
            kernel: p.kernel,
            min_rot_step: i.min_rot_step,
            min_trans_step: i.min_trans_step,
            max_points: p.max_points,
            threads: cfg.threads,
            weak_ratio: 0.0,
            cost: IcpCost::PointToPlane,
            reuse_within: i.reuse_within,
        }
    }

    /// Scan-to-map: the sweep against the odometry's local map (`[icp]` + `[icp.map]`).
    pub fn map(cfg: &crate::Config) -> IcpParams {
        let (i, m) = (&cfg.icp, &cfg.icp.map);
        IcpParams {
            max_iterations: m.max_iterations,
            max_distance: m.max_distance,
            kernel: m.kernel,
            min_rot_step: i.min_rot_step,
            min_trans_step: i.min_trans_step,
            max_points: m.max_points,
            threads: cfg.threads,
            weak_ratio: cfg.odometry.degeneracy_ratio,
            cost: m.cost,
            reuse_within: i.reuse_within,
        }
    }
}

#[derive(Clone, Copy)]
struct Acc {
    h: Matrix6<f64>,
    b: Vector6<f64>,
    sq: f64,
    n: usize,
    /// Points whose correspondence was searched in the map (the rest reused theirs).
    searched: usize,
}

impl Acc {
    fn zero() -> Acc {
        Acc {
            h: Matrix6::zeros(),
            b: Vector6::zeros(),
            sq: 0.0,
            n: 0,
            searched: 0,
        }
    }
    fn add(mut self, o: Acc) -> Acc {
        self.h += o.h;
        self.b += o.b;
        self.sq += o.sq;
        self.n += o.n;
        self.searched += o.searched;
        self
    }
}

struct Ctx<'a> {
    map: &'a VoxelMap,
    src: &'a [Point],
    /// The source points' normals for plane-to-plane (empty: point-to-plane).
    normals: &'a [Normal],
    stride: usize,
    rot: Matrix3<f32>,
    tr: Vector3<f32>,
    max_d: f32,
    /// A correspondence searched from within this distance (squared, m^2) of a point's
    /// position is reused (`icp.reuse_within`).
    reuse2: f32,
    k2: f64,
}

/// A source point's map correspondence: the nearest map point and its normal to the map
/// position `at` the search was made from (none found within the radius: `found` false).
#[derive(Clone, Copy, Debug)]
struct Match {
    at: Point,
    q: Point,
    n: Normal,
    found: bool,
}

impl Match {
    /// Not searched yet: no position is within reach of `at`.
    const NONE: Match = Match {
        at: Point::new(f32::INFINITY, f32::INFINITY, f32::INFINITY),
        q: Point::new(0.0, 0.0, 0.0),
        n: Normal::new(0.0, 0.0, 0.0),
        found: false,
    };
}

/// Accumulates the normal equations of the used source points `range`, whose
/// correspondences `matches` (one per point of the range) are reused where the point is
/// within `reuse_within` of where its correspondence was searched from, else searched
/// anew in the map.
fn accumulate(ctx: &Ctx, range: std::ops::Range<usize>, matches: &mut [Match]) -> Acc {
    let mut acc = Acc::zero();
    let max_d2 = ctx.max_d * ctx.max_d;
    for (i, m) in range.zip(matches.iter_mut()) {
        let p = &ctx.src[i * ctx.stride];
        let pp = Point::from(ctx.rot * p.coords + ctx.tr);
        let search = (pp - m.at).norm_squared() >= ctx.reuse2;
        if search {
            acc.searched += 1;
            *m = ctx.map.nearest(&pp, ctx.max_d).map_or(
                Match {
                    at: pp,
                    ..Match::NONE
                },
                |nb| Match {
                    at: pp,
                    q: nb.point,
                    n: nb.normal,
                    found: true,
                },
            );
        }
        // A reused correspondence is held to the same radius as a searched one.
        if !m.found || (!search && (pp - m.q).norm_squared() > max_d2) {
            continue;
        }
        let d = (pp - m.q).cast::<f64>();
        let x = pp.coords.cast::<f64>();
        let n = m.n.cast::<f64>();
        if !ctx.normals.is_empty() && n.norm_squared() > 0.25 {
            let ns = (ctx.rot * ctx.normals[i * ctx.stride]).cast::<f64>();
            plane_to_plane(&mut acc, &x, &d, &n, &ns, ctx.k2);
        } else if n.norm_squared() > 0.25 {
            let r = n.dot(&d);
            let w = ctx.k2 * ctx.k2 / ((ctx.k2 + r * r) * (ctx.k2 + r * r));
            let jw = x.cross(&n);
            let j = Vector6::new(jw.x, jw.y, jw.z, n.x, n.y, n.z);
            acc.h += (j * w) * j.transpose();
            acc.b += j * (w * r);
            acc.sq += r * r;
        } else {
            let r2 = d.norm_squared();
            let w = ctx.k2 * ctx.k2 / ((ctx.k2 + r2) * (ctx.k2 + r2));
            // J = [-[x]_x, I]; J^T J and J^T d in closed form.
            let sx = x.cross_matrix();
            let mut j = nalgebra::Matrix3x6::zeros();
            j.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-sx));
            j.fixed_view_mut::<3, 3>(0, 3)
                .copy_from(&Matrix3::identity());
            acc.h += j.transpose() * j * w;
            acc.b += j.transpose() * d * w;
            acc.sq += r2;
        }
        acc.n += 1;
    }
    acc
}

/// `e` of the planar covariance `I - (1 - e) n n^T` of a surface point with unit normal
/// `n` (small_gicp's value).
const PLANE_EPS: f64 = 1e-3;

/// Adds one plane-to-plane (GICP) term: residual `d = p' - q`, information
/// `M = 2e (C_q + C_p')^-1` of the two planar covariances (scaled by 2e so that two
/// coplanar points give `n n^T` plus `e` point-to-point: point-to-plane units, the same
/// kernel), Jacobian `[-[x]_x, I]`.
#[inline]
fn plane_to_plane(
    acc: &mut Acc,
    x: &Vector3<f64>,
    d: &Vector3<f64>,
    n: &Vector3<f64>,
    ns: &Vector3<f64>,
    k2: f64,
) {
    let c =
        Matrix3::identity() * 2.0 - (n * n.transpose() + ns * ns.transpose()) * (1.0 - PLANE_EPS);
    let Some(m) = c.try_inverse().map(|m| m * (2.0 * PLANE_EPS)) else {
        return;
    };
    let md = m * d;
    let r2 = d.dot(&md);
    let w = k2 * k2 / ((k2 + r2) * (k2 + r2));
    let mut j = nalgebra::Matrix3x6::zeros();
    j.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&(-x.cross_matrix()));
    j.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&Matrix3::identity());
    acc.h += j.transpose() * (m * j) * w;
    acc.b += j.transpose() * md * w;
    acc.sq += r2;
}

/// Parts per thread of an accumulation (see `align`).
const SPLIT_PER_THREAD: usize = 4;

fn accumulate_par(
    ctx: &Ctx,
    range: std::ops::Range<usize>,
    matches: &mut [Match],
    parts: usize,
) -> Acc {
    if parts <= 1 || range.len() < 512 {
        return accumulate(ctx, range, matches);
    }
    let mid = range.start + range.len() * (parts / 2) / parts;
    let (lo, hi) = matches.split_at_mut(mid - range.start);
    let (a, b) = rayon::join(
        || accumulate_par(ctx, range.start..mid, lo, parts / 2),
        || accumulate_par(ctx, mid..range.end, hi, parts - parts / 2),
    );
    a.add(b)
}

/// The ICP solver with its correspondence buffer, sized once from `params.max_points`.
pub struct Icp {
    params: IcpParams,
    matches: Vec<Match>,
}

impl Icp {
    pub fn new(params: IcpParams) -> Icp {
        let matches = vec![Match::NONE; params.max_points.max(1)];
        Icp { params, matches }
    }

    /// The settings (fixed: the buffer is sized from `max_points`).
    pub fn params(&self) -> &IcpParams {
        &self.params
    }

    /// Aligns `src` (source frame) to `map` starting from `init` (source -> map);
    /// `normals` are the source's, used by the plane-to-plane cost (`params.cost`).
    /// Allocates nothing.
    pub fn align(
        &mut self,
        map: &VoxelMap,
        src: &[Point],
        normals: &[Normal],
        init: &Pose,
    ) -> IcpResult {
        align(
            map,
            src,
            normals,
            init,
            &self.params,
            true,
            &mut self.matches,
        )
    }

    /// [`align`](Self::align), converged at `scale` times the configured steps and without
    /// checking the convergence on fresh correspondences: a first pass that a second run
    /// refines (after the second deskew), where iterating to a millimetre would only be
    /// repeated. Allocates nothing.
    pub fn align_loose(
        &mut self,
        map: &VoxelMap,
        src: &[Point],
        normals: &[Normal],
        init: &Pose,
        scale: f64,
    ) -> IcpResult {
        let p = IcpParams {
            min_rot_step: self.params.min_rot_step * scale,
            min_trans_step: self.params.min_trans_step * scale,
            ..self.params.clone()
        };
        align(map, src, normals, init, &p, false, &mut self.matches)
    }
}

fn align(
    map: &VoxelMap,
    src: &[Point],
    normals: &[Normal],
    init: &Pose,
    p: &IcpParams,
    verify: bool,
    matches: &mut [Match],
) -> IcpResult {
    let stride = src.len().div_ceil(p.max_points.max(1)).max(1);
    let used = (src.len() / stride).min(matches.len());
    let mut res = IcpResult::unsolved(init, used);
    if used < 6 || map.is_empty() {
        return res;
    }
    // Correspondences are reused within a run only: the next run's points (a second
    // deskew moved them, or another sweep) and map may differ, and a polish that starts
    // from reused correspondences would converge on them instead of refining.
    let matches = &mut matches[..used];
    matches.fill(Match::NONE);
    let reuse = p.reuse_within as f32;
    let base = Ctx {
        map,
        src,
        normals: match p.cost {
            IcpCost::PlaneToPlane if normals.len() == src.len() => normals,
            _ => &[],
        },
        stride,
        rot: Matrix3::identity(),
        tr: Vector3::zeros(),
        max_d: (p.max_distance.min(map.voxel_size())) as f32,
        reuse2: reuse * reuse,
        k2: p.kernel * p.kernel,
    };
    // A point's search costs what its neighbourhood holds (near the sensor the map's voxels
    // are full, far away sparse): parts a few times the threads let an idle thread steal
    // the rest of a costly half. The split, and so the sum, does not depend on who runs a
    // part: the result is deterministic.
    let parts = if p.threads > 1 {
        p.threads * SPLIT_PER_THREAD
    } else {
        1
    };
    let mut pose = *init;
    let mut fresh = false;
    for it in 0..p.max_iterations {
        let ctx = base.at(&pose);
        // A forced accumulation searches every point (no point is within -1 of its search).
        let ctx = if fresh {
            Ctx {
                reuse2: -1.0,
                ..ctx
            }
        } else {
            ctx
        };
        let acc = accumulate_par(&ctx, 0..used, matches, parts);
        res.iterations = it + 1;
        res.count_searches(&acc);
        res.information = acc.h;
        let Some((w, v)) = solve_step(&acc) else {
            break;
        };
        pose = apply_step(&pose, &w, &v);
        let small =
            w.norm() < p.min_rot_step && strong_part(&acc.h, &v, p.weak_ratio) < p.min_trans_step;
        // A small step solved mostly from reused correspondences re-solves the last
        // problem: along a direction only a few features constrain (a tunnel's axis) each
        // such step is small while fresh correspondences would keep the sweep sliding
        // towards its true pose. Only a step from fresh ones shows convergence.
        if small && (!verify || 2 * acc.searched >= used) {
            res.converged = true;
            break;
        }
        fresh = small;
    }
    res.pose = pose;
    // The statistics describe the returned pose, not the last linearisation point.
    let acc = accumulate_par(&base.at(&pose), 0..used, matches, parts);
    res.count_searches(&acc);
    res.inliers = acc.n;
    res.residual = if acc.n > 0 {
        (acc.sq / acc.n as f64).sqrt()
    } else {
        f64::NAN
    };
    res
}

impl IcpResult {
    fn count_searches(&mut self, acc: &Acc) {
        self.searches += (acc.searched > 0) as usize;
        self.searched_points += acc.searched;
    }

    /// The result of no iteration: `init` unchanged, nothing matched.
    fn unsolved(init: &Pose, used: usize) -> IcpResult {
        IcpResult {
            pose: *init,
            residual: f64::NAN,
            inliers: 0,
            used,
            iterations: 0,
            searches: 0,
            searched_points: 0,
            converged: false,
            information: Matrix6::zeros(),
        }
    }
}

impl<'a> Ctx<'a> {
    /// The linearisation context at `pose` (f32 rotation and translation for the kernel).
    fn at(&self, pose: &Pose) -> Ctx<'a> {
        Ctx {
            rot: pose
                .rotation
                .to_rotation_matrix()
                .into_inner()
                .cast::<f32>(),
            tr: pose.translation.vector.cast::<f32>(),
            ..*self
        }
    }
}

/// The Gauss-Newton update (rotation `w`, translation `v`) of the normal equations in
/// `acc`; `None` when too few points matched or the system is singular or not finite.
fn solve_step(acc: &Acc) -> Option<(Vector3<f64>, Vector3<f64>)> {
    if acc.n < 6 {
        return None;
    }
    let chol = acc.h.cholesky()?;
    let delta = chol.solve(&(-acc.b));
    if !delta.iter().all(|v| v.is_finite()) {
        return None;
    }
    let w = Vector3::new(delta[0], delta[1], delta[2]);
    let v = Vector3::new(delta[3], delta[4], delta[5]);
    Some((w, v))
}

/// Length of the translation step `v` outside the weak directions of the information `h`
/// (those below `weak_ratio` of its largest translation eigenvalue).
fn strong_part(h: &Matrix6<f64>, v: &Vector3<f64>, weak_ratio: f64) -> f64 {
    if weak_ratio <= 0.0 {
        return v.norm();
    }
    let eig = h.fixed_view::<3, 3>(3, 3).into_owned().symmetric_eigen();
    let max = eig.eigenvalues.max();
    let mut s = *v;
    for k in 0..3 {
        if eig.eigenvalues[k] < weak_ratio * max {
            let u = eig.eigenvectors.column(k);
            s -= u * u.dot(v);
        }
    }
    s.norm()
}

/// `exp(w, v) * pose` (left perturbation, the one the Jacobians are taken for).
fn apply_step(pose: &Pose, w: &Vector3<f64>, v: &Vector3<f64>) -> Pose {
    let dq = UnitQuaternion::from_scaled_axis(*w);
    let mut rot = dq * pose.rotation;
    rot.renormalize();
    Pose::from_parts(Translation3::from(dq * pose.translation.vector + v), rot)
}

/// The translation of `pose` applied to the origin, as a point (helper for map centring).
pub fn position(pose: &Pose) -> Point3<f64> {
    Point3::from(pose.translation.vector)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Three walls and a floor around the origin, points 0.2 m apart, with their normals.
    fn room() -> (Vec<Point>, Vec<Normal>) {
        let (mut pts, mut nrm) = (Vec::new(), Vec::new());
        for i in 0..100 {
            for j in 0..40 {
                let (a, b) = (i as f32 * 0.2 - 10.0, j as f32 * 0.2);
                let walls = [
                    (Point::new(a, 8.0, b - 1.5), Normal::new(0.0, -1.0, 0.0)),
                    (Point::new(12.0, a, b - 1.5), Normal::new(-1.0, 0.0, 0.0)),
                    (
                        Point::new(a, -6.0 + 0.1 * b, b - 1.5),
                        Normal::new(0.0, 1.0, -0.1),
                    ),
                    (
                        Point::new(a, a * 0.3 + b - 4.0, -1.7),
                        Normal::new(0.0, 0.0, 1.0),
                    ),
                ];
                for (p, n) in walls {
                    pts.push(p);
                    nrm.push(n.normalize());
                }
            }
        }
        (pts, nrm)
    }

    #[test]
    fn reused_correspondences_reach_the_same_pose_with_fewer_searches() {
        let (pts, nrm) = room();
        let mut map = VoxelMap::new(100_000, 1.0, 20);
        map.insert(&pts, &nrm, &Pose::identity());
        let truth = Pose::identity();
        let init = Pose::new(Vector3::new(0.15, -0.1, 0.05), Vector3::new(0.0, 0.0, 0.01));
        let params = |reuse_within| IcpParams {
            max_iterations: 30,
            max_distance: 1.0,
            kernel: 0.2,
            min_rot_step: 1e-6,
            min_trans_step: 1e-5,
            max_points: 20_000,
            threads: 2,
            weak_ratio: 0.0,
            cost: IcpCost::PointToPlane,
            reuse_within,
        };
        let mut always = Icp::new(params(0.0));
        let mut reuse = Icp::new(params(0.02));
        let a = always.align(&map, &pts, &nrm, &init);
        let b = reuse.align(&map, &pts, &nrm, &init);
        assert!(a.converged && b.converged, "{a:?} {b:?}");
        assert_eq!(
            a.searches,
            a.iterations + 1,
            "no reuse without reuse_within"
        );
        assert_eq!(a.searched_points, a.used * a.searches);
        assert!(b.searches < a.searches, "{} vs {}", b.searches, a.searches);
        assert!(b.searched_points < a.searched_points, "{b:?}");
        for r in [&a, &b] {
            let err = (r.pose.translation.vector - truth.translation.vector).norm();
            assert!(err < 1e-3, "{err}");
            assert!(r.pose.rotation.angle_to(&truth.rotation) < 1e-4);
        }
        let gap = (a.pose.translation.vector - b.pose.translation.vector).norm();
        assert!(gap < 1e-4, "{gap}");
        assert_eq!(a.inliers, b.inliers);
    }

    #[test]
    fn convergence_ignores_only_the_weak_directions() {
        // Information strong along y and z, weak along x (a road's axis).
        let mut h = Matrix6::zeros();
        h[(3, 3)] = 0.01;
        h[(4, 4)] = 1.0;
        h[(5, 5)] = 1.0;
        let v = Vector3::new(0.3, 0.0, 4e-5);
        assert!((strong_part(&h, &v, 0.1) - 4e-5).abs() < 1e-12);
        assert!((strong_part(&h, &v, 0.0) - v.norm()).abs() < 1e-12);
        // Nothing weak: the whole step counts.
        assert!((strong_part(&h, &v, 0.001) - v.norm()).abs() < 1e-12);
    }

    #[test]
    fn coplanar_plane_to_plane_is_point_to_plane_plus_a_little_point_to_point() {
        let n = Vector3::z();
        let (x, d) = (Vector3::new(1.0, 2.0, 0.0), Vector3::new(0.3, 0.0, 0.05));
        let mut acc = Acc::zero();
        plane_to_plane(&mut acc, &x, &d, &n, &n, 1e6);
        // Residual: the normal part in full, the in-plane part weighted by e.
        assert!(
            (acc.sq - (0.05f64.powi(2) + PLANE_EPS * 0.09)).abs() < 1e-9,
            "{}",
            acc.sq
        );
        // Translation information: n n^T + e (I - n n^T).
        let t = acc.h.fixed_view::<3, 3>(3, 3).into_owned();
        let want = n * n.transpose() + (Matrix3::identity() - n * n.transpose()) * PLANE_EPS;
        assert!((t - want).abs().max() < 1e-7, "{t}");
    }
}
