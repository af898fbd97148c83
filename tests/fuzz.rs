//! Fuzzing of every input parser and of the IPC sweep-sample validation, on stable Rust with
//! proptest (TESTING.md says why, how long the CI run is and how to run a longer one).
//!
//! Each target gets two kinds of input: structured generators (files shaped like the real
//! format, with hostile values where the format has numbers, counts and names) and
//! mutations (bit flips, byte edits, inserted tokens, cut and repeated ranges) of the seed
//! files in `tests/corpus/<target>/`. The properties, for every input:
//! - the parser returns, never panics;
//! - an error is one line and names the file;
//! - a successful parse satisfies its type's invariants (finite values, rigid poses,
//!   increasing stamps, a config that validates and round-trips);
//! - no single allocation exceeds a bound proportional to the input ([`alloc_bound`]): a
//!   count in a header is not trusted before the body is checked.
//!
//! `corpus_replays` runs every corpus file through the same checks and asserts its outcome
//! from its name (`ok-*` parses, `err-*` is refused); crashing inputs the fuzzer found are
//! kept there as `err-crash-*` / `ok-crash-*` regression cases.
//!
//! Cases per target: `PROPTEST_CASES` (default [`DEFAULT_CASES`], about 40 s in all on 2
//! cores in a release build); seed: `PROPTEST_RNG_SEED` (default fixed, so CI runs are
//! reproducible; set it to explore further).

use std::cell::Cell;
use std::path::{Path, PathBuf};

use houghlo::error::Error;
use houghlo::kitti;
use nalgebra::{Isometry3, Matrix4, Translation3, UnitQuaternion, Vector3};
use proptest::collection::vec;
use proptest::prelude::*;
use proptest::sample::{Index, select};
use proptest::test_runner::{Config as RunnerConfig, RngSeed, TestCaseError, TestRunner};

// ---------------------------------------------------------------------------------------
// The largest single allocation of the current thread.

/// Forwards to [`std::alloc::System`] and records, per thread, the largest allocation
/// requested since the last [`reset_largest`].
struct WatchAlloc;

thread_local! {
    // `const` initialisation and a type without a destructor: reading or writing it never
    // allocates nor registers a destructor, so the allocator can use it.
    static LARGEST: Cell<usize> = const { Cell::new(0) };
}

#[inline]
fn note(size: usize) {
    // `try_with`: during thread teardown the slot may be gone; nothing is recorded then.
    let _ = LARGEST.try_with(|l| {
        if size > l.get() {
            l.set(size)
        }
    });
}

// SAFETY: every method forwards its arguments unchanged to `System`, which upholds the
// `GlobalAlloc` contract; the added work is a read and write of a const-initialised
// thread-local `Cell<usize>`, which neither allocates, nor re-enters the allocator, nor
// unwinds.
unsafe impl std::alloc::GlobalAlloc for WatchAlloc {
    unsafe fn alloc(&self, layout: std::alloc::Layout) -> *mut u8 {
        note(layout.size());
        // SAFETY: forwarded with the caller's layout, whose validity the caller guarantees.
        unsafe { std::alloc::System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: std::alloc::Layout) -> *mut u8 {
        note(layout.size());
        // SAFETY: as for `alloc`.
        unsafe { std::alloc::System.alloc_zeroed(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: std::alloc::Layout) {
        // SAFETY: the caller guarantees `ptr` came from this allocator (so from `System`,
        // as every allocation is forwarded) with this `layout`.
        unsafe { std::alloc::System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: std::alloc::Layout, new: usize) -> *mut u8 {
        note(new);
        // SAFETY: as for `dealloc`; `new` is valid by the caller's guarantee.
        unsafe { std::alloc::System.realloc(ptr, layout, new) }
    }
}

#[global_allocator]
static GLOBAL: WatchAlloc = WatchAlloc;

fn reset_largest() {
    LARGEST.with(|l| l.set(0));
}

fn largest() -> usize {
    LARGEST.with(|l| l.get())
}

/// The largest single allocation a parser may make for an input of `len` bytes: a few
/// times the input (a file read whole, vectors grown by doubling, a table per line) plus a
/// fixed amount (I/O buffers, the simulator's scene path of at most 100 km).
fn alloc_bound(len: usize) -> usize {
    32 * len + (16 << 20)
}

// ---------------------------------------------------------------------------------------
// Runner, checks and input strategies shared by the targets.

/// Cases per target when `PROPTEST_CASES` is not set.
const DEFAULT_CASES: u32 = 1500;

/// A runner with `PROPTEST_CASES` (else `default` cases) and `PROPTEST_RNG_SEED` (else a
/// fixed seed), without failure files: a failing input is kept in `tests/corpus/`.
fn runner(default: u32) -> TestRunner {
    let mut c = RunnerConfig {
        failure_persistence: None,
        ..RunnerConfig::default()
    };
    if std::env::var_os("PROPTEST_CASES").is_none() {
        c.cases = default;
    }
    if std::env::var_os("PROPTEST_RNG_SEED").is_none() {
        c.rng_seed = RngSeed::Fixed(0x5eed_f022);
    }
    eprintln!("fuzz: {} cases, seed {:?}", c.cases, c.rng_seed);
    TestRunner::new(c)
}

/// Runs `check` on every input `strategy` makes; panics with the smallest failing input.
fn fuzz<S: Strategy>(
    default_cases: u32,
    strategy: S,
    check: impl Fn(S::Value) -> Result<(), TestCaseError>,
) where
    S::Value: std::fmt::Debug,
{
    if let Err(e) = runner(default_cases).run(&strategy, check) {
        panic!("{e}");
    }
}

/// An error must be one line and name `file`.
fn check_error(e: &Error, file: &Path) -> Result<(), TestCaseError> {
    let s = e.to_string();
    prop_assert!(
        !s.contains('\n') && !s.contains('\r'),
        "multi-line error: {s:?}"
    );
    prop_assert!(
        s.contains(&file.display().to_string()),
        "error does not name {}: {s}",
        file.display()
    );
    Ok(())
}

/// Runs `parse` on `bytes` written to `name` in a fresh directory, checking the allocation
/// bound and, on failure, the error; returns the parsed value.
fn parse_file<T>(
    name: &str,
    bytes: &[u8],
    parse: impl FnOnce(&Path) -> houghlo::Result<T>,
) -> Result<(PathBuf, houghlo::Result<T>, tempfile::TempDir), TestCaseError> {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(name);
    std::fs::write(&path, bytes).unwrap();
    reset_largest();
    let r = parse(&path);
    let big = largest();
    prop_assert!(
        big <= alloc_bound(bytes.len()),
        "an allocation of {big} bytes for an input of {} bytes",
        bytes.len()
    );
    if let Err(e) = &r {
        check_error(e, &path)?;
    }
    Ok((path, r, dir))
}

/// Numbers as a hostile file would write them.
fn number() -> impl Strategy<Value = String> {
    prop_oneof![
        4 => (-1e3f64..1e3).prop_map(|v| format!("{v}")),
        2 => any::<f64>().prop_map(|v| format!("{v:e}")),
        1 => any::<i64>().prop_map(|v| v.to_string()),
        2 => select(TOKENS.to_vec()).prop_map(str::to_string),
    ]
}

/// Tokens spliced into text inputs: special floats, integer limits, separators, other
/// lines' prefixes, non-ASCII whitespace and invalid UTF-8 (as lossy text).
const TOKENS: &[&str] = &[
    "nan",
    "NaN",
    "inf",
    "-inf",
    "infinity",
    "1e309",
    "-1e309",
    "1e308",
    "4.9e-324",
    "-0",
    "0",
    "1",
    "-1",
    "1e7",
    "1.0000001e7",
    "9007199254740993",
    "18446744073709551615",
    "18446744073709551616",
    "9223372036854775807",
    "-9223372036854775808",
    "4294967296",
    "0x10",
    "1_000",
    "+",
    "e",
    ".",
    "",
    " ",
    "\t",
    "\n",
    "\r\n",
    "\n\n",
    "\u{0}",
    "\u{2028}",
    "\u{85}",
    "\u{feff}",
    "\u{fffd}",
    "Tr:",
    "P0:",
    "ply",
    "end_header",
    "element vertex 4294967297",
    "property float x",
    "property list uchar int x",
    "format ascii 1.0",
    "=",
    "[",
    "]",
    "[[",
    "\"",
    "'''",
    "#",
    "{",
    "}",
    ",",
    "\"a\nb\" = 1",
];

/// One edit of a seed file.
#[derive(Clone, Debug)]
enum Edit {
    FlipBit(Index, u8),
    SetByte(Index, u8),
    Insert(Index, String),
    InsertBytes(Index, Vec<u8>),
    Delete(Index, usize),
    Repeat(Index, usize, usize),
    Truncate(Index),
}

fn edit() -> impl Strategy<Value = Edit> {
    prop_oneof![
        (any::<Index>(), 0u8..8).prop_map(|(i, b)| Edit::FlipBit(i, b)),
        (any::<Index>(), any::<u8>()).prop_map(|(i, b)| Edit::SetByte(i, b)),
        (any::<Index>(), select(TOKENS.to_vec())).prop_map(|(i, t)| Edit::Insert(i, t.into())),
        (any::<Index>(), number()).prop_map(|(i, t)| Edit::Insert(i, t)),
        (any::<Index>(), vec(any::<u8>(), 1..16)).prop_map(|(i, b)| Edit::InsertBytes(i, b)),
        (any::<Index>(), 1usize..64).prop_map(|(i, n)| Edit::Delete(i, n)),
        (any::<Index>(), 1usize..64, 1usize..8).prop_map(|(i, n, k)| Edit::Repeat(i, n, k)),
        any::<Index>().prop_map(Edit::Truncate),
    ]
}

fn apply(mut b: Vec<u8>, edits: &[Edit]) -> Vec<u8> {
    for e in edits {
        let at = |i: &Index, b: &Vec<u8>| {
            if b.is_empty() {
                0
            } else {
                i.index(b.len() + 1)
            }
        };
        match e {
            Edit::FlipBit(i, bit) if !b.is_empty() => {
                let k = i.index(b.len());
                b[k] ^= 1 << bit;
            }
            Edit::SetByte(i, v) if !b.is_empty() => {
                let k = i.index(b.len());
                b[k] = *v;
            }
            Edit::Insert(i, t) => {
                let k = at(i, &b);
                b.splice(k..k, t.bytes());
            }
            Edit::InsertBytes(i, t) => {
                let k = at(i, &b);
                b.splice(k..k, t.iter().copied());
            }
            Edit::Delete(i, n) => {
                let k = at(i, &b).min(b.len());
                let end = (k + n).min(b.len());
                b.drain(k..end);
            }
            Edit::Repeat(i, n, times) => {
                let k = at(i, &b).min(b.len());
                let end = (k + n).min(b.len());
                let piece = b[k..end].to_vec();
                for _ in 0..*times {
                    b.splice(end..end, piece.iter().copied());
                }
            }
            Edit::Truncate(i) => {
                let k = at(i, &b).min(b.len());
                b.truncate(k);
            }
            _ => {}
        }
    }
    b
}

/// The seed files of `tests/corpus/<target>/`, sorted by name.
fn corpus(target: &str) -> Vec<(PathBuf, Vec<u8>)> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/corpus")
        .join(target);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_file())
        .collect();
    files.sort();
    assert!(!files.is_empty(), "{}: no seed files", dir.display());
    files
        .into_iter()
        .map(|p| {
            let b = std::fs::read(&p).unwrap();
            (p, b)
        })
        .collect()
}

/// Mutations of the seeds of `target`: a seed with 1-8 edits.
fn mutated(target: &str) -> impl Strategy<Value = Lossy> {
    let seeds: Vec<Vec<u8>> = corpus(target).into_iter().map(|(_, b)| b).collect();
    (select(seeds), vec(edit(), 1..8)).prop_map(|(s, e)| Lossy(apply(s, &e)))
}

/// Input bytes, shown as text in a failure report.
#[derive(Clone)]
struct Lossy(Vec<u8>);

impl std::fmt::Debug for Lossy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:?}", String::from_utf8_lossy(&self.0))
    }
}

/// A rigid pose's 12 KITTI values, sometimes spoiled (scaled, mirrored, singular, far, a
/// value replaced by a token), as text.
fn pose_line() -> impl Strategy<Value = String> {
    let rigid = (vec(-3.2f64..3.2, 3), vec(-1e3f64..1e3, 3)).prop_map(|(r, t)| {
        Isometry3::from_parts(
            Translation3::new(t[0], t[1], t[2]),
            UnitQuaternion::from_scaled_axis(Vector3::new(r[0], r[1], r[2])),
        )
        .to_homogeneous()
    });
    let spoil = prop_oneof![
        6 => Just(None),
        1 => (0.0f64..3.0).prop_map(|s| Some(("scale", s))),
        1 => Just(Some(("mirror", 0.0))),
        1 => Just(Some(("zero", 0.0))),
        1 => prop_oneof![Just(1e7), Just(1.0e7 + 1.0), Just(1e300), Just(-1e16)]
            .prop_map(|t| Some(("far", t))),
    ];
    (rigid, spoil, any::<Index>(), proptest::option::of(number())).prop_map(
        |(mut m, spoil, at, token)| {
            match spoil {
                Some(("scale", s)) => m.fixed_view_mut::<3, 3>(0, 0).scale_mut(s),
                Some(("mirror", _)) => m.fixed_view_mut::<3, 1>(0, 0).neg_mut(),
                Some(("zero", _)) => m.fixed_view_mut::<1, 3>(1, 0).fill(0.0),
                Some((_, t)) => m[(at.index(3), 3)] = t,
                None => {}
            }
            let mut vals: Vec<String> = (0..12)
                .map(|k| format!("{:e}", m[(k / 4, k % 4)]))
                .collect();
            if let Some(t) = token {
                vals[at.index(12)] = t;
            }
            vals.join(" ")
        },
    )
}

/// A KITTI poses file: lines of [`pose_line`], with blank lines now and then.
fn poses_text() -> impl Strategy<Value = String> {
    vec(
        prop_oneof![10 => pose_line(), 1 => Just(String::new())],
        0..12,
    )
    .prop_map(|l| {
        let mut s = l.join("\n");
        s.push('\n');
        s
    })
}

/// The invariants of a successful pose read: rigid, finite, near the origin, and a
/// homogeneous last row.
fn check_poses(poses: &[Matrix4<f64>]) -> Result<(), TestCaseError> {
    for (i, m) in poses.iter().enumerate() {
        prop_assert_eq!(kitti::pose_problem(m), None, "pose {} accepted: {}", i, m);
        let last = [m[(3, 0)], m[(3, 1)], m[(3, 2)], m[(3, 3)]];
        prop_assert_eq!(last, [0.0, 0.0, 0.0, 1.0]);
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// KITTI: velodyne .bin, calib.txt, poses, times.txt.

/// A record's coordinate: ordinary, special, or any bit pattern.
fn coord() -> impl Strategy<Value = f32> {
    prop_oneof![
        4 => -200f32..200.0,
        1 => select(vec![f32::NAN, f32::INFINITY, f32::NEG_INFINITY, -0.0, f32::MAX, f32::MIN_POSITIVE]),
        1 => any::<u32>().prop_map(f32::from_bits),
    ]
}

fn check_bin(bytes: &[u8], capacity: usize) -> Result<(), TestCaseError> {
    let mut buf = vec![[0.0f32; 4]; capacity];
    let (_, r, _dir) = parse_file("000000.bin", bytes, |p| kitti::read_bin_into(p, &mut buf))?;
    match r {
        Ok(s) => {
            prop_assert!(bytes.len().is_multiple_of(16));
            let n = bytes.len() / 16;
            prop_assert_eq!(s.kept + s.non_finite + s.truncated, n);
            prop_assert_eq!(s.truncated, n.saturating_sub(capacity));
            prop_assert!(
                buf[..s.kept]
                    .iter()
                    .all(|p| p[..3].iter().all(|v| v.is_finite()))
            );
            // The kept points are the finite records, in file order.
            let finite: Vec<[f32; 4]> = bytes
                .chunks_exact(16)
                .take(capacity)
                .map(|c| {
                    std::array::from_fn(|k| {
                        f32::from_le_bytes(c[4 * k..4 * k + 4].try_into().unwrap())
                    })
                })
                .filter(|p: &[f32; 4]| p[..3].iter().all(|v| v.is_finite()))
                .collect();
            prop_assert_eq!(
                bytemuck::cast_slice::<[f32; 4], u8>(&buf[..s.kept]),
                bytemuck::cast_slice::<[f32; 4], u8>(&finite)
            );
        }
        Err(_) => prop_assert!(!bytes.len().is_multiple_of(16)),
    }
    Ok(())
}

#[test]
fn fuzz_kitti_bin() {
    let records = (
        vec([coord(), coord(), coord(), coord()], 0..64),
        vec(any::<u8>(), 0..3),
    )
        .prop_map(|(r, tail)| {
            let mut b: Vec<u8> = r.iter().flatten().flat_map(|v| v.to_le_bytes()).collect();
            // A tail that is not a whole record now and then.
            if tail.len() == 2 {
                b.extend_from_slice(&tail[..1]);
            }
            Lossy(b)
        });
    let input = prop_oneof![records, mutated("bin")];
    fuzz(DEFAULT_CASES, (input, 0usize..80), |(b, cap)| {
        check_bin(&b.0, cap)
    });
}

fn check_calib(bytes: &[u8]) -> Result<(), TestCaseError> {
    let (_, r, _dir) = parse_file("calib.txt", bytes, kitti::read_calib_tr)?;
    if let Ok(tr) = r {
        check_poses(&[tr])?;
        let inv = tr.try_inverse();
        prop_assert!(
            inv.is_some_and(|i| i.iter().all(|v| v.is_finite())),
            "{}",
            tr
        );
        // Every conversion of a pose stays finite.
        let p = kitti::cam_to_velo(&Matrix4::identity(), &tr);
        prop_assert!(p.iter().all(|v| v.is_finite()));
    }
    Ok(())
}

#[test]
fn fuzz_kitti_calib() {
    let label = select(vec![
        "P0:", "P1:", "P2:", "P3:", "Tr:", "Tr :", "tr:", "Tr", "",
    ]);
    let line = prop_oneof![
        3 => (label, vec(number(), 0..14)).prop_map(|(l, v)| format!("{l} {}", v.join(" "))),
        2 => pose_line().prop_map(|p| format!("Tr: {p}")),
    ];
    let structured = vec(line, 0..6).prop_map(|l| Lossy(l.join("\n").into_bytes()));
    fuzz(
        DEFAULT_CASES,
        prop_oneof![structured, mutated("calib")],
        |b| check_calib(&b.0),
    );
}

fn check_poses_file(bytes: &[u8]) -> Result<(), TestCaseError> {
    let (_, r, _dir) = parse_file("00.txt", bytes, kitti::read_poses)?;
    if let Ok(p) = r {
        check_poses(&p)?;
        let lines = String::from_utf8_lossy(bytes)
            .lines()
            .filter(|l| !l.trim().is_empty())
            .count();
        prop_assert_eq!(p.len(), lines);
    }
    Ok(())
}

#[test]
fn fuzz_kitti_poses() {
    let structured = poses_text().prop_map(|s| Lossy(s.into_bytes()));
    fuzz(
        DEFAULT_CASES,
        prop_oneof![structured, mutated("poses")],
        |b| check_poses_file(&b.0),
    );
}

fn check_times(bytes: &[u8]) -> Result<(), TestCaseError> {
    let (_, r, _dir) = parse_file("times.txt", bytes, kitti::read_times)?;
    if let Ok(t) = r {
        prop_assert!(t.iter().all(|v| v.is_finite() && *v >= 0.0));
        let ns: Vec<u64> = t.iter().map(|v| (v * 1e9).round() as u64).collect();
        prop_assert!(ns.windows(2).all(|w| w[0] < w[1]), "{:?}", t);
        prop_assert!(t.iter().all(|v| v * 1e9 < u64::MAX as f64));
    }
    Ok(())
}

#[test]
fn fuzz_kitti_times() {
    let stamp = prop_oneof![
        4 => (0u32..100, 0.0f64..0.2).prop_map(|(k, d)| format!("{:e}", k as f64 * 0.1 + d)),
        1 => number(),
    ];
    let structured = vec(stamp, 0..16).prop_map(|l| Lossy(l.join("\n").into_bytes()));
    fuzz(
        DEFAULT_CASES,
        prop_oneof![structured, mutated("times")],
        |b| check_times(&b.0),
    );
}

// ---------------------------------------------------------------------------------------
// PLY.

fn check_ply(bytes: &[u8]) -> Result<(), TestCaseError> {
    let (_, r, _dir) = parse_file("cloud.ply", bytes, houghlo::ply::read_ply)?;
    if let Ok(points) = r {
        for p in &points {
            prop_assert!(p[..3].iter().all(|v| v.is_finite()), "{:?}", p);
            prop_assert!(p[..3] != [0.0, 0.0, 0.0]);
        }
        // No more points than the body has room for.
        prop_assert!(points.len() <= bytes.len());
    }
    Ok(())
}

/// A PLY header (format, a vertex element whose count may lie, properties of every type)
/// and a body of random length.
fn ply_file() -> impl Strategy<Value = Lossy> {
    let ty = select(vec![
        "float", "double", "float32", "float64", "uchar", "int", "ushort", "char", "uint", "short",
        "int8", "list",
    ]);
    let name = select(vec!["x", "y", "z", "intensity", "reflectance", "red", "nx"]);
    let count = prop_oneof![
        4 => (0usize..20).prop_map(|n| n.to_string()),
        1 => select(vec!["1000000000000", "18446744073709551615", "18446744073709551616", "-1", "4294967297"])
            .prop_map(str::to_string),
    ];
    let format = select(vec![
        "ascii",
        "binary_little_endian",
        "binary_big_endian",
        "ascii2",
    ]);
    let props = vec((ty, name), 0..6);
    let extra = proptest::option::of(select(vec!["element face 1", "comment x", "obj_info y"]));
    (
        format,
        count,
        props,
        extra,
        any::<bool>(),
        vec(number(), 0..40),
        vec(any::<u8>(), 0..200),
    )
        .prop_map(|(format, count, props, extra, xyz_first, nums, raw)| {
            let mut h = format!("ply\nformat {format} 1.0\n");
            if let Some(e) = extra.filter(|_| !xyz_first) {
                h.push_str(e);
                h.push('\n');
            }
            h.push_str(&format!("element vertex {count}\n"));
            if xyz_first {
                h.push_str("property float x\nproperty float y\nproperty double z\n");
            }
            for (t, n) in props {
                h.push_str(&format!("property {t} {n}\n"));
            }
            h.push_str("end_header\n");
            with_body(h, (format == "ascii").then_some(4), &nums, &raw)
        })
}

/// A header followed by `nums` as text rows of `ascii` numbers each, or else by the `raw`
/// bytes.
fn with_body(header: String, ascii: Option<usize>, nums: &[String], raw: &[u8]) -> Lossy {
    let mut b = header.into_bytes();
    match ascii {
        Some(per_row) => {
            for row in nums.chunks(per_row) {
                b.extend_from_slice(row.join(" ").as_bytes());
                b.push(b'\n');
            }
        }
        None => b.extend_from_slice(raw),
    }
    Lossy(b)
}

#[test]
fn fuzz_ply() {
    fuzz(
        DEFAULT_CASES,
        prop_oneof![ply_file(), mutated("ply")],
        |b| check_ply(&b.0),
    );
}

// ---------------------------------------------------------------------------------------
// PCD.

fn check_pcd(bytes: &[u8]) -> Result<(), TestCaseError> {
    let (_, r, _dir) = parse_file("cloud.pcd", bytes, houghlo::pcd::read_pcd)?;
    if let Ok((points, stats)) = r {
        for p in &points {
            prop_assert!(p[..3].iter().all(|v| v.is_finite()), "{:?}", p);
        }
        prop_assert_eq!(points.len(), stats.kept);
        // No more points than the body has room for (a compressed body expands at most
        // ~32x by LZF's back references, bounded by the header's count and the file size
        // checks before allocation).
        prop_assert!(points.len() <= 64 * bytes.len().max(1));
    }
    Ok(())
}

/// A PCD header whose fields, sizes, types, counts and point numbers may lie, and a body of
/// random bytes or numbers.
fn pcd_file() -> impl Strategy<Value = Lossy> {
    let field = (
        select(vec![
            "x",
            "y",
            "z",
            "intensity",
            "rgb",
            "t",
            "time",
            "timestamp",
            "_",
        ]),
        select(vec!["1", "2", "4", "8", "3", "0"]),
        select(vec!["F", "U", "I", "X"]),
        select(vec!["1", "3", "0"]),
    );
    let count = prop_oneof![
        4 => (0usize..20).prop_map(|n| n.to_string()),
        1 => select(vec!["1000000000000", "18446744073709551615", "-1", "4294967297"])
            .prop_map(str::to_string),
    ];
    let data = select(vec!["ascii", "binary", "binary_compressed", "zip"]);
    (
        vec(field, 0..7),
        any::<bool>(),
        count,
        data,
        vec(number(), 0..40),
        vec(any::<u8>(), 0..200),
    )
        .prop_map(|(fields, xyz_first, count, data, nums, raw)| {
            let mut names: Vec<&str> = Vec::new();
            let (mut size, mut ty, mut cnt) = (Vec::new(), Vec::new(), Vec::new());
            if xyz_first {
                for n in ["x", "y", "z"] {
                    names.push(n);
                    size.push("4");
                    ty.push("F");
                    cnt.push("1");
                }
            }
            for (n, sz, t, c) in fields {
                names.push(n);
                size.push(sz);
                ty.push(t);
                cnt.push(c);
            }
            let mut h = format!(
                "# .PCD v0.7\nVERSION 0.7\nFIELDS {}\nSIZE {}\nTYPE {}\nCOUNT {}\n",
                names.join(" "),
                size.join(" "),
                ty.join(" "),
                cnt.join(" ")
            );
            h.push_str(&format!(
                "WIDTH {count}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {count}\nDATA {data}\n"
            ));
            with_body(h, (data == "ascii").then_some(3), &nums, &raw)
        })
}

#[test]
fn fuzz_pcd() {
    fuzz(
        DEFAULT_CASES,
        prop_oneof![pcd_file(), mutated("pcd")],
        |b| check_pcd(&b.0),
    );
}

// ---------------------------------------------------------------------------------------
// The odometry config (TOML).

/// Dotted keys of every leaf of a serialised value, with their values.
fn leaves(prefix: &str, v: &toml::Value, out: &mut Vec<(String, toml::Value)>) {
    match v {
        toml::Value::Table(t) => {
            for (k, v) in t {
                let key = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                leaves(&key, v, out);
            }
        }
        v => out.push((prefix.to_string(), v.clone())),
    }
}

/// Every float in `v` is finite.
fn all_finite(v: &toml::Value) -> bool {
    match v {
        toml::Value::Float(f) => f.is_finite(),
        toml::Value::Table(t) => t.values().all(all_finite),
        toml::Value::Array(a) => a.iter().all(all_finite),
        _ => true,
    }
}

/// A TOML value of any type, hostile ones included.
fn toml_value() -> impl Strategy<Value = String> {
    prop_oneof![
        3 => number(),
        1 => any::<u64>().prop_map(|v| v.to_string()),
        1 => (0u32..30).prop_map(|k| (1u64 << k).to_string()),
        1 => select(vec!["true", "false", "nan", "+inf", "-inf", "1e1000", "0b1", "0o7", "0xff"])
            .prop_map(str::to_string),
        1 => select(vec![
            "\"\"", "\"a\"", "\"houghlo/v3\"", "\"a/\"", "\"a\\nb\"", "\"grid\"", "\"random\"",
            "\"all\"", "\"azimuth\"", "\"clockwise\"", "\"point_to_plane\"", "\"latest\"",
            "\"both\"", "[]", "[1, 2]", "{}", "{ a = 1 }", "1979-05-27", "'''x\ny'''",
        ])
        .prop_map(str::to_string),
    ]
}

/// `key = value` lines for the keys of a serialised default config, under their section
/// headers (in random order, so a section may repeat: a duplicate-table error).
fn toml_doc(keys: Vec<String>) -> impl Strategy<Value = Lossy> {
    let extra = select(vec![
        "bogus".to_string(),
        "hough.bogus".to_string(),
        "\"quoted\nkey\"".to_string(),
        "capacity.\"a\\nb\"".to_string(),
    ]);
    let key = prop_oneof![8 => select(keys), 1 => extra];
    vec((key, toml_value(), any::<bool>()), 0..10).prop_map(|kv| {
        let mut s = String::new();
        for (k, v, dotted) in kv {
            match k.rsplit_once('.') {
                Some((section, leaf)) if !dotted => {
                    s.push_str(&format!("[{section}]\n{leaf} = {v}\n"))
                }
                _ => s.push_str(&format!("{k} = {v}\n")),
            }
        }
        Lossy(s.into_bytes())
    })
}

fn check_config(bytes: &[u8]) -> Result<(), TestCaseError> {
    let text = String::from_utf8_lossy(bytes);
    let parse = |p: &Path| houghlo::Config::from_toml(&text, p);
    let (path, r, _dir) = parse_file("odometry.toml", text.as_bytes(), parse)?;
    if let Ok(cfg) = r {
        prop_assert!(cfg.capacity.hough_bins.is_power_of_two());
        // TOML integers are i64: a u64 seed above that is read but cannot be written.
        let Ok(v) = toml::Value::try_from(&cfg) else {
            let big = i64::MAX as u64;
            prop_assert!(cfg.features.seed > big || cfg.hough.seed > big);
            return Ok(());
        };
        prop_assert!(all_finite(&v));
        // What was accepted is written and read back unchanged.
        let again = houghlo::Config::from_toml(&toml::to_string(&cfg).unwrap(), &path);
        prop_assert_eq!(again.ok(), Some(cfg));
    }
    Ok(())
}

#[test]
fn fuzz_config_toml() {
    let mut keys = Vec::new();
    leaves(
        "",
        &toml::Value::try_from(houghlo::Config::default()).unwrap(),
        &mut keys,
    );
    let keys = keys.into_iter().map(|(k, _)| k).collect();
    fuzz(
        DEFAULT_CASES,
        prop_oneof![toml_doc(keys), mutated("config")],
        |b| check_config(&b.0),
    );
}

// ---------------------------------------------------------------------------------------
// The simulator: its config TOML and the trajectory it drives.

#[cfg(feature = "sim")]
fn check_sim_config(
    bytes: &[u8],
    preset: Option<houghlo::sim::ScenePreset>,
) -> Result<(), TestCaseError> {
    use houghlo::sim::SimConfig;
    let text = String::from_utf8_lossy(bytes);
    let parse = |p: &Path| SimConfig::from_toml(&text, p, preset);
    let (path, r, _dir) = parse_file("sensor.toml", text.as_bytes(), parse)?;
    if let Ok(cfg) = r {
        let v = toml::Value::try_from(&cfg).unwrap();
        prop_assert!(all_finite(&v));
        // The range image it sizes stays within the validated bounds.
        prop_assert!(cfg.sensor.max_points() <= 1024 * 16384);
        let again = SimConfig::from_toml(&toml::to_string(&cfg).unwrap(), &path, None);
        prop_assert_eq!(again.ok(), Some(cfg));
    }
    Ok(())
}

#[cfg(feature = "sim")]
#[test]
fn fuzz_sim_config_toml() {
    use houghlo::sim::{ScenePreset, SimConfig};
    let mut keys = Vec::new();
    leaves(
        "",
        &toml::Value::try_from(SimConfig::preset(ScenePreset::Highway)).unwrap(),
        &mut keys,
    );
    let keys: Vec<String> = keys.into_iter().map(|(k, _)| k).collect();
    let preset = proptest::option::of(select(vec![
        ScenePreset::Urban,
        ScenePreset::Suburban,
        ScenePreset::Highway,
        ScenePreset::Tunnel,
        ScenePreset::Sparse,
    ]));
    let input = prop_oneof![toml_doc(keys), mutated("sim_config")];
    fuzz(DEFAULT_CASES, (input, preset), |(b, p)| {
        check_sim_config(&b.0, p)
    });
}

/// Every float key of every preset's simulator config, and of the odometry config,
/// refuses `nan` naming that key: the fuzzer found one (`scene.traffic_lane`) that had no
/// range; this walks them all.
#[cfg(feature = "sim")]
#[test]
fn every_float_key_refuses_nan() {
    use houghlo::sim::{ScenePreset, SimConfig};
    let sim = [
        ScenePreset::Urban,
        ScenePreset::Suburban,
        ScenePreset::Highway,
        ScenePreset::Tunnel,
        ScenePreset::Sparse,
    ]
    .map(|p| toml::Value::try_from(SimConfig::preset(p)).unwrap());
    let odo = toml::Value::try_from(houghlo::Config::default()).unwrap();
    let mut checked = 0;
    for (is_sim, v) in sim.iter().map(|v| (true, v)).chain([(false, &odo)]) {
        let mut keys = Vec::new();
        leaves("", v, &mut keys);
        for (key, val) in keys {
            if !matches!(val, toml::Value::Float(_)) {
                continue;
            }
            let (section, leaf) = key.rsplit_once('.').unwrap_or(("", &key));
            let text = format!("[{section}]\n{leaf} = nan\n").replace("[]\n", "");
            let path = Path::new("nan.toml");
            let r = if is_sim {
                SimConfig::from_toml(&text, path, None).map(|_| ())
            } else {
                houghlo::Config::from_toml(&text, path).map(|_| ())
            };
            let err = r.expect_err(&key).to_string();
            assert!(err.contains(leaf), "{key}: {err}");
            checked += 1;
        }
    }
    assert!(checked > 100, "{checked} keys");
}

/// A trajectory file for the simulator and how much of it to drive.
#[cfg(feature = "sim")]
#[derive(Clone, Debug)]
struct Drive {
    poses: Lossy,
    calib: Option<Lossy>,
    start: usize,
    frames: Option<usize>,
    step: usize,
    smooth: bool,
}

#[cfg(feature = "sim")]
fn check_route(d: &Drive) -> Result<(), TestCaseError> {
    use houghlo::sim::TrajectorySource;
    use houghlo::sim::route::{MAX_PATH_M, Route};
    let dir = tempfile::tempdir().unwrap();
    let calib = d.calib.as_ref().map(|c| {
        let p = dir.path().join("calib.txt");
        std::fs::write(&p, &c.0).unwrap();
        p
    });
    let input_len = d.poses.0.len() + d.calib.as_ref().map_or(0, |c| c.0.len());
    let src = |path: &Path| TrajectorySource::KittiFile {
        path: path.to_path_buf(),
        calib: calib.clone(),
    };
    let load = |p: &Path| Route::load(&src(p), d.start, d.frames, d.step, 150.0, d.smooth);
    let dir2 = tempfile::tempdir().unwrap();
    let path = dir2.path().join("trajectory.txt");
    std::fs::write(&path, &d.poses.0).unwrap();
    reset_largest();
    let r = load(&path);
    let big = largest();
    prop_assert!(
        big <= alloc_bound(input_len),
        "an allocation of {big} bytes"
    );
    match r {
        Ok(route) => {
            prop_assert!(!route.poses.is_empty());
            prop_assert_eq!(route.poses.len(), route.source_index.len());
            prop_assert_eq!(route.poses.len(), route.velocity.len());
            for p in &route.poses {
                let q = p.rotation.quaternion();
                prop_assert!(p.translation.vector.iter().all(|v| v.is_finite()));
                prop_assert!((q.norm() - 1.0).abs() < 1e-9, "{:?}", p);
            }
            for v in &route.velocity {
                prop_assert!(v.omega.iter().chain(v.v.iter()).all(|x| x.is_finite()));
            }
            // The scene is generated along the path: about one point a metre.
            prop_assert!(route.path.iter().flatten().all(|v| v.is_finite()));
            prop_assert!(route.path.len() as f64 <= 2.0 * (MAX_PATH_M + 300.0) + 2.0);
        }
        Err(e) => {
            let s = e.to_string();
            prop_assert!(!s.contains('\n'), "multi-line error: {s:?}");
            // Errors about the files name them; the others are about the window.
            let names_a_file = s.contains(&path.display().to_string())
                || calib
                    .as_ref()
                    .is_some_and(|c| s.contains(&c.display().to_string()));
            prop_assert!(
                names_a_file
                    || matches!(e, Error::Input(_))
                        && (s.starts_with("--start") || s.starts_with("no frames")),
                "error names no file: {s}"
            );
        }
    }
    Ok(())
}

#[cfg(feature = "sim")]
#[test]
fn fuzz_sim_trajectory() {
    let poses = prop_oneof![
        3 => poses_text().prop_map(|s| Lossy(s.into_bytes())),
        // A drive with jumps: steps of up to a kilometre.
        1 => vec((-300.0f64..300.0, -5.0f64..5.0), 1..30).prop_map(|steps| {
            let mut x = 0.0;
            let lines: Vec<String> = steps.iter().map(|(dx, dz)| {
                x += dx;
                format!("1 0 0 {x:e} 0 1 0 0 0 0 1 {dz:e}")
            }).collect();
            Lossy(lines.join("\n").into_bytes())
        }),
        2 => mutated("trajectory"),
    ];
    let calib = proptest::option::of(prop_oneof![
        pose_line().prop_map(|p| Lossy(format!("Tr: {p}\n").into_bytes())),
        mutated("calib"),
    ]);
    let drive = (
        poses,
        calib,
        0usize..12,
        proptest::option::of(0usize..12),
        prop_oneof![0usize..4, Just(usize::MAX)],
        any::<bool>(),
    )
        .prop_map(|(poses, calib, start, frames, step, smooth)| Drive {
            poses,
            calib,
            start,
            frames,
            step,
            smooth,
        });
    fuzz(DEFAULT_CASES / 2, drive, |d| check_route(&d));
}

// ---------------------------------------------------------------------------------------
// IPC: a received sweep sample's header against its payload.

/// A header field: small, near a boundary or anything.
#[cfg(feature = "ipc")]
fn field_u32() -> impl Strategy<Value = u32> {
    prop_oneof![
        3 => 0u32..80,
        1 => select(vec![u32::MAX, u32::MAX - 1, 1 << 31, 200_000, 200_001, 250_000]),
        1 => any::<u32>(),
    ]
}

#[cfg(feature = "ipc")]
fn header() -> impl Strategy<Value = houghlo::ipc::SweepHeader> {
    use houghlo::ipc::SweepHeader;
    (
        any::<u64>(),
        (field_u32(), field_u32(), field_u32()),
        0u32..16,
        any::<u32>(),
    )
        .prop_map(
            |(seq, (point_count, time_count, times_at), flags, sensor_id)| SweepHeader {
                seq,
                stamp_ns: seq.wrapping_mul(100_000_000),
                sent_ns: 0,
                point_count,
                sensor_id,
                flags,
                // Half the time the times match the points, as a publisher writes them.
                time_count: if flags & 1 == 0 {
                    time_count
                } else {
                    point_count
                },
                times_at,
                reserved: 0,
            },
        )
}

/// The rules a sample must pass, stated independently of `validate_sweep`: the reason it
/// gives must be one that is violated, and a sample violating none must be accepted.
#[cfg(feature = "ipc")]
fn check_validation(
    h: &houghlo::ipc::SweepHeader,
    payload_len: usize,
    max_points: usize,
) -> Result<(), TestCaseError> {
    use houghlo::ipc::messages::time_block_len;
    use houghlo::ipc::{Reject, validate_sweep};
    let (n, t, at) = (h.point_count as u64, h.time_count as u64, h.times_at as u64);
    let above_max = n > max_points as u64;
    let above_len = n > payload_len as u64;
    let times_bad = t != 0 && t != n;
    let overlap = t != 0 && at < n;
    let outside = t != 0 && at + time_block_len(t as usize) as u64 > payload_len as u64;
    match validate_sweep(h, payload_len, max_points) {
        Ok(layout) => {
            prop_assert!(!(above_max || above_len || times_bad || overlap || outside));
            prop_assert_eq!(layout.points as u64, n);
            prop_assert_eq!(layout.times, (t != 0).then_some((at as usize, t as usize)));
            // Slicing a payload with the layout holds exactly what the header says.
            if payload_len <= 1 << 16 {
                let payload = vec![[0.0f32; 4]; payload_len];
                prop_assert_eq!(layout.points(&payload).len() as u64, n);
                prop_assert_eq!(layout.times(&payload).map_or(0, |x| x.len()) as u64, t);
            }
        }
        Err(r) => {
            let why = match r {
                Reject::CountAboveMax { .. } => above_max,
                Reject::CountAboveLen { .. } => above_len,
                Reject::TimeCountMismatch { .. } => times_bad,
                Reject::TimesOverlapPoints { .. } => overlap,
                Reject::TimesOutsideSample { .. } => outside,
                // Never a layout verdict: the publisher's flag and the tracker's stamp rule.
                Reject::Unreadable
                | Reject::StampNotIncreasing { .. }
                | Reject::StampGap { .. }
                | Reject::PointTimeOutOfRange { .. } => false,
            };
            prop_assert!(why, "{:?} for a sample that does not break that rule", r);
            let s = r.to_string();
            prop_assert!(!s.contains('\n') && Reject::name(r.code()) != "unknown");
        }
    }
    Ok(())
}

#[cfg(feature = "ipc")]
#[test]
fn fuzz_ipc_sample_validation() {
    let len = prop_oneof![
        3 => 0usize..100,
        1 => select(vec![usize::MAX, u32::MAX as usize, u32::MAX as usize + 1, 250_000]),
        1 => any::<usize>(),
    ];
    let max = prop_oneof![3 => 0usize..100, 1 => Just(200_000usize), 1 => any::<usize>()];
    fuzz(DEFAULT_CASES * 4, (header(), len, max), |(h, len, max)| {
        check_validation(&h, len, max)
    });
}

/// The tracker's whole per-sweep path on hostile samples (no shared memory: `handle` takes
/// the header and payload as they would lie there): every sample is answered, a rejected
/// one for the reason validation gives (or its per-point times beyond `input.max_point_time`),
/// and every pose is finite. Each sample is flagged to start a segment, so the stamp rule
/// between sweeps (`fuzz_sequence_ipc_stamps`) does not decide the verdict.
#[cfg(feature = "ipc")]
#[test]
fn fuzz_ipc_tracker_handles_hostile_samples() {
    use houghlo::ipc::messages::{STATUS_REJECTED, SWEEP_DISCONTINUITY, SWEEP_UNREADABLE};
    use houghlo::ipc::tracker::Tracker;
    use houghlo::ipc::validate_sweep;
    let mut cfg = houghlo::Config::default();
    cfg.capacity.max_points = 64;
    let max_time = cfg.input.max_point_time as f32;
    let tracker = std::cell::RefCell::new(Tracker::new(&cfg).unwrap());
    let sample = (header(), vec([coord(), coord(), coord(), coord()], 0..80));
    fuzz(DEFAULT_CASES / 2, sample, |(h, payload)| {
        let h = houghlo::ipc::SweepHeader {
            flags: h.flags | SWEEP_DISCONTINUITY,
            ..h
        };
        let mut t = tracker.borrow_mut();
        let msg = t.handle(&h, &payload, false, &mut |_| {}, &mut || {});
        let valid = validate_sweep(&h, payload.len(), 64);
        let unreadable = h.flags & SWEEP_UNREADABLE != 0;
        let far = valid
            .as_ref()
            .ok()
            .and_then(|l| l.times(&payload))
            .is_some_and(|t| t.iter().any(|v| v.is_finite() && v.abs() > max_time));
        let rejected = valid.is_err() || unreadable || far;
        prop_assert_eq!(msg.seq, h.seq);
        prop_assert_eq!(msg.status == STATUS_REJECTED, rejected);
        let want = match &valid {
            Err(r) => r.code(),
            Ok(_) if unreadable => 6,
            Ok(_) if far => 9,
            Ok(_) => 0,
        };
        prop_assert_eq!(msg.reject, want);
        prop_assert!(
            msg.transform.iter().all(|v| v.is_finite()),
            "{:?}",
            msg.transform
        );
        prop_assert!(msg.points <= h.point_count.min(64));
        Ok(())
    });
}

// ---------------------------------------------------------------------------------------
// The corpus, replayed.

/// What a corpus file's name says it must do.
fn expected(path: &Path) -> Option<bool> {
    let name = path.file_name().unwrap().to_string_lossy();
    if name.starts_with("ok") {
        Some(true)
    } else if name.starts_with("err") {
        Some(false)
    } else {
        None
    }
}

/// Runs `parse` on every corpus file of `target` and checks its outcome against its name.
fn replay(
    target: &str,
    parse: impl Fn(&Path) -> bool,
    check: impl Fn(&[u8]) -> Result<(), TestCaseError>,
) {
    for (path, bytes) in corpus(target) {
        let want = expected(&path)
            .unwrap_or_else(|| panic!("{}: name must start with ok or err", path.display()));
        if let Err(e) = check(&bytes) {
            panic!("{}: {e}", path.display());
        }
        assert_eq!(parse(&path), want, "{}: parsed = {}", path.display(), !want);
    }
}

#[test]
fn corpus_replays() {
    replay(
        "bin",
        |p| kitti::read_bin(p).is_ok(),
        |b| check_bin(b, 1 << 12),
    );
    replay("calib", |p| kitti::read_calib_tr(p).is_ok(), check_calib);
    replay("poses", |p| kitti::read_poses(p).is_ok(), check_poses_file);
    replay("times", |p| kitti::read_times(p).is_ok(), check_times);
    replay("ply", |p| houghlo::ply::read_ply(p).is_ok(), check_ply);
    replay("pcd", |p| houghlo::pcd::read_pcd(p).is_ok(), check_pcd);
    replay(
        "config",
        |p| houghlo::Config::from_file(p).is_ok(),
        check_config,
    );
    #[cfg(feature = "sim")]
    {
        use houghlo::sim::SimConfig;
        replay(
            "sim_config",
            |p| SimConfig::from_file(p, None).is_ok(),
            |b| check_sim_config(b, None),
        );
        let drive = |b: &[u8]| Drive {
            poses: Lossy(b.to_vec()),
            calib: None,
            start: 0,
            frames: None,
            step: 1,
            smooth: true,
        };
        let loads = |p: &Path| {
            let src = houghlo::sim::TrajectorySource::KittiFile {
                path: p.to_path_buf(),
                calib: None,
            };
            houghlo::sim::route::Route::load(&src, 0, None, 1, 150.0, true).is_ok()
        };
        replay("trajectory", loads, |b| check_route(&drive(b)));
    }
    #[cfg(feature = "ipc")]
    replay(
        "ipc",
        |p| ipc_case(&std::fs::read(p).unwrap()).0,
        |b| {
            let (_, h, len, max) = ipc_case(b);
            check_validation(&h, len, max)
        },
    );
}

/// An IPC corpus case: `key value` lines (`point_count`, `time_count`, `times_at`, `flags`,
/// `payload_len`, `max_points`); returns whether validation accepts it, and its parts.
#[cfg(feature = "ipc")]
fn ipc_case(text: &[u8]) -> (bool, houghlo::ipc::SweepHeader, usize, usize) {
    let mut h = houghlo::ipc::SweepHeader::default();
    let (mut len, mut max) = (0usize, 0usize);
    for line in String::from_utf8_lossy(text).lines() {
        let Some((k, v)) = line.split_once(' ') else {
            continue;
        };
        let v: u64 = v
            .trim()
            .parse()
            .unwrap_or_else(|_| panic!("bad value in `{line}`"));
        match k {
            "point_count" => h.point_count = v as u32,
            "time_count" => h.time_count = v as u32,
            "times_at" => h.times_at = v as u32,
            "flags" => h.flags = v as u32,
            "payload_len" => len = v as usize,
            "max_points" => max = v as usize,
            _ => panic!("unknown key in `{line}`"),
        }
    }
    let ok = houghlo::ipc::validate_sweep(&h, len, max).is_ok();
    (ok, h, len, max)
}

// ---------------------------------------------------------------------------------------
// Sequences: the order, repeats and gaps of a recording's sweeps, for each source. One
// rule (`houghlo::source::check_stamps`, `input.max_gap`): stamps strictly increase and
// consecutive ones are at most `MAX_GAP` apart; a file source that breaks it is refused
// naming the first sweep that does (its line or message), the tracker rejects exactly the
// sweeps that do.

const MAX_GAP: f64 = 1.0;
/// Cases of each sequence target (each writes a small recording).
const SEQUENCE_CASES: u32 = 96;

/// Steps between consecutive stamps (s, whole microseconds): mostly a sweep period, and
/// repeats, steps back and gaps beyond `MAX_GAP`.
fn stamp_steps() -> impl Strategy<Value = Vec<i64>> {
    let step = prop_oneof![
        8 => 50_000i64..150_000,
        1 => Just(0i64),
        1 => -500_000i64..-1,
        1 => 1_000_001i64..5_000_000,
    ];
    vec(step, 1..7)
}

/// Stamps (s) from 10 s on by `steps` (µs).
fn stamps_of(steps: &[i64]) -> Vec<f64> {
    let mut t = 10_000_000i64;
    let mut out = vec![t as f64 * 1e-6];
    for s in steps {
        t += s;
        out.push(t as f64 * 1e-6);
    }
    out
}

/// The first sweep that breaks the rule.
fn first_fault(steps: &[i64]) -> Option<usize> {
    steps
        .iter()
        .position(|&s| s <= 0 || s as f64 * 1e-6 > MAX_GAP)
        .map(|i| i + 1)
}

/// The sweep a source that reads its times file whole names: `read_times` refuses a stamp
/// that does not increase as it reads the file, before the gaps are checked.
fn times_file_fault(steps: &[i64]) -> Option<usize> {
    let back = steps.iter().position(|&s| s <= 0).map(|i| i + 1);
    back.or(first_fault(steps))
}

/// A times file with every stamp to the microsecond (`kitti::write_times` keeps 7
/// significant digits).
fn write_times_us(path: &Path, stamps: &[f64]) {
    let text: String = stamps.iter().map(|t| format!("{t:.6}\n")).collect();
    std::fs::write(path, text).unwrap();
}

fn tiny_cloud(k: usize) -> Vec<houghlo::RawPoint> {
    (0..8)
        .map(|i| [5.0 + i as f32 + k as f32 * 0.1, 1.0, 0.5, 0.1])
        .collect()
}

/// Accepted exactly when no sweep breaks the rule (`fault` is `None`); else refused
/// naming `origin(fault)`.
fn check_verdict(
    steps: &[i64],
    fault: Option<usize>,
    r: houghlo::Result<()>,
    origin: impl Fn(usize) -> String,
) -> Result<(), TestCaseError> {
    match (fault, r) {
        (None, Ok(())) => {}
        (None, Err(e)) => prop_assert!(false, "refused a good sequence {steps:?}: {e}"),
        (Some(f), Ok(())) => prop_assert!(false, "accepted {steps:?} (fault at {f:?})"),
        (Some(i), Err(e)) => {
            let e = e.to_string();
            let want = origin(i);
            prop_assert!(e.contains(&want), "{steps:?}: `{e}` does not name `{want}`");
            prop_assert!(!e.contains('\n'), "{e}");
        }
    }
    Ok(())
}

#[test]
fn fuzz_sequence_kitti_times() {
    fuzz(SEQUENCE_CASES, stamp_steps(), |steps| {
        let stamps = stamps_of(&steps);
        let dir = tempfile::tempdir().unwrap();
        let seq = dir.path().join("sequences/00");
        std::fs::create_dir_all(seq.join("velodyne")).unwrap();
        for k in 0..stamps.len() {
            kitti::write_bin(&seq.join(format!("velodyne/{k:06}.bin")), &tiny_cloud(k)).unwrap();
        }
        kitti::write_calib(&seq.join("calib.txt"), &kitti::default_tr()).unwrap();
        let times = seq.join("times.txt");
        write_times_us(&times, &stamps);
        let r = houghlo::source::KittiSource::open(dir.path(), "00", Default::default())
            .and_then(|s| houghlo::source::check_stamps(&s, MAX_GAP));
        let fault = times_file_fault(&steps);
        check_verdict(&steps, fault, r, |i| {
            format!("{}:{}", times.display(), i + 1)
        })
    });
}

/// PCD directories: numbers in the names in any order, some zero-padded, some repeated;
/// the sweeps come in the order of the numbers, a repeated number is refused naming both
/// files; then the `--times` of the ordered sweeps follow the stamp rule.
#[test]
fn fuzz_sequence_pcd_names_and_times() {
    let names = vec((0u32..12, 0usize..4), 1..7);
    fuzz(SEQUENCE_CASES, (names, stamp_steps()), |(names, steps)| {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path().join("pcd");
        std::fs::create_dir_all(&d).unwrap();
        let mut written: Vec<(u32, String)> = Vec::new();
        for (k, &(num, pad)) in names.iter().enumerate() {
            let name = format!("scan_{num:0pad$}.pcd", pad = pad + 1);
            if written.iter().any(|w| w.1 == name) {
                continue;
            }
            let p = d.join(&name);
            houghlo::pcd::write_pcd(&p, &tiny_cloud(k), houghlo::pcd::Format::Binary).unwrap();
            written.push((num, name));
        }
        let opts = houghlo::source::PcdOptions::default();
        let window = houghlo::source::Window::default();
        let mut nums: Vec<u32> = written.iter().map(|w| w.0).collect();
        nums.sort();
        let repeated = nums.windows(2).any(|w| w[0] == w[1]);
        let src = houghlo::source::PcdSource::open(&d, &opts, window);
        if repeated {
            let e = src.err().map(|e| e.to_string()).unwrap_or_default();
            prop_assert!(e.contains("same number in its name"), "{written:?}: {e}");
            return Ok(());
        }
        let src = src.map_err(|e| TestCaseError::fail(e.to_string()))?;
        let order: Vec<String> = src
            .files
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        let mut want = written.clone();
        want.sort();
        let want: Vec<String> = want.into_iter().map(|w| w.1).collect();
        prop_assert_eq!(order, want);
        // Stamps for as many sweeps as there are files.
        let n = written.len();
        let steps = &steps[..steps.len().min(n - 1)];
        let stamps = stamps_of(steps);
        if stamps.len() < n {
            return Ok(());
        }
        let times = dir.path().join("times.txt");
        write_times_us(&times, &stamps);
        let opts = houghlo::source::PcdOptions {
            times: Some(times.clone()),
            ..Default::default()
        };
        let r = houghlo::source::PcdSource::open(&d, &opts, window)
            .and_then(|s| houghlo::source::check_stamps(&s, MAX_GAP));
        let fault = times_file_fault(steps);
        check_verdict(steps, fault, r, |i| {
            format!("{}:{}", times.display(), i + 1)
        })
    });
}

/// MCAP: the same steps as the sweeps' log times and header stamps, in file order.
#[cfg(feature = "mcap")]
#[test]
fn fuzz_sequence_mcap_stamps() {
    fuzz(SEQUENCE_CASES, stamp_steps(), |steps| {
        let stamps = stamps_of(&steps);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("seq.mcap");
        let mut w = houghlo::rosbag::SweepWriter::create(&path, "lidar").unwrap();
        for (k, &s) in stamps.iter().enumerate() {
            let ns = (s * 1e9).round() as u64;
            w.push(ns, &tiny_cloud(k), None, &Isometry3::identity())
                .unwrap();
        }
        w.finish().unwrap();
        let opts = houghlo::rosbag::McapOptions::default();
        let r = houghlo::rosbag::McapSource::open(&path, &opts)
            .and_then(|s| houghlo::source::check_stamps(&s, MAX_GAP));
        // A step back shows in the log times (file order) when the bag opens, before the
        // stamps are checked: the first step back is named if there is one, else the first
        // repeat or jump.
        let back = steps.iter().position(|&s| s < 0).map(|i| i + 1);
        let fault = back.or(first_fault(&steps));
        check_verdict(&steps, fault, r, |i| format!("/points message {i}"))
    });
}

/// The tracker: every sweep of a stream with these steps is answered; exactly those that
/// break the rule against the segment's reference are rejected (a step back leaves the
/// reference, a gap moves it), with the reason, and the segment goes on.
#[cfg(feature = "ipc")]
#[test]
fn fuzz_sequence_ipc_stamps() {
    use houghlo::ipc::messages::{STATUS_REJECTED, SweepHeader};
    use houghlo::ipc::tracker::Tracker;
    fuzz(SEQUENCE_CASES, stamp_steps(), |steps| {
        let stamps = stamps_of(&steps);
        let mut cfg = houghlo::Config::default();
        cfg.input.max_gap = MAX_GAP;
        let mut t = Tracker::new(&cfg).unwrap();
        let pts: Vec<houghlo::RawPoint> = (0..200)
            .map(|i| [i as f32 * 0.1 + 5.0, (i % 7) as f32, 0.5, 0.1])
            .collect();
        let mut reference: Option<u64> = None;
        let mut rejected = 0;
        for (k, &s) in stamps.iter().enumerate() {
            let ns = (s * 1e9).round() as u64;
            let h = SweepHeader {
                seq: k as u64,
                stamp_ns: ns,
                point_count: pts.len() as u32,
                ..Default::default()
            };
            let m = t.handle(&h, &pts, false, &mut |_| {}, &mut || {});
            let want = match reference {
                Some(r) if ns <= r => Some("stamp_not_increasing"),
                Some(r) if ns - r > (MAX_GAP * 1e9) as u64 => Some("stamp_gap"),
                _ => None,
            };
            if want != Some("stamp_not_increasing") {
                reference = Some(ns);
            }
            match want {
                Some(reason) => {
                    rejected += 1;
                    prop_assert_eq!(m.status, STATUS_REJECTED, "sweep {} of {:?}", k, steps);
                    prop_assert_eq!(houghlo::ipc::Reject::name(m.reject), reason);
                }
                None => prop_assert!(m.status != STATUS_REJECTED, "sweep {k} of {steps:?}"),
            }
            prop_assert_eq!((m.segment, m.rejected_total), (0, rejected));
        }
        Ok(())
    });
}
