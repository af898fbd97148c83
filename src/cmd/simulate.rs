//! `houghlo simulate`: synthetic sweeps along a trajectory, written in KITTI layout or as a
//! PCD directory or a ROS 2 bag.

use std::path::{Path, PathBuf};

use anyhow::Context;
use houghlo::sim::{ScenePreset, SimConfig, SimSpec, Simulator, TrajectorySource};

use super::args::{DistortionArg, JsonArg, WindowArgs};
use super::paths::Paths;

/// How `simulate` writes a sequence.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum Layout {
    /// ROOT/sequences/SEQ/{velodyne/NNNNNN.bin, calib.txt, times.txt}, ROOT/poses/SEQ.txt.
    #[default]
    Kitti,
    /// DIR/{NNNNNN.pcd, times.txt, poses.txt} (poses in the sensor frame).
    Pcd,
    /// A ROS 2 bag: /points PointCloud2 (with a per-point `time` for raw sweeps) and
    /// /ground_truth PoseStamped.
    Mcap,
}

/// Which of the sensor's modelled errors a simulated drive has.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum SensorErrors {
    /// As the sensor config sets them (the built-in sensors are ideal;
    /// configs/sensors/hdl64e-kitti.toml models the real KITTI unit).
    #[default]
    Config,
    /// None: the config's sensor without its calibration errors, mixed pixels and ego
    /// returns (range noise and dropout stay).
    None,
}

#[derive(clap::Args)]
pub struct Args {
    /// Dataset root: writes ROOT/sequences/SEQ/... and ROOT/poses/SEQ.txt (with --format
    /// pcd: the directory of the .pcd files; with --format mcap: the bag file to write).
    #[arg(long, required_unless_present = "bench")]
    out: Option<PathBuf>,
    /// Sequence name (two digits by KITTI convention; not used by --format pcd or mcap).
    #[arg(long, default_value = "00")]
    seq: String,
    /// Output layout: kitti (.bin sweeps), pcd (.pcd sweeps, with a per-point `time`
    /// field for --motion-distortion) or mcap (a ROS 2 bag, per-point `time` likewise).
    #[arg(long, value_enum, default_value_t = Layout::Kitti)]
    format: Layout,
    /// DATA kind of --format pcd files: ascii, binary or binary_compressed (default
    /// binary).
    #[arg(long, value_name = "KIND")]
    pcd_data: Option<houghlo::pcd::Format>,
    /// Scene preset.
    #[arg(long, visible_alias = "preset", value_enum)]
    scene: Option<ScenePreset>,
    /// Simulator config TOML ([sensor], [scene] overrides), e.g. configs/sensors/hdl32e.toml.
    #[arg(long)]
    config: Option<PathBuf>,
    /// The sensor's calibration errors, mixed pixels and ego returns: as the config sets
    /// them, or none.
    #[arg(long, value_enum, value_name = "WHICH", default_value_t = SensorErrors::Config)]
    sensor_errors: SensorErrors,
    /// Seed of the scene and the sweep noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// A variant of the scene preset drawn from this seed: each object family kept or
    /// switched off and its density scaled (the preset as it is without the flag).
    #[arg(long, value_name = "SEED")]
    variant: Option<u64>,
    /// KITTI ground-truth poses file (cam0) to drive; the built-in route when absent.
    #[arg(long)]
    trajectory: Option<PathBuf>,
    /// calib.txt whose Tr converts the trajectory (default: the KITTI seq 00-02 Tr).
    #[arg(long, requires = "trajectory")]
    calib: Option<PathBuf>,
    #[command(flatten)]
    window: WindowArgs,
    /// Moving cars in the traffic lane (outliers).
    #[arg(long, default_value_t = 0)]
    dynamic: usize,
    /// Raw sweeps (as .bin without per-point time: replay them with `--deskew azimuth`;
    /// as pcd or mcap with it).
    #[command(flatten)]
    distortion: DistortionArg,
    /// Measure sweeps per second on one thread instead of writing (no files).
    #[arg(long)]
    bench: bool,
    #[command(flatten)]
    json: JsonArg,
}

/// Height above the ground (m) from which a point counts as a feature off the ground.
const ABOVE_GROUND: f64 = 0.3;

/// The `--json` object: the run's figures, the scene's feature density and the mean
/// number of points above the ground per sweep.
fn report(
    sim: &Simulator,
    frames: usize,
    points: usize,
    above: usize,
    seconds: f64,
    extra: serde_json::Map<String, serde_json::Value>,
) -> anyhow::Result<String> {
    let n = frames.max(1) as f64;
    let mut o = serde_json::Map::new();
    o.insert(
        "scene".into(),
        serde_json::to_value(sim.config().scene.preset)?,
    );
    o.insert(
        "sensor_errors".into(),
        sim.config().sensor.has_errors().into(),
    );
    o.insert("frames".into(), frames.into());
    o.insert("points_per_sweep".into(), (points as f64 / n).into());
    o.insert("seconds".into(), seconds.into());
    o.insert(
        "sweeps_per_s".into(),
        (frames as f64 / seconds.max(1e-9)).into(),
    );
    o.insert("primitives".into(), sim.scene().prims.len().into());
    o.extend(extra);
    o.insert(
        "scene_density".into(),
        serde_json::to_value(sim.scene().density())?,
    );
    o.insert(
        "points_above_ground_per_sweep".into(),
        (above as f64 / n).into(),
    );
    o.insert("above_ground_m".into(), ABOVE_GROUND.into());
    Ok(serde_json::to_string(&serde_json::Value::Object(o))?)
}

/// The `--json` `variant` object: the seed and what it changed (`null` without
/// `--variant`).
fn variant_json(v: &Option<(u64, houghlo::sim::VariantDraw)>) -> anyhow::Result<serde_json::Value> {
    Ok(match v {
        Some((seed, draw)) => {
            let mut o = serde_json::Map::new();
            o.insert("seed".into(), (*seed).into());
            o.insert("off".into(), serde_json::to_value(&draw.off)?);
            let scaled: serde_json::Map<String, serde_json::Value> = draw
                .scaled
                .iter()
                .map(|(k, f)| (k.to_string(), (*f).into()))
                .collect();
            o.insert("scaled".into(), scaled.into());
            o.into()
        }
        None => serde_json::Value::Null,
    })
}

pub fn run(a: Args) -> anyhow::Result<()> {
    anyhow::ensure!(
        a.pcd_data.is_none() || a.format == Layout::Pcd,
        "--pcd-data is the DATA kind of --format pcd files: add --format pcd"
    );
    let mut paths = Paths::new();
    paths
        .input("--config", a.config.as_deref())
        .input("--trajectory", a.trajectory.as_deref())
        .input("--calib", a.calib.as_deref());
    if let (Some(out), false) = (&a.out, a.bench) {
        match a.format {
            Layout::Kitti => {
                let seq = Path::new("sequences").join(&a.seq);
                let names = [
                    Path::new("poses").join(format!("{}.txt", a.seq)),
                    seq.join("calib.txt"),
                    seq.join("times.txt"),
                ];
                paths.dir("--out", out, &names)?;
            }
            Layout::Pcd => {
                paths.dir("--out", out, &["times.txt", "poses.txt"])?;
            }
            Layout::Mcap => {
                paths.file("--out", out)?;
            }
        }
    }
    let mut config = match &a.config {
        Some(p) => SimConfig::from_file(p, a.scene)?,
        None => SimConfig::preset(a.scene.unwrap_or(ScenePreset::Urban)),
    };
    if a.sensor_errors == SensorErrors::None {
        config.sensor = config.sensor.without_errors();
    }
    let variant = a.variant.map(|seed| {
        let (scene, draw) = config.scene.variant(seed);
        config.scene = scene;
        (seed, draw)
    });
    let trajectory = match &a.trajectory {
        Some(path) => TrajectorySource::KittiFile {
            path: path.clone(),
            calib: a.calib.clone(),
        },
        None => TrajectorySource::Builtin,
    };
    let mut spec = SimSpec {
        config,
        trajectory,
        seed: a.seed,
        dynamic: a.dynamic,
        ..SimSpec::default()
    }
    .raw(a.distortion.motion_distortion);
    a.window.window(None).apply(&mut spec);
    let t_setup = std::time::Instant::now();
    let mut sim = Simulator::new(&spec)?;
    let setup_s = t_setup.elapsed().as_secs_f64();
    let bar = super::offline::progress(sim.len());
    if a.bench {
        let mut buf = Vec::with_capacity(sim.max_points());
        let mut s = 0.0;
        let (mut points, mut above) = (0usize, 0usize);
        for i in 0..sim.len() {
            let t0 = std::time::Instant::now();
            sim.sweep_into(i, &mut buf);
            s += t0.elapsed().as_secs_f64();
            points += buf.len();
            if a.json.json {
                above += sim.points_above_ground(i, &buf, ABOVE_GROUND);
            }
            bar.inc(1);
        }
        bar.finish_and_clear();
        if a.json.json {
            let mut extra = serde_json::Map::new();
            extra.insert("setup_s".into(), setup_s.into());
            extra.insert("variant".into(), variant_json(&variant)?);
            println!("{}", report(&sim, sim.len(), points, above, s, extra)?);
            return Ok(());
        }
        println!(
            "scene {:?}: {} sweeps in {:.2} s = {:.1} sweeps/s (1 thread), {:.0} points/sweep, setup {:.2} s, {} primitives",
            spec.config.scene.preset,
            sim.len(),
            s,
            sim.len() as f64 / s,
            points as f64 / sim.len() as f64,
            setup_s,
            sim.scene().prims.len()
        );
        return Ok(());
    }
    let out = a.out.as_ref().context("--out is required")?;
    // The sweep files, now that their number is known.
    let sweeps: Vec<PathBuf> = match a.format {
        Layout::Kitti => (0..sim.len())
            .map(|i| {
                Path::new("sequences")
                    .join(&a.seq)
                    .join(format!("velodyne/{i:06}.bin"))
            })
            .collect(),
        Layout::Pcd => (0..sim.len())
            .map(|i| PathBuf::from(format!("{i:06}.pcd")))
            .collect(),
        Layout::Mcap => Vec::new(),
    };
    if !sweeps.is_empty() {
        paths.dir("--out", out, &sweeps)?;
    }
    let mut above = 0usize;
    let inspect = |i, sim: &Simulator, pts: &[houghlo::RawPoint]| {
        if a.json.json {
            above += sim.points_above_ground(i, pts, ABOVE_GROUND);
        }
        bar.inc(1);
    };
    let (stats, written) = match a.format {
        Layout::Kitti => (
            houghlo::sim::write_sequence_inspect(&mut sim, out, &a.seq, inspect)?,
            out.join("sequences").join(&a.seq),
        ),
        Layout::Pcd => (
            houghlo::sim::write_pcd_sequence(
                &mut sim,
                out,
                a.pcd_data.unwrap_or_default(),
                inspect,
            )?,
            out.clone(),
        ),
        Layout::Mcap => {
            if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("creating {}", dir.display()))?;
            }
            let stats = houghlo::sim::write_mcap_inspect(&mut sim, out, inspect)?;
            (stats, out.clone())
        }
    };
    bar.finish_and_clear();
    if a.json.json {
        let mut extra = serde_json::Map::new();
        extra.insert("out".into(), written.display().to_string().into());
        extra.insert("variant".into(), variant_json(&variant)?);
        let r = report(
            &sim,
            stats.frames,
            stats.points,
            above,
            stats.seconds,
            extra,
        )?;
        println!("{r}");
        return Ok(());
    }
    println!(
        "wrote {} sweeps ({:.0} points/sweep) to {} in {:.1} s ({:.1} sweeps/s)",
        stats.frames,
        stats.points as f64 / stats.frames.max(1) as f64,
        written.display(),
        stats.seconds,
        stats.frames as f64 / stats.seconds.max(1e-9)
    );
    Ok(())
}
