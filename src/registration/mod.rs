//! Pairwise registration: prepare each sweep once (crop, voxel grid, normals, FPFH), then
//! correspondences -> Hough vote -> re-fit on the peak's inliers -> ICP polish; a global
//! vote then verifies its other distinct peaks the same way.
//!
//! ```text
//! prepare(raw, slot)            cloud::Preprocessor + features::FpfhExtractor
//! register(source, target, prior)
//!   mode       VoteModes::select: global, prior-centred, or coarse prior-centred bins
//!   matching   Matcher::global, or Matcher::with_prior when a prior is given
//!   voting     hough::Hough::vote (relative to the prior when given), peak
//!   refit      weighted Procrustes on the peak triplets' correspondences, then consensus
//!   polish     icp::Icp::align of the source cloud against the target's VoxelMap
//!   verify     global only: refit + polish of the next distinct peaks; the best
//!              determined polish (weakest translation information) wins
//! ```
//!
//! Every buffer lives in [`Registration`] or a [`Prepared`] slot and is sized once from the
//! [`Config`]; a pair allocates nothing after warm-up. All parallel work runs on the
//! workspace's own rayon pool (`threads` threads). A [`Prepared`] slot is independent of
//! the pair, so the odometry prepares each sweep once and swaps slots: the previous sweep's
//! cloud and features are reused as the next target.
//!
//! The transform maps SOURCE points into the TARGET frame. Input that cannot be registered
//! gives a [`Failure`] the caller can match on, beside the vote statistics and stage times
//! of [`RegistrationReport`] — never a panic or a NaN. Over-capacity input is truncated by
//! the documented rules of each stage (`capacity.*` in the config) and reported.

// The stages of a pair's registration (hidden from the documentation, see the crate's).
#[doc(hidden)]
pub mod compat;
#[doc(hidden)]
pub mod features;
#[doc(hidden)]
pub mod hough;
#[doc(hidden)]
pub mod icp;
pub mod learned;
#[doc(hidden)]
pub mod map;
#[doc(hidden)]
pub mod matching;

use std::time::Instant;

use nalgebra::Matrix3;
use serde::Serialize;

use crate::cloud::{Cloud, Normals, PreprocessStats, Preprocessor, normal_radius};
use crate::config::Config;
use crate::geometry::{Pose, Twist, se3_exp, weighted_procrustes};
use crate::pool::Pool;
use crate::registration::features::{FeatureSet, FeatureTimes, FpfhExtractor};
use crate::registration::hough::{
    Hough, HoughParams, HoughSummary, LearnedScorer, RefineMode, Sampler, TruthBin,
};
use crate::registration::icp::{Icp, IcpParams, IcpResult};
use crate::registration::map::VoxelMap;
use crate::registration::matching::{Correspondences, Matcher};
use crate::{RawPoint, Result};

/// Fewest voxelised points a cloud needs to be registered.
pub const MIN_POINTS: usize = 10;

/// A sweep prepared for registration (reusable storage, sized from the config).
pub struct Prepared {
    /// The cropped, voxelised cloud (and its normals' neighbourhood storage).
    pub cloud: Cloud,
    /// The keypoints and their FPFH descriptors.
    pub features: FeatureSet,
    /// What preprocessing kept and dropped.
    pub stats: PreprocessStats,
    /// Time spent preparing (ms).
    pub prepare_ms: f64,
    /// The same time by step.
    pub times: PrepareTimes,
    /// The cloud's normals, computed when prepared or, for a [lazy](Self::set_lazy_normals)
    /// slot, on demand.
    normals: Normals,
    lazy: bool,
    /// The descriptors (`features`) are computed: [`Registration::describe`] computes them
    /// once for a sweep voxelised alone.
    described: bool,
    /// A correction applied to the cloud's points since it was prepared, as (before,
    /// after) velocities: a normal computed later from the points as prepared turns with
    /// it, as the ones computed before did.
    turn: Option<(Twist, Twist)>,
}

impl Prepared {
    /// Lazy: preparing computes only the normals the descriptors read (the keypoints' in
    /// `grid` mode); the others stay zero until [`ensure_normals`](Self::ensure_normals)
    /// or [`ensure_all_normals`](Self::ensure_all_normals) computes them, from the cloud as
    /// it was prepared. The odometry's slots are lazy: its map stores a fraction of each
    /// sweep, and only those points need a normal.
    pub fn set_lazy_normals(&mut self, lazy: bool) {
        self.lazy = lazy;
    }

    /// Computes the missing normals of the points `which`; returns the fallbacks among
    /// them. Uses the current rayon pool; allocates nothing.
    pub fn ensure_normals(&mut self, which: impl Iterator<Item = usize>) -> usize {
        let fallbacks = self.normals.at(&mut self.cloud, which);
        self.turn_new_normals();
        fallbacks
    }

    /// Whether the descriptors are computed (see [`Registration::describe`]).
    pub fn is_described(&self) -> bool {
        self.described
    }

    /// Lazy and the descriptors read only the keypoints' normals.
    fn keypoint_normals_only(&self, fpfh: &FpfhExtractor) -> bool {
        self.lazy && !fpfh.needs_all_normals()
    }

    /// Whether the normal of point `i` comes from a surface-like neighbourhood (see
    /// [`Normals::is_planar`]).
    pub fn is_planar(&self, i: usize, min_planarity: f64) -> bool {
        self.normals.is_planar(i, min_planarity)
    }

    /// Computes every missing normal; returns the fallbacks among them.
    pub fn ensure_all_normals(&mut self) -> usize {
        let fallbacks = self.normals.all(&mut self.cloud);
        self.turn_new_normals();
        fallbacks
    }

    /// Records that the cloud's points (with their times, `cloud.times`) were moved by
    /// [`crate::odometry::deskew::Deskewer::correct`] from the velocity `before` to `after`; the
    /// normals it turned were the ones computed then.
    pub fn corrected(&mut self, before: &Twist, after: &Twist) {
        self.turn = Some((*before, *after));
    }

    /// Turns the normals just computed by the recorded correction at each point's time.
    fn turn_new_normals(&mut self) {
        let Some((before, after)) = self.turn else {
            return;
        };
        let Cloud { normals, times, .. } = &mut self.cloud;
        for &i in self.normals.last_computed() {
            let (Some(n), Some(&t)) = (normals.get_mut(i as usize), times.get(i as usize)) else {
                continue;
            };
            let t = t as f64;
            let rot = (se3_exp(&after.scaled(t)) * se3_exp(&before.scaled(-t))).rotation;
            *n = (rot * n.cast::<f64>()).cast::<f32>();
        }
    }
}

/// Wall time of the steps of preparing a sweep (ms).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct PrepareTimes {
    /// Crop and voxel grid.
    pub voxel_ms: f64,
    /// PCA normals.
    pub normals_ms: f64,
    /// Keypoint selection (and the descriptors' support cloud and grid).
    pub keypoints_ms: f64,
    /// SPFH of the support points.
    pub spfh_ms: f64,
    /// FPFH of the keypoints.
    pub fpfh_ms: f64,
}

/// Wall time per stage (ms).
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct StageTimes {
    /// Preparing the source / target inside this call (0 when prepared beforehand).
    pub prepare_source: f64,
    /// Preparing the target inside this call (0 when prepared beforehand).
    pub prepare_target: f64,
    /// Feature matching.
    pub matching: f64,
    /// Triplet voting and the peak.
    pub voting: f64,
    /// Re-fit from the peak.
    pub refit: f64,
    /// ICP polish of the winning peak.
    pub icp: f64,
    /// Re-fit and polish of a global vote's other distinct peaks (`refine.hypotheses`).
    pub verify: f64,
    /// The whole call.
    pub total: f64,
}

/// Why a pair could not be registered.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum Failure {
    /// A cloud has fewer than [`MIN_POINTS`] voxelised points.
    #[error("too few points after preprocessing")]
    TooFewPoints,
    /// Fewer than 3 feature correspondences: no triplet can be drawn.
    #[error("fewer than 3 correspondences")]
    TooFewCorrespondences,
    /// Triplets were drawn, none passed the tuple test: no vote, no peak.
    #[error("no triplet passed the tuple test")]
    NoTripletPassed,
}

impl Serialize for Failure {
    /// As its message (the reports' `failure` field is a string).
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

/// What the vote saw; reported whether or not the pair registered.
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct VoteStats {
    /// Raw votes in the peak bin, and of the second peak.
    pub votes: u32,
    /// Raw votes in the second peak bin.
    pub second_votes: u32,
    /// Smoothed scores of the peak and the second peak, and their ratio (>= 1, infinite
    /// when there is no second peak, below 1 when verification chose a lower peak).
    pub peak_score: f64,
    /// Smoothed score of the second peak.
    pub second_score: f64,
    /// Peak score over second peak score.
    pub peak_ratio: f64,
    /// Triplets that voted within `hough.inlier_radius` of the peak: its evidence.
    pub peak_triplets: u32,
    /// Feature correspondences the vote drew from.
    pub correspondences: usize,
    /// Correspondences dropped for want of room in the list (the least reliable first).
    pub correspondences_dropped: usize,
    /// Triplets drawn.
    pub triplets_tested: u32,
    /// Triplets that passed the tuple test (the votes cast).
    pub triplets_passed: u32,
    /// Votes dropped because a table was full, and votes outside the key range.
    pub dropped_votes: u32,
    /// Votes outside the key range of the table.
    pub out_of_range_votes: u32,
    /// Passing triplets not voted because the vote records (`capacity.max_triplets`) were
    /// full.
    pub unrecorded_votes: u32,
    /// Occupied bins after merging.
    pub bins: u32,
    /// With `sampler = "graph"`: neighbours stored in the compatibility graph (twice its
    /// edges), and compatible neighbours dropped because `capacity.graph_edges` was full.
    pub graph_edges: u32,
    /// Compatible neighbours dropped for want of room in `capacity.graph_edges`.
    pub graph_dropped: u32,
    /// Distinct peaks of a global vote verified (`refine.hypotheses`; 0 with a prior),
    /// and which won (0: the peak). When another won, the peak fields above describe it
    /// and the second ones the top peak, so `peak_ratio` is below 1.
    pub hypotheses: u32,
    /// Which verified peak won (0: the top peak).
    pub hypothesis: u32,
}

/// What the ICP polish of a pair did.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct PolishStats {
    /// RMS residual (m), matched points, iterations.
    pub residual: f64,
    /// Source points matched at the polished pose.
    pub inliers: usize,
    /// ICP iterations run.
    pub iterations: usize,
    /// Whether the ICP converged before its iteration limit.
    pub converged: bool,
    /// [`crate::registration::icp::IcpResult::translation_observability`] at the polished pose: near 0
    /// when the geometry leaves a direction of translation free.
    pub observability: f64,
    /// [`crate::registration::icp::IcpResult::translation_information`]'s smallest eigenvalue: the
    /// kernel-weighted matches along the least observed direction of translation.
    pub weakest_information: f64,
}

/// A registered pair.
#[derive(Clone, Copy, Debug)]
pub struct Registered {
    /// Source -> target: the polished transform (or the re-fit when the polish is off or
    /// failed).
    pub transform: Pose,
    /// The intermediate estimates, for the ablation: the peak's bin centre and the re-fit.
    pub bin_centre: Pose,
    /// The re-fit of the peak's correspondences.
    pub refit: Pose,
    /// Correspondences within `refine.refit_threshold x v` of the re-fitted transform.
    pub inliers: usize,
    /// Covariance (m^2, target frame) of the re-fit's translation: the scatter of the
    /// inliers' residuals over their count. Along a direction `u`, `u^T C u` is how well
    /// the features alone fix the motion there (an open road's along-road translation).
    pub translation_cov: Matrix3<f64>,
    /// `None` when `refine.icp` is off.
    pub polish: Option<PolishStats>,
}

/// Outcome of registering one pair, with the vote's statistics and the stage times.
#[derive(Clone, Copy, Debug)]
pub struct RegistrationReport {
    /// The registered pair, or why it could not be registered.
    pub outcome: std::result::Result<Registered, Failure>,
    /// What the vote saw.
    pub vote: VoteStats,
    /// Wall time per stage (ms).
    pub time_ms: StageTimes,
}

impl RegistrationReport {
    /// The registered pair, if any.
    pub fn registered(&self) -> Option<&Registered> {
        self.outcome.as_ref().ok()
    }

    /// The transform when registered, else `fallback` (the prior, or the identity).
    pub fn transform_or(&self, fallback: &Pose) -> Pose {
        self.registered().map_or(*fallback, |r| r.transform)
    }
}

/// What backs a registered pair, against the odometry's thresholds
/// (`odometry.min_peak_votes`, `max_icp_residual`, `min_icp_inlier_ratio`).
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct Evidence {
    /// Triplets that voted near the peak.
    pub peak_triplets: u32,
    /// The least `peak_triplets` the odometry accepts.
    pub min_peak_votes: u32,
    /// RMS residual and matched fraction of the ICP polish (`None`: no polish).
    pub icp_residual: Option<f64>,
    /// The largest RMS residual (m) the odometry accepts.
    pub max_icp_residual: f64,
    /// Matched fraction of the polish's source points, `None` without a polish.
    pub icp_inlier_ratio: Option<f64>,
    /// The least matched fraction the odometry accepts.
    pub min_icp_inlier_ratio: f64,
    /// How well the ICP observes the weakest direction of translation (0..1), against
    /// `odometry.unobservable_ratio`: below it (a plane, ground and rails) the motion along
    /// that direction is arbitrary, however well the rest fits.
    pub icp_observability: Option<f64>,
    /// The least observability the odometry accepts (`odometry.unobservable_ratio`).
    pub min_observability: f64,
}

impl Evidence {
    /// The evidence of `r` (its polish `polish`, `source_voxels` voxelised source points)
    /// against `cfg`'s thresholds.
    pub fn of(
        cfg: &crate::Config,
        r: &RegistrationReport,
        polish: Option<&PolishStats>,
        source_voxels: usize,
    ) -> Evidence {
        let o = &cfg.odometry;
        // The polish uses an even stride of at most `icp.pair.max_points` source points.
        let max = cfg.icp.pair.max_points.max(1);
        let used = source_voxels / source_voxels.div_ceil(max).max(1);
        Evidence {
            peak_triplets: r.vote.peak_triplets,
            min_peak_votes: o.min_peak_votes,
            icp_residual: polish.map(|p| p.residual),
            max_icp_residual: o.max_icp_residual,
            icp_inlier_ratio: polish.map(|p| p.inliers as f64 / used.max(1) as f64),
            min_icp_inlier_ratio: o.min_icp_inlier_ratio,
            icp_observability: polish.map(|p| p.observability),
            min_observability: o.unobservable_ratio,
        }
    }

    /// Every threshold is met: the pair counts as registered.
    pub fn enough(&self) -> bool {
        self.peak_triplets >= self.min_peak_votes
            && self
                .icp_residual
                .is_none_or(|x| x.is_finite() && x <= self.max_icp_residual)
            && self
                .icp_inlier_ratio
                .is_none_or(|x| x >= self.min_icp_inlier_ratio)
            && self
                .icp_observability
                .is_none_or(|x| x >= self.min_observability)
    }

    /// Which thresholds were missed, as one sentence.
    pub fn why(&self) -> String {
        format!(
            "too little evidence: {} triplets at the peak (at least {}), ICP residual {} m (at \
             most {}), ICP inlier ratio {} (at least {}), translation observability {} (at \
             least {})",
            self.peak_triplets,
            self.min_peak_votes,
            self.icp_residual.map_or("-".into(), |x| format!("{x:.3}")),
            self.max_icp_residual,
            self.icp_inlier_ratio
                .map_or("-".into(), |x| format!("{x:.2}")),
            self.min_icp_inlier_ratio,
            self.icp_observability
                .map_or("-".into(), |x| format!("{x:.3}")),
            self.min_observability
        )
    }
}

/// The three votes a pair can run, as data: the global vote (no prior), the
/// prior-centred vote with fine bins, and the coarse prior-centred vote for long predicted
/// motions (`[hough.global]`, `[hough.prior]`).
struct VoteModes {
    global: HoughParams,
    prior: HoughParams,
    coarse_prior: HoughParams,
    coarse_beyond: f64,
}

impl VoteModes {
    /// The modes of `cfg`; reads the learned weights when `hough.refine = "learned"`.
    fn new(cfg: &Config) -> Result<VoteModes> {
        let (h, v) = (&cfg.hough, cfg.preprocess.voxel_size);
        let refine = h.refine_mode();
        let learned = match refine {
            // A config built in code (not read from a file) is checked here: the error
            // names the key as well as the file.
            RefineMode::Learned => crate::registration::learned::load(h.refine_weights.as_deref())
                .map_err(|e| crate::Error::Input(format!("hough.refine_weights: {e}")))?,
            _ => LearnedScorer::raw_votes(),
        };
        let mode = |rot_bin: f64, trans_bin: f64, min_edge: f64, triplets: usize| HoughParams {
            rot_bin,
            trans_bin,
            tuple_tol: (h.tuple_tolerance * v) as f32,
            min_edge: (min_edge * v) as f32,
            triplets,
            sampler: Sampler::Uniform,
            seed: h.seed,
            refine,
            learned,
            smooth_sigma: h.smooth_sigma,
            smooth_candidates: h.smooth_candidates,
            inlier_radius: h.inlier_radius as i32,
            second_peak_radius: h.second_peak_radius as i32,
        };
        let (g, p) = (&h.global, &h.prior);
        // The learned scorer is trained on global votes; around a prior, Gaussian.
        let around_prior = |mut m: HoughParams| {
            if m.refine == RefineMode::Learned {
                m.refine = RefineMode::Gaussian;
            }
            m
        };
        let global = match g.sampler {
            Sampler::Uniform => mode(g.rot_bin, g.trans_bin, g.min_edge, g.triplets),
            Sampler::Graph => HoughParams {
                sampler: Sampler::Graph,
                ..mode(g.rot_bin, g.trans_bin, g.min_edge, g.graph_triplets)
            },
        };
        Ok(VoteModes {
            global,
            prior: around_prior(mode(p.rot_bin, p.trans_bin, p.min_edge, p.triplets)),
            coarse_prior: around_prior(mode(g.rot_bin, g.trans_bin, g.min_edge, p.coarse_triplets)),
            coarse_beyond: p.coarse_beyond,
        })
    }

    /// Whether a mode draws from the compatibility graph (which then needs its buffers).
    fn uses_graph(&self) -> bool {
        [&self.global, &self.prior, &self.coarse_prior]
            .iter()
            .any(|m| m.sampler == Sampler::Graph)
    }

    /// Fine bins only for a prior of small motion: keypoints of sweeps metres apart are
    /// sampled differently and their triplets scatter like the global vote's.
    fn select(&self, prior: Option<&Pose>) -> &HoughParams {
        match prior {
            Some(p) if p.translation.vector.norm() <= self.coarse_beyond => &self.prior,
            Some(_) => &self.coarse_prior,
            None => &self.global,
        }
    }
}

/// Everything but the thread pool (so the pool can run a closure borrowing the rest).
struct Workspace {
    voxel: f64,
    refine: crate::config::Refine,
    mutual_triplets: bool,
    /// Triplets voting within this many bins of the peak feed the re-fit.
    inlier_radius: i32,
    modes: VoteModes,
    icp: Icp,
    /// The pair polish on `refine.screen_points` points: ranks a global vote's distinct
    /// peaks (`refine.hypotheses`).
    screen: Icp,
    pre: Preprocessor,
    /// Points of a prepared cloud (`capacity.max_voxels`) and the PCA normal radius (m).
    capacity: usize,
    normal_radius: f32,
    fpfh: FpfhExtractor,
    matcher: Matcher,
    corr: Correspondences,
    hough: Hough,
    /// Votes of the peak triplets per correspondence (re-fit weights).
    weights: Vec<u32>,
    /// The target cloud of the pair polish.
    map: VoxelMap,
}

/// The registration workspace. See the module documentation.
pub struct Registration {
    pool: Pool,
    ws: Workspace,
    /// Slots of [`Registration::register_raw`], made by its first call: a caller that
    /// prepares its own slots (the odometry) does not pay for them (~340 B a voxel of
    /// `capacity.max_voxels`).
    slots: Option<Box<[Prepared; 2]>>,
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

impl Registration {
    /// Builds the workspace: every buffer sized from `cfg`, and a rayon pool of
    /// `threads` threads.
    pub fn new(cfg: &Config) -> Result<Registration> {
        let pool = Pool::new(cfg.threads)?;
        Ok(Registration {
            pool,
            ws: Workspace::new(cfg)?,
            slots: None,
        })
    }

    /// The workspace of `cfg` on an existing pool (`threads` is then the pool's): a second
    /// workspace beside the odometry's (loop closure's verification) shares its threads,
    /// and its calls from inside that pool run inline, allocating nothing.
    pub fn with_pool(cfg: &Config, pool: Pool) -> Result<Registration> {
        Ok(Registration {
            pool,
            ws: Workspace::new(cfg)?,
            slots: None,
        })
    }

    /// A new prepared-sweep slot (allocates; do it at start-up).
    pub fn new_prepared(&self) -> Prepared {
        Prepared {
            cloud: self.ws.pre.new_cloud(),
            features: self.ws.fpfh.new_features(),
            stats: PreprocessStats::default(),
            prepare_ms: 0.0,
            times: PrepareTimes::default(),
            normals: Normals::new(self.ws.capacity, self.ws.normal_radius),
            lazy: false,
            described: false,
            turn: None,
        }
    }

    /// The workspace's thread pool. Each call (`prepare`, `register`, ...) made from
    /// outside the pool hands one job to rayon's global queue, whose block list allocates
    /// one ~1.5 KB block per 63 jobs; calls made inside [`Pool::install`] run inline and
    /// allocate nothing, so a streaming loop runs there.
    pub fn pool(&self) -> Pool {
        self.pool.clone()
    }

    /// Crop, voxelise, normals and features of `raw` into `out`. Allocates nothing.
    pub fn prepare(&mut self, raw: &[RawPoint], out: &mut Prepared) {
        self.prepare_timed(raw, None, out);
    }

    /// [`prepare`](Self::prepare), keeping each voxel's mean time (`out.cloud.times`) when
    /// the points' `times` are given (a deskewed raw sweep).
    pub fn prepare_timed(&mut self, raw: &[RawPoint], times: Option<&[f32]>, out: &mut Prepared) {
        let ws = &mut self.ws;
        self.pool.install(|| ws.prepare(raw, times, out));
    }

    /// The geometry half of [`prepare_timed`](Self::prepare_timed): crop, voxel grid and
    /// the normals' index (every normal unless the slot is lazy), without the descriptors;
    /// [`describe`](Self::describe) adds them when a vote needs them. Allocates nothing.
    pub fn voxelize(&mut self, raw: &[RawPoint], times: Option<&[f32]>, out: &mut Prepared) {
        let ws = &mut self.ws;
        self.pool.install(|| ws.voxelize(raw, times, out));
    }

    /// The descriptors of a sweep [voxelised](Self::voxelize) alone, from its points as
    /// they are now (deskewed again since, if it was); nothing when it is described
    /// already. Returns the time of the steps it ran. Allocates nothing.
    pub fn describe(&mut self, out: &mut Prepared) -> PrepareTimes {
        let ws = &mut self.ws;
        self.pool.install(|| ws.describe(out))
    }

    /// Registers `source` to `target` (transform: source -> target). With a `prior`
    /// (predicted source -> target), correspondences are gated around the prediction and
    /// votes are binned relative to it. Allocates nothing.
    pub fn register(
        &mut self,
        source: &Prepared,
        target: &Prepared,
        prior: Option<&Pose>,
    ) -> RegistrationReport {
        let ws = &mut self.ws;
        self.pool.install(|| ws.register(source, target, prior))
    }

    /// Point-to-plane ICP of `source` against `target` (source -> target) from `init`, with
    /// the `[icp.pair]` parameters: the polish `register` applies when `refine.icp` is on,
    /// for a caller that registered with it off. Allocates nothing.
    pub fn polish(&mut self, source: &Prepared, target: &Prepared, init: &Pose) -> IcpResult {
        let ws = &mut self.ws;
        self.pool.install(|| ws.polish(source, target, init))
    }

    /// Prepares both raw sweeps into internal slots and registers them. The first call
    /// allocates the slots; later calls allocate nothing.
    pub fn register_raw(
        &mut self,
        source: &[RawPoint],
        target: &[RawPoint],
        prior: Option<&Pose>,
    ) -> RegistrationReport {
        if self.slots.is_none() {
            self.slots = Some(Box::new([self.new_prepared(), self.new_prepared()]));
        }
        let ws = &mut self.ws;
        let [s, t] = self.slots.as_deref_mut().expect("made just above");
        self.pool.install(|| {
            let t0 = Instant::now();
            ws.prepare(source, None, s);
            ws.prepare(target, None, t);
            let mut r = ws.register(s, t, prior);
            r.time_ms.prepare_source = s.prepare_ms;
            r.time_ms.prepare_target = t.prepare_ms;
            r.time_ms.total = ms(t0);
            r
        })
    }

    /// The correspondences of the last [`register`](Self::register) as (source point,
    /// target point) indices into the prepared clouds, mutual pairs first, and how many
    /// are mutual.
    pub fn last_correspondences(&self) -> (&[(u32, u32)], usize) {
        let c = &self.ws.corr;
        (&c.pairs, c.mutual.min(c.pairs.len()))
    }

    /// Where `truth` (source -> target) fell in the table of the last vote, made with
    /// `prior` (the same as given to [`register`](Self::register)): see
    /// [`Hough::truth_bin`]. A diagnostic; it scans the table.
    pub fn truth_bin(&self, truth: &Pose, prior: Option<&Pose>) -> Option<TruthBin> {
        self.ws.hough.truth_bin(truth, self.ws.modes.select(prior))
    }

    /// The learned scorer's training samples of the last vote, made with `prior` as given
    /// to [`register`](Self::register): see [`Hough::samples`]. Appends to `out`.
    pub fn samples(
        &mut self,
        truth: &Pose,
        prior: Option<&Pose>,
        out: &mut crate::registration::learned::PairSamples,
    ) -> usize {
        let p = self.ws.modes.select(prior).clone();
        self.ws.hough.samples(truth, &p, out)
    }

    /// The internal slots filled by the last [`Registration::register_raw`] (source,
    /// target); `None` before its first call.
    pub fn last_prepared(&self) -> Option<(&Prepared, &Prepared)> {
        self.slots.as_deref().map(|[s, t]| (s, t))
    }
}

impl Workspace {
    fn new(cfg: &Config) -> Result<Workspace> {
        let ip = IcpParams::pair(cfg);
        let matcher = Matcher::new(cfg);
        let modes = VoteModes::new(cfg)?;
        let c = &cfg.capacity;
        let hough = Hough::new(
            cfg.threads,
            c.hough_bins,
            c.max_triplets,
            cfg.hough.smooth_candidates,
        );
        let hough = match modes.uses_graph() {
            true => hough.with_graph(c.max_correspondences, c.graph_edges),
            false => hough,
        };
        let hough = hough.with_peaks(match cfg.refine.icp {
            true => cfg.refine.hypotheses,
            false => 1,
        });
        Ok(Workspace {
            voxel: cfg.preprocess.voxel_size,
            refine: cfg.refine.clone(),
            mutual_triplets: cfg.hough.mutual_triplets,
            inlier_radius: cfg.hough.inlier_radius as i32,
            modes,
            hough,
            weights: vec![0; cfg.capacity.max_correspondences],
            // Voxels of twice the association radius: a query visits at most 8 of them.
            map: VoxelMap::new(
                cfg.capacity.max_voxels,
                2.0 * ip.max_distance,
                cfg.icp.pair.points_per_voxel,
            ),
            screen: Icp::new(IcpParams {
                max_points: cfg.refine.screen_points,
                ..ip.clone()
            }),
            icp: Icp::new(ip),
            // Each prepared cloud keeps its own normals.
            pre: Preprocessor::with_normals(cfg, 0),
            capacity: cfg.capacity.max_voxels,
            normal_radius: normal_radius(cfg),
            fpfh: FpfhExtractor::new(cfg),
            corr: matcher.new_correspondences(),
            matcher,
        })
    }

    fn prepare(&mut self, raw: &[RawPoint], times: Option<&[f32]>, out: &mut Prepared) {
        self.voxelize(raw, times, out);
        self.describe(out);
    }

    /// The geometry of a sweep: crop, voxel grid, the normals' neighbour index (and every
    /// normal for a slot that is not lazy).
    fn voxelize(&mut self, raw: &[RawPoint], times: Option<&[f32]>, out: &mut Prepared) {
        let t0 = Instant::now();
        out.turn = None;
        out.described = false;
        out.features.clear();
        out.stats = self.pre.voxelize_timed(raw, times, &mut out.cloud);
        let voxel_ms = ms(t0);
        let t1 = Instant::now();
        out.normals.index(&mut out.cloud);
        if !out.keypoint_normals_only(&self.fpfh) {
            out.stats.normal_fallbacks = out.normals.all(&mut out.cloud);
        }
        out.prepare_ms = ms(t0);
        out.times = PrepareTimes {
            voxel_ms,
            normals_ms: ms(t1),
            ..PrepareTimes::default()
        };
    }

    /// The descriptors of a voxelised sweep (once: a described sweep is left as it is);
    /// returns the time of this call's steps, which are also added to `out.times`.
    fn describe(&mut self, out: &mut Prepared) -> PrepareTimes {
        if out.described {
            return PrepareTimes::default();
        }
        out.described = true;
        let t0 = Instant::now();
        let describe = out.cloud.len() >= MIN_POINTS;
        let (f, normals_ms) = if !describe {
            (FeatureTimes::default(), 0.0)
        } else if out.keypoint_normals_only(&self.fpfh) {
            // Keypoints by position, then only their normals, then the descriptors.
            let t = Instant::now();
            self.fpfh.select(&out.cloud.points, &mut out.features);
            let selection_ms = ms(t);
            let t = Instant::now();
            let keypoints = out.features.index.iter().map(|&i| i as usize);
            out.stats.normal_fallbacks += out.normals.at(&mut out.cloud, keypoints);
            // A sweep deskewed again since it was voxelised turns these normals as it
            // turned the ones computed before.
            out.turn_new_normals();
            let normals_ms = ms(t);
            let mut f = self
                .fpfh
                .describe(&out.cloud, &mut out.features, Instant::now());
            f.keypoints_ms += selection_ms;
            (f, normals_ms)
        } else {
            (self.fpfh.compute(&out.cloud, &mut out.features), 0.0)
        };
        if !describe {
            out.features.clear();
        }
        let times = PrepareTimes {
            voxel_ms: 0.0,
            normals_ms,
            keypoints_ms: f.keypoints_ms,
            spfh_ms: f.spfh_ms,
            fpfh_ms: f.fpfh_ms,
        };
        out.prepare_ms += ms(t0);
        out.times.normals_ms += normals_ms;
        out.times.keypoints_ms += f.keypoints_ms;
        out.times.spfh_ms += f.spfh_ms;
        out.times.fpfh_ms += f.fpfh_ms;
        times
    }

    /// Runs [`parts`](Self::parts) and reports it with its statistics and total time.
    fn register(
        &mut self,
        src: &Prepared,
        tgt: &Prepared,
        prior: Option<&Pose>,
    ) -> RegistrationReport {
        let t0 = Instant::now();
        let (mut vote, mut t) = (VoteStats::default(), StageTimes::default());
        let outcome = self.parts(src, tgt, prior, &mut vote, &mut t);
        t.total = ms(t0);
        RegistrationReport {
            outcome,
            vote,
            time_ms: t,
        }
    }

    /// The pipeline of the module documentation, one labelled step a line.
    fn parts(
        &mut self,
        src: &Prepared,
        tgt: &Prepared,
        prior: Option<&Pose>,
        vote: &mut VoteStats,
        t: &mut StageTimes,
    ) -> std::result::Result<Registered, Failure> {
        if src.cloud.len() < MIN_POINTS || tgt.cloud.len() < MIN_POINTS {
            return Err(Failure::TooFewPoints);
        }
        timed(&mut t.matching, || {
            self.match_features(src, tgt, prior, vote)
        });
        let centre = timed(&mut t.voting, || self.vote(src, tgt, prior, vote))?;
        let peak = self.fit_peak(src, tgt, centre, [&mut t.refit, &mut t.icp]);
        Ok(match prior {
            None => timed(&mut t.verify, || self.verify(src, tgt, peak, vote)),
            Some(_) => peak,
        })
    }

    /// The re-fit and the polish of the peak whose bin centre is `centre`, timed into `ms` =
    /// [re-fit, polish]; the polish's map is loaded with the target first.
    fn fit_peak(
        &mut self,
        src: &Prepared,
        tgt: &Prepared,
        centre: Pose,
        ms: [&mut f64; 2],
    ) -> Registered {
        let [refit_ms, icp_ms] = ms;
        let (refit, inliers, translation_cov) = timed(refit_ms, || self.refit(src, tgt, &centre));
        let (transform, polish) = timed(icp_ms, || self.polish_if_on(src, tgt, &refit, true));
        Registered {
            transform,
            bin_centre: centre,
            refit,
            inliers,
            translation_cov,
            polish,
        }
    }

    /// A global vote's distinct peaks, each re-fitted (the top one already is) and screened:
    /// the best determined screen ([`determination`]) wins, and `vote` then describes its
    /// peak.
    fn verify(
        &mut self,
        src: &Prepared,
        tgt: &Prepared,
        peak: Registered,
        vote: &mut VoteStats,
    ) -> Registered {
        let n = self.hough.distinct_peaks().len();
        vote.hypotheses = n as u32;
        if n < 2 || !self.refine.icp {
            return peak;
        }
        // Every peak, the top one included, is polished on `refine.screen_points` points
        // (screened); the best determined screen wins and only it, when not the top, is
        // polished in full, from where its screen ended.
        let (top_pose, top_det) = self.screen_polish(src, &peak.refit);
        let (mut chosen, mut best_pose, mut best_det) = (0, top_pose, top_det);
        let mut fit = None;
        for i in 1..n {
            let Some(centre) = self.hough.select_peak(i, &self.modes.global) else {
                break;
            };
            let (refit, inliers, cov) = self.refit(src, tgt, &centre);
            let (pose, det) = self.screen_polish(src, &refit);
            if det > best_det && !same_solution(&pose, &best_pose, self.voxel) {
                (chosen, best_pose, best_det) = (i, pose, det);
                fit = Some((centre, refit, inliers, cov));
            }
        }
        let best = match fit {
            None => peak,
            Some((bin_centre, refit, inliers, translation_cov)) => {
                let (transform, polish) = self.polish_if_on(src, tgt, &best_pose, false);
                Registered {
                    transform,
                    bin_centre,
                    refit,
                    inliers,
                    translation_cov,
                    polish,
                }
            }
        };
        self.describe_chosen(best, chosen, vote)
    }

    /// The screen of [`verify`](Self::verify): the polish on `refine.screen_points` points
    /// from `init`, its pose and [`determination`] (0 when it failed).
    fn screen_polish(&mut self, src: &Prepared, init: &Pose) -> (Pose, f64) {
        let ir = self.screen.align(&self.map, &src.cloud.points, &[], init);
        let weakest = ir.translation_information().0;
        match usable(&ir) && weakest.is_finite() {
            true => (ir.pose, determination(weakest)),
            false => (*init, 0.0),
        }
    }

    /// Makes distinct peak `chosen` the vote's peak in `vote` and the diagnostics.
    fn describe_chosen(
        &mut self,
        best: Registered,
        chosen: usize,
        vote: &mut VoteStats,
    ) -> Registered {
        // The chosen peak is the one the diagnostics (`truth_bin`, `samples`) read.
        self.hough.select_peak(chosen, &self.modes.global);
        if chosen > 0 {
            let mut peaks = self.hough.distinct_peaks();
            let (top_score, top_votes) = peaks.next().unwrap_or_default();
            let (score, votes) = peaks.nth(chosen - 1).unwrap_or_default();
            vote.votes = votes;
            vote.peak_score = score;
            vote.peak_triplets = self.hough.peak_triplets(self.inlier_radius);
            vote.second_votes = top_votes;
            vote.second_score = top_score;
            vote.peak_ratio = if top_score > 0.0 {
                score / top_score
            } else {
                0.0
            };
        }
        vote.hypothesis = chosen as u32;
        best
    }

    /// Feature correspondences, gated around the prior when there is one.
    fn match_features(
        &mut self,
        src: &Prepared,
        tgt: &Prepared,
        prior: Option<&Pose>,
        vote: &mut VoteStats,
    ) {
        let (s, t) = (&src.features, &tgt.features);
        match prior {
            Some(p) => self.matcher.with_prior(s, t, p, &mut self.corr),
            None => self.matcher.global(s, t, &mut self.corr),
        }
        vote.correspondences = self.corr.pairs.len();
        vote.correspondences_dropped = self.corr.dropped;
    }

    /// Triplet voting in the mode the prior selects; the peak's bin centre.
    fn vote(
        &mut self,
        src: &Prepared,
        tgt: &Prepared,
        prior: Option<&Pose>,
        vote: &mut VoteStats,
    ) -> std::result::Result<Pose, Failure> {
        let pairs = &self.corr.pairs;
        // Mutual pairs come first in the list, so their indices are the same in both.
        let m = self.corr.mutual.min(pairs.len());
        let voters = if self.mutual_triplets && m >= 3 {
            &pairs[..m]
        } else {
            &pairs[..]
        };
        let hp = self.modes.select(prior);
        let hs = self
            .hough
            .vote(&src.cloud.points, &tgt.cloud.points, voters, prior, hp);
        *vote = vote_stats(&hs, vote.correspondences, vote.correspondences_dropped);
        match hs.peak {
            Some(centre) => Ok(centre),
            None if pairs.len() < 3 => Err(Failure::TooFewCorrespondences),
            None => Err(Failure::NoTripletPassed),
        }
    }

    /// Weighted Procrustes on the correspondences of the peak's triplets, then consensus
    /// rounds; returns the estimate and its inlier count.
    fn refit(
        &mut self,
        src: &Prepared,
        tgt: &Prepared,
        centre: &Pose,
    ) -> (Pose, usize, Matrix3<f64>) {
        let pairs = &self.corr.pairs;
        let thr2 = ((self.refine.refit_threshold * self.voxel) as f32).powi(2);
        let (sp, tp) = (&src.cloud.points, &tgt.cloud.points);
        let is_inlier = |e: &nalgebra::Isometry3<f32>, a: u32, b: u32| {
            (e * sp[a as usize] - tp[b as usize]).norm_squared() < thr2
        };
        let mut est = *centre;
        if self.refine.refit {
            let w = &mut self.weights[..pairs.len()];
            w.fill(0);
            self.hough.for_each_peak_triplet(self.inlier_radius, |tri| {
                for &c in tri {
                    w[c as usize] += 1;
                }
            });
            let it = pairs.iter().zip(w.iter());
            let it = it.map(|(&(a, b), &w)| (sp[a as usize], tp[b as usize], w as f64));
            if let Some(p) = weighted_procrustes(it) {
                est = p;
            }
            for _ in 0..self.refine.refit_iterations {
                let e32 = est.cast::<f32>();
                let it = pairs.iter().map(|&(a, b)| {
                    let w = if is_inlier(&e32, a, b) { 1.0 } else { 0.0 };
                    (sp[a as usize], tp[b as usize], w)
                });
                match weighted_procrustes(it) {
                    Some(p) => est = p,
                    None => break,
                }
            }
        }
        let e32 = est.cast::<f32>();
        let (mut n, mut scatter) = (0usize, Matrix3::<f64>::zeros());
        for &(a, b) in pairs.iter().filter(|&&(a, b)| is_inlier(&e32, a, b)) {
            let e = (e32 * sp[a as usize] - tp[b as usize]).cast::<f64>();
            scatter += e * e.transpose();
            n += 1;
        }
        // Mean of n residuals: covariance scatter / (n - 1) / n; unknown below 2 inliers.
        let cov = if n >= 2 {
            scatter / ((n - 1) * n) as f64
        } else {
            Matrix3::from_diagonal_element(f64::INFINITY)
        };
        (est, n, cov)
    }

    /// The ICP polish when `refine.icp` is on; a polish that matched too little or left
    /// the finite range keeps the re-fit. `load` puts the target cloud into the map first
    /// (the other hypotheses of a pair reuse it).
    fn polish_if_on(
        &mut self,
        src: &Prepared,
        tgt: &Prepared,
        refit: &Pose,
        load: bool,
    ) -> (Pose, Option<PolishStats>) {
        if !self.refine.icp {
            return (*refit, None);
        }
        if load {
            self.load_target(tgt);
        }
        let ir = self.icp.align(&self.map, &src.cloud.points, &[], refit);
        let usable = usable(&ir);
        let (weakest, strongest) = ir.translation_information();
        let stats = PolishStats {
            residual: ir.residual,
            inliers: ir.inliers,
            iterations: ir.iterations,
            converged: ir.converged,
            observability: crate::registration::icp::observability(weakest, strongest),
            weakest_information: weakest,
        };
        (if usable { ir.pose } else { *refit }, Some(stats))
    }

    /// Puts the target cloud into the pair polish's map.
    fn load_target(&mut self, tgt: &Prepared) {
        self.map.clear();
        self.map
            .insert(&tgt.cloud.points, &tgt.cloud.normals, &Pose::identity());
    }

    /// Point-to-plane ICP of `src` against `tgt` from `init` (`[icp.pair]` parameters).
    fn polish(&mut self, src: &Prepared, tgt: &Prepared, init: &Pose) -> IcpResult {
        self.load_target(tgt);
        self.icp.align(&self.map, &src.cloud.points, &[], init)
    }
}

/// How well a polish determines its transform: the kernel-weighted matches along its
/// least observed direction of translation. Along a street of like facades a hypothesis
/// at the wrong place along it matches the planes as well as the truth but not the poles
/// and gaps that fix the street's axis; one that fits the ground alone fixes no horizontal
/// direction: the smallest eigenvalue of the polish's translation information, of a
/// [`usable`] polish.
fn determination(weakest_information: f64) -> f64 {
    weakest_information.max(0.0)
}

/// An ICP pose to use: enough matches, a finite translation.
fn usable(ir: &IcpResult) -> bool {
    ir.inliers >= 6 && ir.pose.translation.vector.iter().all(|v| v.is_finite())
}

/// Polished transforms this close (a voxel, a degree) are one solution reached from two
/// peaks: the better-ranked peak keeps it.
fn same_solution(a: &Pose, b: &Pose, voxel: f64) -> bool {
    let d = a.inverse() * b;
    d.translation.vector.norm() < voxel && d.rotation.angle() < 1f64.to_radians()
}

/// The vote's statistics from the Hough summary and the correspondence counts.
fn vote_stats(hs: &HoughSummary, correspondences: usize, dropped: usize) -> VoteStats {
    VoteStats {
        votes: hs.peak_votes,
        second_votes: hs.second_votes,
        peak_score: hs.peak_score,
        second_score: hs.second_score,
        peak_ratio: if hs.second_score > 0.0 {
            hs.peak_score / hs.second_score
        } else if hs.peak.is_some() {
            f64::INFINITY
        } else {
            0.0
        },
        peak_triplets: hs.neighbourhood_votes,
        correspondences,
        correspondences_dropped: dropped,
        triplets_tested: hs.tested,
        triplets_passed: hs.passed,
        dropped_votes: hs.dropped,
        out_of_range_votes: hs.out_of_range,
        unrecorded_votes: hs.unrecorded,
        bins: hs.bins,
        graph_edges: hs.graph_edges,
        graph_dropped: hs.graph_dropped,
        hypotheses: 0,
        hypothesis: 0,
    }
}
