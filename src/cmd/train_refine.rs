//! `houghlo train-refine --out FILE`: trains the learned Hough refinement on simulated
//! pairs along KITTI trajectories and writes its weights file. The training lives in
//! `houghlo::learned`; this parses arguments, reports progress and writes the file.

use std::path::PathBuf;

use anyhow::Context;
use houghlo::hough::RefineMode;
use houghlo::learned::{self, TrainOptions, TrainingRecord, WeightsFile};
use houghlo::recall::Sequence;
use houghlo::sim::ScenePreset;

use super::args::ConfigArg;

#[derive(clap::Args)]
pub struct Args {
    /// Weights file to write (the shipped one is configs/refine/learned.toml).
    #[arg(long)]
    pub out: PathBuf,
    /// Directory of KITTI ground-truth trajectories, as `../shared/data/kitti-trajectories`.
    #[arg(long)]
    pub trajectories: PathBuf,
    /// Training sequences (06-07 are kept for validation with `houghlo recall`).
    #[arg(long, value_delimiter = ',', default_value = "00,01,02,03,04,05")]
    pub seqs: Vec<String>,
    /// KITTI-protocol pairs at each of these least distances (m).
    #[arg(long, value_delimiter = ',', default_value = "10,20,25,30,35")]
    pub min_dists: Vec<f64>,
    /// Pairs per sequence and distance, evenly spread.
    #[arg(long, default_value_t = 12)]
    pub pairs_per_seq: usize,
    /// Scenes around the routes.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "urban,suburban"
    )]
    pub presets: Vec<ScenePreset>,
    /// Moving cars in the traffic lane.
    #[arg(long, default_value_t = 10)]
    pub dynamic: usize,
    /// Simulator seed of the training pairs.
    #[arg(long, default_value_t = 18)]
    pub seed: u64,
    #[arg(long, default_value_t = 400)]
    pub epochs: usize,
    #[arg(long, default_value_t = 0.05)]
    pub learning_rate: f64,
    #[arg(long, default_value_t = 1e-3)]
    pub l2: f64,
    /// Threads of the registration pool. Overrides the config's `threads` when given;
    /// default: the config's (2).
    #[arg(long)]
    pub threads: Option<usize>,
    #[command(flatten)]
    pub config: ConfigArg,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    super::paths::Paths::new()
        .input("--trajectories", Some(&a.trajectories))
        .input("--config", a.config.config.as_deref())
        .file("--out", &a.out)?;
    houghlo::atomic::check_writable(&a.out)?;
    anyhow::ensure!(a.threads != Some(0), "--threads must be at least 1");
    anyhow::ensure!(
        a.min_dists.iter().all(|d| d.is_finite() && *d > 0.0),
        "--min-dists must be positive finite distances"
    );
    let mut cfg = a.config.load()?;
    super::args::apply_threads(&mut cfg, a.threads, &a.config);
    // The table does not depend on the scoring; raw votes pick the candidates.
    cfg.hough.set_refine(RefineMode::None);
    let opts = TrainOptions {
        seqs: Sequence::from_dir(&a.trajectories, &a.seqs)?,
        min_dists: a.min_dists.clone(),
        pairs_per_seq: a.pairs_per_seq,
        presets: a.presets.clone(),
        dynamic: a.dynamic,
        sim_seed: a.seed,
    };
    let pairs = learned::collect(&cfg, &opts, |n| {
        if n % 20 == 0 {
            tracing::info!(pairs = n, "voted");
        }
    })?;
    let (w, loss) = learned::fit(&pairs, a.epochs, a.learning_rate, a.l2);
    let raw = houghlo::hough::LearnedScorer::raw_votes();
    let held = pairs.iter().filter(|p| p.iter().any(|s| s.1)).count();
    let names = |v: &[ScenePreset]| {
        v.iter()
            .map(|p| format!("{p:?}").to_lowercase())
            .collect::<Vec<_>>()
    };
    let record = TrainingRecord {
        command: std::env::args().skip(1).collect::<Vec<_>>().join(" "),
        seqs: a.seqs.clone(),
        min_dists: a.min_dists.clone(),
        pairs_per_seq: a.pairs_per_seq,
        presets: names(&a.presets),
        dynamic: a.dynamic,
        sim_seed: a.seed,
        epochs: a.epochs,
        learning_rate: a.learning_rate,
        l2: a.l2,
        pairs: pairs.len(),
        pairs_with_truth: held,
        samples: pairs.iter().map(Vec::len).sum(),
        loss,
        top1_raw_votes: learned::top1(&pairs, |x| raw.logit(x)),
        top1_learned: learned::top1(&pairs, |x| w.logit(x)),
    };
    let file = WeightsFile {
        features: houghlo::hough::LEARNED_FEATURES,
        weights: w.weights.to_vec(),
        training: record,
    };
    // Whole or not at all: a failed write leaves an existing weights file as it was.
    houghlo::atomic::write(&a.out, file.to_toml()?.as_bytes())
        .with_context(|| format!("writing {}", a.out.display()))?;
    let t = &file.training;
    println!(
        "{} pairs ({} with the truth among the candidates), {} samples; loss {:.4}; top-1 at \
         the truth: raw votes {:.1} %, learned {:.1} %; wrote {}",
        t.pairs,
        t.pairs_with_truth,
        t.samples,
        t.loss,
        100.0 * t.top1_raw_votes,
        100.0 * t.top1_learned,
        a.out.display()
    );
    Ok(())
}
