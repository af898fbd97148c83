//! One clear line per error: the CLI names the file or setting and the reason (no debug
//! structs, no multi-line excerpts, no integers rounded through f64, negative numbers
//! reaching the option's own check).
#![cfg(feature = "cli")]

use std::path::Path;
use std::process::Command;

use crate::common;

/// Runs `houghlo args`, expects a failure and returns its stderr, trimmed.
fn fails(args: &[&str]) -> String {
    let out = Command::new(common::houghlo_bin())
        .args(args)
        .output()
        .unwrap();
    assert!(!out.status.success(), "houghlo {args:?} succeeded");
    String::from_utf8_lossy(&out.stderr).trim().to_string()
}

fn write(dir: &Path, name: &str, text: &str) -> String {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p.to_str().unwrap().to_string()
}

#[test]
fn a_plot_that_cannot_be_written_names_the_file_and_the_os_reason() {
    let tmp = tempfile::tempdir().unwrap();
    let poses = write(
        tmp.path(),
        "p.txt",
        "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1 1\n",
    );
    let png = tmp.path().join("missing/x.png");
    let png = png.to_str().unwrap();
    let err = fails(&["eval", "--gt", &poses, "--est", &poses, "--plot", png]);
    let last = err.lines().last().unwrap();
    assert_eq!(
        last,
        format!("error: {png}: plot not written: No such file or directory (os error 2)")
    );
    let dir = tmp.path().to_str().unwrap();
    let err = fails(&["eval", "--gt", &poses, "--est", &poses, "--plot", dir]);
    assert_eq!(
        err.lines().last().unwrap(),
        format!("error: {dir}: plot not written: it is a directory (give a .png file name)")
    );
}

/// `replay --plot` is checked before the sweeps are processed: nothing is computed, then lost.
#[test]
fn replay_checks_its_plot_path_before_the_work() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("kitti");
    let sim = std::process::Command::new(crate::common::houghlo_bin())
        .args(["simulate", "--frames", "3", "--out"])
        .arg(&root)
        .output()
        .unwrap();
    assert!(
        sim.status.success(),
        "{}",
        String::from_utf8_lossy(&sim.stderr)
    );
    let png = tmp.path().join("missing/x.png");
    let out = tmp.path().join("out");
    let err = fails(&[
        "replay",
        "--kitti",
        root.to_str().unwrap(),
        "--seq",
        "00",
        "--out",
        out.to_str().unwrap(),
        "--plot",
        png.to_str().unwrap(),
    ]);
    assert_eq!(
        err.lines().last().unwrap(),
        format!(
            "error: {}: plot not written: No such file or directory (os error 2)",
            png.display()
        )
    );
    assert!(!out.exists(), "replay ran before failing on its plot path");
}

#[test]
fn negative_numbers_reach_the_options_own_checks() {
    let err = fails(&["publish", "--sim", "--rate", "-1"]);
    assert_eq!(
        err,
        "error: --rate must be >= 0 (0 = as fast as the tracker keeps up), got -1"
    );
    let err = fails(&["simulate", "--out", "x", "--start", "-1"]);
    let first = err.lines().next().unwrap();
    assert_eq!(
        first,
        "error: invalid value '-1' for '--start <START>': invalid digit found in string"
    );
    // Negative matrix entries, the first one included, are values of --prior / --motion.
    let m = "-1 0 0 -0.5 0 -1 0 0 0 0 1 0 0 0 0 1";
    let mut args = vec![
        "register",
        "/nonexistent/a.bin",
        "/nonexistent/b.bin",
        "--prior",
    ];
    args.extend(m.split(' '));
    assert_eq!(
        fails(&args),
        "error: /nonexistent/a.bin: No such file or directory (os error 2)"
    );
    let mut args = vec!["register", "/nonexistent/a.bin", "/nonexistent/b.bin"];
    args.extend(["--deskew", "azimuth", "--motion"]);
    args.extend(m.split(' '));
    assert_eq!(
        fails(&args),
        "error: /nonexistent/a.bin: No such file or directory (os error 2)"
    );
    // A mistyped flag is still one.
    assert!(fails(&["demo", "--frames", "-x"]).starts_with("error: unexpected argument '-x'"));
}

#[test]
fn config_errors_name_the_file_the_key_and_the_exact_value() {
    let tmp = tempfile::tempdir().unwrap();
    let dup = write(
        tmp.path(),
        "dup.toml",
        "[ipc]\nprefix = \"a\"\nprefix = \"b\"\n",
    );
    assert_eq!(
        fails(&["track", "--config", &dup]),
        format!("error: {dup}:3: duplicate key `prefix`")
    );
    let big = write(
        tmp.path(),
        "big.toml",
        "[capacity]\nmax_points = 18446744073709551615\n",
    );
    assert_eq!(
        fails(&["track", "--config", &big]),
        format!(
            "error: {big}: config key `capacity.max_points`: 18446744073709551615 is out of \
             range [1, 16000000]"
        )
    );
    let typed = write(tmp.path(), "t.toml", "threads = \"x\"\n");
    assert_eq!(
        fails(&["track", "--config", &typed]),
        format!(
            "error: {typed}: config key `threads`: invalid type: string \"x\", expected usize \
             (line 1)"
        )
    );
}

/// `poses --out` creates its file before it listens: a path that cannot be written fails
/// at once (before, the poses were kept in memory and the path failed at exit).
#[cfg(feature = "ipc")]
#[test]
fn poses_out_that_cannot_be_written_fails_before_listening() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("missing/p.txt");
    let out = out.to_str().unwrap();
    let err = fails(&[
        "poses",
        "--prefix",
        "houghlo-test/poses-out-unwritable",
        "--out",
        out,
        "--count",
        "1",
    ]);
    let last = err.lines().last().unwrap();
    assert!(last.contains(out) && last.contains("No such file"), "{err}");
    assert!(!err.contains("ready"), "it listened first: {err}");
}

/// One option, one name: the scene preset is `--preset` and `--scene` on every command that
/// takes one (a wrong value gets the same list of presets under either name).
#[test]
fn the_scene_preset_answers_to_both_names_everywhere() {
    for cmd in ["demo", "bench", "recall", "simulate", "publish"] {
        for flag in ["--preset", "--scene"] {
            let err = fails(&[cmd, flag, "moon"]);
            assert!(
                err.contains("invalid value 'moon'") && err.contains("urban"),
                "{cmd} {flag}: {err}"
            );
        }
    }
}
