//! `houghlo register SOURCE TARGET`: registers two sweeps (KITTI `.bin`, `.ply` or `.pcd`)
//! by Hough voting and prints the transform mapping SOURCE points into the TARGET frame.
//!
//! Raw sweeps (`--deskew azimuth`): the pair is taken as consecutive, SOURCE one turn after
//! TARGET (the odometry's order), both deskewed with one constant velocity: `--motion` (the
//! sensor's motion over one turn), or, without it, the motion a first registration of the
//! raw sweeps measures, after which the deskewed pair is registered again.

use std::path::{Path, PathBuf};

use anyhow::Context;
use houghlo::deskew::{DeskewMode, Deskewer, PointTimes};
use houghlo::geometry::{Pose, from_row_major, rotvec, se3_log, to_row_major};
use houghlo::registration::{Evidence, Registration, RegistrationReport};
use houghlo::{Config, RawPoint};

use super::args::{ConfigArg, DeskewArg, JsonArg};

#[derive(clap::Args)]
pub struct Args {
    /// Source sweep (.bin KITTI velodyne, .ply or .pcd).
    source: PathBuf,
    /// Target sweep (.bin, .ply or .pcd).
    target: PathBuf,
    #[command(flatten)]
    config: ConfigArg,
    /// How the Hough bins are scored before the peak (sets `hough.refine`).
    #[arg(long, value_enum, value_name = "MODE")]
    refine: Option<houghlo::hough::RefineMode>,
    /// Predicted source -> target transform: 16 numbers, row-major 4x4.
    #[arg(long, num_args = 16, value_name = "F", allow_negative_numbers = true)]
    prior: Option<Vec<f64>>,
    /// `off` or `azimuth` (a pair is registered without per-point time, so `timestamps`
    /// and `auto` mean off here).
    #[command(flatten)]
    deskew: DeskewArg,
    /// With `--deskew azimuth`: the sensor's motion over one turn (the pose of SOURCE's
    /// sensor in TARGET's frame for consecutive sweeps), 16 numbers, row-major 4x4. Without
    /// it the raw pair's own registration gives it.
    #[arg(long, num_args = 16, value_name = "F", allow_negative_numbers = true)]
    motion: Option<Vec<f64>>,
    #[command(flatten)]
    json: JsonArg,
}

/// A rigid transform from 16 row-major numbers given with `flag`.
fn rigid(v: &[f64], flag: &str) -> anyhow::Result<Pose> {
    let a: [f64; 16] = v
        .try_into()
        .with_context(|| format!("{flag} needs exactly 16 numbers (row-major 4x4)"))?;
    from_row_major(&a).with_context(|| {
        format!("{flag} is not a rigid transform (rotation block must be orthonormal with det +1, last row 0 0 0 1)")
    })
}

/// How the pair was deskewed (the `deskew` object of `--json`).
#[derive(serde::Serialize)]
struct DeskewReport {
    mode: DeskewMode,
    /// "given" (`--motion`), "measured" (a first registration of the raw pair) or "none".
    motion: &'static str,
}

/// `src` and `tgt` moved to the frames of their stamps for a sensor moving by `motion` a
/// turn (`deskew.period` s).
fn deskew_pair(cfg: &Config, motion: &Pose, src: &mut [RawPoint], tgt: &mut [RawPoint]) {
    let d = &cfg.deskew;
    let velocity = se3_log(motion).scaled(1.0 / d.period);
    let times = PointTimes::Azimuth {
        spin: d.spin,
        period: d.period as f32,
    };
    let mut deskewer = Deskewer::new(d, 0);
    for points in [src, tgt] {
        let raw = points.to_vec();
        deskewer.apply(&velocity, times, &raw, points);
    }
}

fn read_points(path: &Path) -> anyhow::Result<Vec<RawPoint>> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    match ext.as_deref() {
        Some("ply") => Ok(houghlo::ply::read_ply(path)?),
        Some("bin") => Ok(houghlo::kitti::read_bin(path)?.0),
        Some("pcd") => Ok(houghlo::pcd::read_pcd(path)?.0),
        _ => anyhow::bail!(
            "{}: unknown sweep format (expected a .bin KITTI velodyne file, a .ply or a .pcd file)",
            path.display()
        ),
    }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let mut cfg = args.deskew.apply(args.config.load()?, &args.config);
    super::args::apply_refine(&mut cfg, args.refine, &args.config);
    let prior = args
        .prior
        .as_deref()
        .map(|v| rigid(v, "--prior"))
        .transpose()?;
    let motion = args
        .motion
        .as_deref()
        .map(|v| rigid(v, "--motion"))
        .transpose()?;
    let azimuth = cfg.deskew.mode == DeskewMode::Azimuth;
    anyhow::ensure!(
        motion.is_none() || azimuth,
        "--motion is the motion the azimuth deskew uses: add --deskew azimuth"
    );
    let mut src = read_points(&args.source)?;
    let mut tgt = read_points(&args.target)?;
    let mut reg = Registration::new(&cfg)?;
    let (r, deskew) = register(&cfg, &mut reg, motion, prior, &mut src, &mut tgt);
    let r = &r;
    let (ps, pt) = reg
        .last_prepared()
        .expect("register_raw fills the internal slots");
    // A failed pair reports the prior (or the identity) as its transform.
    let fallback = prior.unwrap_or_else(Pose::identity);
    let polish = r.registered().and_then(|g| g.polish);
    let evidence = Evidence::of(&cfg, r, polish.as_ref(), ps.stats.voxels);
    // A peak alone is not a registration: the odometry's thresholds decide.
    let reg_ok = r.registered().filter(|_| evidence.enough());
    let transform = reg_ok.map_or(fallback, |g| g.transform);
    if args.json.json {
        let mut v = serde_json::to_value(r.vote)?;
        let o = v.as_object_mut().expect("a struct serialises to an object");
        o.insert("success".into(), reg_ok.is_some().into());
        o.insert("evidence".into(), serde_json::to_value(evidence)?);
        o.insert("failure".into(), serde_json::to_value(r.outcome.err())?);
        o.insert("inliers".into(), reg_ok.map_or(0, |g| g.inliers).into());
        o.insert(
            "icp_residual".into(),
            serde_json::to_value(polish.map_or(f64::NAN, |p| p.residual))?,
        );
        o.insert("icp_inliers".into(), polish.map_or(0, |p| p.inliers).into());
        o.insert(
            "icp_iterations".into(),
            polish.map_or(0, |p| p.iterations).into(),
        );
        o.insert(
            "icp_converged".into(),
            polish.is_some_and(|p| p.converged).into(),
        );
        o.insert("time_ms".into(), serde_json::to_value(r.time_ms)?);
        o.insert(
            "transform".into(),
            serde_json::json!(to_row_major(&transform)),
        );
        let bin_centre = reg_ok.map_or(fallback, |g| g.bin_centre);
        o.insert(
            "bin_centre".into(),
            serde_json::json!(to_row_major(&bin_centre)),
        );
        let refit = reg_ok.map_or(fallback, |g| g.refit);
        o.insert("refit".into(), serde_json::json!(to_row_major(&refit)));
        o.insert("source_stats".into(), serde_json::to_value(ps.stats)?);
        o.insert("target_stats".into(), serde_json::to_value(pt.stats)?);
        o.insert("source_features".into(), ps.features.len().into());
        o.insert("target_features".into(), pt.features.len().into());
        o.insert("deskew".into(), serde_json::to_value(&deskew)?);
        println!("{}", serde_json::to_string(&v)?);
    } else {
        let m = to_row_major(&transform);
        let rv = rotvec(&transform.rotation).map(f64::to_degrees);
        if let Err(why) = r.outcome {
            println!("FAILED: {why}");
        } else if !evidence.enough() {
            println!("FAILED: {}", evidence.why());
        } else {
            println!(
                "registered {} -> {}",
                args.source.display(),
                args.target.display()
            );
        }
        println!("transform (source -> target), row-major 4x4:");
        for row in m.chunks(4) {
            println!(
                "  {:>12.6} {:>12.6} {:>12.6} {:>12.6}",
                row[0], row[1], row[2], row[3]
            );
        }
        let t = transform.translation.vector;
        println!(
            "t = ({:.4}, {:.4}, {:.4}) m, rotvec = ({:.4}, {:.4}, {:.4}) deg",
            t.x, t.y, t.z, rv.x, rv.y, rv.z
        );
        println!(
            "points {} / {} voxels {} / {} features {} / {} correspondences {}",
            ps.stats.input,
            pt.stats.input,
            ps.stats.voxels,
            pt.stats.voxels,
            ps.features.len(),
            pt.features.len(),
            r.vote.correspondences
        );
        println!(
            "votes {} (second {}, ratio {:.2}), triplets {} / {} passed, dropped votes {}, inliers {}",
            r.vote.votes,
            r.vote.second_votes,
            r.vote.peak_ratio,
            r.vote.triplets_passed,
            r.vote.triplets_tested,
            r.vote.dropped_votes,
            reg_ok.map_or(0, |g| g.inliers)
        );
        for (name, st) in [("source", &ps.stats), ("target", &pt.stats)] {
            if st.truncated > 0 {
                println!(
                    "{name}: only the first {} of {} points were used (capacity.max_points)",
                    st.input - st.truncated,
                    st.input
                );
            }
        }
        if deskew.motion != "none" {
            println!(
                "deskewed by azimuth with the {} motion (source one turn after target)",
                deskew.motion
            );
        }
        if let Some(p) = polish {
            println!(
                "icp residual {:.4} m, {} matched, {} iterations",
                p.residual, p.inliers, p.iterations
            );
        }
        let tm = r.time_ms;
        println!(
            "time ms: total {:.1} (prepare {:.1} + {:.1}, matching {:.1}, voting {:.1}, refit {:.1}, icp {:.1})",
            tm.total,
            tm.prepare_source,
            tm.prepare_target,
            tm.matching,
            tm.voting,
            tm.refit,
            tm.icp
        );
    }
    if let Err(why) = r.outcome {
        anyhow::bail!("registration failed: {why}");
    }
    anyhow::ensure!(evidence.enough(), "registration failed: {}", evidence.why());
    Ok(())
}

/// Registers the pair, deskewed first when `deskew.mode` is `azimuth`: with `motion`, or
/// with the motion a registration of the raw pair measures (then registered again).
fn register(
    cfg: &Config,
    reg: &mut Registration,
    motion: Option<Pose>,
    prior: Option<Pose>,
    src: &mut [RawPoint],
    tgt: &mut [RawPoint],
) -> (RegistrationReport, DeskewReport) {
    let mode = cfg.deskew.mode;
    let none = DeskewReport {
        mode,
        motion: "none",
    };
    if mode != DeskewMode::Azimuth {
        return (reg.register_raw(src, tgt, prior.as_ref()), none);
    }
    let (motion, how) = match motion {
        Some(m) => (m, "given"),
        None => {
            let first = reg.register_raw(src, tgt, prior.as_ref());
            match first.registered() {
                Some(g) => (g.transform, "measured"),
                None => return (first, none),
            }
        }
    };
    deskew_pair(cfg, &motion, src, tgt);
    let r = reg.register_raw(src, tgt, prior.as_ref());
    (r, DeskewReport { mode, motion: how })
}
