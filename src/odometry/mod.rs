//! Streaming odometry: one sweep in, one pose out.
//!
//! Per sweep, [`Odometry::push`] runs five named steps:
//! 1. **predict** the motion with a constant-velocity model ([`motion::ConstantVelocity`]);
//! 2. **prepare** the sweep once: deskew it with the predicted velocity when it is raw
//!    ([`crate::odometry::deskew`]), then crop and voxel grid into a registration slot (normals and
//!    FPFH when a vote needs them: on every sweep with `odometry.vote = "always"`);
//! 3. **estimate** its pose by the registration strategies, in order:
//!    *tracking* (`odometry.vote = "on_doubt"`, the default: scan-to-map ICP from a trusted
//!    prediction of a sweep on time, kept unless it is in doubt), the *prior vote* (a
//!    Hough vote against the previous sweep relative to the prediction, then ICP against
//!    the local map from its peak), the *global vote* (no
//!    prior, then ICP against the map; the better of the two is kept), and the *pairwise
//!    rescue* (when the map does not cover the sweep: the usable vote polished by ICP
//!    against the previous sweep);
//!    then, for a raw sweep, **deskew again** with the motion just measured and polish by
//!    ICP ([`Odometry`]'s second pass, `deskew.refine_above`);
//!    where ICP is weak along a direction (an open road), the motion along it comes from
//!    the vote when the vote is unambiguous and agrees with the prediction, else from the
//!    prediction ([`Odometry`]'s `judge_icp`, [`WeakSource`]);
//! 4. **update the motion model** with the measured motion (or coast on the prediction);
//! 5. **update the map** (bounded voxel map) and keep the sweep as the next vote target.
//!
//! Every sweep gets an estimate with a [`Status`] and its evidence ([`Health`]): degenerate
//! input is flagged (with the weak direction and where its motion came from), never
//! dropped, never NaN. All buffers are
//! sized from the config in [`Odometry::new`]; `push` allocates nothing in steady state.
//!
//! ```no_run
//! use houghlo::{Config, Odometry, Sweep};
//!
//! let mut odo = Odometry::new(&Config::default())?;
//! let points: Vec<[f32; 4]> = Vec::new(); // x, y, z, reflectance (sensor frame)
//! let est = odo.push(&Sweep::new(0, 0, &points));
//! println!("{} {:?}", est.status.as_str(), est.pose.translation.vector);
//! # Ok::<(), houghlo::Error>(())
//! ```

pub mod deskew;
pub mod intrinsics;
pub mod motion;
pub mod record;

use std::time::Instant;

use nalgebra::{Isometry3, Matrix3, Vector3};

use crate::cloud::Normal;
use crate::config::{LocalMap, MapNormals, VoteWhen};
use crate::geometry::{Pose, Twist, se3_log};
use crate::odometry::deskew::{Deskewed, Deskewer};
use crate::pool::Pool;
use crate::registration::icp::{self, Icp, IcpParams, IcpResult};
use crate::registration::map::VoxelMap;
use crate::registration::{Prepared, Registration, RegistrationReport};
use crate::{Config, Result, Sweep};

use motion::ConstantVelocity;

#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
/// How a sweep's pose is obtained, from measured to predicted.
pub enum Status {
    /// Prior-centred vote and ICP agree and are healthy.
    Ok,
    /// The prior-centred vote was weak or ICP failed; a global vote (no prior) found it.
    /// Or scan-to-map ICP failed (the map does not cover the sweep) and the pairwise
    /// registration against the previous sweep (vote + ICP) measured the motion.
    Recovered,
    /// Too few points or degenerate geometry: the motion prior was kept (fully or along the
    /// unobservable direction).
    Degenerate,
    /// No trustworthy measurement: the motion prior was used as the estimate.
    Fallback,
}

impl Status {
    /// The status as written in reports and on the wire (`ok`, `recovered`, `degenerate`,
    /// `fallback`).
    pub fn as_str(self) -> &'static str {
        match self {
            Status::Ok => "ok",
            Status::Recovered => "recovered",
            Status::Degenerate => "degenerate",
            Status::Fallback => "fallback",
        }
    }
}

/// Evidence behind an estimate.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct Health {
    /// Votes in the winning Hough bin (smoothed when smoothing is on).
    pub peak_votes: u32,
    /// Peak votes / second peak votes (inf-free: second peak 0 counts as 1).
    pub peak_ratio: f32,
    /// Correspondences re-fitted from the peak.
    pub inliers: u32,
    /// RMS point-to-plane residual of the final ICP (m).
    pub icp_residual: f32,
    /// Votes dropped because the bounded table was full or they fell outside its region.
    pub dropped_votes: u32,
    /// Voxelised points of the sweep.
    pub points: u32,
    /// Fraction of the sweep's points ICP matched to the map.
    pub icp_inlier_ratio: f32,
    /// Smallest / largest eigenvalue of the ICP information (0 = unobservable direction).
    pub degeneracy: f32,
    /// The estimate came from a global vote (no prior).
    pub global_vote: bool,
    /// A Hough vote ran for this sweep (with `odometry.vote = "on_doubt"`, none runs while
    /// ICP from a trusted prediction is healthy).
    pub voted: bool,
    /// Whether the sweep was deskewed, and with which motion.
    pub deskew: Deskewed,
    /// A degenerate sweep's weakest translation direction (unit, sensor frame, sign such
    /// that its largest component is positive; zero when no direction was weak): an open
    /// road's is its axis, about `[1, 0, 0]`.
    pub weak_axis: [f32; 3],
    /// Where the motion along the weak directions came from.
    pub weak_source: WeakSource,
}

/// Where a degenerate sweep's motion along its weak directions came from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum WeakSource {
    /// No direction was weak (or the sweep was not registered).
    #[default]
    None,
    /// The Hough vote's features (fused with the prior by their variances): measured.
    Vote,
    /// The constant-velocity prior: not measured.
    Prior,
}

impl WeakSource {
    /// The source as written in reports (`none`, `vote`, `prior`).
    pub fn as_str(self) -> &'static str {
        match self {
            WeakSource::None => "none",
            WeakSource::Vote => "vote",
            WeakSource::Prior => "prior",
        }
    }

    /// Wire code (0 none, 1 vote, 2 prior).
    pub fn code(self) -> u8 {
        self as u8
    }

    /// The source of a wire code (an unknown code reads as the prior: not measured).
    pub fn from_code(c: u8) -> WeakSource {
        match c {
            0 => WeakSource::None,
            1 => WeakSource::Vote,
            _ => WeakSource::Prior,
        }
    }
}

/// Time per stage of one `push` (ms), with the counts of its work.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct StageTimes {
    /// Deskew (0 when the sweep is not deskewed).
    pub deskew_ms: f64,
    /// Crop, voxel grid, normals, features.
    pub prepare_ms: f64,
    /// Correspondences, voting, peak, re-fit (both votes when a global retry ran).
    pub vote_ms: f64,
    /// Scan-to-map ICP.
    pub icp_ms: f64,
    /// Local map update, with the normals of the points the map stores.
    pub map_ms: f64,
    /// Prepare's steps: crop and voxel grid, normals (the keypoints'; the map's are in
    /// `map_ms`), keypoints, SPFH, FPFH.
    pub voxel_ms: f64,
    /// Normals of the keypoints (ms).
    pub normals_ms: f64,
    /// Keypoint selection (ms).
    pub keypoints_ms: f64,
    /// SPFH histograms (ms).
    pub spfh_ms: f64,
    /// FPFH descriptors from the SPFH (ms).
    pub fpfh_ms: f64,
    /// The votes' steps: feature matching, triplet voting with the peak, re-fit.
    pub matching_ms: f64,
    /// Triplet voting and the peak (ms).
    pub voting_ms: f64,
    /// Re-fit from the peak (ms).
    pub refit_ms: f64,
    /// Scan-to-map and pairwise ICP runs, their Gauss-Newton iterations, the iterations
    /// that searched the map and the source points searched (a point near where its
    /// correspondence was found reuses it).
    pub icp_runs: u32,
    /// Gauss-Newton iterations of those ICP runs.
    pub icp_iterations: u32,
    /// ICP iterations that searched for correspondences.
    pub icp_searches: u32,
    /// Source points those iterations searched for.
    pub icp_searched_points: u32,
    /// The sweep's size in work (its voxelised points are [`Health::points`]): keypoints
    /// (0 when not described: a tracked sweep) and the most correspondences a vote of it
    /// matched.
    pub keypoints: u32,
    /// The most correspondences a vote of this sweep matched.
    pub correspondences: u32,
}

impl StageTimes {
    fn add_vote(&mut self, t: &crate::registration::StageTimes) {
        self.matching_ms += t.matching;
        self.voting_ms += t.voting;
        self.refit_ms += t.refit;
    }

    fn add_icp(&mut self, r: &IcpResult) {
        self.icp_runs += 1;
        self.icp_iterations += r.iterations as u32;
        self.icp_searches += r.searches as u32;
        self.icp_searched_points += r.searched_points as u32;
    }
}

#[derive(Clone, Copy, Debug)]
/// What [`Odometry::push`] returns for one sweep: its pose, its motion, how the pose is
/// obtained and what it costs.
pub struct PoseEstimate {
    /// The sweep's sequence number ([`Sweep::seq`]).
    pub seq: u64,
    /// The sweep's stamp (ns, [`Sweep::stamp_ns`]).
    pub stamp_ns: u64,
    /// Pose of this sweep in the world (= first sweep) frame, velodyne convention.
    pub pose: Isometry3<f64>,
    /// Motion from the previous sweep: maps points of this sweep into the previous one.
    pub delta: Isometry3<f64>,
    /// How the pose is obtained.
    pub status: Status,
    /// The evidence behind the estimate.
    pub health: Health,
    /// Time spent in `push` (ms).
    pub latency_ms: f64,
    /// Time and work per stage of `push`.
    pub stages: StageTimes,
}

/// See the module documentation.
pub struct Odometry {
    cfg: crate::config::Odometry,
    /// `input.max_point_time` (s): the farthest a per-point time may lie from its stamp.
    max_point_time: f32,
    deskewer: Deskewer,
    /// The velocity the current sweep was deskewed with (`None`: not deskewed).
    deskewed_with: Option<Twist>,
    /// Pairwise registration workspace (features, prior-centred / global Hough vote,
    /// re-fit); its pair ICP is off, the odometry runs ICP against its map instead.
    reg: Registration,
    /// Prepared sweeps: `slots[cur]` receives the new sweep, the other holds the last
    /// usable sweep (the vote target). Swapped, never reallocated.
    slots: [Prepared; 2],
    /// Map slot and sweep index of each point the last map insert stored.
    stored: Vec<(u32, u32)>,
    cur: usize,
    /// The slot the last pushed sweep was prepared into ([`Odometry::last_cloud`]).
    last: usize,
    /// World pose of the sweep in the target slot (`None` before the first usable sweep).
    target_pose: Option<Isometry3<f64>>,
    /// Recent sweeps in the world frame: the ICP target.
    map: VoxelMap,
    icp: Icp,
    pose: Isometry3<f64>,
    prior: ConstantVelocity,
    /// The prediction rests on a measured (or seeded) motion and the last sweep did not
    /// fall back: the prior-centred vote can be trusted to look in the right place.
    prior_trusted: bool,
    /// The current sweep is raw, deskewed with the prediction, and gets the second deskew's
    /// polish (see `redeskew`).
    polish_follows: bool,
    /// Variance (m^2) the prediction has gathered along weak directions over the sweeps
    /// since the last measured one: coasting through an acceleration drifts, and a wider
    /// gate lets the vote catch up again.
    coast_var: f64,
    sweeps: u64,
}

/// Milliseconds since `t`.
/// Deskews `slot`'s prepared cloud again, from the velocity `prior` to `measured`, and
/// records it, so that normals computed later turn with the points as the others did.
fn correct(deskewer: &mut Deskewer, slot: &mut Prepared, prior: &Twist, measured: &Twist) {
    deskewer.correct(prior, measured, &mut slot.cloud);
    slot.corrected(prior, measured);
}

/// Inserts `slot`'s cloud at `pose` into `map` and computes the normals of the points the
/// map stored (the others are never read); `stored` is scratch for their slots.
fn insert_into_map(
    map: &mut VoxelMap,
    slot: &mut Prepared,
    pose: &Pose,
    stored: &mut Vec<(u32, u32)>,
    cfg: &LocalMap,
) {
    let min_planarity = cfg.min_planarity;
    stored.clear();
    map.insert_recorded(&slot.cloud.points, &[], pose, |m, i| {
        stored.push((m as u32, i as u32))
    });
    slot.ensure_normals(stored.iter().map(|&(_, i)| i as usize));
    let rot = pose
        .rotation
        .to_rotation_matrix()
        .into_inner()
        .cast::<f32>();
    for &(m, i) in stored.iter() {
        let i = i as usize;
        if min_planarity > 0.0 && !slot.is_planar(i, min_planarity) {
            map.set_normal(m as usize, Normal::zeros());
        } else {
            map.set_normal(m as usize, rot * slot.cloud.normals[i]);
        }
    }
    if cfg.normals == MapNormals::Voxel {
        let planarity = if cfg.min_planarity > 0.0 {
            cfg.min_planarity
        } else {
            0.1
        };
        let viewpoint = nalgebra::Point3::from(pose.translation.vector.cast::<f32>());
        map.refresh_normals(cfg.voxel_normal_points, planarity, &viewpoint);
    }
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// Runs `f`, adding its wall time (ms) to `acc`.
fn timed<R>(acc: &mut f64, f: impl FnOnce() -> R) -> R {
    let t = Instant::now();
    let r = f();
    *acc += ms(t);
    r
}

/// The motion predicted for a sweep before it is measured.
struct Prediction {
    /// Sweep-to-sweep motion of the constant-velocity model.
    delta: Isometry3<f64>,
    /// The sweep's predicted world pose. On the first sweep the pose is only carried
    /// forward: the first sweep defines the world frame.
    guess: Isometry3<f64>,
    /// Variance (m^2) one interval adds to the prediction along a direction the geometry
    /// does not constrain: `odometry.prior_sigma` at a 0.1 s gap, growing with the gap's
    /// square (an acceleration's effect).
    step_var: f64,
    /// Standard deviation (m) of the prediction there: the step's and what coasting
    /// gathered since the last measured sweep; infinite while the prior is not trusted.
    sigma: f64,
    first: bool,
    /// The sweep comes about one interval after the last (none dropped in between).
    on_time: bool,
}

/// A vote against the target sweep and what the odometry may use of it.
struct Vote {
    report: RegistrationReport,
    /// Source -> target, when the peak has the evidence (`odometry.min_peak_votes`) and,
    /// for a prior vote, agrees with the prediction (`odometry.max_prior_deviation`).
    usable: Option<Pose>,
    /// Covariance of `usable`'s translation (target frame, m^2).
    cov: Matrix3<f64>,
    /// No prior: the global vote.
    global: bool,
}

/// A registration candidate for the sweep: its pose and what backs it.
#[derive(Clone, Copy)]
struct Candidate {
    pose: Isometry3<f64>,
    status: Status,
    health: Health,
}

impl Health {
    /// This health with a vote's evidence.
    fn with_vote(mut self, v: &Vote) -> Health {
        let s = &v.report.vote;
        self.peak_votes = s.votes;
        self.peak_ratio = s.peak_ratio.min(1e6) as f32;
        self.inliers = v.report.registered().map_or(0, |r| r.inliers as u32);
        self.dropped_votes = s.dropped_votes + s.out_of_range_votes;
        self.global_vote = v.global;
        self.voted = true;
        self
    }
}

/// Whether candidate `b` (from the global vote) beats `a` (from the prior vote): a healthy
/// ICP beats a failed one, a measured motion one that kept the prior along a weak
/// direction, else the clearly larger inlier fraction wins, and between fractions within
/// [`INLIER_TIE`] the smaller residual. In a scene that repeats itself (a tunnel's lamps
/// and segments) a pose one period off fits almost as well: both fractions are near 1,
/// and their difference is noise where the residual is not.
fn better(a: &Candidate, b: &Candidate) -> bool {
    let rank = |c: &Candidate| match c.status {
        Status::Fallback => 0,
        _ if !c.measured() => 1,
        _ => 2,
    };
    let (ha, hb) = (&a.health, &b.health);
    match rank(b).cmp(&rank(a)) {
        std::cmp::Ordering::Equal
            if (hb.icp_inlier_ratio - ha.icp_inlier_ratio).abs() <= INLIER_TIE =>
        {
            hb.icp_residual < ha.icp_residual
        }
        std::cmp::Ordering::Equal => hb.icp_inlier_ratio > ha.icp_inlier_ratio,
        o => o.is_gt(),
    }
}

/// Inlier fractions of two candidates this close are a tie (see [`better`]).
const INLIER_TIE: f32 = 0.02;

impl Candidate {
    /// The motion was measured (by ICP, and along weak directions by the vote): it may
    /// update the motion model.
    fn measured(&self) -> bool {
        match self.status {
            Status::Ok | Status::Recovered => true,
            Status::Degenerate => self.health.weak_source == WeakSource::Vote,
            Status::Fallback => false,
        }
    }
}

impl Odometry {
    /// An odometry for `cfg`: validates it and sizes every buffer once; errors when `cfg` is
    /// invalid.
    pub fn new(cfg: &Config) -> Result<Odometry> {
        cfg.validate(std::path::Path::new("<odometry config>"))?;
        let o = &cfg.odometry;
        let mut reg_cfg = cfg.clone();
        reg_cfg.refine.icp = false;
        let reg = Registration::new(&reg_cfg)?;
        let mut slots = [reg.new_prepared(), reg.new_prepared()];
        // Point-to-plane reads the map's normals only: a sweep needs the normals of its
        // keypoints and of the points the map stores. Plane-to-plane reads every source
        // point's.
        for s in &mut slots {
            s.set_lazy_normals(cfg.icp.map.cost == crate::config::IcpCost::PointToPlane);
        }
        let mut map = VoxelMap::new(
            cfg.capacity.map_voxels,
            o.map.voxel_size,
            o.map.points_per_voxel,
        );
        // An insert adds to at most one voxel per prepared voxel of the sweep.
        if o.map.normals == MapNormals::Voxel {
            map.track_touched(cfg.capacity.max_voxels);
        }
        Ok(Odometry {
            cfg: o.clone(),
            max_point_time: cfg.input.max_point_time as f32,
            deskewer: Deskewer::new(&cfg.deskew, cfg.capacity.max_points)
                .with_intrinsics(&cfg.intrinsics),
            deskewed_with: None,
            reg,
            slots,
            stored: Vec::with_capacity(cfg.capacity.max_voxels),
            cur: 0,
            last: 0,
            target_pose: None,
            map,
            icp: Icp::new(IcpParams::map(cfg)),
            pose: Isometry3::identity(),
            prior: ConstantVelocity::default(),
            prior_trusted: false,
            polish_follows: false,
            coast_var: 0.0,
            sweeps: 0,
        })
    }

    /// Forgets the trajectory, the prior and the map; the next sweep starts a new world
    /// frame. Buffers are kept (no allocation).
    pub fn reset(&mut self) {
        self.pose = Isometry3::identity();
        self.prior.reset();
        self.map.clear();
        self.target_pose = None;
        self.prior_trusted = false;
        self.coast_var = 0.0;
        self.sweeps = 0;
    }

    /// Seeds the motion prior with a known per-sweep motion (e.g. from wheel odometry at
    /// start-up); otherwise the first prediction is "standing still".
    pub fn seed_motion(&mut self, delta: &Isometry3<f64>, stamp_ns: u64) {
        self.prior.update(delta, stamp_ns);
        self.prior_trusted = true;
    }

    /// Current pose (world <- sensor) of the last sweep.
    pub fn pose(&self) -> &Isometry3<f64> {
        &self.pose
    }

    /// Sweeps pushed since construction or the last [`reset`](Self::reset).
    pub fn sweeps(&self) -> u64 {
        self.sweeps
    }

    /// The last pushed sweep as the odometry registered it (sensor frame: deskewed,
    /// cropped, voxelised), valid until the next `push`: what a loop-closure back end
    /// keeps of a keyframe.
    pub fn last_cloud(&self) -> &[crate::cloud::Point] {
        &self.slots[self.last].cloud.points
    }

    /// Voxels in the local map.
    pub fn map_voxels(&self) -> usize {
        self.map.len()
    }

    /// The odometry's thread pool. `push` runs each sweep as one job on it; from outside
    /// the pool that job goes through rayon's injector queue, which allocates a ~1.5 KB
    /// block per 63 jobs. A streaming loop run inside [`Pool::install`] hands nothing
    /// across threads and allocates nothing per sweep:
    ///
    /// ```no_run
    /// # use houghlo::{Config, Odometry, Sweep};
    /// # let sweeps: Vec<Vec<[f32; 4]>> = Vec::new();
    /// let mut odo = Odometry::new(&Config::default())?;
    /// let pool = odo.pool();
    /// pool.install(|| {
    ///     for (i, points) in sweeps.iter().enumerate() {
    ///         let sweep = Sweep::new(i as u64, i as u64 * 100_000_000, points);
    ///         let _pose = odo.push(&sweep);
    ///     }
    /// });
    /// # Ok::<(), houghlo::Error>(())
    /// ```
    pub fn pool(&self) -> Pool {
        self.reg.pool()
    }

    /// The first per-point time (s from the stamp) farther from the stamp than
    /// `input.max_point_time`: a sweep spans one rotation, so such a time is in other units
    /// than its field says (nanoseconds read as seconds) or corrupt. The sources' sweeps
    /// with one are rejected (`pipeline::run`, the tracker) rather than deskewed with times
    /// the deskew would clamp.
    pub fn point_time_fault(&self, times: &[f32]) -> Option<f32> {
        times
            .iter()
            .copied()
            .find(|t| t.is_finite() && t.abs() > self.max_point_time)
    }

    /// `input.max_point_time` (s), the bound of [`Odometry::point_time_fault`].
    pub fn max_point_time(&self) -> f32 {
        self.max_point_time
    }

    /// Registers one sweep and returns its pose. Never fails: degenerate input keeps the
    /// motion prior and is flagged. Allocates nothing once the buffers are warm (see
    /// [`pool`](Self::pool)).
    pub fn push(&mut self, sweep: &Sweep) -> PoseEstimate {
        // One job on the pool for the whole sweep, so the stages' own `install`s run inline.
        let pool = self.reg.pool();
        pool.install(|| self.push_on_pool(sweep))
    }

    /// The steps of the module documentation, one a line.
    fn push_on_pool(&mut self, sweep: &Sweep) -> PoseEstimate {
        let t0 = Instant::now();
        let mut stages = StageTimes::default();
        let prediction = self.predict(sweep.stamp_ns);
        let (points, deskew) = self.prepare(sweep, &mut stages);
        // A raw sweep deskewed with the predicted motion is deskewed again and polished by
        // ICP once its motion is measured: its first ICP runs to a coarser tolerance.
        self.polish_follows = deskew == Deskewed::Prior
            && !prediction.first
            && self.prior.gap_s(sweep.stamp_ns).is_some();
        let mut c = self.estimate(&prediction, points, &mut stages);
        c.health.deskew = deskew;
        let c = self.redeskew(&prediction, c, sweep.stamp_ns, &mut stages);
        let delta = self.update_motion(&prediction, &c, sweep.stamp_ns);
        self.last = self.cur;
        timed(&mut stages.map_ms, || self.update_map(c.status, points));
        self.sweeps += 1;
        PoseEstimate {
            seq: sweep.seq,
            stamp_ns: sweep.stamp_ns,
            pose: self.pose,
            delta,
            status: c.status,
            health: c.health,
            latency_ms: ms(t0),
            stages,
        }
    }

    /// Step 1: the constant-velocity prediction for a sweep stamped `stamp_ns`.
    fn predict(&self, stamp_ns: u64) -> Prediction {
        let delta = self.prior.predict(stamp_ns);
        let first = self.sweeps == 0;
        let guess = if first {
            self.pose
        } else {
            motion::chain(&self.pose, &delta)
        };
        let gap = self.prior.gap_s(stamp_ns).unwrap_or(0.1).max(0.1);
        let step_var = (self.cfg.prior_sigma * (gap / 0.1).powi(2)).powi(2);
        let sigma = if self.prior_trusted {
            (step_var + self.coast_var.min(COAST_VAR_STEPS * step_var)).sqrt()
        } else {
            f64::INFINITY
        };
        let on_time = match (self.prior.gap_s(stamp_ns), self.prior.last_gap_s()) {
            (Some(gap), Some(last)) => gap <= ON_TIME_GAP * last,
            _ => false,
        };
        Prediction {
            delta,
            guess,
            step_var,
            sigma,
            first,
            on_time,
        }
    }

    /// Step 2: deskew (a raw sweep, once a velocity is known), then crop, voxel grid,
    /// normals and features into the current slot; returns the voxelised points.
    fn prepare(&mut self, sweep: &Sweep, stages: &mut StageTimes) -> (usize, Deskewed) {
        let t = Instant::now();
        // Only a moving sensor smears its sweep; standing still (or not yet measured) the
        // raw points are used as they are.
        let velocity = self.prior.twist_per_second();
        let d = self.deskewer.sweep(sweep, velocity.as_ref());
        stages.deskew_ms = if d.deskewed == Deskewed::No {
            0.0
        } else {
            ms(t)
        };
        let slot = &mut self.slots[self.cur];
        self.reg.voxelize(d.points, d.times, slot);
        // Without a trusted prediction this sweep votes (and the first sweep is the next
        // one's target): describing it now spares that vote describing two sweeps.
        if self.cfg.vote == VoteWhen::Always || !self.prior_trusted {
            self.reg.describe(slot);
            stages.keypoints = slot.features.index.len() as u32;
        }
        // The deskew took the first `capacity.max_points` points: the rest still counts.
        slot.stats.truncated += sweep.points.len() - d.points.len();
        slot.stats.input = sweep.points.len();
        stages.prepare_ms = slot.prepare_ms;
        let pt = &slot.times;
        stages.voxel_ms = pt.voxel_ms;
        stages.normals_ms = pt.normals_ms;
        stages.keypoints_ms = pt.keypoints_ms;
        stages.spfh_ms = pt.spfh_ms;
        stages.fpfh_ms = pt.fpfh_ms;
        // Timed points: deskewed with the velocity, or (none yet, or negligible) not moved.
        let applied = velocity.filter(|_| d.deskewed == Deskewed::Prior);
        self.deskewed_with = d.times.map(|_| applied.unwrap_or_default());
        (slot.cloud.len(), d.deskewed)
    }

    /// Step 3b: a sweep deskewed with the predicted velocity, deskewed again with the
    /// motion just measured (its points corrected in place) and polished by scan-to-map
    /// ICP, when the two velocities move the sweep's points apart by more than
    /// `deskew.refine_above` m. The prediction lags the sweep by a sweep (the motion
    /// model's velocity was measured over the previous interval): through a turn or
    /// braking that lag is centimetres at range. The polish runs without the second deskew
    /// too when the first ICP was coarse (`polish_follows`); an estimate that is not
    /// measured keeps the first ICP's.
    fn redeskew(
        &mut self,
        p: &Prediction,
        c: Candidate,
        stamp_ns: u64,
        st: &mut StageTimes,
    ) -> Candidate {
        let (Some(prior), Some(dt)) = (self.deskewed_with, self.prior.gap_s(stamp_ns)) else {
            return c;
        };
        if !c.measured() || p.first {
            return c;
        }
        let measured = self.velocity_at_stamp(&(self.pose.inverse() * c.pose), dt);
        let worth = self.deskewer.worth_correcting(&prior, &measured);
        // Not worth a second deskew: the polish still refines the first ICP's coarse
        // tolerance.
        if !worth && !self.polish_follows {
            return c;
        }
        let t = Instant::now();
        if worth {
            if self.sweeps == 1 {
                self.redeskew_first(&measured);
            }
            let slot = &mut self.slots[self.cur];
            correct(&mut self.deskewer, slot, &prior, &measured);
            st.deskew_ms += ms(t);
        }
        let slot = &self.slots[self.cur];
        let (src, normals) = (&slot.cloud.points, &slot.cloud.normals);
        let r = timed(&mut st.icp_ms, || {
            self.icp.align(&self.map, src, normals, &c.pose)
        });
        st.add_icp(&r);
        let mut health = c.health;
        // Along a weak direction the first estimate (its vote, or the prior) stands.
        let (pose, status) = self.judge_icp(&r, &c.pose, f64::INFINITY, None, &mut health);
        if status == Status::Degenerate {
            health.weak_source = c.health.weak_source;
        }
        tracing::debug!(
            ?status,
            residual = r.residual,
            iterations = r.iterations,
            "redeskew"
        );
        let deskew = if worth {
            Deskewed::Measured
        } else {
            c.health.deskew
        };
        if status == Status::Fallback {
            // The points (and so the map) are deskewed better either way; the pose of the
            // first ICP stands.
            return Candidate {
                health: Health { deskew, ..c.health },
                ..c
            };
        }
        health.deskew = deskew;
        // A recovered sweep stays recovered: the polish does not change how it was found.
        let status = if c.status == Status::Recovered {
            c.status
        } else {
            status
        };
        Candidate {
            pose,
            status,
            health,
        }
    }

    /// Step 3: the sweep's pose, always finite.
    fn estimate(&mut self, p: &Prediction, points: usize, stages: &mut StageTimes) -> Candidate {
        let health = Health {
            points: points as u32,
            ..Health::default()
        };
        let kept = |status| Candidate {
            pose: p.guess,
            status,
            health,
        };
        let c = match self.target_pose {
            // Empty or tiny sweep: nothing to register, the prior is all we have.
            _ if points < self.cfg.min_points => kept(Status::Degenerate),
            Some(target) if !self.map.is_empty() => self.register(p, &target, health, stages),
            // First usable sweep (or the map was lost): it defines the map.
            _ if p.first => kept(Status::Ok),
            _ => kept(Status::Fallback),
        };
        if motion::is_finite(&c.pose) {
            c
        } else {
            Candidate { pose: p.guess, ..c }
        }
    }

    /// The velocity at this sweep's stamp, from its measured motion `delta` over `dt` s:
    /// that motion's mean velocity belongs to the middle of the interval, so it is
    /// extrapolated half an interval on with the change since the motion model's velocity
    /// (linear in time; through a turn's onset the mean alone lags the stamp by 0.05 s).
    fn velocity_at_stamp(&self, delta: &Pose, dt: f64) -> Twist {
        let mean = se3_log(delta).scaled(1.0 / dt);
        let (Some(before), Some(dt0)) = (self.prior.twist_per_second(), self.prior.last_gap_s())
        else {
            return mean;
        };
        let k = dt / (dt + dt0);
        Twist {
            omega: mean.omega + (mean.omega - before.omega) * k,
            v: mean.v + (mean.v - before.v) * k,
        }
    }

    /// The first sweep could not be deskewed (no motion was known) and is all the map
    /// holds: with the first measured motion it is deskewed and the map rebuilt from it, so
    /// its smear does not stay in the map for the next hundred metres.
    fn redeskew_first(&mut self, measured: &Twist) {
        let (Some(target), first) = (self.target_pose, &mut self.slots[1 - self.cur]) else {
            return;
        };
        if first.cloud.times.len() != first.cloud.len() || first.cloud.is_empty() {
            return;
        }
        correct(&mut self.deskewer, first, &Twist::default(), measured);
        self.map.clear();
        insert_into_map(
            &mut self.map,
            first,
            &target,
            &mut self.stored,
            &self.cfg.map,
        );
    }

    /// Step 4: chains the estimate and feeds the motion model. A measured motion updates
    /// it (the first sweep measures none, so the model stays untrusted); a fallback coasts
    /// on the prediction and distrusts it; anything else coasts.
    fn update_motion(&mut self, p: &Prediction, c: &Candidate, stamp_ns: u64) -> Pose {
        let delta = motion::chain(&self.pose.inverse(), &c.pose);
        self.coast_var = if c.measured() {
            0.0
        } else {
            self.coast_var + p.step_var
        };
        match c.status {
            _ if c.measured() && !p.first => {
                self.prior.update(&delta, stamp_ns);
                self.prior_trusted = true;
            }
            Status::Fallback => {
                self.prior.coast(&p.delta, stamp_ns);
                self.prior_trusted = false;
            }
            _ => self.prior.coast(&p.delta, stamp_ns),
        }
        self.pose = c.pose;
        delta
    }

    /// Step 5: the map around the new pose, and the sweep as the next vote target.
    fn update_map(&mut self, status: Status, points: usize) {
        if points < self.cfg.min_points {
            return;
        }
        let centre = icp::position(&self.pose);
        self.map.remove_far(&centre, self.cfg.map.radius);
        // A fallback pose is only a prediction: it must not corrupt the map (unless there
        // is no map to corrupt yet).
        if status != Status::Fallback || self.map.is_empty() {
            let s = &mut self.slots[self.cur];
            insert_into_map(
                &mut self.map,
                s,
                &self.pose,
                &mut self.stored,
                &self.cfg.map,
            );
        }
        self.target_pose = Some(self.pose);
        self.cur = 1 - self.cur;
    }

    /// The registration strategies in order; each gives a candidate, and the first good
    /// one wins. The prediction is tried even when it is not trusted (the first motion,
    /// the sensor assumed standing still; or after a fallback): the prior gate holds a
    /// car's first metre, and a weak vote falls through to the global vote.
    fn register(
        &mut self,
        p: &Prediction,
        target: &Isometry3<f64>,
        health: Health,
        st: &mut StageTimes,
    ) -> Candidate {
        if let Some(c) = self.track(p, health, st) {
            return c;
        }
        self.describe_slots(st);
        // The prediction as a source -> target transform (the target may be several
        // sweeps back when sweeps in between were unusable).
        let rel_prior = target.inverse() * p.guess;
        let prior = self.vote(Some(&rel_prior), st);
        let a = self.scan_to_map(target, &prior, p, health, st);
        if prior.usable.is_some() && self.fits(&a) {
            return a;
        }
        let global = self.vote(None, st);
        let b = (global.usable.is_some()).then(|| self.scan_to_map(target, &global, p, health, st));
        let best = self.choose(a, b);
        if best.status != Status::Fallback {
            return best;
        }
        let usable = if global.usable.is_some() {
            &global
        } else {
            &prior
        };
        self.pairwise_rescue(target, usable, health, st)
            .unwrap_or(best)
    }

    /// Step 3a, with `odometry.vote = "on_doubt"`: scan-to-map ICP from a trusted
    /// prediction of a sweep on time, the candidate when nothing about it is in doubt (a
    /// healthy, good fit, no weak direction, and the pose moved from the prediction by no
    /// more than `doubt_translation` / `doubt_rotation`); `None` sends the sweep to the
    /// votes.
    fn track(&mut self, p: &Prediction, health: Health, st: &mut StageTimes) -> Option<Candidate> {
        if self.cfg.vote != VoteWhen::OnDoubt || !self.prior_trusted || !p.on_time || p.first {
            return None;
        }
        let r = timed(&mut st.icp_ms, || self.first_icp(&p.guess));
        st.add_icp(&r);
        let mut health = health;
        let (pose, status) = self.judge_icp(&r, &p.guess, p.sigma, None, &mut health);
        let c = Candidate {
            pose,
            status,
            health,
        };
        let (moved, turned) = motion::difference(&p.guess, &pose);
        let calm =
            moved <= self.cfg.doubt_translation && turned.to_degrees() <= self.cfg.doubt_rotation;
        let sure = status == Status::Ok && self.fits(&c) && calm;
        tracing::debug!(?status, moved, turned, sure, "track");
        sure.then_some(c)
    }

    /// Scan-to-map ICP of the current sweep from `init`, coarse when the polish after the
    /// second deskew follows.
    fn first_icp(&mut self, init: &Pose) -> IcpResult {
        let cloud = &self.slots[self.cur].cloud;
        let (pts, nrm) = (&cloud.points, &cloud.normals);
        if self.polish_follows {
            self.icp
                .align_loose(&self.map, pts, nrm, init, COARSE_FIRST_ICP)
        } else {
            self.icp.align(&self.map, pts, nrm, init)
        }
    }

    /// The descriptors of the current sweep and of the target, where they are not computed
    /// yet (`odometry.vote = "on_doubt"` computes them only for a vote).
    fn describe_slots(&mut self, st: &mut StageTimes) {
        for slot in &mut self.slots {
            let t = self.reg.describe(slot);
            let ms = t.normals_ms + t.keypoints_ms + t.spfh_ms + t.fpfh_ms;
            st.prepare_ms += ms;
            st.normals_ms += t.normals_ms;
            st.keypoints_ms += t.keypoints_ms;
            st.spfh_ms += t.spfh_ms;
            st.fpfh_ms += t.fpfh_ms;
        }
        st.keypoints = self.slots[self.cur].features.index.len() as u32;
    }

    /// A Hough vote of the current sweep against the target, relative to `prior` when
    /// given (else global).
    fn vote(&mut self, prior: Option<&Pose>, st: &mut StageTimes) -> Vote {
        let (src, tgt) = (&self.slots[self.cur], &self.slots[1 - self.cur]);
        let report = timed(&mut st.vote_ms, || self.reg.register(src, tgt, prior));
        st.add_vote(&report.time_ms);
        st.correspondences = st.correspondences.max(report.vote.correspondences as u32);
        let cfg = &self.cfg;
        let agrees =
            |t: &Pose| prior.is_none_or(|p| motion::difference(p, t).0 <= cfg.max_prior_deviation);
        let registered = report
            .registered()
            .filter(|_| report.vote.peak_triplets >= cfg.min_peak_votes)
            .filter(|r| agrees(&r.transform));
        let usable = registered.map(|r| r.transform);
        let cov = registered.map_or(Matrix3::zeros(), |r| r.translation_cov);
        tracing::debug!(
            global = prior.is_none(),
            usable = usable.is_some(),
            peak_triplets = report.vote.peak_triplets,
            ratio = report.vote.peak_ratio,
            failure = ?report.outcome.err(),
            "vote"
        );
        Vote {
            report,
            usable,
            cov,
            global: prior.is_none(),
        }
    }

    /// Whether a prior vote's ICP result is taken as is. A poor fit (residual above half
    /// the limit) after a strong vote is a wrong basin more often than bad geometry (a
    /// prior vote that passed on chance triplets, ICP stuck with the rotation degrees off),
    /// so it gets the global vote's chance; good fits, also on an open road's degenerate
    /// sweeps, are kept.
    fn fits(&self, c: &Candidate) -> bool {
        let poor = c.health.icp_residual > 0.5 * self.cfg.max_icp_residual as f32;
        matches!(c.status, Status::Ok | Status::Degenerate) && !poor
    }

    /// The better of the prior vote's and the global vote's candidates; a healthy global
    /// result while the prior was trusted means the prior vote missed: `recovered`.
    fn choose(&self, a: Candidate, b: Option<Candidate>) -> Candidate {
        let mut best = match b {
            Some(b) if better(&a, &b) => b,
            _ => a,
        };
        if best.status == Status::Ok && self.prior_trusted && best.health.global_vote {
            best.status = Status::Recovered;
        }
        best
    }

    /// Scan-to-map ICP of the current sweep from the vote's peak (from the prediction
    /// when the vote is not usable), judged.
    fn scan_to_map(
        &mut self,
        target: &Isometry3<f64>,
        vote: &Vote,
        p: &Prediction,
        health: Health,
        st: &mut StageTimes,
    ) -> Candidate {
        let init = vote.usable.map_or(p.guess, |t| motion::chain(target, &t));
        let r = timed(&mut st.icp_ms, || self.first_icp(&init));
        st.add_icp(&r);
        tracing::debug!(
            iterations = r.iterations,
            converged = r.converged,
            residual = r.residual,
            "scan-to-map ICP"
        );
        let mut health = health.with_vote(vote);
        // The vote's estimate in the world frame, with its covariance there.
        let rot = target.rotation.to_rotation_matrix();
        let unambiguous = vote.report.vote.peak_ratio >= self.cfg.weak_min_peak_ratio;
        let anchor = vote
            .usable
            .filter(|_| unambiguous)
            .map(|_| (init, rot.matrix() * vote.cov * rot.matrix().transpose()));
        let (pose, status) = self.judge_icp(&r, &p.guess, p.sigma, anchor.as_ref(), &mut health);
        Candidate {
            pose,
            status,
            health,
        }
    }

    /// Scan-to-map ICP failed from both votes. When the sweeps are far apart (dropped
    /// frames at speed, a turn) the map may simply not cover what this sweep sees, and a
    /// map never updated after a fallback never recovers. The pairwise registration still
    /// measures the motion: the usable vote, polished by ICP against the previous sweep,
    /// is used when that ICP passes the same health limits, so the map is refreshed from
    /// a measured pose.
    fn pairwise_rescue(
        &mut self,
        target: &Isometry3<f64>,
        vote: &Vote,
        health: Health,
        st: &mut StageTimes,
    ) -> Option<Candidate> {
        let t = vote.usable?;
        // The pair's ICP reads every target normal.
        self.slots[1 - self.cur].ensure_all_normals();
        let (src, tgt) = (&self.slots[self.cur], &self.slots[1 - self.cur]);
        let ir = timed(&mut st.icp_ms, || self.reg.polish(src, tgt, &t));
        st.add_icp(&ir);
        let (ratio, healthy) = self.icp_health(&ir);
        tracing::debug!(
            global = vote.global,
            healthy,
            ratio,
            residual = ir.residual,
            "pairwise ICP"
        );
        if !healthy {
            return None;
        }
        let mut health = health.with_vote(vote);
        health.icp_inlier_ratio = ratio as f32;
        health.icp_residual = ir.residual as f32;
        Some(Candidate {
            pose: motion::chain(target, &ir.pose),
            status: Status::Recovered,
            health,
        })
    }

    /// Inlier fraction of an ICP result and whether it passes the health limits
    /// (`odometry.max_icp_residual`, `min_icp_inlier_ratio`).
    fn icp_health(&self, r: &IcpResult) -> (f64, bool) {
        let ratio = if r.used > 0 {
            r.inliers as f64 / r.used as f64
        } else {
            0.0
        };
        let good = motion::is_finite(&r.pose)
            && r.residual.is_finite()
            && r.residual <= self.cfg.max_icp_residual
            && ratio >= self.cfg.min_icp_inlier_ratio;
        (ratio, good)
    }

    /// Health of a scan-to-map ICP result: the pose to use and its status. A failed ICP
    /// keeps the guess (`fallback`). Along the directions the geometry constrains weakly
    /// (`degenerate`: an open road's axis) the estimate is the vote's, fused with the
    /// guess by their variances (`prior_sigma` for the guess; infinite when the prior is
    /// not trusted), when the two agree within three standard deviations; else, without a
    /// vote, or along a direction nothing constrains (`unobservable_ratio`: a featureless
    /// road, a tunnel's axis) once the prior is trusted, the guess's.
    fn judge_icp(
        &self,
        r: &IcpResult,
        guess: &Isometry3<f64>,
        prior_sigma: f64,
        vote: Option<&(Pose, Matrix3<f64>)>,
        health: &mut Health,
    ) -> (Isometry3<f64>, Status) {
        let (ratio, good) = self.icp_health(r);
        health.icp_inlier_ratio = ratio as f32;
        health.icp_residual = if r.residual.is_finite() {
            r.residual as f32
        } else {
            f32::MAX
        };
        if !good {
            return (*guess, Status::Fallback);
        }
        // Translation block of the information: its eigenvectors with (relatively) tiny
        // eigenvalues are directions the sweep does not observe.
        let h: Matrix3<f64> = r.information.fixed_view::<3, 3>(3, 3).into_owned();
        let eig = h.symmetric_eigen();
        let max = eig.eigenvalues.max();
        // No information at all (or NaN): nothing observed, keep the prediction.
        if max.is_nan() || max <= 0.0 {
            health.weak_source = WeakSource::Prior;
            return (*guess, Status::Degenerate);
        }
        health.degeneracy = (eig.eigenvalues.min() / max).max(0.0) as f32;
        let mut pose = r.pose;
        let mut weakest = (f64::INFINITY, None);
        let mut source = WeakSource::None;
        for k in 0..3 {
            let lambda = eig.eigenvalues[k];
            if lambda >= self.cfg.degeneracy_ratio * max {
                continue;
            }
            let u: Vector3<f64> = eig.eigenvectors.column(k).into_owned();
            let t = pose.translation.vector;
            let observable = lambda >= self.cfg.unobservable_ratio * max;
            let vote = vote.filter(|_| observable || prior_sigma.is_infinite());
            let prior = u.dot(&(guess.translation.vector - t));
            let vote = vote.map(|(v, cov)| (u.dot(&(v.translation.vector - t)), u.dot(&(cov * u))));
            let still = u.dot(&(self.pose.translation.vector - t));
            let (along, from) = weak_estimate(prior, prior_sigma, vote, still);
            pose.translation.vector += u * along;
            tracing::debug!(
                prior,
                ?vote,
                prior_sigma,
                along,
                ?from,
                ?u,
                "weak direction"
            );
            // Any direction left to the prior leaves the sweep unmeasured.
            if source != WeakSource::Prior {
                source = from;
            }
            if lambda < weakest.0 {
                weakest = (lambda, Some(u));
            }
        }
        let Some(u) = weakest.1 else {
            return (pose, Status::Ok);
        };
        let axis = (pose.rotation.inverse() * u).cast::<f32>();
        let sign = if axis[axis.iamax()] < 0.0 { -1.0 } else { 1.0 };
        health.weak_axis = (axis * sign).into();
        health.weak_source = source;
        (pose, Status::Degenerate)
    }
}

/// The first ICP of a raw sweep that is deskewed again and polished converges at this many
/// times `[icp]`'s steps.
const COARSE_FIRST_ICP: f64 = 10.0;

/// A sweep whose gap from the last is at most this many times the last interval comes on
/// time: none was dropped in between (the next interval is twice the last).
const ON_TIME_GAP: f64 = 1.5;

/// Coasting widens the prediction's variance along weak directions by at most this many
/// steps' worth: enough for the vote to catch up with an acceleration the prior missed, not
/// so much that after seconds in a tunnel any vote (its sampling pattern's among them)
/// passes the gate.
const COAST_VAR_STEPS: f64 = 8.0;

/// Smallest standard deviation (m) a vote's translation is given along a weak direction:
/// the keypoints' positions are voxel centroids, and a covariance from a few hundred
/// correspondences would otherwise claim sub-millimetre precision.
const VOTE_SIGMA_FLOOR: f64 = 0.02;

/// The correction along one weak direction (from the ICP pose) and where it came from:
/// `prior` (the guess's offset, standard deviation `prior_sigma`, infinite when untrusted)
/// and the vote's offset and variance, when there is a vote. The vote is used when it agrees
/// with the prior within three combined standard deviations, weighted against it by
/// inverse variance; except when it says the sensor stood still along the direction
/// (`still`: the previous pose's offset) while a trusted prior says it moved: along a
/// direction the scene hardly varies, the sensor's own sampling pattern (rings on a wall,
/// grid keypoints on a rail) matches itself and votes for standing still.
fn weak_estimate(
    prior: f64,
    prior_sigma: f64,
    vote: Option<(f64, f64)>,
    still: f64,
) -> (f64, WeakSource) {
    let Some((meas, var_v)) = vote.filter(|(m, v)| m.is_finite() && v.is_finite()) else {
        return (prior, WeakSource::Prior);
    };
    let var_v = var_v.max(VOTE_SIGMA_FLOOR * VOTE_SIGMA_FLOOR);
    let var_p = prior_sigma * prior_sigma;
    if !var_p.is_finite() {
        return (meas, WeakSource::Vote);
    }
    let sigma_v = var_v.sqrt();
    if (meas - still).abs() < 3.0 * sigma_v && (prior - still).abs() > 6.0 * sigma_v {
        return (prior, WeakSource::Prior);
    }
    let d = meas - prior;
    if d * d > 9.0 * (var_v + var_p) {
        return (prior, WeakSource::Prior);
    }
    (prior + d * var_p / (var_p + var_v), WeakSource::Vote)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_global_candidate_needs_a_clearly_larger_inlier_fraction_or_a_better_fit() {
        let c = |status, inliers: f32, residual: f32| Candidate {
            pose: Isometry3::identity(),
            status,
            health: Health {
                icp_inlier_ratio: inliers,
                icp_residual: residual,
                ..Health::default()
            },
        };
        let prior = c(Status::Ok, 0.95, 0.06);
        // Clearly more inliers wins, whatever the residual.
        assert!(better(&prior, &c(Status::Ok, 0.99, 0.08)));
        assert!(!better(&prior, &c(Status::Ok, 0.90, 0.01)));
        // Within the tie, the better fit wins either way.
        assert!(!better(&prior, &c(Status::Ok, 0.96, 0.061)));
        assert!(better(&prior, &c(Status::Ok, 0.94, 0.059)));
        // A measured motion beats a fallback, whatever the fit.
        assert!(better(
            &c(Status::Fallback, 0.99, 0.01),
            &c(Status::Ok, 0.5, 0.2)
        ));
    }

    #[test]
    fn weak_direction_without_a_vote_keeps_the_prior() {
        assert_eq!(
            weak_estimate(0.4, 0.05, None, -9.0),
            (0.4, WeakSource::Prior)
        );
        let unknown = Some((1.0, f64::INFINITY));
        assert_eq!(
            weak_estimate(0.4, 0.05, unknown, -9.0),
            (0.4, WeakSource::Prior)
        );
    }

    #[test]
    fn an_untrusted_prior_takes_the_vote_whatever_it_says() {
        // Start at speed: the prior says standing still, the vote 2.5 m.
        let (along, from) = weak_estimate(0.0, f64::INFINITY, Some((2.5, 0.01)), 0.0);
        assert_eq!((along, from), (2.5, WeakSource::Vote));
    }

    #[test]
    fn vote_and_prior_are_fused_by_inverse_variance() {
        // Equal variances: the mean; a vote half the sigma gets 4/5 of the weight.
        let (a, _) = weak_estimate(0.0, 0.05, Some((0.02, 0.05 * 0.05)), -9.0);
        assert!((a - 0.01).abs() < 1e-12, "{a}");
        let (a, from) = weak_estimate(0.0, 0.1, Some((0.1, 0.05 * 0.05)), -9.0);
        assert!((a - 0.08).abs() < 1e-12, "{a}");
        assert_eq!(from, WeakSource::Vote);
    }

    #[test]
    fn a_vote_that_disagrees_with_a_trusted_prior_is_not_used() {
        // 3 combined sigmas of (0.05, 0.03) = 0.175 m.
        assert_eq!(
            weak_estimate(0.0, 0.05, Some((0.17, 0.03 * 0.03)), -9.0).1,
            WeakSource::Vote
        );
        assert_eq!(
            weak_estimate(0.0, 0.05, Some((0.18, 0.03 * 0.03)), -9.0),
            (0.0, WeakSource::Prior)
        );
    }

    #[test]
    fn a_vote_for_standing_still_against_a_moving_prior_is_the_sampling_pattern() {
        // Previous pose 1 m back along the road, the prior says 1 m on, the vote 0.99 m
        // back (standing still): not used, however wide the prior.
        let still = -1.0;
        assert_eq!(
            weak_estimate(0.0, 1.0, Some((-0.99, 0.02 * 0.02)), still),
            (0.0, WeakSource::Prior)
        );
        // Standing still, and the prior agrees: the vote is a measurement.
        assert_eq!(
            weak_estimate(-0.98, 0.05, Some((-0.99, 0.02 * 0.02)), still).1,
            WeakSource::Vote
        );
        // Untrusted prior: the vote stands (the first motion may be zero).
        assert_eq!(
            weak_estimate(0.0, f64::INFINITY, Some((-0.99, 0.02 * 0.02)), still).1,
            WeakSource::Vote
        );
    }

    #[test]
    fn a_vote_is_never_trusted_below_the_floor() {
        // A zero covariance is floored: the prior keeps a weight.
        let (a, _) = weak_estimate(0.0, VOTE_SIGMA_FLOOR, Some((0.01, 0.0)), -9.0);
        assert!((a - 0.005).abs() < 1e-12, "{a}");
    }
}
