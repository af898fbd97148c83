//! KITTI odometry I/O: `velodyne/NNNNNN.bin`, `calib.txt`, `times.txt`, `poses/XX.txt`, and
//! a [`Dataset`] over `ROOT/sequences/XX` (+ `ROOT/poses/XX.txt`).
//!
//! Poses are kept as `Matrix4<f64>` because KITTI's `Tr` and ground-truth rotations are not
//! exactly orthonormal; conversions use the full inverse, as the devkit does.

use std::io::{BufRead, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Matrix4};

use crate::RawPoint;
use crate::error::{Error, Result};

/// Bytes of one `.bin` record (x, y, z, reflectance as little-endian f32).
pub const RECORD_BYTES: usize = 16;

/// Outcome of reading a `.bin` into a buffer.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct BinStats {
    /// Points kept (finite) and written to the front of the buffer.
    pub kept: usize,
    /// Records with a non-finite coordinate, dropped.
    pub non_finite: usize,
    /// Records beyond the buffer's capacity, not read.
    pub truncated: usize,
}

/// Number of records in a `.bin` file, checking that its size is a multiple of 16 bytes.
pub fn bin_len(path: &Path) -> Result<usize> {
    Ok(open_bin(path)?.1)
}

/// Opens a `.bin` (a regular file: see [`crate::io::files::open_regular`]); returns it and its
/// number of records.
fn open_bin(path: &Path) -> Result<(std::fs::File, usize)> {
    let (f, len) = crate::io::files::open_regular(path, u64::MAX)?;
    let len = len as usize;
    if !len.is_multiple_of(RECORD_BYTES) {
        return Err(Error::format(
            path,
            None,
            format!(
                "size {len} bytes is not a multiple of {RECORD_BYTES} (x, y, z, reflectance as f32): truncated or not a KITTI velodyne file"
            ),
        ));
    }
    Ok((f, len / RECORD_BYTES))
}

/// Reads a `.bin` sweep into `buf` (no allocation: the file is read straight into the
/// buffer's bytes, which may be a shared-memory sample). Non-finite points are dropped and
/// counted; records beyond `buf.len()` are counted as truncated.
pub fn read_bin_into(path: &Path, buf: &mut [RawPoint]) -> Result<BinStats> {
    let (mut f, n) = open_bin(path)?;
    let take = n.min(buf.len());
    let bytes: &mut [u8] = bytemuck::cast_slice_mut(&mut buf[..take]);
    f.read_exact(bytes).map_err(|e| Error::io(path, e))?;
    let (kept, non_finite) = finish_points(&mut buf[..take]);
    Ok(BinStats {
        kept,
        non_finite,
        truncated: n - take,
    })
}

/// Converts records read as raw little-endian bytes to native floats (a no-op on
/// little-endian machines) and compacts the finite ones to the front.
/// Returns (kept, dropped).
pub fn finish_points(points: &mut [RawPoint]) -> (usize, usize) {
    let mut kept = 0;
    for i in 0..points.len() {
        let mut p = points[i];
        if cfg!(target_endian = "big") {
            for v in &mut p {
                *v = f32::from_bits(v.to_bits().swap_bytes());
            }
        }
        if p[0].is_finite() && p[1].is_finite() && p[2].is_finite() {
            points[kept] = p;
            kept += 1;
        }
    }
    (kept, points.len() - kept)
}

/// Reads a whole `.bin` sweep into a new vector (convenience for tools and tests).
pub fn read_bin(path: &Path) -> Result<(Vec<RawPoint>, BinStats)> {
    let n = bin_len(path)?;
    let mut buf = vec![[0.0f32; 4]; n];
    let stats = read_bin_into(path, &mut buf)?;
    buf.truncate(stats.kept);
    Ok((buf, stats))
}

/// Writes a sweep as a KITTI `.bin` (little-endian f32 records).
pub fn write_bin(path: &Path, points: &[RawPoint]) -> Result<()> {
    let f = std::fs::File::create(path).map_err(|e| Error::io(path, e))?;
    let mut w = BufWriter::with_capacity(1 << 20, f);
    for p in points {
        for v in p {
            w.write_all(&v.to_le_bytes())
                .map_err(|e| Error::io(path, e))?;
        }
    }
    w.flush().map_err(|e| Error::io(path, e))
}

fn parse_floats(path: &Path, lineno: usize, text: &str, want: usize) -> Result<Vec<f64>> {
    let vals: Vec<f64> = text
        .split_whitespace()
        .map(|t| {
            t.parse::<f64>()
                .map_err(|_| Error::format(path, Some(lineno), format!("`{t}` is not a number")))
        })
        .collect::<Result<_>>()?;
    if vals.len() != want {
        return Err(Error::format(
            path,
            Some(lineno),
            format!("expected {want} numbers, found {}", vals.len()),
        ));
    }
    if let Some(v) = vals.iter().find(|v| !v.is_finite()) {
        return Err(Error::format(
            path,
            Some(lineno),
            format!("non-finite value {v}"),
        ));
    }
    Ok(vals)
}

/// A 3x4 row-major matrix (12 values) as a homogeneous 4x4.
pub fn mat34(vals: &[f64]) -> Matrix4<f64> {
    let mut m = Matrix4::identity();
    for r in 0..3 {
        for c in 0..4 {
            m[(r, c)] = vals[r * 4 + c];
        }
    }
    m
}

fn open_lines(path: &Path) -> Result<impl Iterator<Item = (usize, Result<String>)> + '_> {
    let (f, _) = crate::io::files::open_text(path)?;
    Ok(f.lines()
        .enumerate()
        .map(move |(i, l)| (i + 1, l.map_err(|e| Error::io(path, e)))))
}

/// How far a pose's rotation block may be from orthonormal (`|R^T R - I|` entrywise and
/// `|det R - 1|`): KITTI's ground truth is orthonormal only to rounding of its printed
/// digits, while a scaled, singular or mirrored block is far outside it.
pub const ROTATION_TOLERANCE: f64 = 1e-3;

/// Largest translation (m) a pose may have. Far beyond the extent of any driven sequence,
/// and small enough that the sums and products of positions in evaluation, alignment and
/// scene generation stay finite and resolve centimetres.
pub const MAX_TRANSLATION_M: f64 = 1e7;

/// Why `m` is not a pose every consumer can invert and chain, or `None` when it is one: a
/// non-finite value, a rotation block that is not orthonormal within
/// [`ROTATION_TOLERANCE`], or a translation beyond [`MAX_TRANSLATION_M`].
pub fn pose_problem(m: &Matrix4<f64>) -> Option<String> {
    if let Some(v) = m.iter().find(|v| !v.is_finite()) {
        return Some(format!("non-finite value {v}"));
    }
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    let ortho = (r.transpose() * r - Matrix3::identity()).abs().max();
    let det = r.determinant();
    if ortho > ROTATION_TOLERANCE || (det - 1.0).abs() > ROTATION_TOLERANCE {
        return Some(format!(
            "rotation is not orthonormal (R^T R must be I and det R must be 1 within \
             {ROTATION_TOLERANCE:e}; |R^T R - I| = {ortho:.3e}, det R = {det:.6})"
        ));
    }
    let (x, y, z) = (m[(0, 3)], m[(1, 3)], m[(2, 3)]);
    // The components bound the norm first: its squares overflow for the largest values.
    let far = [x, y, z].iter().any(|v| v.abs() > MAX_TRANSLATION_M)
        || nalgebra::Vector3::new(x, y, z).norm() > MAX_TRANSLATION_M;
    if far {
        return Some(format!(
            "translation ({x:e}, {y:e}, {z:e}) is more than {MAX_TRANSLATION_M:e} m from the \
             origin"
        ));
    }
    None
}

/// Reads a KITTI poses file: one pose per line, 12 floats (3x4 row-major). Blank lines at
/// the end are allowed; any other bad line, and any pose [`pose_problem`] refuses, is an
/// error with file and line number.
pub fn read_poses(path: &Path) -> Result<Vec<Matrix4<f64>>> {
    let mut poses = Vec::new();
    let mut blank_at = None;
    for (lineno, line) in open_lines(path)? {
        let line = line?;
        if line.trim().is_empty() {
            blank_at.get_or_insert(lineno);
            continue;
        }
        if let Some(b) = blank_at {
            return Err(Error::format(
                path,
                Some(b),
                "empty line inside the pose list",
            ));
        }
        let m = mat34(&parse_floats(path, lineno, &line, 12)?);
        // Ground truth is inverted to re-base a window and estimates are chained and
        // inverted by the metrics: a pose that is not rigid would fail there far from its
        // line, or silently distort the result.
        if let Some(why) = pose_problem(&m) {
            return Err(Error::format(path, Some(lineno), why));
        }
        poses.push(m);
    }
    Ok(poses)
}

/// Formats one pose as a KITTI line (shortest round-trip representation of each value).
pub fn format_pose(m: &Matrix4<f64>) -> String {
    let mut s = String::with_capacity(200);
    write_pose_fields(&mut s, m).expect("writing to a String cannot fail");
    s
}

/// Writes the 12 values of a KITTI line (no newline) into `w`; allocates nothing.
pub fn write_pose_fields(w: &mut impl std::fmt::Write, m: &Matrix4<f64>) -> std::fmt::Result {
    for r in 0..3 {
        for c in 0..4 {
            if r + c > 0 {
                w.write_char(' ')?;
            }
            write!(w, "{:e}", m[(r, c)])?;
        }
    }
    Ok(())
}

/// Writes poses in the KITTI format. Values round-trip exactly through [`read_poses`].
pub fn write_poses(path: &Path, poses: &[Matrix4<f64>]) -> Result<()> {
    let f = std::fs::File::create(path).map_err(|e| Error::io(path, e))?;
    let mut w = BufWriter::new(f);
    for p in poses {
        writeln!(w, "{}", format_pose(p)).map_err(|e| Error::io(path, e))?;
    }
    w.flush().map_err(|e| Error::io(path, e))
}

/// Reads the `Tr` (velodyne -> cam0) matrix of a `calib.txt`. Exactly one `Tr:` line: a
/// second one is an error naming both lines (which one calibrates the sensor is not for
/// the reader to guess).
pub fn read_calib_tr(path: &Path) -> Result<Matrix4<f64>> {
    let mut found: Option<(usize, Matrix4<f64>)> = None;
    for (lineno, line) in open_lines(path)? {
        let line = line?;
        let Some(rest) = line.strip_prefix("Tr:") else {
            continue;
        };
        if let Some((first, _)) = found {
            return Err(Error::format(
                path,
                Some(lineno),
                format!("a second `Tr:` line (the first is line {first}): keep one"),
            ));
        }
        let tr = mat34(&parse_floats(path, lineno, rest, 12)?);
        // Every pose conversion inverts Tr; a singular or scaled one would fail or
        // silently distort the trajectory, and a far one would cancel the poses'
        // translations to rounding noise.
        if let Some(why) = pose_problem(&tr) {
            return Err(Error::format(
                path,
                Some(lineno),
                format!("`Tr:` is not a rigid transform: {why}"),
            ));
        }
        found = Some((lineno, tr));
    }
    found
        .map(|(_, tr)| tr)
        .ok_or_else(|| Error::format(path, None, "no `Tr:` line (velodyne -> cam0 calibration)"))
}

/// Writes a minimal `calib.txt` holding `Tr` (and identity-free P0 so readers that expect
/// it find a line).
pub fn write_calib(path: &Path, tr: &Matrix4<f64>) -> Result<()> {
    let mut s = String::new();
    s.push_str("P0: 7.188560e+02 0 6.071928e+02 0 0 7.188560e+02 1.852157e+02 0 0 0 1 0\n");
    s.push_str("Tr: ");
    s.push_str(&format_pose(tr));
    s.push('\n');
    std::fs::write(path, s).map_err(|e| Error::io(path, e))
}

/// Seconds to the nanoseconds of a sweep stamp, `None` when negative or beyond `u64`
/// (where `as u64` would saturate and stamps would collide).
fn seconds_to_ns(t: f64) -> Option<u64> {
    let ns = (t * 1e9).round();
    // `u64::MAX as f64` rounds up to one past `u64::MAX`, which itself does not fit.
    (ns >= 0.0 && ns < u64::MAX as f64).then_some(ns as u64)
}

/// Reads `times.txt` (one timestamp in seconds per line). Every stamp must be finite, not
/// negative, fit a `u64` of nanoseconds and be later than the previous one once converted
/// to nanoseconds: the motion prior divides by the gaps between them.
pub fn read_times(path: &Path) -> Result<Vec<f64>> {
    let mut t: Vec<f64> = Vec::new();
    let mut last_ns = None;
    for (lineno, line) in open_lines(path)? {
        let line = line?;
        if line.trim().is_empty() {
            continue;
        }
        let v = parse_floats(path, lineno, &line, 1)?[0];
        let bad = |msg: String| Err(Error::format(path, Some(lineno), msg));
        if v < 0.0 {
            return bad(format!("negative timestamp {v} s"));
        }
        let Some(ns) = seconds_to_ns(v) else {
            return bad(format!(
                "timestamp {v} s is too large (its nanoseconds do not fit a u64)"
            ));
        };
        if let (Some(prev), Some(&prev_s)) = (last_ns, t.last())
            && ns <= prev
        {
            return bad(format!(
                "timestamp {v} s is not after the previous one ({prev_s} s) at nanosecond \
                 resolution"
            ));
        }
        last_ns = Some(ns);
        t.push(v);
    }
    Ok(t)
}

/// Writes `times` (s) to `path` in the `times.txt` format: one stamp a line, in exponent notation.
pub fn write_times(path: &Path, times: &[f64]) -> Result<()> {
    let mut s = String::with_capacity(times.len() * 14);
    for t in times {
        s.push_str(&format!("{t:.6e}\n"));
    }
    std::fs::write(path, s).map_err(|e| Error::io(path, e))
}

/// The seq 00-02 calibration `Tr` (velodyne -> cam0), used when no calib file is given.
pub fn default_tr() -> Matrix4<f64> {
    mat34(&[
        4.276802385584e-04,
        -9.999672484946e-01,
        -8.084491683471e-03,
        -1.198459927713e-02,
        -7.210626507497e-03,
        8.081198471645e-03,
        -9.999413164504e-01,
        -5.403984729748e-02,
        9.999738645903e-01,
        4.859485810390e-04,
        -7.206933692422e-03,
        -2.921968648686e-01,
    ])
}

/// Camera-frame pose -> velodyne-frame pose: `T_velo = Tr^-1 * P * Tr`. `Tr` must be rigid
/// (as [`read_calib_tr`] checks).
pub fn cam_to_velo(p: &Matrix4<f64>, tr: &Matrix4<f64>) -> Matrix4<f64> {
    tr.try_inverse().expect("Tr is invertible") * p * tr
}

/// Velodyne-frame pose -> camera-frame pose: `P = Tr * T_velo * Tr^-1`. `Tr` must be rigid
/// (as [`read_calib_tr`] checks).
pub fn velo_to_cam(t: &Matrix4<f64>, tr: &Matrix4<f64>) -> Matrix4<f64> {
    tr * t * tr.try_inverse().expect("Tr is invertible")
}

/// A KITTI odometry sequence on disk: `ROOT/sequences/XX/{velodyne/*.bin, calib.txt,
/// times.txt}` and, optionally, `ROOT/poses/XX.txt`.
#[derive(Clone, Debug)]
pub struct Dataset {
    /// The dataset root (the directory holding `sequences/` and `poses/`).
    pub root: PathBuf,
    /// The sequence name (`"00"`).
    pub seq: String,
    /// Velodyne files in frame order.
    pub scans: Vec<PathBuf>,
    /// velodyne -> cam0.
    pub tr: Matrix4<f64>,
    /// Timestamps (s), when `times.txt` exists.
    pub times: Option<Vec<f64>>,
    /// Ground truth in cam0 convention, when `poses/XX.txt` exists.
    pub poses: Option<Vec<Matrix4<f64>>>,
}

impl Dataset {
    /// Opens sequence `seq` under `root`: lists its sweeps and reads its calibration, and its
    /// stamps and ground truth when present (each must have one entry per sweep).
    pub fn open(root: impl AsRef<Path>, seq: &str) -> Result<Dataset> {
        let root = root.as_ref().to_path_buf();
        let seq = crate::io::files::plain_name("sequence", seq)?;
        let seq_dir = root.join("sequences").join(seq);
        let velo = seq_dir.join("velodyne");
        // By the number in each name, not its text: `9.bin` before `10.bin`.
        let scans = crate::io::files::numbered_files(&velo, "bin", "sweeps")?;
        let tr = read_calib_tr(&seq_dir.join("calib.txt"))?;
        let times_path = seq_dir.join("times.txt");
        let times = if times_path.exists() {
            let t = read_times(&times_path)?;
            // One stamp a sweep of the whole sequence (whatever window is selected later):
            // with fewer, sweeps past the last stamp would fall back to a made-up clock;
            // with more, the stamps belong to other sweeps (another sequence, or sweeps
            // missing from velodyne/), so which stamp is whose is unknown.
            if t.len() != scans.len() {
                return Err(Error::Mismatch(format!(
                    "{}: {} timestamps for {} sweeps in {} (one line a sweep)",
                    times_path.display(),
                    t.len(),
                    scans.len(),
                    velo.display()
                )));
            }
            Some(t)
        } else {
            None
        };
        let poses_path = root.join("poses").join(format!("{seq}.txt"));
        let poses = if poses_path.exists() {
            let p = read_poses(&poses_path)?;
            if p.len() != scans.len() {
                return Err(Error::Mismatch(format!(
                    "{}: {} poses for {} sweeps in {}",
                    poses_path.display(),
                    p.len(),
                    scans.len(),
                    velo.display()
                )));
            }
            Some(p)
        } else {
            None
        };
        Ok(Dataset {
            root,
            seq: seq.to_string(),
            scans,
            tr,
            times,
            poses,
        })
    }

    /// Number of sweeps in the sequence.
    pub fn len(&self) -> usize {
        self.scans.len()
    }

    /// Whether the sequence has no sweeps.
    pub fn is_empty(&self) -> bool {
        self.scans.is_empty()
    }

    /// Frame indices `start, start + step, ...`, at most `frames` of them (all when `None`).
    pub fn frame_indices(&self, start: usize, frames: Option<usize>, step: usize) -> Vec<usize> {
        let step = step.max(1);
        (start..self.len())
            .step_by(step)
            .take(frames.unwrap_or(usize::MAX))
            .collect()
    }

    /// Ground-truth poses of the selected frames (cam0), re-based so the first is identity
    /// (as a sequence starting there would be).
    pub fn gt_for(&self, idx: &[usize]) -> Option<Vec<Matrix4<f64>>> {
        let poses = self.poses.as_ref()?;
        let first = poses[*idx.first()?].try_inverse()?;
        Some(idx.iter().map(|&i| first * poses[i]).collect())
    }

    /// Timestamp of frame `i` in nanoseconds (10 Hz when there is no `times.txt`).
    pub fn stamp_ns(&self, i: usize) -> u64 {
        let t = self
            .times
            .as_ref()
            .and_then(|t| t.get(i).copied())
            .unwrap_or(i as f64 * 0.1);
        (t * 1e9).round() as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn velo_cam_round_trip() {
        let tr = default_tr();
        let mut p = Matrix4::identity();
        p[(0, 3)] = 1.5;
        p[(2, 3)] = 10.0;
        let back = velo_to_cam(&cam_to_velo(&p, &tr), &tr);
        assert!((back - p).abs().max() < 1e-12);
    }
}
