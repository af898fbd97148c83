//! Front end: voxel grid, normals, FPFH, correspondences (synthetic clouds built here, plus
//! the real KITTI frames of `../shared/data/kitti-mini` when present).

use crate::common;

use std::collections::HashSet;

use houghlo::cloud::{
    Cloud, NeighbourGrid, Normal, Normals, Point, Preprocessor, normal_radius, smallest_eigenvector,
};
use houghlo::config::KeypointMode;
use houghlo::features::{FeatureSet, FpfhExtractor};
use houghlo::matching::{Matcher, nearest_naive};
use houghlo::{Config, RawPoint};
use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};

/// Deterministic uniform numbers in [0, 1).
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f32 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 40) as f32 / (1u64 << 24) as f32
    }
    fn range(&mut self, a: f32, b: f32) -> f32 {
        a + (b - a) * self.next()
    }
}

/// An outdoor-like scene around the sensor: ground, walls, boxes, poles and spheres at
/// seeded random places, sampled about every `step` m (with jitter).
fn scene(seed: u64, half: f32, step: f32) -> Vec<RawPoint> {
    let mut rng = Rng(seed);
    let mut pts = Vec::new();
    let jit = |rng: &mut Rng| rng.range(-0.3, 0.3) * step;
    // Ground at -1.7 m with a gentle slope.
    let n = (2.0 * half / step) as i32;
    for i in 0..n {
        for j in 0..n {
            let x = -half + i as f32 * step + jit(&mut rng);
            let y = -half + j as f32 * step + jit(&mut rng);
            pts.push([x, y, -1.7 + 0.02 * x, 0.0]);
        }
    }
    // Boxes of varied sizes (their four sides and top).
    for _ in 0..25 {
        let (cx, cy) = (rng.range(-half, half), rng.range(-half, half));
        if cx.abs() < 4.0 && cy.abs() < 4.0 {
            continue;
        }
        let (sx, sy, sz) = (
            rng.range(0.5, 4.0),
            rng.range(0.5, 4.0),
            rng.range(0.5, 3.5),
        );
        let yaw = rng.range(0.0, 3.1);
        let (c, s) = (yaw.cos(), yaw.sin());
        let mut put = |u: f32, v: f32, z: f32| {
            pts.push([cx + c * u - s * v, cy + s * u + c * v, -1.7 + z, 0.0]);
        };
        let (nu, nv, nz) = ((sx / step) as i32, (sy / step) as i32, (sz / step) as i32);
        for a in 0..=nu {
            for b in 0..=nz {
                let (u, z) = (-sx / 2.0 + a as f32 * step, b as f32 * step);
                put(u, -sy / 2.0, z);
                put(u, sy / 2.0, z);
            }
        }
        for a in 0..=nv {
            for b in 0..=nz {
                let (v, z) = (-sy / 2.0 + a as f32 * step, b as f32 * step);
                put(-sx / 2.0, v, z);
                put(sx / 2.0, v, z);
            }
        }
        for a in 0..=nu {
            for b in 0..=nv {
                put(-sx / 2.0 + a as f32 * step, -sy / 2.0 + b as f32 * step, sz);
            }
        }
    }
    // Poles and spheres.
    for _ in 0..20 {
        let (cx, cy) = (rng.range(-half, half), rng.range(-half, half));
        let r = rng.range(0.15, 0.6);
        let h = rng.range(1.0, 5.0);
        let na = ((std::f32::consts::TAU * r / step) as i32).max(6);
        for a in 0..na {
            let t = a as f32 / na as f32 * std::f32::consts::TAU;
            for b in 0..(h / step) as i32 {
                pts.push([
                    cx + r * t.cos(),
                    cy + r * t.sin(),
                    -1.7 + b as f32 * step,
                    0.0,
                ]);
            }
        }
        let (sx, sy, sr) = (
            rng.range(-half, half),
            rng.range(-half, half),
            rng.range(0.5, 1.5),
        );
        let nlat = (std::f32::consts::PI * sr / step) as i32;
        for a in 0..nlat {
            let phi = (a as f32 + 0.5) / nlat as f32 * std::f32::consts::PI;
            let ring = ((std::f32::consts::TAU * sr * phi.sin() / step) as i32).max(3);
            for b in 0..ring {
                let th = b as f32 / ring as f32 * std::f32::consts::TAU;
                pts.push([
                    sx + sr * phi.sin() * th.cos(),
                    sy + sr * phi.sin() * th.sin(),
                    -0.5 + sr * phi.cos(),
                    0.0,
                ]);
            }
        }
    }
    // Sensor-like noise in all three coordinates: it also breaks the exact symmetries of
    // a perfect sampling grid, which put pair features exactly on FPFH bin edges.
    for p in &mut pts {
        for c in &mut p[..3] {
            *c += rng.range(-0.015, 0.015);
        }
    }
    pts
}

fn transform(t: &Isometry3<f64>, pts: &[RawPoint]) -> Vec<RawPoint> {
    let t = t.cast::<f32>();
    pts.iter()
        .map(|p| {
            let q = t * Point::new(p[0], p[1], p[2]);
            [q.x, q.y, q.z, p[3]]
        })
        .collect()
}

fn cfg_with(mode: KeypointMode) -> Config {
    let mut cfg = Config::default();
    cfg.features.keypoints = mode;
    cfg
}

/// Voxelised cloud + normals + features of `raw`.
fn front(cfg: &Config, raw: &[RawPoint]) -> (Cloud, FeatureSet) {
    let mut pre = Preprocessor::new(cfg);
    let mut cloud = pre.new_cloud();
    pre.run(raw, &mut cloud);
    let mut fx = FpfhExtractor::new(cfg);
    let mut fs = fx.new_features();
    fx.compute(&cloud, &mut fs);
    (cloud, fs)
}

/// Fraction of pairs (src, tgt) with |T src - tgt| < tol.
fn inlier_ratio(
    pairs: &[(u32, u32)],
    src: &Cloud,
    tgt: &Cloud,
    t: &Isometry3<f64>,
    tol: f32,
) -> f64 {
    let t = t.cast::<f32>();
    let good = pairs
        .iter()
        .filter(|&&(i, j)| (t * src.points[i as usize] - tgt.points[j as usize]).norm() < tol)
        .count();
    good as f64 / pairs.len().max(1) as f64
}

fn key(p: &Point, v: f32) -> (i32, i32, i32) {
    (
        (p.x / v).floor() as i32,
        (p.y / v).floor() as i32,
        (p.z / v).floor() as i32,
    )
}

#[test]
fn voxel_grid_keeps_one_point_per_voxel_and_respects_capacity() {
    let mut cfg = Config::default();
    let v = cfg.preprocess.voxel_size as f32;
    // 400 occupied voxels, 5 points each, listed voxel by voxel; plus points inside
    // min_range and beyond max_range.
    let mut rng = Rng(1);
    let mut raw = Vec::new();
    let mut cells = Vec::new();
    for k in 0..400 {
        let c = (10 + k % 20, -7 + k / 20, 3);
        cells.push(c);
        for _ in 0..5 {
            raw.push([
                (c.0 as f32 + rng.range(0.05, 0.95)) * v,
                (c.1 as f32 + rng.range(0.05, 0.95)) * v,
                (c.2 as f32 + rng.range(0.05, 0.95)) * v,
                0.0,
            ]);
        }
    }
    raw.push([0.5, 0.0, 0.0, 0.0]);
    raw.push([150.0, 0.0, 0.0, 0.0]);
    raw.push([f32::NAN, 0.0, 0.0, 0.0]);
    let mut pre = Preprocessor::new(&cfg);
    let mut cloud = pre.new_cloud();
    let st = pre.voxelize(&raw, &mut cloud);
    assert_eq!(st.cropped, 3);
    assert_eq!(st.voxels, 400);
    assert_eq!(st.voxel_overflow_points, 0);
    let keys: HashSet<_> = cloud.points.iter().map(|p| key(p, v)).collect();
    assert_eq!(
        keys.len(),
        400,
        "one point per voxel, each inside its own voxel"
    );
    assert_eq!(keys, cells.iter().copied().collect::<HashSet<_>>());

    // Tight capacity: the first 100 voxels (input order) are kept, later new voxels are
    // dropped and their points counted.
    cfg.capacity.max_voxels = 100;
    let mut pre = Preprocessor::new(&cfg);
    let mut cloud = pre.new_cloud();
    let st = pre.voxelize(&raw, &mut cloud);
    assert_eq!(st.voxels, 100);
    assert_eq!(cloud.len(), 100);
    assert_eq!(st.voxel_overflow_points, 300 * 5);
    let keys: HashSet<_> = cloud.points.iter().map(|p| key(p, v)).collect();
    assert_eq!(keys, cells[..100].iter().copied().collect::<HashSet<_>>());

    // Raw-point capacity.
    cfg.capacity.max_points = 50;
    let mut pre = Preprocessor::new(&cfg);
    let st = pre.voxelize(&raw, &mut cloud);
    assert_eq!((st.input, st.truncated), (raw.len(), raw.len() - 50));
    assert_eq!(st.voxels, 10);
}

#[test]
fn closed_form_eigenvector_matches_nalgebra() {
    let mut rng = Rng(5);
    for _ in 0..1000 {
        let m = Matrix3::from_fn(|_, _| rng.range(-1.0, 1.0) as f64);
        let a = m * m.transpose();
        let ours = smallest_eigenvector(&a).unwrap();
        let eig = a.symmetric_eigen();
        let k = eig.eigenvalues.imin();
        let theirs = eig.eigenvectors.column(k);
        let sorted = {
            let mut e: Vec<f64> = eig.eigenvalues.iter().copied().collect();
            e.sort_by(f64::total_cmp);
            e
        };
        if sorted[1] - sorted[0] < 1e-6 {
            continue; // direction ill-defined
        }
        assert!(ours.dot(&theirs).abs() > 1.0 - 1e-6, "{ours} vs {theirs}");
    }
}

#[test]
fn plane_normals_are_correct_and_face_the_sensor() {
    let cfg = Config::default();
    // Plane 0.1 x + 0.2 y - z = 5 (below the sensor), sampled at 0.1 m with jitter.
    let mut rng = Rng(2);
    let mut raw = Vec::new();
    for i in 0..200 {
        for j in 0..200 {
            let x = -10.0 + i as f32 * 0.1 + rng.range(-0.03, 0.03);
            let y = -10.0 + j as f32 * 0.1 + rng.range(-0.03, 0.03);
            raw.push([x, y, 0.1 * x + 0.2 * y - 5.0, 0.0]);
        }
    }
    let mut pre = Preprocessor::new(&cfg);
    let mut cloud = pre.new_cloud();
    let st = pre.run(&raw, &mut cloud);
    assert!(st.voxels > 1000);
    assert_eq!(cloud.normals.len(), cloud.len());
    let truth = Vector3::new(-0.1f32, -0.2, 1.0).normalize(); // towards the origin (above)
    let mut worst = 0.0f32;
    for n in &cloud.normals {
        assert!((n.norm() - 1.0).abs() < 1e-4);
        worst = worst.max(n.dot(&truth).clamp(-1.0, 1.0).acos().to_degrees());
    }
    assert!(worst < 1.0, "worst normal error {worst} deg");
    assert_eq!(st.normal_fallbacks, 0);

    // Same plane above the sensor: normals flip to face down towards it.
    let above: Vec<RawPoint> = raw.iter().map(|p| [p[0], p[1], p[2] + 10.0, 0.0]).collect();
    pre.run(&above, &mut cloud);
    assert!(cloud.normals.iter().all(|n| n.dot(&truth) < -0.99));
}

#[test]
fn neighbour_grid_matches_brute_force() {
    let mut rng = Rng(3);
    let pts: Vec<Point> = (0..3000)
        .map(|_| {
            Point::new(
                rng.range(-5.0, 5.0),
                rng.range(-5.0, 5.0),
                rng.range(-1.0, 1.0),
            )
        })
        .collect();
    let mut grid = NeighbourGrid::new(4000);
    grid.build(&pts, 0.7);
    for q in pts.iter().step_by(37) {
        let mut got = Vec::new();
        grid.for_each_within(q, 0.7, |i, _| got.push(i));
        got.sort();
        let want: Vec<u32> = (0..pts.len() as u32)
            .filter(|&i| (pts[i as usize] - q).norm_squared() <= 0.49)
            .collect();
        assert_eq!(got, want);
    }
}

#[test]
fn per_cell_neighbourhoods_visit_what_point_queries_visit_in_the_same_order() {
    let mut rng = Rng(5);
    let pts: Vec<Point> = (0..5000)
        .map(|_| {
            Point::new(
                rng.range(-8.0, 8.0),
                rng.range(-8.0, 8.0),
                rng.range(-2.0, 2.0),
            )
        })
        .collect();
    let mut grid = NeighbourGrid::new(pts.len());
    grid.build(&pts, 0.9);
    // Per point: the neighbours visited, in order, with their squared distances.
    let mut got = vec![Vec::new(); grid.len()];
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    pool.install(|| {
        grid.par_each_point(&mut got, &|around, k, out: &mut Vec<(u32, f32)>| {
            let q = grid.sorted_point(k).0;
            around.for_each_within(&q, 0.9, |i, d2| out.push((i, d2)));
            1
        })
    });
    for (k, visited) in got.iter().enumerate() {
        let (q, i) = grid.sorted_point(k);
        assert_eq!(q, pts[i as usize]);
        let mut want = Vec::new();
        grid.for_each_within(&q, 0.9, |j, d2| want.push((j, d2)));
        assert!(!want.is_empty());
        assert_eq!(visited, &want, "point {i}");
    }
}

#[test]
fn normals_on_demand_equal_the_eager_ones() {
    let raw = scene(5, 20.0, 0.25);
    let cfg = Config::default();
    let mut pre = Preprocessor::new(&cfg);
    let mut eager = pre.new_cloud();
    pre.run(&raw, &mut eager);
    let mut lazy = pre.new_cloud();
    pre.voxelize(&raw, &mut lazy);
    assert_eq!(lazy.points, eager.points);
    let mut normals = Normals::new(cfg.capacity.max_voxels, normal_radius(&cfg));
    normals.index(&mut lazy);
    let n = lazy.points.len();
    let some = || (0..n).step_by(7);
    normals.at(&mut lazy, some());
    assert_eq!(normals.last_computed().len(), some().count());
    for i in 0..lazy.len() {
        if i % 7 == 0 {
            assert!(normals.has(i));
            assert_eq!(lazy.normals[i], eager.normals[i], "point {i}");
        } else {
            assert!(!normals.has(i));
            assert_eq!(lazy.normals[i], Normal::zeros());
        }
    }
    // Computed once: asking again computes nothing.
    normals.at(&mut lazy, some());
    assert!(normals.last_computed().is_empty());
    normals.all(&mut lazy);
    assert_eq!(lazy.normals, eager.normals);
    // A large share is computed for the whole cloud at once, with the same values.
    normals.index(&mut lazy);
    normals.at(&mut lazy, (0..n).step_by(2));
    assert_eq!(lazy.normals, eager.normals);
}

#[test]
fn horizontal_keypoints_get_no_descriptor_and_the_rest_are_unchanged() {
    let raw = scene(5, 20.0, 0.25);
    let mut all_cfg = Config::default();
    all_cfg.features.max_keypoint_normal_z = 1.0;
    let (cloud, all) = front(&all_cfg, &raw);
    let cfg = Config::default();
    let max_z = cfg.features.max_keypoint_normal_z as f32;
    assert!(max_z < 1.0, "the default drops horizontal keypoints");
    let (cloud2, kept) = front(&cfg, &raw);
    assert_eq!(cloud.points, cloud2.points);
    let nz = |i: u32| cloud.normals[i as usize].z.abs();
    // The ground is most of this scene: a large share goes, but walls, poles and box
    // sides stay.
    let horizontal = all.index.iter().filter(|&&i| nz(i) > max_z).count();
    assert!(horizontal * 4 > all.len(), "{horizontal} of {}", all.len());
    assert_eq!(kept.len(), all.len() - horizontal);
    // Exactly the non-horizontal keypoints, in order, with the same positions and
    // descriptors: the filter removes descriptors, it does not change the FPFH support.
    let mut k = 0;
    for (a, &i) in all.index.iter().enumerate() {
        if nz(i) > max_z {
            continue;
        }
        assert_eq!(kept.index[k], i);
        assert_eq!(kept.points[k], all.points[a]);
        assert_eq!(kept.desc[k], all.desc[a]);
        k += 1;
    }
    assert_eq!(k, kept.len());
}

#[test]
fn fpfh_is_rotation_invariant() {
    let mut cfg = cfg_with(KeypointMode::All);
    // The horizontal-keypoint filter looks at the normal in the sensor frame, which a 3D
    // rotation changes on purpose: the descriptor's invariance is tested without it.
    cfg.features.max_keypoint_normal_z = 1.0;
    // A cloud used as is (no voxel grid, which is not rotation invariant): the scene
    // sampled at about v.
    let raw = scene(11, 12.0, 0.3);
    let pts: Vec<Point> = raw
        .iter()
        .map(|p| Point::new(p[0], p[1], p[2]))
        .filter(|p| p.coords.norm() > 3.0)
        .collect();
    let rot = UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1);
    let rotated: Vec<Point> = pts.iter().map(|p| rot.cast::<f32>() * p).collect();
    let mut pre = Preprocessor::new(&cfg);
    let mut fx = FpfhExtractor::new(&cfg);
    let mut run = |pts: &[Point]| {
        let mut c = Cloud::with_capacity(cfg.capacity.max_voxels);
        c.points.extend_from_slice(pts);
        pre.estimate_normals(&mut c);
        let mut fs = fx.new_features();
        fx.compute(&c, &mut fs);
        fs
    };
    let (a, b) = (run(&pts), run(&rotated));
    assert_eq!(a.len(), pts.len());
    assert_eq!(a.index, b.index);
    // A pair feature exactly on a bin edge may fall either side by f32 rounding: allow a
    // few descriptors to differ, but most must be (near) identical.
    let mut rel: Vec<f32> = a
        .desc
        .iter()
        .zip(&b.desc)
        .map(|(x, y)| {
            let d: f32 = x.iter().zip(y).map(|(p, q)| (p - q).abs()).sum();
            d / x.iter().sum::<f32>().max(1e-6)
        })
        .collect();
    rel.sort_by(f32::total_cmp);
    let (median, p95) = (rel[rel.len() / 2], rel[rel.len() * 95 / 100]);
    assert!(median < 1e-3 && p95 < 0.02, "median {median}, p95 {p95}");
    // And descriptors are informative: a point's descriptor is nearer its rotated self
    // than most others.
    let self_nn = a
        .desc
        .iter()
        .enumerate()
        .step_by(50)
        .filter(|(i, d)| {
            nearest_naive(d, &b.desc).unwrap().1 <= houghlo::matching::dist2(d, &b.desc[*i])
        })
        .count();
    assert!(self_nn * 50 > a.len() * 9 / 10, "{self_nn}");
}

#[test]
fn blocked_brute_force_equals_naive_search() {
    let cfg = Config::default();
    // Realistic descriptors (FPFH of a scene) plus exact duplicates (ties).
    let (_, fs) = front(&cfg_with(KeypointMode::Grid), &scene(4, 15.0, 0.15));
    assert!(fs.len() > 500, "{}", fs.len());
    let mut src = fs.clone();
    let mut tgt = FeatureSet::with_capacity(fs.len());
    for (k, i) in (0..fs.len()).rev().enumerate() {
        if k % 3 == 0 {
            continue;
        }
        tgt.index.push(i as u32);
        tgt.points.push(fs.points[i]);
        let mut d = fs.desc[i];
        if k % 5 == 0 {
            d[k % 33] += 0.5; // near duplicates
        }
        tgt.desc.push(d);
        if k % 7 == 0 {
            // an exact duplicate: a tie the lower index must win
            tgt.index.push(100_000 + i as u32);
            tgt.points.push(fs.points[i]);
            tgt.desc.push(d);
        }
    }
    src.desc.truncate(fs.len() - 13); // sizes not multiples of the tile
    src.index.truncate(fs.len() - 13);
    src.points.truncate(fs.len() - 13);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let mut m = Matcher::new(&cfg);
    let mut out = m.new_correspondences();
    pool.install(|| m.global(&src, &tgt, &mut out));
    let (row, col) = m.nearest();
    for (i, d) in src.desc.iter().enumerate() {
        assert_eq!(row[i], nearest_naive(d, &tgt.desc).unwrap().0, "row {i}");
    }
    for (j, d) in tgt.desc.iter().enumerate() {
        assert_eq!(col[j], nearest_naive(d, &src.desc).unwrap().0, "col {j}");
    }
    // Union of both directions without duplicates, mutual pairs first.
    let set: HashSet<_> = out.pairs.iter().collect();
    assert_eq!(set.len(), out.len());
    assert!(out.len() <= src.len() + tgt.len() && out.len() >= src.len().max(tgt.len()));
    assert!(out.mutual > 0);
}

#[test]
fn correspondences_of_a_transformed_copy_are_mostly_inliers() {
    let cfg = Config::default();
    let v = cfg.preprocess.voxel_size as f32;
    let raw = scene(7, 20.0, 0.15);
    let t = Isometry3::from_parts(
        Translation3::new(2.0, -1.0, 0.1),
        UnitQuaternion::from_euler_angles(0.0, 0.0, 0.35),
    );
    // target = T * source, so T maps source points into the target frame.
    let (cs, fs) = front(&cfg, &raw);
    let (ct, ft) = front(&cfg, &transform(&t, &raw));
    let mut m = Matcher::new(&cfg);
    let mut out = m.new_correspondences();
    m.global(&fs, &ft, &mut out);
    let all = inlier_ratio(&out.pairs, &cs, &ct, &t, 3.0 * v);
    let mutual = inlier_ratio(&out.pairs[..out.mutual], &cs, &ct, &t, 3.0 * v);
    eprintln!(
        "keypoints {} / {}, pairs {}, mutual {}, inliers all {all:.3} mutual {mutual:.3}",
        fs.len(),
        ft.len(),
        out.len(),
        out.mutual
    );
    // Chance level is ~1e-3 (a handful of target keypoints lie within 3 v of a point, out
    // of thousands); the scene is mostly flat ground, whose descriptors are all alike.
    assert!(mutual > 0.2 && all > 0.1, "all {all}, mutual {mutual}");
    assert_eq!(out.dropped, 0);

    // Mutual filter keeps exactly the mutual pairs.
    let mut cm = cfg.clone();
    cm.matching.mutual = true;
    let mut mm = Matcher::new(&cm);
    let mut om = mm.new_correspondences();
    mm.global(&fs, &ft, &mut om);
    assert_eq!(om.pairs, out.pairs[..out.mutual]);

    // Capacity: truncation keeps the mutual pairs first and counts the rest.
    let mut ct_cfg = cfg.clone();
    ct_cfg.capacity.max_correspondences = out.mutual + 10;
    let mut mc = Matcher::new(&ct_cfg);
    let mut oc = mc.new_correspondences();
    mc.global(&fs, &ft, &mut oc);
    assert_eq!(oc.len(), out.mutual + 10);
    assert_eq!(oc.dropped, out.len() - oc.len());
    assert_eq!(oc.pairs[..], out.pairs[..oc.len()]);
}

#[test]
fn prior_gated_matching_finds_the_right_matches() {
    // A tight 1.5 m gate (no growth with the motion): the property under test is that
    // gating around a good prior concentrates the inliers. (The odometry's default gate is
    // 3 m, wide enough for the prediction errors of dropped frames.)
    let mut cfg = Config::default();
    cfg.matching.prior_radius = 5.0;
    cfg.matching.prior_radius_per_m = 0.0;
    // With the ground's keypoints (they are the ambiguous ones the gate helps most with);
    // the filter's own effect on the global matches is checked at the end.
    cfg.features.max_keypoint_normal_z = 1.0;
    let v = cfg.preprocess.voxel_size as f32;
    let raw = scene(8, 20.0, 0.15);
    let t = Isometry3::from_parts(
        Translation3::new(1.0, 0.3, 0.0),
        UnitQuaternion::from_euler_angles(0.0, 0.0, 0.05),
    );
    let (cs, fs) = front(&cfg, &raw);
    let (ct, ft) = front(&cfg, &transform(&t, &raw));
    let mut m = Matcher::new(&cfg);
    let mut global = m.new_correspondences();
    m.global(&fs, &ft, &mut global);
    let mut gated = m.new_correspondences();
    m.with_prior(&fs, &ft, &t, &mut gated);
    let r_global = inlier_ratio(&global.pairs, &cs, &ct, &t, 3.0 * v);
    let r_gated = inlier_ratio(&gated.pairs, &cs, &ct, &t, 3.0 * v);
    eprintln!(
        "inliers global {r_global:.3} ({}), gated {r_gated:.3} ({})",
        global.len(),
        gated.len()
    );
    assert!(
        r_gated > 0.5 && r_gated > 2.0 * r_global,
        "gated {r_gated}, global {r_global}"
    );
    assert!(gated.len() > fs.len() / 2);
    // Every gated pair lies within the gate of its predicted position.
    let r = (cfg.matching.prior_radius * cfg.preprocess.voxel_size) as f32;
    let tf = t.cast::<f32>();
    for &(i, j) in &gated.pairs {
        assert!((tf * cs.points[i as usize] - ct.points[j as usize]).norm() <= r + 1e-4);
    }
    // A prior 100 m off has no candidates at all.
    let far = Isometry3::translation(100.0, 0.0, 0.0) * t;
    m.with_prior(&fs, &ft, &far, &mut gated);
    assert!(gated.is_empty());
    // Without the ground's keypoints (the default) the global matches are cleaner: the
    // ground's descriptors are the ambiguous ones.
    let filtered = Config::default();
    let (cs, fs) = front(&filtered, &raw);
    let (ct, ft) = front(&filtered, &transform(&t, &raw));
    let mut m = Matcher::new(&filtered);
    m.global(&fs, &ft, &mut global);
    let r_filtered = inlier_ratio(&global.pairs, &cs, &ct, &t, 3.0 * v);
    eprintln!("global inliers without horizontal keypoints {r_filtered:.3}");
    assert!(r_filtered > r_global * 1.2, "{r_filtered} vs {r_global}");
}

/// Real KITTI frames 1 -> 0 with the ICP reference of DESIGN.md.
fn kitti_pair() -> Option<(Vec<RawPoint>, Vec<RawPoint>, Isometry3<f64>)> {
    let root = common::shared_data()?.join("kitti-mini/sequences/00/velodyne");
    let (f0, _) = houghlo::kitti::read_bin(&root.join("000000.bin")).unwrap();
    let (f1, _) = houghlo::kitti::read_bin(&root.join("000001.bin")).unwrap();
    let rv = Vector3::new(0.156f64, -0.073, 0.179).map(f64::to_radians);
    let t = Isometry3::from_parts(
        Translation3::new(0.684, 0.002, 0.008),
        UnitQuaternion::from_scaled_axis(rv),
    );
    Some((f1, f0, t))
}

#[test]
fn kitti_frames_give_useful_correspondences() {
    let Some((src, tgt, t)) = kitti_pair() else {
        return;
    };
    // The gated ratio is measured with a tight 1.5 m gate around the identity (the frames
    // are 0.68 m apart); the default 3 m gate admits more candidates per keypoint.
    let mut cfg = Config::default();
    cfg.matching.prior_radius = 5.0;
    cfg.matching.prior_radius_per_m = 0.0;
    let v = cfg.preprocess.voxel_size as f32;
    let (cs, fs) = front(&cfg, &src);
    let (ct, ft) = front(&cfg, &tgt);
    assert!(
        cs.len() > 10_000 && fs.len() > 1000,
        "{} {}",
        cs.len(),
        fs.len()
    );
    let mut m = Matcher::new(&cfg);
    let mut out = m.new_correspondences();
    m.with_prior(&fs, &ft, &Isometry3::identity(), &mut out);
    let gated = inlier_ratio(&out.pairs, &cs, &ct, &t, 2.0 * v);
    m.global(&fs, &ft, &mut out);
    let global = inlier_ratio(&out.pairs, &cs, &ct, &t, 2.0 * v);
    let mutual = inlier_ratio(&out.pairs[..out.mutual], &cs, &ct, &t, 2.0 * v);
    eprintln!(
        "kitti 1->0: {} voxels, {} keypoints, inliers global {global:.3} mutual {mutual:.3}, gated (identity prior) {gated:.3}",
        cs.len(),
        fs.len()
    );
    assert!(global > 0.05 && mutual > 0.15 && gated > 0.3);
}

/// Median of `reps` timings (ms) of `f`.
fn median_ms(reps: usize, mut f: impl FnMut()) -> f64 {
    let mut t: Vec<f64> = (0..reps)
        .map(|_| {
            let s = std::time::Instant::now();
            f();
            s.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[reps / 2]
}

/// Per-stage times and inlier ratios of the keypoint modes on KITTI 1 -> 0, 2 threads.
/// A measurement, not a check: `cargo test --release --test frontend -- --ignored
/// --nocapture kitti_front_end_report`.
#[test]
#[ignore]
fn kitti_front_end_report() {
    let Some((src, tgt, t)) = kitti_pair() else {
        return;
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let reps = 9;
    // (name, mode, keypoint_voxel, keypoint_count, fpfh_radius, normal_radius), radii x v
    let modes: [(&str, KeypointMode, f64, usize, f64, f64); 11] = [
        ("all", KeypointMode::All, 2.0, 0, 5.0, 3.0),
        ("random 5000", KeypointMode::Random, 2.0, 5000, 5.0, 3.0),
        ("random 2000", KeypointMode::Random, 2.0, 2000, 5.0, 3.0),
        ("grid 2v", KeypointMode::Grid, 2.0, 0, 5.0, 3.0),
        ("grid 2v r8", KeypointMode::Grid, 2.0, 0, 8.0, 3.0),
        ("grid 3v", KeypointMode::Grid, 3.0, 0, 5.0, 3.0),
        ("grid 3v r8", KeypointMode::Grid, 3.0, 0, 8.0, 3.0),
        ("grid 3v r8 n2", KeypointMode::Grid, 3.0, 0, 8.0, 2.0),
        ("grid 3v r10", KeypointMode::Grid, 3.0, 0, 10.0, 3.0),
        ("grid 3v r12", KeypointMode::Grid, 3.0, 0, 12.0, 3.0),
        ("grid 4v r10", KeypointMode::Grid, 4.0, 0, 10.0, 3.0),
    ];
    pool.install(|| {
        for (name, mode, kv, count, fr, nr) in modes {
            let mut cfg = cfg_with(mode);
            cfg.features.keypoint_voxel = kv;
            cfg.features.fpfh_radius = fr;
            cfg.features.normal_radius = nr;
            if count > 0 {
                cfg.features.keypoint_count = count;
            }
            let v = cfg.preprocess.voxel_size as f32;
            let mut pre = Preprocessor::new(&cfg);
            let mut fx = FpfhExtractor::new(&cfg);
            let mut m = Matcher::new(&cfg);
            let (mut cs, mut ct) = (pre.new_cloud(), pre.new_cloud());
            let (mut fs, mut ft) = (fx.new_features(), fx.new_features());
            let mut out = m.new_correspondences();
            pre.run(&tgt, &mut ct);
            fx.compute(&ct, &mut ft);
            let t_voxel = median_ms(reps, || {
                pre.voxelize(&src, &mut cs);
            });
            let t_normals = median_ms(reps, || {
                pre.estimate_normals(&mut cs);
            });
            let t_fpfh = median_ms(reps, || {
                fx.compute(&cs, &mut fs);
            });
            let t_global = median_ms(reps.min(3), || m.global(&fs, &ft, &mut out));
            let global = inlier_ratio(&out.pairs, &cs, &ct, &t, 2.0 * v);
            let mutual = inlier_ratio(&out.pairs[..out.mutual], &cs, &ct, &t, 2.0 * v);
            let n_inl_global = (global * out.len() as f64).round();
            let t_prior = median_ms(reps, || {
                m.with_prior(&fs, &ft, &Isometry3::identity(), &mut out)
            });
            let gated = inlier_ratio(&out.pairs, &cs, &ct, &t, 2.0 * v);
            eprintln!(
                "{name:12} voxels {:6} kp {:6} | voxel {t_voxel:6.2} normals {t_normals:6.2} fpfh {t_fpfh:7.2} global {t_global:8.2} prior {t_prior:6.2} ms | inliers global {global:.3} ({n_inl_global}) mutual {mutual:.3} gated {gated:.3}",
                cs.len(),
                fs.len(),
            );
        }
    });
}

/// The two nearest-neighbour structures of the per-sweep path (the neighbour grid of the
/// front end and the voxel map of ICP) against a k-d tree (kiddo) as the reference: the
/// same nearest distance whenever the tree's nearest point lies within the query radius,
/// and no result otherwise.
#[test]
fn nearest_neighbours_match_a_kd_tree() {
    use houghlo::geometry::Pose;
    use houghlo::map::VoxelMap;
    use kiddo::{ImmutableKdTree, SquaredEuclidean};
    let cfg = Config::default();
    let mut pre = Preprocessor::new(&cfg);
    let mut cloud = pre.new_cloud();
    pre.voxelize(&scene(11, 30.0, 0.05), &mut cloud);
    let pts = &cloud.points;
    let coords: Vec<[f32; 3]> = pts.iter().map(|p| [p.x, p.y, p.z]).collect();
    let tree: ImmutableKdTree<f32, 3> = ImmutableKdTree::new_from_slice(&coords).unwrap();
    let one = std::num::NonZero::new(1).unwrap();
    let (radius, edge) = (0.45f32, 1.0f32);
    let mut grid = NeighbourGrid::new(pts.len());
    grid.build(pts, radius);
    // Voxels of `edge` keep up to 1000 points each: the map stores every point of the
    // cloud (none closer than its spacing rule allows is skipped, checked below).
    let mut map = VoxelMap::new(pts.len(), edge as f64, 1000);
    let st = map.insert(pts, &[], &Pose::identity());
    assert_eq!(st.added + st.skipped, pts.len());
    let mut rng = Rng(5);
    let (mut hits, mut checked) = (0, 0);
    for _ in 0..2000 {
        let i = ((rng.range(0.0, 1.0) * pts.len() as f32) as usize).min(pts.len() - 1);
        let q = pts[i]
            + Vector3::new(
                rng.range(-0.4, 0.4),
                rng.range(-0.4, 0.4),
                rng.range(-0.4, 0.4),
            );
        let nn = tree
            .query(&[q.x, q.y, q.z])
            .nearest_n::<SquaredEuclidean<f32>>(one)
            .execute();
        let want = nn[0].distance;
        let near = want <= radius * radius;
        let got = grid.nearest(&q, radius).map(|(_, d2)| d2);
        match got {
            Some(d2) => assert!(
                (d2 - want).abs() <= 1e-5 * (1.0 + want),
                "grid {d2} vs tree {want}"
            ),
            None => assert!(!near, "grid missed a neighbour at {want}"),
        }
        if st.skipped == 0 {
            let got = map.nearest(&q, radius).map(|n| n.dist2);
            match got {
                Some(d2) => assert!(
                    (d2 - want).abs() <= 1e-5 * (1.0 + want),
                    "map {d2} vs tree {want}"
                ),
                None => assert!(!near, "map missed a neighbour at {want}"),
            }
        }
        hits += usize::from(near);
        checked += 1;
    }
    assert!(
        hits > checked / 2,
        "{hits} of {checked} queries had a neighbour"
    );
}

/// A sweep is gridded in parts on the pool's threads and merged in point order: the same
/// voxels in the same order (their first point's), the same centroids and times up to the
/// f64 sums' rounding, the same cap and the same counts as one pass.
#[test]
fn voxel_grid_in_parts_equals_one_pass() {
    // 120k points over a 60 m square in 1 m cells, with NaNs and far points; `mixed`: each
    // cell hit from anywhere in the sequence (most voxels get points in several parts),
    // else the first half of the points left of x = 0 and the second half right of it
    // (each part's voxels new, so a cap is met while merging).
    let cloud = |mixed: bool| {
        let mut rng = Rng(11);
        let mut raw: Vec<RawPoint> = Vec::new();
        for i in 0..120_000 {
            let x = match (mixed, i < 60_000) {
                (true, _) => rng.range(-30.0, 30.0),
                (false, true) => rng.range(-30.0, 0.0),
                (false, false) => rng.range(0.0, 30.0),
            };
            let p = match i % 997 {
                0 => [f32::NAN, 1.0, 1.0, 0.0],
                1 => [500.0, 0.0, 0.0, 0.0],
                _ => [x, rng.range(-30.0, 30.0), rng.range(-2.0, 2.0), 0.0],
            };
            raw.push(p);
        }
        raw
    };
    for (mixed, caps) in [(true, [60_000, 2_000]), (false, [60_000, 10_000])] {
        let raw = cloud(mixed);
        check_parts(&raw, caps);
    }
}

fn check_parts(raw: &[RawPoint], caps: [usize; 2]) {
    let times: Vec<f32> = (0..raw.len()).map(|i| i as f32 * 1e-6).collect();
    let grid = |threads: usize, max_voxels: usize| {
        let mut cfg = Config {
            threads,
            ..Config::default()
        };
        cfg.preprocess.voxel_size = 1.0;
        cfg.capacity.max_voxels = max_voxels;
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let mut pre = Preprocessor::new(&cfg);
        let mut cloud = pre.new_cloud();
        let st = pool.install(|| pre.voxelize_timed(raw, Some(&times), &mut cloud));
        (st, cloud)
    };
    for max_voxels in caps {
        let (st1, one) = grid(1, max_voxels);
        for threads in [2, 4] {
            let (st, parts) = grid(threads, max_voxels);
            assert_eq!(st, st1, "stats, {threads} threads, cap {max_voxels}");
            assert_eq!(parts.len(), one.len());
            for (i, (a, b)) in one.points.iter().zip(&parts.points).enumerate() {
                assert!((a - b).norm() < 1e-5, "voxel {i}: {a} vs {b}");
            }
            for (a, b) in one.times.iter().zip(&parts.times) {
                assert!((a - b).abs() < 1e-6, "time {a} vs {b}");
            }
        }
        eprintln!("cap {max_voxels}: {st1:?}");
        assert!(st1.cropped > 0);
        if max_voxels == caps[1] {
            assert_eq!(st1.voxels, caps[1]);
            assert!(st1.voxel_overflow_points > 0);
        }
    }
}
