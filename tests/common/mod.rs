//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::PathBuf;
use std::process::Output;

/// `../shared/data` next to the repository (or `$HOUGHLO_SHARED_DATA`). Tests that need it
/// call this: when it is absent they print why and skip, unless `HOUGHLO_REQUIRE_DATA=1`
/// (set by `.ci/run`), where a missing folder fails the test.
pub fn shared_data() -> Option<PathBuf> {
    let dir = std::env::var_os("HOUGHLO_SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data"));
    if dir.is_dir() {
        return Some(dir);
    }
    if std::env::var("HOUGHLO_REQUIRE_DATA").is_ok_and(|v| v == "1") {
        panic!(
            "{} is missing and HOUGHLO_REQUIRE_DATA=1: this test needs the shared data",
            dir.display()
        );
    }
    eprintln!("SKIP: {} not found (shared data absent)", dir.display());
    None
}

/// Path of the built `houghlo` binary, for tests that run it as a process (it is built with
/// the `cli` feature only).
#[cfg(feature = "cli")]
pub fn houghlo_bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_houghlo"))
}

/// Runs `houghlo` with `args` to completion, its stdout and stderr captured (strings and
/// paths together: `os![...]`).
#[cfg(feature = "cli")]
pub fn houghlo<S: AsRef<std::ffi::OsStr>>(args: impl IntoIterator<Item = S>) -> Output {
    let args: Vec<S> = args.into_iter().collect();
    std::process::Command::new(houghlo_bin())
        .args(&args)
        .output()
        .unwrap_or_else(|e| panic!("running houghlo {:?}: {e}", os_args(&args)))
}

/// The stdout of a run that must have succeeded; otherwise panics with its status and
/// stderr.
pub fn ok(o: &Output) -> String {
    assert!(
        o.status.success(),
        "failed ({}): {}",
        o.status,
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// The stderr of a run that must have failed; otherwise panics with its stdout.
pub fn failed(o: &Output) -> String {
    assert!(
        !o.status.success(),
        "succeeded, expected an error: {}",
        String::from_utf8_lossy(&o.stdout)
    );
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[cfg(feature = "cli")]
fn os_args<S: AsRef<std::ffi::OsStr>>(args: &[S]) -> Vec<&std::ffi::OsStr> {
    args.iter().map(|a| a.as_ref()).collect()
}

/// Command-line arguments of mixed types (`&str`, `&Path`, `&String`) as one
/// `&[&OsStr]`, for [`houghlo`].
#[allow(unused_macros)]
macro_rules! os {
    ($($a:expr),* $(,)?) => { &[$(std::ffi::OsStr::new($a)),*] as &[&std::ffi::OsStr] };
}

/// The Python interpreter with the `iceoryx2` package for tests of `python/`: env
/// `HOUGHLO_PYTHON`, else `target/python-venv/bin/python3` (made by `scripts/python_env.sh`
/// or `.ci/run`) when it exists. Otherwise the test prints why and skips, unless
/// `HOUGHLO_REQUIRE_PYTHON=1` (set by `.ci/run`), where it fails.
pub fn python() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("HOUGHLO_PYTHON") {
        return Some(PathBuf::from(p));
    }
    let venv = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("target/python-venv/bin/python3");
    if venv.exists() {
        return Some(venv);
    }
    if std::env::var("HOUGHLO_REQUIRE_PYTHON").is_ok_and(|v| v == "1") {
        panic!(
            "no Python environment ({} missing, HOUGHLO_PYTHON unset) and \
             HOUGHLO_REQUIRE_PYTHON=1: run scripts/python_env.sh",
            venv.display()
        );
    }
    eprintln!(
        "SKIP: no Python environment ({} missing, HOUGHLO_PYTHON unset; \
         scripts/python_env.sh makes it)",
        venv.display()
    );
    None
}

/// `python/houghlo_publisher.py` of this repository.
pub fn python_publisher() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("python/houghlo_publisher.py")
}

/// Every regular file under `dir` (its path relative to `dir`) with its bytes, sorted: a
/// snapshot of a written or an untouched tree to compare.
pub fn files_under(dir: &std::path::Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir).unwrap().display().to_string();
                out.push((rel, std::fs::read(&p).unwrap()));
            }
        }
    }
    out.sort();
    out
}

/// A small street: ground, two walls and poles, seen from a sensor moving 0.5 m per sweep
/// along x (about 4k points a sweep, so the odometry is quick even in debug builds).
pub fn street_sweep(k: usize) -> Vec<houghlo::RawPoint> {
    let ox = 0.5 * k as f32;
    let mut world = Vec::new();
    for i in -30..60 {
        for j in -10..=10 {
            world.push([i as f32, j as f32 * 0.8, -1.7]);
        }
        for z in 0..6 {
            for side in [-8.0f32, 8.0] {
                world.push([i as f32 + 0.25, side, -1.7 + z as f32 * 0.5]);
            }
        }
    }
    for p in 0..12 {
        for z in 0..10 {
            world.push([
                -20.0 + p as f32 * 7.0,
                5.0 - (p % 3) as f32 * 4.0,
                -1.7 + z as f32 * 0.3,
            ]);
        }
    }
    world
        .into_iter()
        .map(|[x, y, z]| [x - ox, y, z, 0.5])
        .filter(|p| (p[0] * p[0] + p[1] * p[1]).sqrt() > 3.5)
        .collect()
}
