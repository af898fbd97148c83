//! `houghlo calibrate`: the sensor's elevation offset (`intrinsics.elevation_offset`)
//! estimated from a drive.
//!
//! A beam elevation error raises (or lowers) every return by `range x offset`, so a patch
//! of road seen from 25 m and later from 5 m lands at two heights in the map, and the
//! odometry, which aligns the two, pitches instead. For each candidate offset the drive is
//! run through the odometry with that correction, and one of two criteria picks the offset:
//!
//! - [`Criterion::Ground`], no ground truth needed: the ground of every `every`-th sweep
//!   (the returns within 15 cm of the lowest in each `cell` x `cell` m column of the world
//!   frame, 4-30 m from the sensor) is laid into the world with the estimated poses; the
//!   offset whose ground columns agree best across sweeps (median over the columns of the
//!   spread of their heights) wins, refined by a parabola through the best candidate and
//!   its neighbours. It finds a simulated 0.2 deg error to 0.01 deg; on real KITTI it lands
//!   at 0.13, below the 0.18 that removes the pitch drift (BENCHMARKS.md, "Real KITTI"): the
//!   real unit's beams do not share one error, and the near ground is seen by other beams
//!   than the far structure that pitches the odometry.
//! - [`Criterion::Pitch`], for a drive with ground truth (a survey drive): the offset at
//!   which the odometry's pitch drift against the ground truth crosses zero (close to
//!   linear in the offset), interpolated between the candidates.
//!
//! Both are computed from the same runs; the cost is one odometry run per candidate.

use std::collections::HashMap;

use serde::Serialize;

use crate::config::Config;
use crate::io::source::SweepSource;
use crate::odometry::Odometry;
use crate::odometry::intrinsics::ElevationCorrection;
use crate::sweep::RawPoint;
use crate::{Error, Result, pipeline};

/// Returns of a column within this height (m) of its lowest are its ground.
const GROUND_BAND: f64 = 0.15;

/// What makes an offset right.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Criterion {
    /// The ground's columns agree across sweeps (no ground truth needed).
    Ground,
    /// The pitch drift against the source's ground truth is zero.
    Pitch,
}

/// What `calibrate` searches and how it measures.
#[derive(Clone, Debug)]
pub struct Options {
    /// What the search measures: ground consistency or pitch drift.
    pub criterion: Criterion,
    /// Candidate offsets (deg), in increasing order, at least three.
    pub candidates: Vec<f64>,
    /// The ground of every `every`-th sweep is measured (all sweeps are registered).
    pub every: usize,
    /// Column edge (m) of the ground consistency.
    pub cell: f64,
    /// Ground returns come from this horizontal range band (m) around the sensor.
    pub min_range: f64,
    /// Outer edge (m) of the ground's range band.
    pub max_range: f64,
    /// A column counts once at least this many sweeps saw its ground.
    pub min_sweeps: usize,
}

impl Default for Options {
    fn default() -> Options {
        Options {
            criterion: Criterion::Ground,
            candidates: (-4..=4).map(|k| k as f64 * 0.1).collect(),
            every: 2,
            cell: 0.5,
            min_range: 4.0,
            max_range: 30.0,
            min_sweeps: 4,
        }
    }
}

/// One candidate offset and how consistent the ground was with it.
#[derive(Clone, Debug, Serialize)]
pub struct Candidate {
    /// The candidate elevation offset (deg).
    pub offset_deg: f64,
    /// Median over the columns of the standard deviation of their ground heights (m).
    pub ground_spread_m: f64,
    /// Columns measured.
    pub columns: usize,
    /// The KITTI devkit errors and the pitch drift against the ground truth, when the source
    /// has one (`null` otherwise).
    pub t_err_pct: Option<f64>,
    /// The KITTI devkit rotation error (deg per 100 m), when the source has ground truth.
    pub r_err_deg_per_100m: Option<f64>,
    /// The pitch drift against the ground truth (deg per 100 m), when the source has one.
    pub pitch_deg_per_100m: Option<f64>,
}

/// The estimate (`calibrate --json`).
#[derive(Clone, Debug, Serialize)]
pub struct Calibration {
    /// The estimated `intrinsics.elevation_offset` (deg).
    pub elevation_offset_deg: f64,
    /// The criterion the estimate comes from.
    pub criterion: Criterion,
    /// Each criterion's estimate (deg); the pitch one only with ground truth.
    pub ground_offset_deg: f64,
    /// The pitch criterion's estimate (deg), `None` without ground truth.
    pub pitch_offset_deg: Option<f64>,
    /// Every candidate, in search order.
    pub candidates: Vec<Candidate>,
    /// Sweeps registered per candidate.
    pub sweeps: usize,
}

/// Estimates the elevation offset of `src`'s sensor with `cfg` (its own
/// `intrinsics.elevation_offset` is replaced by each candidate in turn).
pub fn calibrate(cfg: &Config, src: &mut dyn SweepSource, opts: &Options) -> Result<Calibration> {
    if opts.candidates.len() < 3 || opts.candidates.windows(2).any(|w| w[1] <= w[0]) {
        return Err(Error::Input(
            "calibrate needs at least three increasing candidate offsets".into(),
        ));
    }
    if let Some(x) = opts.candidates.iter().find(|x| !(-2.0..=2.0).contains(*x)) {
        return Err(Error::Input(format!(
            "candidate offset {x} deg is outside intrinsics.elevation_offset's range -2..2"
        )));
    }
    if opts.criterion == Criterion::Pitch && (0..src.len()).any(|i| src.gt_cam(i).is_none()) {
        return Err(Error::Input(format!(
            "{}: the pitch criterion needs ground truth for every sweep (--criterion ground \
             needs none)",
            src.describe()
        )));
    }
    let mut buf = vec![[0.0f32; 4]; cfg.capacity.max_points];
    let mut candidates = Vec::with_capacity(opts.candidates.len());
    for &offset in &opts.candidates {
        let mut c = cfg.clone();
        c.intrinsics.elevation_offset = offset;
        let mut odo = Odometry::new(&c)?;
        let run = pipeline::run(&mut odo, src, &mut buf, &mut |_, _, _| Ok(()))?;
        let poses: Vec<_> = run.estimates.iter().map(|e| e.pose).collect();
        let (spread, columns) = ground_spread(src, &poses, offset, opts, &mut buf)?;
        let metrics = match &run.gt_cam {
            Some(gt) => Some(crate::eval::evaluate(gt, &run.est_cam())?),
            None => None,
        };
        let c = Candidate {
            offset_deg: offset,
            ground_spread_m: spread,
            columns,
            t_err_pct: metrics.as_ref().and_then(|m| m.kitti.t_err_pct),
            r_err_deg_per_100m: metrics.as_ref().and_then(|m| m.kitti.r_err_deg_per_100m),
            pitch_deg_per_100m: metrics.as_ref().and_then(|m| m.drift.pitch_deg_per_100m),
        };
        tracing::info!(?c, "calibrate candidate");
        candidates.push(c);
    }
    let best = (0..candidates.len())
        .min_by(|&a, &b| {
            candidates[a]
                .ground_spread_m
                .total_cmp(&candidates[b].ground_spread_m)
        })
        .unwrap_or(0);
    let ground_offset_deg = refine(&candidates, best);
    let pitch_offset_deg = zero_pitch(&candidates);
    let elevation_offset_deg = match opts.criterion {
        Criterion::Ground => ground_offset_deg,
        Criterion::Pitch => pitch_offset_deg.ok_or_else(|| {
            Error::Input(format!(
                "{}: the pitch drift is not finite (a path shorter than a segment?)",
                src.describe()
            ))
        })?,
    };
    Ok(Calibration {
        elevation_offset_deg,
        criterion: opts.criterion,
        ground_offset_deg,
        pitch_offset_deg,
        candidates,
        sweeps: src.len(),
    })
}

/// The offset where the pitch drift crosses zero, interpolated linearly between the first
/// two neighbouring candidates of opposite sign; without a crossing, the candidate with the
/// smallest drift.
fn zero_pitch(c: &[Candidate]) -> Option<f64> {
    let p: Vec<(f64, f64)> = c
        .iter()
        .filter_map(|k| Some((k.offset_deg, k.pitch_deg_per_100m?)))
        .filter(|(_, y)| y.is_finite())
        .collect();
    for w in p.windows(2) {
        let ((x0, y0), (x1, y1)) = (w[0], w[1]);
        if y0 == 0.0 {
            return Some(x0);
        }
        if y0.signum() != y1.signum() {
            return Some(x0 + (x1 - x0) * y0 / (y0 - y1));
        }
    }
    p.iter()
        .min_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))
        .map(|k| k.0)
}

/// The vertex of the parabola through the best candidate and its two neighbours (the best
/// itself at either end of the search, or when the three are not convex).
fn refine(c: &[Candidate], best: usize) -> f64 {
    if best == 0 || best + 1 >= c.len() {
        return c[best].offset_deg;
    }
    let (x0, x1, x2) = (
        c[best - 1].offset_deg,
        c[best].offset_deg,
        c[best + 1].offset_deg,
    );
    let (y0, y1, y2) = (
        c[best - 1].ground_spread_m,
        c[best].ground_spread_m,
        c[best + 1].ground_spread_m,
    );
    let den = (x0 - x1) * (x0 - x2) * (x1 - x2);
    let a = (x2 * (y1 - y0) + x1 * (y0 - y2) + x0 * (y2 - y1)) / den;
    let b = (x2 * x2 * (y0 - y1) + x1 * x1 * (y2 - y0) + x0 * x0 * (y1 - y2)) / den;
    if a <= 0.0 || !a.is_finite() {
        return x1;
    }
    (-b / (2.0 * a)).clamp(x0, x2)
}

/// The ground consistency of a run: median spread (m) of the columns' ground heights and
/// the number of columns.
fn ground_spread(
    src: &mut dyn SweepSource,
    poses: &[nalgebra::Isometry3<f64>],
    offset: f64,
    opts: &Options,
    buf: &mut [RawPoint],
) -> Result<(f64, usize)> {
    let correction = ElevationCorrection::new(offset);
    let mut columns: HashMap<(i64, i64), Vec<f64>> = HashMap::new();
    // Per column of one sweep: its lowest return, then the sum and count of the returns
    // within GROUND_BAND of it. The lowest return alone is biased by the point density
    // (near columns hold more returns, so their lowest reaches deeper into the range
    // noise): a simulated sensor with a known error lands 1/3 low with it.
    let mut lowest: HashMap<(i64, i64), (f64, f64, u32)> = HashMap::new();
    let (r_lo, r_hi) = (opts.min_range.powi(2), opts.max_range.powi(2));
    let cell = opts.cell;
    let world = |pose: &nalgebra::Isometry3<f64>, p: &RawPoint| {
        let p = correction.map_or(*p, |c| c.apply(p));
        let r2 = (p[0] * p[0] + p[1] * p[1]) as f64;
        if r2 < r_lo || r2 > r_hi {
            return None;
        }
        let w = pose * nalgebra::Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
        Some((
            ((w.x / cell).floor() as i64, (w.y / cell).floor() as i64),
            w.z,
        ))
    };
    // One sweep's ground candidates in the world: (column, height), reused.
    let mut placed: Vec<((i64, i64), f64)> = Vec::new();
    for (i, pose) in poses.iter().enumerate().step_by(opts.every.max(1)) {
        let Ok(filled) = src.fill(i, buf) else {
            continue; // an unreadable sweep was pushed empty: it has no ground either
        };
        placed.clear();
        placed.extend(buf[..filled.kept].iter().filter_map(|p| world(pose, p)));
        lowest.clear();
        for &(key, z) in &placed {
            let e = lowest.entry(key).or_insert((f64::INFINITY, 0.0, 0));
            e.0 = e.0.min(z);
        }
        for &(key, z) in &placed {
            let e = lowest
                .get_mut(&key)
                .expect("every placed column has its lowest");
            if z <= e.0 + GROUND_BAND {
                e.1 += z;
                e.2 += 1;
            }
        }
        for (k, (_, sum, n)) in &lowest {
            columns.entry(*k).or_default().push(sum / *n as f64);
        }
    }
    let mut spreads: Vec<f64> = columns
        .values()
        .filter(|v| v.len() >= opts.min_sweeps)
        .map(|v| {
            let n = v.len() as f64;
            let mean = v.iter().sum::<f64>() / n;
            (v.iter().map(|z| (z - mean).powi(2)).sum::<f64>() / n).sqrt()
        })
        .collect();
    if spreads.is_empty() {
        return Err(Error::Input(format!(
            "{}: no ground column was seen by {} sweeps: the drive is too short or never \
             passes the same ground twice",
            src.describe(),
            opts.min_sweeps
        )));
    }
    let mid = spreads.len() / 2;
    let (_, m, _) = spreads.select_nth_unstable_by(mid, f64::total_cmp);
    Ok((*m, spreads.len()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cand(offset_deg: f64, ground_spread_m: f64) -> Candidate {
        Candidate {
            offset_deg,
            ground_spread_m,
            columns: 1,
            t_err_pct: None,
            r_err_deg_per_100m: None,
            pitch_deg_per_100m: None,
        }
    }

    fn pitch(offset_deg: f64, p: f64) -> Candidate {
        Candidate {
            pitch_deg_per_100m: Some(p),
            ..cand(offset_deg, 0.0)
        }
    }

    #[test]
    fn the_pitch_crossing_is_interpolated() {
        // The real KITTI drive: -0.648 at 0, +0.093 at 0.205 deg.
        let c = [pitch(0.0, -0.648), pitch(0.205, 0.093), pitch(0.3, 0.426)];
        let x = zero_pitch(&c).unwrap();
        assert!((x - 0.205 * 0.648 / 0.741).abs() < 1e-12, "{x}");
    }

    #[test]
    fn without_a_crossing_the_smallest_pitch_wins() {
        let c = [pitch(0.0, -0.9), pitch(0.1, -0.5), pitch(0.2, -0.2)];
        assert_eq!(zero_pitch(&c), Some(0.2));
        assert_eq!(zero_pitch(&[cand(0.0, 1.0)]), None);
    }

    #[test]
    fn the_parabola_finds_the_vertex_between_candidates() {
        // spread = (x - 0.13)^2 + 0.02 sampled at 0, 0.1, 0.2.
        let f = |x: f64| (x - 0.13).powi(2) + 0.02;
        let c = [cand(0.0, f(0.0)), cand(0.1, f(0.1)), cand(0.2, f(0.2))];
        assert!((refine(&c, 1) - 0.13).abs() < 1e-12);
    }

    #[test]
    fn the_best_at_an_end_of_the_search_is_kept() {
        let c = [cand(0.0, 0.01), cand(0.1, 0.02), cand(0.2, 0.03)];
        assert_eq!(refine(&c, 0), 0.0);
    }
}
