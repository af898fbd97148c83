//! Loop candidates and their verification.
//!
//! **Candidates** of the newest keyframe: every stored keyframe but the `loop.skip_recent`
//! newest, whose map-frame position lies within `gate_base + gate_per_m * d` m of the
//! keyframe's (d: odometry distance travelled since the last accepted closure, so the gate
//! grows with the drift that may have built up), the `ring_candidates` nearest by ring
//! key, then those whose Scan Context distance is below `max_descriptor_distance`, the best
//! `candidates` of them.
//!
//! **Verification**: the two keyframes' sweeps are registered by the crate's global vote
//! (`Registration::register_raw` with no prior: nothing of the drifted odometry goes in),
//! and the closure is accepted only with all of this evidence
//! ([`Evidence::enough`]): a registered pair whose peak has `loop.min_peak_votes` triplets
//! (`VoteStats::peak_triplets`), an ICP polish (`PolishStats`) matching at least
//! `min_icp_inlier_ratio` of the source points it used at an RMS residual of at most
//! `max_icp_residual` m, translation observability (weakest / strongest information
//! eigenvalue) at least `min_observability` (a corridor or an open road does not fix
//! where along it), and a relative position within the gate of the odometry's. The Scan
//! Context distance at the column shift of the registered yaw is recorded
//! (`descriptor_distance_at_yaw`) but not required: along a street that looks alike both
//! ways the best shift of a reverse revisit is often 0, and at the registered ~180 deg
//! the descriptors of two lanes 6 m apart differ (0.6-0.75 on the simulated out-and-back
//! drive) although the vote registers the pair; the descriptor is no independent check
//! of such a pair. A false closure bends the whole map, a missed one costs only
//! the drift until the next: every threshold is stricter than the odometry's.

use serde::Serialize;

use crate::config::{Config, Loop};
use crate::geometry::Pose;
use crate::registration::{Registration, RegistrationReport};
use crate::slam::descriptor::{ScanContext, yaw_shift};
use crate::slam::keyframes::KeyframeStore;

/// A candidate: a stored keyframe (position in time order) with its descriptor match.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct Candidate {
    /// Position of the keyframe in the store's time order.
    pub position: usize,
    /// The keyframe's id.
    pub id: u64,
    /// Distance between the two ring keys (rotation-invariant, the first filter).
    pub ring_distance: f32,
    /// Scan Context distance at the best column shift.
    pub distance: f32,
    /// The column shift (sectors) at which the Scan Contexts match best (the yaw between them).
    pub shift: usize,
}

/// The candidate search (see the module documentation); its buffers are sized once.
pub struct Search {
    cfg: Loop,
    ring: Vec<(f32, usize)>,
    out: Vec<Candidate>,
}

impl Search {
    /// The search of `cfg` (`[loop]`), its buffers sized once.
    pub fn new(cfg: &Loop) -> Search {
        Search {
            cfg: cfg.clone(),
            ring: Vec::with_capacity(cfg.ring_candidates + 1),
            out: Vec::with_capacity(cfg.candidates + 1),
        }
    }

    /// The gate radius (m) after `since` m travelled since the last closure.
    pub fn gate(&self, since: f64) -> f64 {
        self.cfg.gate_base + self.cfg.gate_per_m * since
    }

    /// Candidates of the keyframe at `query` (a position in `store`), best first. Allocates
    /// nothing.
    pub fn candidates(&mut self, store: &KeyframeStore, query: usize, since: f64) -> &[Candidate] {
        self.ring.clear();
        self.out.clear();
        let q = store.get(query);
        let gate = self.gate(since);
        let last = query.saturating_sub(self.cfg.skip_recent);
        let here = q.pose.translation.vector;
        for (i, k) in store.iter().enumerate().take(last) {
            if (k.pose.translation.vector - here).norm() > gate {
                continue;
            }
            let d = q.descriptor.ring_key_distance(&k.descriptor);
            keep_best(&mut self.ring, (d, i), self.cfg.ring_candidates, |a| a.0);
        }
        for &(rd, i) in &self.ring {
            let k = store.get(i);
            let (d, shift) = q.descriptor.distance(&k.descriptor);
            if d as f64 > self.cfg.max_descriptor_distance {
                continue;
            }
            let c = Candidate {
                position: i,
                id: k.id,
                ring_distance: rd,
                distance: d,
                shift,
            };
            keep_best(&mut self.out, c, self.cfg.candidates, |c| c.distance);
        }
        &self.out
    }
}

/// Inserts `x` into `v` sorted by `key`, keeping at most `n` (no allocation: `v` has room
/// for `n + 1`).
fn keep_best<T: Copy>(v: &mut Vec<T>, x: T, n: usize, key: impl Fn(&T) -> f32) {
    let at = v.partition_point(|y| key(y) <= key(&x));
    if at >= n {
        return;
    }
    v.insert(at, x);
    v.truncate(n);
}

/// What backs a verified candidate, against the thresholds of `[loop]`.
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct Evidence {
    /// The global vote registered the pair (no failure).
    pub registered: bool,
    /// Triplets voting in the global vote's winning bin.
    pub peak_triplets: u32,
    /// The peak's smoothed score over the second peak's (capped at 1e6).
    pub peak_ratio: f64,
    /// RMS residual (m) of the ICP polish's matched points.
    pub icp_residual: f64,
    /// Fraction of the source points the ICP matched.
    pub icp_inlier_ratio: f64,
    /// Translation observability of the ICP polish: the weakest over the strongest
    /// eigenvalue of its translation information (0 to 1).
    pub observability: f64,
    /// The registration's yaw (deg).
    pub yaw: f64,
    /// Scan Context distance at the column shift of the registered yaw.
    pub descriptor_distance_at_yaw: f64,
    /// Distance (m) between the registered relative position and the odometry's.
    pub odometry_disagreement: f64,
    /// The gate (m) the disagreement must be within.
    pub gate: f64,
    /// Wall time (ms) of the verification.
    pub time_ms: f64,
}

impl Evidence {
    /// Whether every threshold of `cfg` is met.
    pub fn enough(&self, cfg: &Loop) -> bool {
        self.registered
            && self.peak_triplets >= cfg.min_peak_votes
            && self.icp_residual <= cfg.max_icp_residual
            && self.icp_inlier_ratio >= cfg.min_icp_inlier_ratio
            && self.observability >= cfg.min_observability
            && self.odometry_disagreement <= self.gate
    }

    /// The first threshold missed, for the record.
    pub fn why_not(&self, cfg: &Loop) -> &'static str {
        if !self.registered {
            "not registered"
        } else if self.peak_triplets < cfg.min_peak_votes {
            "peak votes"
        } else if self.icp_residual > cfg.max_icp_residual {
            "icp residual"
        } else if self.icp_inlier_ratio < cfg.min_icp_inlier_ratio {
            "icp inlier ratio"
        } else if self.observability < cfg.min_observability {
            "observability"
        } else if self.odometry_disagreement > self.gate {
            "outside the gate"
        } else {
            "accepted"
        }
    }
}

/// The verification workspace: a [`Registration`] of its own, with the pair ICP on.
pub struct Verifier {
    reg: Registration,
    cfg: Loop,
    /// Source points the pair ICP uses at most (`icp.pair.max_points`).
    icp_points: usize,
}

impl Verifier {
    /// Builds the workspace and its two slots (allocates once), on `pool` when given (the
    /// odometry's: see [`Registration::with_pool`]), else on a pool of its own.
    pub fn new(cfg: &Config, pool: Option<crate::Pool>) -> crate::Result<Verifier> {
        let mut c = cfg.clone();
        c.refine.icp = true;
        let mut reg = match pool {
            Some(p) => Registration::with_pool(&c, p)?,
            None => Registration::new(&c)?,
        };
        // The slots of `register_raw` are made by its first call: make them now.
        reg.register_raw(&[], &[], None);
        Ok(Verifier {
            reg,
            cfg: cfg.r#loop.clone(),
            icp_points: cfg.icp.pair.max_points.max(1),
        })
    }

    /// Registers `source` (the new keyframe's points) to `target` (the candidate's) with
    /// no prior; returns the transform source -> target and its evidence. `odometry` is
    /// the same relative pose by the map-frame poses, `descriptors` the two Scan
    /// Contexts (source, target), `gate` the radius the two must agree within.
    pub fn verify(
        &mut self,
        source: &[crate::RawPoint],
        target: &[crate::RawPoint],
        odometry: &Pose,
        descriptors: (&ScanContext, &ScanContext),
        gate: f64,
    ) -> (Pose, Evidence, RegistrationReport) {
        let r = self.reg.register_raw(source, target, None);
        let voxels = self.reg.last_prepared().map_or(0, |(s, _)| s.stats.voxels);
        let used = voxels / voxels.div_ceil(self.icp_points).max(1);
        let mut ev = Evidence {
            peak_triplets: r.vote.peak_triplets,
            peak_ratio: r.vote.peak_ratio.min(1e6),
            gate,
            time_ms: r.time_ms.total,
            icp_residual: f64::INFINITY,
            descriptor_distance_at_yaw: 1.0,
            odometry_disagreement: f64::INFINITY,
            ..Evidence::default()
        };
        let Some(g) = r.registered() else {
            return (Pose::identity(), ev, r);
        };
        let Some(p) = g.polish else {
            return (g.transform, ev, r);
        };
        ev.registered = true;
        ev.icp_residual = p.residual;
        ev.icp_inlier_ratio = p.inliers as f64 / used.max(1) as f64;
        ev.observability = p.observability;
        let yaw = yaw_of(&g.transform);
        ev.yaw = yaw.to_degrees();
        let (ds, dt) = descriptors;
        ev.descriptor_distance_at_yaw = ds.distance_at_shift(dt, yaw_shift(yaw)) as f64;
        ev.odometry_disagreement =
            (g.transform.translation.vector - odometry.translation.vector).norm();
        (g.transform, ev, r)
    }

    /// The `[loop]` settings it verifies against.
    pub fn config(&self) -> &Loop {
        &self.cfg
    }
}

/// The yaw (rad) of a pose's rotation: the angle its x axis makes in the xy plane.
fn yaw_of(p: &Pose) -> f64 {
    let x = p.rotation * nalgebra::Vector3::x();
    x.y.atan2(x.x)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keep_best_keeps_the_n_smallest_in_order() {
        let mut v = Vec::with_capacity(4);
        for x in [5.0f32, 1.0, 4.0, 2.0, 3.0, 0.5] {
            keep_best(&mut v, x, 3, |&y| y);
        }
        assert_eq!(v, vec![0.5, 1.0, 2.0]);
        assert_eq!(v.capacity(), 4);
    }
}
