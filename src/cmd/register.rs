//! `houghlo register SOURCE TARGET`: registers two sweeps (KITTI `.bin` or `.ply`) by Hough
//! voting and prints the transform mapping SOURCE points into the TARGET frame.

use std::path::{Path, PathBuf};

use anyhow::Context;
use houghlo::RawPoint;
use houghlo::geometry::{Pose, from_row_major, rotvec, to_row_major};
use houghlo::registration::Registration;

use super::args::{ConfigArg, JsonArg};

#[derive(clap::Args)]
pub struct Args {
    /// Source sweep (.bin KITTI velodyne, or .ply).
    source: PathBuf,
    /// Target sweep (.bin or .ply).
    target: PathBuf,
    #[command(flatten)]
    config: ConfigArg,
    /// Predicted source -> target transform: 16 numbers, row-major 4x4.
    #[arg(long, num_args = 16, value_name = "F", allow_negative_numbers = true)]
    prior: Option<Vec<f64>>,
    #[command(flatten)]
    json: JsonArg,
}

fn read_points(path: &Path) -> anyhow::Result<Vec<RawPoint>> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    match ext.as_deref() {
        Some("ply") => Ok(houghlo::ply::read_ply(path)?),
        Some("bin") => Ok(houghlo::kitti::read_bin(path)?.0),
        _ => anyhow::bail!(
            "{}: unknown sweep format (expected a .bin KITTI velodyne file or a .ply file)",
            path.display()
        ),
    }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let cfg = args.config.load()?;
    let prior = match &args.prior {
        None => None,
        Some(v) => {
            let a: [f64; 16] = v
                .as_slice()
                .try_into()
                .context("--prior needs exactly 16 numbers (row-major 4x4)")?;
            Some(from_row_major(&a).context(
                "--prior is not a rigid transform (rotation block must be orthonormal with det +1, last row 0 0 0 1)",
            )?)
        }
    };
    let src = read_points(&args.source)?;
    let tgt = read_points(&args.target)?;
    let mut reg = Registration::new(&cfg)?;
    let r = reg.register_raw(&src, &tgt, prior.as_ref());
    let (ps, pt) = reg
        .last_prepared()
        .expect("register_raw fills the internal slots");
    // A failed pair reports the prior (or the identity) as its transform.
    let fallback = prior.unwrap_or_else(Pose::identity);
    let transform = r.transform_or(&fallback);
    let reg_ok = r.registered();
    let polish = reg_ok.and_then(|g| g.polish);
    if args.json.json {
        let mut v = serde_json::to_value(r.vote)?;
        let o = v.as_object_mut().expect("a struct serialises to an object");
        o.insert("success".into(), reg_ok.is_some().into());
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
        println!("{}", serde_json::to_string(&v)?);
    } else {
        let m = to_row_major(&transform);
        let rv = rotvec(&transform.rotation).map(f64::to_degrees);
        if let Err(why) = r.outcome {
            println!("FAILED: {why}");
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
    Ok(())
}
