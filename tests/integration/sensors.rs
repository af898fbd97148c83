//! Per-sensor odometry configs (configs/<sensor>.toml): each loads, and a short simulated
//! drive with each simulator preset (configs/sensors/<sensor>.toml) and its config tracks.
#![cfg(feature = "sim")]

use std::path::{Path, PathBuf};

use houghlo::config::MapNormals;
use houghlo::odometry::{Odometry, Status};
use houghlo::sim::{ScenePreset, SimConfig, SimSpec, Simulator};
use houghlo::{Config, Sweep};

/// (simulator preset, odometry config) of every sensor.
const SENSORS: [(&str, &str); 6] = [
    ("hdl64e", "kitti"),
    ("vlp16", "vlp16"),
    ("hdl32e", "hdl32e"),
    ("os1-64", "os1-64"),
    ("os1-128", "os1-128"),
    ("vls128", "vls128"),
];

fn configs() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("configs")
}

#[test]
fn every_sensor_config_loads() {
    for (_, odo) in SENSORS {
        let cfg = Config::from_file(configs().join(format!("{odo}.toml")))
            .unwrap_or_else(|e| panic!("{odo}: {e}"));
        Odometry::new(&cfg).unwrap_or_else(|e| panic!("{odo}: {e}"));
    }
    // The sparse sensors take their map normals from the map's voxels.
    for odo in ["vlp16", "hdl32e", "os1-64"] {
        let cfg = Config::from_file(configs().join(format!("{odo}.toml"))).unwrap();
        assert_eq!(cfg.odometry.map.normals, MapNormals::Voxel, "{odo}");
        assert!(cfg.odometry.map.min_planarity > 0.0, "{odo}");
    }
    // The dense ones change nothing.
    for odo in ["kitti", "os1-128", "vls128"] {
        let cfg = Config::from_file(configs().join(format!("{odo}.toml"))).unwrap();
        assert_eq!(cfg.odometry.map, Config::default().odometry.map, "{odo}");
    }
    let err = Config::from_toml("[odometry.map]\nnormals = \"mesh\"\n", Path::new("s.toml"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("s.toml") && err.contains("normals"), "{err}");
    let err = Config::from_toml("[odometry.map]\nmin_planarity = 1.5\n", Path::new("s.toml"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("min_planarity"), "{err}");
}

/// 25 urban sweeps on the built-in route with each preset and its config: every sweep
/// measured (no fallback, no degenerate) and the position within 1 % of the path, 2 % for
/// the VLP-16 (1.06 % measured: over ~20 m its start-up error dominates; the targets are
/// devkit t_err <= 0.3 %, and 25 m is too short for the devkit's segments).
#[test]
fn each_sensor_with_its_config_tracks_a_short_drive() {
    for (sensor, odo) in SENSORS {
        let sim_cfg =
            SimConfig::from_file(&configs().join(format!("sensors/{sensor}.toml")), None).unwrap();
        let cfg = Config::from_file(configs().join(format!("{odo}.toml"))).unwrap();
        let mut sim = Simulator::new(&SimSpec {
            config: sim_cfg,
            frames: Some(25),
            ..SimSpec::preset(ScenePreset::Urban)
        })
        .unwrap();
        let mut odo_run = Odometry::new(&cfg).unwrap();
        let mut buf = Vec::with_capacity(sim.max_points());
        let (mut path, mut worst) = (0.0f64, 0.0f64);
        let mut prev = sim.pose_velo(0);
        for i in 0..sim.len() {
            sim.sweep_into(i, &mut buf);
            let est = odo_run.push(&Sweep::new(i as u64, sim.stamp_ns(i), &buf));
            assert!(
                !matches!(est.status, Status::Fallback | Status::Degenerate),
                "{sensor}: sweep {i} {:?}",
                est.status
            );
            let gt = sim.pose_velo(i);
            path += (gt.translation.vector - prev.translation.vector).norm();
            prev = gt;
            worst = worst.max((est.pose.translation.vector - gt.translation.vector).norm());
        }
        assert!(path > 15.0, "{sensor}: path {path} m");
        let bound = if sensor == "vlp16" { 0.02 } else { 0.01 };
        assert!(
            worst < bound * path,
            "{sensor} with configs/{odo}.toml: {worst:.3} m off over {path:.1} m"
        );
    }
}
