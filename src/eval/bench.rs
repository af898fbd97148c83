//! Latency, memory and allocation benchmark of [`Odometry::push`] (`houghlo bench`).
//!
//! The measurement is built to be honest on a small computer:
//! - every sweep is loaded into memory first ([`Sweeps::load`] from any
//!   [`SweepSource`]), so disk reads and ray casting are not in the latency;
//! - only `push` is timed; per-stage times come from [`PoseEstimate::stages`];
//! - the odometry runs its parallel stages on its registration workspace's rayon pool of
//!   `threads` threads: [`run`] sets that from [`Options::threads`] and then counts
//!   the pool's threads in `/proc/self/task` (names `houghlo-reg-*`), failing when the count
//!   differs;
//! - allocations are counted around each `push` only (the [`crate::eval::alloc`] counters, when
//!   the binary installs [`crate::eval::alloc::CountingAlloc`]), after `warmup` sweeps;
//! - RSS (`VmRSS`, `VmHWM` from `/proc/self/status`) is sampled every
//!   [`Options::rss_every`] sweeps, outside the timed and counted windows.

use std::path::Path;
use std::time::Instant;

use nalgebra::Matrix4;

use crate::error::{Error, Result};
use crate::eval::alloc;
use crate::eval::metric::{self as eval, Metrics};
use crate::io::kitti;
use crate::io::source::SweepSource;
use crate::odometry::record::{Percentiles, StatusCounts};
use crate::odometry::{Odometry, PoseEstimate};
use crate::{Config, RawPoint, Sweep};

/// Latency budget of a 10 Hz sensor (ms).
pub const BUDGET_MS: f64 = 100.0;

/// Sweeps held in memory, with their stamps and (when known) cam0 ground truth.
pub struct Sweeps {
    /// What was loaded, for the report ("kitti 00 frames 0..3", "sim urban ...").
    pub source: String,
    pub points: Vec<Vec<RawPoint>>,
    /// Per-point times of each sweep (empty when the source has none).
    pub times: Vec<Vec<f32>>,
    pub stamps_ns: Vec<u64>,
    /// Ground truth (cam0 convention, first = identity) of the same sweeps.
    pub gt_cam: Option<Vec<Matrix4<f64>>>,
    /// velodyne -> cam0 of the sequence.
    pub tr: Matrix4<f64>,
    /// Sweeps cut to `capacity.max_points`.
    pub truncated: usize,
}

impl Sweeps {
    /// Reads every frame of `src` into memory, each cut to `max_points` (as the odometry's
    /// sweep buffer would cut it).
    pub fn load(src: &mut dyn SweepSource, max_points: usize) -> Result<Sweeps> {
        if src.is_empty() {
            return Err(Error::Input(format!("{}: no frames", src.describe())));
        }
        let n = src.len();
        let mut buf = vec![[0.0f32; 4]; max_points];
        let mut tbuf = vec![0.0f32; max_points];
        let mut points = Vec::with_capacity(n);
        let mut times = Vec::with_capacity(n);
        let mut truncated = 0;
        for i in 0..n {
            let filled = src.fill(i, &mut buf)?;
            truncated += usize::from(filled.truncated > 0);
            points.push(buf[..filled.kept].to_vec());
            let k = src.fill_times(i, &mut tbuf)?.unwrap_or(0);
            times.push(tbuf[..k].to_vec());
        }
        Ok(Sweeps {
            source: src.describe(),
            points,
            times,
            stamps_ns: (0..n).map(|i| src.stamp_ns(i)).collect(),
            gt_cam: (0..n).map(|i| src.gt_cam(i)).collect(),
            tr: src.tr(),
            truncated,
        })
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Mean points per sweep.
    pub fn mean_points(&self) -> f64 {
        let n: usize = self.points.iter().map(Vec::len).sum();
        n as f64 / self.len().max(1) as f64
    }
}

/// How to run the benchmark.
#[derive(Clone, Copy, Debug)]
pub struct Options {
    /// Threads of the odometry's pool (sets `threads`).
    pub threads: usize,
    /// Sweeps pushed before latency and allocations are recorded.
    pub warmup: usize,
    /// Sample RSS every this many sweeps (and after the last).
    pub rss_every: usize,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            threads: 2,
            warmup: 5,
            rss_every: 100,
        }
    }
}

/// Resident memory of the process (MB, 10^6 bytes).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Rss {
    /// Sweeps pushed when sampled.
    pub sweep: usize,
    /// `VmRSS`: resident now.
    pub rss_mb: f64,
    /// `VmHWM`: peak resident so far.
    pub hwm_mb: f64,
}

/// Reads `VmRSS` and `VmHWM` of this process. Allocates (call outside measured windows).
pub fn rss(sweep: usize) -> Result<Rss> {
    let path = Path::new("/proc/self/status");
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let field = |name: &str| -> Result<f64> {
        let line = text
            .lines()
            .find(|l| l.starts_with(name))
            .ok_or_else(|| Error::format(path, None, format!("no {name} line")))?;
        let kb: f64 = line[name.len()..]
            .trim()
            .trim_end_matches("kB")
            .trim()
            .parse()
            .map_err(|e| Error::format(path, None, format!("{name}: {e}")))?;
        Ok(kb * 1024.0 / 1e6)
    };
    Ok(Rss {
        sweep,
        rss_mb: field("VmRSS:")?,
        hwm_mb: field("VmHWM:")?,
    })
}

/// Names of this process's threads (`/proc/self/task/*/comm`).
pub fn thread_names() -> Result<Vec<String>> {
    let dir = Path::new("/proc/self/task");
    let mut names = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))? {
        let comm = entry.map_err(|e| Error::io(dir, e))?.path().join("comm");
        // A thread may exit between the listing and the read: skip it.
        if let Ok(s) = std::fs::read_to_string(&comm) {
            names.push(s.trim().to_string());
        }
    }
    Ok(names)
}

/// Prefix of the registration pool's thread names (see `Registration::new`).
const POOL_THREAD_PREFIX: &str = "houghlo-reg-";

/// Percentiles of each stage (ms) over the measured sweeps.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct StagePercentiles {
    /// Deskew of raw sweeps (both passes; 0 for compensated sweeps).
    pub deskew: Percentiles,
    pub prepare: Percentiles,
    pub vote: Percentiles,
    pub icp: Percentiles,
    pub map: Percentiles,
    /// The stages' steps (see [`StageTimes`](crate::odometry::StageTimes)).
    pub sub: SubPercentiles,
}

/// Percentiles of the stages' steps: prepare's (ms), the votes' (ms) and ICP's counts.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct SubPercentiles {
    pub voxel: Percentiles,
    pub normals: Percentiles,
    pub keypoints: Percentiles,
    pub spfh: Percentiles,
    pub fpfh: Percentiles,
    pub matching: Percentiles,
    pub voting: Percentiles,
    pub refit: Percentiles,
    /// ICP runs, Gauss-Newton iterations, accumulations that searched the map and the
    /// source points searched (the rest reused their correspondence) per sweep.
    pub icp_runs: Percentiles,
    pub icp_iterations: Percentiles,
    pub icp_searches: Percentiles,
    pub icp_searched_points: Percentiles,
    /// Voxelised points, keypoints (described sweeps only) and correspondences (voted
    /// sweeps only) per sweep.
    pub voxel_count: Percentiles,
    pub keypoint_count: Percentiles,
    pub correspondence_count: Percentiles,
}

/// Everything one benchmark run measured. Its JSON form is the contract of
/// `houghlo bench --json`.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Report {
    pub source: String,
    /// Sweeps measured (after warm-up).
    pub sweeps: usize,
    pub warmup: usize,
    /// Threads of the odometry's pool, verified in `/proc/self/task`.
    pub threads: usize,
    /// All thread names of the process after the run (main, pool, anything else).
    pub process_threads: Vec<String>,
    pub mean_points: f64,
    /// End-to-end `push` latency (ms), measured around the call.
    pub latency_ms: Percentiles,
    pub latency_mean_ms: f64,
    /// Measured sweeps a Hough vote ran for (all of them with `odometry.vote = "always"`),
    /// and the push latency (ms) of those and of the others (tracked by ICP alone).
    pub voted_sweeps: usize,
    pub latency_voted_ms: Percentiles,
    pub latency_tracked_ms: Percentiles,
    pub stages_ms: StagePercentiles,
    /// Measured sweeps / total time in `push` (back-to-back throughput).
    pub sweeps_per_s: f64,
    pub budget_ms: f64,
    /// Fraction of measured sweeps slower than `budget_ms`.
    pub over_budget: f64,
    /// `VmHWM` at the end (includes the preloaded sweeps, see `rss_after_load_mb`).
    pub peak_rss_mb: f64,
    /// `VmRSS` after loading the sweeps, before the odometry existed.
    pub rss_after_load_mb: f64,
    /// RSS every `rss_every` sweeps (flatness check).
    pub rss_curve: Vec<Rss>,
    /// `null` when the counting allocator is not installed in this process.
    pub allocs_per_sweep: Option<f64>,
    pub alloc_bytes_per_sweep: Option<f64>,
    /// Allocations inside `push` over all measured sweeps.
    pub allocs_total: Option<u64>,
    /// Measured sweeps whose `push` allocated at least once.
    pub sweeps_allocating: Option<usize>,
    /// Index of the first measured sweep whose `push` allocated (to reproduce it).
    pub first_allocating_sweep: Option<usize>,
    pub status_counts: StatusCounts,
    /// KITTI metric of all pushed sweeps when ground truth exists.
    pub metrics: Option<Metrics>,
}

/// Pushes every sweep of `data` through a new [`Odometry`] built from `cfg` with
/// `threads = opts.threads` and measures it (see the module documentation).
pub fn run(cfg: &Config, data: &Sweeps, opts: &Options) -> Result<Report> {
    if opts.threads == 0 {
        return Err(Error::Input("--threads must be at least 1".into()));
    }
    if data.len() <= opts.warmup {
        return Err(Error::Input(format!(
            "{} sweeps but {} warm-up sweeps: nothing left to measure",
            data.len(),
            opts.warmup
        )));
    }
    let rss_after_load = rss(0)?;
    let mut cfg = cfg.clone();
    cfg.threads = opts.threads;
    let mut odo = Odometry::new(&cfg)?;
    let counting = alloc::is_installed();

    let n = data.len();
    let measured = n - opts.warmup;
    let mut estimates: Vec<PoseEstimate> = Vec::with_capacity(n);
    let mut latency = Vec::with_capacity(measured);
    let mut allocs_total = 0u64;
    let mut bytes_total = 0u64;
    let mut sweeps_allocating = 0usize;
    let mut first_allocating = None;
    let rss_every = opts.rss_every.max(1);
    let mut rss_curve = Vec::with_capacity(n / rss_every + 2);
    // The loop runs on the odometry's pool: `push` then hands no job across threads, so a
    // steady-state sweep allocates nothing (see `Odometry::push`).
    let pool = odo.pool();
    pool.install(|| -> Result<()> {
        for i in 0..n {
            let sweep = Sweep::new(i as u64, data.stamps_ns[i], &data.points[i]);
            let sweep = match &data.times[i] {
                t if t.is_empty() => sweep,
                t => sweep.with_times(t),
            };
            let a0 = alloc::snapshot();
            let t0 = Instant::now();
            let est = odo.push(&sweep);
            let dt = t0.elapsed().as_secs_f64() * 1e3;
            let da = alloc::snapshot().since(&a0);
            // `estimates` has its capacity: this push allocates nothing.
            estimates.push(est);
            if i >= opts.warmup {
                latency.push(dt);
                allocs_total += da.allocs;
                bytes_total += da.bytes;
                if da.allocs > 0 {
                    sweeps_allocating += 1;
                    first_allocating.get_or_insert(i);
                }
            }
            if i == 0 {
                verify_pool(opts.threads)?;
            }
            if (i + 1) % rss_every == 0 || i + 1 == n {
                rss_curve.push(rss(i + 1)?);
            }
        }
        Ok(())
    })?;
    let process_threads = thread_names()?;
    let peak = rss(n)?;

    let m = &estimates[opts.warmup..];
    let stage = |f: fn(&PoseEstimate) -> f64| Percentiles::of(&m.iter().map(f).collect::<Vec<_>>());
    let total_ms: f64 = latency.iter().sum();
    let metrics = match &data.gt_cam {
        Some(gt) => {
            let est_cam: Vec<_> = estimates
                .iter()
                .map(|e| kitti::velo_to_cam(&e.pose.to_homogeneous(), &data.tr))
                .collect();
            Some(eval::evaluate(gt, &est_cam)?)
        }
        None => None,
    };
    // Counts that only some sweeps have (a tracked sweep has no keypoints).
    let nonzero = |f: fn(&PoseEstimate) -> u32| {
        let v: Vec<f64> = m.iter().map(f).filter(|&c| c > 0).map(f64::from).collect();
        Percentiles::of(&v)
    };
    let per = |x: u64| counting.then(|| x as f64 / measured as f64);
    let push_where = |voted: bool| {
        let v = m
            .iter()
            .zip(&latency)
            .filter(|(e, _)| e.health.voted == voted);
        Percentiles::of(&v.map(|(_, &t)| t).collect::<Vec<_>>())
    };
    Ok(Report {
        source: data.source.clone(),
        sweeps: measured,
        warmup: opts.warmup,
        threads: opts.threads,
        process_threads,
        mean_points: data.mean_points(),
        latency_ms: Percentiles::of(&latency),
        latency_mean_ms: total_ms / measured as f64,
        voted_sweeps: m.iter().filter(|e| e.health.voted).count(),
        latency_voted_ms: push_where(true),
        latency_tracked_ms: push_where(false),
        stages_ms: StagePercentiles {
            deskew: stage(|e| e.stages.deskew_ms),
            prepare: stage(|e| e.stages.prepare_ms),
            vote: stage(|e| e.stages.vote_ms),
            icp: stage(|e| e.stages.icp_ms),
            map: stage(|e| e.stages.map_ms),
            sub: SubPercentiles {
                voxel: stage(|e| e.stages.voxel_ms),
                normals: stage(|e| e.stages.normals_ms),
                keypoints: stage(|e| e.stages.keypoints_ms),
                spfh: stage(|e| e.stages.spfh_ms),
                fpfh: stage(|e| e.stages.fpfh_ms),
                matching: stage(|e| e.stages.matching_ms),
                voting: stage(|e| e.stages.voting_ms),
                refit: stage(|e| e.stages.refit_ms),
                icp_runs: stage(|e| e.stages.icp_runs as f64),
                icp_iterations: stage(|e| e.stages.icp_iterations as f64),
                icp_searches: stage(|e| e.stages.icp_searches as f64),
                icp_searched_points: stage(|e| e.stages.icp_searched_points as f64),
                voxel_count: stage(|e| e.health.points as f64),
                keypoint_count: nonzero(|e| e.stages.keypoints),
                correspondence_count: nonzero(|e| e.stages.correspondences),
            },
        },
        sweeps_per_s: measured as f64 / (total_ms / 1e3),
        budget_ms: BUDGET_MS,
        over_budget: latency.iter().filter(|&&t| t > BUDGET_MS).count() as f64 / measured as f64,
        peak_rss_mb: peak.hwm_mb,
        rss_after_load_mb: rss_after_load.rss_mb,
        rss_curve,
        allocs_per_sweep: per(allocs_total),
        alloc_bytes_per_sweep: per(bytes_total),
        allocs_total: counting.then_some(allocs_total),
        sweeps_allocating: counting.then_some(sweeps_allocating),
        first_allocating_sweep: first_allocating,
        status_counts: StatusCounts::of(&estimates),
        metrics,
    })
}

/// Fails unless exactly `threads` threads of the registration pool (the odometry's) exist
/// (rayon starts them when the pool is built; checked after the first `push`).
fn verify_pool(threads: usize) -> Result<()> {
    let names = thread_names()?;
    let pool = names
        .iter()
        .filter(|n| n.starts_with(POOL_THREAD_PREFIX))
        .count();
    if pool != threads {
        return Err(Error::Mismatch(format!(
            "asked for {threads} odometry threads but the process has {pool} \
             {POOL_THREAD_PREFIX}* threads (all threads: {names:?})"
        )));
    }
    Ok(())
}

impl Report {
    /// The JSON object of `houghlo bench --json`.
    pub fn json(&self) -> Result<String> {
        serde_json::to_string(self)
            .map_err(|e| Error::Input(format!("serialising the bench report: {e}")))
    }

    /// Human-readable table.
    pub fn table(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let _ = writeln!(s, "{}", self.source);
        let _ = writeln!(
            s,
            "{} sweeps measured after {} warm-up, {:.0} points/sweep, {} odometry threads \
             (verified); process threads: {}",
            self.sweeps,
            self.warmup,
            self.mean_points,
            self.threads,
            self.process_threads.len()
        );
        let _ = writeln!(
            s,
            "{:<12} {:>8} {:>8} {:>8} {:>8}",
            "stage (ms)", "p50", "p95", "p99", "max"
        );
        let mut row = |name: &str, p: &Percentiles| {
            let _ = writeln!(
                s,
                "{name:<12} {:>8.2} {:>8.2} {:>8.2} {:>8.2}",
                p.p50, p.p95, p.p99, p.max
            );
        };
        let (st, sub) = (&self.stages_ms, &self.stages_ms.sub);
        row("deskew", &st.deskew);
        row("prepare", &st.prepare);
        row("  voxel", &sub.voxel);
        row("  normals", &sub.normals);
        row("  keypoints", &sub.keypoints);
        row("  spfh", &sub.spfh);
        row("  fpfh", &sub.fpfh);
        row("vote", &st.vote);
        row("  matching", &sub.matching);
        row("  voting", &sub.voting);
        row("  refit", &sub.refit);
        row("icp", &st.icp);
        row("  runs #", &sub.icp_runs);
        row("  iters #", &sub.icp_iterations);
        row("  searches #", &sub.icp_searches);
        let k = |p: &Percentiles| Percentiles {
            p50: p.p50 / 1e3,
            p95: p.p95 / 1e3,
            p99: p.p99 / 1e3,
            max: p.max / 1e3,
        };
        row("  searched k#", &k(&sub.icp_searched_points));
        row("map", &st.map);
        row("push total", &self.latency_ms);
        let tracked = self.sweeps - self.voted_sweeps;
        if self.voted_sweeps > 0 {
            row(
                &format!("  voted ({})", self.voted_sweeps),
                &self.latency_voted_ms,
            );
        }
        if tracked > 0 {
            row(&format!("  tracked ({tracked})"), &self.latency_tracked_ms);
        }
        row("voxels k#", &k(&sub.voxel_count));
        row("keypoints k#", &k(&sub.keypoint_count));
        row("matches k#", &k(&sub.correspondence_count));
        let _ = writeln!(
            s,
            "mean {:.2} ms, {:.1} sweeps/s, {:.1} % of sweeps over the {:.0} ms budget",
            self.latency_mean_ms,
            self.sweeps_per_s,
            100.0 * self.over_budget,
            self.budget_ms
        );
        let first = self.rss_curve.first().map_or(0.0, |r| r.rss_mb);
        let last = self.rss_curve.last().map_or(0.0, |r| r.rss_mb);
        let _ = writeln!(
            s,
            "peak RSS {:.1} MB (after loading the sweeps: {:.1} MB); RSS {:.1} -> {:.1} MB \
             over the run ({} samples)",
            self.peak_rss_mb,
            self.rss_after_load_mb,
            first,
            last,
            self.rss_curve.len()
        );
        match (self.allocs_per_sweep, self.alloc_bytes_per_sweep) {
            (Some(a), Some(b)) => {
                let _ = writeln!(
                    s,
                    "allocations per sweep after warm-up: {a:.3} ({b:.0} bytes; {} of {} \
                     sweeps allocated)",
                    self.sweeps_allocating.unwrap_or(0),
                    self.sweeps
                );
            }
            _ => {
                let _ = writeln!(s, "allocations: not counted (no counting allocator)");
            }
        }
        let c = &self.status_counts;
        let _ = writeln!(
            s,
            "status: {} ok, {} recovered, {} degenerate, {} fallback",
            c.ok, c.recovered, c.degenerate, c.fallback
        );
        if let Some(m) = &self.metrics {
            s.push_str(&m.table());
        }
        s
    }
}

/// Heap that one capacity key costs in an [`Odometry`] (see [`memory`]).
#[derive(Clone, Debug, serde::Serialize)]
pub struct CapacityCost {
    /// The config key (`capacity.*`).
    pub key: &'static str,
    pub value: usize,
    /// Measured slope: extra live heap per unit of the key (bytes).
    pub bytes_per_unit: f64,
    /// `bytes_per_unit * value` (MB, 10^6 bytes).
    pub mb: f64,
}

/// Heap of an [`Odometry`] split by capacity key; the JSON of `houghlo bench --memory`.
#[derive(Clone, Debug, serde::Serialize)]
pub struct MemoryReport {
    /// Live heap kept by `Odometry::new` with the given config (MB).
    pub total_mb: f64,
    pub keys: Vec<CapacityCost>,
    /// What no key explains (thread pool, small fixed tables), MB.
    pub fixed_mb: f64,
    /// A caller's buffer for one raw sweep (`capacity.max_points` x 16 B), MB: replay and
    /// the IPC tracker hold one; the shared memory of `[ipc]` is in addition.
    pub sweep_buffer_mb: f64,
    /// [`Config::heap_estimate`] (the odometry and the sweep buffer), MB: what the heap
    /// budget `capacity.max_heap_mb` is checked against.
    pub estimate_mb: f64,
    /// The budget (`capacity.max_heap_mb`, or half the machine's memory), MB.
    pub budget_mb: f64,
}

/// A `capacity.*` key: its name, how to read it and how to set it.
type CapacityKey = (&'static str, fn(&Config) -> usize, fn(&mut Config, usize));

const CAPACITY_KEYS: [CapacityKey; 7] = [
    (
        "max_points",
        |c| c.capacity.max_points,
        |c, v| c.capacity.max_points = v,
    ),
    (
        "max_voxels",
        |c| c.capacity.max_voxels,
        |c, v| c.capacity.max_voxels = v,
    ),
    (
        "max_correspondences",
        |c| c.capacity.max_correspondences,
        |c, v| c.capacity.max_correspondences = v,
    ),
    (
        "max_triplets",
        |c| c.capacity.max_triplets,
        |c, v| c.capacity.max_triplets = v,
    ),
    (
        "hough_bins",
        |c| c.capacity.hough_bins,
        |c, v| c.capacity.hough_bins = v,
    ),
    (
        "map_voxels",
        |c| c.capacity.map_voxels,
        |c, v| c.capacity.map_voxels = v,
    ),
    (
        "graph_edges",
        |c| c.capacity.graph_edges,
        |c, v| c.capacity.graph_edges = v,
    ),
];

/// Live heap kept by `Odometry::new(cfg)` (bytes).
fn odometry_heap(cfg: &Config) -> Result<f64> {
    let before = alloc::live_bytes();
    let odo = Odometry::new(cfg)?;
    let kept = alloc::live_bytes().wrapping_sub(before) as i64;
    drop(odo);
    Ok(kept as f64)
}

/// Measures what each `capacity.*` key costs: the live heap of `Odometry::new` with the
/// config as given, and with each key doubled in turn (the slope is the cost per unit; all
/// buffers are sized once at construction, so this is the whole steady-state heap). Needs
/// the counting allocator ([`alloc::CountingAlloc`]) installed.
pub fn memory(cfg: &Config) -> Result<MemoryReport> {
    if !alloc::is_installed() {
        return Err(Error::Input(
            "the counting allocator is not installed in this process".into(),
        ));
    }
    let base = odometry_heap(cfg)?;
    let mut keys = Vec::with_capacity(CAPACITY_KEYS.len());
    for (key, get, set) in CAPACITY_KEYS {
        let value = get(cfg);
        let mut c = cfg.clone();
        set(&mut c, 2 * value);
        let per = (odometry_heap(&c)? - base) / value as f64;
        keys.push(CapacityCost {
            key,
            value,
            bytes_per_unit: per,
            mb: per * value as f64 / 1e6,
        });
    }
    let explained: f64 = keys.iter().map(|k| k.mb).sum();
    Ok(MemoryReport {
        total_mb: base / 1e6,
        fixed_mb: base / 1e6 - explained,
        keys,
        sweep_buffer_mb: (cfg.capacity.max_points * std::mem::size_of::<RawPoint>()) as f64 / 1e6,
        estimate_mb: cfg.heap_estimate().total / 1e6,
        budget_mb: cfg.heap_budget() / 1e6,
    })
}

impl MemoryReport {
    pub fn json(&self) -> Result<String> {
        serde_json::to_string(self).map_err(|e| Error::Input(format!("JSON: {e}")))
    }

    pub fn table(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "{:<32} {:>10} {:>12} {:>9}",
            "key", "value", "bytes/unit", "MB"
        );
        for k in &self.keys {
            let _ = writeln!(
                s,
                "{:<32} {:>10} {:>12.1} {:>9.2}",
                format!("capacity.{}", k.key),
                k.value,
                k.bytes_per_unit,
                k.mb
            );
        }
        let _ = writeln!(
            s,
            "{:<32} {:>10} {:>12} {:>9.2}",
            "fixed", "", "", self.fixed_mb
        );
        let _ = writeln!(
            s,
            "{:<32} {:>10} {:>12} {:>9.2}",
            "Odometry heap (total)", "", "", self.total_mb
        );
        let _ = writeln!(
            s,
            "plus one raw sweep buffer in the caller (replay, IPC tracker): {:.2} MB",
            self.sweep_buffer_mb
        );
        let _ = writeln!(
            s,
            "estimate checked against the heap budget: {:.2} MB of {:.0} MB (capacity.max_heap_mb)",
            self.estimate_mb, self.budget_mb
        );
        s
    }
}
