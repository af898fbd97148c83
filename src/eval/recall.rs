//! Global registration recall on KITTI-protocol pairs (`houghlo recall`).
//!
//! The protocol of the KITTI registration benchmark used by FCGF and DHVR: along each
//! sequence, a pair is a frame `i` and the first later frame at least `min_dist` (10 m)
//! away; the next pair starts at the frame after that. We draw the sweeps from the
//! simulator driving the real ground-truth trajectories 00-07, so the truth is exact (the
//! real KITTI ground truth is off by 12-18 cm on some frames, see DESIGN.md).
//!
//! Every pair is registered with **no prior** (the global vote), and judged as the paper
//! does: a success has RTE < 0.6 m and RRE < 5 deg. The same run gives the ablation rows of
//! the paper's Table 5 (the peak's bin centre, + re-fit, + ICP), because a
//! [`Registered`](crate::registration::Registered) carries all three estimates.
//!
//! Timing is honest in the way of `houghlo bench`: sweeps are ray-cast before the clock
//! starts; the pair time is `prepare(source) + prepare(target) + register` on the
//! workspace's pool of `threads` threads, whose size is checked by running a job on
//! each of its threads.

use std::path::{Path, PathBuf};
use std::time::Instant;

use nalgebra::Vector3;
use serde::Serialize;

use crate::error::{Error, Result};
use crate::geometry::{Pose, rre_deg, rte};
use crate::odometry::record::Percentiles;
use crate::registration::hough::TruthBin;
use crate::registration::{Failure, Prepared, Registration, RegistrationReport};
use crate::sim::{ScenePreset, SimConfig, SimSpec, Simulator};
use crate::{Config, RawPoint};

/// Success thresholds of the KITTI registration benchmark (FCGF, DHVR).
pub const MAX_RTE_M: f64 = 0.6;
pub const MAX_RRE_DEG: f64 = 5.0;
/// FCGF looks for the partner frame within the next 100 frames only (a car standing
/// still for longer gives no pair).
const SEARCH_WINDOW: usize = 100;

/// The KITTI-protocol pairs of a trajectory: `(i, j)` with `j` the first frame after `i`
/// (within 100 frames) at least `min_dist` from it; the next search starts at `j + 1`.
pub fn protocol_pairs(positions: &[Vector3<f64>], min_dist: f64) -> Vec<(usize, usize)> {
    let mut pairs = Vec::new();
    let mut i = 0;
    while i < positions.len() {
        let end = (i + SEARCH_WINDOW).min(positions.len() - 1);
        match (i + 1..=end).find(|&j| (positions[j] - positions[i]).norm() >= min_dist) {
            Some(j) => {
                pairs.push((i, j));
                i = j + 1;
            }
            None => i += 1,
        }
    }
    pairs
}

/// At most `n` of `pairs`, evenly spread over the sequence (all when `n >= len`).
pub fn spread(pairs: &[(usize, usize)], n: usize) -> Vec<(usize, usize)> {
    if n >= pairs.len() {
        return pairs.to_vec();
    }
    (0..n).map(|k| pairs[k * pairs.len() / n]).collect()
}

/// One simulated sequence to draw pairs from.
#[derive(Clone, Debug)]
pub struct Sequence {
    /// Name in the report ("00").
    pub name: String,
    /// KITTI ground-truth poses file (cam0).
    pub poses: PathBuf,
    /// Its `calib.txt` (seq 00-02's `Tr` when `None`; the route shape barely depends on it).
    pub calib: Option<PathBuf>,
}

impl Sequence {
    /// Sequences `names` of a directory laid out as `../shared/data/kitti-trajectories`:
    /// `poses/XX.txt`, and `calib_00-02.txt` for 00-02.
    pub fn from_dir(dir: &Path, names: &[String]) -> Result<Vec<Sequence>> {
        names
            .iter()
            .map(|n| {
                let poses = dir.join("poses").join(format!("{n}.txt"));
                if !poses.is_file() {
                    return Err(Error::Input(format!(
                        "{}: no ground-truth poses for sequence {n}",
                        poses.display()
                    )));
                }
                let calib = dir.join("calib_00-02.txt");
                let calib =
                    (matches!(n.as_str(), "00" | "01" | "02") && calib.is_file()).then_some(calib);
                Ok(Sequence {
                    name: n.clone(),
                    poses,
                    calib,
                })
            })
            .collect()
    }
}

/// What to run.
#[derive(Clone, Debug)]
pub struct Options {
    /// Least distance between the two sweeps of a pair (m).
    pub min_dist: f64,
    /// At most this many pairs per sequence, evenly spread (all when `None`).
    pub pairs_per_seq: Option<usize>,
    /// Only the first this many frames of each trajectory (all when `None`).
    pub frames: Option<usize>,
    pub preset: ScenePreset,
    /// Moving cars in the simulated traffic lane.
    pub dynamic: usize,
    pub seed: u64,
    /// Threads of the registration pool (sets `threads`; verified).
    pub threads: usize,
    /// Also measure, per pair, the correspondences against the truth and where the truth
    /// fell in the Hough table ([`PairRecord::diagnostics`]; not timed).
    pub diagnose: bool,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            min_dist: 10.0,
            pairs_per_seq: None,
            frames: None,
            preset: ScenePreset::Urban,
            dynamic: 0,
            seed: 0,
            threads: 2,
            diagnose: false,
        }
    }
}

/// Error of one estimate against the truth.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct PairError {
    pub rte_m: f64,
    pub rre_deg: f64,
    pub success: bool,
}

impl PairError {
    fn of(est: &Pose, truth: &Pose) -> PairError {
        let (rte_m, rre_deg) = (rte(est, truth), rre_deg(est, truth));
        PairError {
            rte_m,
            rre_deg,
            success: rte_m < MAX_RTE_M && rre_deg < MAX_RRE_DEG,
        }
    }
}

/// Which records a row of the diagnostics table summarises.
type RecordFilter = fn(&&PairRecord) -> bool;

/// One registered pair.
#[derive(Clone, Debug, Serialize)]
pub struct PairRecord {
    pub seq: String,
    /// Source frame (registered into the target frame).
    pub source: usize,
    pub target: usize,
    pub distance_m: f64,
    pub points: [usize; 2],
    /// The peak's bin centre, the re-fit, and the final transform (after ICP).
    pub bin_centre: PairError,
    pub refit: PairError,
    #[serde(rename = "final")]
    pub final_: PairError,
    pub peak_triplets: u32,
    pub peak_ratio: f64,
    pub correspondences: usize,
    pub inliers: usize,
    /// Why registration reported failure (`None` when it returned a transform).
    pub failure: Option<Failure>,
    /// prepare(source) + prepare(target) + register (ms).
    pub time_ms: f64,
    pub prepare_ms: f64,
    pub matching_ms: f64,
    pub voting_ms: f64,
    pub refit_ms: f64,
    pub icp_ms: f64,
    /// Re-fit and polish of the other distinct peaks (`refine.hypotheses`), and which
    /// distinct peak won (0: the top one).
    pub verify_ms: f64,
    pub hypothesis: u32,
    /// With [`Options::diagnose`]: why a pair is hard (absent from the JSON otherwise).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub diagnostics: Option<PairDiagnostics>,
}

/// What the votes of a pair had to work with, against the ground truth.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct PairDiagnostics {
    /// A correspondence is a true inlier when the truth maps its source point within this
    /// (m, [`DIAG_INLIER_VOXELS`] voxels) of its target point.
    pub inlier_radius_m: f64,
    /// True inliers among all correspondences, and among the mutual ones.
    pub true_inliers: usize,
    pub inlier_ratio: f64,
    pub mutual: usize,
    pub mutual_inliers: usize,
    pub mutual_inlier_ratio: f64,
    /// Triplets that passed the tuple test (votes cast).
    pub triplets_passed: u32,
    /// Neighbours in the compatibility graph (`sampler = "graph"`; 0 otherwise).
    pub graph_edges: u32,
    /// Where the truth fell in the table (`None`: outside the key range, or no vote).
    pub truth: Option<TruthBin>,
}

/// Radius of a true inlier correspondence, in voxels.
pub const DIAG_INLIER_VOXELS: f64 = 2.0;

/// Recall and mean errors of the successes of one estimate (a row of the ablation).
#[derive(Clone, Debug, Serialize)]
pub struct StageRow {
    pub stage: &'static str,
    pub successes: usize,
    pub recall: f64,
    /// Means over the successful pairs.
    pub rte_mean_m: f64,
    pub rre_mean_deg: f64,
}

impl StageRow {
    fn of(stage: &'static str, errs: impl Iterator<Item = PairError>, n: usize) -> StageRow {
        let ok: Vec<PairError> = errs.filter(|e| e.success).collect();
        let mean = |f: fn(&PairError) -> f64| {
            if ok.is_empty() {
                f64::NAN
            } else {
                ok.iter().map(f).sum::<f64>() / ok.len() as f64
            }
        };
        StageRow {
            stage,
            successes: ok.len(),
            recall: ratio(ok.len(), n),
            rte_mean_m: mean(|e| e.rte_m),
            rre_mean_deg: mean(|e| e.rre_deg),
        }
    }
}

/// Per sequence: pairs and recall of the final estimate.
#[derive(Clone, Debug, Serialize)]
pub struct SequenceRow {
    pub seq: String,
    /// Protocol pairs of the (possibly shortened) trajectory, and how many were run.
    pub protocol_pairs: usize,
    pub pairs: usize,
    pub successes: usize,
    pub recall: f64,
    pub time_ms_p50: f64,
}

/// Medians of each stage over the pairs (ms).
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct StageMedians {
    pub prepare: f64,
    pub matching: f64,
    pub voting: f64,
    pub refit: f64,
    pub icp: f64,
    pub verify: f64,
}

/// Everything one run measured; its JSON form is the contract of `houghlo recall --json`.
#[derive(Clone, Debug, Serialize)]
pub struct Report {
    pub pairs: usize,
    pub threads: usize,
    pub min_dist_m: f64,
    pub preset: String,
    /// Moving cars in the simulated traffic lane, and the simulator seed.
    pub dynamic: usize,
    pub seed: u64,
    pub thresholds: Thresholds,
    /// Recall of the final estimate, and mean RTE / RRE of its successes.
    pub recall: f64,
    pub rte_mean_m: f64,
    pub rre_mean_deg: f64,
    pub mean_points: f64,
    /// Per pair, including the preparation of both sweeps.
    pub time_ms: Percentiles,
    pub stages_ms_p50: StageMedians,
    /// Bin centre, + re-fit, + ICP (the paper's Table 5 rows).
    pub ablation: Vec<StageRow>,
    pub sequences: Vec<SequenceRow>,
    pub records: Vec<PairRecord>,
}

#[derive(Clone, Copy, Debug, Serialize)]
pub struct Thresholds {
    pub rte_m: f64,
    pub rre_deg: f64,
}

/// Runs the benchmark over `seqs` with the registration of `cfg` (its `threads`
/// replaced by `opts.threads`). `progress` is called after every pair.
pub fn run(
    cfg: &Config,
    seqs: &[Sequence],
    opts: &Options,
    mut progress: impl FnMut(&PairRecord),
) -> Result<Report> {
    if opts.threads == 0 {
        return Err(Error::Input("--threads must be at least 1".into()));
    }
    let mut cfg = cfg.clone();
    cfg.threads = opts.threads;
    let mut reg = Registration::new(&cfg)?;
    let (mut ps, mut pt) = (reg.new_prepared(), reg.new_prepared());
    let (mut a, mut b): (Vec<RawPoint>, Vec<RawPoint>) = (Vec::new(), Vec::new());
    let mut records = Vec::new();
    let mut sequences = Vec::new();
    let mut verified = false;
    for s in seqs {
        let mut spec = SimSpec::kitti(&s.poses, s.calib.clone());
        spec.config = SimConfig::preset(opts.preset);
        spec.seed = opts.seed;
        spec.dynamic = opts.dynamic;
        spec.frames = opts.frames;
        let mut sim = Simulator::new(&spec)?;
        let positions: Vec<Vector3<f64>> = (0..sim.len())
            .map(|i| sim.pose_velo(i).translation.vector)
            .collect();
        let all = protocol_pairs(&positions, opts.min_dist);
        let chosen = spread(&all, opts.pairs_per_seq.unwrap_or(all.len()));
        let first = records.len();
        for &(i, j) in &chosen {
            sim.sweep_into(i, &mut a);
            sim.sweep_into(j, &mut b);
            let truth = sim.pose_velo(j).inverse() * sim.pose_velo(i);
            let t0 = Instant::now();
            let r = reg.pool().install(|| {
                reg.prepare(&a, &mut ps);
                reg.prepare(&b, &mut pt);
                reg.register(&ps, &pt, None)
            });
            let time_ms = t0.elapsed().as_secs_f64() * 1e3;
            if !verified {
                verify_threads(&reg, opts.threads)?;
                verified = true;
            }
            let mut rec = record(&s.name, (i, j), &truth, &r, [a.len(), b.len()], time_ms, {
                ps.prepare_ms + pt.prepare_ms
            });
            if opts.diagnose {
                let radius = DIAG_INLIER_VOXELS * cfg.preprocess.voxel_size;
                rec.diagnostics = Some(diagnose(&reg, &ps, &pt, &truth, &r, radius));
            }
            progress(&rec);
            records.push(rec);
        }
        let mine = &records[first..];
        let successes = mine.iter().filter(|r| r.final_.success).count();
        sequences.push(SequenceRow {
            seq: s.name.clone(),
            protocol_pairs: all.len(),
            pairs: mine.len(),
            successes,
            recall: ratio(successes, mine.len()),
            time_ms_p50: percentiles(mine, |r| r.time_ms).p50,
        });
    }
    if records.is_empty() {
        return Err(Error::Input(format!(
            "no pair at least {} m apart in the given sequences",
            opts.min_dist
        )));
    }
    let n = records.len();
    let finals = StageRow::of("icp", records.iter().map(|r| r.final_), n);
    let median = |f: fn(&PairRecord) -> f64| percentiles(&records, f).p50;
    Ok(Report {
        pairs: n,
        threads: opts.threads,
        min_dist_m: opts.min_dist,
        preset: format!("{:?}", opts.preset).to_lowercase(),
        dynamic: opts.dynamic,
        seed: opts.seed,
        thresholds: Thresholds {
            rte_m: MAX_RTE_M,
            rre_deg: MAX_RRE_DEG,
        },
        recall: finals.recall,
        rte_mean_m: finals.rte_mean_m,
        rre_mean_deg: finals.rre_mean_deg,
        mean_points: records
            .iter()
            .map(|r| (r.points[0] + r.points[1]) as f64 / 2.0)
            .sum::<f64>()
            / n as f64,
        time_ms: percentiles(&records, |r| r.time_ms),
        stages_ms_p50: StageMedians {
            prepare: median(|r| r.prepare_ms),
            matching: median(|r| r.matching_ms),
            voting: median(|r| r.voting_ms),
            refit: median(|r| r.refit_ms),
            icp: median(|r| r.icp_ms),
            verify: median(|r| r.verify_ms),
        },
        ablation: vec![
            StageRow::of("bin_centre", records.iter().map(|r| r.bin_centre), n),
            StageRow::of("refit", records.iter().map(|r| r.refit), n),
            finals,
        ],
        sequences,
        records,
    })
}

/// Fails unless the registration pool runs on exactly `threads` distinct OS threads: one
/// job is broadcast to every pool thread and their ids counted (other pools in the same
/// process, as in a test binary, do not disturb this check, unlike counting names in /proc).
fn verify_threads(reg: &Registration, threads: usize) -> Result<()> {
    let ran = reg.pool().broadcast(|| std::thread::current().id());
    let mut ids = Vec::with_capacity(ran.len());
    for id in ran {
        if !ids.contains(&id) {
            ids.push(id);
        }
    }
    if ids.len() != threads {
        return Err(Error::Mismatch(format!(
            "asked for {threads} registration threads, the pool runs on {}",
            ids.len()
        )));
    }
    Ok(())
}

/// Percentiles of one field over pairs.
fn percentiles(records: &[PairRecord], f: impl Fn(&PairRecord) -> f64) -> Percentiles {
    Percentiles::of(&records.iter().map(f).collect::<Vec<_>>())
}

/// The correspondences of the last registration against `truth`, and the truth's bin.
fn diagnose(
    reg: &Registration,
    src: &Prepared,
    tgt: &Prepared,
    truth: &Pose,
    r: &RegistrationReport,
    radius: f64,
) -> PairDiagnostics {
    let (pairs, mutual) = reg.last_correspondences();
    let t32 = truth.cast::<f32>();
    let r2 = (radius * radius) as f32;
    let (sp, tp) = (&src.cloud.points, &tgt.cloud.points);
    let inlier = |&(a, b): &(u32, u32)| (t32 * sp[a as usize] - tp[b as usize]).norm_squared() < r2;
    let true_inliers = pairs.iter().filter(|p| inlier(p)).count();
    let mutual_inliers = pairs[..mutual].iter().filter(|p| inlier(p)).count();
    PairDiagnostics {
        inlier_radius_m: radius,
        true_inliers,
        inlier_ratio: ratio(true_inliers, pairs.len()),
        mutual,
        mutual_inliers,
        mutual_inlier_ratio: ratio(mutual_inliers, mutual),
        triplets_passed: r.vote.triplets_passed,
        graph_edges: r.vote.graph_edges,
        truth: reg.truth_bin(truth, None),
    }
}

fn ratio(k: usize, n: usize) -> f64 {
    if n == 0 { 0.0 } else { k as f64 / n as f64 }
}

fn record(
    seq: &str,
    (i, j): (usize, usize),
    truth: &Pose,
    r: &RegistrationReport,
    points: [usize; 2],
    time_ms: f64,
    prepare_ms: f64,
) -> PairRecord {
    // A failed pair is scored at the identity (no prior was given).
    let (reg, id) = (r.registered(), Pose::identity());
    PairRecord {
        seq: seq.to_string(),
        source: i,
        target: j,
        distance_m: truth.translation.vector.norm(),
        points,
        bin_centre: PairError::of(&reg.map_or(id, |g| g.bin_centre), truth),
        refit: PairError::of(&reg.map_or(id, |g| g.refit), truth),
        final_: PairError::of(&reg.map_or(id, |g| g.transform), truth),
        peak_triplets: r.vote.peak_triplets,
        peak_ratio: r.vote.peak_ratio,
        correspondences: r.vote.correspondences,
        inliers: reg.map_or(0, |g| g.inliers),
        failure: r.outcome.err(),
        time_ms,
        prepare_ms,
        matching_ms: r.time_ms.matching,
        voting_ms: r.time_ms.voting,
        refit_ms: r.time_ms.refit,
        icp_ms: r.time_ms.icp,
        verify_ms: r.time_ms.verify,
        hypothesis: r.vote.hypothesis,
        diagnostics: None,
    }
}

impl Report {
    pub fn json(&self) -> Result<String> {
        serde_json::to_string(self).map_err(|e| Error::Input(format!("JSON: {e}")))
    }

    /// The human-readable summary (the numbers BENCHMARKS.md quotes).
    pub fn table(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "{} KITTI-protocol pairs (>= {} m apart, simulated {} along real trajectories, \
             seed {}, {} moving cars), no prior, {} threads (verified), {:.0} points/sweep",
            self.pairs,
            self.min_dist_m,
            self.preset,
            self.seed,
            self.dynamic,
            self.threads,
            self.mean_points
        );
        let _ = writeln!(
            s,
            "success: RTE < {} m and RRE < {} deg",
            self.thresholds.rte_m, self.thresholds.rre_deg
        );
        let _ = writeln!(
            s,
            "{:<12} {:>9} {:>8} {:>12} {:>13}",
            "stage", "successes", "recall", "RTE mean cm", "RRE mean deg"
        );
        for r in &self.ablation {
            let _ = writeln!(
                s,
                "{:<12} {:>9} {:>7.1}% {:>12.2} {:>13.3}",
                r.stage,
                r.successes,
                100.0 * r.recall,
                100.0 * r.rte_mean_m,
                r.rre_mean_deg
            );
        }
        let t = &self.time_ms;
        let _ = writeln!(
            s,
            "time per pair (ms): p50 {:.1}  p95 {:.1}  p99 {:.1}  max {:.1}",
            t.p50, t.p95, t.p99, t.max
        );
        let m = &self.stages_ms_p50;
        let _ = writeln!(
            s,
            "stage medians (ms): prepare (both) {:.1}  matching {:.1}  voting {:.1}  \
             refit {:.1}  icp {:.1}  verify {:.1}",
            m.prepare, m.matching, m.voting, m.refit, m.icp, m.verify
        );
        let _ = writeln!(
            s,
            "{:<4} {:>9} {:>6} {:>8} {:>8}",
            "seq", "protocol", "run", "recall", "p50 ms"
        );
        for q in &self.sequences {
            let _ = writeln!(
                s,
                "{:<4} {:>9} {:>6} {:>7.1}% {:>8.1}",
                q.seq,
                q.protocol_pairs,
                q.pairs,
                100.0 * q.recall,
                q.time_ms_p50
            );
        }
        if self.records.iter().any(|r| r.diagnostics.is_some()) {
            let _ = writeln!(
                s,
                "{:<10} {:>5} {:>13} {:>13} {:>11} {:>10} {:>14} {:>11}",
                "diagnose",
                "pairs",
                "inlier ratio",
                "true inliers",
                "peak@truth",
                "truth 2-10",
                "truth beyond 10",
                "truth empty"
            );
            let rows: [(&str, RecordFilter); 3] = [
                ("all", |_| true),
                ("successes", |r| r.final_.success),
                ("failures", |r| !r.final_.success),
            ];
            for (name, keep) in rows {
                let d = DiagnosticSummary::of(self.records.iter().filter(keep));
                let _ = writeln!(
                    s,
                    "{:<10} {:>5} {:>12.1}% {:>13.0} {:>11} {:>10} {:>14} {:>11}",
                    name,
                    d.pairs,
                    100.0 * d.inlier_ratio_p50,
                    d.true_inliers_p50,
                    d.peak_at_truth,
                    d.truth_rank_2_10,
                    d.truth_rank_beyond_10,
                    d.truth_empty
                );
            }
        }
        let failures: Vec<&PairRecord> =
            self.records.iter().filter(|r| !r.final_.success).collect();
        for f in failures {
            let _ = writeln!(
                s,
                "failed: seq {} {} -> {} ({:.1} m): RTE {:.2} m, RRE {:.2} deg, peak triplets {}, \
                 ratio {:.2}{}",
                f.seq,
                f.source,
                f.target,
                f.distance_m,
                f.final_.rte_m,
                f.final_.rre_deg,
                f.peak_triplets,
                f.peak_ratio,
                f.failure.map(|w| format!(", {w}")).unwrap_or_default()
            );
            if let Some(d) = &f.diagnostics {
                let _ = writeln!(s, "        {}", d.line());
            }
        }
        s
    }
}

impl PairDiagnostics {
    /// One line for the summary of a failed pair.
    pub fn line(&self) -> String {
        let truth = match &self.truth {
            Some(t) => format!(
                "truth bin: {} votes (rank {}), 3^6 neighbourhood {} votes (best rank {}), \
                 score rank {}, peak {} bins away",
                t.votes, t.rank, t.near_votes, t.near_best_rank, t.score_rank, t.peak_distance
            ),
            None => "truth bin: outside the table".to_string(),
        };
        format!(
            "true inliers {} ({:.1} %), mutual {} of {} ({:.1} %), {} triplets passed; {truth}",
            self.true_inliers,
            100.0 * self.inlier_ratio,
            self.mutual_inliers,
            self.mutual,
            100.0 * self.mutual_inlier_ratio,
            self.triplets_passed
        )
    }
}

/// Diagnostics summed over a set of pairs: median inlier ratios and where the truth fell.
#[derive(Clone, Debug, Default, Serialize)]
pub struct DiagnosticSummary {
    pub pairs: usize,
    pub inlier_ratio_p50: f64,
    pub true_inliers_p50: f64,
    /// Pairs whose peak is within 1 bin of the truth's, whose truth neighbourhood held
    /// no vote, or whose truth bin ranked 2-10 / beyond 10 by the vote's score.
    pub truth_empty: usize,
    pub peak_at_truth: usize,
    pub truth_rank_2_10: usize,
    pub truth_rank_beyond_10: usize,
}

impl DiagnosticSummary {
    pub fn of<'a>(records: impl Iterator<Item = &'a PairRecord>) -> DiagnosticSummary {
        let ds: Vec<&PairDiagnostics> = records.filter_map(|r| r.diagnostics.as_ref()).collect();
        let p50 = |f: fn(&PairDiagnostics) -> f64| {
            Percentiles::of(&ds.iter().map(|d| f(d)).collect::<Vec<_>>()).p50
        };
        let mut out = DiagnosticSummary {
            pairs: ds.len(),
            inlier_ratio_p50: p50(|d| d.inlier_ratio),
            true_inliers_p50: p50(|d| d.true_inliers as f64),
            ..Default::default()
        };
        for d in &ds {
            match &d.truth {
                Some(t) if t.peak_distance <= 1 => out.peak_at_truth += 1,
                Some(t) if t.near_votes == 0 => out.truth_empty += 1,
                Some(t) if t.score_rank <= 10 => out.truth_rank_2_10 += 1,
                Some(_) => out.truth_rank_beyond_10 += 1,
                None => out.truth_empty += 1,
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(step: f64, n: usize) -> Vec<Vector3<f64>> {
        (0..n)
            .map(|i| Vector3::new(step * i as f64, 0.0, 0.0))
            .collect()
    }

    #[test]
    fn pairs_follow_the_protocol() {
        // 1 m a frame: 0 -> 10, then 11 -> 21, 22 -> 32.
        let p = protocol_pairs(&line(1.0, 40), 10.0);
        assert_eq!(p, vec![(0, 10), (11, 21), (22, 32)]);
        // Every pair is at least min_dist apart, the first such frame.
        let q = line(0.37, 500);
        for (i, j) in protocol_pairs(&q, 10.0) {
            assert!((q[j] - q[i]).norm() >= 10.0);
            assert!((q[j - 1] - q[i]).norm() < 10.0);
        }
    }

    #[test]
    fn a_standing_car_gives_no_pair_beyond_the_window() {
        // Standing still for 150 frames, then 1 m a frame.
        let mut p = vec![Vector3::zeros(); 150];
        p.extend((1..30).map(|i| Vector3::new(i as f64, 0.0, 0.0)));
        let pairs = protocol_pairs(&p, 10.0);
        // Frames 0..=58 see no partner within 100 frames; the first pair starts at 59
        // (its partner, frame 159, is 10 m away: the 10th moving frame).
        assert_eq!(pairs[0], (59, 159));
        assert!(pairs.iter().all(|&(i, j)| j - i <= SEARCH_WINDOW));
    }

    #[test]
    fn spread_keeps_order_and_count() {
        let pairs: Vec<(usize, usize)> = (0..10).map(|i| (i, i + 1)).collect();
        assert_eq!(spread(&pairs, 20), pairs);
        let s = spread(&pairs, 3);
        assert_eq!(s, vec![(0, 1), (3, 4), (6, 7)]);
    }
}
