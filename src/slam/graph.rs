//! The pose graph: SE(3) nodes (keyframe poses, map <- sensor), odometry edges between
//! consecutive keyframes and loop edges, each a measured relative pose `Z_ab ~ T_a^-1 T_b`
//! with a diagonal information (`1/sigma^2` for rotation and translation).
//!
//! The cost is `sum_e rho_e(|r_e|^2)` with the whitened residual
//! `r_e = log(Z_ab^-1 T_a^-1 T_b)` (rotation, then translation, each over its sigma);
//! `rho` is the square for odometry edges and the Cauchy kernel
//! `c^2 ln(1 + s / c^2)` for loop edges, so a wrong closure that survived verification
//! pulls with a force that fades with its residual. Minimised by Levenberg-Marquardt on
//! the 6-DoF right tangent space of each node (`T <- T exp(delta)`), the first node held
//! fixed (the gauge), iteratively reweighted for the kernel. A kernel applied at its scale
//! from the start would let a correct closure after metres of drift count as an outlier
//! (the drift itself is its residual), so the kernel scale starts at 256 x `c` (nearly
//! least squares: every closure pulls) and is divided by 4 down to `c` (graduated
//! non-convexity): the consistent closures reach small residuals first, and the one
//! inconsistent with them is the one left far off when the kernel tightens.
//!
//! Jacobians are by central differences of the residual (12 evaluations an edge): exact
//! to rounding for any residual, no hand-derived SE(3) Jacobian to get wrong, and cheap
//! beside the solve.
//!
//! The solver: the normal equations are block sparse (a 6x6 block per node and per edge)
//! and solved by the sparse Cholesky of `nalgebra-sparse` (`CscCholesky`), from
//! nalgebra's own project and on the nalgebra the crate already uses: one small crate
//! more. It has no fill-reducing ordering of its own, and in time order a loop edge
//! `(i, j)` fills block row `j` from column `i` on: many closures onto one earlier lap
//! fill the factor. The blocks are therefore ordered by reverse Cuthill-McKee over the
//! graph (`block_order`), which interleaves the laps of a revisit and keeps the factor
//! banded (timings: docs/loop-closure.md). A dense Cholesky (nalgebra) would need
//! `(6 n)^2` values, quadratic in the keyframes. faer's sparse Cholesky (AMD ordering,
//! supernodal) is the step up if graphs outgrow this; it is a much larger build for a
//! 2-core machine.

use std::time::Instant;

use nalgebra::{DVector, Vector6};
use nalgebra_sparse::factorization::CscCholesky;
use nalgebra_sparse::{CooMatrix, CscMatrix};

use crate::geometry::{Pose, Twist, se3_exp, se3_log};

/// A relative-pose measurement between nodes `from` and `to`.
#[derive(Clone, Copy, Debug)]
pub struct Edge {
    /// The node the measurement starts at.
    pub from: usize,
    /// The node it ends at.
    pub to: usize,
    /// `T_from^-1 T_to` as measured.
    pub measured: Pose,
    /// Standard deviation of the translation (m).
    pub sigma_t: f64,
    /// Standard deviation of the rotation (rad).
    pub sigma_r: f64,
    /// Under the Cauchy kernel (a loop edge) or plain least squares (odometry).
    pub robust: bool,
}

/// Nodes and edges (see the module documentation).
#[derive(Clone, Debug, Default)]
pub struct PoseGraph {
    /// Node poses (world frame), in keyframe order.
    pub nodes: Vec<Pose>,
    /// Relative-pose measurements between the nodes.
    pub edges: Vec<Edge>,
}

/// What an optimisation did.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Summary {
    /// LM steps accepted, over all kernel scales.
    pub iterations: usize,
    /// Cost (at the final kernel scale) before the optimisation.
    pub initial_cost: f64,
    /// Cost (at the final kernel scale) after it.
    pub final_cost: f64,
    /// Wall time (ms) of the optimisation.
    pub time_ms: f64,
    /// Each edge's final kernel weight (1 for odometry edges): a loop edge near 0 was
    /// rejected by the kernel.
    pub weights: Vec<f64>,
    /// The linear solve failed (the graph is not connected to the first node): the nodes
    /// are as they were.
    pub failed: bool,
}

/// Kernel scales of the graduated schedule, in units of the final scale.
const SCHEDULE: [f64; 5] = [256.0, 64.0, 16.0, 4.0, 1.0];
/// LM steps at most per kernel scale.
const STEPS: usize = 20;

impl PoseGraph {
    /// Whitened residual of edge `e` at node poses `a`, `b`.
    fn residual(e: &Edge, a: &Pose, b: &Pose) -> Vector6<f64> {
        let t = se3_log(&(e.measured.inverse() * a.inverse() * b));
        let (w, v) = (t.omega / e.sigma_r, t.v / e.sigma_t);
        Vector6::new(w.x, w.y, w.z, v.x, v.y, v.z)
    }

    /// Kernel weight and cost of a squared whitened residual `s` at scale `c`.
    fn kernel(e: &Edge, s: f64, c: f64) -> (f64, f64) {
        if !e.robust {
            return (1.0, s);
        }
        let c2 = c * c;
        (1.0 / (1.0 + s / c2), c2 * (1.0 + s / c2).ln())
    }

    /// The cost at scale `c`.
    fn cost(&self, nodes: &[Pose], c: f64) -> f64 {
        self.edges
            .iter()
            .map(|e| {
                let s = Self::residual(e, &nodes[e.from], &nodes[e.to]).norm_squared();
                Self::kernel(e, s, c).1
            })
            .sum()
    }

    /// Minimises the cost (see the module documentation); `kernel` is the final Cauchy
    /// scale (in standard deviations). Node 0 stays where it is.
    pub fn optimize(&mut self, kernel: f64) -> Summary {
        let t0 = Instant::now();
        let mut summary = Summary {
            initial_cost: self.cost(&self.nodes, kernel),
            ..Summary::default()
        };
        let n = self.nodes.len();
        if n < 2 || self.edges.is_empty() {
            summary.final_cost = summary.initial_cost;
            summary.weights = vec![1.0; self.edges.len()];
            return summary;
        }
        let start = self.nodes.clone();
        let order = block_order(n, &self.edges);
        for scale in SCHEDULE {
            let c = kernel * scale;
            let mut lambda = 1e-4;
            let mut cost = self.cost(&self.nodes, c);
            for _ in 0..STEPS {
                let Some((h, g)) = self.normal_equations(c, &order) else {
                    break;
                };
                let mut improved = false;
                for _ in 0..8 {
                    let Some(delta) = solve(&h, &g, lambda) else {
                        self.nodes = start;
                        summary.failed = true;
                        summary.time_ms = t0.elapsed().as_secs_f64() * 1e3;
                        return summary;
                    };
                    let moved: Vec<Pose> = (0..n).map(|i| self.step(i, &delta, &order)).collect();
                    let new_cost = self.cost(&moved, c);
                    if new_cost.is_finite() && new_cost <= cost {
                        let gain = (cost - new_cost) / cost.max(1e-300);
                        self.nodes = moved;
                        cost = new_cost;
                        lambda = (lambda / 3.0).max(1e-12);
                        summary.iterations += 1;
                        improved = gain > 1e-7;
                        break;
                    }
                    lambda *= 8.0;
                }
                if !improved {
                    break;
                }
            }
        }
        summary.final_cost = self.cost(&self.nodes, kernel);
        // The schedule can end in a local minimum worse than where it started (a single
        // closure whose residual the kernel at its final scale finds cheaper to ignore):
        // the lower cost is the estimate.
        if summary.final_cost > summary.initial_cost {
            self.nodes = start;
            summary.final_cost = summary.initial_cost;
        }
        summary.weights = self
            .edges
            .iter()
            .map(|e| {
                let s = Self::residual(e, &self.nodes[e.from], &self.nodes[e.to]).norm_squared();
                Self::kernel(e, s, kernel).0
            })
            .collect();
        summary.time_ms = t0.elapsed().as_secs_f64() * 1e3;
        summary
    }

    /// Node `i` moved by its block of `delta` (block `order[i]`; node 0 is fixed and has
    /// none).
    fn step(&self, i: usize, delta: &DVector<f64>, order: &[usize]) -> Pose {
        if i == 0 {
            return self.nodes[0];
        }
        let d = delta.fixed_rows::<6>(6 * order[i]);
        let tw = Twist {
            omega: nalgebra::Vector3::new(d[0], d[1], d[2]),
            v: nalgebra::Vector3::new(d[3], d[4], d[5]),
        };
        self.nodes[i] * se3_exp(&tw)
    }

    /// `H = sum w J^T J` (lower and upper, CSC) and `g = sum w J^T r` over the free nodes,
    /// with the kernel weights at scale `c`; free node `i`'s block is `order[i]`.
    fn normal_equations(&self, c: f64, order: &[usize]) -> Option<(CscMatrix<f64>, DVector<f64>)> {
        let dim = 6 * (self.nodes.len() - 1);
        let mut coo = CooMatrix::new(dim, dim);
        let mut g = DVector::zeros(dim);
        let unit = |k: usize, h: f64| {
            let mut tw = Twist::default();
            match k {
                0..=2 => tw.omega[k] = h,
                _ => tw.v[k - 3] = h,
            }
            se3_exp(&tw)
        };
        const H: f64 = 1e-6;
        for e in &self.edges {
            let (a, b) = (&self.nodes[e.from], &self.nodes[e.to]);
            let r = Self::residual(e, a, b);
            let (w, _) = Self::kernel(e, r.norm_squared(), c);
            let mut ja = nalgebra::Matrix6::zeros();
            let mut jb = nalgebra::Matrix6::zeros();
            for k in 0..6 {
                let (p, m) = (unit(k, H), unit(k, -H));
                let da = Self::residual(e, &(a * p), b) - Self::residual(e, &(a * m), b);
                let db = Self::residual(e, a, &(b * p)) - Self::residual(e, a, &(b * m));
                ja.set_column(k, &(da / (2.0 * H)));
                jb.set_column(k, &(db / (2.0 * H)));
            }
            let blocks = [(e.from, ja), (e.to, jb)];
            for &(i, ji) in &blocks {
                if i == 0 {
                    continue;
                }
                let gi = ji.transpose() * r * w;
                g.rows_mut(6 * order[i], 6).add_assign(&gi);
                for &(j, jj) in &blocks {
                    if j == 0 {
                        continue;
                    }
                    let hij = ji.transpose() * jj * w;
                    for (row, col) in (0..6).flat_map(|r| (0..6).map(move |c| (r, c))) {
                        coo.push(6 * order[i] + row, 6 * order[j] + col, hij[(row, col)]);
                    }
                }
            }
        }
        if g.iter().any(|v| !v.is_finite()) {
            return None;
        }
        Some((CscMatrix::from(&coo), g))
    }
}

use std::ops::AddAssign;

/// The block of each free node (1..n) in the normal equations: reverse Cuthill-McKee over
/// the graph of the free nodes, so that a node's neighbours get nearby blocks. In time
/// order a loop edge `(i, j)` fills every block row between `i` and `j`; interleaving the
/// two laps of a revisit keeps the factor banded. Node 0 (fixed) has no block (entry 0
/// unused).
fn block_order(n: usize, edges: &[Edge]) -> Vec<usize> {
    let mut adjacent: Vec<Vec<usize>> = vec![Vec::new(); n];
    for e in edges {
        if e.from != 0 && e.to != 0 && e.from != e.to {
            adjacent[e.from].push(e.to);
            adjacent[e.to].push(e.from);
        }
    }
    for a in &mut adjacent {
        a.sort_unstable();
        a.dedup();
    }
    let mut visited = vec![false; n];
    visited[0] = true;
    let mut sequence = Vec::with_capacity(n - 1);
    let mut queue = std::collections::VecDeque::new();
    while sequence.len() < n - 1 {
        // Each component from its node of least degree (the chain's oldest end, first).
        let start = (1..n)
            .filter(|&i| !visited[i])
            .min_by_key(|&i| (adjacent[i].len(), i))
            .expect("an unvisited node remains");
        visited[start] = true;
        queue.push_back(start);
        while let Some(i) = queue.pop_front() {
            sequence.push(i);
            let mut next: Vec<usize> = adjacent[i]
                .iter()
                .copied()
                .filter(|&j| !visited[j])
                .collect();
            next.sort_by_key(|&j| (adjacent[j].len(), j));
            for j in next {
                visited[j] = true;
                queue.push_back(j);
            }
        }
    }
    let mut order = vec![0; n];
    for (block, &i) in sequence.iter().rev().enumerate() {
        order[i] = block;
    }
    order
}

/// `(H + lambda diag(H)) delta = -g` by sparse Cholesky; `None` when it is not positive
/// definite (a node no edge connects to node 0).
fn solve(h: &CscMatrix<f64>, g: &DVector<f64>, lambda: f64) -> Option<DVector<f64>> {
    let mut damped = h.clone();
    let dim = g.len();
    let mut seen = vec![false; dim];
    for (col, mut lane) in damped.col_iter_mut().enumerate() {
        let (rows, values) = lane.rows_and_values_mut();
        for (r, v) in rows.iter().zip(values.iter_mut()) {
            if *r == col {
                *v += lambda * v.abs() + 1e-12;
                seen[col] = true;
            }
        }
    }
    if seen.iter().any(|s| !s) {
        return None;
    }
    let chol = CscCholesky::factor(&damped).ok()?;
    let x = chol.solve(&(-g));
    let x = x.column(0).into_owned();
    x.iter().all(|v| v.is_finite()).then_some(x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    fn yaw(deg: f64) -> UnitQuaternion<f64> {
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), deg.to_radians())
    }

    /// Ground truth of a 40 m square, nodes 2 m apart: 80 nodes, the last one step before
    /// the first, turning 90 deg at each corner.
    fn square() -> Vec<Pose> {
        let mut p = Pose::identity();
        let mut out = vec![p];
        for i in 1..80 {
            let turn = if i % 20 == 0 { 90.0 } else { 0.0 };
            p *= Pose::from_parts(Translation3::new(2.0, 0.0, 0.0), yaw(0.0));
            p *= Pose::from_parts(Translation3::identity(), yaw(turn));
            out.push(p);
        }
        out
    }

    fn odometry_edge(truth: &[Pose], i: usize, drift: &Pose) -> Edge {
        Edge {
            from: i,
            to: i + 1,
            measured: truth[i].inverse() * truth[i + 1] * drift,
            sigma_t: 0.05,
            sigma_r: 0.5f64.to_radians(),
            robust: false,
        }
    }

    fn loop_edge(truth: &[Pose], a: usize, b: usize) -> Edge {
        Edge {
            from: a,
            to: b,
            measured: truth[a].inverse() * truth[b],
            sigma_t: 0.05,
            sigma_r: 0.5f64.to_radians(),
            robust: true,
        }
    }

    /// The drifted chain: odometry edges with a bias (a fifth of their sigmas: drift the
    /// noise model allows), nodes chained from them.
    fn drifted(truth: &[Pose]) -> PoseGraph {
        drifted_by(
            truth,
            &Pose::from_parts(Translation3::new(0.01, 0.005, 0.0), yaw(0.1)),
        )
    }

    fn drifted_by(truth: &[Pose], drift: &Pose) -> PoseGraph {
        let edges: Vec<Edge> = (0..truth.len() - 1)
            .map(|i| odometry_edge(truth, i, drift))
            .collect();
        let mut nodes = vec![truth[0]];
        for e in &edges {
            let last = *nodes.last().unwrap();
            nodes.push(last * e.measured);
        }
        PoseGraph { nodes, edges }
    }

    fn error(a: &Pose, b: &Pose) -> f64 {
        (a.translation.vector - b.translation.vector).norm()
    }

    fn max_error(g: &PoseGraph, truth: &[Pose]) -> f64 {
        g.nodes
            .iter()
            .zip(truth)
            .map(|(a, b)| error(a, b))
            .fold(0.0, f64::max)
    }

    #[test]
    fn one_closure_removes_the_drift_of_a_square() {
        let truth = square();
        let mut g = drifted(&truth);
        let last = truth.len() - 1;
        let before = error(&g.nodes[last], &truth[last]);
        g.edges.push(loop_edge(&truth, last, 0));
        let s = g.optimize(1.0);
        let after = error(&g.nodes[last], &truth[last]);
        assert!(!s.failed && s.final_cost < s.initial_cost, "{s:?}");
        assert!(before > 3.0, "the drift is large: {before}");
        assert!(after * 10.0 < before, "end error {before} -> {after}");
        assert!(
            max_error(&g, &truth) < 0.2 * before,
            "{}",
            max_error(&g, &truth)
        );
        assert!(*s.weights.last().unwrap() > 0.5, "{:?}", s.weights.last());
    }

    #[test]
    fn the_kernel_rejects_one_wrong_closure_among_right_ones() {
        let truth = square();
        let mut g = drifted(&truth);
        let last = truth.len() - 1;
        for (a, b) in [(last, 0), (last - 1, 1), (last - 2, 2), (30, 10), (70, 50)] {
            g.edges.push(loop_edge(&truth, a, b));
        }
        let right = {
            let mut r = g.clone();
            r.optimize(1.0);
            max_error(&r, &truth)
        };
        // A look-alike place: node 40 claimed to be where node 5 is.
        let wrong = g.edges.len();
        g.edges.push(Edge {
            measured: Pose::identity(),
            ..loop_edge(&truth, 40, 5)
        });
        let s = g.optimize(1.0);
        let with_wrong = max_error(&g, &truth);
        assert!(
            s.weights[wrong] < 0.01,
            "wrong edge weight {}",
            s.weights[wrong]
        );
        assert!(
            with_wrong < right + 0.1 && with_wrong < 1.0,
            "max error {with_wrong} m (without the wrong edge {right} m)"
        );
        // Least squares (a kernel so wide it is the square) is dragged off.
        let mut ls = drifted(&truth);
        ls.edges = g.edges.clone();
        ls.optimize(1e6);
        assert!(max_error(&ls, &truth) > 3.0, "{}", max_error(&ls, &truth));
    }

    #[test]
    fn a_graph_without_loops_keeps_its_odometry() {
        let truth = square();
        let mut g = drifted(&truth);
        let before = g.nodes.clone();
        g.optimize(1.0);
        for (a, b) in g.nodes.iter().zip(&before) {
            assert!(error(a, b) < 1e-6);
        }
    }

    /// A graph of the default `max_keyframes`: 1000 nodes 2 m apart along a 500 m circle
    /// driven four times, 50 closures onto the first lap, 10 deg of yaw drift in all.
    /// Solves to near the truth; its time is printed (the optimisation runs after each
    /// closure).
    #[test]
    fn a_thousand_keyframes_with_fifty_closures() {
        let mut p = Pose::identity();
        let truth: Vec<Pose> = (0..1000)
            .map(|_| {
                let out = p;
                p *= Pose::from_parts(Translation3::new(2.0, 0.0, 0.0), yaw(360.0 / 250.0));
                out
            })
            .collect();
        let drift = Pose::from_parts(Translation3::new(0.002, 0.001, 0.0), yaw(0.01));
        let mut g = drifted_by(&truth, &drift);
        for k in 0..50 {
            let a = 260 + 15 * k;
            g.edges.push(loop_edge(&truth, a % 250, a));
        }
        let before = max_error(&g, &truth);
        let s = g.optimize(1.0);
        let after = max_error(&g, &truth);
        eprintln!(
            "1000 nodes, 50 closures: {:.0} ms, {} steps, max error {before:.2} -> {after:.3} m",
            s.time_ms, s.iterations
        );
        assert!(!s.failed && after < 0.1 * before, "{before} -> {after}");
    }
}
