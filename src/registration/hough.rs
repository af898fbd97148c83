//! Sparse 6-D Hough voting (DHVR): seeded random triplets of correspondences, the tuple
//! test, a closed-form transform per triplet, one vote into a bounded sparse table keyed by
//! `floor(r / b_r), floor(t / b_t)`, optional Gaussian smoothing, peak and second peak.
//! Triplets are drawn uniformly ([`Sampler::Uniform`], the tuple test rejects most) or as
//! triangles of the correspondences' compatibility graph ([`Sampler::Graph`],
//! [`crate::registration::compat`]), which all pass it.
//!
//! Bounded by construction:
//! - the table of each worker ([`FixedTable`]) holds at most `capacity.hough_bins` bins. A
//!   vote for a new bin when the table is full is dropped and counted (`dropped`): the
//!   votes already cast decide the peak, and a bin first seen that late is unlikely to be
//!   it. The table never grows. Worker tables are merged into worker 0's table with the
//!   same rule, in insertion order (the table's iteration order), so the merged table and
//!   the candidate list do not depend on the hash.
//! - the key packs three 11-bit rotation fields and three 10-bit translation fields into a
//!   u64 (`|r| / b_r < 1023`, `|t| / b_t < 511`; with the KITTI bins: all rotations and
//!   +-51 m, and relative to a prior the offset from the prediction). A vote outside that
//!   range is dropped and counted (`out_of_range`).
//!
//! Determinism: triplets are drawn in fixed chunks of [`CHUNK`] with one RNG per chunk seeded
//! from `(seed, chunk index)`, so the drawn triplets do not depend on the thread count or on
//! scheduling; workers own contiguous chunk ranges, and tables merge in worker order.
//!
//! With a prior `P` (source -> target prediction) a triplet's transform `T` is voted as
//! `D = P^-1 T` (the correction in the source frame), so the table only needs to cover the
//! region around the prediction. Without a prior the vote is `T` itself (global mode): a
//! rotation near pi may split its votes between `r` and `-r` (the same rotation); the peak
//! is found in either half.
//!
//! Smoothing (the paper's non-learned refinement): the score of a bin is the Gaussian-weighted
//! sum of the votes in its 3^6 neighbourhood. It is evaluated on the `smooth_candidates` bins
//! with the most raw votes (exact 729 lookups each), not on every bin: that keeps it to a few
//! milliseconds, and a smoothed maximum away from every well-voted bin cannot be a real peak.

use nalgebra::{Translation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

use crate::cloud::Point;
use crate::geometry::{Pose, from_rotvec, rotvec, triplet_transform};
use crate::registration::compat::CompatGraph;
use crate::table::FixedTable;

pub use crate::config::{RefineMode, Sampler};

/// Triplets per RNG chunk (the unit of work distribution).
pub const CHUNK: usize = 1024;
/// No peak (a key `pack` never produces: bit 63 stays 0).
const NO_KEY: u64 = u64::MAX;
const ROT_BITS: u32 = 11;
const TRANS_BITS: u32 = 10;
const SHIFTS: [u32; 6] = [0, 11, 22, 33, 43, 53];
const BITS: [u32; 6] = [
    ROT_BITS, ROT_BITS, ROT_BITS, TRANS_BITS, TRANS_BITS, TRANS_BITS,
];

/// Parameters of the voting, derived from the config (see `Config`'s `[hough]` section).
#[derive(Clone, Debug)]
pub struct HoughParams {
    /// Rotation bin width (rad on the axis-angle vector).
    pub rot_bin: f64,
    /// Translation bin width (m).
    pub trans_bin: f64,
    /// Tuple test: every edge length must agree between the clouds within this (m), 3 v.
    pub tuple_tol: f32,
    /// No edge may be shorter than this (m) in either cloud, 1.5 v.
    pub min_edge: f32,
    /// Triplets drawn per vote (at most the capacity given to [`Hough::new`]).
    pub triplets: usize,
    /// How the triplets are drawn.
    pub sampler: Sampler,
    pub seed: u64,
    /// How the bins are scored before the peak is taken.
    pub refine: RefineMode,
    /// The learned scorer's weights (read with [`RefineMode::Learned`]).
    pub learned: LearnedScorer,
    /// Standard deviation of the smoothing kernel (bins).
    pub smooth_sigma: f64,
    /// Bins (most raw votes first) on which the smoothed score is evaluated.
    pub smooth_candidates: usize,
    /// Triplets voting within this Chebyshev distance (bins) of the peak are its inliers.
    pub inlier_radius: i32,
    /// The second peak is the best bin farther than this (bins, Chebyshev) from the peak.
    pub second_peak_radius: i32,
}

/// Inputs per bin of the learned scorer: `ln(1 + S_ab)` for the votes `S_ab` of the 3^6
/// neighbours with `a` non-zero rotation offsets and `b` non-zero translation offsets
/// (a, b in 0..=3: a factorised, symmetric 3^6 kernel), then the bin centre's roll-pitch
/// `|r_x| + |r_y|` (rad) and `|t_z|` (m).
pub const LEARNED_FEATURES: usize = 18;

/// The learned bin scorer: `exp(w . x)` over the [`LEARNED_FEATURES`] inputs `x` of a bin
/// (positive, so the peak ratio keeps its meaning). Trained by `houghlo train-refine`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LearnedScorer {
    pub weights: [f64; LEARNED_FEATURES],
}

impl LearnedScorer {
    /// The scorer with the weight of the bin's own votes at 1 and every other at 0 (ranks
    /// like raw votes): where training starts.
    pub fn raw_votes() -> LearnedScorer {
        let mut weights = [0.0; LEARNED_FEATURES];
        weights[0] = 1.0;
        LearnedScorer { weights }
    }

    #[inline]
    pub fn logit(&self, x: &[f64; LEARNED_FEATURES]) -> f64 {
        self.weights.iter().zip(x).map(|(w, x)| w * x).sum()
    }
}

/// Outcome of one vote.
#[derive(Clone, Copy, Debug, Default)]
pub struct HoughSummary {
    /// Bin centre of the peak as an absolute transform (source -> target); `None` when no
    /// triplet passed the tuple test.
    pub peak: Option<Pose>,
    /// Raw votes in the peak bin.
    pub peak_votes: u32,
    /// (Smoothed) score of the peak, and of the best bin outside its neighbourhood.
    pub peak_score: f64,
    pub second_score: f64,
    /// Raw votes of the second peak bin.
    pub second_votes: u32,
    /// Triplets voting within `inlier_radius` of the peak.
    pub neighbourhood_votes: u32,
    /// Triplets drawn / passing the tuple test (= votes cast).
    pub tested: u32,
    pub passed: u32,
    /// Passing triplets skipped because the vote records were full (`max_votes`).
    pub unrecorded: u32,
    /// Votes dropped because a table was full (new bin), and votes outside the key range.
    pub dropped: u32,
    pub out_of_range: u32,
    /// Occupied bins after merging.
    pub bins: u32,
    /// With the graph sampler: neighbours stored in the compatibility graph (twice its
    /// edges), and compatible neighbours dropped because the graph's buffer was full.
    pub graph_edges: u32,
    pub graph_dropped: u32,
}

/// Where the ground truth falls in a vote's table ([`Hough::truth_bin`]).
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct TruthBin {
    /// Raw votes in the truth's bin, and its rank by raw votes (1 = the most voted bin; bins
    /// tied with it share its rank).
    pub votes: u32,
    pub rank: u32,
    /// Raw votes in the truth's 3^6 neighbourhood, and the raw-vote rank of its best bin
    /// (the truth's bin may split its votes with a neighbour).
    pub near_votes: u32,
    pub near_best_rank: u32,
    /// Chebyshev distance (bins) of the peak from the truth's bin (0: the peak is the truth).
    pub peak_distance: u32,
    /// The vote's score (its `refine` mode) at the truth's bin, its rank among the peak
    /// candidates' scores, and the peak's score.
    pub score: f64,
    pub score_rank: u32,
    pub peak_score: f64,
}

/// The 729 packed key offsets of the 3^6 neighbourhood and their squared lengths (bins).
fn neighbour_offsets() -> impl Iterator<Item = (i64, f64)> {
    (0..729usize).map(|code| {
        let mut c = code;
        let (mut off, mut r2) = (0i64, 0.0);
        for &shift in &SHIFTS {
            let d = (c % 3) as i64 - 1;
            c /= 3;
            off += d << shift;
            r2 += (d * d) as f64;
        }
        (off, r2)
    })
}

/// Packs 6 bin indices; `None` when a field is out of range. Field values are kept in
/// `[1, 2^bits - 2]` so a +-1 neighbour never leaves its field, which lets neighbours be
/// formed by adding a signed packed offset.
#[inline]
fn pack(idx: [i64; 6]) -> Option<u64> {
    let mut key = 0u64;
    for d in 0..6 {
        let half = 1i64 << (BITS[d] - 1);
        let v = idx[d] + half;
        if v < 1 || v > (1i64 << BITS[d]) - 2 {
            return None;
        }
        key |= (v as u64) << SHIFTS[d];
    }
    Some(key)
}

#[inline]
fn unpack(key: u64) -> [i32; 6] {
    let mut out = [0; 6];
    for d in 0..6 {
        let half = 1i64 << (BITS[d] - 1);
        let v = (key >> SHIFTS[d]) & ((1u64 << BITS[d]) - 1);
        out[d] = (v as i64 - half) as i32;
    }
    out
}

#[inline]
fn chebyshev(a: &[i32; 6], b: &[i32; 6]) -> i32 {
    (0..6).map(|d| (a[d] - b[d]).abs()).max().unwrap_or(0)
}

/// The shell `4 a + b` of neighbour `code` (base-3 digits, rotation first): `a` non-zero
/// rotation offsets, `b` non-zero translation offsets.
#[inline]
fn shell(code: usize) -> usize {
    let (mut c, mut a, mut b) = (code, 0, 0);
    for d in 0..6 {
        if c % 3 != 1 {
            if d < 3 {
                a += 1;
            } else {
                b += 1;
            }
        }
        c /= 3;
    }
    4 * a + b
}

/// Higher score first, ties by the smaller key: the peak does not depend on the order of
/// the candidates.
#[inline]
fn better(s: f64, k: u64, b: &(f64, u64, u32)) -> bool {
    s > b.0 || (s == b.0 && k < b.1)
}

/// One worker's state: its table and counters.
struct Worker {
    /// Packed 6-D key -> votes.
    table: FixedTable,
    /// (key, correspondence indices) of every vote cast, in draw order; capacity fixed.
    rec: Vec<(u64, [u32; 3])>,
    dropped: u32,
    out_of_range: u32,
    passed: u32,
    /// Passing triplets not voted because `rec` was full.
    unrecorded: u32,
}

impl Worker {
    fn reset(&mut self) {
        self.table.clear();
        self.rec.clear();
        self.dropped = 0;
        self.out_of_range = 0;
        self.passed = 0;
        self.unrecorded = 0;
    }

    /// Counts one passing triplet's vote into bin `key` (`None`: out of the key range) and
    /// records it; a new bin that does not fit is dropped.
    #[inline]
    fn cast(&mut self, key: Option<u64>, tri: [u32; 3]) {
        match key {
            None => self.out_of_range += 1,
            Some(k) => {
                if self.table.add(k, 1).is_ok() {
                    self.rec.push((k, tri));
                } else {
                    self.dropped += 1;
                }
            }
        }
    }

    /// Adds `other`'s bins (a bin that does not fit counts as dropped votes) and counters.
    fn absorb(&mut self, other: &Worker) {
        for (k, c) in other.table.entries() {
            if self.table.add(k, c).is_err() {
                self.dropped += c;
            }
        }
        self.dropped += other.dropped;
        self.out_of_range += other.out_of_range;
        self.passed += other.passed;
        self.unrecorded += other.unrecorded;
    }
}

/// Inputs shared by the workers of one vote.
struct VoteInput<'a> {
    src: &'a [Point],
    tgt: &'a [Point],
    pairs: &'a [(u32, u32)],
    prior_inv: Option<Pose>,
    p: &'a HoughParams,
    /// The compatibility graph of `pairs` (the graph sampler only).
    graph: &'a CompatGraph,
}

/// The voting workspace: worker tables, per-triplet records, smoothing scratch. Sized once.
pub struct Hough {
    workers: Vec<Worker>,
    /// (raw votes, key) of the bins considered for the peak.
    cand: Vec<(u32, u64)>,
    /// (Smoothed) score of each candidate.
    scores: Vec<f64>,
    /// Smoothing kernel: packed key offset and weight for the 3^6 neighbourhood.
    kernel: Vec<(i64, f64)>,
    /// The [`shell`] of each kernel offset (the learned scorer's factorised kernel).
    shells: Vec<u8>,
    kernel_sigma: f64,
    /// The bin whose triplets [`Hough::for_each_peak_triplet`] visits: the peak, or the
    /// distinct peak last selected.
    peak_key: u64,
    /// Distinct peaks of the last vote, best first, as (score, key, raw votes): each
    /// farther than `second_peak_radius` from every better one. Capacity fixed by
    /// [`Hough::with_peaks`].
    peaks: Vec<(f64, u64, u32)>,
    prior: Option<Pose>,
    /// The graph sampler's compatibility graph (no capacity unless [`Hough::with_graph`]).
    graph: CompatGraph,
}

impl Hough {
    /// A workspace for `threads` workers with `max_bins` bins each and up to `max_votes`
    /// votes (triplets passing the tuple test) per vote, split evenly over the workers: a
    /// worker whose share is full skips its further passing triplets (counted in
    /// `unrecorded`). Triplets *drawn* cost time, not memory.
    pub fn new(threads: usize, max_bins: usize, max_votes: usize, max_candidates: usize) -> Hough {
        let threads = threads.max(1);
        Hough {
            workers: (0..threads)
                .map(|_| Worker {
                    table: FixedTable::new(max_bins),
                    rec: Vec::with_capacity(max_votes.div_ceil(threads)),
                    dropped: 0,
                    out_of_range: 0,
                    passed: 0,
                    unrecorded: 0,
                })
                .collect(),
            cand: Vec::with_capacity(max_bins),
            scores: Vec::with_capacity(max_candidates.min(max_bins)),
            kernel: Vec::with_capacity(729),
            shells: (0..729).map(|c| shell(c) as u8).collect(),
            kernel_sigma: f64::NAN,
            peak_key: NO_KEY,
            peaks: Vec::with_capacity(1),
            prior: None,
            graph: CompatGraph::new(0, 0),
        }
    }

    /// Gives the graph sampler a compatibility graph of at most `max_nodes`
    /// correspondences and `max_edges` stored neighbours ([`CompatGraph::new`]). Without
    /// it the graph holds nothing and a graph-sampled vote casts no vote.
    pub fn with_graph(mut self, max_nodes: usize, max_edges: usize) -> Hough {
        self.graph = CompatGraph::new(max_nodes, max_edges);
        self
    }

    /// Keeps up to `k` distinct peaks per vote ([`Hough::distinct_peaks`]); 1 without it.
    pub fn with_peaks(mut self, k: usize) -> Hough {
        self.peaks = Vec::with_capacity(k.max(1));
        self
    }

    fn build_kernel(&mut self, sigma: f64) {
        if self.kernel_sigma == sigma {
            return;
        }
        self.kernel.clear();
        for (off, r2) in neighbour_offsets() {
            self.kernel.push((off, (-r2 / (2.0 * sigma * sigma)).exp()));
        }
        self.kernel_sigma = sigma;
    }

    /// Votes with the triplets of `pairs` (indices into `src` / `tgt`), optionally relative
    /// to `prior` (source -> target). Uses the current rayon pool (one task per worker).
    pub fn vote(
        &mut self,
        src: &[Point],
        tgt: &[Point],
        pairs: &[(u32, u32)],
        prior: Option<&Pose>,
        p: &HoughParams,
    ) -> HoughSummary {
        self.reset(prior);
        let n_tri = if pairs.len() < 3 { 0 } else { p.triplets };
        let mut summary = HoughSummary {
            tested: n_tri as u32,
            ..Default::default()
        };
        if n_tri == 0 {
            return summary;
        }
        if p.sampler == Sampler::Graph {
            self.graph.build(src, tgt, pairs, p.tuple_tol, p.min_edge);
            summary.graph_edges = self.graph.edges().min(u32::MAX as usize) as u32;
            summary.graph_dropped = self.graph.dropped().min(u32::MAX as u64) as u32;
            if self.graph.edges() == 0 {
                return summary;
            }
        }
        let input = VoteInput {
            src,
            tgt,
            // The graph covers its first `nodes()` correspondences only.
            pairs: match p.sampler {
                Sampler::Uniform => pairs,
                Sampler::Graph => &pairs[..self.graph.nodes()],
            },
            prior_inv: prior.map(|x| x.inverse()),
            p,
            graph: &self.graph,
        };
        run_chunks(&mut self.workers, n_tri, &input);
        self.merge_workers(&mut summary);
        if self.workers[0].table.is_empty() {
            return summary;
        }
        self.find_peak(p, &mut summary);
        summary
    }

    /// Forgets the last vote's peak and empties every worker.
    fn reset(&mut self, prior: Option<&Pose>) {
        self.peak_key = NO_KEY;
        self.peaks.clear();
        self.prior = prior.copied();
        for w in &mut self.workers {
            w.reset();
        }
    }

    /// Merges every worker into worker 0 in worker order (deterministic: a bin dropped
    /// from a full table is always the same one) and copies the counters to `summary`.
    fn merge_workers(&mut self, summary: &mut HoughSummary) {
        let (first, rest) = self.workers.split_at_mut(1);
        let base = &mut first[0];
        for w in rest.iter() {
            base.absorb(w);
        }
        summary.unrecorded = base.unrecorded;
        summary.dropped = base.dropped;
        summary.out_of_range = base.out_of_range;
        summary.passed = base.passed;
        summary.bins = base.table.len() as u32;
    }

    fn find_peak(&mut self, p: &HoughParams, summary: &mut HoughSummary) {
        if p.refine != RefineMode::None {
            self.build_kernel(p.smooth_sigma);
        }
        self.select_candidates(p);
        let best = self.score_candidates(p);
        let second = self.best_apart(p, &[best]);
        self.fill_peaks(p, best, second);
        self.peak_key = best.1;
        summary.peak_score = best.0;
        summary.peak_votes = best.2;
        summary.second_score = second.0;
        summary.second_votes = second.2;
        summary.peak = Some(self.bin_centre(best.1, p));
        summary.neighbourhood_votes = self.peak_triplets(p.inlier_radius);
    }

    /// Keeps in `cand` the `smooth_candidates` bins with the most raw votes (ties by key,
    /// so the set does not depend on the table's layout).
    fn select_candidates(&mut self, p: &HoughParams) {
        let table = &self.workers[0].table;
        self.cand.clear();
        self.cand.extend(table.entries().map(|(k, c)| (c, k)));
        let order = |a: &(u32, u64), b: &(u32, u64)| b.0.cmp(&a.0).then(a.1.cmp(&b.1));
        let k = p
            .smooth_candidates
            .min(self.scores.capacity())
            .clamp(1, self.cand.len());
        if self.cand.len() > k {
            self.cand.select_nth_unstable_by(k - 1, order);
            self.cand.truncate(k);
        }
    }

    /// Scores every candidate into `scores` (split over the workers' threads: each score
    /// reads the merged table only, so the split does not change a score) and returns the
    /// best as (score, key, raw votes).
    fn score_candidates(&mut self, p: &HoughParams) -> (f64, u64, u32) {
        // Taken out while the table is read, then put back: its capacity stays (an empty
        // `Vec` in its place allocates nothing), and `cand` is truncated to at most it.
        let mut scores = std::mem::take(&mut self.scores);
        scores.clear();
        scores.resize(self.cand.len(), 0.0);
        self.scoring(p)
            .run(&self.cand, &mut scores, self.workers.len());
        self.scores = scores;
        let mut best = (f64::MIN, NO_KEY, 0u32);
        for (&(raw, key), &s) in self.cand.iter().zip(&self.scores) {
            if better(s, key, &best) {
                best = (s, key, raw);
            }
        }
        best
    }

    /// What scoring a bin of the last vote made with `p` reads.
    fn scoring<'a>(&'a self, p: &'a HoughParams) -> Scoring<'a> {
        Scoring {
            table: &self.workers[0].table,
            kernel: &self.kernel,
            shells: &self.shells,
            p,
        }
    }

    /// The distinct peaks, best first, up to the capacity: the peak, the second peak, then
    /// each the best candidate farther than `second_peak_radius` from every peak before
    /// it. A vote around a prior keeps its peak only: nothing verifies the others.
    fn fill_peaks(&mut self, p: &HoughParams, best: (f64, u64, u32), second: (f64, u64, u32)) {
        self.peaks.push(best);
        let mut next = second;
        while self.prior.is_none() && self.peaks.len() < self.peaks.capacity() && next.1 != NO_KEY {
            self.peaks.push(next);
            next = self.best_apart(p, &self.peaks);
        }
    }

    /// The distinct peaks of the last vote (best first) as (score, raw votes); at most the
    /// capacity of [`Hough::with_peaks`], the peak alone around a prior, empty without a
    /// peak.
    pub fn distinct_peaks(&self) -> impl ExactSizeIterator<Item = (f64, u32)> + '_ {
        self.peaks.iter().map(|&(s, _, raw)| (s, raw))
    }

    /// Makes distinct peak `i` the one [`Hough::for_each_peak_triplet`] and
    /// [`Hough::peak_triplets`] read and returns its bin centre (source -> target); `None`
    /// when there is no such peak.
    pub fn select_peak(&mut self, i: usize, p: &HoughParams) -> Option<Pose> {
        let key = self.peaks.get(i)?.1;
        self.peak_key = key;
        Some(self.bin_centre(key, p))
    }

    /// Triplets of the last vote voting within `radius` bins (Chebyshev) of the peak (or
    /// of the distinct peak selected).
    pub fn peak_triplets(&self, radius: i32) -> u32 {
        let mut near = 0u32;
        self.for_each_peak_triplet(radius, |_| near += 1);
        near
    }

    /// The best candidate farther than `second_peak_radius` from every bin of `chosen`, as
    /// (score, key, raw votes); zero score and no key when there is none.
    fn best_apart(&self, p: &HoughParams, chosen: &[(f64, u64, u32)]) -> (f64, u64, u32) {
        let mut best = (0.0f64, NO_KEY, 0u32);
        for (&(raw, key), &s) in self.cand.iter().zip(&self.scores) {
            let idx = unpack(key);
            let apart = |q: &(f64, u64, u32)| chebyshev(&unpack(q.1), &idx) > p.second_peak_radius;
            if better(s, key, &best) && chosen.iter().all(apart) {
                best = (s, key, raw);
            }
        }
        best
    }

    fn bin_centre(&self, key: u64, p: &HoughParams) -> Pose {
        let i = unpack(key);
        let r = Vector3::new(i[0] as f64 + 0.5, i[1] as f64 + 0.5, i[2] as f64 + 0.5) * p.rot_bin;
        let t = Vector3::new(i[3] as f64 + 0.5, i[4] as f64 + 0.5, i[5] as f64 + 0.5) * p.trans_bin;
        let d = Pose::from_parts(Translation3::from(t), from_rotvec(&r));
        match &self.prior {
            Some(prior) => prior * d,
            None => d,
        }
    }

    /// Where the transform `truth` (source -> target) falls in the last vote's table, voted
    /// with `p` (the params of that vote): a diagnostic of whether the votes held the truth
    /// and how far the peak stood from it. `None` before a vote with a peak, or when the
    /// truth's bin is outside the key range.
    pub fn truth_bin(&self, truth: &Pose, p: &HoughParams) -> Option<TruthBin> {
        if self.peak_key == NO_KEY {
            return None;
        }
        let d = match &self.prior {
            Some(prior) => prior.inverse() * truth,
            None => *truth,
        };
        let key = pack(bin_of(&d, p))?;
        let table = &self.workers[0].table;
        let votes = table.get(key).unwrap_or(0);
        let (mut near_votes, mut near_best) = (0u32, 0u32);
        for (off, _) in neighbour_offsets() {
            if let Some(c) = table.get((key as i64 + off) as u64) {
                near_votes += c;
                near_best = near_best.max(c);
            }
        }
        let truth_score = self.scoring(p).score(key, votes);
        let more = |v: u32| table.entries().filter(|&(_, c)| c > v).count() as u32;
        let peak_score = self.scores.iter().copied().fold(f64::MIN, f64::max);
        Some(TruthBin {
            votes,
            rank: more(votes) + 1,
            near_votes,
            near_best_rank: more(near_best) + 1,
            peak_distance: chebyshev(&unpack(self.peak_key), &unpack(key)) as u32,
            score: truth_score,
            score_rank: self.scores.iter().filter(|&&s| s > truth_score).count() as u32 + 1,
            peak_score,
        })
    }

    /// The learned scorer's inputs of every peak candidate of the last vote (made with
    /// `p`), each labelled whether it lies within 1 bin (Chebyshev) of `truth`'s bin:
    /// training samples of `houghlo train-refine`. Appends to `out`; returns how many.
    pub fn samples(
        &mut self,
        truth: &Pose,
        p: &HoughParams,
        out: &mut Vec<([f64; LEARNED_FEATURES], bool)>,
    ) -> usize {
        if self.peak_key == NO_KEY {
            return 0;
        }
        self.build_kernel(p.smooth_sigma);
        let d = match &self.prior {
            Some(prior) => prior.inverse() * truth,
            None => *truth,
        };
        let t = bin_of(&d, p).map(|v| v as i32);
        let scoring = self.scoring(p);
        for &(_, key) in &self.cand {
            out.push((scoring.features(key), chebyshev(&unpack(key), &t) <= 1));
        }
        self.cand.len()
    }

    /// Calls `f(triplet correspondences)` for every triplet of the last vote whose bin lies
    /// within `radius` bins (Chebyshev) of the peak.
    pub fn for_each_peak_triplet(&self, radius: i32, mut f: impl FnMut(&[u32; 3])) {
        if self.peak_key == NO_KEY {
            return;
        }
        let peak = unpack(self.peak_key);
        for w in &self.workers {
            for (k, tri) in &w.rec {
                if chebyshev(&unpack(*k), &peak) <= radius {
                    f(tri);
                }
            }
        }
    }
}

/// What scoring a bin reads: the merged table, the kernel (729 offsets in
/// [`neighbour_offsets`] order and their Gaussian weights), their [`shell`]s and the params.
struct Scoring<'a> {
    table: &'a FixedTable,
    kernel: &'a [(i64, f64)],
    shells: &'a [u8],
    p: &'a HoughParams,
}

/// A part of fewer than twice this many candidates is scored on one thread: waking a
/// second thread for it would cost about what the split saves.
const MIN_SCORING_PART: usize = 64;

impl Scoring<'_> {
    /// Score of bin `key` with `raw` votes: its raw votes, or with smoothing the
    /// kernel-weighted votes of its 3^6 neighbourhood (exact lookups), or the learned score.
    #[inline]
    fn score(&self, key: u64, raw: u32) -> f64 {
        match self.p.refine {
            RefineMode::None => return raw as f64,
            RefineMode::Learned => {
                let x = self.features(key);
                return self.p.learned.logit(&x).min(700.0).exp();
            }
            RefineMode::Gaussian => {}
        }
        let mut s = 0.0;
        for &(off, w) in self.kernel {
            let nk = (key as i64 + off) as u64;
            if let Some(c) = self.table.get(nk) {
                s += w * c as f64;
            }
        }
        s
    }

    /// The learned scorer's inputs of bin `key` ([`LEARNED_FEATURES`]; the kernel's weights
    /// are not read).
    #[inline]
    fn features(&self, key: u64) -> [f64; LEARNED_FEATURES] {
        let mut s = [0.0f64; 16];
        for (&(off, _), &sh) in self.kernel.iter().zip(self.shells) {
            if let Some(c) = self.table.get((key as i64 + off) as u64) {
                s[sh as usize] += c as f64;
            }
        }
        let mut x = [0.0; LEARNED_FEATURES];
        for (xi, si) in x.iter_mut().zip(&s) {
            *xi = si.ln_1p();
        }
        let i = unpack(key);
        let centre = |v: i32, bin: f64| ((v as f64 + 0.5) * bin).abs();
        x[16] = centre(i[0], self.p.rot_bin) + centre(i[1], self.p.rot_bin);
        x[17] = centre(i[5], self.p.trans_bin);
        x
    }

    /// Scores `cand` into `out` (same length) in `parts` contiguous parts, halved with
    /// `rayon::join` (no heap allocation).
    fn run(&self, cand: &[(u32, u64)], out: &mut [f64], parts: usize) {
        if parts <= 1 || cand.len() < 2 * MIN_SCORING_PART {
            for (&(raw, key), o) in cand.iter().zip(out.iter_mut()) {
                *o = self.score(key, raw);
            }
            return;
        }
        let half = parts / 2;
        let mid = cand.len() * half / parts;
        let (ca, cb) = cand.split_at(mid);
        let (oa, ob) = out.split_at_mut(mid);
        rayon::join(|| self.run(ca, oa, half), || self.run(cb, ob, parts - half));
    }
}

/// Gives each worker a contiguous range of whole chunks and votes them.
fn run_chunks(workers: &mut [Worker], n_tri: usize, input: &VoteInput) {
    let chunks = n_tri.div_ceil(CHUNK);
    let nw = workers.len();
    let bounds = |w: usize| ((w * chunks / nw) * CHUNK).min(n_tri);
    run_workers(workers, 0, &bounds, input);
}

/// Splits workers and their triplet ranges in halves and runs them with `rayon::join`
/// (no heap allocation, unlike `scope`/`spawn`).
fn run_workers(
    workers: &mut [Worker],
    first_worker: usize,
    bounds: &(dyn Fn(usize) -> usize + Sync),
    input: &VoteInput,
) {
    if workers.len() == 1 {
        let (start, end) = (bounds(first_worker), bounds(first_worker + 1));
        vote_range(&mut workers[0], start, end, input);
        return;
    }
    let mid = workers.len() / 2;
    let (wa, wb) = workers.split_at_mut(mid);
    rayon::join(
        || run_workers(wa, first_worker, bounds, input),
        || run_workers(wb, first_worker + mid, bounds, input),
    );
}

#[inline]
fn below(rng: &mut Pcg64Mcg, n: usize) -> usize {
    // Lemire's multiply-shift: unbiased enough for n << 2^64.
    ((rng.next_u64() as u128 * n as u128) >> 64) as usize
}

fn chunk_rng(seed: u64, chunk: usize) -> Pcg64Mcg {
    let mut z = seed ^ (chunk as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    Pcg64Mcg::seed_from_u64(z ^ (z >> 31))
}

/// Draws, tests and votes the triplets `start .. end` (global indices).
fn vote_range(w: &mut Worker, start: usize, end: usize, inp: &VoteInput) {
    let mut rng = chunk_rng(inp.p.seed, start / CHUNK);
    for g in start..end {
        if g % CHUNK == 0 && g > start {
            rng = chunk_rng(inp.p.seed, g / CHUNK);
        }
        let drawn = match inp.p.sampler {
            Sampler::Uniform => draw_triplet(&mut rng, inp),
            Sampler::Graph => draw_graph_triplet(&mut rng, inp),
        };
        let Some((tri, ps, qs)) = drawn else {
            continue;
        };
        if w.rec.len() == w.rec.capacity() {
            w.unrecorded += 1;
            continue;
        }
        let idx = bin_index(&triplet_transform(&ps, &qs), inp);
        w.passed += 1;
        w.cast(pack(idx), tri);
    }
}

/// Draws one triplet of correspondences and applies the tuple test; `Some((indices,
/// source points, target points))` when it passes. With replacement across triplets,
/// distinct within one (rejecting repeats). The first edge is tested before the third
/// correspondence is drawn: most triplets fail there, and a rejected triplet's third member
/// would not have changed that (the same test, fewer draws and loads).
#[inline]
fn draw_triplet(rng: &mut Pcg64Mcg, inp: &VoteInput) -> Option<([u32; 3], [Point; 3], [Point; 3])> {
    let n = inp.pairs.len();
    let (tol, min_edge) = (inp.p.tuple_tol, inp.p.min_edge);
    let a = below(rng, n);
    let mut b = below(rng, n);
    while b == a {
        b = below(rng, n);
    }
    let (pa, qa) = inp.pairs[a];
    let (pb, qb) = inp.pairs[b];
    let (sa, sb) = (inp.src[pa as usize], inp.src[pb as usize]);
    let (ta, tb) = (inp.tgt[qa as usize], inp.tgt[qb as usize]);
    if !edge_ok(&sa, &sb, &ta, &tb, tol, min_edge) {
        return None;
    }
    let mut c = below(rng, n);
    while c == a || c == b {
        c = below(rng, n);
    }
    let (pc, qc) = inp.pairs[c];
    let ps = [sa, sb, inp.src[pc as usize]];
    let qs = [ta, tb, inp.tgt[qc as usize]];
    if !edge_ok(&ps[1], &ps[2], &qs[1], &qs[2], tol, min_edge)
        || !edge_ok(&ps[0], &ps[2], &qs[0], &qs[2], tol, min_edge)
    {
        return None;
    }
    Some(([a as u32, b as u32, c as u32], ps, qs))
}

/// Draws one triangle of the compatibility graph: a stored edge `(a, b)` uniformly, a
/// neighbour `c` of `a` uniformly, kept when `c` differs from `b` and the edge `(b, c)`
/// passes the tuple test (the edges `(a, b)` and `(a, c)` passed it when the graph was
/// built). Same return as [`draw_triplet`].
#[inline]
fn draw_graph_triplet(
    rng: &mut Pcg64Mcg,
    inp: &VoteInput,
) -> Option<([u32; 3], [Point; 3], [Point; 3])> {
    let g = inp.graph;
    let (a, b) = g.edge(below(rng, g.edges()));
    let row = g.row(a);
    if row.len() < 2 {
        return None;
    }
    let c = row[below(rng, row.len())];
    if c == b {
        return None;
    }
    let pt = |i: u32| {
        let (s, t) = inp.pairs[i as usize];
        (inp.src[s as usize], inp.tgt[t as usize])
    };
    let ((sa, ta), (sb, tb), (sc, tc)) = (pt(a as u32), pt(b), pt(c));
    if !edge_ok(&sb, &sc, &tb, &tc, inp.p.tuple_tol, inp.p.min_edge) {
        return None;
    }
    Some(([a as u32, b, c], [sa, sb, sc], [ta, tb, tc]))
}

/// The 6-D bin of a triplet's transform `t`: relative to the prior when there is one.
#[inline]
fn bin_index(t: &Pose, inp: &VoteInput) -> [i64; 6] {
    let d = match &inp.prior_inv {
        Some(pi) => pi * t,
        None => *t,
    };
    bin_of(&d, inp.p)
}

/// The 6-D bin of the vote `d` (already relative to the prior).
#[inline]
fn bin_of(d: &Pose, p: &HoughParams) -> [i64; 6] {
    let r = rotvec(&d.rotation);
    let tv = d.translation.vector;
    [
        (r.x / p.rot_bin).floor() as i64,
        (r.y / p.rot_bin).floor() as i64,
        (r.z / p.rot_bin).floor() as i64,
        (tv.x / p.trans_bin).floor() as i64,
        (tv.y / p.trans_bin).floor() as i64,
        (tv.z / p.trans_bin).floor() as i64,
    ]
}

/// One edge of the paper's tuple test plus the degenerate-triangle rule: the lengths agree
/// within `tol` and neither is shorter than `min_edge`. A triplet passes when all three of
/// its edges do.
#[inline]
fn edge_ok(p1: &Point, p2: &Point, q1: &Point, q2: &Point, tol: f32, min_edge: f32) -> bool {
    let dp = (p1 - p2).norm();
    let dq = (q1 - q2).norm();
    dp >= min_edge && dq >= min_edge && (dp - dq).abs() < tol
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Points in a 60 m box; `inliers` of the `n` correspondences map by `truth` (noise
    /// 1 cm), the rest pair random points.
    fn correspondences(
        n: usize,
        inliers: usize,
        truth: &Pose,
        seed: u64,
    ) -> (Vec<Point>, Vec<Point>, Vec<(u32, u32)>) {
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        let mut uni = move || (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        let mut box_point =
            || nalgebra::Point3::new(uni() * 60.0 - 30.0, uni() * 60.0 - 30.0, uni() * 6.0 - 2.0);
        let src: Vec<Point> = (0..n).map(|_| box_point().cast()).collect();
        let tgt: Vec<Point> = (0..n)
            .map(|i| match i < inliers {
                true => (truth * src[i].cast::<f64>() + Vector3::repeat(0.01)).cast(),
                false => box_point().cast(),
            })
            .collect();
        ((src), tgt, (0..n as u32).map(|i| (i, i)).collect())
    }

    fn global_params(sampler: Sampler, triplets: usize) -> HoughParams {
        HoughParams {
            rot_bin: 0.05,
            trans_bin: 0.5,
            tuple_tol: 0.9,
            min_edge: 0.45,
            triplets,
            sampler,
            seed: 3,
            refine: RefineMode::Gaussian,
            learned: LearnedScorer::raw_votes(),
            smooth_sigma: 1.0,
            smooth_candidates: 1024,
            inlier_radius: 2,
            second_peak_radius: 5,
        }
    }

    fn in_pool<R: Send>(threads: usize, f: impl FnOnce() -> R + Send) -> R {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(f)
    }

    #[test]
    fn graph_triplets_pass_the_tuple_test_and_their_scores_ignore_the_thread_count() {
        let truth = Pose::from_parts(
            Translation3::new(4.0, -2.0, 0.1),
            from_rotvec(&Vector3::new(0.0, 0.02, 0.5)),
        );
        let (src, tgt, pairs) = correspondences(1500, 60, &truth, 5);
        let p = global_params(Sampler::Graph, 30_000);
        let run = |threads: usize| {
            let mut h = Hough::new(threads, 1 << 16, 40_000, 1024).with_graph(1500, 1 << 20);
            let s = in_pool(threads, || h.vote(&src, &tgt, &pairs, None, &p));
            let rec: Vec<(u64, [u32; 3])> = h
                .workers
                .iter()
                .flat_map(|w| w.rec.iter().copied())
                .collect();
            (s, rec, h.cand.clone(), h.scores.clone())
        };
        let (s1, rec1, cand1, scores1) = run(1);
        // Enough candidates that 2 and 3 threads split their scoring.
        assert!(cand1.len() >= 3 * 2 * MIN_SCORING_PART, "{}", cand1.len());
        assert!(s1.graph_edges > 0 && s1.graph_dropped == 0, "{s1:?}");
        assert_eq!((s1.unrecorded, s1.dropped), (0, 0), "{s1:?}");
        assert_eq!(rec1.len(), s1.passed as usize);
        for (_, tri) in &rec1 {
            let [a, b, c] = tri.map(|i| pairs[i as usize]);
            let (s, t) = (|i: u32| src[i as usize], |i: u32| tgt[i as usize]);
            for (x, y) in [(a, b), (b, c), (a, c)] {
                assert!(
                    edge_ok(&s(x.0), &s(y.0), &t(x.1), &t(y.1), p.tuple_tol, p.min_edge),
                    "{tri:?}"
                );
            }
            assert!(
                tri[0] != tri[1] && tri[1] != tri[2] && tri[0] != tri[2],
                "{tri:?}"
            );
        }
        // The same triplets in the same order, the same candidates and scores (scored in
        // parts, one a thread), the same peak, at any thread count.
        for threads in [2, 3] {
            let (s, rec, cand, scores) = run(threads);
            assert_eq!(rec, rec1, "{threads} threads");
            assert_eq!(
                (cand, scores),
                (cand1.clone(), scores1.clone()),
                "{threads} threads"
            );
            assert_eq!(s.peak_votes, s1.peak_votes);
            assert_eq!(
                s.peak.map(|x| x.to_homogeneous()),
                s1.peak.map(|x| x.to_homogeneous())
            );
        }
    }

    /// Two consistent groups of correspondences (two transforms 20 m apart): the distinct
    /// peaks are the two, the larger group first, farther apart than the second-peak
    /// radius; selecting one moves the peak triplets to it. Without `with_peaks`, one.
    #[test]
    fn distinct_peaks_are_the_separate_transforms_best_first() {
        let a = Pose::from_parts(
            Translation3::new(4.0, -2.0, 0.1),
            from_rotvec(&Vector3::z()),
        );
        let b = Pose::from_parts(
            Translation3::new(24.0, 1.0, 0.0),
            from_rotvec(&Vector3::zeros()),
        );
        let (src, mut tgt, pairs) = correspondences(600, 80, &a, 9);
        for i in 80..130 {
            tgt[i] = (b * src[i].cast::<f64>()).cast();
        }
        let p = global_params(Sampler::Uniform, 200_000);
        let mut h = Hough::new(2, 1 << 16, 40_000, 1024).with_peaks(3);
        let s = in_pool(2, || h.vote(&src, &tgt, &pairs, None, &p));
        let peaks: Vec<(f64, u32)> = h.distinct_peaks().collect();
        assert!(peaks.len() >= 2, "{peaks:?}");
        assert!(peaks.windows(2).all(|w| w[0].0 >= w[1].0), "{peaks:?}");
        assert_eq!(peaks[0].0, s.peak_score);
        let keys: Vec<[i32; 6]> = h.peaks.iter().map(|q| unpack(q.1)).collect();
        assert!(
            chebyshev(&keys[0], &keys[1]) > p.second_peak_radius,
            "{keys:?}"
        );
        let err = |x: &Pose, t: &Pose| (x.inverse() * t).translation.vector.norm();
        let (c0, near0) = (
            h.select_peak(0, &p).unwrap(),
            h.peak_triplets(p.inlier_radius),
        );
        let (c1, near1) = (
            h.select_peak(1, &p).unwrap(),
            h.peak_triplets(p.inlier_radius),
        );
        assert!(err(&c0, &a) < 1.0 && err(&c1, &b) < 1.0, "{c0:?} {c1:?}");
        assert!(near0 > near1 && near1 > 0, "{near0} {near1}");
        assert_eq!(near0, s.neighbourhood_votes);
        assert!(h.select_peak(3, &p).is_none());
        let mut one = Hough::new(2, 1 << 16, 40_000, 1024);
        in_pool(2, || one.vote(&src, &tgt, &pairs, None, &p));
        assert_eq!(one.distinct_peaks().len(), 1);
    }

    #[test]
    fn graph_sampler_finds_a_transform_at_2_percent_inliers_where_uniform_votes_little() {
        let truth = Pose::from_parts(
            Translation3::new(-6.0, 3.0, 0.2),
            from_rotvec(&Vector3::new(0.01, 0.0, -0.8)),
        );
        let (src, tgt, pairs) = correspondences(3000, 60, &truth, 9);
        let budget = 100_000;
        let vote = |sampler: Sampler| {
            let p = global_params(sampler, budget);
            let mut h = Hough::new(2, 1 << 16, budget, 1024).with_graph(3000, 1 << 22);
            let s = in_pool(2, || h.vote(&src, &tgt, &pairs, None, &p));
            (s, h.truth_bin(&truth, &p))
        };
        let (gs, gt) = vote(Sampler::Graph);
        let (us, ut) = vote(Sampler::Uniform);
        let (gt, near_uniform) = (gt.expect("graph: a peak"), ut.map_or(0, |t| t.near_votes));
        // Every graph draw that passes is a vote; the uniform draws mostly fail the test.
        assert!(gs.passed > us.passed, "graph {gs:?}\nuniform {us:?}");
        assert!(
            gt.near_votes > near_uniform,
            "graph {gt:?}, uniform {near_uniform}"
        );
        // The graph's peak is the truth's bin or its neighbour.
        assert!(gt.peak_distance <= 1, "{gt:?}");
    }

    #[test]
    fn pack_round_trip_and_neighbour_offsets() {
        let idx = [-5i64, 0, 1000, -510, 3, 509];
        let k = pack(idx).unwrap();
        assert_eq!(unpack(k), idx.map(|v| v as i32));
        assert!(pack([1023, 0, 0, 0, 0, 0]).is_none());
        assert!(pack([0, 0, 0, 0, 0, 511]).is_none());
        // Packed offsets give the neighbour's key.
        let mut h = Hough::new(1, 16, 16, 16);
        h.build_kernel(1.0);
        for &(off, _) in &h.kernel {
            let nk = (k as i64 + off) as u64;
            let a = unpack(nk);
            let b = unpack(k);
            assert!((0..6).all(|d| (a[d] - b[d]).abs() <= 1), "{a:?} vs {b:?}");
        }
    }
}
