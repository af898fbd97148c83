//! Simulator: determinism, ground-truth consistency, point counts, corridor clearance,
//! trajectory errors, presets, real KITTI trajectories.
// The simulator.
#![cfg(feature = "sim")]

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::num::NonZero;
use std::path::Path;

use houghlo::kitti;
use houghlo::sim::{
    Material, SceneParams, ScenePreset, SimConfig, SimSpec, Simulator, TrajectorySource,
};
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Isometry3, Matrix3, Matrix6, Translation3, UnitQuaternion, Vector3, Vector6};

/// Counts allocations of the current thread while its flag is set (thread-local, so the
/// tests running in parallel in this binary do not disturb the count).
struct Counting;

thread_local! {
    static COUNT_ON: Cell<bool> = const { Cell::new(false) };
    static ALLOCS: Cell<usize> = const { Cell::new(0) };
}

fn note_alloc() {
    // `try_with`: the thread-locals may already be gone while a thread shuts down.
    let _ = COUNT_ON.try_with(|on| {
        if on.get() {
            let _ = ALLOCS.try_with(|a| a.set(a.get() + 1));
        }
    });
}

// SAFETY: every call is forwarded unchanged to the system allocator, which upholds the
// `GlobalAlloc` contract; the counters are const-initialised thread-local `Cell`s, which
// never allocate.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note_alloc();
        // SAFETY: forwarded with the caller's layout (see the impl comment).
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System.alloc` with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note_alloc();
        // SAFETY: `ptr` came from `System.alloc` with `layout`.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn short(preset: ScenePreset, frames: usize) -> SimSpec {
    SimSpec {
        frames: Some(frames),
        ..SimSpec::preset(preset)
    }
}

fn files_of(dir: &Path) -> Vec<(String, Vec<u8>)> {
    common::files_under(dir)
}

#[test]
fn same_seed_same_bytes_different_seed_different_scene() {
    let spec = SimSpec {
        dynamic: 4,
        seed: 7,
        ..short(ScenePreset::Urban, 3)
    };
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    houghlo::sim::write_sequence(
        &mut Simulator::new(&spec).unwrap(),
        a.path(),
        "00",
        |_, _| {},
    )
    .unwrap();
    houghlo::sim::write_sequence(
        &mut Simulator::new(&spec).unwrap(),
        b.path(),
        "00",
        |_, _| {},
    )
    .unwrap();
    let fa = files_of(a.path());
    assert_eq!(fa.len(), 3 + 3, "3 sweeps, calib, times, poses");
    assert!(
        fa == files_of(b.path()),
        "two runs with the same seed differ"
    );

    // Rendering a frame again, or out of order, gives the same bytes (per-frame seeding).
    let mut sim = Simulator::new(&spec).unwrap();
    let s2 = sim.sweep(2).points;
    let _ = sim.sweep(0);
    assert_eq!(s2, sim.sweep(2).points);

    let other = Simulator::new(&SimSpec {
        seed: 8,
        ..spec.clone()
    })
    .unwrap()
    .sweep(0)
    .points;
    assert_ne!(other, Simulator::new(&spec).unwrap().sweep(0).points);
}

#[cfg(feature = "cli")]
#[test]
fn cli_writes_kitti_layout_deterministically() {
    let run = |dir: &Path| {
        let st = std::process::Command::new(common::houghlo_bin())
            .args([
                "simulate", "--seq", "05", "--frames", "2", "--step", "3", "--seed", "3",
            ])
            .arg("--out")
            .arg(dir)
            .status()
            .unwrap();
        assert!(st.success());
    };
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    run(a.path());
    run(b.path());
    assert!(files_of(a.path()) == files_of(b.path()));
    let ds = kitti::Dataset::open(a.path(), "05").unwrap();
    assert_eq!(ds.len(), 2);
    let poses = ds.poses.as_ref().unwrap();
    assert!((poses[0] - nalgebra::Matrix4::identity()).abs().max() < 1e-12);
    // --step 3: the second frame is 0.3 s after the first.
    assert_eq!(ds.stamp_ns(1), 300_000_000);
    // The poses file holds exactly the ray-cast poses.
    let sim = Simulator::new(&SimSpec {
        seed: 3,
        step: 3,
        ..short(ScenePreset::Urban, 2)
    })
    .unwrap();
    let t = kitti::cam_to_velo(&poses[1], &ds.tr);
    assert!((t - sim.pose_velo(1).to_homogeneous()).abs().max() < 1e-9);
    let (pts, _) = kitti::read_bin(&ds.scans[1]).unwrap();
    assert!(pts.len() > 80_000, "{} points", pts.len());
}

/// Point-to-plane ICP of `src` onto `dst` from `init`; returns the refined transform.
fn icp(src: &[[f32; 4]], dst: &[[f32; 4]], init: Isometry3<f64>) -> Isometry3<f64> {
    let pts: Vec<[f32; 3]> = dst.iter().map(|p| [p[0], p[1], p[2]]).collect();
    let tree: ImmutableKdTree<f32, 3> = ImmutableKdTree::new_from_slice(&pts).unwrap();
    let mut t = init;
    let k = NonZero::new(12).unwrap();
    for _ in 0..8 {
        let mut h = Matrix6::<f64>::zeros();
        let mut g = Vector6::<f64>::zeros();
        for p in src.iter().step_by(7) {
            let r = (p[0] * p[0] + p[1] * p[1]).sqrt();
            if r > 40.0 {
                continue; // sparse far rings make poor local planes
            }
            let q = t * nalgebra::Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
            let nn = tree
                .query(&[q.x as f32, q.y as f32, q.z as f32])
                .nearest_n::<SquaredEuclidean<f32>>(k)
                .execute();
            if nn.iter().any(|n| n.distance > 1.0) {
                continue;
            }
            let c: Vector3<f64> = nn
                .iter()
                .map(|n| {
                    let a = pts[n.item as usize];
                    Vector3::new(a[0] as f64, a[1] as f64, a[2] as f64)
                })
                .sum::<Vector3<f64>>()
                / nn.len() as f64;
            let mut cov = Matrix3::<f64>::zeros();
            for n in &nn {
                let a = pts[n.item as usize];
                let d = Vector3::new(a[0] as f64, a[1] as f64, a[2] as f64) - c;
                cov += d * d.transpose();
            }
            let eig = cov.symmetric_eigen();
            let (imin, _) = eig.eigenvalues.argmin();
            let ev = eig.eigenvalues;
            let mut sorted = [ev[0], ev[1], ev[2]];
            sorted.sort_by(f64::total_cmp);
            if sorted[0] > 0.05 * sorted[1] || sorted[1] < 0.05 * sorted[2] {
                continue; // not planar, or neighbours on one scan line (normal undefined)
            }
            let n = eig.eigenvectors.column(imin).into_owned();
            let e = n.dot(&(q.coords - c));
            if e.abs() > 0.2 {
                continue;
            }
            let jr = q.coords.cross(&n);
            let j = Vector6::new(jr.x, jr.y, jr.z, n.x, n.y, n.z);
            h += j * j.transpose();
            g += j * e;
        }
        let dx = h.cholesky().expect("well-posed ICP").solve(&(-g));
        let dt = Isometry3::from_parts(
            Translation3::new(dx[3], dx[4], dx[5]),
            UnitQuaternion::from_scaled_axis(Vector3::new(dx[0], dx[1], dx[2])),
        );
        t = dt * t;
    }
    t
}

/// ICP started at the ground truth of sweeps `start`, `start + 1` of the built-in route:
/// (translation m, rotation deg) it moves the pose by.
fn gt_residual(start: usize) -> (f64, f64, Isometry3<f64>, Simulator) {
    let mut sim = Simulator::new(&SimSpec {
        start,
        ..short(ScenePreset::Urban, 2)
    })
    .unwrap();
    let a = sim.sweep(0);
    let b = sim.sweep(1);
    let gt = a.pose.inverse() * b.pose; // maps points of sweep 1 into sweep 0
    assert!(gt.translation.vector.norm() > 0.3, "the car moves");
    let est = icp(&b.points, &a.points, gt);
    let d = gt.inverse() * est;
    (
        d.translation.vector.norm(),
        d.rotation.angle().to_degrees(),
        gt,
        sim,
    )
}

#[test]
fn ground_truth_is_consistent_with_the_sweeps() {
    // A straight with a slope, and the first (left) turn.
    for start in [0, 140] {
        let (dt, dr, _, _) = gt_residual(start);
        eprintln!(
            "frames {start}-{}: ICP moved GT by {dt:.4} m, {dr:.4} deg",
            start + 1
        );
        assert!(
            dt < 0.01 && dr < 0.05,
            "frame {start}: ICP moved GT by {dt:.4} m, {dr:.4} deg"
        );
    }
    let (_, _, gt, mut sim) = gt_residual(0);
    let a = sim.sweep(0);
    let b = sim.sweep(1);

    // A wrong pose is not a fixed point: the check can fail.
    let off = Isometry3::translation(0.05, 0.0, 0.0) * gt;
    let est = icp(&b.points, &a.points, off);
    let moved = (off.inverse() * est).translation.vector.norm();
    assert!(
        moved > 0.02,
        "ICP should correct a 5 cm error, moved {moved}"
    );
}

#[test]
fn urban_sweeps_have_hdl64e_point_counts() {
    let spec = SimSpec {
        step: 60,
        ..short(ScenePreset::Urban, 4)
    };
    let mut sim = Simulator::new(&spec).unwrap();
    let mut buf = Vec::with_capacity(sim.max_points());
    for i in 0..sim.len() {
        sim.sweep_into(i, &mut buf);
        assert!(
            (100_000..=130_000).contains(&buf.len()),
            "frame {i}: {} points",
            buf.len()
        );
        assert!(buf.iter().all(|p| p.iter().all(|v| v.is_finite())));
        assert!(buf.iter().all(|p| (0.0..=1.0).contains(&p[3])));
        let r_max = buf
            .iter()
            .map(|p| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt())
            .fold(0.0, f32::max);
        assert!(r_max <= 120.1, "{r_max}");
    }
}

/// Independent footprint distance (convex polygon / circle) for the corridor check.
fn footprint_distance(p: &houghlo::sim::Prim, q: [f64; 2]) -> f64 {
    use houghlo::sim::shapes::Shape;
    match p.shape {
        Shape::Cylinder | Shape::Ellipsoid => {
            let r = p.half[0].max(p.half[1]) as f64;
            ((q[0] - p.center[0]).hypot(q[1] - p.center[1]) - r).max(0.0)
        }
        _ => {
            let c = p.footprint();
            let inside = (0..4).all(|i| {
                let (a, b) = (c[i], c[(i + 1) % 4]);
                (b[0] - a[0]) * (q[1] - a[1]) - (b[1] - a[1]) * (q[0] - a[0]) >= 0.0
            });
            if inside {
                return 0.0;
            }
            (0..4)
                .map(|i| {
                    let (a, b) = (c[i], c[(i + 1) % 4]);
                    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
                    let u = (((q[0] - a[0]) * dx + (q[1] - a[1]) * dy) / (dx * dx + dy * dy))
                        .clamp(0.0, 1.0);
                    (q[0] - a[0] - u * dx).hypot(q[1] - a[1] - u * dy)
                })
                .fold(f64::INFINITY, f64::min)
        }
    }
}

#[test]
fn scene_objects_keep_clear_of_the_driven_corridor() {
    for preset in [
        ScenePreset::Urban,
        ScenePreset::Suburban,
        ScenePreset::Highway,
        ScenePreset::Tunnel,
        ScenePreset::Sparse,
    ] {
        let sim = Simulator::new(&SimSpec::preset(preset)).unwrap();
        let params = &sim.config().scene;
        let mount = sim.config().sensor.mount_height;
        // The driven path, densified to 0.25 m.
        let mut path = Vec::new();
        for i in 0..sim.len() {
            let a = sim.pose_world(i).translation.vector;
            let b = sim
                .pose_world((i + 1).min(sim.len() - 1))
                .translation
                .vector;
            let n = ((b - a).norm() / 0.25).ceil().max(1.0) as usize;
            for k in 0..n {
                path.push(a + (b - a) * (k as f64 / n as f64));
            }
        }
        let prims = &sim.scene().prims;
        assert!(prims.len() > 100, "{preset:?}: {} primitives", prims.len());
        let mut checked = 0;
        // Lane markings lie on the road by design.
        for p in prims.iter().filter(|p| p.material != Material::Paint) {
            let (z0, _) = p.z_range();
            // Check everything up to 6 m beyond the corridor (so the check has work, the
            // motorway's rails included).
            let reach = p.footprint_radius() + params.corridor_half_width + 6.0;
            for q in &path {
                if (q.x - p.center[0]).hypot(q.y - p.center[1]) > reach {
                    continue;
                }
                let road = q.z - mount;
                let d = footprint_distance(p, [q.x, q.y]);
                if d < params.corridor_half_width + 6.0 {
                    checked += 1;
                }
                assert!(
                    d >= params.corridor_half_width || z0 >= road + params.corridor_height,
                    "{preset:?}: {p:?} is {d:.2} m from the path at {q:?}"
                );
                if p.material == Material::Facade {
                    assert!(
                        d >= params.buildings.setback[0] - 0.55,
                        "{preset:?}: facade {p:?} is {d:.2} m from the path at {q:?}"
                    );
                }
            }
        }
        assert!(checked > 0, "{preset:?}: nothing near the path was checked");
    }
}

#[test]
fn every_preset_produces_sweeps() {
    for preset in [
        ScenePreset::Urban,
        ScenePreset::Suburban,
        ScenePreset::Highway,
        ScenePreset::Tunnel,
        ScenePreset::Sparse,
    ] {
        let mut sim = Simulator::new(&SimSpec {
            dynamic: 3,
            ..short(preset, 2)
        })
        .unwrap();
        for s in sim.iter() {
            assert!(
                s.points.len() > 30_000,
                "{preset:?}: {} points",
                s.points.len()
            );
        }
    }
}

#[test]
fn bad_trajectory_line_names_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("traj.txt");
    let good = "1 0 0 0 0 1 0 0 0 0 1 0\n";
    std::fs::write(&path, format!("{good}{good}1 0 0 x 0 1 0 0 0 0 1 0\n")).unwrap();
    let err = Simulator::new(&SimSpec::kitti(&path, None))
        .err()
        .expect("bad line must fail")
        .to_string();
    assert!(err.contains("traj.txt:3"), "{err}");
    assert!(err.contains("`x`"), "{err}");
}

#[test]
fn sim_config_errors_name_file_and_key_and_sensor_files_load() {
    let err = SimConfig::from_toml("[sensor]\nazimuth_step = 3\n", Path::new("s.toml"), None)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("s.toml") && err.contains("azimuth_step"),
        "{err}"
    );
    let err = SimConfig::from_toml(
        "[scene.buildings]\nsetback = [30.0, 10.0]\n",
        Path::new("s.toml"),
        None,
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("scene.buildings.setback"), "{err}");

    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/sensors");
    let hdl64 = SimConfig::from_file(&dir.join("hdl64e.toml"), None).unwrap();
    assert_eq!(
        hdl64,
        SimConfig::default(),
        "hdl64e.toml must equal the defaults"
    );
    // The real KITTI unit: the ideal HDL-64E plus its errors, nothing else.
    let kitti = SimConfig::from_file(&dir.join("hdl64e-kitti.toml"), None).unwrap();
    assert_eq!(kitti.sensor.elevation_error_deg, 0.18);
    assert!(kitti.sensor.has_errors() && kitti.sensor.mixed_pixels > 0.0);
    let mut ideal = kitti.clone();
    ideal.sensor = ideal.sensor.without_errors();
    assert!(!ideal.sensor.has_errors());
    ideal.sensor.name = "hdl64e".into();
    ideal.sensor.unit_seed = 0;
    assert_eq!(ideal, SimConfig::default());
    for (name, beams) in [
        ("hdl32e.toml", 32),
        ("vls128.toml", 128),
        ("vlp16.toml", 16),
        ("os1-64.toml", 64),
        ("os1-128.toml", 128),
    ] {
        let c = SimConfig::from_file(&dir.join(name), Some(ScenePreset::Suburban)).unwrap();
        assert_eq!(c.sensor.elevations_deg().len(), beams);
        assert_eq!(c.scene.preset, ScenePreset::Suburban);
        let mut sim = Simulator::new(&SimSpec {
            config: c,
            ..short(ScenePreset::Suburban, 1)
        })
        .unwrap();
        assert!(sim.sweep(0).points.len() > 10_000, "{name}");
    }
}

#[test]
fn real_kitti_trajectory_with_step() {
    let Some(data) = common::shared_data() else {
        return;
    };
    let traj = data.join("kitti-trajectories/poses/00.txt");
    let calib = data.join("kitti-trajectories/calib_00-02.txt");
    let spec = SimSpec {
        start: 100,
        frames: Some(3),
        step: 5,
        trajectory: TrajectorySource::KittiFile {
            path: traj.clone(),
            calib: Some(calib.clone()),
        },
        ..SimSpec::default()
    };
    let mut sim = Simulator::new(&spec).unwrap();
    assert_eq!(sim.len(), 3);
    let gt = kitti::read_poses(&traj).unwrap();
    let tr = kitti::read_calib_tr(&calib).unwrap();
    for (i, src) in [100usize, 105, 110].into_iter().enumerate() {
        assert_eq!(sim.source_index(i), src);
        let want = gt[100].try_inverse().unwrap() * gt[src];
        let got = sim.pose_cam(i);
        assert!(
            (got - want).abs().max() < 1e-5,
            "frame {i}: {got} vs {want}"
        );
        assert_eq!(sim.stamp_ns(i), i as u64 * 500_000_000);
    }
    assert!((sim.tr() - tr).abs().max() < 1e-15);
    let p0 = sim.pose_cam(0);
    assert!(
        (p0 - nalgebra::Matrix4::identity()).abs().max() < 1e-12,
        "P_0 = {p0}"
    );
    for s in sim.iter() {
        assert!(s.points.len() > 90_000, "{} points", s.points.len());
    }
}

#[test]
fn sweep_into_allocates_nothing_after_warm_up() {
    let mut sim = Simulator::new(&SimSpec {
        dynamic: 6,
        ..short(ScenePreset::Urban, 6)
    })
    .unwrap();
    let mut buf = Vec::with_capacity(sim.max_points());
    sim.sweep_into(0, &mut buf);
    COUNT_ON.with(|c| c.set(true));
    for i in 1..sim.len() {
        sim.sweep_into(i, &mut buf);
    }
    COUNT_ON.with(|c| c.set(false));
    assert!(buf.len() > 100_000);
    assert_eq!(
        ALLOCS.with(|a| a.get()),
        0,
        "allocations while rendering sweeps"
    );
}

/// FNV-1a over every field of every primitive, bit for bit.
fn prims_hash(prims: &[houghlo::sim::Prim]) -> u64 {
    use houghlo::sim::shapes::Shape;
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    let mut eat = |v: u64| {
        for b in v.to_le_bytes() {
            h = (h ^ b as u64).wrapping_mul(0x0100_0000_01b3);
        }
    };
    for p in prims {
        match p.shape {
            Shape::Cuboid => eat(0),
            Shape::Facade(w) => {
                eat(1);
                for f in [w.u0, w.pu, w.wu, w.v0, w.pv, w.hv, w.depth] {
                    eat(f.to_bits() as u64);
                }
                eat(w.cols as u64);
                eat(w.rows as u64);
                eat(w.salt as u64);
            }
            Shape::Cylinder => eat(2),
            Shape::Ellipsoid => eat(3),
        }
        for c in p.center {
            eat(c.to_bits());
        }
        eat(p.yaw.to_bits());
        for f in p.half {
            eat(f.to_bits() as u64);
        }
        eat(p.material as u8 as u64);
    }
    h
}

/// FNV-1a over the moving cars' parameters, bit for bit.
fn cars_hash(cars: &[houghlo::sim::scene::MovingCar]) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for c in cars {
        for v in [c.s0, c.speed, c.length, c.width, c.height] {
            for b in v.to_bits().to_le_bytes() {
                h = (h ^ b as u64).wrapping_mul(0x0100_0000_01b3);
            }
        }
    }
    h
}

/// The street presets' scenes are bit-identical to those before the highway families
/// existed (the values were computed on that code): the new families draw from their own
/// RNG streams and add nothing when disabled.
#[test]
fn street_scenes_are_unchanged_by_the_highway_families() {
    let builtin = [
        (ScenePreset::Urban, (1517, 0x1cc5_ea89_213c_922e)),
        (ScenePreset::Suburban, (1321, 0x50cd_1da2_c9d6_33cf)),
        (ScenePreset::Tunnel, (782, 0xcbf1_2f15_971e_f666)),
    ];
    for (preset, want) in builtin {
        let sim = Simulator::new(&SimSpec {
            dynamic: 4,
            ..SimSpec::preset(preset)
        })
        .unwrap();
        let prims = &sim.scene().prims;
        assert_eq!((prims.len(), prims_hash(prims)), want, "{preset:?}");
        assert_eq!(
            cars_hash(&sim.scene().cars),
            0xc375_e14d_4714_e334,
            "{preset:?}"
        );
    }
    if let Some(data) = common::shared_data() {
        let kitti = [
            (ScenePreset::Urban, (1220, 0x54c8_53ff_ec10_47e5)),
            (ScenePreset::Suburban, (1026, 0xe7b2_b246_bfa7_f3d6)),
        ];
        for (preset, want) in kitti {
            let sim = Simulator::new(&SimSpec {
                frames: Some(600),
                dynamic: 4,
                config: SimConfig::preset(preset),
                ..SimSpec::kitti(
                    data.join("kitti-trajectories/poses/00.txt"),
                    Some(data.join("kitti-trajectories/calib_00-02.txt")),
                )
            })
            .unwrap();
            let prims = &sim.scene().prims;
            assert_eq!(
                (prims.len(), prims_hash(prims)),
                want,
                "{preset:?} along 00"
            );
            assert_eq!(
                cars_hash(&sim.scene().cars),
                0x46db_42e5_0775_dc62,
                "{preset:?} along 00"
            );
        }
    }
}

/// Sweep points in the world frame with their height above the ground and reflectance.
fn world_points(sim: &mut Simulator, i: usize) -> Vec<(f64, f32)> {
    let pose = sim.pose_world(i);
    let s = sim.sweep(i);
    s.points
        .iter()
        .map(|p| {
            let w = pose * nalgebra::Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
            (w.z - sim.scene().ground.height(w.x, w.y), p[3])
        })
        .collect()
}

#[test]
fn highway_paint_is_bright_on_the_ground_and_vertical_features_are_dense() {
    let mut sim = Simulator::new(&SimSpec {
        dynamic: 12,
        ..short(ScenePreset::Highway, 3)
    })
    .unwrap();
    let paint = sim
        .scene()
        .prims
        .iter()
        .filter(|p| p.material == Material::Paint)
        .count();
    assert!(paint > 100, "{paint} paint pieces");
    for i in 0..sim.len() {
        let pts = world_points(&mut sim, i);
        let bright = pts
            .iter()
            .filter(|(dz, r)| *r > 0.6 && dz.abs() < 0.05)
            .count();
        // Asphalt stays far below the paint's reflectance.
        let dull = pts.iter().filter(|(dz, _)| dz.abs() < 0.05).count();
        assert!(
            bright > 500,
            "sweep {i}: {bright} bright ground points of {dull}"
        );
        assert!(bright * 5 < dull, "sweep {i}: {bright} of {dull}");
    }
    let d = sim.scene().density();
    assert!(d.vertical_per_100m >= 25.0, "{d:?}");
    assert!(
        d.delineators_per_100m > 0.0 && d.bushes_per_100m > 0.0,
        "{d:?}"
    );
    // Moving cars use several lanes, oncoming ones drive the other way.
    let params = &sim.config().scene;
    let cars = &sim.scene().cars;
    let mut lanes: Vec<f64> = cars.iter().map(|c| c.lane).collect();
    lanes.sort_by(f64::total_cmp);
    lanes.dedup();
    assert!(lanes.len() >= 3, "{lanes:?}");
    for c in cars {
        let lane = params
            .traffic_lanes
            .iter()
            .find(|l| l.offset == c.lane)
            .unwrap();
        assert_eq!(lane.oncoming, c.speed < 0.0, "{c:?}");
    }
}

/// Arc lengths (x on a straight road along +x) of the structures whose supports are
/// cylinders of `radius` and `material`, one per structure (supports within 20 m along
/// the road are one structure).
fn structure_positions(prims: &[houghlo::sim::Prim], radius: f32, material: Material) -> Vec<f64> {
    use houghlo::sim::shapes::Shape;
    let mut x: Vec<f64> = prims
        .iter()
        .filter(|p| p.shape == Shape::Cylinder && p.half[0] == radius && p.material == material)
        .map(|p| p.center[0])
        .collect();
    x.sort_by(f64::total_cmp);
    let mut out: Vec<f64> = Vec::new();
    for v in x {
        if out.last().is_none_or(|l| v - l > 20.0) {
            out.push(v);
        }
    }
    out
}

#[test]
fn highway_gantries_and_overpasses_keep_their_spacing_over_a_long_road() {
    use houghlo::sim::scene::Scene;
    let params = ScenePreset::Highway.params();
    let len = 20_000.0;
    let path: Vec<[f64; 3]> = (0..=len as usize).map(|i| [i as f64, 0.0, 1.73]).collect();
    let scene = Scene::generate(&params, &path, 1.73, 7, 0);
    let d = scene.density();
    let check = |what: &str, at: &[f64], spacing: [f64; 2], count: usize, slack: f64| {
        assert_eq!(at.len(), count, "{what}: {at:?}");
        let n = at.len() as f64;
        assert!(
            n >= (len / spacing[1]).floor() - 1.0 && n <= len / spacing[0] + 1.0,
            "{what}: {n} over {len} m"
        );
        for w in at.windows(2) {
            let gap = w[1] - w[0];
            assert!(
                gap >= spacing[0] - slack && gap <= spacing[1] + slack,
                "{what}: gap {gap:.1} m in {at:?}"
            );
        }
    };
    let gantries = structure_positions(&scene.prims, 0.3, Material::Metal);
    check(
        "gantries",
        &gantries,
        params.gantries.spacing,
        scene.counts.gantries,
        1.0,
    );
    // Piers stand along the deck's width, the first of them half a pier gap in.
    let overpasses = structure_positions(&scene.prims, 0.45, Material::Concrete);
    check(
        "overpasses",
        &overpasses,
        params.overpasses.spacing,
        scene.counts.overpasses,
        params.overpasses.width[1],
    );
    assert!(d.vertical_per_100m >= 25.0, "{d:?}");
    assert!(
        d.signs_per_100m > 100.0 / params.signs.spacing[1] * 0.8,
        "{d:?}"
    );
}

#[test]
fn sparse_scene_is_guard_rails_and_ground_only() {
    use houghlo::sim::shapes::Shape;
    let sim = Simulator::new(&SimSpec::preset(ScenePreset::Sparse)).unwrap();
    let prims = &sim.scene().prims;
    let (mut beams, mut posts) = (0, 0);
    for p in prims {
        assert_eq!(
            (p.shape, p.material),
            (Shape::Cuboid, Material::Metal),
            "{p:?}"
        );
        match p.half {
            [_, 0.05, 0.16] => beams += 1,
            [0.06, 0.08, 0.5] => posts += 1,
            h => panic!("neither rail nor post: {h:?} {p:?}"),
        }
    }
    assert!(beams > 50 && posts > 50, "{beams} beams, {posts} posts");
    let c = sim.scene().counts;
    assert_eq!(c.rail_posts, posts);
    let d = sim.scene().density();
    assert_eq!(d.vertical_per_100m, d.rail_posts_per_100m, "{d:?}");
    for v in [
        d.signs_per_100m,
        d.gantries_per_100m,
        d.overpasses_per_100m,
        d.vegetation_per_100m,
        d.poles_per_100m,
        d.paint_m_per_100m,
    ] {
        assert_eq!(v, 0.0, "{d:?}");
    }
}

/// The scene is generated along the trajectory, so a trajectory with a jump between
/// consecutive poses or an endless path is refused before anything is generated, naming
/// the file and the line of the pose where it happens.
#[test]
fn unbounded_trajectories_are_refused_naming_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let along = |z: &[f64]| -> Vec<nalgebra::Matrix4<f64>> {
        z.iter()
            .map(|&z| Isometry3::translation(0.0, 0.0, z).to_homogeneous())
            .collect()
    };
    let jump = along(&[0.0, 1.0, 2.0, 1e9, 1e9 + 1.0]);
    let long: Vec<f64> = (0..1100).map(|i| i as f64 * 99.0).collect();
    for (name, poses, want_line, want) in [
        ("jump", jump, 4, "jump"),
        ("long", along(&long), 1012, "path exceeds"),
    ] {
        let path = dir.path().join(format!("{name}.txt"));
        kitti::write_poses(&path, &poses).unwrap();
        match Simulator::new(&SimSpec::kitti(&path, None)) {
            Err(e @ houghlo::Error::Format { .. }) => {
                let msg = e.to_string();
                assert!(
                    msg.contains(&format!("{name}.txt:{want_line}")),
                    "{msg} should name line {want_line}"
                );
                assert!(msg.contains(want), "{msg}");
            }
            Err(e) => panic!("expected a format error, got {e}"),
            Ok(_) => panic!("{name}: accepted"),
        }
    }
}

/// In-memory poses do not pass through `kitti::read_poses`: a degenerate rotation among
/// them is still refused rather than replaced by an arbitrary one.
#[test]
fn degenerate_in_memory_poses_are_refused() {
    let mut poses = vec![nalgebra::Matrix4::<f64>::identity(); 3];
    poses[1].fixed_view_mut::<3, 3>(0, 0).fill(0.0);
    let spec = SimSpec {
        trajectory: TrajectorySource::Cam0 {
            poses,
            tr: kitti::default_tr(),
        },
        ..SimSpec::default()
    };
    match Simulator::new(&spec) {
        Err(e @ houghlo::Error::Input(_)) => {
            let msg = e.to_string();
            assert!(
                msg.contains("pose 1") && msg.contains("orthonormal"),
                "{msg}"
            );
        }
        Err(e) => panic!("expected an input error, got {e}"),
        Ok(_) => panic!("accepted"),
    }
}

/// One compensated sweep of the urban preset, seed 0, with `sensor` changed by `edit`.
fn sweep_with(edit: impl Fn(&mut houghlo::sim::SensorConfig)) -> Vec<[f32; 4]> {
    let mut spec = short(ScenePreset::Urban, 1);
    edit(&mut spec.config.sensor);
    Simulator::new(&spec).unwrap().sweep(0).points
}

fn range(p: &[f32; 4]) -> f64 {
    (p[0] as f64).hypot(p[1] as f64).hypot(p[2] as f64)
}

#[test]
fn per_beam_range_and_azimuth_errors_move_each_beam_rigidly() {
    // The same seed draws the same noise and dropout, so the points pair up one to one.
    let ideal = sweep_with(|_| {});
    let biased = sweep_with(|s| s.beam_range_bias_sigma = 0.05);
    let turned = sweep_with(|s| s.beam_azimuth_sigma_deg = 0.2);
    assert_eq!(ideal.len(), biased.len());
    assert_eq!(ideal.len(), turned.len());
    // Range: every point moves along its ray by its beam's offset: few distinct offsets
    // (one per beam), spread like the sigma.
    let mut offsets: Vec<i64> = Vec::new();
    for (p, q) in ideal.iter().zip(&biased) {
        let (rp, rq) = (range(p), range(q));
        let along =
            (p[0] as f64 * q[0] as f64 + p[1] as f64 * q[1] as f64 + p[2] as f64 * q[2] as f64)
                / (rp * rq);
        assert!(along > 1.0 - 1e-9, "a range offset keeps the direction");
        offsets.push(((rq - rp) * 1e4).round() as i64);
    }
    offsets.sort_unstable();
    offsets.dedup_by(|a, b| (*a - *b).abs() <= 2);
    assert!(
        (8..=64).contains(&offsets.len()),
        "{} offsets",
        offsets.len()
    );
    let spread = offsets
        .iter()
        .map(|&o| (o as f64 * 1e-4).powi(2))
        .sum::<f64>()
        / offsets.len() as f64;
    assert!(
        (0.02..0.1).contains(&spread.sqrt()),
        "rms offset {}",
        spread.sqrt()
    );
    // Azimuth: range and height kept, each point turned about the vertical axis.
    let mut turns = Vec::new();
    for (p, q) in ideal.iter().zip(&turned) {
        assert!((range(p) - range(q)).abs() < 1e-4 && (p[2] - q[2]).abs() < 1e-4);
        let d = (q[1] as f64).atan2(q[0] as f64) - (p[1] as f64).atan2(p[0] as f64);
        let d = (d + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
        turns.push(d.to_degrees());
    }
    let rms = (turns.iter().map(|d| d * d).sum::<f64>() / turns.len() as f64).sqrt();
    assert!((0.05..0.6).contains(&rms), "rms turn {rms} deg");
}

#[test]
fn mixed_pixels_fill_depth_edges_and_nothing_else() {
    let ideal = sweep_with(|_| {});
    let mixed = sweep_with(|s| s.mixed_pixels = 1.0);
    // Surfaces seen: the ideal sweep's points. A mixed pixel lies on none of them, between
    // the two surfaces of an edge: count the points far (> 0.25 m) from every ideal point.
    let pts: Vec<[f32; 3]> = ideal.iter().map(|p| [p[0], p[1], p[2]]).collect();
    let tree: ImmutableKdTree<f32, 3> = ImmutableKdTree::new_from_slice(&pts).unwrap();
    let k = NonZero::new(1).unwrap();
    let off_surface = |pts: &[[f32; 4]]| {
        pts.iter()
            .filter(|p| {
                tree.query(&[p[0], p[1], p[2]])
                    .nearest_n::<SquaredEuclidean<f32>>(k)
                    .execute()[0]
                    .distance
                    > 0.25 * 0.25
            })
            .count()
    };
    let n = off_surface(&mixed);
    assert!(n > 200, "{n} mixed pixels off every surface");
    assert!(
        n < mixed.len() / 10,
        "{n} of {}: only edges mix",
        mixed.len()
    );
    assert_eq!(off_surface(&ideal), 0);
}

#[test]
fn ego_returns_come_from_the_box_and_move_with_the_sensor() {
    let ego = houghlo::sim::EgoBox {
        min: [-2.9, -0.95, -1.25],
        max: [1.1, 0.95, -0.3],
    };
    let inside = |p: &[f32; 4]| {
        (0..3).all(|k| p[k] as f64 >= ego.min[k] - 0.1 && p[k] as f64 <= ego.max[k] + 0.1)
    };
    let mut spec = short(ScenePreset::Urban, 3);
    spec.config.sensor.min_range = 0.5;
    let ideal: usize = Simulator::new(&spec)
        .unwrap()
        .iter()
        .map(|s| s.points.iter().filter(|p| inside(p)).count())
        .sum();
    assert_eq!(ideal, 0, "no scene point lies inside the car");
    spec.config.sensor.ego_box = Some(ego);
    let mut sim = Simulator::new(&spec).unwrap();
    let counts: Vec<usize> = sim
        .iter()
        .map(|s| s.points.iter().filter(|p| inside(p)).count())
        .collect();
    // The same rays meet the body in every sweep, wherever the car is.
    assert!(counts[0] > 1000, "{counts:?}");
    for c in &counts {
        assert!(
            (*c as f64 - counts[0] as f64).abs() < 0.05 * counts[0] as f64,
            "{counts:?}"
        );
    }
    // A box around the sensor is refused.
    let mut bad = SimConfig::default();
    bad.sensor.ego_box = Some(houghlo::sim::EgoBox {
        min: [-1.0; 3],
        max: [1.0; 3],
    });
    let err = bad.validate(Path::new("s.toml")).unwrap_err().to_string();
    assert!(err.contains("sensor.ego_box"), "{err}");
}

#[test]
fn cli_sensor_errors_none_is_the_ideal_unit() {
    let kitti_unit =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/sensors/hdl64e-kitti.toml");
    let run = |dir: &Path, extra: &[&std::ffi::OsStr]| -> serde_json::Value {
        let mut args: Vec<&std::ffi::OsStr> = ["simulate", "--frames", "2", "--json", "--out"]
            .map(|a| a.as_ref())
            .into();
        args.push(dir.as_os_str());
        args.extend(extra);
        serde_json::from_str(&common::ok(&common::houghlo(args))).unwrap()
    };
    let (ideal, real, stripped) = (
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
    );
    let cfg = ["--config".as_ref(), kitti_unit.as_os_str()];
    assert_eq!(run(ideal.path(), &[])["sensor_errors"], false);
    assert_eq!(run(real.path(), &cfg)["sensor_errors"], true);
    let none = [cfg[0], cfg[1], "--sensor-errors".as_ref(), "none".as_ref()];
    assert_eq!(run(stripped.path(), &none)["sensor_errors"], false);
    assert!(files_of(stripped.path()) == files_of(ideal.path()));
    assert!(files_of(real.path()) != files_of(ideal.path()));
}

#[test]
fn scene_variants_are_a_family_of_the_preset() {
    let highway = ScenePreset::Highway.params();
    let draws: Vec<_> = (0..24).map(|seed| highway.variant(seed)).collect();
    // Deterministic per seed, different across seeds.
    assert_eq!(highway.variant(7), highway.variant(7));
    assert!(draws.windows(2).all(|w| w[0].0 != w[1].0));
    for (p, draw) in &draws {
        let mut v = houghlo::config::Validator::new(Path::new("variant"));
        p.validate(&mut v).unwrap();
        // The road stays: layout, corridor, traffic lanes and rails.
        assert_eq!(p.preset, ScenePreset::Highway);
        assert_eq!(p.kerb, highway.kerb);
        assert_eq!(p.corridor_half_width, highway.corridor_half_width);
        assert_eq!(p.traffic_lanes, highway.traffic_lanes);
        assert!(p.rails.enabled);
        assert!(
            draw.off
                .iter()
                .all(|f| !draw.scaled.iter().any(|(g, _)| g == f))
        );
    }
    // Every optional family is dropped by some seed and kept by another.
    for family in [
        "lane paint",
        "delineators",
        "signs",
        "gantries",
        "overpasses",
        "trees",
    ] {
        let off = draws
            .iter()
            .filter(|(_, d)| d.off.contains(&family))
            .count();
        assert!(
            off > 0 && off < draws.len(),
            "{family}: off in {off} of {}",
            draws.len()
        );
    }
    // A variant without lane paint has none in its scene; one with paint has some.
    let scene_of = |p: &SceneParams| {
        let mut spec = short(ScenePreset::Highway, 1);
        spec.config.scene = p.clone();
        Simulator::new(&spec).unwrap().scene().density()
    };
    let (bare, _) = draws
        .iter()
        .find(|(_, d)| d.off.contains(&"lane paint"))
        .unwrap();
    let (painted, _) = draws
        .iter()
        .find(|(_, d)| {
            !d.off
                .iter()
                .any(|f| f.contains("paint") || f.contains("dashed"))
        })
        .unwrap();
    assert_eq!(scene_of(bare).paint_m_per_100m, 0.0);
    assert!(scene_of(painted).paint_m_per_100m > 0.0);
    // The tunnel and the sparse road have no optional families.
    for preset in [ScenePreset::Tunnel, ScenePreset::Sparse] {
        let (p, draw) = preset.params().variant(3);
        assert_eq!(p, preset.params());
        assert!(draw.off.is_empty() && draw.scaled.is_empty());
    }
}

#[test]
fn cli_variant_reports_what_it_drew() {
    let run = |extra: &[&str]| -> serde_json::Value {
        let base = [
            "simulate", "--scene", "highway", "--bench", "--frames", "1", "--json",
        ];
        let out = common::houghlo(base.iter().chain(extra));
        serde_json::from_str(&common::ok(&out)).unwrap()
    };
    assert!(run(&[])["variant"].is_null());
    let v = run(&["--variant", "2"]);
    assert_eq!(v["variant"]["seed"], 2);
    let (_, draw) = ScenePreset::Highway.params().variant(2);
    assert_eq!(v["variant"]["off"], serde_json::json!(draw.off));
    assert_ne!(v["primitives"], run(&[])["primitives"]);
}
