//! Rigid-motion helpers: SE(3) as `Isometry3<f64>`, rotation <-> axis-angle (robust near 0
//! and pi), closed-form Horn rotation for point triplets, weighted Procrustes, error metrics.
//!
//! Rotations go through `UnitQuaternion`: `Rotation3::scaled_axis` returns zero for tiny
//! angles and garbage at exactly pi, the quaternion route is exact in both (DESIGN.md).

use nalgebra::{
    Isometry3, Matrix3, Matrix4, Point3, Quaternion, Translation3, UnitQuaternion, Vector3,
};

/// A rigid transform. Registration results map SOURCE points into the TARGET frame.
pub type Pose = Isometry3<f64>;

/// Axis-angle vector (axis * angle, angle in [0, pi]) of a rotation.
pub fn rotvec(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    q.scaled_axis()
}

/// Axis-angle vector of a (nearly) orthonormal rotation matrix.
pub fn rotvec_of_matrix(m: &Matrix3<f64>) -> Vector3<f64> {
    let r = nalgebra::Rotation3::from_matrix_unchecked(*m);
    UnitQuaternion::from_rotation_matrix(&r).scaled_axis()
}

/// Rotation from an axis-angle vector (exact for tiny angles).
pub fn from_rotvec(r: &Vector3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::from_scaled_axis(*r)
}

/// Builds a pose from a rotation vector and a translation.
pub fn pose_from(r: &Vector3<f64>, t: &Vector3<f64>) -> Pose {
    Isometry3::from_parts(Translation3::from(*t), from_rotvec(r))
}

/// A pose from a homogeneous 4x4 matrix; the rotation block is re-orthonormalised through
/// the nearest quaternion. `None` when the matrix is not finite or not close to rigid
/// (rotation block off orthonormal by more than 1e-3, or a bad last row).
pub fn pose_from_matrix(m: &Matrix4<f64>) -> Option<Pose> {
    if !m.iter().all(|v| v.is_finite()) {
        return None;
    }
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    let ortho = (r.transpose() * r - Matrix3::identity()).abs().max();
    let row = m.fixed_view::<1, 4>(3, 0);
    let last_ok = row[0].abs() < 1e-9
        && row[1].abs() < 1e-9
        && row[2].abs() < 1e-9
        && (row[3] - 1.0).abs() < 1e-9;
    if ortho > 1e-3 || r.determinant() <= 0.0 || !last_ok {
        return None;
    }
    let q = UnitQuaternion::from_matrix(&r);
    let t = Vector3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]);
    Some(Isometry3::from_parts(Translation3::from(t), q))
}

/// Row-major 4x4 of a pose (JSON / CLI layout).
pub fn to_row_major(p: &Pose) -> [f64; 16] {
    let m = p.to_homogeneous();
    let mut out = [0.0; 16];
    for r in 0..4 {
        for c in 0..4 {
            out[r * 4 + c] = m[(r, c)];
        }
    }
    out
}

/// Pose from 16 row-major values (see [`pose_from_matrix`] for the checks).
pub fn from_row_major(v: &[f64; 16]) -> Option<Pose> {
    pose_from_matrix(&Matrix4::from_row_slice(v))
}

/// Relative rotation error (degrees) between two poses.
pub fn rre_deg(a: &Pose, b: &Pose) -> f64 {
    a.rotation.angle_to(&b.rotation).to_degrees()
}

/// Relative translation error (m) between two poses.
pub fn rte(a: &Pose, b: &Pose) -> f64 {
    (a.translation.vector - b.translation.vector).norm()
}

#[inline]
fn v64(p: &Point3<f32>) -> Vector3<f64> {
    Vector3::new(p.x as f64, p.y as f64, p.z as f64)
}

/// Horn's 4x4 matrix N of a cross-covariance S = sum (p - pc)(q - qc)^T: the quaternion of
/// the best rotation (p -> q) is the eigenvector of N's largest eigenvalue.
fn horn_matrix(s: &Matrix3<f64>) -> Matrix4<f64> {
    let (sxx, sxy, sxz) = (s[(0, 0)], s[(0, 1)], s[(0, 2)]);
    let (syx, syy, syz) = (s[(1, 0)], s[(1, 1)], s[(1, 2)]);
    let (szx, szy, szz) = (s[(2, 0)], s[(2, 1)], s[(2, 2)]);
    Matrix4::new(
        sxx + syy + szz,
        syz - szy,
        szx - sxz,
        sxy - syx,
        syz - szy,
        sxx - syy - szz,
        sxy + syx,
        szx + sxz,
        szx - sxz,
        sxy + syx,
        -sxx + syy - szz,
        syz + szy,
        sxy - syx,
        szx + sxz,
        syz + szy,
        -sxx - syy + szz,
    )
}

#[inline]
fn det3(a: [f64; 3], b: [f64; 3], c: [f64; 3]) -> f64 {
    a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0])
        + a[2] * (b[0] * c[1] - b[1] * c[0])
}

/// Best rotation (p -> q) from a cross-covariance `s` and `e0 = (sum|p-pc|^2 + sum|q-qc|^2)/2`
/// (an upper bound of the largest eigenvalue of Horn's N). Closed form as QCP (Theobald
/// 2005): Newton on N's characteristic quartic from `e0` converges monotonically to the
/// largest root; the eigenvector is a column of adj(N - lambda I). Falls back to a full
/// symmetric eigen-decomposition when the root is (nearly) degenerate. Always a proper
/// rotation (quaternions cannot represent reflections), also for coplanar triplets.
pub fn horn_rotation(s: &Matrix3<f64>, e0: f64) -> UnitQuaternion<f64> {
    let n = horn_matrix(s);
    // Characteristic polynomial of the traceless symmetric N: x^4 + c2 x^2 + c1 x + c0.
    let c2 = -2.0 * s.norm_squared();
    let c1 = -8.0 * s.determinant();
    let c0 = n.determinant();
    let mut x = e0.max(1e-300);
    for _ in 0..50 {
        let x2 = x * x;
        let f = (x2 + c2) * x2 + c1 * x + c0;
        let df = 4.0 * x2 * x + 2.0 * c2 * x + c1;
        if df.abs() < 1e-300 {
            break;
        }
        let step = f / df;
        x -= step;
        if step.abs() <= 1e-11 * x.abs().max(1e-30) {
            break;
        }
    }
    let m = n - Matrix4::identity() * x;
    // Eigenvector = any non-zero column of adj(M) (M is symmetric: rows = columns).
    let r = |i: usize| [m[(i, 0)], m[(i, 1)], m[(i, 2)], m[(i, 3)]];
    let mut best = [0.0f64; 4];
    let mut best_n = 0.0;
    for skip in 0..4 {
        // Rows other than `skip`; cofactors of the 4 columns form the null vector.
        let rows: Vec3x4 = others(skip).map(r);
        let mut v = [0.0f64; 4];
        for (col, vc) in v.iter_mut().enumerate() {
            let sub = |row: [f64; 4]| -> [f64; 3] {
                let mut o = [0.0; 3];
                let mut k = 0;
                for (j, e) in row.iter().enumerate() {
                    if j != col {
                        o[k] = *e;
                        k += 1;
                    }
                }
                o
            };
            let d = det3(sub(rows[0]), sub(rows[1]), sub(rows[2]));
            *vc = if col % 2 == 0 { d } else { -d };
        }
        let nn = v.iter().map(|e| e * e).sum::<f64>();
        if nn > best_n {
            best_n = nn;
            best = v;
        }
    }
    // Degenerate eigenvalue (e.g. collinear points): adjugate vanishes; use the full solver.
    let scale = e0.abs().max(1e-30);
    if !(best_n.is_finite()) || best_n.sqrt() < 1e-12 * scale * scale * scale {
        let eig = nalgebra::SymmetricEigen::new(n);
        let i = eig.eigenvalues.imax();
        let v = eig.eigenvectors.column(i);
        best = [v[0], v[1], v[2], v[3]];
    }
    UnitQuaternion::from_quaternion(Quaternion::new(best[0], best[1], best[2], best[3]))
}

type Vec3x4 = [[f64; 4]; 3];

#[inline]
fn others(skip: usize) -> [usize; 3] {
    match skip {
        0 => [1, 2, 3],
        1 => [0, 2, 3],
        2 => [0, 1, 3],
        _ => [0, 1, 2],
    }
}

/// Closed-form rigid transform mapping the triplet `p` onto `q` (least squares, equal
/// weights). Coordinates are centred on `p[0]` / `q[0]` before widening so f32 clouds far
/// from the origin keep their precision.
pub fn triplet_transform(p: &[Point3<f32>; 3], q: &[Point3<f32>; 3]) -> Pose {
    let pc = (p[0].coords + p[1].coords + p[2].coords) / 3.0;
    let qc = (q[0].coords + q[1].coords + q[2].coords) / 3.0;
    let mut s = Matrix3::zeros();
    let mut e0 = 0.0;
    for i in 0..3 {
        let a = (p[i].coords - pc).cast::<f64>();
        let b = (q[i].coords - qc).cast::<f64>();
        s += a * b.transpose();
        e0 += a.norm_squared() + b.norm_squared();
    }
    let rot = horn_rotation(&s, 0.5 * e0);
    let t = qc.cast::<f64>() - rot * pc.cast::<f64>();
    Isometry3::from_parts(Translation3::from(t), rot)
}

/// Weighted least-squares rigid transform (p -> q) over `pairs` = (p, q, weight), two passes
/// (centroids, then covariance). `None` when the total weight is zero or fewer than 3 pairs
/// carry weight.
pub fn weighted_procrustes<I>(pairs: I) -> Option<Pose>
where
    I: Iterator<Item = (Point3<f32>, Point3<f32>, f64)> + Clone,
{
    let mut sw = 0.0;
    let mut sp = Vector3::zeros();
    let mut sq = Vector3::zeros();
    let mut count = 0usize;
    for (p, q, w) in pairs.clone() {
        if w > 0.0 {
            sw += w;
            sp += v64(&p) * w;
            sq += v64(&q) * w;
            count += 1;
        }
    }
    if count < 3 || sw <= 0.0 || !sw.is_finite() {
        return None;
    }
    let pc = sp / sw;
    let qc = sq / sw;
    let mut s = Matrix3::zeros();
    let mut e0 = 0.0;
    for (p, q, w) in pairs {
        if w > 0.0 {
            let a = v64(&p) - pc;
            let b = v64(&q) - qc;
            s += (a * w) * b.transpose();
            e0 += w * (a.norm_squared() + b.norm_squared());
        }
    }
    let rot = horn_rotation(&s, 0.5 * e0);
    let t = qc - rot * pc;
    let pose = Isometry3::from_parts(Translation3::from(t), rot);
    pose.to_homogeneous()
        .iter()
        .all(|v| v.is_finite())
        .then_some(pose)
}

/// Reference Kabsch by SVD, for tests and cross-checks: [`horn_rotation`] is the faster one
/// (figure in BENCHMARKS.md).
pub fn kabsch_svd(s: &Matrix3<f64>) -> Matrix3<f64> {
    let svd = s.svd(true, true);
    let (u, vt) = (svd.u.unwrap(), svd.v_t.unwrap());
    let v = vt.transpose();
    let d = (v * u.transpose()).determinant().signum();
    v * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * u.transpose()
}

/// A rigid motion as a twist (the SE(3) logarithm): rotation vector `omega` and the
/// translational part `v`, so that `se3_exp(s * twist)` moves along the same screw at a
/// constant rate: the constant-velocity motion of a sensor during its sweep.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Twist {
    /// The rotation vector (rad).
    pub omega: Vector3<f64>,
    /// The translational part (m).
    pub v: Vector3<f64>,
}

impl Twist {
    /// This twist scaled by `s` (e.g. per second -> over `s` seconds).
    pub fn scaled(&self, s: f64) -> Twist {
        Twist {
            omega: self.omega * s,
            v: self.v * s,
        }
    }

    /// Whether the twist is exactly zero (no motion).
    pub fn is_zero(&self) -> bool {
        self.omega == Vector3::zeros() && self.v == Vector3::zeros()
    }
}

/// The coefficients `a = (1 - cos t) / t^2` and `b = (t - sin t) / t^3` of SE(3)'s `V`
/// matrix, by Taylor series below 1e-4 rad where the closed forms cancel.
fn v_coefficients(theta: f64) -> (f64, f64) {
    let t2 = theta * theta;
    if theta < 1e-4 {
        (0.5 - t2 / 24.0, 1.0 / 6.0 - t2 / 120.0)
    } else {
        (
            (1.0 - theta.cos()) / t2,
            (theta - theta.sin()) / (t2 * theta),
        )
    }
}

/// `exp` of a twist: `R = exp([omega]x)`, `t = V v` with
/// `V = I + a [omega]x + b [omega]x^2`.
pub fn se3_exp(x: &Twist) -> Pose {
    let theta = x.omega.norm();
    let (a, b) = v_coefficients(theta);
    let w = x.omega.cross_matrix();
    let v = Matrix3::identity() + w * a + w * w * b;
    Isometry3::from_parts(Translation3::from(v * x.v), from_rotvec(&x.omega))
}

/// `log` of a pose (inverse of [`se3_exp`] for rotations below pi).
pub fn se3_log(p: &Pose) -> Twist {
    let omega = rotvec(&p.rotation);
    let theta = omega.norm();
    let (a, b) = v_coefficients(theta);
    let w = omega.cross_matrix();
    let v = Matrix3::identity() + w * a + w * w * b;
    let t = p.translation.vector;
    // V is invertible for |theta| < 2 pi; fall back to the translation itself otherwise.
    let v_t = v.try_inverse().map_or(t, |vi| vi * t);
    Twist { omega, v: v_t }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lcg(state: &mut u64) -> f64 {
        *state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((*state >> 11) as f64) / ((1u64 << 53) as f64)
    }

    #[test]
    fn rotvec_round_trip_near_zero_and_pi() {
        for angle in [
            0.0,
            1e-12,
            1e-6,
            0.3,
            3.0,
            std::f64::consts::PI - 1e-9,
            std::f64::consts::PI,
        ] {
            let axis = Vector3::new(0.3, -0.5, 0.8).normalize();
            let r = axis * angle;
            let q = from_rotvec(&r);
            let back = rotvec(&q);
            let m = q.to_rotation_matrix().into_inner();
            let back_m = rotvec_of_matrix(&m);
            for b in [back, back_m] {
                // At pi, r and -r are the same rotation.
                let err = (b - r).norm().min((b + r).norm());
                assert!(err < 1e-7, "angle {angle}: {b:?} vs {r:?}");
            }
        }
    }

    #[test]
    fn horn_matches_svd_kabsch_and_recovers_triplets() {
        let mut s = 42u64;
        for _ in 0..200 {
            let r = Vector3::new(lcg(&mut s) - 0.5, lcg(&mut s) - 0.5, lcg(&mut s) - 0.5) * 6.0;
            let t = Vector3::new(lcg(&mut s), lcg(&mut s), lcg(&mut s)) * 20.0;
            let truth = pose_from(&r, &t);
            let p: [Point3<f32>; 3] = std::array::from_fn(|_| {
                Point3::new(lcg(&mut s) as f32, lcg(&mut s) as f32, lcg(&mut s) as f32) * 30.0
            });
            let q = p.map(|x| (truth * x.cast::<f64>()).cast::<f32>());
            let est = triplet_transform(&p, &q);
            assert!(
                rre_deg(&est, &truth) < 1e-3,
                "rre {}",
                rre_deg(&est, &truth)
            );
            assert!(rte(&est, &truth) < 1e-3);
            // Noisy data: Horn == SVD Kabsch.
            let mut cov = Matrix3::zeros();
            let mut e0 = 0.0;
            for _ in 0..5 {
                let a = Vector3::new(lcg(&mut s), lcg(&mut s), lcg(&mut s)) - Vector3::repeat(0.5);
                let b =
                    truth.rotation * a + Vector3::new(lcg(&mut s), lcg(&mut s), lcg(&mut s)) * 0.2;
                cov += a * b.transpose();
                e0 += a.norm_squared() + b.norm_squared();
            }
            let h = horn_rotation(&cov, 0.5 * e0)
                .to_rotation_matrix()
                .into_inner();
            let k = kabsch_svd(&cov);
            assert!((h - k).abs().max() < 1e-8, "{h} vs {k}");
        }
    }

    #[test]
    fn weighted_procrustes_ignores_zero_weights_and_rejects_too_few() {
        let truth = pose_from(&Vector3::new(0.0, 0.0, 0.5), &Vector3::new(1.0, 2.0, 3.0));
        let p = [
            Point3::new(0.0f32, 0.0, 0.0),
            Point3::new(5.0, 0.0, 0.0),
            Point3::new(0.0, 7.0, 0.0),
            Point3::new(1.0, 1.0, 4.0),
        ];
        let mut pairs: Vec<_> = p
            .iter()
            .map(|x| (*x, (truth * x.cast::<f64>()).cast::<f32>(), 1.0))
            .collect();
        pairs.push((
            Point3::new(9.0, 9.0, 9.0),
            Point3::new(-50.0, 3.0, 1.0),
            0.0,
        ));
        let est = weighted_procrustes(pairs.iter().copied()).unwrap();
        assert!(rre_deg(&est, &truth) < 1e-4 && rte(&est, &truth) < 1e-4);
        assert!(weighted_procrustes(pairs[..2].iter().copied()).is_none());
    }

    #[test]
    fn matrix_round_trip_and_rejects_non_rigid() {
        let p = pose_from(&Vector3::new(0.1, -0.2, 3.0), &Vector3::new(4.0, 5.0, 6.0));
        let back = from_row_major(&to_row_major(&p)).unwrap();
        assert!(rre_deg(&p, &back) < 1e-9 && rte(&p, &back) < 1e-12);
        let mut bad = to_row_major(&p);
        bad[0] *= 2.0;
        assert!(from_row_major(&bad).is_none());
        bad = to_row_major(&p);
        bad[3] = f64::NAN;
        assert!(from_row_major(&bad).is_none());
    }

    #[test]
    fn se3_log_inverts_exp_and_interpolates_a_screw() {
        let p = pose_from(
            &Vector3::new(0.01, -0.02, 0.3),
            &Vector3::new(1.0, 0.2, -0.1),
        );
        let back = se3_exp(&se3_log(&p));
        assert!(rte(&p, &back) < 1e-12 && rre_deg(&p, &back) < 1e-9);
        // Two half steps along the screw compose to the whole step.
        let half = se3_exp(&se3_log(&p).scaled(0.5));
        let whole = half * half;
        assert!(rte(&p, &whole) < 1e-12 && rre_deg(&p, &whole) < 1e-9);
        // Tiny motions go through the series.
        let tiny = pose_from(
            &Vector3::new(1e-7, 0.0, 2e-7),
            &Vector3::new(1e-3, 0.0, 0.0),
        );
        assert!(rte(&tiny, &se3_exp(&se3_log(&tiny))) < 1e-15);
        assert_eq!(se3_exp(&Twist::default()), Pose::identity());
    }
}
