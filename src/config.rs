//! Typed configuration, loaded from TOML (`configs/*.toml`).
//!
//! Every capacity of the pipeline lives in `[capacity]`: buffers are sized once from these
//! numbers when a workspace is built, and never grown afterwards. Each section has defaults
//! equal to `configs/kitti.toml` (a Velodyne HDL-64E outdoors, the paper's KITTI values), so a
//! file only needs the keys it changes. Unknown keys and out-of-range values are errors that
//! name the file and the dotted key.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    pub capacity: Capacity,
    pub preprocess: Preprocess,
    pub hough: Hough,
    pub refine: Refine,
    pub icp: Icp,
    pub odometry: Odometry,
    pub ipc: Ipc,
    pub features: Features,
    pub matching: Matching,
}

/// Fixed capacities. What happens when each is exceeded is documented on the field and in
/// `configs/kitti.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Capacity {
    /// Raw points accepted per sweep. Extra points are truncated (the first `max_points` are
    /// kept, in sensor order) and the truncation is reported.
    pub max_points: usize,
    /// Voxelised points per sweep. Voxels beyond it are not created (reported).
    pub max_voxels: usize,
    /// Feature correspondences per pair (both directions).
    pub max_correspondences: usize,
    /// Votes (triplets passing the tuple test) recorded per pair, split evenly over the
    /// `hough.threads` workers; a worker whose share is full skips its further passing
    /// triplets (counted). Drawing more triplets (`hough.triplets`) costs time, not memory.
    pub max_triplets: usize,
    /// Bins of the sparse Hough table (per worker). A vote for a new bin when the table is
    /// full is dropped and counted, never the table grown.
    pub hough_bins: usize,
    /// Voxels of the odometry's local map; the oldest are evicted first.
    pub map_voxels: usize,
}

impl Default for Capacity {
    fn default() -> Self {
        Capacity {
            max_points: 200_000,
            max_voxels: 60_000,
            max_correspondences: 20_000,
            max_triplets: 100_000,
            hough_bins: 1 << 16,
            map_voxels: 300_000,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Preprocess {
    /// Points closer than this (m) are dropped (the car itself).
    pub min_range: f64,
    /// Points farther than this (m) are dropped. At most 1e6 times the smallest grid cell
    /// (`voxel_size x min(1, features.normal_radius, features.fpfh_radius)`), the range of
    /// the voxel key.
    pub max_range: f64,
    /// Voxel edge v (m); many other lengths are multiples of it.
    pub voxel_size: f64,
}

impl Default for Preprocess {
    fn default() -> Self {
        Preprocess {
            min_range: 3.0,
            max_range: 100.0,
            voxel_size: 0.3,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Hough {
    /// Rotation bin width (rad, on the axis-angle vector).
    pub rot_bin: f64,
    /// Translation bin width (m).
    pub trans_bin: f64,
    /// Rayon workers for voting (each votes into its own table).
    pub threads: usize,
    /// Seed of the triplet sampler (runs are deterministic).
    pub seed: u64,
    /// Triplets drawn per pair (most fail the tuple test; only passing ones are stored, up
    /// to `capacity.max_triplets`).
    pub triplets: usize,
    /// Tuple test: edge lengths must agree within this (x v); the paper's 3 v.
    pub tuple_tolerance: f64,
    /// Triangles with an edge shorter than this (x v) in either cloud are rejected.
    pub min_edge: f64,
    /// Gaussian smoothing of the table over the 3^6 neighbourhood before the peak.
    pub smooth: bool,
    /// Standard deviation of the smoothing kernel (bins).
    pub smooth_sigma: f64,
    /// Bins (most raw votes first) on which the smoothed score is evaluated.
    pub smooth_candidates: usize,
    /// Triplets voting within this many bins (Chebyshev) of the peak feed the re-fit.
    pub inlier_radius: usize,
    /// The second peak is the best bin farther than this many bins from the peak.
    pub second_peak_radius: usize,
    /// Draw triplets from the mutual nearest-neighbour correspondences only (when there
    /// are at least 3); the re-fit consensus still uses all correspondences. The mutual
    /// pairs have ~2x the inlier ratio, but on sweeps 10 m apart they also hold most of the
    /// sensor-fixed artefacts (ground rings matched at the same place in both sweeps, which
    /// vote for the identity): recall on the 1384 KITTI-protocol pairs 92.3 % with 100k
    /// mutual triplets, 99.2 % with 1M from all pairs (`houghlo recall`, BENCHMARKS.md).
    /// Off by default.
    pub mutual_triplets: bool,
    /// Triplets drawn per pair when a prior is given (prior-gated correspondences are
    /// mostly inliers: most triplets pass the test, and far fewer are needed).
    pub prior_triplets: usize,
    /// Bin widths without a prior (global vote: coarse-to-fine). A triplet fitted on grid
    /// keypoints scatters by ~0.05 rad / ~0.5 m, far wider than the fine bins, so the
    /// global vote uses coarse bins; the re-fit and ICP then recover the precision.
    pub global_rot_bin: f64,
    pub global_trans_bin: f64,
    /// Shortest triangle edge (x v) in the global vote (longer edges: stabler rotations).
    pub global_min_edge: f64,
    /// A prior predicting more motion than this (m) votes with the global bins and
    /// `prior_coarse_triplets` draws (its correspondences still gated): keypoints of sweeps
    /// metres apart are sampled differently, their triplets scatter like the global vote's,
    /// and the fine prior bins then hold 1-2 votes a peak (dropped frames; 0 = every
    /// moving prior).
    pub prior_coarse_beyond: f64,
    /// Triplets drawn in such a coarse prior vote (its gated correspondences hold more
    /// inliers than the global vote's, so fewer draws find the peak).
    pub prior_coarse_triplets: usize,
}

impl Default for Hough {
    fn default() -> Self {
        Hough {
            rot_bin: 0.005,
            trans_bin: 0.1,
            threads: 2,
            seed: 0x5eed,
            triplets: 1_000_000,
            tuple_tolerance: 3.0,
            min_edge: 1.5,
            smooth: true,
            smooth_sigma: 1.0,
            smooth_candidates: 1024,
            inlier_radius: 2,
            second_peak_radius: 5,
            mutual_triplets: false,
            prior_triplets: 10_000,
            global_rot_bin: 0.05,
            global_trans_bin: 0.5,
            global_min_edge: 1.5,
            prior_coarse_beyond: 4.0,
            prior_coarse_triplets: 250_000,
        }
    }
}

/// Refinement stages after the Hough peak (each can be switched off for the ablation:
/// bin centre only / + re-fit / + ICP).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Refine {
    /// Re-estimate the transform by weighted Procrustes on the correspondences of the
    /// triplets that voted near the peak, then on the consensus set.
    pub refit: bool,
    /// Consensus rounds after the first re-fit: correspondences within `refit_threshold`
    /// (x v) of the current estimate are re-fitted.
    pub refit_iterations: usize,
    pub refit_threshold: f64,
    /// Point-to-plane ICP polish on the voxelised clouds.
    pub icp: bool,
}

impl Default for Refine {
    fn default() -> Self {
        Refine {
            refit: true,
            refit_iterations: 3,
            refit_threshold: 2.0,
            icp: true,
        }
    }
}

/// Point-to-plane ICP (pair polish; also the odometry's scan-to-map ICP).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Icp {
    pub max_iterations: usize,
    /// Association radius (m); the ICP target map has voxels of twice this edge.
    pub max_distance: f64,
    /// Geman-McClure kernel scale (m).
    pub kernel: f64,
    /// Converged when an update is below both steps (rad, m).
    pub min_rot_step: f64,
    pub min_trans_step: f64,
    /// Source points used per iteration (an even stride over the voxelised cloud).
    pub max_points: usize,
    /// Points kept per voxel of the ICP target map.
    pub points_per_voxel: usize,
}

impl Default for Icp {
    fn default() -> Self {
        Icp {
            max_iterations: 30,
            max_distance: 0.5,
            kernel: 0.1,
            min_rot_step: 1e-5,
            min_trans_step: 1e-4,
            max_points: 5_000,
            points_per_voxel: 10,
        }
    }
}

/// Streaming odometry: motion prior, health thresholds, local map.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Odometry {
    /// Sweeps with fewer voxelised points than this are `degenerate`: the motion prior is
    /// kept and the map is not updated.
    pub min_points: usize,
    /// Evidence of a Hough peak: the triplets that voted within `hough.inlier_radius` bins
    /// of it. A prior-centred vote with less is weak (retry globally); a global vote with
    /// less is not used.
    pub min_peak_votes: u32,
    /// ICP inlier fraction (matched / source points) below which the sweep is suspect.
    pub min_icp_inlier_ratio: f64,
    /// ICP RMS point-to-plane residual (m) above which the sweep is suspect.
    pub max_icp_residual: f64,
    /// A registered motion differing from the constant-velocity prediction by more than this
    /// (m) while no global vote confirms it is not trusted.
    pub max_prior_deviation: f64,
    /// Map voxels farther than this (m) from the current pose are evicted.
    pub map_radius: f64,
    /// Points stored per map voxel.
    pub map_points_per_voxel: usize,
    /// Edge of a map voxel (m); also bounds the ICP association radius.
    pub map_voxel_size: f64,
    /// Scan-to-map ICP: association radius (m, at most `map_voxel_size`), Geman-McClure
    /// scale (m), iterations, source points used (an even stride over the sweep).
    pub icp_max_distance: f64,
    pub icp_kernel: f64,
    pub icp_max_iterations: usize,
    pub icp_max_points: usize,
    /// Sweeps whose ICP information has a smallest eigenvalue below this fraction of the
    /// largest are geometrically degenerate (e.g. a tunnel): the motion prior is kept along
    /// the degenerate direction and the sweep is flagged.
    pub degeneracy_ratio: f64,
}

impl Default for Odometry {
    fn default() -> Self {
        Odometry {
            min_points: 100,
            min_peak_votes: 3,
            min_icp_inlier_ratio: 0.5,
            max_icp_residual: 0.3,
            max_prior_deviation: 2.0,
            map_radius: 100.0,
            map_points_per_voxel: 20,
            map_voxel_size: 1.0,
            icp_max_distance: 1.0,
            icp_kernel: 0.2,
            icp_max_iterations: 20,
            icp_max_points: 8_000,
            degeneracy_ratio: 0.1,
        }
    }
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

/// Normals and FPFH. Radii are multiples of `preprocess.voxel_size` (v).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Features {
    /// PCA normal radius (x v); every neighbour within it enters the PCA.
    pub normal_radius: f64,
    /// FPFH radius (x v); every neighbour within it enters the histogram. (Open3D's hybrid
    /// search also caps the count; at one point per voxel and 5 v the cap of 100 is not
    /// reached on surfaces, and no cap means no per-query buffer.)
    pub fpfh_radius: f64,
    pub keypoints: KeypointMode,
    /// Edge of the keypoint grid for `keypoints = "grid"` (x v).
    pub keypoint_voxel: f64,
    /// Number of keypoints for `keypoints = "random"`.
    pub keypoint_count: usize,
    /// Seed of the random keypoint sampler.
    pub seed: u64,
    /// Keypoints whose normal has |z| above this (horizontal surfaces: the ground, roofs)
    /// get no descriptor (1.0 keeps all). They stay in the FPFH support. Why: the ground's
    /// scan rings sit at the same place in every sweep, so ground-to-ground matches vote
    /// for the identity, and a plane constrains only z, roll and pitch, which ICP fixes.
    /// The normal is in the sensor frame: this assumes a roughly level sensor.
    pub max_keypoint_normal_z: f64,
}

impl Default for Features {
    fn default() -> Self {
        Features {
            normal_radius: 3.0,
            fpfh_radius: 10.0,
            keypoints: KeypointMode::Grid,
            keypoint_voxel: 3.0,
            keypoint_count: 5000,
            seed: 7,
            max_keypoint_normal_z: 0.9,
        }
    }
}

/// Feature correspondences.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Matching {
    /// Keep only mutual nearest neighbours (else the union of both directions).
    pub mutual: bool,
    /// Prior-gated mode: candidates lie within this radius (x v) of the predicted position,
    /// or within `prior_radius_per_m` x the prior's translation when that is larger (a
    /// constant-velocity prediction over a long gap is off by metres).
    pub prior_radius: f64,
    /// Gate radius (m) per metre of the prior's translation, when that exceeds
    /// `prior_radius` (0: a fixed gate).
    pub prior_radius_per_m: f64,
}

impl Default for Matching {
    fn default() -> Self {
        Matching {
            mutual: false,
            prior_radius: 10.0,
            prior_radius_per_m: 1.0,
        }
    }
}

/// iceoryx2 transport (`houghlo publish` / `track` / `poses`). The largest sweep is
/// `capacity.max_points` points. Shared memory per sweep publisher is about
/// `max_subscribers * (subscriber_buffer + 1) + publisher_loans` chunks of
/// `16 * capacity.max_points` bytes (all sides must use the same values).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Ipc {
    /// Service name prefix: `<prefix>/sweeps`, `<prefix>/poses` (+ `/event`). Different
    /// prefixes are fully isolated.
    pub prefix: String,
    /// Sweeps queued for the tracker. When it is full the oldest queued sweep is replaced
    /// (safe overflow: the newest wins, the LiDAR process never blocks); 1 = lowest latency.
    pub subscriber_buffer: usize,
    /// Sweep subscribers (tracker + taps) a sweep service accepts.
    pub max_subscribers: usize,
    /// Sweep publishers at once (2 lets a restarted LiDAR process join before the dead one
    /// is reaped).
    pub max_publishers: usize,
    /// Sweeps a publisher may fill at once.
    pub publisher_loans: usize,
    /// Poses queued per pose subscriber (the oldest is replaced when full).
    pub pose_buffer: usize,
    /// Pose subscribers a pose service accepts.
    pub max_pose_subscribers: usize,
    /// How the tracker publishes poses (every process on a prefix must agree).
    pub pose_output: PoseOutput,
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
    pub fn stream(self) -> bool {
        matches!(self, PoseOutput::Stream | PoseOutput::Both)
    }
    pub fn latest(self) -> bool {
        matches!(self, PoseOutput::Latest | PoseOutput::Both)
    }
}

impl Default for Ipc {
    fn default() -> Self {
        Ipc {
            prefix: "houghlo/v1".to_string(),
            subscriber_buffer: 1,
            max_subscribers: 2,
            max_publishers: 2,
            publisher_loans: 2,
            pose_buffer: 64,
            max_pose_subscribers: 8,
            pose_output: PoseOutput::Stream,
        }
    }
}

impl Config {
    /// Loads and validates a TOML file. Missing keys take the defaults of `configs/kitti.toml`.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Config> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Self::from_toml(&text, path)
    }

    /// Parses TOML text; `origin` names the file in errors.
    pub fn from_toml(text: &str, origin: &Path) -> Result<Config> {
        let de = toml::Deserializer::parse(text).map_err(|e| Error::Config {
            path: origin.to_path_buf(),
            key: String::new(),
            msg: e.to_string(),
        })?;
        let cfg: Config = serde_path_to_error::deserialize(de).map_err(|e| Error::Config {
            path: origin.to_path_buf(),
            key: e.path().to_string(),
            msg: e.inner().to_string().trim().to_string(),
        })?;
        cfg.validate(origin)?;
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

    /// Range checks; the first violation is returned with its dotted key.
    pub fn validate(&self, origin: &Path) -> Result<()> {
        let mut v = Validator {
            origin: origin.to_path_buf(),
        };
        let c = &self.capacity;
        v.range("capacity.max_points", c.max_points as f64, 1.0, 16e6)?;
        v.range("capacity.max_voxels", c.max_voxels as f64, 16.0, 4e6)?;
        v.range(
            "capacity.max_correspondences",
            c.max_correspondences as f64,
            3.0,
            4e6,
        )?;
        v.range("capacity.max_triplets", c.max_triplets as f64, 1.0, 64e6)?;
        v.range("capacity.hough_bins", c.hough_bins as f64, 16.0, 64e6)?;
        v.check(
            "capacity.hough_bins",
            c.hough_bins.is_power_of_two(),
            "must be a power of two",
        )?;
        v.range("capacity.map_voxels", c.map_voxels as f64, 16.0, 64e6)?;
        let p = &self.preprocess;
        v.range("preprocess.min_range", p.min_range, 0.0, 1e4)?;
        v.range("preprocess.max_range", p.max_range, 0.1, 1e4)?;
        v.check(
            "preprocess.max_range",
            p.max_range > p.min_range,
            "must be greater than preprocess.min_range",
        )?;
        v.range("preprocess.voxel_size", p.voxel_size, 0.01, 10.0)?;
        let h = &self.hough;
        v.range("hough.rot_bin", h.rot_bin, 1e-5, 1.0)?;
        v.range("hough.trans_bin", h.trans_bin, 1e-4, 10.0)?;
        v.range("hough.global_rot_bin", h.global_rot_bin, 1e-5, 1.0)?;
        v.range("hough.global_trans_bin", h.global_trans_bin, 1e-4, 10.0)?;
        v.range("hough.global_min_edge", h.global_min_edge, 0.0, 1000.0)?;
        v.range("hough.prior_coarse_beyond", h.prior_coarse_beyond, 0.0, 1e6)?;
        v.range(
            "hough.prior_coarse_triplets",
            h.prior_coarse_triplets as f64,
            0.0,
            1e9,
        )?;
        v.range("hough.threads", h.threads as f64, 1.0, 256.0)?;
        v.range("hough.triplets", h.triplets as f64, 0.0, 1e9)?;
        v.range("hough.prior_triplets", h.prior_triplets as f64, 0.0, 1e9)?;
        v.range("hough.tuple_tolerance", h.tuple_tolerance, 0.01, 100.0)?;
        v.range("hough.min_edge", h.min_edge, 0.0, 1000.0)?;
        v.range("hough.smooth_sigma", h.smooth_sigma, 0.05, 10.0)?;
        v.range(
            "hough.smooth_candidates",
            h.smooth_candidates as f64,
            1.0,
            c.hough_bins as f64,
        )?;
        v.range("hough.inlier_radius", h.inlier_radius as f64, 0.0, 100.0)?;
        v.range(
            "hough.second_peak_radius",
            h.second_peak_radius as f64,
            1.0,
            100.0,
        )?;
        let r = &self.refine;
        v.range(
            "refine.refit_iterations",
            r.refit_iterations as f64,
            0.0,
            100.0,
        )?;
        v.range("refine.refit_threshold", r.refit_threshold, 0.01, 100.0)?;
        let i = &self.icp;
        v.range("icp.max_iterations", i.max_iterations as f64, 1.0, 1000.0)?;
        v.range("icp.max_distance", i.max_distance, 0.01, 100.0)?;
        v.range("icp.kernel", i.kernel, 1e-4, 100.0)?;
        v.range("icp.min_rot_step", i.min_rot_step, 0.0, 1.0)?;
        v.range("icp.min_trans_step", i.min_trans_step, 0.0, 10.0)?;
        v.range("icp.max_points", i.max_points as f64, 6.0, 16e6)?;
        v.range(
            "icp.points_per_voxel",
            i.points_per_voxel as f64,
            1.0,
            1000.0,
        )?;
        let f = &self.features;
        v.range("features.normal_radius", f.normal_radius, 0.5, 20.0)?;
        v.range("features.fpfh_radius", f.fpfh_radius, 0.5, 50.0)?;
        v.range("features.keypoint_voxel", f.keypoint_voxel, 1.0, 50.0)?;
        // Every grid over a cropped cloud (voxels, normal and FPFH neighbour grids; the
        // keypoint grid and the prior gate are coarser) stays inside the voxel key range
        // (`table::VoxelKey::LIMIT`, 1048574 cells), so no cropped point is ever rejected.
        let min_cell = p.voxel_size * f.normal_radius.min(f.fpfh_radius).min(1.0);
        v.check(
            "preprocess.max_range",
            p.max_range / min_cell <= 1e6,
            "must be at most 1e6 x the smallest grid cell \
             (preprocess.voxel_size x min(1, features.normal_radius, features.fpfh_radius))",
        )?;
        v.range(
            "features.max_keypoint_normal_z",
            f.max_keypoint_normal_z,
            0.0,
            1.0,
        )?;
        v.range("features.keypoint_count", f.keypoint_count as f64, 3.0, 4e6)?;
        let m = &self.matching;
        v.range("matching.prior_radius", m.prior_radius, 0.5, 1000.0)?;
        v.range(
            "matching.prior_radius_per_m",
            m.prior_radius_per_m,
            0.0,
            10.0,
        )?;
        let o = &self.odometry;
        v.range("odometry.min_points", o.min_points as f64, 3.0, 16e6)?;
        v.range("odometry.min_peak_votes", o.min_peak_votes as f64, 1.0, 1e9)?;
        v.range(
            "odometry.min_icp_inlier_ratio",
            o.min_icp_inlier_ratio,
            0.0,
            1.0,
        )?;
        v.range("odometry.max_icp_residual", o.max_icp_residual, 1e-4, 100.0)?;
        v.range(
            "odometry.max_prior_deviation",
            o.max_prior_deviation,
            1e-3,
            1e3,
        )?;
        v.range("odometry.map_radius", o.map_radius, 1.0, 1e4)?;
        v.range(
            "odometry.map_points_per_voxel",
            o.map_points_per_voxel as f64,
            1.0,
            1e4,
        )?;
        v.range("odometry.map_voxel_size", o.map_voxel_size, 0.01, 100.0)?;
        v.range("odometry.icp_max_distance", o.icp_max_distance, 1e-3, 100.0)?;
        v.range("odometry.icp_kernel", o.icp_kernel, 1e-4, 100.0)?;
        v.range(
            "odometry.icp_max_iterations",
            o.icp_max_iterations as f64,
            1.0,
            1e4,
        )?;
        v.range(
            "odometry.icp_max_points",
            o.icp_max_points as f64,
            6.0,
            16e6,
        )?;
        v.range("odometry.degeneracy_ratio", o.degeneracy_ratio, 0.0, 1.0)?;
        let i = &self.ipc;
        v.check(
            "ipc.prefix",
            !i.prefix.is_empty() && i.prefix.len() <= 200 && !i.prefix.ends_with('/'),
            "must be 1-200 characters, not ending in `/`",
        )?;
        v.range(
            "ipc.subscriber_buffer",
            i.subscriber_buffer as f64,
            1.0,
            64.0,
        )?;
        v.range("ipc.max_subscribers", i.max_subscribers as f64, 1.0, 64.0)?;
        v.range("ipc.max_publishers", i.max_publishers as f64, 1.0, 64.0)?;
        v.range("ipc.publisher_loans", i.publisher_loans as f64, 1.0, 64.0)?;
        v.range("ipc.pose_buffer", i.pose_buffer as f64, 1.0, 65536.0)?;
        v.range(
            "ipc.max_pose_subscribers",
            i.max_pose_subscribers as f64,
            1.0,
            64.0,
        )?;
        Ok(())
    }
}

/// Small helper so each range check is one line and names its key.
pub struct Validator {
    pub origin: PathBuf,
}

impl Validator {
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
    pub fn range(&mut self, key: &str, value: f64, lo: f64, hi: f64) -> Result<()> {
        let ok = value.is_finite() && value >= lo && value <= hi;
        self.check(key, ok, &format!("{value} is out of range [{lo}, {hi}]"))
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
    fn out_of_range_is_named() {
        let err = Config::from_toml("[hough]\nrot_bin = -1.0\n", Path::new("y.toml")).unwrap_err();
        let s = err.to_string();
        assert!(s.contains("y.toml") && s.contains("hough.rot_bin"), "{s}");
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
    fn shipped_kitti_config_equals_defaults() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/kitti.toml");
        assert_eq!(Config::from_file(path).unwrap(), Config::default());
    }
}
