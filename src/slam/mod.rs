//! Loop closure and the pose graph: the back end that turns the odometry into SLAM.
//!
//! ```text
//! observe(sweep, odometry pose, voxelised sweep)
//!   keyframes   a keyframe every loop.keyframe_distance m / keyframe_rotation deg
//!               (keyframes::KeyframeStore: fixed capacity, thinned when full)
//!   descriptor  its Scan Context (descriptor::ScanContext)
//!   candidates  older keyframes in the position gate, by ring key, then Scan Context
//!               distance (closure::Search)
//!   verify      the global vote of the two sweeps, no prior; accepted only with the
//!               evidence of closure::Evidence (closure::Verifier)
//!   optimise    after each accepted closure: the pose graph of every stored keyframe
//!               (graph::PoseGraph), Levenberg-Marquardt, Cauchy kernel on loop edges
//! correct(sweep, odometry pose)  a sweep's map-frame pose: its keyframe's correction
//! ```
//!
//! Two frames as in ROS REP 105: `odom`, the odometry's continuous poses, and `map`, the
//! loop-corrected ones. A sweep's map pose is its odometry pose moved by the correction
//! (`map <- odom`) of the newest keyframe at or before it, so the poses between two
//! keyframes follow them rigidly.
//!
//! [`LoopClosure`] runs on the caller's thread when a keyframe is made, so a verification
//! (a global vote) or an optimisation delays the next sweep there. [`Background`] runs it
//! on a thread of its own at the lowest priority, handed keyframes through a fixed set of
//! messages (`replay --loop-closure` does so): the odometry thread only copies a keyframe's
//! points. The keyframe store, the descriptors, the candidate search and the verifying
//! registration are sized once; the pose graph is built and solved anew on each accepted
//! closure (its allocations happen then, not per sweep).

mod background;
pub mod closure;
pub mod descriptor;
pub mod graph;
pub mod keyframes;

pub use background::{Background, Backpressure, Handover};

use serde::Serialize;

use crate::cloud::Point;
use crate::config::{Config, Loop};
use crate::geometry::{Pose, to_row_major};

use closure::{Candidate, Evidence, Search, Verifier};
use graph::{Edge, PoseGraph, Summary};
use keyframes::KeyframeStore;

/// An accepted closure: the new keyframe `from` seen again at the older `to`.
#[derive(Clone, Debug, Serialize)]
pub struct Closure {
    /// Id of the new keyframe.
    pub from: u64,
    /// Id of the older keyframe it was seen again at.
    pub to: u64,
    /// Sweep of the new keyframe in the stream.
    pub from_sweep: usize,
    /// Sweep of the older keyframe.
    pub to_sweep: usize,
    /// `from` -> `to` (maps points of `from`'s sweep into `to`'s frame), row-major 4x4.
    #[serde(serialize_with = "row_major")]
    pub transform: Pose,
    /// The search's match of the two.
    pub candidate: Candidate,
    /// What backs the closure.
    pub evidence: Evidence,
    /// The loop edge's kernel weight after the last optimisation (near 0: the graph
    /// rejected it).
    pub weight: f64,
}

fn row_major<S: serde::Serializer>(p: &Pose, s: S) -> std::result::Result<S::Ok, S::Error> {
    to_row_major(p).serialize(s)
}

/// A verified candidate that was refused, and why.
#[derive(Clone, Debug, Serialize)]
pub struct Refused {
    /// Id of the new keyframe.
    pub from: u64,
    /// Id of the candidate.
    pub to: u64,
    /// The first threshold the evidence failed.
    pub reason: &'static str,
    /// The search's match.
    pub candidate: Candidate,
    /// The evidence measured.
    pub evidence: Evidence,
}

/// What the back end did (the `loop` object of `replay --json`).
#[derive(Clone, Debug, Default, Serialize)]
pub struct LoopReport {
    /// Keyframes stored at the end.
    pub keyframes: usize,
    /// Keyframes made over the run.
    pub keyframes_made: u64,
    /// Keyframes dropped by thinning a full store.
    pub thinned: usize,
    /// Keyframes refused by a full store that could not be thinned.
    pub refused_keyframes: usize,
    /// Candidates verified by the global vote.
    pub candidates: usize,
    /// Candidates accepted as closures.
    pub accepted: usize,
    /// Candidates refused.
    pub rejected: usize,
    /// Pose-graph optimisations run (one per accepted closure).
    pub optimisations: usize,
    /// Wall time (ms) of every optimisation together.
    pub optimisation_ms: f64,
    /// The last optimisation's summary (its weights left out).
    pub last_optimisation: Option<Summary>,
    /// Wall time (ms) of the verifying registrations.
    pub verification_ms: f64,
    /// The odometry thread's side when the back end ran on its own thread
    /// ([`Background`]); `None` on the caller's thread.
    pub handover: Option<Handover>,
}

/// The back end (see the module documentation).
pub struct LoopClosure {
    cfg: Loop,
    store: KeyframeStore,
    search: Search,
    verifier: Verifier,
    found: Vec<Candidate>,
    closures: Vec<Closure>,
    refused: Vec<Refused>,
    last_odom: Option<Pose>,
    travelled: f64,
    /// Travelled (m) at the last accepted closure.
    closed_at: f64,
    /// map <- odom of the newest keyframe: carries new keyframes into the map frame.
    correction: Pose,
    report: LoopReport,
}

/// Refused candidates kept for the record (the count goes on).
const MAX_REFUSED: usize = 10_000;

impl LoopClosure {
    /// The back end of `cfg` (`[loop]`): allocates the keyframe store and the verifying
    /// registration workspace, on a thread pool of its own.
    pub fn new(cfg: &Config) -> crate::Result<LoopClosure> {
        Self::build(cfg, None)
    }

    /// [`new`](Self::new), verifying on `pool`: the odometry's ([`crate::Odometry::pool`])
    /// when the back end runs after each `push` on the odometry's thread, so the two
    /// share the cores and a verification made from inside `push`'s pool allocates
    /// nothing.
    pub fn with_pool(cfg: &Config, pool: crate::Pool) -> crate::Result<LoopClosure> {
        Self::build(cfg, Some(pool))
    }

    fn build(cfg: &Config, pool: Option<crate::Pool>) -> crate::Result<LoopClosure> {
        let l = &cfg.r#loop;
        Ok(LoopClosure {
            cfg: l.clone(),
            store: KeyframeStore::new(l),
            search: Search::new(l),
            verifier: Verifier::new(cfg, pool)?,
            found: Vec::with_capacity(l.candidates + 1),
            closures: Vec::with_capacity(256),
            refused: Vec::with_capacity(256),
            last_odom: None,
            travelled: 0.0,
            closed_at: 0.0,
            correction: Pose::identity(),
            report: LoopReport::default(),
        })
    }

    /// Takes one sweep's odometry pose and voxelised points (sensor frame, as
    /// `Odometry::last_cloud`); when it is a keyframe, stores it, searches and verifies
    /// its candidates, and optimises on a closure. Returns the closure accepted, if any.
    pub fn observe(&mut self, sweep: usize, odom: &Pose, points: &[Point]) -> Option<&Closure> {
        if let Some(last) = self.last_odom {
            self.travelled += (odom.translation.vector - last.translation.vector).norm();
        }
        self.last_odom = Some(*odom);
        if !self.store.is_due(odom) {
            return None;
        }
        self.keyframe(sweep, odom, self.travelled, points)
    }

    /// A keyframe the caller found due (as [`Background`]'s gate does): stores it,
    /// searches and verifies its candidates, and optimises on a closure. `travelled` is
    /// the odometry's path length (m) up to it.
    pub fn keyframe(
        &mut self,
        sweep: usize,
        odom: &Pose,
        travelled: f64,
        points: &[Point],
    ) -> Option<&Closure> {
        self.travelled = travelled;
        self.last_odom = Some(*odom);
        let pose = self.correction * odom;
        let query = self
            .store
            .insert(sweep, odom, &pose, self.travelled, points)?;
        let since = self.travelled - self.closed_at;
        self.found.clear();
        let found = self.search.candidates(&self.store, query, since);
        self.found.extend_from_slice(found);
        let gate = self.search.gate(since);
        for i in 0..self.found.len() {
            let c = self.found[i];
            let (q, k) = (self.store.get(query), self.store.get(c.position));
            let odometry = k.pose.inverse() * q.pose;
            let (transform, evidence, _) = self.verifier.verify(
                &q.points,
                &k.points,
                &odometry,
                (&q.descriptor, &k.descriptor),
                gate,
            );
            self.report.candidates += 1;
            self.report.verification_ms += evidence.time_ms;
            let (from, to, from_sweep, to_sweep) = (q.id, k.id, q.sweep, k.sweep);
            if !evidence.enough(&self.cfg) {
                self.report.rejected += 1;
                if self.refused.len() < MAX_REFUSED {
                    self.refused.push(Refused {
                        from,
                        to,
                        reason: evidence.why_not(&self.cfg),
                        candidate: c,
                        evidence,
                    });
                }
                continue;
            }
            tracing::info!(from, to, ?evidence, "loop closure accepted");
            self.store.get_mut(query).anchored = true;
            self.store.get_mut(c.position).anchored = true;
            self.closures.push(Closure {
                from,
                to,
                from_sweep,
                to_sweep,
                transform,
                candidate: c,
                evidence,
                weight: 1.0,
            });
            self.report.accepted += 1;
            self.closed_at = self.travelled;
            self.optimise();
            return self.closures.last();
        }
        None
    }

    /// The pose graph of the stored keyframes and the closures between them.
    fn graph(&self) -> (PoseGraph, Vec<usize>) {
        let l = &self.cfg;
        let n = self.store.len();
        let mut g = PoseGraph {
            nodes: self.store.iter().map(|k| k.pose).collect(),
            edges: Vec::with_capacity(n + self.closures.len()),
        };
        for i in 1..n {
            let (a, b) = (self.store.get(i - 1), self.store.get(i));
            let measured = a.odom.inverse() * b.odom;
            let d = measured.translation.vector.norm();
            g.edges.push(Edge {
                from: i - 1,
                to: i,
                measured,
                sigma_t: (l.odometry_sigma * d).max(0.01),
                sigma_r: (l.odometry_sigma_rotation * d).max(0.05).to_radians(),
                robust: false,
            });
        }
        let mut which = Vec::with_capacity(self.closures.len());
        for (ci, c) in self.closures.iter().enumerate() {
            let (Some(to), Some(from)) = (self.store.position(c.to), self.store.position(c.from))
            else {
                continue;
            };
            g.edges.push(Edge {
                from: to,
                to: from,
                measured: c.transform,
                sigma_t: l.loop_sigma,
                sigma_r: l.loop_sigma_rotation.to_radians(),
                robust: true,
            });
            which.push(ci);
        }
        (g, which)
    }

    /// Optimises the graph and moves every keyframe (and the correction) to the result.
    fn optimise(&mut self) {
        let (mut g, which) = self.graph();
        let odometry_edges = g.edges.len() - which.len();
        let s = g.optimize(self.cfg.kernel);
        self.report.optimisations += 1;
        self.report.optimisation_ms += s.time_ms;
        tracing::info!(
            nodes = g.nodes.len(),
            edges = g.edges.len(),
            ms = s.time_ms,
            iterations = s.iterations,
            "pose graph optimised"
        );
        if !s.failed {
            for (i, p) in g.nodes.iter().enumerate() {
                self.store.get_mut(i).pose = *p;
            }
            for (k, &ci) in which.iter().enumerate() {
                self.closures[ci].weight = s.weights[odometry_edges + k];
            }
            if let Some(last) = self.store.last() {
                self.correction = last.pose * last.odom.inverse();
            }
        }
        self.report.last_optimisation = Some(Summary {
            weights: Vec::new(),
            ..s
        });
    }

    /// The map-frame pose of sweep `sweep` whose odometry pose is `odom`: moved by the
    /// correction of the newest stored keyframe at or before it.
    pub fn correct(&self, sweep: usize, odom: &Pose) -> Pose {
        let n = self.store.iter().take_while(|k| k.sweep <= sweep).count();
        match n {
            0 => *odom,
            _ => {
                let k = self.store.get(n - 1);
                k.pose * k.odom.inverse() * odom
            }
        }
    }

    /// The map-frame poses of a whole run's odometry poses (sweep `i` at `odom[i]`).
    pub fn correct_all(&self, odom: &[Pose]) -> Vec<Pose> {
        let mut out = Vec::with_capacity(odom.len());
        let mut k = 0;
        let n = self.store.len();
        for (i, p) in odom.iter().enumerate() {
            while k + 1 < n && self.store.get(k + 1).sweep <= i {
                k += 1;
            }
            out.push(match n {
                0 => *p,
                _ if self.store.get(k).sweep > i => *p,
                _ => {
                    let kf = self.store.get(k);
                    kf.pose * kf.odom.inverse() * p
                }
            });
        }
        out
    }

    /// The accepted closures, in the order they were found.
    pub fn closures(&self) -> &[Closure] {
        &self.closures
    }

    /// The refused candidates (the first 10 000), with their reasons.
    pub fn refused(&self) -> &[Refused] {
        &self.refused
    }

    /// The keyframe store.
    pub fn keyframes(&self) -> &KeyframeStore {
        &self.store
    }

    /// The counts and times so far.
    pub fn report(&self) -> LoopReport {
        LoopReport {
            keyframes: self.store.len(),
            keyframes_made: self.store.iter().last().map_or(0, |k| k.id + 1),
            thinned: self.store.thinned,
            refused_keyframes: self.store.refused,
            ..self.report.clone()
        }
    }
}
