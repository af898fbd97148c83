//! `houghlo recall`: global registration (no prior) on KITTI-protocol pairs of simulated
//! sweeps along the real trajectories: recall, errors, time per pair, ablation rows. The
//! measuring lives in `houghlo::recall`; this only parses arguments and prints.

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;
use houghlo::hough::RefineMode;
use houghlo::recall::{self, Options, Sequence};
use houghlo::sim::ScenePreset;

use super::args::{ConfigArg, JsonArg};

#[derive(clap::Args)]
pub struct Args {
    /// Directory of KITTI ground-truth trajectories (`poses/XX.txt`, `calib_00-02.txt`),
    /// as `../shared/data/kitti-trajectories`.
    #[arg(long)]
    pub trajectories: PathBuf,
    /// Sequences to draw pairs from.
    #[arg(long, value_delimiter = ',', default_value = "00,01,02,03,04,05,06,07")]
    pub seqs: Vec<String>,
    /// Least distance between the two sweeps of a pair (m).
    #[arg(long, default_value_t = 10.0, value_parser = super::args::finite_f64)]
    pub min_dist: f64,
    /// At most this many pairs per sequence, evenly spread (all protocol pairs when omitted).
    #[arg(long)]
    pub pairs_per_seq: Option<usize>,
    /// Only the first N frames of each trajectory.
    #[arg(long)]
    pub frames: Option<usize>,
    /// Scene around the route.
    #[arg(long, visible_alias = "scene", value_enum, default_value_t = ScenePreset::Urban)]
    pub preset: ScenePreset,
    /// Moving cars in the simulated traffic lane (as `simulate --dynamic`).
    #[arg(long, default_value_t = 0)]
    pub dynamic: usize,
    /// Simulator seed (scene and noise).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Threads of the registration pool (verified). Overrides the config's `threads` when
    /// given; default: the config's (2).
    #[arg(long)]
    pub threads: Option<usize>,
    #[command(flatten)]
    pub config: ConfigArg,
    /// How the Hough bins are scored before the peak (sets `hough.refine`).
    #[arg(long, value_enum, value_name = "MODE")]
    pub refine: Option<RefineMode>,
    /// Also measure per pair the correspondences against the truth (inlier ratio within 2
    /// voxels) and where the truth fell in the Hough table (JSON: `diagnostics`).
    #[arg(long)]
    pub diagnose: bool,
    /// Also write one CSV row per pair here.
    #[arg(long)]
    pub csv: Option<PathBuf>,
    #[command(flatten)]
    pub json: JsonArg,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    if let Some(csv) = &a.csv {
        super::paths::Paths::new()
            .input("--trajectories", Some(&a.trajectories))
            .input("--config", a.config.config.as_deref())
            .file("--csv", csv)?;
        houghlo::atomic::check_writable(csv)?;
    }
    let mut cfg = a.config.load()?;
    super::args::apply_refine(&mut cfg, a.refine, &a.config);
    super::args::apply_threads(&mut cfg, a.threads, &a.config);
    let seqs = Sequence::from_dir(&a.trajectories, &a.seqs)?;
    let opts = Options {
        min_dist: a.min_dist,
        pairs_per_seq: a.pairs_per_seq,
        frames: a.frames,
        preset: a.preset,
        dynamic: a.dynamic,
        seed: a.seed,
        threads: cfg.threads,
        diagnose: a.diagnose,
    };
    // The pairs are drawn sequence by sequence, so their number is not known up front: a
    // counter with the rate and the last pair (hidden when stderr is not a terminal).
    let bar = indicatif::ProgressBar::no_length();
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} {pos} pairs registered  {per_sec}  {msg}",
        )
        .expect("static template is valid"),
    );
    let report = recall::run(&cfg, &seqs, &opts, |r| {
        bar.inc(1);
        bar.set_message(format!("last: {} {} -> {}", r.seq, r.source, r.target));
        tracing::info!(
            seq = %r.seq,
            source = r.source,
            target = r.target,
            distance_m = r.distance_m,
            rte_m = r.final_.rte_m,
            rre_deg = r.final_.rre_deg,
            ms = r.time_ms,
            "pair"
        );
    })?;
    bar.finish_and_clear();
    if let Some(path) = &a.csv {
        write_csv(path, &report).with_context(|| format!("writing {}", path.display()))?;
    }
    if a.json.json {
        println!("{}", report.json()?);
    } else {
        print!("{}", report.table());
    }
    Ok(())
}

/// Writes the CSV whole or not at all (an old file stays as it was on a failure).
fn write_csv(path: &std::path::Path, report: &recall::Report) -> anyhow::Result<()> {
    let mut file = houghlo::atomic::AtomicFile::create(path)?;
    let mut w = std::io::BufWriter::new(file.file());
    writeln!(
        w,
        "seq,source,target,distance_m,success,rte_m,rre_deg,refit_rte_m,refit_rre_deg,\
         bin_rte_m,bin_rre_deg,peak_triplets,peak_ratio,correspondences,inliers,time_ms,\
         prepare_ms,matching_ms,voting_ms,refit_ms,icp_ms"
    )?;
    for r in &report.records {
        writeln!(
            w,
            "{},{},{},{:.3},{},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{},{:.3},{},{},{:.2},{:.2},{:.2},{:.2},{:.2},{:.2}",
            r.seq,
            r.source,
            r.target,
            r.distance_m,
            r.final_.success as u8,
            r.final_.rte_m,
            r.final_.rre_deg,
            r.refit.rte_m,
            r.refit.rre_deg,
            r.bin_centre.rte_m,
            r.bin_centre.rre_deg,
            r.peak_triplets,
            r.peak_ratio,
            r.correspondences,
            r.inliers,
            r.time_ms,
            r.prepare_ms,
            r.matching_ms,
            r.voting_ms,
            r.refit_ms,
            r.icp_ms
        )?;
    }
    w.flush()?;
    drop(w);
    Ok(file.commit()?)
}
