//! `houghlo replay`: streams a KITTI sequence, a PCD directory or a ROS 2 bag through the
//! odometry, writes the trajectory (KITTI format) and per-sweep stats, and prints the
//! metric when ground truth exists.

use std::path::PathBuf;

use anyhow::Context;
use houghlo::rosbag::GroundTruth;
use houghlo::source::PcdOptions;

use super::args::{ConfigArg, DeskewArg, JsonArg, SeedArg, WindowArgs};
use super::input::{Input, RecordingArgs};
use super::offline::{self, Files};
use super::paths::{self, Paths};

#[derive(clap::Args)]
#[command(
    group(clap::ArgGroup::new("input").required(true).args(["kitti", "pcd", "mcap"])),
    mut_arg("kitti", |a| a.requires("seq")),
)]
pub struct Args {
    #[command(flatten)]
    pub rec: RecordingArgs,
    /// With --pcd: a KITTI calib.txt whose Tr maps the sensor to the ground truth's frame
    /// (cam0); without it Tr is the identity (poses in the sensor frame).
    #[arg(long, requires = "pcd", conflicts_with_all = ["kitti", "mcap"], value_name = "FILE")]
    pub calib: Option<PathBuf>,
    /// Ground truth of --pcd or --mcap: a KITTI poses file, one line a sweep (sensor poses;
    /// with --pcd --calib, in the frame its Tr maps to).
    #[arg(long, conflicts_with = "kitti", value_name = "POSES")]
    pub gt: Option<PathBuf>,
    /// Ground truth of --mcap: a geometry_msgs/msg/PoseStamped or nav_msgs/msg/Odometry topic
    /// of sensor poses, matched to the sweeps by stamp.
    #[arg(long, requires = "mcap", value_name = "TOPIC", conflicts_with = "gt")]
    pub gt_topic: Option<String>,
    /// Also write the estimate as a ROS 2 bag: nav_msgs/msg/Odometry on /houghlo/odometry
    /// and tf2_msgs/msg/TFMessage on /tf (odom -> the sensor frame), each sweep's as it is
    /// computed, into FILE's `.partial.mcap` beside it, renamed to FILE at the end.
    #[arg(long, value_name = "FILE")]
    pub mcap_out: Option<PathBuf>,
    #[command(flatten)]
    pub window: WindowArgs,
    /// Output directory for `<stem>.txt` (poses) and `<stem>_stats.csv`; the stem is the
    /// sequence name (--kitti), the directory's name (--pcd) or the bag's file name (--mcap).
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub config: ConfigArg,
    #[command(flatten)]
    pub deskew: DeskewArg,
    #[command(flatten)]
    pub seed_motion: SeedArg,
    #[command(flatten)]
    pub json: JsonArg,
    /// Write a trajectory plot (PNG) here.
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Close loops (sets `loop.enabled`): keyframes, Scan Context candidates verified by
    /// the global vote, a pose graph optimised after each closure. `<stem>.txt` is then the
    /// loop-corrected trajectory (map frame), `<stem>_odom.txt` the odometry's and
    /// `<stem>_closures.json` the closures with their evidence; the metric is the
    /// corrected trajectory's.
    #[arg(long)]
    pub loop_closure: bool,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let pcd = PcdOptions {
        gt: a.gt.clone(),
        calib: a.calib.clone(),
        ..PcdOptions::default()
    };
    let mcap_gt = match (&a.gt_topic, &a.gt) {
        (Some(t), _) => GroundTruth::Topic(t.clone()),
        (None, Some(p)) => GroundTruth::Poses(p.clone()),
        (None, None) => GroundTruth::None,
    };
    let input = Input::from_args(&a.rec, pcd, mcap_gt)?
        .context("give --kitti DIR --seq XX, --pcd DIR or --mcap FILE")?;
    let stem = input.stem();
    let mut cfg = a.deskew.apply(a.config.load()?, &a.config);
    if a.loop_closure {
        cfg.r#loop.enabled = true;
        // The store and the verifying workspace now count in the heap estimate.
        cfg.validate(
            a.config
                .config
                .as_deref()
                .unwrap_or("<built-in defaults>".as_ref()),
        )?;
    }
    let mut files = Files::new(&a.out, &stem, false);
    if cfg.r#loop.enabled {
        files = files.with_loop_closure(&stem);
    }
    files.mcap = a.mcap_out.clone();
    let mut paths = Paths::new();
    a.rec.inputs(&mut paths);
    paths
        .input("--calib", a.calib.as_deref())
        .input("--gt", a.gt.as_deref())
        .input("--config", a.config.config.as_deref());
    files.check(&mut paths)?;
    if let Some(p) = &a.plot {
        paths.file("--plot", p)?;
    }
    let mut src = input.open(a.window.window(None), cfg.input.max_gap)?;
    if let Some(p) = &a.plot {
        // A plot inside the --out directory a first run creates: its directory exists once
        // --out does.
        if paths::created_with(&a.out, p) {
            offline::create_dir(&a.out)?;
        }
        houghlo::plot::check_writable(p)?;
    }
    let total = src.len();
    let (run, lc) = offline::run_with_loop(&cfg, src.as_mut(), a.seed_motion.seed_motion, &files)?;
    if run.interrupted {
        eprintln!(
            "replay: stopped after {} of {total} sweeps; the outputs hold those",
            run.estimates.len()
        );
    }
    let (run, loop_json) = match &lc {
        Some(lc) => {
            let (corrected, v) = offline::write_loop(&run, lc, &files)?;
            (corrected, Some(v))
        }
        None => (run, None),
    };
    let written = offline::write(&run, &files)?;
    if let Some(p) = &a.plot {
        offline::plot(p, &run, &written, &format!("houghlo replay {stem}"))?;
    }
    if a.json.json {
        let mut v: serde_json::Value = serde_json::from_str(&written.report.json()?)?;
        if let (Some(o), Some(l)) = (v.as_object_mut(), loop_json) {
            o.insert("loop".into(), l);
        }
        println!("{v}");
    } else {
        print!("{}", written.report.table());
        println!(
            "wrote {} and {}",
            files.poses.display(),
            files.stats.display()
        );
        if let (Some(l), Some(c), Some(j)) = (&loop_json, &files.corrected, &files.closures) {
            println!(
                "loop closure: {} keyframes, {} candidates verified, {} closures accepted; \
                 odometry ATE {} m (the metric above is the corrected trajectory's)",
                l["keyframes"],
                l["candidates"],
                l["accepted"],
                l["odometry_ate_rmse_m"]
                    .as_f64()
                    .map_or("-".into(), |x| format!("{x:.3}"))
            );
            println!("wrote {} and {}", c.display(), j.display());
        }
        for p in [&a.plot, &a.mcap_out].into_iter().flatten() {
            println!("wrote {}", p.display());
        }
        if run.gt_cam.is_none() {
            println!("({}: no metric)", input.gt_hint());
        }
    }
    Ok(())
}
