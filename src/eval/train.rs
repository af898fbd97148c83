//! The trainer of the learned Hough refinement (`houghlo train-refine`; the scorer and its
//! weights file are [`crate::registration::learned`]).
//!
//! The scorer is trained as the paper trains its refiner: per pair, a softmax over the peak
//! candidates, the label being the ground truth's bin and its neighbours (loss: `-ln` of
//! their summed probability). The training pairs (with the `sim` feature) are simulated
//! KITTI-protocol pairs of `eval::recall`.
//!
//! The trainer is hand-written (full-batch Adam over 18 weights, deterministic, seconds on
//! one core) rather than candle or burn: those add a tensor stack of a few hundred crates
//! to a 2-core build for a model this small, and the inference is 729 table lookups per
//! candidate that the Gaussian smoothing already does.

use crate::registration::hough::{LEARNED_FEATURES, LearnedScorer};
use crate::registration::learned::PairSamples;

/// Mean loss over the pairs that hold the truth, and its gradient.
fn loss_grad(w: &LearnedScorer, pairs: &[PairSamples], grad: &mut [f64; LEARNED_FEATURES]) -> f64 {
    grad.fill(0.0);
    let (mut loss, mut n) = (0.0, 0usize);
    for ps in pairs.iter().filter(|ps| ps.iter().any(|s| s.1)) {
        let logits: Vec<f64> = ps.iter().map(|(x, _)| w.logit(x)).collect();
        let m = logits.iter().copied().fold(f64::MIN, f64::max);
        let e: Vec<f64> = logits.iter().map(|l| (l - m).exp()).collect();
        let z: f64 = e.iter().sum();
        let zp: f64 = e.iter().zip(ps).filter(|(_, s)| s.1).map(|(e, _)| e).sum();
        loss += -(zp / z).ln();
        n += 1;
        // d(-ln zp/z)/dl_i = p_i - q_i, q_i = e_i / zp on the positives.
        for ((x, pos), e) in ps.iter().zip(&e) {
            let q = if *pos { e / zp } else { 0.0 };
            let g = e / z - q;
            for (gd, xd) in grad.iter_mut().zip(x) {
                *gd += g * xd;
            }
        }
    }
    let n = n.max(1) as f64;
    grad.iter_mut().for_each(|g| *g /= n);
    loss / n
}

/// Fits the scorer by full-batch Adam from [`LearnedScorer::raw_votes`], with an L2 penalty
/// `l2 |w - w0|^2` towards that start. Deterministic. Returns the weights and the final loss.
pub fn fit(pairs: &[PairSamples], epochs: usize, lr: f64, l2: f64) -> (LearnedScorer, f64) {
    let w0 = LearnedScorer::raw_votes();
    let mut w = w0;
    let (mut m, mut v) = ([0.0; LEARNED_FEATURES], [0.0; LEARNED_FEATURES]);
    let mut g = [0.0; LEARNED_FEATURES];
    let (b1, b2, eps) = (0.9, 0.999, 1e-8);
    let mut loss = loss_grad(&w, pairs, &mut g);
    for t in 1..=epochs {
        for d in 0..LEARNED_FEATURES {
            let gd = g[d] + 2.0 * l2 * (w.weights[d] - w0.weights[d]);
            m[d] = b1 * m[d] + (1.0 - b1) * gd;
            v[d] = b2 * v[d] + (1.0 - b2) * gd * gd;
            let mh = m[d] / (1.0 - b1.powi(t as i32));
            let vh = v[d] / (1.0 - b2.powi(t as i32));
            w.weights[d] -= lr * mh / (vh.sqrt() + eps);
        }
        loss = loss_grad(&w, pairs, &mut g);
    }
    (w, loss)
}

/// Fraction of the pairs holding the truth whose best-scored candidate is at the truth.
pub fn top1(pairs: &[PairSamples], score: impl Fn(&[f64; LEARNED_FEATURES]) -> f64) -> f64 {
    let held: Vec<&PairSamples> = pairs.iter().filter(|ps| ps.iter().any(|s| s.1)).collect();
    let hits = held
        .iter()
        .filter(|ps| {
            let best = ps
                .iter()
                .max_by(|a, b| score(&a.0).total_cmp(&score(&b.0)))
                .expect("a pair holding the truth has candidates");
            best.1
        })
        .count();
    if held.is_empty() {
        0.0
    } else {
        hits as f64 / held.len() as f64
    }
}

#[cfg(feature = "sim")]
pub use simulated::{TrainOptions, collect};

#[cfg(feature = "sim")]
mod simulated {
    use crate::error::Result;
    use crate::eval::recall::{Sequence, protocol_pairs, spread};
    use crate::registration::Registration;
    use crate::registration::learned::PairSamples;
    use crate::sim::{ScenePreset, SimConfig, SimSpec, Simulator};
    use crate::{Config, RawPoint};

    /// Which simulated pairs to train on.
    #[derive(Clone, Debug)]
    pub struct TrainOptions {
        /// The simulated sequences whose routes the pairs are drawn from.
        pub seqs: Vec<Sequence>,
        /// KITTI-protocol pairs at each of these least distances (m).
        pub min_dists: Vec<f64>,
        /// Pairs drawn per sequence, spread evenly over its protocol pairs.
        pub pairs_per_seq: usize,
        /// The scene presets each sequence is simulated in.
        pub presets: Vec<ScenePreset>,
        /// Moving cars in the simulated traffic lane.
        pub dynamic: usize,
        /// Seed of the simulator (scene and sensor noise).
        pub sim_seed: u64,
    }

    /// Votes every training pair (global vote of `cfg`, no prior) and returns the samples
    /// of each; `progress(done)` after every pair.
    pub fn collect(
        cfg: &Config,
        opts: &TrainOptions,
        mut progress: impl FnMut(usize),
    ) -> Result<Vec<PairSamples>> {
        let mut reg = Registration::new(cfg)?;
        let (mut ps, mut pt) = (reg.new_prepared(), reg.new_prepared());
        let (mut a, mut b): (Vec<RawPoint>, Vec<RawPoint>) = (Vec::new(), Vec::new());
        let mut out = Vec::new();
        for &preset in &opts.presets {
            for s in &opts.seqs {
                let mut spec = SimSpec::kitti(&s.poses, s.calib.clone());
                spec.config = SimConfig::preset(preset);
                spec.seed = opts.sim_seed;
                spec.dynamic = opts.dynamic;
                let mut sim = Simulator::new(&spec)?;
                let positions: Vec<_> = (0..sim.len())
                    .map(|i| sim.pose_velo(i).translation.vector)
                    .collect();
                for &d in &opts.min_dists {
                    let all = protocol_pairs(&positions, d);
                    for (i, j) in spread(&all, opts.pairs_per_seq) {
                        sim.sweep_into(i, &mut a);
                        sim.sweep_into(j, &mut b);
                        let truth = sim.pose_velo(j).inverse() * sim.pose_velo(i);
                        let mut samples = Vec::new();
                        reg.pool().install(|| {
                            reg.prepare(&a, &mut ps);
                            reg.prepare(&b, &mut pt);
                            reg.register(&ps, &pt, None);
                        });
                        reg.samples(&truth, None, &mut samples);
                        out.push(samples);
                        progress(out.len());
                    }
                }
            }
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fit_learns_to_prefer_the_labelled_shell() {
        // The truth has fewer own votes than a rival but more votes in shell 1 (one
        // translation offset): raw votes rank the rival first, the fit learns shell 1.
        let mk = |own: f64, s1: f64, pos: bool| {
            let mut x = [0.0; LEARNED_FEATURES];
            x[0] = own;
            x[1] = s1;
            (x, pos)
        };
        let pairs: Vec<PairSamples> = (0..20)
            .map(|k| {
                let k = k as f64 * 0.01;
                vec![
                    mk(2.0 + k, 3.0, true),
                    mk(2.5 + k, 0.5, false),
                    mk(1.0, 0.0, false),
                ]
            })
            .collect();
        let raw = LearnedScorer::raw_votes();
        assert_eq!(top1(&pairs, |x| raw.logit(x)), 0.0);
        let (w, loss) = fit(&pairs, 300, 0.05, 0.0);
        assert_eq!(top1(&pairs, |x| w.logit(x)), 1.0);
        assert!(loss < 0.2 && w.weights[1] > 0.0, "{loss} {:?}", w.weights);
    }
}
