//! Streaming odometry: one sweep in, one pose out.
//!
//! Per sweep (see [`Odometry::push`]):
//! 1. **predict** the motion with a constant-velocity prior ([`motion::ConstantVelocity`]);
//! 2. **prepare** the sweep once (crop, voxel grid, normals, FPFH) into a registration slot;
//! 3. **vote** against the previous sweep relative to the prediction (bounded Hough table),
//!    re-fit on the peak's inliers; a weak vote is retried globally (no prior);
//! 4. **ICP** the sweep against the local map from the voted pose (scan-to-map, what makes
//!    ICP odometry precise);
//! 5. **chain** the pose, update the prior and the bounded local map.
//!
//! Every sweep gets an estimate with a [`Status`] and its evidence ([`Health`]): degenerate
//! input keeps the motion prior and is flagged, never dropped, never NaN. All buffers are
//! sized from the config in [`Odometry::new`]; `push` allocates nothing in steady state.

pub mod motion;
pub mod record;

use std::time::Instant;

use nalgebra::{Isometry3, Matrix3};

use crate::icp::{self, IcpParams, IcpResult};
use crate::map::VoxelMap;
use crate::registration::{Prepared, Registration, RegistrationResult};
use crate::{Config, Result, Sweep};

use motion::ConstantVelocity;

#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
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
}

/// Time per stage of one `push` (ms).
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct StageTimes {
    /// Crop, voxel grid, normals, features.
    pub prepare_ms: f64,
    /// Correspondences, voting, peak, re-fit (both votes when a global retry ran).
    pub vote_ms: f64,
    /// Scan-to-map ICP.
    pub icp_ms: f64,
    /// Local map update.
    pub map_ms: f64,
}

/// Whether candidate `b` (from the global vote) beats `a` (from the prior vote): a healthy
/// ICP beats a failed one, else the larger inlier fraction.
fn better(a: &Candidate, b: &Candidate) -> bool {
    match (a.status, b.status) {
        (_, Status::Fallback) => false,
        (Status::Fallback, _) => true,
        _ => b.health.icp_inlier_ratio > a.health.icp_inlier_ratio,
    }
}

/// Copies a vote's evidence into `h`.
fn fill_vote_health(h: &mut Health, r: &RegistrationResult, global: bool) {
    h.peak_votes = r.votes;
    h.peak_ratio = r.peak_ratio.min(1e6) as f32;
    h.inliers = r.inliers as u32;
    h.dropped_votes = r.dropped_votes + r.out_of_range_votes;
    h.global_vote = global;
}

#[derive(Clone, Copy, Debug)]
pub struct PoseEstimate {
    pub seq: u64,
    pub stamp_ns: u64,
    /// Pose of this sweep in the world (= first sweep) frame, velodyne convention.
    pub pose: Isometry3<f64>,
    /// Motion from the previous sweep: maps points of this sweep into the previous one.
    pub delta: Isometry3<f64>,
    pub status: Status,
    pub health: Health,
    /// Time spent in `push` (ms).
    pub latency_ms: f64,
    pub stages: StageTimes,
}

pub struct Odometry {
    cfg: crate::config::Odometry,
    /// Pairwise registration workspace (features, prior-centred / global Hough vote,
    /// re-fit); its pair ICP is off, the odometry runs ICP against its map instead.
    reg: Registration,
    /// Prepared sweeps: `slots[cur]` receives the new sweep, the other holds the last
    /// usable sweep (the vote target). Swapped, never reallocated.
    slots: [Prepared; 2],
    cur: usize,
    /// World pose of the sweep in the target slot (`None` before the first usable sweep).
    target_pose: Option<Isometry3<f64>>,
    /// Recent sweeps in the world frame: the ICP target.
    map: VoxelMap,
    icp: IcpParams,
    pose: Isometry3<f64>,
    prior: ConstantVelocity,
    /// The prediction rests on a measured (or seeded) motion and the last sweep did not
    /// fall back: the prior-centred vote can be trusted to look in the right place.
    prior_trusted: bool,
    sweeps: u64,
}

/// Milliseconds since `t`.
fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// A registration candidate for the sweep: where ICP started from and what it gave.
#[derive(Clone, Copy)]
struct Candidate {
    pose: Isometry3<f64>,
    status: Status,
    health: Health,
}

impl Odometry {
    pub fn new(cfg: &Config) -> Result<Odometry> {
        cfg.validate(std::path::Path::new("<odometry config>"))?;
        let o = &cfg.odometry;
        let mut reg_cfg = cfg.clone();
        reg_cfg.refine.icp = false;
        let reg = Registration::new(&reg_cfg)?;
        let slots = [reg.new_prepared(), reg.new_prepared()];
        Ok(Odometry {
            cfg: o.clone(),
            reg,
            slots,
            cur: 0,
            target_pose: None,
            map: VoxelMap::new(
                cfg.capacity.map_voxels,
                o.map_voxel_size,
                o.map_points_per_voxel,
            ),
            icp: IcpParams {
                max_iterations: o.icp_max_iterations,
                max_distance: o.icp_max_distance,
                kernel: o.icp_kernel,
                min_rot_step: 1e-5,
                min_trans_step: 1e-4,
                max_points: o.icp_max_points,
                threads: cfg.hough.threads,
            },
            pose: Isometry3::identity(),
            prior: ConstantVelocity::default(),
            prior_trusted: false,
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

    /// Voxels in the local map.
    pub fn map_voxels(&self) -> usize {
        self.map.len()
    }

    /// Registers one sweep and returns its pose. Never fails: degenerate input keeps the
    /// motion prior and is flagged. Allocates nothing once the buffers are warm.
    pub fn push(&mut self, sweep: &Sweep) -> PoseEstimate {
        // One job on the registration pool for the whole sweep, so the stages' own
        // `install`s run inline. From outside the pool that one job goes through rayon's
        // injector queue, which allocates a ~1.5 KB block per 63 jobs (freed once drained);
        // inside `in_pool` nothing is handed across threads and nothing is allocated.
        let pool = self.reg.shared_pool();
        pool.install(|| self.push_on_pool(sweep))
    }

    /// The odometry's thread pool (for a caller that must run its own loop on it, see
    /// `Tracker::in_pool`).
    pub fn pool_handle(&self) -> std::sync::Arc<rayon::ThreadPool> {
        self.reg.shared_pool()
    }

    /// Runs `f` on a thread of the odometry's pool. A streaming loop that calls `push`
    /// inside it allocates nothing per sweep in steady state (see `push`).
    pub fn in_pool<R: Send>(&mut self, f: impl FnOnce(&mut Odometry) -> R + Send) -> R {
        let pool = self.reg.shared_pool();
        pool.install(|| f(self))
    }

    fn push_on_pool(&mut self, sweep: &Sweep) -> PoseEstimate {
        let t0 = Instant::now();
        let mut stages = StageTimes::default();
        let first = self.sweeps == 0;
        // On the first sweep the prediction (standing still, or a seeded motion) is only
        // carried forward: the first sweep defines the world frame.
        let predicted = self.prior.predict(sweep.stamp_ns);
        let guess = if first {
            self.pose
        } else {
            motion::chain(&self.pose, &predicted)
        };

        let cur = self.cur;
        self.reg.prepare(sweep.points, &mut self.slots[cur]);
        stages.prepare_ms = self.slots[cur].prepare_ms;
        let n = self.slots[cur].cloud.len();
        let mut health = Health {
            points: n as u32,
            ..Health::default()
        };

        let c = match self.target_pose {
            _ if n < self.cfg.min_points => {
                // Empty or tiny sweep: nothing to register, the prior is all we have.
                Candidate {
                    pose: guess,
                    status: Status::Degenerate,
                    health,
                }
            }
            Some(target_pose) if !self.map.is_empty() => {
                self.register(&guess, &target_pose, health, &mut stages)
            }
            _ => {
                // First usable sweep (or the map was lost): it defines the map.
                Candidate {
                    pose: guess,
                    status: if first { Status::Ok } else { Status::Fallback },
                    health,
                }
            }
        };
        health = c.health;
        let new_pose = if motion::is_finite(&c.pose) {
            c.pose
        } else {
            guess
        };
        let delta = motion::chain(&self.pose.inverse(), &new_pose);
        match c.status {
            // The first sweep measures no motion: the prior stays untrusted.
            Status::Ok | Status::Recovered if !first => {
                self.prior.update(&delta, sweep.stamp_ns);
                self.prior_trusted = true;
            }
            Status::Fallback => {
                self.prior.coast(&predicted, sweep.stamp_ns);
                self.prior_trusted = false;
            }
            _ => self.prior.coast(&predicted, sweep.stamp_ns),
        }
        self.pose = new_pose;

        let t = Instant::now();
        if n >= self.cfg.min_points {
            let centre = icp::position(&self.pose);
            self.map.remove_far(&centre, self.cfg.map_radius);
            // A fallback pose is only a prediction: it must not corrupt the map (unless
            // there is no map to corrupt yet).
            if c.status != Status::Fallback || self.map.is_empty() {
                let s = &self.slots[cur];
                self.map
                    .insert(&s.cloud.points, &s.cloud.normals, &self.pose);
            }
            // This sweep becomes the next vote target.
            self.target_pose = Some(self.pose);
            self.cur = 1 - cur;
        }
        stages.map_ms = ms(t);
        self.sweeps += 1;
        PoseEstimate {
            seq: sweep.seq,
            stamp_ns: sweep.stamp_ns,
            pose: self.pose,
            delta,
            status: c.status,
            health,
            latency_ms: ms(t0),
            stages,
        }
    }

    /// Vote against the target sweep relative to the prediction, ICP against the map from
    /// there; when the vote is weak or ICP fails, vote globally (no prior) and keep the
    /// better of the two by ICP. The prediction is tried even when it is not trusted (the
    /// first motion, the sensor assumed standing still; or after a fallback): the 3 m prior
    /// gate holds a car's first ~1 m, and a weak vote still falls through to the global
    /// vote (on real KITTI this cut the first motion from 134 to 45 ms).
    fn register(
        &mut self,
        guess: &Isometry3<f64>,
        target_pose: &Isometry3<f64>,
        health: Health,
        stages: &mut StageTimes,
    ) -> Candidate {
        let (src, tgt) = (&self.slots[self.cur], &self.slots[1 - self.cur]);
        // Prediction as a source -> target transform (the target may be several sweeps back
        // when sweeps in between were unusable).
        let rel_prior = target_pose.inverse() * guess;
        let t = Instant::now();
        let r = self.reg.register(src, tgt, Some(&rel_prior));
        stages.vote_ms = ms(t);
        // The evidence is the triplets within `hough.inlier_radius` of the peak, as for the
        // global vote: with the fine prior bins the raw peak bin often holds only 2-3 of
        // them, and judging by it sent ~5 % of step-1 sweeps to a needless global retry
        // (the latency tail).
        let strong = r.success
            && r.peak_triplets >= self.cfg.min_peak_votes
            && motion::difference(&rel_prior, &r.transform).0 <= self.cfg.max_prior_deviation;
        let mut h = health;
        fill_vote_health(&mut h, &r, false);
        let init = if strong {
            motion::chain(target_pose, &r.transform)
        } else {
            *guess
        };
        let t = Instant::now();
        let a = self.scan_to_map(&init, guess, h);
        stages.icp_ms = ms(t);
        // A poor fit (residual above half the limit) after a strong vote is a wrong basin
        // more often than bad geometry: a prior vote that passed on chance triplets, ICP
        // stuck at 0.2-0.29 m with the rotation 0.5-3.5 deg off (KITTI 00 step 5, flagged
        // `ok` or `degenerate`). The global vote gets its chance and ICP judges the two.
        // Good fits (0.05-0.12 m, also on an open road's degenerate sweeps) are taken as is:
        // fewer than 0.3 % of sweeps pay for a second vote.
        let poor_fit = a.health.icp_residual > 0.5 * self.cfg.max_icp_residual as f32;
        let keep = matches!(a.status, Status::Ok | Status::Degenerate) && !poor_fit;
        if strong && keep {
            return a;
        }
        // A global vote, no prior: recovery, or the first measured motion.
        let (src, tgt) = (&self.slots[self.cur], &self.slots[1 - self.cur]);
        let t = Instant::now();
        let g = self.reg.register(src, tgt, None);
        stages.vote_ms += ms(t);
        // The global vote's evidence is reported even when it is too weak to use.
        let mut health = health;
        fill_vote_health(&mut health, &g, true);
        tracing::debug!(
            success = g.success,
            peak_triplets = g.peak_triplets,
            ratio = g.peak_ratio,
            failure = g.failure,
            "global vote"
        );
        // Coarse global bins: the triplets within `hough.inlier_radius` of the peak are its
        // evidence (its raw bin alone may hold 1-2 of them); scan-to-map ICP then judges.
        let b = if g.success && g.peak_triplets >= self.cfg.min_peak_votes {
            let t = Instant::now();
            let init = motion::chain(target_pose, &g.transform);
            let c = self.scan_to_map(&init, guess, health);
            stages.icp_ms += ms(t);
            Some(c)
        } else {
            None
        };
        let trusted = self.prior_trusted;
        let mut best = match b {
            Some(b) if better(&a, &b) => b,
            _ => a,
        };
        if best.status == Status::Ok && trusted && best.health.global_vote {
            best.status = Status::Recovered;
        }
        if best.status != Status::Fallback {
            return best;
        }
        // Scan-to-map ICP failed from both votes. When the sweeps are far apart (dropped
        // frames at speed, a turn) the map may simply not cover what this sweep sees, and
        // a map never updated after a fallback never recovers. The pairwise registration
        // still measures the motion: the usable vote (global first), polished by ICP
        // against the previous sweep, is used when that ICP passes the same health limits,
        // so the map is refreshed from a measured pose.
        let global_ok = g.success && g.peak_triplets >= self.cfg.min_peak_votes;
        let (vote, global) = if global_ok {
            (&g, true)
        } else if strong {
            (&r, false)
        } else {
            return best;
        };
        let t = Instant::now();
        let (src, tgt) = (&self.slots[self.cur], &self.slots[1 - self.cur]);
        let ir = self.reg.polish(src, tgt, &vote.transform);
        stages.icp_ms += ms(t);
        let (ratio, healthy) = self.icp_health(&ir);
        tracing::debug!(
            global,
            healthy,
            ratio,
            residual = ir.residual,
            "pairwise ICP"
        );
        if !healthy {
            return best;
        }
        fill_vote_health(&mut health, vote, global);
        health.icp_inlier_ratio = ratio as f32;
        health.icp_residual = ir.residual as f32;
        Candidate {
            pose: motion::chain(target_pose, &ir.pose),
            status: Status::Recovered,
            health,
        }
    }

    /// Scan-to-map ICP of the current sweep from `init`, judged.
    fn scan_to_map(
        &self,
        init: &Isometry3<f64>,
        guess: &Isometry3<f64>,
        mut health: Health,
    ) -> Candidate {
        let src = &self.slots[self.cur].cloud.points;
        let (map, icp) = (&self.map, &self.icp);
        let r = self.reg.pool().install(|| icp::align(map, src, init, icp));
        let (pose, status) = self.judge_icp(&r, guess, &mut health);
        Candidate {
            pose,
            status,
            health,
        }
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
    /// keeps the guess (`fallback`); a degenerate one keeps the guess along the directions
    /// the geometry does not constrain (`degenerate`).
    fn judge_icp(
        &self,
        r: &IcpResult,
        guess: &Isometry3<f64>,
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
        // eigenvalues are directions the sweep does not observe (a tunnel's axis).
        let h: Matrix3<f64> = r.information.fixed_view::<3, 3>(3, 3).into_owned();
        let eig = h.symmetric_eigen();
        let max = eig.eigenvalues.max();
        // No information at all (or NaN): nothing observed, keep the prediction.
        if max.is_nan() || max <= 0.0 {
            return (*guess, Status::Degenerate);
        }
        let mut pose = r.pose;
        let mut degenerate = false;
        {
            let min = eig.eigenvalues.min();
            health.degeneracy = (min / max).max(0.0) as f32;
            let dt = guess.translation.vector - pose.translation.vector;
            for k in 0..3 {
                if eig.eigenvalues[k] < self.cfg.degeneracy_ratio * max {
                    let v = eig.eigenvectors.column(k);
                    pose.translation.vector += v * v.dot(&dt);
                    degenerate = true;
                }
            }
        }
        (
            pose,
            if degenerate {
                Status::Degenerate
            } else {
                Status::Ok
            },
        )
    }
}
