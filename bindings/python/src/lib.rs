//! The `houghlo` Python module: the odometry core of the `houghlo` crate (the code the CLI
//! runs) with numpy arrays in and out.
//!
//! Points go in as (N, 3) or (N, 4) float32 / float64 arrays. A C-contiguous float32
//! (N, 4) array is the core's point layout (`[f32; 4]` records) and is read where it lies;
//! every other layout is converted into a buffer the `Odometry` keeps and reuses. The GIL
//! is released while the core works, and a panic in the core becomes a `RuntimeError`.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};

use houghlo_core as core;
use nalgebra::{Isometry3, Matrix4};
use numpy::ndarray::{Array2, Array3, ArrayView2};
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArray3, PyArrayDescrMethods, PyArrayMethods,
    PyReadonlyArray2, PyUntypedArray, PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyOSError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use core::RawPoint;

// ---------------------------------------------------------------------------------------
// Errors

/// A core error as the Python exception of its kind, with the CLI's message: a file that
/// cannot be read is an `OSError`, every other error (a config key, a file's content,
/// mismatched inputs) a `ValueError`.
fn to_py(e: core::Error) -> PyErr {
    match e {
        core::Error::Io { .. } => PyOSError::new_err(e.to_string()),
        _ => PyValueError::new_err(e.to_string()),
    }
}

/// Runs `f`, turning a panic into a `RuntimeError` that carries the panic's message.
fn guarded<R>(what: &str, f: impl FnOnce() -> R) -> PyResult<R> {
    catch_unwind(AssertUnwindSafe(f)).map_err(|payload| {
        let msg = payload
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| payload.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "unknown panic".into());
        PyRuntimeError::new_err(format!("houghlo: internal error in {what}: {msg}"))
    })
}

fn bad(arg: &str, msg: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(format!("{arg}: {msg}"))
}

// ---------------------------------------------------------------------------------------
// Arrays in

/// `obj` as a numpy array (lists and other sequences are converted by numpy).
fn as_array<'py>(
    py: Python<'py>,
    obj: &Bound<'py, PyAny>,
    arg: &str,
) -> PyResult<Bound<'py, PyUntypedArray>> {
    if let Ok(a) = obj.cast::<PyUntypedArray>() {
        return Ok(a.clone());
    }
    let np = py.import("numpy")?;
    let a = np
        .call_method1("asarray", (obj,))
        .map_err(|e| bad(arg, format!("not convertible to a numpy array ({e})")))?;
    a.cast_into::<PyUntypedArray>()
        .map_err(|_| bad(arg, "not convertible to a numpy array"))
}

fn shape_text(shape: &[usize]) -> String {
    let parts: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    if parts.len() == 1 {
        format!("({},)", parts[0])
    } else {
        format!("({})", parts.join(", "))
    }
}

/// The element type of `a`: float32 or float64, else a `ValueError` naming `arg`.
fn float_kind(py: Python<'_>, a: &Bound<'_, PyUntypedArray>, arg: &str) -> PyResult<bool> {
    let dt = a.dtype();
    if dt.is_equiv_to(&numpy::dtype::<f32>(py)) {
        Ok(false)
    } else if dt.is_equiv_to(&numpy::dtype::<f64>(py)) {
        Ok(true)
    } else {
        Err(bad(
            arg,
            format!("expected float32 or float64 values, got {dt}"),
        ))
    }
}

/// A 2-D float array of `a` as f64 values (any order or strides).
fn with_view2<R>(
    py: Python<'_>,
    a: &Bound<'_, PyUntypedArray>,
    arg: &str,
    f: impl FnOnce(ArrayView2<'_, f64>) -> R,
) -> PyResult<R> {
    if float_kind(py, a, arg)? {
        let a = a
            .cast::<PyArray2<f64>>()
            .map_err(|_| bad(arg, "expected a 2-D array"))?;
        let ro = a.try_readonly().map_err(|e| bad(arg, e))?;
        Ok(f(ro.as_array()))
    } else {
        let a = a
            .cast::<PyArray2<f32>>()
            .map_err(|_| bad(arg, "expected a 2-D array"))?;
        let ro = a.try_readonly().map_err(|e| bad(arg, e))?;
        Ok(f(ro.as_array().mapv(f64::from).view()))
    }
}

/// Points of a sweep: borrowed from a C-contiguous float32 (N, 4) array, or converted into
/// `scratch` (reused, so a stream of sweeps allocates only when a sweep is larger than any
/// before).
enum Points<'py> {
    Borrowed(PyReadonlyArray2<'py, f32>),
    Copied,
}

/// Checks `obj` as the points of a sweep (shape, type, finite, non-empty) and makes them
/// readable as `[f32; 4]` records: see [`Points`].
fn points_in<'py>(
    py: Python<'py>,
    obj: &Bound<'py, PyAny>,
    arg: &str,
    scratch: &mut Vec<RawPoint>,
) -> PyResult<Points<'py>> {
    let a = as_array(py, obj, arg)?;
    let shape = a.shape().to_vec();
    if shape.len() != 2 || !(shape[1] == 3 || shape[1] == 4) {
        return Err(bad(
            arg,
            format!(
                "expected an (N, 3) or (N, 4) array of x, y, z[, reflectance], got shape {}",
                shape_text(&shape)
            ),
        ));
    }
    if shape[0] == 0 {
        return Err(bad(arg, "empty (0 points)"));
    }
    let f64s = float_kind(py, &a, arg)?;
    if !f64s && shape[1] == 4 && a.is_c_contiguous() {
        let ro = a
            .cast::<PyArray2<f32>>()
            .map_err(|_| bad(arg, "expected a 2-D array"))?
            .try_readonly()
            .map_err(|e| bad(arg, e))?;
        let flat = ro.as_slice().map_err(|e| bad(arg, e))?;
        let pts: &[RawPoint] = bytemuck::cast_slice(flat);
        check_finite(pts, arg)?;
        return Ok(Points::Borrowed(ro));
    }
    scratch.clear();
    if f64s {
        copy_points::<f64>(&a, arg, scratch, |v| v as f32)?;
    } else {
        copy_points::<f32>(&a, arg, scratch, |v| v)?;
    }
    check_finite(scratch, arg)?;
    Ok(Points::Copied)
}

/// Appends the rows of the 2-D array `a` of `T` (any order or strides, 3 or 4 columns) to
/// `scratch` as `[f32; 4]` records (reflectance 0 for 3 columns).
fn copy_points<T: numpy::Element + Copy>(
    a: &Bound<'_, PyUntypedArray>,
    arg: &str,
    scratch: &mut Vec<RawPoint>,
    to_f32: fn(T) -> f32,
) -> PyResult<()> {
    let a = a
        .cast::<PyArray2<T>>()
        .map_err(|_| bad(arg, "expected a 2-D array"))?;
    let ro = a.try_readonly().map_err(|e| bad(arg, e))?;
    let cols = a.shape()[1];
    // A C-contiguous array is read as a slice of rows (no per-element index arithmetic);
    // `as_slice` also accepts a Fortran-ordered array, whose slice is by columns.
    if let (true, Ok(flat)) = (a.is_c_contiguous(), ro.as_slice()) {
        scratch.extend(flat.chunks_exact(cols).map(|r| {
            let i = if cols == 4 { to_f32(r[3]) } else { 0.0 };
            [to_f32(r[0]), to_f32(r[1]), to_f32(r[2]), i]
        }));
        return Ok(());
    }
    let v = ro.as_array();
    let four = cols == 4;
    scratch.extend(v.rows().into_iter().map(|r| {
        let i = if four { to_f32(r[3]) } else { 0.0 };
        [to_f32(r[0]), to_f32(r[1]), to_f32(r[2]), i]
    }));
    Ok(())
}

impl Points<'_> {
    fn slice<'a>(&'a self, scratch: &'a [RawPoint]) -> &'a [RawPoint] {
        match self {
            Points::Borrowed(ro) => {
                bytemuck::cast_slice(ro.as_slice().expect("checked C-contiguous in points_in"))
            }
            Points::Copied => scratch,
        }
    }
}

fn check_finite(pts: &[RawPoint], arg: &str) -> PyResult<()> {
    match pts
        .iter()
        .position(|p| !(p[0].is_finite() && p[1].is_finite() && p[2].is_finite()))
    {
        Some(i) => Err(bad(
            arg,
            format!("point {i} has a non-finite coordinate (NaN or inf): drop such points first"),
        )),
        None => Ok(()),
    }
}

/// Per-point times (s, offsets from the stamp), one per point.
fn times_in(py: Python<'_>, obj: &Bound<'_, PyAny>, n: usize) -> PyResult<Vec<f32>> {
    let arg = "times";
    let a = as_array(py, obj, arg)?;
    let shape = a.shape().to_vec();
    if shape != [n] {
        return Err(bad(
            arg,
            format!(
                "expected shape ({n},), one time a point, got shape {}",
                shape_text(&shape)
            ),
        ));
    }
    let out: Vec<f32> = if float_kind(py, &a, arg)? {
        let a = a
            .cast::<PyArray1<f64>>()
            .map_err(|_| bad(arg, "expected a 1-D array"))?;
        a.try_readonly()
            .map_err(|e| bad(arg, e))?
            .as_array()
            .iter()
            .map(|&t| t as f32)
            .collect()
    } else {
        let a = a
            .cast::<PyArray1<f32>>()
            .map_err(|_| bad(arg, "expected a 1-D array"))?;
        a.try_readonly()
            .map_err(|e| bad(arg, e))?
            .as_array()
            .to_vec()
    };
    if let Some(i) = out.iter().position(|t| !t.is_finite()) {
        return Err(bad(arg, format!("time {i} is not finite")));
    }
    Ok(out)
}

/// A stack of poses, (N, 3, 4) or (N, 4, 4) (a missing last row is `0 0 0 1`).
fn poses_in(py: Python<'_>, obj: &Bound<'_, PyAny>, arg: &str) -> PyResult<Vec<Matrix4<f64>>> {
    let a = as_array(py, obj, arg)?;
    let shape = a.shape().to_vec();
    if shape.len() != 3 || !(shape[1] == 3 || shape[1] == 4) || shape[2] != 4 {
        return Err(bad(
            arg,
            format!(
                "expected an (N, 3, 4) or (N, 4, 4) array of poses, got shape {}",
                shape_text(&shape)
            ),
        ));
    }
    let rows = shape[1];
    let flat: Vec<f64> = if float_kind(py, &a, arg)? {
        let a = a
            .cast::<PyArray3<f64>>()
            .map_err(|_| bad(arg, "expected a 3-D array"))?;
        a.try_readonly()
            .map_err(|e| bad(arg, e))?
            .as_array()
            .iter()
            .copied()
            .collect()
    } else {
        let a = a
            .cast::<PyArray3<f32>>()
            .map_err(|_| bad(arg, "expected a 3-D array"))?;
        a.try_readonly()
            .map_err(|e| bad(arg, e))?
            .as_array()
            .iter()
            .map(|&v| v as f64)
            .collect()
    };
    let poses: Vec<Matrix4<f64>> = flat
        .chunks(rows * 4)
        .map(|c| {
            let mut m = Matrix4::identity();
            for r in 0..rows {
                for k in 0..4 {
                    m[(r, k)] = c[r * 4 + k];
                }
            }
            m
        })
        .collect();
    if let Some(i) = poses.iter().position(|m| m.iter().any(|v| !v.is_finite())) {
        return Err(bad(arg, format!("pose {i} has a non-finite value")));
    }
    Ok(poses)
}

/// A 4x4 rigid transform (`arg` names it in errors).
fn rigid_in(py: Python<'_>, obj: &Bound<'_, PyAny>, arg: &str) -> PyResult<Isometry3<f64>> {
    let a = as_array(py, obj, arg)?;
    let shape = a.shape().to_vec();
    if shape != [4, 4] {
        return Err(bad(
            arg,
            format!("expected a 4x4 matrix, got shape {}", shape_text(&shape)),
        ));
    }
    let mut v = [0.0; 16];
    with_view2(py, &a, arg, |m| {
        for (i, x) in m.iter().enumerate() {
            v[i] = *x;
        }
    })?;
    core::geometry::from_row_major(&v).ok_or_else(|| {
        bad(
            arg,
            "not a rigid transform (rotation block must be orthonormal with det +1, last row 0 0 0 1)",
        )
    })
}

// ---------------------------------------------------------------------------------------
// Arrays out

fn mat_out<'py>(py: Python<'py>, m: &Matrix4<f64>) -> Bound<'py, PyArray2<f64>> {
    Array2::from_shape_fn((4, 4), |(r, c)| m[(r, c)]).into_pyarray(py)
}

fn mats_out<'py>(py: Python<'py>, ms: &[Matrix4<f64>]) -> Bound<'py, PyArray3<f64>> {
    Array3::from_shape_fn((ms.len(), 4, 4), |(i, r, c)| ms[i][(r, c)]).into_pyarray(py)
}

fn points_out<'py>(py: Python<'py>, pts: Vec<RawPoint>) -> Bound<'py, PyArray2<f32>> {
    let n = pts.len();
    let flat: Vec<f32> = bytemuck::cast_slice(&pts).to_vec();
    Array2::from_shape_vec((n, 4), flat)
        .expect("n records of 4 values")
        .into_pyarray(py)
}

/// A serde value as the Python object `json.loads` makes of it.
fn json_out<'py>(py: Python<'py>, v: &impl serde::Serialize) -> PyResult<Bound<'py, PyAny>> {
    let text = serde_json::to_string(v).map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
    py.import("json")?.call_method1("loads", (text,))
}

// ---------------------------------------------------------------------------------------
// Config

/// The odometry's configuration: the built-in defaults (`configs/kitti.toml`), a TOML file
/// or a dict, validated as the CLI validates it.
///
/// >>> cfg = houghlo.Config.from_dict({"threads": 1, "odometry.map.voxel_size": 1.0})
/// >>> cfg.to_dict()["threads"]
/// 1
#[pyclass(module = "houghlo", frozen)]
struct Config {
    inner: core::Config,
}

/// Nested tables of a dict whose keys may be dotted (`"icp.map.max_iterations"`).
fn nest(v: serde_json::Value) -> Result<serde_json::Value, String> {
    let serde_json::Value::Object(map) = v else {
        return Ok(v);
    };
    let mut out = serde_json::Map::new();
    for (k, v) in map {
        let v = nest(v)?;
        let mut parts = k.split('.').collect::<Vec<_>>();
        let last = parts.pop().expect("split yields at least one part");
        let mut table = &mut out;
        for p in parts {
            let entry = table
                .entry(p.to_string())
                .or_insert_with(|| serde_json::Value::Object(Default::default()));
            table = entry.as_object_mut().ok_or_else(|| {
                format!("config key `{k}`: `{p}` is set to a value and used as a section")
            })?;
        }
        match (table.get_mut(last), v) {
            (Some(serde_json::Value::Object(a)), serde_json::Value::Object(b)) => a.extend(b),
            (_, v) => {
                table.insert(last.to_string(), v);
            }
        }
    }
    Ok(serde_json::Value::Object(out))
}

impl Config {
    fn from_dict_inner(py: Python<'_>, d: &Bound<'_, PyDict>) -> PyResult<core::Config> {
        let text: String = py
            .import("json")?
            .call_method1("dumps", (d,))
            .map_err(|e| bad("config", format!("not representable as TOML ({e})")))?
            .extract()?;
        let json: serde_json::Value = serde_json::from_str(&text).map_err(|e| bad("config", e))?;
        let json = nest(json).map_err(|e| bad("<dict>", e))?;
        let value = toml::Value::try_from(json)
            .map_err(|e| bad("config", format!("not representable as TOML ({e})")))?;
        let toml_text = toml::to_string(&value).map_err(|e| bad("config", e))?;
        core::Config::from_toml(&toml_text, Path::new("<dict>")).map_err(|e| match e {
            // The line of a parse error is a line of the TOML made from the dict: the key says
            // where the problem is.
            core::Error::Config { path, key, msg } => {
                let msg = match msg.rfind(" (line ") {
                    Some(i) if msg.ends_with(')') => msg[..i].to_string(),
                    _ => msg,
                };
                to_py(core::Error::Config { path, key, msg })
            }
            e => to_py(e),
        })
    }
}

#[pymethods]
impl Config {
    /// The built-in defaults (the same as `configs/kitti.toml`).
    #[new]
    fn new() -> PyResult<Config> {
        Ok(Config {
            inner: core::Config::load(None).map_err(to_py)?,
        })
    }

    /// Loads and validates a TOML file (missing keys take the defaults); a bad key raises
    /// `ValueError` with the CLI's message (`file: config key `a.b`: ...`).
    #[staticmethod]
    fn from_toml(path: PathBuf) -> PyResult<Config> {
        Ok(Config {
            inner: core::Config::from_file(&path).map_err(to_py)?,
        })
    }

    /// Parses and validates TOML text.
    #[staticmethod]
    fn from_toml_str(text: &str) -> PyResult<Config> {
        Ok(Config {
            inner: core::Config::from_toml(text, Path::new("<string>")).map_err(to_py)?,
        })
    }

    /// Builds and validates a config from a dict of sections (`{"icp": {"map": {...}}}`) or
    /// dotted keys (`{"icp.map.max_iterations": 10}`); missing keys take the defaults.
    #[staticmethod]
    fn from_dict(py: Python<'_>, d: &Bound<'_, PyDict>) -> PyResult<Config> {
        Ok(Config {
            inner: Config::from_dict_inner(py, d)?,
        })
    }

    /// Every key with its value, as nested dicts.
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        json_out(py, &self.inner)
    }

    /// The configuration as TOML text (what `from_toml_str` reads back).
    fn to_toml(&self) -> PyResult<String> {
        toml::to_string(&self.inner).map_err(|e| PyRuntimeError::new_err(e.to_string()))
    }

    /// Threads of the odometry's pool.
    #[getter]
    fn threads(&self) -> usize {
        self.inner.threads
    }

    fn __repr__(&self) -> String {
        format!(
            "houghlo.Config(threads={}, max_points={}, deskew={})",
            self.inner.threads,
            self.inner.capacity.max_points,
            self.inner.deskew.mode.as_str()
        )
    }

    fn __eq__(&self, other: &Config) -> bool {
        self.inner == other.inner
    }
}

/// `None` (the defaults), a `Config`, a dict or a TOML path.
fn config_arg(py: Python<'_>, obj: Option<&Bound<'_, PyAny>>) -> PyResult<core::Config> {
    let Some(obj) = obj.filter(|o| !o.is_none()) else {
        return core::Config::load(None).map_err(to_py);
    };
    if let Ok(c) = obj.cast::<Config>() {
        return Ok(c.get().inner.clone());
    }
    if let Ok(d) = obj.cast::<PyDict>() {
        return Config::from_dict_inner(py, d);
    }
    if let Ok(p) = obj.extract::<PathBuf>() {
        return core::Config::from_file(&p).map_err(to_py);
    }
    Err(bad(
        "config",
        "expected a houghlo.Config, a dict, a TOML path or None",
    ))
}

// ---------------------------------------------------------------------------------------
// Odometry

/// One sweep's estimate.
#[pyclass(module = "houghlo", frozen, get_all)]
struct Estimate {
    /// Pose of the sweep in the world (= first sweep) frame, 4x4, sensor convention.
    pose: Py<PyArray2<f64>>,
    /// Motion from the previous sweep (maps this sweep's points into the previous one's).
    delta: Py<PyArray2<f64>>,
    /// "ok", "recovered", "degenerate" or "fallback".
    status: &'static str,
    seq: u64,
    stamp_ns: u64,
    latency_ms: f64,
    peak_votes: u32,
    peak_ratio: f32,
    inliers: u32,
    icp_residual: f32,
    dropped_votes: u32,
    points: u32,
    icp_inlier_ratio: f32,
    degeneracy: f32,
    global_vote: bool,
    voted: bool,
    deskew: &'static str,
    weak_axis: (f32, f32, f32),
    weak_source: &'static str,
}

#[pymethods]
impl Estimate {
    /// The evidence behind the estimate (the `Health` of the core) as a dict.
    #[getter]
    fn health<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        d.set_item("peak_votes", self.peak_votes)?;
        d.set_item("peak_ratio", self.peak_ratio)?;
        d.set_item("inliers", self.inliers)?;
        d.set_item("icp_residual", self.icp_residual)?;
        d.set_item("dropped_votes", self.dropped_votes)?;
        d.set_item("points", self.points)?;
        d.set_item("icp_inlier_ratio", self.icp_inlier_ratio)?;
        d.set_item("degeneracy", self.degeneracy)?;
        d.set_item("global_vote", self.global_vote)?;
        d.set_item("voted", self.voted)?;
        d.set_item("deskew", self.deskew)?;
        d.set_item("weak_axis", self.weak_axis)?;
        d.set_item("weak_source", self.weak_source)?;
        Ok(d)
    }

    #[getter]
    fn stamp(&self) -> f64 {
        self.stamp_ns as f64 * 1e-9
    }

    fn __repr__(&self, py: Python<'_>) -> String {
        let p = self.pose.bind(py);
        let t = p
            .try_readonly()
            .map(|r| {
                let a = r.as_array();
                (a[[0, 3]], a[[1, 3]], a[[2, 3]])
            })
            .unwrap_or_default();
        format!(
            "houghlo.Estimate(seq={}, status='{}', t=({:.3}, {:.3}, {:.3}), latency_ms={:.1})",
            self.seq, self.status, t.0, t.1, t.2, self.latency_ms
        )
    }
}

fn estimate_out(py: Python<'_>, e: &core::PoseEstimate) -> PyResult<Estimate> {
    let h = &e.health;
    Ok(Estimate {
        pose: mat_out(py, &e.pose.to_homogeneous()).unbind(),
        delta: mat_out(py, &e.delta.to_homogeneous()).unbind(),
        status: e.status.as_str(),
        seq: e.seq,
        stamp_ns: e.stamp_ns,
        latency_ms: e.latency_ms,
        peak_votes: h.peak_votes,
        peak_ratio: h.peak_ratio,
        inliers: h.inliers,
        icp_residual: h.icp_residual,
        dropped_votes: h.dropped_votes,
        points: h.points,
        icp_inlier_ratio: h.icp_inlier_ratio,
        degeneracy: h.degeneracy,
        global_vote: h.global_vote,
        voted: h.voted,
        deskew: h.deskew.as_str(),
        weak_axis: (h.weak_axis[0], h.weak_axis[1], h.weak_axis[2]),
        weak_source: h.weak_source.as_str(),
    })
}

/// Stamp (ns) of a sweep given in seconds, rounded as the KITTI reader rounds `times.txt`.
fn stamp_ns(stamp: f64) -> PyResult<u64> {
    if !stamp.is_finite() || stamp < 0.0 {
        return Err(bad(
            "stamp",
            format!("expected a finite time >= 0 s, got {stamp}"),
        ));
    }
    Ok((stamp * 1e9).round() as u64)
}

/// LiDAR odometry: one sweep in, one pose out.
///
/// >>> odo = houghlo.Odometry()
/// >>> for points, stamp in houghlo.KittiSequence("kitti", "00"):
/// ...     est = odo.push(points, stamp=stamp)
/// >>> odo.poses.shape
/// (3, 4, 4)
#[pyclass(module = "houghlo")]
struct Odometry {
    odo: core::Odometry,
    /// The converted points of a sweep whose array is not the core's layout.
    scratch: Vec<RawPoint>,
    poses: Vec<Matrix4<f64>>,
    /// A panic left the core's state unknown: further pushes are refused.
    broken: bool,
}

#[pymethods]
impl Odometry {
    /// `config`: a `Config`, a dict, a TOML path or `None` (the defaults).
    #[new]
    #[pyo3(signature = (config=None))]
    fn new(py: Python<'_>, config: Option<&Bound<'_, PyAny>>) -> PyResult<Odometry> {
        let cfg = config_arg(py, config)?;
        let odo = py
            .detach(|| guarded("Odometry()", || core::Odometry::new(&cfg)))?
            .map_err(to_py)?;
        Ok(Odometry {
            odo,
            scratch: Vec::new(),
            poses: Vec::new(),
            broken: false,
        })
    }

    /// Registers one sweep and returns its `Estimate`.
    ///
    /// `points`: (N, 3) or (N, 4) float32/float64 (x, y, z[, reflectance]), read in place
    /// when it is a C-contiguous float32 (N, 4) array. `times`: per-point offsets (s) from
    /// the stamp, or None. `stamp`: the sweep's time (s); None is 0.1 s after the previous
    /// sweep (10 Hz from 0, as the KITTI reader without `times.txt`).
    #[pyo3(signature = (points, times=None, stamp=None))]
    fn push(
        &mut self,
        py: Python<'_>,
        points: &Bound<'_, PyAny>,
        times: Option<&Bound<'_, PyAny>>,
        stamp: Option<f64>,
    ) -> PyResult<Estimate> {
        if self.broken {
            return Err(PyRuntimeError::new_err(
                "houghlo: this Odometry failed internally earlier; make a new one",
            ));
        }
        let seq = self.odo.sweeps();
        let stamp_ns = match stamp {
            Some(s) => stamp_ns(s)?,
            None => stamp_ns(seq as f64 * 0.1)?,
        };
        let Odometry {
            odo,
            scratch,
            poses,
            broken,
        } = self;
        let pts = points_in(py, points, "points", scratch)?;
        let slice = pts.slice(scratch);
        let times = times
            .filter(|t| !t.is_none())
            .map(|t| times_in(py, t, slice.len()))
            .transpose()?;
        let sweep = core::Sweep::new(seq, stamp_ns, slice);
        let sweep = match &times {
            Some(t) => sweep.with_times(t),
            None => sweep,
        };
        let est = py.detach(|| guarded("Odometry.push", || odo.push(&sweep)));
        let est = est.inspect_err(|_| *broken = true)?;
        poses.push(est.pose.to_homogeneous());
        estimate_out(py, &est)
    }

    /// Forgets the trajectory, the motion prior and the map (the next sweep starts a new
    /// world frame); the buffers are kept.
    fn reset(&mut self) {
        self.odo.reset();
        self.poses.clear();
    }

    /// Every estimated pose since construction or `reset()`, (N, 4, 4).
    #[getter]
    fn poses<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray3<f64>> {
        mats_out(py, &self.poses)
    }

    /// The last sweep's pose, 4x4.
    #[getter]
    fn pose<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        mat_out(py, &self.odo.pose().to_homogeneous())
    }

    /// Sweeps pushed since construction or `reset()`.
    #[getter]
    fn sweeps(&self) -> u64 {
        self.odo.sweeps()
    }

    /// Voxels in the local map.
    #[getter]
    fn map_voxels(&self) -> usize {
        self.odo.map_voxels()
    }

    fn __len__(&self) -> usize {
        self.poses.len()
    }
}

// ---------------------------------------------------------------------------------------
// Registration

/// What `register` found.
#[pyclass(module = "houghlo", frozen, get_all)]
struct Registration {
    /// Source -> target, 4x4 (the prior, or the identity, when `success` is false).
    transform: Py<PyArray2<f64>>,
    /// A peak was found and its evidence meets the odometry's thresholds.
    success: bool,
    /// Why no peak was found (None when one was).
    failure: Option<String>,
    /// Why the evidence is not enough (None when `success`, or when no peak was found).
    why: Option<String>,
    votes: u32,
    second_votes: u32,
    peak_ratio: f64,
    peak_triplets: u32,
    correspondences: usize,
    inliers: usize,
    icp_residual: Option<f64>,
    icp_inliers: usize,
    icp_iterations: usize,
    icp_converged: bool,
    time_ms: f64,
    /// The evidence against the thresholds, as the CLI's `register --json` reports it.
    evidence: Py<PyAny>,
}

#[pymethods]
impl Registration {
    fn __repr__(&self) -> String {
        format!(
            "houghlo.Registration(success={}, votes={}, inliers={}, time_ms={:.1})",
            self.success, self.votes, self.inliers, self.time_ms
        )
    }

    fn __bool__(&self) -> bool {
        self.success
    }
}

/// Registers `source` to `target` (two sweeps, arrays as `Odometry.push` takes them) by
/// Hough voting and ICP; `prior` is a predicted source -> target 4x4. Returns a
/// `Registration` whose `transform` maps source points into the target frame.
///
/// The pair is registered without deskew (the CLI's `register` without `--deskew azimuth`).
#[pyfunction]
#[pyo3(signature = (source, target, prior=None, config=None))]
fn register(
    py: Python<'_>,
    source: &Bound<'_, PyAny>,
    target: &Bound<'_, PyAny>,
    prior: Option<&Bound<'_, PyAny>>,
    config: Option<&Bound<'_, PyAny>>,
) -> PyResult<Registration> {
    let cfg = config_arg(py, config)?;
    let prior = prior
        .filter(|p| !p.is_none())
        .map(|p| rigid_in(py, p, "prior"))
        .transpose()?;
    let (mut s_buf, mut t_buf) = (Vec::new(), Vec::new());
    let s = points_in(py, source, "source", &mut s_buf)?;
    let t = points_in(py, target, "target", &mut t_buf)?;
    let (src, tgt) = (s.slice(&s_buf), t.slice(&t_buf));
    let outcome = py.detach(|| {
        guarded("register", || -> core::Result<_> {
            let mut reg = core::Registration::new(&cfg)?;
            let r = reg.register_raw(src, tgt, prior.as_ref());
            let (ps, _) = reg
                .last_prepared()
                .expect("register_raw fills the internal slots");
            let polish = r.registered().and_then(|g| g.polish);
            let ev = core::registration::Evidence::of(&cfg, &r, polish.as_ref(), ps.stats.voxels);
            Ok((r, polish, ev))
        })
    })?;
    let (r, polish, ev) = outcome.map_err(to_py)?;
    let ok = r.registered().filter(|_| ev.enough());
    let fallback = prior.unwrap_or_else(Isometry3::identity);
    let transform = ok.map_or(fallback, |g| g.transform);
    Ok(Registration {
        transform: mat_out(py, &transform.to_homogeneous()).unbind(),
        success: ok.is_some(),
        failure: r.outcome.err().map(|f| f.to_string()),
        why: (r.outcome.is_ok() && !ev.enough()).then(|| ev.why()),
        votes: r.vote.votes,
        second_votes: r.vote.second_votes,
        peak_ratio: r.vote.peak_ratio,
        peak_triplets: r.vote.peak_triplets,
        correspondences: r.vote.correspondences,
        inliers: ok.map_or(0, |g| g.inliers),
        icp_residual: polish.map(|p| p.residual),
        icp_inliers: polish.map_or(0, |p| p.inliers),
        icp_iterations: polish.map_or(0, |p| p.iterations),
        icp_converged: polish.is_some_and(|p| p.converged),
        time_ms: r.time_ms.total,
        evidence: json_out(py, &ev)?.unbind(),
    })
}

// ---------------------------------------------------------------------------------------
// Evaluation and files

/// The KITTI devkit metric (with its short variant), ATE and RPE of `est` against `gt`:
/// the dict of the CLI's `eval --json`. Each is an (N, 3, 4) / (N, 4, 4) array of
/// camera-frame poses or a KITTI poses file.
#[pyfunction]
fn eval_kitti<'py>(
    py: Python<'py>,
    gt: &Bound<'py, PyAny>,
    est: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyAny>> {
    let path = |o: &Bound<'py, PyAny>| -> Option<PathBuf> {
        if o.cast::<PyUntypedArray>().is_ok() || o.cast::<PyList>().is_ok() {
            None
        } else {
            o.extract::<PathBuf>().ok()
        }
    };
    let metrics = match (path(gt), path(est)) {
        (Some(g), Some(e)) => py
            .detach(|| guarded("eval_kitti", || core::eval::evaluate_files(&g, &e)))?
            .map_err(to_py)?,
        (g, e) => {
            let g = match g {
                Some(p) => core::kitti::read_poses(&p).map_err(to_py)?,
                None => poses_in(py, gt, "gt")?,
            };
            let e = match e {
                Some(p) => core::kitti::read_poses(&p).map_err(to_py)?,
                None => poses_in(py, est, "est")?,
            };
            py.detach(|| guarded("eval_kitti", || core::eval::evaluate(&g, &e)))?
                .map_err(to_py)?
        }
    };
    json_out(py, &metrics)
}

/// A KITTI velodyne `.bin` sweep as an (N, 4) float32 array (non-finite points dropped, as
/// the CLI's reader drops them).
#[pyfunction]
fn read_kitti_bin<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let pts = py.detach(|| core::kitti::read_bin(&path)).map_err(to_py)?.0;
    Ok(points_out(py, pts))
}

/// A PCD sweep (ascii, binary or binary_compressed) as an (N, 4) float32 array.
#[pyfunction]
fn read_pcd<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let pts = py.detach(|| core::pcd::read_pcd(&path)).map_err(to_py)?.0;
    Ok(points_out(py, pts))
}

/// A KITTI poses file as an (N, 4, 4) array.
#[pyfunction]
fn read_kitti_poses<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyArray3<f64>>> {
    let poses = core::kitti::read_poses(&path).map_err(to_py)?;
    Ok(mats_out(py, &poses))
}

/// Sensor-frame poses (N, 4, 4) in the camera frame of a KITTI calibration `Tr`
/// (`Tr @ P @ inv(Tr)`, the conversion `houghlo replay` writes its poses with).
#[pyfunction]
fn velo_to_cam<'py>(
    py: Python<'py>,
    poses: &Bound<'py, PyAny>,
    tr: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray3<f64>>> {
    let ps = poses_in(py, poses, "poses")?;
    let tr = {
        let a = as_array(py, tr, "tr")?;
        let shape = a.shape().to_vec();
        if shape != [4, 4] && shape != [3, 4] {
            return Err(bad(
                "tr",
                format!(
                    "expected a 3x4 or 4x4 matrix, got shape {}",
                    shape_text(&shape)
                ),
            ));
        }
        let mut m = Matrix4::identity();
        with_view2(py, &a, "tr", |v| {
            for ((r, c), x) in v.indexed_iter() {
                m[(r, c)] = *x;
            }
        })?;
        if m.try_inverse().is_none() {
            return Err(bad("tr", "not invertible"));
        }
        m
    };
    let out: Vec<Matrix4<f64>> = ps
        .iter()
        .map(|p| core::kitti::velo_to_cam(p, &tr))
        .collect();
    Ok(mats_out(py, &out))
}

/// A KITTI odometry sequence (`ROOT/sequences/SEQ/velodyne/*.bin`, `calib.txt`, optional
/// `times.txt` and `ROOT/poses/SEQ.txt`); iterating yields `(points, stamp)`.
///
/// >>> seq = houghlo.KittiSequence("/data/kitti", "00")
/// >>> odo = houghlo.Odometry()
/// >>> for points, stamp in seq:
/// ...     odo.push(points, stamp=stamp)
/// >>> cam = houghlo.velo_to_cam(odo.poses, seq.tr)
#[pyclass(module = "houghlo", frozen)]
struct KittiSequence {
    ds: core::kitti::Dataset,
}

#[pymethods]
impl KittiSequence {
    #[new]
    fn new(root: PathBuf, seq: &str) -> PyResult<KittiSequence> {
        Ok(KittiSequence {
            ds: core::kitti::Dataset::open(&root, seq).map_err(to_py)?,
        })
    }

    fn __len__(&self) -> usize {
        self.ds.len()
    }

    /// Sweep `i` as an (N, 4) float32 array.
    fn __getitem__<'py>(&self, py: Python<'py>, i: isize) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let n = self.ds.len() as isize;
        let j = if i < 0 { i + n } else { i };
        if j < 0 || j >= n {
            return Err(pyo3::exceptions::PyIndexError::new_err(format!(
                "sweep {i} out of range ({n} sweeps)"
            )));
        }
        read_kitti_bin(py, self.ds.scans[j as usize].clone())
    }

    /// Time of sweep `i` (s): `times.txt`, or 10 Hz from 0 without it.
    fn stamp(&self, i: usize) -> PyResult<f64> {
        if i >= self.ds.len() {
            return Err(pyo3::exceptions::PyIndexError::new_err(format!(
                "sweep {i} out of range ({} sweeps)",
                self.ds.len()
            )));
        }
        Ok(self.ds.stamp_ns(i) as f64 * 1e-9)
    }

    /// The sweeps' `.bin` files, in order.
    #[getter]
    fn files(&self) -> Vec<PathBuf> {
        self.ds.scans.clone()
    }

    /// velodyne -> cam0 (`Tr` of `calib.txt`), 4x4.
    #[getter]
    fn tr<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        mat_out(py, &self.ds.tr)
    }

    /// Ground truth (cam0, the first pose the identity) as (N, 4, 4), or None without
    /// `poses/SEQ.txt`: what `houghlo replay` scores against.
    #[getter]
    fn gt<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray3<f64>>> {
        let idx: Vec<usize> = (0..self.ds.len()).collect();
        self.ds.gt_for(&idx).map(|g| mats_out(py, &g))
    }

    fn __iter__(slf: PyRef<'_, Self>) -> KittiIter {
        KittiIter {
            seq: slf.into(),
            next: 0,
        }
    }
}

#[pyclass(module = "houghlo")]
struct KittiIter {
    seq: Py<KittiSequence>,
    next: usize,
}

#[pymethods]
impl KittiIter {
    fn __iter__(slf: PyRef<'_, Self>) -> PyRef<'_, Self> {
        slf
    }

    fn __next__<'py>(
        &mut self,
        py: Python<'py>,
    ) -> PyResult<Option<(Bound<'py, PyArray2<f32>>, f64)>> {
        let seq = self.seq.get();
        if self.next >= seq.ds.len() {
            return Ok(None);
        }
        let i = self.next;
        self.next += 1;
        Ok(Some((seq.__getitem__(py, i as isize)?, seq.stamp(i)?)))
    }
}

/// Panics inside the same guard as `push` and `register`: the tests' check that a panic in
/// the core becomes an exception and never takes the interpreter down.
#[pyfunction]
fn _panic_for_test(py: Python<'_>) -> PyResult<()> {
    py.detach(|| guarded("_panic_for_test", || panic!("a deliberate panic")))
}

/// Whether `push` reads `points` where they lie (true) or converts them into its buffer
/// (false): the tests' check of the no-copy promise. Raises as `push` does on bad points.
#[pyfunction]
fn _borrows(py: Python<'_>, points: &Bound<'_, PyAny>) -> PyResult<bool> {
    let mut scratch = Vec::new();
    Ok(matches!(
        points_in(py, points, "points", &mut scratch)?,
        Points::Borrowed(_)
    ))
}

#[pymodule]
fn _houghlo(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_class::<Config>()?;
    m.add_class::<Odometry>()?;
    m.add_class::<Estimate>()?;
    m.add_class::<Registration>()?;
    m.add_class::<KittiSequence>()?;
    m.add_function(wrap_pyfunction!(register, m)?)?;
    m.add_function(wrap_pyfunction!(eval_kitti, m)?)?;
    m.add_function(wrap_pyfunction!(read_kitti_bin, m)?)?;
    m.add_function(wrap_pyfunction!(read_pcd, m)?)?;
    m.add_function(wrap_pyfunction!(read_kitti_poses, m)?)?;
    m.add_function(wrap_pyfunction!(velo_to_cam, m)?)?;
    m.add_function(wrap_pyfunction!(_panic_for_test, m)?)?;
    m.add_function(wrap_pyfunction!(_borrows, m)?)?;
    Ok(())
}
