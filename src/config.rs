//! Typed configuration, loaded from TOML (`configs/*.toml`).
//!
//! Each key is declared once, by the `section!` macro: its doc, its type, its default
//! (= `configs/kitti.toml`, a Velodyne HDL-64E outdoors with the paper's KITTI values) and
//! its valid range sit on one line, and the macro derives the struct, its `Default` and its
//! range checks from that line. A file only needs the keys it changes. Unknown keys and
//! out-of-range values are errors that name the file and the dotted key. Sections follow
//! the pipeline: `threads`, `[capacity]`, `[intrinsics]`, `[deskew]`, `[preprocess]`, `[features]`, `[matching]`,
//! `[hough]` (`[hough.global]`, `[hough.prior]`), `[refine]`, `[icp]` (`[icp.pair]`,
//! `[icp.map]`), `[odometry]` (`[odometry.map]`), `[ipc]`, `[input]`, `[loop]`.
//!
//! Every capacity of the pipeline lives in `[capacity]`: buffers are sized once from these
//! numbers when a workspace is built, and never grown afterwards.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result, one_line};

/// Which per-point times a sweep is deskewed with (`deskew.mode`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DeskewMode {
    /// No deskew: the sweep is already motion-compensated (KITTI odometry `.bin`).
    Off,
    /// Time from each point's azimuth and the sensor's spin (raw sweeps without per-point
    /// time, e.g. KITTI raw stored as `.bin`).
    Azimuth,
    /// The sweep's per-point times; a sweep without them is not deskewed.
    Timestamps,
    /// Per-point times when the sweep has them, else off.
    Auto,
}

impl DeskewMode {
    /// The mode's name as written in the config file (`off`, `azimuth`, `timestamps`, `auto`).
    pub fn as_str(self) -> &'static str {
        match self {
            DeskewMode::Off => "off",
            DeskewMode::Azimuth => "azimuth",
            DeskewMode::Timestamps => "timestamps",
            DeskewMode::Auto => "auto",
        }
    }
}

impl std::str::FromStr for DeskewMode {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "off" => Ok(DeskewMode::Off),
            "azimuth" => Ok(DeskewMode::Azimuth),
            "timestamps" => Ok(DeskewMode::Timestamps),
            "auto" => Ok(DeskewMode::Auto),
            _ => Err(format!(
                "unknown deskew mode {s:?} (off, azimuth, timestamps, auto)"
            )),
        }
    }
}

/// Spin direction of the sensor seen from above (`deskew.spin`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Spin {
    /// Azimuth decreasing over time (Velodyne HDL-64E, VLP-16, HDL-32E).
    Clockwise,
    /// Azimuth increasing over time.
    Counterclockwise,
}

/// How the bins of a vote are scored before the peak is taken (`hough.refine`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum RefineMode {
    /// Raw votes.
    None,
    /// Gaussian-weighted votes of the 3^6 neighbourhood (`smooth_sigma`).
    Gaussian,
    /// The learned scorer (`LearnedScorer`) on the global vote; a vote relative to a
    /// prior keeps the Gaussian smoothing.
    Learned,
}

/// How a vote draws its triplets (`hough.global.sampler`; the prior votes: uniform).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum Sampler {
    /// Three correspondences uniformly at random, kept when they pass the tuple test.
    Uniform,
    /// A triangle of the compatibility graph ([`crate::registration::compat`]): an edge uniformly among
    /// the graph's, then a neighbour of its first end uniformly, kept when its edge to the
    /// second end passes. Every triplet it votes passes the tuple test.
    Graph,
}

/// Declares a config section: a struct whose every field is one key, written once as
/// `name: Type = default => check,` under its doc comment. `check` is `range(lo, hi)`
/// (inclusive, finite), `section` (a nested section, checked under `parent.name`), or
/// absent (booleans, enums, free values). The macro derives serde (unknown keys rejected,
/// missing keys defaulted), `Default` and `check`, which reports the first violation by
/// its dotted key.
macro_rules! section {
    (
        $(#[$meta:meta])*
        pub struct $name:ident {
            $(
                $(#[$fmeta:meta])*
                $field:ident : $ty:ty = $default:expr $(=> $check:ident $(($($arg:expr),*))?)? ,
            )*
        }
    ) => {
        $(#[$meta])*
        #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
        #[serde(deny_unknown_fields, default)]
        pub struct $name {
            $( $(#[$fmeta])* pub $field: $ty, )*
        }

        impl Default for $name {
            fn default() -> Self {
                $name { $( $field: $default, )* }
            }
        }

        impl $name {
            /// Range checks of this section's keys (`path` is the section's dotted name).
            pub(crate) fn check(&self, v: &mut Validator, path: &str) -> Result<()> {
                $( $( check_key!(v, path, $field, self.$field, $check $(($($arg),*))?); )? )*
                Ok(())
            }
        }
    };
}

macro_rules! check_key {
    ($v:ident, $path:ident, $key:ident, $val:expr, range($lo:expr, $hi:expr)) => {
        $v.key_range($path, stringify!($key), $val, $lo as f64, $hi as f64)?
    };
    ($v:ident, $path:ident, $key:ident, $val:expr, section) => {
        $val.check($v, &join($path, stringify!($key)))?
    };
}

/// Numbers a range check accepts: compared as `f64`, shown as given (an integer exactly,
/// not rounded through `f64` as in `18446744073709552000` for `u64::MAX`).
pub trait Num: Copy {
    /// The value as `f64`, the type the bounds are compared in.
    fn as_f64(self) -> f64;
    /// The value as an error message shows it.
    fn show(self) -> String;
}
macro_rules! impl_int {
    ($($t:ty),*) => { $(impl Num for $t {
        fn as_f64(self) -> f64 { self as f64 }
        fn show(self) -> String { self.to_string() }
    })* };
}
impl_int!(usize, u32, u64, i32, i64);
impl Num for f64 {
    fn as_f64(self) -> f64 {
        self
    }
    /// Very large or very small magnitudes in exponent form (`1e300`, not 301 digits).
    fn show(self) -> String {
        let a = self.abs();
        if a.is_finite() && a != 0.0 && !(1e-6..1e15).contains(&a) {
            format!("{self:e}")
        } else {
            format!("{self}")
        }
    }
}

fn join(path: &str, key: &str) -> String {
    if path.is_empty() {
        key.to_string()
    } else {
        format!("{path}.{key}")
    }
}

section! {
    /// The whole configuration, in pipeline order.
    pub struct Config {
        /// Threads of the odometry's (or a registration workspace's) rayon pool: every
        /// parallel stage (normals, FPFH, matching, voting, ICP) runs on it.
        threads: usize = 2 => range(1, 256),
        /// The fixed capacities of every preallocated buffer (`[capacity]`).
        capacity: Capacity = Capacity::default() => section,
        /// The sensor's intrinsic correction (`[intrinsics]`).
        intrinsics: Intrinsics = Intrinsics::default() => section,
        /// Motion compensation of raw sweeps (`[deskew]`).
        deskew: Deskew = Deskew::default() => section,
        /// Range crop and voxel grid (`[preprocess]`).
        preprocess: Preprocess = Preprocess::default() => section,
        /// Normals and FPFH descriptors (`[features]`).
        features: Features = Features::default() => section,
        /// Feature correspondences (`[matching]`).
        matching: Matching = Matching::default() => section,
        /// The sparse 6-D Hough vote (`[hough]`).
        hough: Hough = Hough::default() => section,
        /// The refinement stages after the Hough peak (`[refine]`).
        refine: Refine = Refine::default() => section,
        /// Point-to-plane ICP of the pair polish and of scan-to-map (`[icp]`).
        icp: Icp = Icp::default() => section,
        /// Streaming odometry and its local map (`[odometry]`).
        odometry: Odometry = Odometry::default() => section,
        /// The iceoryx2 transport (`[ipc]`).
        ipc: Ipc = Ipc::default() => section,
        /// The rules every source's stamps must satisfy (`[input]`).
        input: InputRules = InputRules::default() => section,
        /// Loop closure and the pose graph (`houghlo::slam`); checked as `loop.*` by
        /// [`Config::validate`] (`loop` is a keyword, so the field is `r#loop`).
        r#loop: Loop = Loop::default(),
    }
}

section! {
    /// What the sweeps of every source must satisfy (KITTI `times.txt`, PCD `--times`, the
    /// stamps of an MCAP topic, IPC sweeps): stamps strictly increasing, and gaps bounded.
    /// A file source that breaks the rule is refused before the run, naming the file and
    /// line or the message; an IPC sweep that breaks it is answered `rejected`
    /// (`stamp_not_increasing`, `stamp_gap`), counted, and tracking goes on.
    pub struct InputRules {
        /// Longest gap (s) between two consecutive sweeps' stamps; between two frames of a
        /// window with `--step K`, K times this (and for the tracker, times one plus the
        /// sweeps skipped between them). Generous by default: a recording that drops
        /// frames (or a dataset that keeps every few) is what the global vote is for; the
        /// bound is there for clocks that jump and stamps in the wrong units.
        max_gap: f64 = 10.0 => range(0.001, 1e6),
        /// Farthest (s) a per-point time may lie from its sweep's stamp. A sweep spans one
        /// rotation (0.1 s at 10 Hz), so a time beyond this is in other units than its field
        /// says (nanoseconds read as seconds) or corrupt: such a sweep is rejected.
        max_point_time: f64 = 1.0 => range(0.001, 1e6),
    }
}

section! {
    /// Fixed capacities. What happens when each is exceeded is documented on the field and
    /// in `configs/kitti.toml`.
    pub struct Capacity {
        /// Raw points accepted per sweep. Extra points are truncated (the first `max_points`
        /// are kept, in sensor order) and the truncation is reported.
        max_points: usize = 200_000 => range(1, 16e6),
        /// Voxelised points per sweep. Voxels beyond it are not created (reported).
        max_voxels: usize = 60_000 => range(16, 4e6),
        /// Feature correspondences per pair (both directions).
        max_correspondences: usize = 20_000 => range(3, 4e6),
        /// Votes (triplets passing the tuple test) recorded per pair, split evenly over the
        /// workers; a worker whose share is full skips its further passing triplets
        /// (counted). Drawing more triplets costs time, not memory.
        max_triplets: usize = 100_000 => range(1, 64e6),
        /// Bins of the sparse Hough table (per worker, a power of two). A vote for a new bin
        /// when the table is full is dropped and counted, never the table grown.
        hough_bins: usize = 1 << 16 => range(16, 64e6),
        /// Neighbours the graph sampler's compatibility graph stores per vote (each edge
        /// in both its rows; `crate::registration::compat`). Rows that do not fit keep their
        /// lowest-indexed neighbours; the rest are dropped and counted. Allocated only when
        /// a vote mode uses `sampler = "graph"`.
        graph_edges: usize = 2_000_000 => range(16, 1e9),
        /// Voxels of the odometry's local map; the oldest are evicted first.
        map_voxels: usize = 300_000 => range(16, 64e6),
        /// Heap budget (MB, 10^6 bytes) the capacities may take together
        /// ([`Config::heap_estimate`]); a config over it is refused before anything is
        /// allocated. 0: half of the machine's memory.
        max_heap_mb: usize = 0 => range(0, 1e9),
    }
}

section! {
    /// The sensor's intrinsic correction (`odometry::intrinsics`), applied to every raw
    /// point before the deskew.
    pub struct Intrinsics {
        /// Degrees added to every return's elevation angle (positive raises the beams); 0
        /// (a simulated or well-calibrated sensor) skips the pass. `houghlo calibrate`
        /// estimates it from a drive; the real KITTI HDL-64E's is in `configs/kitti-real.toml`.
        elevation_offset: f64 = 0.0 => range(-2, 2),
    }
}

section! {
    /// Motion compensation of raw sweeps (see `deskew`): every point moved to the sensor
    /// frame at the sweep's stamp with the motion model's constant velocity.
    pub struct Deskew {
        /// `off` (already compensated, as KITTI odometry `.bin`), `azimuth` (time from the
        /// azimuth and `spin`: raw sweeps without per-point time), `timestamps` (the
        /// sweep's per-point times; none: not deskewed) or `auto` (timestamps when the sweep
        /// has them, else off).
        mode: DeskewMode = DeskewMode::Auto,
        /// Spin direction seen from above (`clockwise` for Velodyne sensors).
        spin: Spin = Spin::Clockwise,
        /// Time of one turn (s): the sweep's span for `azimuth`.
        period: f64 = 0.1 => range(0.005, 1),
        /// Second pass: a sweep whose measured motion would move its points (at
        /// `refine_range` m, half a turn from the stamp) by more than this (m) from where
        /// the predicted motion put them is deskewed again with the measured motion and
        /// polished by ICP. A value above any motion turns the pass off.
        refine_above: f64 = 0.01 => range(0, 1e6),
        /// Range (m) at which `refine_above` is measured.
        refine_range: f64 = 30.0 => range(0, 1e4),
    }
}

section! {
    /// Range crop and voxel grid.
    pub struct Preprocess {
        /// Points closer than this (m) are dropped (the car itself).
        min_range: f64 = 3.0 => range(0, 1e4),
        /// Points farther than this (m) are dropped. At most 1e6 times the smallest grid
        /// cell (`voxel_size x min(1, features.normal_radius, features.fpfh_radius)`), the
        /// range of the voxel key.
        max_range: f64 = 100.0 => range(0.1, 1e4),
        /// Voxel edge v (m); many other lengths are multiples of it.
        voxel_size: f64 = 0.3 => range(0.01, 10),
    }
}

/// The residual of scan-to-map ICP (`icp.map.cost`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum IcpCost {
    /// `n . (p' - q)` with the map point's normal.
    PointToPlane,
    /// Plane-to-plane (GICP with planar covariances from both normals, `I - (1 - e) n n^T`,
    /// e = 1e-3): a point-to-plane term plus a small point-to-point one, stronger where
    /// the two normals disagree (posts, edges).
    PlaneToPlane,
}

/// Which voxelised points get an FPFH descriptor (`features.keypoints`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum KeypointMode {
    /// Every voxelised point (the paper's setting; slow for odometry budgets).
    All,
    /// `keypoint_count` points drawn with a seeded RNG; FPFH support is the full cloud.
    Random,
    /// One point per coarser voxel of edge `keypoint_voxel * v`; FPFH is computed on that
    /// coarser cloud (support = keypoints), as if it had been voxelised at that size.
    Grid,
}

section! {
    /// Normals and FPFH. Radii are multiples of `preprocess.voxel_size` (v).
    pub struct Features {
        /// PCA normal radius (x v); every neighbour within it enters the PCA.
        normal_radius: f64 = 3.0 => range(0.5, 20),
        /// FPFH radius (x v); every neighbour within it enters the histogram. (Open3D's
        /// hybrid search also caps the count; at one point per voxel and 5 v the cap of 100
        /// is not reached on surfaces, and no cap means no per-query buffer.)
        fpfh_radius: f64 = 10.0 => range(0.5, 50),
        /// Which points get a descriptor.
        keypoints: KeypointMode = KeypointMode::Grid,
        /// Edge of the keypoint grid for `keypoints = "grid"` (x v).
        keypoint_voxel: f64 = 3.0 => range(1, 50),
        /// Number of keypoints for `keypoints = "random"`.
        keypoint_count: usize = 5000 => range(3, 4e6),
        /// Seed of the random keypoint sampler.
        seed: u64 = 7,
        /// Keypoints whose normal has |z| above this (horizontal surfaces: the ground,
        /// roofs) get no descriptor (1.0 keeps all). They stay in the FPFH support. Why: the
        /// ground's scan rings sit at the same place in every sweep, so ground-to-ground
        /// matches vote for the identity, and a plane constrains only z, roll and pitch,
        /// which ICP fixes. The normal is in the sensor frame: this assumes a roughly level
        /// sensor.
        max_keypoint_normal_z: f64 = 0.9 => range(0, 1),
    }
}

section! {
    /// Feature correspondences.
    pub struct Matching {
        /// Keep only mutual nearest neighbours (else the union of both directions).
        mutual: bool = false,
        /// Prior-gated mode: candidates lie within this radius (x v) of the predicted
        /// position, or within `prior_radius_per_m` x the prior's translation when that is
        /// larger (a constant-velocity prediction over a long gap is off by metres).
        prior_radius: f64 = 10.0 => range(0.5, 1000),
        /// Gate radius (m) per metre of the prior's translation, when that exceeds
        /// `prior_radius` (0: a fixed gate).
        prior_radius_per_m: f64 = 1.0 => range(0, 10),
    }
}

section! {
    /// Sparse 6-D Hough voting: what every vote shares (the tuple test, smoothing, peak).
    /// The bins and draws of the two vote modes are in `[hough.global]` and `[hough.prior]`.
    pub struct Hough {
        /// Seed of the triplet sampler (runs are deterministic).
        seed: u64 = 0x5eed,
        /// Tuple test: edge lengths must agree within this (x v); the paper's 3 v.
        tuple_tolerance: f64 = 3.0 => range(0.01, 100),
        /// What scores the bins before the peak is taken: `"none"` (raw votes),
        /// `"gaussian"` (Gaussian smoothing over the 3^6 neighbourhood, the paper's
        /// non-learned refinement), `"learned"` (the trained scorer of `houghlo::learned`
        /// on the global vote; votes around a prior keep the Gaussian). Unset: `smooth`'s choice, else `"gaussian"` (see
        /// [`Hough::refine_mode`]).
        refine: Option<RefineMode> = None,
        /// Older name of `refine`: `true` = `"gaussian"`, `false` = `"none"` (a file may
        /// give one of the two, or both agreeing).
        smooth: Option<bool> = None,
        /// Weights of `refine = "learned"` (a file written by `houghlo train-refine`; a
        /// relative path is relative to the config file's folder); unset: the shipped
        /// `configs/refine/learned.toml`, compiled in.
        refine_weights: Option<PathBuf> = None,
        /// Standard deviation of the smoothing kernel (bins).
        smooth_sigma: f64 = 1.0 => range(0.05, 10),
        /// Bins (most raw votes first) on which the smoothed score is evaluated (at most
        /// `capacity.hough_bins`).
        smooth_candidates: usize = 1024 => range(1, 64e6),
        /// Triplets voting within this many bins (Chebyshev) of the peak feed the re-fit.
        inlier_radius: usize = 2 => range(0, 100),
        /// The second peak is the best bin farther than this many bins from the peak.
        second_peak_radius: usize = 5 => range(1, 100),
        /// Draw triplets from the mutual nearest-neighbour correspondences only (when there
        /// are at least 3); the re-fit consensus still uses all correspondences. The mutual
        /// pairs have ~2x the inlier ratio, but on sweeps 10 m apart they also hold most of
        /// the sensor-fixed artefacts (ground rings matched at the same place in both
        /// sweeps, which vote for the identity). Off by default.
        mutual_triplets: bool = false,
        /// The bins and draws of the global vote, without a prior (`[hough.global]`).
        global: GlobalVote = GlobalVote::default() => section,
        /// The bins and draws of the prior-centred vote of the odometry (`[hough.prior]`).
        prior: PriorVote = PriorVote::default() => section,
    }
}

section! {
    /// The global vote (no prior: the first motion, recovery, `houghlo register`). A
    /// triplet fitted on grid keypoints scatters by ~0.05 rad / ~0.5 m, far wider than fine
    /// bins, so it votes into coarse bins; the re-fit and ICP recover the precision.
    pub struct GlobalVote {
        /// Rotation bin width (rad, on the axis-angle vector).
        rot_bin: f64 = 0.05 => range(1e-5, 1),
        /// Translation bin width (m).
        trans_bin: f64 = 0.5 => range(1e-4, 10),
        /// Triangles with an edge shorter than this (x v) in either cloud are rejected
        /// (longer edges: stabler rotations).
        min_edge: f64 = 1.5 => range(0, 1000),
        /// Triplets drawn by the uniform sampler (most fail the tuple test; only passing
        /// ones are stored, up to `capacity.max_triplets`).
        triplets: usize = 1_000_000 => range(0, 1e9),
        /// How triplets are drawn: `"uniform"` (`triplets` uniform triples, the tuple test
        /// rejects most) or `"graph"` (`graph_triplets` triangles of the correspondences'
        /// compatibility graph, which all pass it; the graph costs
        /// `capacity.graph_edges`).
        sampler: Sampler = Sampler::Graph,
        /// Triplets drawn by the graph sampler (a draw passes when its third edge does).
        graph_triplets: usize = 50_000 => range(0, 1e9),
    }
}

section! {
    /// The prior-centred vote of the odometry: correspondences gated around the predicted
    /// motion, votes binned relative to it, so the table covers only the region around it.
    pub struct PriorVote {
        /// Rotation bin width (rad, on the axis-angle vector).
        rot_bin: f64 = 0.005 => range(1e-5, 1),
        /// Translation bin width (m).
        trans_bin: f64 = 0.1 => range(1e-4, 10),
        /// Triangles with an edge shorter than this (x v) in either cloud are rejected.
        min_edge: f64 = 1.5 => range(0, 1000),
        /// Triplets drawn (prior-gated correspondences are mostly inliers: most triplets
        /// pass the test, and far fewer are needed than globally).
        triplets: usize = 10_000 => range(0, 1e9),
        /// A prior predicting more motion than this (m) votes with the global bins and
        /// `coarse_triplets` draws (its correspondences still gated): keypoints of sweeps
        /// metres apart are sampled differently, their triplets scatter like the global
        /// vote's, and the fine bins then hold 1-2 votes a peak (dropped frames; 0 = every
        /// moving prior).
        coarse_beyond: f64 = 4.0 => range(0, 1e6),
        /// Triplets drawn in such a coarse prior vote (its gated correspondences hold more
        /// inliers than the global vote's, so fewer draws find the peak).
        coarse_triplets: usize = 250_000 => range(0, 1e9),
    }
}

section! {
    /// Refinement stages after the Hough peak (each can be switched off for the ablation:
    /// bin centre only / + re-fit / + ICP).
    pub struct Refine {
        /// Re-estimate the transform by weighted Procrustes on the correspondences of the
        /// triplets that voted near the peak, then on the consensus set.
        refit: bool = true,
        /// Consensus rounds after the first re-fit: correspondences within
        /// `refit_threshold` (x v) of the current estimate are re-fitted.
        refit_iterations: usize = 3 => range(0, 100),
        /// Distance (x v) within which a correspondence joins the consensus set of a re-fit round.
        refit_threshold: f64 = 2.0 => range(0.01, 100),
        /// Point-to-plane ICP polish of a pair (`[icp.pair]`) after the re-fit.
        icp: bool = true,
        /// A global vote (no prior) re-fits and screens (`screen_points`) its best this many
        /// distinct peaks (each farther than `hough.second_peak_radius` from every better
        /// one) and keeps the peak whose fit is best determined: the most kernel-weighted
        /// matches along its least observed direction of translation. 1 takes the peak;
        /// needs `icp`.
        hypotheses: usize = 4 => range(1, 64),
        /// Source points of the polish that ranks those peaks (a screen: the winner, when
        /// not the top peak, is then polished on `icp.pair.max_points`). A quarter of the
        /// pair polish's points ranks them as the full polish did and costs a third.
        screen_points: usize = 1250 => range(6, 1e9),
    }
}

section! {
    /// Point-to-plane ICP with a Geman-McClure kernel, the solver of both uses: the pair
    /// polish (`[icp.pair]`) and the odometry's scan-to-map ICP (`[icp.map]`).
    pub struct Icp {
        /// Converged when an update is below both steps (rad, m).
        min_rot_step: f64 = 1e-4 => range(0, 1),
        /// Translation step (m) below which, together with `min_rot_step`, ICP has converged.
        min_trans_step: f64 = 1e-3 => range(0, 10),
        /// A source point within this distance (m) of where its correspondence was
        /// searched from (in this run) keeps it instead of searching the map again.
        reuse_within: f64 = 0.01 => range(0, 10),
        /// ICP of a pair (`[icp.pair]`).
        pair: PairIcp = PairIcp::default() => section,
        /// Scan-to-map ICP of the odometry (`[icp.map]`).
        map: MapIcp = MapIcp::default() => section,
    }
}

section! {
    /// ICP of a pair: the source cloud against the target cloud (registration's polish,
    /// the odometry's pairwise rescue).
    pub struct PairIcp {
        /// Most ICP iterations of a pair.
        max_iterations: usize = 30 => range(1, 1000),
        /// Association radius (m); the target cloud goes into a voxel map of twice this
        /// edge.
        max_distance: f64 = 0.5 => range(0.01, 100),
        /// Geman-McClure kernel scale (m).
        kernel: f64 = 0.1 => range(1e-4, 100),
        /// Source points used per iteration (an even stride over the voxelised cloud).
        max_points: usize = 5_000 => range(6, 16e6),
        /// Points kept per voxel of the target map.
        points_per_voxel: usize = 10 => range(1, 1000),
    }
}

section! {
    /// Scan-to-map ICP of the odometry: the sweep against the local map (`[odometry.map]`).
    pub struct MapIcp {
        /// Most ICP iterations of a sweep against the local map.
        max_iterations: usize = 20 => range(1, 1e4),
        /// Association radius (m); at most `odometry.map.voxel_size` (a larger value is an
        /// error: the map's voxel bounds the search).
        max_distance: f64 = 1.0 => range(1e-3, 100),
        /// Geman-McClure kernel scale (m).
        kernel: f64 = 0.2 => range(1e-4, 100),
        /// Source points used per iteration (an even stride over the voxelised sweep).
        max_points: usize = 6_000 => range(6, 16e6),
        /// The residual: `point_to_plane` or `plane_to_plane` (measured on the highway,
        /// BENCHMARKS.md).
        cost: IcpCost = IcpCost::PointToPlane,
    }
}

section! {
    /// Streaming odometry: the evidence a sweep needs, and the local map.
    pub struct Odometry {
        /// Sweeps with fewer voxelised points than this are `degenerate`: the motion prior
        /// is kept and the map is not updated.
        min_points: usize = 100 => range(3, 16e6),
        /// Evidence of a Hough peak: the triplets that voted within `hough.inlier_radius`
        /// bins of it. A prior-centred vote with less is weak (retry globally); a global
        /// vote with less is not used.
        min_peak_votes: u32 = 3 => range(1, 1e9),
        /// ICP inlier fraction (matched / source points) below which the sweep is suspect.
        min_icp_inlier_ratio: f64 = 0.5 => range(0, 1),
        /// ICP RMS point-to-plane residual (m) above which the sweep is suspect.
        max_icp_residual: f64 = 0.3 => range(1e-4, 100),
        /// A registered motion differing from the constant-velocity prediction by more than
        /// this (m) while no global vote confirms it is not trusted.
        max_prior_deviation: f64 = 2.0 => range(1e-3, 1e3),
        /// Sweeps whose ICP information has a smallest eigenvalue below this fraction of
        /// the largest are geometrically degenerate (an open road, a tunnel): along the
        /// weak direction the estimate comes from the Hough vote's features when the vote
        /// agrees with the motion prior (fused by their variances), else from the prior;
        /// the sweep is flagged.
        degeneracy_ratio: f64 = 0.1 => range(0, 1),
        /// Standard deviation (m) of the constant-velocity prediction of one sweep's
        /// motion along a weak direction (what acceleration changes in a sweep interval):
        /// the weight of the prior against the vote there.
        prior_sigma: f64 = 0.05 => range(1e-4, 100),
        /// A vote gives the motion along a weak direction only when its peak is this many
        /// times the second (`peak_ratio`): on a road that looks the same for metres (rails
        /// and ground only), the sensor's own sampling pattern votes for standing still,
        /// and such votes are ambiguous.
        weak_min_peak_ratio: f64 = 3.0 => range(1, 1e6),
        /// Below this fraction of the largest eigenvalue a direction is unobservable, not
        /// just weak: nothing in the scene varies along it (rails and ground only), so a
        /// vote's estimate there comes from the sensor's sampling pattern, and the prior
        /// is kept (once it is trusted; before, the vote still gives the first motion).
        unobservable_ratio: f64 = 0.05 => range(0, 1),
        /// When the Hough vote runs: "always" (every sweep: the vote finds the motion, ICP
        /// polishes it) or "on_doubt" (while the prediction is trusted and the sweep comes
        /// on time, scan-to-map ICP from the prediction first; the vote, and the descriptors
        /// it needs, only when that ICP is in doubt: unhealthy, a poor fit, degenerate, or
        /// moved the pose farther from the prediction than `doubt_translation` /
        /// `doubt_rotation`). A dropped sweep, a fallback or a jolt still gets the global
        /// vote; a steady drive pays for ICP alone.
        vote: VoteWhen = VoteWhen::OnDoubt,
        /// With `vote = "on_doubt"`: how far (m) ICP may move the pose from the prediction
        /// before the vote is asked.
        doubt_translation: f64 = 0.25 => range(0, 1e3),
        /// With `vote = "on_doubt"`: the same for the rotation (deg).
        doubt_rotation: f64 = 1.0 => range(0, 360),
        /// The local map, the target of scan-to-map ICP (`[odometry.map]`).
        map: LocalMap = LocalMap::default() => section,
    }
}

section! {
    /// The odometry's local map (world frame, `capacity.map_voxels` voxels): the target of
    /// scan-to-map ICP.
    pub struct LocalMap {
        /// Voxels farther than this (m) from the current pose are evicted.
        radius: f64 = 100.0 => range(1, 1e4),
        /// Points stored per voxel.
        points_per_voxel: usize = 20 => range(1, 1e4),
        /// Edge of a voxel (m); also bounds the ICP association radius (at least
        /// `icp.map.max_distance`).
        voxel_size: f64 = 1.0 => range(0.01, 100),
        /// A stored point whose normal's neighbourhood is a line (middle / largest
        /// eigenvalue of its covariance below this) is stored without a normal, so
        /// scan-to-map ICP matches it point-to-point: on a sparse sensor (rings 2 deg
        /// apart) one sweep's neighbourhood often holds a single ring, whose PCA normal is
        /// arbitrary about the ring. 0 stores every normal.
        min_planarity: f64 = 0.0 => range(0, 1),
        /// Where the map's normals come from: "sweep" (each stored point keeps the PCA
        /// normal of the sweep it came from) or "voxel" (a voxel's points take the normal of
        /// all the points it holds, re-estimated when a sweep adds to it, if at least
        /// `voxel_normal_points` of them spread over a surface by `min_planarity`, or by 0.1
        /// when that is 0): several sweeps' rings span a surface one sparse sweep samples
        /// along a line.
        normals: MapNormals = MapNormals::Sweep,
        /// Fewest points of a voxel whose normal `normals = "voxel"` re-estimates.
        voxel_normal_points: usize = 6 => range(3, 1e4),
    }
}

section! {
    /// Loop closure (`houghlo::slam`): keyframes, Scan Context candidates, verification by
    /// the global vote and a pose graph. Off by default; `replay --loop-closure` turns it
    /// on. Its store is sized once from `max_keyframes` x `keyframe_points` (and counted
    /// in [`Config::heap_estimate`] when on).
    pub struct Loop {
        /// Run the back end (`replay --loop-closure` sets it).
        enabled: bool = false,
        /// A sweep becomes a keyframe once the sensor moved this far (m) since the last one.
        keyframe_distance: f64 = 2.0 => range(0.01, 1e4),
        /// ... or turned this far (deg).
        keyframe_rotation: f64 = 20.0 => range(0.1, 360),
        /// Keyframes the store holds. When full, every second keyframe of the older half
        /// that anchors no loop edge is dropped (its odometry edges merge into one).
        max_keyframes: usize = 1000 => range(4, 1e6),
        /// Points of a keyframe's copy of its voxelised sweep (an even stride beyond it):
        /// what the verifying global vote registers.
        keyframe_points: usize = 12_000 => range(100, 4e6),
        /// The most recent keyframes that are never candidates (they overlap the current
        /// sweep by odometry alone).
        skip_recent: usize = 25 => range(1, 1e6),
        /// A candidate's odometry position must lie within `gate_base + gate_per_m * d` (m)
        /// of the keyframe's, where d is the distance travelled since the last closure.
        gate_base: f64 = 10.0 => range(0, 1e5),
        /// Growth of the candidate gate per metre travelled since the last closure (m per m).
        gate_per_m: f64 = 0.05 => range(0, 10),
        /// Candidates kept by the ring key before the full Scan Context distance.
        ring_candidates: usize = 10 => range(1, 1000),
        /// Candidates verified by the global vote (best Scan Context distance first).
        candidates: usize = 3 => range(1, 100),
        /// Scan Context distance (mean column cosine distance, 0..1) a candidate must be
        /// below (at its best column shift). A lateral offset of a few metres (the other lane of a reverse revisit)
        /// raises the distance of a true revisit to ~0.45; the verification decides.
        max_descriptor_distance: f64 = 0.5 => range(0, 1),
        /// Evidence a verified closure needs: triplets at the vote's peak ...
        min_peak_votes: u32 = 20 => range(1, 1e9),
        /// ... the pair ICP's matched fraction of its source points ...
        min_icp_inlier_ratio: f64 = 0.6 => range(0, 1),
        /// ... its RMS residual (m) ...
        max_icp_residual: f64 = 0.15 => range(1e-4, 100),
        /// ... and its translation observability (weakest / strongest eigenvalue).
        min_observability: f64 = 0.1 => range(0, 1),
        /// Standard deviation of an odometry edge's translation (m per m travelled, at
        /// least 1 cm) and rotation (deg per m travelled, at least 0.05 deg).
        odometry_sigma: f64 = 0.02 => range(1e-6, 10),
        /// Standard deviation of an odometry edge's rotation (deg per m travelled).
        odometry_sigma_rotation: f64 = 0.1 => range(1e-6, 100),
        /// Standard deviation of a loop edge's translation (m) and rotation (deg).
        loop_sigma: f64 = 0.05 => range(1e-6, 100),
        /// Standard deviation of a loop edge's rotation (deg).
        loop_sigma_rotation: f64 = 0.5 => range(1e-6, 100),
        /// Cauchy kernel scale of the loop edges (in standard deviations).
        kernel: f64 = 2.0 => range(1e-3, 1e6),
    }
}

/// When the odometry runs its Hough vote (`odometry.vote`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VoteWhen {
    /// Every sweep.
    Always,
    /// When ICP from a trusted prediction is in doubt.
    OnDoubt,
}

/// Where the local map's normals come from (`odometry.map.normals`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MapNormals {
    /// The PCA normal of the sweep a point came from.
    Sweep,
    /// The PCA normal of all the points of the point's voxel (several sweeps').
    Voxel,
}

/// The tracker's pose output (`ipc.pose_output`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PoseOutput {
    /// Every pose on `<prefix>/poses` (publish-subscribe, a queue per subscriber). iceoryx2
    /// 0.10 allocates one 48-byte block per published sample (its `loan` boxes the
    /// sample's shared state), so this path is not allocation-free.
    Stream,
    /// The newest pose in a blackboard entry, `<prefix>/poses/latest` (key 0), updated in
    /// place: no allocation. A reader slower than the tracker sees only the newest pose
    /// (gaps show in `seq`).
    Latest,
    /// Both.
    Both,
}

impl PoseOutput {
    /// Whether poses are published on the `<prefix>/poses` stream (`stream` or `both`).
    pub fn stream(self) -> bool {
        matches!(self, PoseOutput::Stream | PoseOutput::Both)
    }
    /// Whether the newest pose is kept in the `<prefix>/poses/latest` blackboard entry (`latest` or
    /// `both`).
    pub fn latest(self) -> bool {
        matches!(self, PoseOutput::Latest | PoseOutput::Both)
    }
}

section! {
    /// iceoryx2 transport (`houghlo publish` / `track` / `poses`). The largest sweep is
    /// `capacity.max_points` points. Shared memory per sweep publisher is about
    /// `max_subscribers * (subscriber_buffer + 1) + publisher_loans` chunks of
    /// `20 * capacity.max_points` bytes: 16 B a point and 4 B for its time (all sides must
    /// use the same values).
    pub struct Ipc {
        /// Service name prefix: `<prefix>/sweeps`, `<prefix>/poses` (+ `/event`). Different
        /// prefixes are fully isolated; the default names the wire version (`v3`: sweeps
        /// with per-point times, poses with the weak direction), so processes of another version do not meet by default.
        /// 1-200 characters, not ending in `/`.
        prefix: String = "houghlo/v3".to_string(),
        /// Sweeps queued for the tracker. When it is full the oldest queued sweep is
        /// replaced (safe overflow: the newest wins, the LiDAR process never blocks);
        /// 1 = lowest latency.
        subscriber_buffer: usize = 1 => range(1, 64),
        /// Sweep subscribers (tracker + taps) a sweep service accepts.
        max_subscribers: usize = 2 => range(1, 64),
        /// Sweep publishers at once (2 lets a restarted LiDAR process join before the dead
        /// one is reaped).
        max_publishers: usize = 2 => range(1, 64),
        /// Sweeps a publisher may fill at once.
        publisher_loans: usize = 2 => range(1, 64),
        /// Poses queued per pose subscriber (the oldest is replaced when full).
        pose_buffer: usize = 64 => range(1, 65536),
        /// Pose subscribers a pose service accepts.
        max_pose_subscribers: usize = 8 => range(1, 64),
        /// How the tracker publishes poses (every process on a prefix must agree).
        pose_output: PoseOutput = PoseOutput::Stream,
    }
}

impl Hough {
    /// The refinement in effect: `refine`, else the one `smooth` names, else Gaussian.
    pub fn refine_mode(&self) -> RefineMode {
        let legacy = self.smooth.map(|on| match on {
            true => RefineMode::Gaussian,
            false => RefineMode::None,
        });
        self.refine.or(legacy).unwrap_or(RefineMode::Gaussian)
    }

    /// Whether a vote mode draws its triplets from the compatibility graph (which then
    /// needs its buffers, `capacity.graph_edges`).
    pub fn uses_graph(&self) -> bool {
        self.global.sampler == Sampler::Graph
    }

    /// Selects `mode` (and forgets the older `smooth`, which could contradict it).
    pub fn set_refine(&mut self, mode: RefineMode) {
        self.refine = Some(mode);
        self.smooth = None;
    }
}

impl Config {
    /// Loads and validates a TOML file. Missing keys take the defaults of `configs/kitti.toml`.
    ///
    /// A relative path in the file (`hough.refine_weights`) is relative to the file's
    /// folder, not to the working directory, and must name a readable file: an error names
    /// the key otherwise.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Config> {
        let path = path.as_ref();
        let text = crate::io::files::read_text(path)?;
        let mut cfg = Self::from_toml(&text, path)?;
        if let Some(w) = &mut cfg.hough.refine_weights {
            if w.is_relative()
                && let Some(dir) = path.parent()
            {
                *w = dir.join(&*w);
            }
            if let Err(e) = crate::io::files::open_regular(w, crate::io::files::MAX_TEXT_BYTES) {
                return Err(Error::Config {
                    path: path.to_path_buf(),
                    key: "hough.refine_weights".into(),
                    msg: one_line(&format!(
                        "{e} (a relative path is relative to this file's folder)"
                    )),
                });
            }
        }
        Ok(cfg)
    }

    /// Whether the config file `path` sets the dotted `key` (`threads`, `deskew.mode`);
    /// false when it cannot be read or parsed. A command line flag that overrides a key
    /// says so when the file sets it too.
    pub fn file_sets(path: &Path, key: &str) -> bool {
        crate::io::files::read_text(path)
            .ok()
            .and_then(|t| t.parse::<toml::Table>().ok())
            .is_some_and(|t| table_sets(&t, key))
    }

    /// Parses TOML text; `origin` names the file in errors.
    pub fn from_toml(text: &str, origin: &Path) -> Result<Config> {
        let de = toml::Deserializer::parse(text).map_err(|e| syntax_error(text, origin, &e))?;
        let cfg: Config = serde_path_to_error::deserialize(de).map_err(|e| {
            let (line, _) = toml_position(text, e.inner());
            let at = line.map(|l| format!(" (line {l})")).unwrap_or_default();
            // The key and the message quote the file's text, which may hold any
            // character (a quoted key with a newline).
            let key = e.path().to_string();
            let mut msg = e.inner().message().trim().to_string();
            if !msg.starts_with("unknown variant")
                && let Some(values) = enum_values(&key)
            {
                msg = format!("{msg}: expected {values}");
            }
            Error::Config {
                path: origin.to_path_buf(),
                key: one_line(&key),
                msg: one_line(&format!("{msg}{at}")),
            }
        })?;
        // The keys the text sets: a rule between two keys blames the one the user wrote.
        let given = text.parse::<toml::Table>().ok();
        cfg.validate_given(origin, given)?;
        Ok(cfg)
    }

    /// Loads `path` when given, else the built-in defaults (= `configs/kitti.toml`).
    pub fn load(path: Option<&Path>) -> Result<Config> {
        match path {
            Some(p) => Self::from_file(p),
            None => {
                let cfg = Config::default();
                cfg.validate(Path::new("<built-in defaults>"))?;
                Ok(cfg)
            }
        }
    }

    /// Range checks of every key, then the rules that relate keys; the first violation is
    /// returned with its dotted key.
    pub fn validate(&self, origin: &Path) -> Result<()> {
        self.validate_given(origin, None)
    }

    /// [`validate`](Self::validate), knowing which keys the file set (`given`): a rule
    /// between two keys names the one the file set.
    fn validate_given(&self, origin: &Path, given: Option<toml::Table>) -> Result<()> {
        let mut v = Validator::new(origin);
        v.given = given;
        self.check(&mut v, "")?;
        let c = &self.capacity;
        v.check(
            "capacity.hough_bins",
            c.hough_bins.is_power_of_two(),
            "must be a power of two",
        )?;
        let (lo, hi) = (self.preprocess.min_range, self.preprocess.max_range);
        v.pair(
            ("preprocess.max_range", &|| {
                format!(
                    "{} must be greater than preprocess.min_range ({})",
                    hi.show(),
                    lo.show()
                )
            }),
            ("preprocess.min_range", &|| {
                format!(
                    "{} is not less than preprocess.max_range ({})",
                    lo.show(),
                    hi.show()
                )
            }),
            hi > lo,
        )?;
        // Every grid over a cropped cloud (voxels, normal and FPFH neighbour grids; the
        // keypoint grid and the prior gate are coarser) stays inside the voxel key range
        // (`table::VoxelKey::LIMIT`, 1048574 cells), so no cropped point is ever rejected.
        let (p, f) = (&self.preprocess, &self.features);
        let min_cell = p.voxel_size * f.normal_radius.min(f.fpfh_radius).min(1.0);
        v.check(
            "preprocess.max_range",
            p.max_range / min_cell <= 1e6,
            "must be at most 1e6 x the smallest grid cell \
             (preprocess.voxel_size x min(1, features.normal_radius, features.fpfh_radius))",
        )?;
        let (cands, bins) = (self.hough.smooth_candidates, c.hough_bins);
        v.pair(
            ("hough.smooth_candidates", &|| {
                format!(
                    "{cands} is more than capacity.hough_bins ({bins}), the table the \
                     candidates are bins of"
                )
            }),
            ("capacity.hough_bins", &|| {
                format!(
                    "{bins} is less than hough.smooth_candidates ({cands}), the bins the \
                     smoothing scores: raise it or lower hough.smooth_candidates"
                )
            }),
            cands <= bins,
        )?;
        // Scan-to-map ICP searches a point's neighbours in the map's voxel and the ones it
        // touches: a radius beyond the voxel would be cut to it.
        let (radius, voxel) = (self.icp.map.max_distance, self.odometry.map.voxel_size);
        v.pair(
            ("icp.map.max_distance", &|| {
                format!(
                    "{} is more than odometry.map.voxel_size ({}), which bounds the \
                     association radius of scan-to-map ICP",
                    radius.show(),
                    voxel.show()
                )
            }),
            ("odometry.map.voxel_size", &|| {
                format!(
                    "{} is less than icp.map.max_distance ({}), the association radius it \
                     bounds",
                    voxel.show(),
                    radius.show()
                )
            }),
            radius <= voxel,
        )?;
        if let (Some(r), Some(_)) = (self.hough.refine, self.hough.smooth) {
            let legacy = Hough {
                refine: None,
                ..self.hough.clone()
            };
            v.check(
                "hough.smooth",
                legacy.refine_mode() == r,
                "contradicts hough.refine (smooth is its older name: give one of the two)",
            )?;
        }
        self.r#loop.check(&mut v, "loop")?;
        self.check_heap(&mut v)?;
        let p = &self.ipc.prefix;
        v.check(
            "ipc.prefix",
            !p.is_empty() && p.len() <= 200 && !p.ends_with('/'),
            "must be 1-200 characters, not ending in `/`",
        )?;
        Ok(())
    }
}

/// Most parts a sweep's voxel grid is split into (each holds a table of
/// `capacity.max_voxels`).
const MAX_GRID_PARTS: usize = 4;

/// Parts a sweep's voxel grid is split into with `threads` threads.
pub(crate) fn grid_parts(threads: usize) -> usize {
    threads.clamp(1, MAX_GRID_PARTS)
}

/// Heap a config costs, by the key that sizes it (see [`Config::heap_estimate`]).
#[derive(Clone, Debug, PartialEq)]
pub struct HeapEstimate {
    /// (dotted key, bytes), largest first.
    pub keys: Vec<(&'static str, f64)>,
    /// Everything: the keys and the small fixed part (bytes).
    pub total: f64,
}

impl Config {
    /// The heap an [`crate::Odometry`] with this config keeps, plus the caller's one raw
    /// sweep buffer (replay, the IPC tracker), from per-unit costs measured by `houghlo
    /// bench --memory` (tests/integration/bench.rs keeps it close to the measurement on
    /// several configs; BENCHMARKS.md "Heap budget"). Every buffer is sized once at construction, so this
    /// is the run's heap; the shared memory of `[ipc]` is in addition.
    pub fn heap_estimate(&self) -> HeapEstimate {
        let c = &self.capacity;
        let threads = self.threads as f64;
        // The voxel grid's table and sums per part of a sweep gridded in parallel.
        let grid_parts = grid_parts(self.threads) as f64;
        // The compatibility graph's buffers exist only when a vote samples from it.
        let graph = if self.hough.uses_graph() { 1.0 } else { 0.0 };
        let (pair_ppv, map_ppv) = (
            self.icp.pair.points_per_voxel as f64,
            self.odometry.map.points_per_voxel as f64,
        );
        // Bytes per unit: a prepared voxel's point, normal, FPFH and grids (the voxel grid's
        // once per part) plus the ICP polish's map points; a Hough bin's slots per worker;
        // a map voxel's points.
        let mut keys = vec![
            ("capacity.max_points", c.max_points as f64 * (20.0 + 16.0)),
            (
                "capacity.max_voxels",
                c.max_voxels as f64
                    * (1190.0 + 24.0 * pair_ppv + 8.0 * threads + 90.0 * (grid_parts - 1.0)),
            ),
            (
                "capacity.max_correspondences",
                c.max_correspondences as f64 * (12.0 + graph * 44.0),
            ),
            // The upper rows (half) and the symmetric rows of the compatibility graph.
            ("capacity.graph_edges", graph * c.graph_edges as f64 * 6.0),
            ("capacity.max_triplets", c.max_triplets as f64 * 24.0),
            (
                "capacity.hough_bins",
                c.hough_bins as f64 * (16.0 + 36.0 * threads),
            ),
            (
                "capacity.map_voxels",
                c.map_voxels as f64 * (74.0 + 24.0 * map_ppv),
            ),
            (
                "icp.*.max_points",
                (self.icp.pair.max_points + self.icp.map.max_points) as f64 * 28.0,
            ),
        ];
        if self.r#loop.enabled {
            let l = &self.r#loop;
            // A keyframe's points (16 B each), its Scan Context (20 x 60 + 20 f32) and
            // poses; the verifying registration workspace (a prepared voxel's costs, its
            // two slots and map).
            keys.push((
                "loop.max_keyframes",
                l.max_keyframes as f64 * (l.keyframe_points as f64 * 16.0 + 5_100.0),
            ));
            keys.push((
                "loop.verification",
                c.max_voxels as f64 * (3.0 * 1190.0 + 24.0 * pair_ppv)
                    + c.max_correspondences as f64 * (12.0 + graph * 44.0)
                    + graph * c.graph_edges as f64 * 6.0
                    + c.max_triplets as f64 * 24.0
                    + c.hough_bins as f64 * (16.0 + 36.0 * threads),
            ));
        }
        keys.sort_by(|a, b| b.1.total_cmp(&a.1));
        let total = keys.iter().map(|k| k.1).sum::<f64>() + 0.2e6;
        HeapEstimate { keys, total }
    }

    /// The heap budget in bytes: `capacity.max_heap_mb`, or half the machine's memory when
    /// it is 0 (4 GB where the memory cannot be read).
    pub fn heap_budget(&self) -> f64 {
        match self.capacity.max_heap_mb {
            0 => machine_memory().map_or(4e9, |m| m / 2.0),
            mb => mb as f64 * 1e6,
        }
    }

    /// Refuses a config whose capacities would take more heap than the budget, naming the
    /// key that costs the most (capacities pass their ranges one by one, yet together, or
    /// with many threads, can ask for hundreds of GB).
    fn check_heap(&self, v: &mut Validator) -> Result<()> {
        let est = self.heap_estimate();
        let budget = self.heap_budget();
        if est.total <= budget {
            return Ok(());
        }
        let (key, bytes) = est.keys[0];
        let whose = match self.capacity.max_heap_mb {
            0 => "half of this machine's memory".to_string(),
            _ => "capacity.max_heap_mb".to_string(),
        };
        v.check(
            key,
            false,
            &format!(
                "needs ~{:.0} MB of heap, and the config ~{:.0} MB in all: more than the \
                 budget of {:.0} MB ({whose}); lower it or raise capacity.max_heap_mb",
                bytes / 1e6,
                est.total / 1e6,
                budget / 1e6
            ),
        )
    }
}

/// Physical memory of the machine (bytes), from `/proc/meminfo` where there is one.
fn machine_memory() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024.0)
}

/// A TOML syntax error of `text` (from `origin`) as one line. A syntax error has no dotted
/// key yet: the line and the text at the error (the repeated key of "duplicate key") name
/// the place instead.
pub(crate) fn syntax_error(text: &str, origin: &Path, e: &toml::de::Error) -> Error {
    let (line, at) = toml_position(text, e);
    let msg = match at {
        Some(at) if e.message() == "duplicate key" => format!("duplicate key `{at}`"),
        Some(at) => format!("{} (at `{at}`)", e.message()),
        None => e.message().to_string(),
    };
    Error::format(origin, line, one_line(&msg))
}

/// The 1-based line of a TOML error and the text it points at (one line at most), for a
/// one-line message; toml's own `Display` draws a multi-line excerpt.
fn toml_position(text: &str, e: &toml::de::Error) -> (Option<usize>, Option<String>) {
    let Some(span) = e.span() else {
        return (None, None);
    };
    let line = text.get(..span.start).map(|t| t.matches('\n').count() + 1);
    let at = text
        .get(span)
        .and_then(|s| s.lines().next())
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(str::to_string);
    (line, at)
}

/// Names the file and the dotted key of a failed check.
pub struct Validator {
    /// The file the configuration comes from, named in every error.
    pub origin: PathBuf,
    /// The keys the file set, when known (see [`Validator::pair`]).
    given: Option<toml::Table>,
}

/// Whether `table` holds the dotted `key`.
fn table_sets(table: &toml::Table, key: &str) -> bool {
    let mut t = table;
    let mut parts = key.split('.').peekable();
    while let Some(part) = parts.next() {
        match (t.get(part), parts.peek()) {
            (Some(_), None) => return true,
            (Some(toml::Value::Table(inner)), Some(_)) => t = inner,
            _ => return false,
        }
    }
    false
}

/// The values an enum key takes (`one of `off`, `azimuth`, ...``), `None` when `key` is
/// not an enum: what serde says of a string that is none of them there.
fn enum_values(key: &str) -> Option<String> {
    let mut v = toml::Value::String("\u{1}".into());
    for part in key.rsplit('.') {
        let mut t = toml::Table::new();
        t.insert(part.to_string(), v);
        v = toml::Value::Table(t);
    }
    let e = v.try_into::<Config>().err()?;
    let m = e.message();
    // serde: "unknown variant `\u{1}`, expected `a` or `b`" (two), "expected one of `a`,
    // `b`, `c`" (more).
    let rest = &m[m.find("unknown variant")?..];
    let values = rest[rest.find("expected ")? + "expected ".len()..].trim();
    Some(match values.contains(" or ") {
        true => format!("one of {}", values.replace(" or ", ", ")),
        false => values.to_string(),
    })
}

impl Validator {
    /// A validator whose errors name `origin`, without the set of keys the file set.
    pub fn new(origin: &Path) -> Validator {
        Validator {
            origin: origin.to_path_buf(),
            given: None,
        }
    }

    /// Whether the file set the dotted `key` (false when not known).
    fn sets(&self, key: &str) -> bool {
        self.given.as_ref().is_some_and(|t| table_sets(t, key))
    }

    /// A rule between two keys (`ok`): when it fails, names the key the file set (`a`
    /// unless only `b` is set), with the message written from that key's side, and says
    /// which of the two the file set.
    fn pair(
        &mut self,
        a: (&str, &dyn Fn() -> String),
        b: (&str, &dyn Fn() -> String),
        ok: bool,
    ) -> Result<()> {
        if ok {
            return Ok(());
        }
        let (key, msg, other) = match (self.sets(a.0), self.sets(b.0)) {
            (false, true) => (b.0, (b.1)(), Some(a.0)),
            (true, false) => (a.0, (a.1)(), Some(b.0)),
            (true, true) => (
                a.0,
                format!("{} (both are set in this file)", (a.1)()),
                None,
            ),
            (false, false) => (a.0, (a.1)(), None),
        };
        let msg = match other {
            Some(o) => format!("{msg} ({o} is not set in this file: its default)"),
            None => msg,
        };
        self.check(key, false, &msg)
    }

    /// `Ok` when `ok` holds, else a [`Error::Config`] naming `key` with `msg`.
    pub fn check(&mut self, key: &str, ok: bool, msg: &str) -> Result<()> {
        if ok {
            Ok(())
        } else {
            Err(Error::Config {
                path: self.origin.clone(),
                key: key.to_string(),
                msg: msg.to_string(),
            })
        }
    }

    /// Checks that `value` is finite and within `[lo, hi]` (inclusive), else an error naming `key`.
    pub fn range(&mut self, key: &str, value: impl Num, lo: f64, hi: f64) -> Result<()> {
        let x = value.as_f64();
        let ok = x.is_finite() && x >= lo && x <= hi;
        let msg = || {
            let (v, lo, hi) = (value.show(), lo.show(), hi.show());
            format!("{v} is out of range [{lo}, {hi}]")
        };
        match ok {
            true => Ok(()),
            false => self.check(key, false, &msg()),
        }
    }

    /// [`range`](Self::range) of `key` in section `path`; the dotted key is only formed
    /// when the check fails.
    fn key_range(
        &mut self,
        path: &str,
        key: &str,
        value: impl Num,
        lo: f64,
        hi: f64,
    ) -> Result<()> {
        let x = value.as_f64();
        if x.is_finite() && x >= lo && x <= hi {
            return Ok(());
        }
        self.range(&join(path, key), value, lo, hi)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unknown_key_is_named() {
        let err = Config::from_toml("[hough]\nrot_bins = 0.1\n", Path::new("x.toml")).unwrap_err();
        let s = err.to_string();
        assert!(s.contains("x.toml") && s.contains("rot_bins"), "{s}");
    }

    #[test]
    fn duplicate_key_is_named_with_its_file_and_line() {
        let text = "[ipc]\nprefix = \"a\"\nprefix = \"b\"\n";
        let err = Config::from_toml(text, Path::new("d.toml")).unwrap_err();
        assert_eq!(err.to_string(), "d.toml:3: duplicate key `prefix`");
    }

    #[test]
    fn large_integers_are_shown_exactly() {
        let text = "[capacity]\nmax_points = 9223372036854775807\n";
        let err = Config::from_toml(text, Path::new("m.toml")).unwrap_err();
        assert_eq!(
            err.to_string(),
            "m.toml: config key `capacity.max_points`: 9223372036854775807 is out of range \
             [1, 16000000]"
        );
        let err =
            Config::from_toml("[hough.prior]\nrot_bin = 1e300\n", Path::new("f.toml")).unwrap_err();
        assert!(err.to_string().contains(": 1e300 is out of range"), "{err}");
    }

    #[test]
    fn out_of_range_is_named() {
        let err =
            Config::from_toml("[hough.prior]\nrot_bin = -1.0\n", Path::new("y.toml")).unwrap_err();
        let s = err.to_string();
        assert!(
            s.contains("y.toml") && s.contains("hough.prior.rot_bin"),
            "{s}"
        );
        let err = Config::from_toml("threads = 0\n", Path::new("z.toml")).unwrap_err();
        assert!(err.to_string().contains("`threads`"), "{err}");
        let err = Config::from_toml("[icp.map]\nkernel = 1e9\n", Path::new("w.toml")).unwrap_err();
        assert!(err.to_string().contains("icp.map.kernel"), "{err}");
    }

    #[test]
    fn nested_sections_keep_their_own_defaults() {
        // A partial nested section keeps the defaults of its other keys (not another
        // section's): the pair ICP and the map ICP differ.
        let cfg = Config::from_toml("[icp.pair]\nkernel = 0.3\n", Path::new("p.toml")).unwrap();
        assert_eq!(cfg.icp.pair.kernel, 0.3);
        assert_eq!(cfg.icp.pair.max_iterations, 30);
        assert_eq!(cfg.icp.map, MapIcp::default());
        assert_eq!(cfg.hough.global, GlobalVote::default());
    }

    #[test]
    fn cross_key_rules_are_checked() {
        let err =
            Config::from_toml("[capacity]\nhough_bins = 1000\n", Path::new("b.toml")).unwrap_err();
        assert!(err.to_string().contains("power of two"), "{err}");
        let err = Config::from_toml(
            "[preprocess]\nmin_range = 50.0\nmax_range = 40.0\n",
            Path::new("r.toml"),
        )
        .unwrap_err();
        assert!(err.to_string().contains("preprocess.max_range"), "{err}");
    }

    #[test]
    fn grid_cells_stay_inside_the_voxel_key_range() {
        // 1e4 m over 0.005 m normal-grid cells: 2e6 cells, beyond the key range.
        let fine = "[preprocess]\nmax_range = 1e4\nvoxel_size = 0.01\n";
        let err = Config::from_toml(
            &format!("{fine}[features]\nnormal_radius = 0.5\n"),
            Path::new("z.toml"),
        )
        .unwrap_err();
        assert!(err.to_string().contains("preprocess.max_range"), "{err}");
        // 1e4 m over 0.01 m voxels: 1e6 cells, accepted.
        Config::from_toml(fine, Path::new("z.toml")).unwrap();
    }

    #[test]
    fn refine_mode_and_its_older_name() {
        let mode = |text: &str| {
            Config::from_toml(text, Path::new("h.toml")).map(|c| c.hough.refine_mode())
        };
        assert_eq!(mode("").unwrap(), RefineMode::Gaussian);
        assert_eq!(mode("[hough]\nsmooth = false\n").unwrap(), RefineMode::None);
        assert_eq!(
            mode("[hough]\nsmooth = true\n").unwrap(),
            RefineMode::Gaussian
        );
        assert_eq!(
            mode("[hough]\nrefine = \"none\"\n").unwrap(),
            RefineMode::None
        );
        let both = "[hough]\nrefine = \"none\"\nsmooth = false\n";
        assert_eq!(mode(both).unwrap(), RefineMode::None);
        let err = mode("[hough]\nrefine = \"none\"\nsmooth = true\n").unwrap_err();
        assert!(err.to_string().contains("hough.smooth"), "{err}");
        let err = mode("[hough]\nrefine = \"blur\"\n").unwrap_err();
        assert!(err.to_string().contains("hough.refine"), "{err}");
    }

    #[test]
    fn a_leading_byte_order_mark_is_ignored() {
        let cfg = Config::from_toml("\u{feff}threads = 1\n", Path::new("bom.toml")).unwrap();
        assert_eq!(cfg.threads, 1);
    }

    #[test]
    fn the_map_icp_radius_above_the_map_voxel_is_an_error_naming_both_keys() {
        let err = Config::from_toml("[icp.map]\nmax_distance = 50\n", Path::new("i.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            err.starts_with("i.toml: config key `icp.map.max_distance`: 50 is more than")
                && err.contains("odometry.map.voxel_size (1)"),
            "{err}"
        );
        let err = Config::from_toml("[odometry.map]\nvoxel_size = 0.5\n", Path::new("i.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            err.starts_with("i.toml: config key `odometry.map.voxel_size`: 0.5 is less than")
                && err.contains("icp.map.max_distance (1)"),
            "{err}"
        );
        let both = "[icp.map]\nmax_distance = 0.5\n[odometry.map]\nvoxel_size = 0.5\n";
        Config::from_toml(both, Path::new("i.toml")).unwrap();
    }

    #[test]
    fn a_rule_between_two_keys_blames_the_one_the_file_sets() {
        let err = |text: &str| {
            Config::from_toml(text, Path::new("k.toml"))
                .unwrap_err()
                .to_string()
        };
        let e = err("[capacity]\nhough_bins = 16\n");
        assert!(
            e.starts_with("k.toml: config key `capacity.hough_bins`: 16 is less than")
                && e.contains("hough.smooth_candidates (1024)")
                && e.contains("hough.smooth_candidates is not set in this file"),
            "{e}"
        );
        let e = err("[hough]\nsmooth_candidates = 100000\n");
        assert!(
            e.starts_with("k.toml: config key `hough.smooth_candidates`: 100000 is more than")
                && e.contains("capacity.hough_bins (65536)")
                && e.contains("capacity.hough_bins is not set in this file"),
            "{e}"
        );
        let e = err("[capacity]\nhough_bins = 16\n[hough]\nsmooth_candidates = 32\n");
        assert!(
            e.contains("config key `hough.smooth_candidates`") && e.contains("both are set"),
            "{e}"
        );
        let e = err("[preprocess]\nmin_range = 200\n");
        assert!(
            e.starts_with("k.toml: config key `preprocess.min_range`: 200 is not less than")
                && e.contains("preprocess.max_range (100)"),
            "{e}"
        );
    }

    #[test]
    fn every_enum_key_given_another_type_lists_its_values() {
        let e = Config::from_toml("[deskew]\nmode = 3\n", Path::new("e.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("config key `deskew.mode`")
                && e.contains("one of `off`, `azimuth`, `timestamps`, `auto`"),
            "{e}"
        );
        // Every string-valued key of the defaults but the free-text prefix is an enum, and
        // `hough.refine` (unset by default).
        let defaults = toml::Table::try_from(Config::default()).unwrap();
        let mut keys = vec!["hough.refine".to_string()];
        fn strings(prefix: &str, t: &toml::Table, out: &mut Vec<String>) {
            for (k, v) in t {
                let key = join(prefix, k);
                match v {
                    toml::Value::Table(t) => strings(&key, t, out),
                    toml::Value::String(_) if key != "ipc.prefix" => out.push(key),
                    _ => {}
                }
            }
        }
        strings("", &defaults, &mut keys);
        assert!(keys.len() >= 9, "{keys:?}");
        for key in keys {
            let (section, leaf) = key.rsplit_once('.').unwrap();
            for value in ["3", "true", "[1]"] {
                let text = format!("[{section}]\n{leaf} = {value}\n");
                let e = Config::from_toml(&text, Path::new("e.toml"))
                    .unwrap_err()
                    .to_string();
                assert!(
                    e.contains(&format!("`{key}`")) && e.contains("one of `"),
                    "{text}: {e}"
                );
            }
        }
    }

    #[test]
    fn relative_paths_resolve_against_the_config_files_folder() {
        let dir = tempfile::tempdir().unwrap();
        let sub = dir.path().join("sub");
        std::fs::create_dir(&sub).unwrap();
        let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/refine/learned.toml");
        std::fs::copy(shipped, sub.join("w.toml")).unwrap();
        let cfg = sub.join("c.toml");
        std::fs::write(
            &cfg,
            "[hough]\nrefine = \"learned\"\nrefine_weights = \"w.toml\"\n",
        )
        .unwrap();
        let loaded = Config::from_file(&cfg).unwrap();
        assert_eq!(loaded.hough.refine_weights, Some(sub.join("w.toml")));
        // A missing file names the key and where it was looked for.
        std::fs::write(&cfg, "[hough]\nrefine_weights = \"gone.toml\"\n").unwrap();
        let e = Config::from_file(&cfg).unwrap_err().to_string();
        assert!(
            e.starts_with(&format!(
                "{}: config key `hough.refine_weights`",
                cfg.display()
            )) && e.contains(&sub.join("gone.toml").display().to_string()),
            "{e}"
        );
    }

    #[test]
    fn the_loop_section_is_off_by_default_checked_by_dotted_key_and_counted_when_on() {
        let cfg = Config::default();
        assert!(!cfg.r#loop.enabled);
        let e = Config::from_toml("[loop]\nkeyframe_distance = -1.0\n", Path::new("x.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("loop.keyframe_distance"), "{e}");
        let e = Config::from_toml("[loop]\nkeyframes = 3\n", Path::new("x.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("keyframes"), "{e}");
        let on = Config::from_toml("[loop]\nenabled = true\n", Path::new("x.toml")).unwrap();
        let (off, on) = (cfg.heap_estimate(), on.heap_estimate());
        let store = on
            .keys
            .iter()
            .find(|k| k.0 == "loop.max_keyframes")
            .unwrap()
            .1;
        assert_eq!(store, 1000.0 * (12_000.0 * 16.0 + 5_100.0));
        assert!(on.total > off.total + store);
        assert!(!off.keys.iter().any(|k| k.0.starts_with("loop.")));
        // A budget too small for the store refuses the config, naming the store's key.
        let text =
            "[capacity]\nmax_heap_mb = 400\n[loop]\nenabled = true\nmax_keyframes = 100000\n";
        let e = Config::from_toml(text, Path::new("x.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("loop.max_keyframes"), "{e}");
    }

    #[test]
    fn shipped_kitti_config_equals_defaults() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/kitti.toml");
        assert_eq!(Config::from_file(path).unwrap(), Config::default());
    }
}
