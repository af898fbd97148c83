//! Pairwise registration: prepare each sweep once (crop, voxel grid, normals, FPFH), then
//! correspondences -> Hough vote -> re-fit on the peak's inliers -> ICP polish.
//!
//! ```text
//! prepare(raw, slot)            cloud::Preprocessor + features::FpfhExtractor
//! register(source, target, prior)
//!   matching   Matcher::global, or Matcher::with_prior when a prior is given
//!   voting     hough::Hough::vote (relative to the prior when given)
//!   refit      weighted Procrustes on the peak triplets' correspondences, then consensus
//!   icp        icp::align of the source cloud against the target's VoxelMap
//! ```
//!
//! Every buffer lives in [`Registration`] or a [`Prepared`] slot and is sized once from the
//! [`Config`]; a pair allocates nothing after warm-up. All parallel work runs on the
//! workspace's own rayon pool (`hough.threads` threads). A [`Prepared`] slot is independent
//! of the pair, so the odometry prepares each sweep once and swaps slots: the previous
//! sweep's cloud and features are reused as the next target.
//!
//! The transform maps SOURCE points into the TARGET frame. Input that cannot be registered
//! (too few points, no correspondences, no triplet passing the test) gives a result with
//! `success = false`, a reason, and the prior (or identity) as transform — never a panic or
//! a NaN. Over-capacity input is truncated by the documented rules of each stage
//! (`capacity.*` in the config) and reported in the stats.

use std::time::Instant;

use serde::Serialize;

use crate::cloud::{Cloud, PreprocessStats, Preprocessor};
use crate::config::Config;
use crate::features::{FeatureSet, FpfhExtractor};
use crate::geometry::{Pose, weighted_procrustes};
use crate::hough::{Hough, HoughParams};
use crate::icp::{IcpParams, IcpResult, align};
use crate::map::VoxelMap;
use crate::matching::{Correspondences, Matcher};
use crate::{RawPoint, Result};

/// Fewest voxelised points a cloud needs to be registered.
pub const MIN_POINTS: usize = 10;

/// A sweep prepared for registration (reusable storage, sized from the config).
pub struct Prepared {
    pub cloud: Cloud,
    pub features: FeatureSet,
    pub stats: PreprocessStats,
    /// Time spent preparing (ms).
    pub prepare_ms: f64,
}

/// Wall time per stage (ms).
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct StageTimes {
    /// Preparing the source / target inside this call (0 when prepared beforehand).
    pub prepare_source: f64,
    pub prepare_target: f64,
    pub matching: f64,
    pub voting: f64,
    pub refit: f64,
    pub icp: f64,
    pub total: f64,
}

/// Outcome of registering one pair.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct RegistrationResult {
    /// Source -> target. The prior (or identity) when `success` is false.
    #[serde(skip)]
    pub transform: Pose,
    pub success: bool,
    /// Why the pair could not be registered (`None` on success).
    pub failure: Option<&'static str>,
    /// Raw votes in the peak bin, and of the second peak.
    pub votes: u32,
    pub second_votes: u32,
    /// Smoothed scores of the peak and the second peak, and their ratio (>= 1; infinite
    /// when there is no second peak).
    pub peak_score: f64,
    pub second_score: f64,
    pub peak_ratio: f64,
    /// Triplets that voted within `hough.inlier_radius` of the peak.
    pub peak_triplets: u32,
    pub correspondences: usize,
    pub correspondences_dropped: usize,
    pub triplets_tested: u32,
    pub triplets_passed: u32,
    /// Votes dropped because a table was full, and votes outside the key range.
    pub dropped_votes: u32,
    pub out_of_range_votes: u32,
    /// Passing triplets not voted because the vote records (`capacity.max_triplets`) were
    /// full.
    pub unrecorded_votes: u32,
    pub bins: u32,
    /// Correspondences within `refine.refit_threshold x v` of the re-fitted transform.
    pub inliers: usize,
    /// ICP: RMS residual (m), matched points, iterations (NaN / 0 when ICP is off).
    pub icp_residual: f64,
    pub icp_inliers: usize,
    pub icp_iterations: usize,
    pub icp_converged: bool,
    /// Intermediate estimates for the ablation: the peak's bin centre and the re-fit.
    #[serde(skip)]
    pub bin_centre: Pose,
    #[serde(skip)]
    pub refit: Pose,
    pub time_ms: StageTimes,
}

impl RegistrationResult {
    fn failed(prior: Option<&Pose>, why: &'static str) -> RegistrationResult {
        let t = prior.copied().unwrap_or_else(Pose::identity);
        RegistrationResult {
            transform: t,
            success: false,
            failure: Some(why),
            votes: 0,
            second_votes: 0,
            peak_score: 0.0,
            second_score: 0.0,
            peak_ratio: 0.0,
            peak_triplets: 0,
            correspondences: 0,
            correspondences_dropped: 0,
            triplets_tested: 0,
            triplets_passed: 0,
            dropped_votes: 0,
            out_of_range_votes: 0,
            unrecorded_votes: 0,
            bins: 0,
            inliers: 0,
            icp_residual: f64::NAN,
            icp_inliers: 0,
            icp_iterations: 0,
            icp_converged: false,
            bin_centre: t,
            refit: t,
            time_ms: StageTimes::default(),
        }
    }
}

/// Everything but the thread pool (so the pool can run a closure borrowing the rest).
struct Workspace {
    voxel: f64,
    refine: crate::config::Refine,
    mutual_triplets: bool,
    triplets: usize,
    prior_triplets: usize,
    prior_coarse_beyond: f64,
    prior_coarse_triplets: usize,
    /// (rot_bin, trans_bin, min_edge m) with a prior and without one (global).
    bins_prior: (f64, f64, f32),
    bins_global: (f64, f64, f32),
    hp: HoughParams,
    ip: IcpParams,
    pre: Preprocessor,
    fpfh: FpfhExtractor,
    matcher: Matcher,
    corr: Correspondences,
    hough: Hough,
    /// Votes of the peak triplets per correspondence (re-fit weights).
    weights: Vec<u32>,
    map: VoxelMap,
}

/// The registration workspace. See the module documentation.
pub struct Registration {
    pool: std::sync::Arc<rayon::ThreadPool>,
    ws: Workspace,
    /// Slots of [`Registration::register_raw`], made by its first call: a caller that
    /// prepares its own slots (the odometry) does not pay for them (~340 B a voxel of
    /// `capacity.max_voxels`, 20 MB by default).
    slots: Option<Box<[Prepared; 2]>>,
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

impl Registration {
    /// Builds the workspace: every buffer sized from `cfg`, and a rayon pool of
    /// `hough.threads` threads.
    pub fn new(cfg: &Config) -> Result<Registration> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(cfg.hough.threads)
            .thread_name(|i| format!("houghlo-reg-{i}"))
            .build()
            .map_err(|e| {
                crate::Error::Input(format!("cannot start the registration thread pool: {e}"))
            })?;
        let v = cfg.preprocess.voxel_size;
        let h = &cfg.hough;
        let hp = HoughParams {
            rot_bin: h.rot_bin,
            trans_bin: h.trans_bin,
            tuple_tol: (h.tuple_tolerance * v) as f32,
            min_edge: (h.min_edge * v) as f32,
            triplets: h.triplets,
            seed: h.seed,
            smooth: h.smooth,
            smooth_sigma: h.smooth_sigma,
            smooth_candidates: h.smooth_candidates,
            inlier_radius: h.inlier_radius as i32,
            second_peak_radius: h.second_peak_radius as i32,
        };
        let i = &cfg.icp;
        let ip = IcpParams {
            max_iterations: i.max_iterations,
            max_distance: i.max_distance,
            kernel: i.kernel,
            min_rot_step: i.min_rot_step,
            min_trans_step: i.min_trans_step,
            max_points: i.max_points,
            threads: h.threads,
        };
        let pre = Preprocessor::new(cfg);
        let fpfh = FpfhExtractor::new(cfg);
        let matcher = Matcher::new(cfg);
        let corr = matcher.new_correspondences();
        let ws = Workspace {
            voxel: v,
            refine: cfg.refine.clone(),
            mutual_triplets: h.mutual_triplets,
            triplets: h.triplets,
            prior_triplets: h.prior_triplets,
            prior_coarse_beyond: h.prior_coarse_beyond,
            prior_coarse_triplets: h.prior_coarse_triplets,
            bins_prior: (h.rot_bin, h.trans_bin, (h.min_edge * v) as f32),
            bins_global: (
                h.global_rot_bin,
                h.global_trans_bin,
                (h.global_min_edge * v) as f32,
            ),
            hough: Hough::new(
                h.threads,
                cfg.capacity.hough_bins,
                cfg.capacity.max_triplets,
                h.smooth_candidates,
            ),
            weights: vec![0; cfg.capacity.max_correspondences],
            // Voxels of twice the association radius: a query visits at most 8 of them.
            map: VoxelMap::new(
                cfg.capacity.max_voxels,
                2.0 * i.max_distance,
                i.points_per_voxel,
            ),
            hp,
            ip,
            pre,
            fpfh,
            matcher,
            corr,
        };
        Ok(Registration {
            pool: std::sync::Arc::new(pool),
            ws,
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
        }
    }

    /// The ICP settings (for the odometry's scan-to-map ICP with its own [`VoxelMap`]).
    pub fn icp_params(&self) -> &IcpParams {
        &self.ws.ip
    }

    /// The workspace's thread pool (run other parallel work of the same sweep on it).
    pub fn pool(&self) -> &rayon::ThreadPool {
        &self.pool
    }

    /// A handle on the workspace's thread pool, to run a closure that borrows the owner of
    /// this workspace mutably on it (see `Odometry::in_pool`).
    pub fn shared_pool(&self) -> std::sync::Arc<rayon::ThreadPool> {
        std::sync::Arc::clone(&self.pool)
    }

    /// Runs `f` on a thread of the workspace's pool. Each public call (`prepare`,
    /// `register`, ...) made from outside the pool hands one job to rayon's global queue,
    /// whose block list allocates one ~1.5 KB block per 63 jobs; calls made inside `in_pool`
    /// run inline and allocate nothing. A streaming loop (odometry) should run its
    /// per-sweep calls inside `in_pool` to be strictly allocation-free.
    pub fn in_pool<R: Send>(&mut self, f: impl FnOnce(&mut Registration) -> R + Send) -> R {
        let pool = std::sync::Arc::clone(&self.pool);
        pool.install(|| f(self))
    }

    /// Crop, voxelise, normals and features of `raw` into `out`. Allocates nothing.
    pub fn prepare(&mut self, raw: &[RawPoint], out: &mut Prepared) {
        let ws = &mut self.ws;
        self.pool.install(|| ws.prepare(raw, out));
    }

    /// Registers `source` to `target` (transform: source -> target). With a `prior`
    /// (predicted source -> target), correspondences are gated around the prediction and
    /// votes are binned relative to it. Allocates nothing.
    pub fn register(
        &mut self,
        source: &Prepared,
        target: &Prepared,
        prior: Option<&Pose>,
    ) -> RegistrationResult {
        let ws = &mut self.ws;
        self.pool.install(|| ws.register(source, target, prior))
    }

    /// Point-to-plane ICP of `source` against `target` (source -> target) from `init`, with
    /// the `[icp]` parameters: the polish `register` applies when `refine.icp` is on, for
    /// a caller that registered with it off. Allocates nothing.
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
    ) -> RegistrationResult {
        if self.slots.is_none() {
            self.slots = Some(Box::new([self.new_prepared(), self.new_prepared()]));
        }
        let ws = &mut self.ws;
        let [s, t] = self.slots.as_deref_mut().expect("made just above");
        self.pool.install(|| {
            let t0 = Instant::now();
            ws.prepare(source, s);
            ws.prepare(target, t);
            let mut r = ws.register(s, t, prior);
            r.time_ms.prepare_source = s.prepare_ms;
            r.time_ms.prepare_target = t.prepare_ms;
            r.time_ms.total = ms(t0);
            r
        })
    }

    /// The internal slots filled by the last [`Registration::register_raw`] (source,
    /// target); `None` before its first call.
    pub fn last_prepared(&self) -> Option<(&Prepared, &Prepared)> {
        self.slots.as_deref().map(|[s, t]| (s, t))
    }
}

impl Workspace {
    fn prepare(&mut self, raw: &[RawPoint], out: &mut Prepared) {
        let t0 = Instant::now();
        out.stats = self.pre.run(raw, &mut out.cloud);
        if out.cloud.len() >= MIN_POINTS {
            self.fpfh.compute(&out.cloud, &mut out.features);
        } else {
            out.features.clear();
        }
        out.prepare_ms = ms(t0);
    }

    /// Point-to-plane ICP of `src` against `tgt` from `init` (`[icp]` parameters).
    fn polish(&mut self, src: &Prepared, tgt: &Prepared, init: &Pose) -> IcpResult {
        self.map.clear();
        self.map
            .insert(&tgt.cloud.points, &tgt.cloud.normals, &Pose::identity());
        align(&self.map, &src.cloud.points, init, &self.ip)
    }

    fn register(
        &mut self,
        src: &Prepared,
        tgt: &Prepared,
        prior: Option<&Pose>,
    ) -> RegistrationResult {
        let t0 = Instant::now();
        let mut times = StageTimes::default();
        if src.cloud.len() < MIN_POINTS || tgt.cloud.len() < MIN_POINTS {
            let mut r = RegistrationResult::failed(prior, "too few points after preprocessing");
            r.time_ms.total = ms(t0);
            return r;
        }
        // Correspondences.
        let t = Instant::now();
        match prior {
            Some(p) => self
                .matcher
                .with_prior(&src.features, &tgt.features, p, &mut self.corr),
            None => self
                .matcher
                .global(&src.features, &tgt.features, &mut self.corr),
        }
        times.matching = ms(t);
        let pairs = &self.corr.pairs;
        // Voting.
        let t = Instant::now();
        // Mutual pairs come first in the list, so their indices are the same in both.
        let m = self.corr.mutual.min(pairs.len());
        // Fine bins only for a prior of small motion (see `hough.prior_coarse_beyond`).
        let (triplets, (rot_bin, trans_bin, min_edge)) = match prior {
            Some(p) if p.translation.vector.norm() <= self.prior_coarse_beyond => {
                (self.prior_triplets, self.bins_prior)
            }
            Some(_) => (self.prior_coarse_triplets, self.bins_global),
            None => (self.triplets, self.bins_global),
        };
        self.hp.triplets = triplets;
        self.hp.rot_bin = rot_bin;
        self.hp.trans_bin = trans_bin;
        self.hp.min_edge = min_edge;
        let voters = if self.mutual_triplets && m >= 3 {
            &pairs[..m]
        } else {
            &pairs[..]
        };
        let hs = self.hough.vote(
            &src.cloud.points,
            &tgt.cloud.points,
            voters,
            prior,
            &self.hp,
        );
        times.voting = ms(t);
        let mut r = RegistrationResult::failed(prior, "");
        r.correspondences = pairs.len();
        r.correspondences_dropped = self.corr.dropped;
        r.triplets_tested = hs.tested;
        r.triplets_passed = hs.passed;
        r.dropped_votes = hs.dropped;
        r.unrecorded_votes = hs.unrecorded;
        r.out_of_range_votes = hs.out_of_range;
        r.bins = hs.bins;
        let Some(centre) = hs.peak else {
            r.failure = Some(if pairs.len() < 3 {
                "fewer than 3 correspondences"
            } else {
                "no triplet passed the tuple test"
            });
            r.time_ms = times;
            r.time_ms.total = ms(t0);
            return r;
        };
        r.votes = hs.peak_votes;
        r.second_votes = hs.second_votes;
        r.peak_score = hs.peak_score;
        r.second_score = hs.second_score;
        r.peak_ratio = if hs.second_score > 0.0 {
            hs.peak_score / hs.second_score
        } else {
            f64::INFINITY
        };
        r.peak_triplets = hs.neighbourhood_votes;
        r.bin_centre = centre;
        let mut est = centre;
        // Re-fit.
        let t = Instant::now();
        let thr2 = ((self.refine.refit_threshold * self.voxel) as f32).powi(2);
        let (sp, tp) = (&src.cloud.points, &tgt.cloud.points);
        if self.refine.refit {
            let w = &mut self.weights[..pairs.len()];
            w.fill(0);
            self.hough
                .for_each_peak_triplet(self.hp.inlier_radius, |tri| {
                    for &c in tri {
                        w[c as usize] += 1;
                    }
                });
            let it = pairs
                .iter()
                .zip(w.iter())
                .map(|(&(a, b), &w)| (sp[a as usize], tp[b as usize], w as f64));
            if let Some(p) = weighted_procrustes(it) {
                est = p;
            }
            for _ in 0..self.refine.refit_iterations {
                let e32 = est.cast::<f32>();
                let it = pairs.iter().map(|&(a, b)| {
                    let (p, q) = (sp[a as usize], tp[b as usize]);
                    let w = if (e32 * p - q).norm_squared() < thr2 {
                        1.0
                    } else {
                        0.0
                    };
                    (p, q, w)
                });
                match weighted_procrustes(it) {
                    Some(p) => est = p,
                    None => break,
                }
            }
        }
        let e32 = est.cast::<f32>();
        r.inliers = pairs
            .iter()
            .filter(|&&(a, b)| (e32 * sp[a as usize] - tp[b as usize]).norm_squared() < thr2)
            .count();
        r.refit = est;
        times.refit = ms(t);
        // ICP polish against the target cloud.
        if self.refine.icp {
            let t = Instant::now();
            let ir = self.polish(src, tgt, &est);
            if ir.inliers >= 6 && ir.pose.translation.vector.iter().all(|v| v.is_finite()) {
                est = ir.pose;
            }
            r.icp_residual = ir.residual;
            r.icp_inliers = ir.inliers;
            r.icp_iterations = ir.iterations;
            r.icp_converged = ir.converged;
            times.icp = ms(t);
        }
        r.transform = est;
        r.success = true;
        r.failure = None;
        r.time_ms = times;
        r.time_ms.total = ms(t0);
        r
    }
}
