//! What the commands write: an output is never one of the command's inputs nor inside an
//! input directory (refused before any work, naming both paths and the flags), and plots,
//! bags and JSON/TOML outputs appear at their path whole or not at all (written to a
//! `.partial` file beside it and renamed on success).
#![cfg(feature = "cli")]

use std::path::Path;

use crate::common::{self, failed, houghlo, ok};

/// A 3-sweep KITTI-layout dataset at `root` (sequence 00, ground truth in poses/00.txt).
fn kitti_root(root: &Path, frames: usize) {
    ok(&houghlo(os![
        "simulate",
        "--frames",
        &frames.to_string(),
        "--out",
        root
    ]));
}

/// Every file under `dir` with its bytes: a snapshot to compare after a refused run.
fn snapshot(dir: &Path) -> Vec<(String, Vec<u8>)> {
    common::files_under(dir)
}

fn poses_text(n: usize) -> String {
    (0..n)
        .map(|i| format!("1 0 0 0 0 1 0 0 0 0 1 {i}\n"))
        .collect()
}

#[test]
fn replay_refuses_an_out_dir_inside_its_kitti_root() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("kitti");
    kitti_root(&root, 3);
    let before = snapshot(&root);
    let out = root.join("poses");
    let err = failed(&houghlo(os![
        "replay", "--kitti", &root, "--seq", "00", "--out", &out
    ]));
    assert!(
        err.contains("--out")
            && err.contains("--kitti")
            && err.contains(out.to_str().unwrap())
            && err.contains(root.to_str().unwrap()),
        "{err}"
    );
    assert_eq!(snapshot(&root), before, "the input changed");
    // The same directory reached through `..` is refused too.
    let sneaky = tmp.path().join("elsewhere/../kitti/poses");
    std::fs::create_dir(tmp.path().join("elsewhere")).unwrap();
    let err = failed(&houghlo(os![
        "replay", "--kitti", &root, "--seq", "00", "--out", &sneaky
    ]));
    assert!(err.contains("--kitti"), "{err}");
    assert_eq!(snapshot(&root), before, "the input changed");
}

#[test]
fn replay_refuses_to_write_its_bag_over_the_input_bag() {
    let tmp = tempfile::tempdir().unwrap();
    let bag = tmp.path().join("x.mcap");
    ok(&houghlo(os![
        "simulate", "--format", "mcap", "--frames", "3", "--out", &bag
    ]));
    let before = std::fs::read(&bag).unwrap();
    let out = tmp.path().join("out");
    let err = failed(&houghlo(os![
        "replay",
        "--mcap",
        &bag,
        "--out",
        &out,
        "--mcap-out",
        &bag
    ]));
    assert!(
        err.contains("--mcap-out") && err.contains("with --mcap)") && err.contains("x.mcap"),
        "{err}"
    );
    assert_eq!(
        std::fs::read(&bag).unwrap(),
        before,
        "the input bag changed"
    );
    assert!(!out.exists(), "outputs were created before the refusal");
    // A plot over the input bag, too.
    let err = failed(&houghlo(os![
        "replay", "--mcap", &bag, "--out", &out, "--plot", &bag
    ]));
    assert!(err.contains("--plot") && err.contains("x.mcap"), "{err}");
    assert_eq!(
        std::fs::read(&bag).unwrap(),
        before,
        "the input bag changed"
    );
}

/// Each writing command, given an output that is one of its inputs: refused, the input
/// unchanged.
#[test]
fn every_writing_command_refuses_an_output_that_is_an_input() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let gt = d.join("gt.txt");
    let est = d.join("est.txt");
    std::fs::write(&gt, poses_text(4)).unwrap();
    std::fs::write(&est, poses_text(4)).unwrap();
    let cfg = d.join("cfg.toml");
    std::fs::write(&cfg, "threads = 1\n").unwrap();
    let calib = d.join("calib.txt");
    std::fs::write(&calib, "Tr: 1 0 0 0 0 1 0 0 0 0 1 0\n").unwrap();
    // A config file named as the JSON `track --out` writes.
    let tdir = d.join("track");
    std::fs::create_dir(&tdir).unwrap();
    let track_json = tdir.join("track.json");
    std::fs::write(&track_json, "threads = 1\n").unwrap();
    // `demo` writes demo_gt.txt into --out: its --trajectory there is refused.
    let demo = d.join("demo");
    std::fs::create_dir(&demo).unwrap();
    let demo_gt = demo.join("demo_gt.txt");
    std::fs::write(&demo_gt, poses_text(4)).unwrap();
    let cases: Vec<(Vec<&std::ffi::OsStr>, &Path, &str, &str)> = vec![
        (
            os!["eval", "--gt", &gt, "--est", &est, "--plot", &gt].to_vec(),
            &gt,
            "--plot",
            "--gt",
        ),
        (
            os!["eval", "--gt", &gt, "--est", &est, "--plot", &est].to_vec(),
            &est,
            "--plot",
            "--est",
        ),
        (
            os!["poses", "--calib", &calib, "--out", &calib, "--count", "1"].to_vec(),
            &calib,
            "--out",
            "--calib",
        ),
        (
            os![
                "track",
                "--config",
                &track_json,
                "--out",
                &tdir,
                "--count",
                "1"
            ]
            .to_vec(),
            &track_json,
            "--out",
            "--config",
        ),
        (
            os![
                "demo",
                "--trajectory",
                &demo_gt,
                "--out",
                &demo,
                "--frames",
                "3"
            ]
            .to_vec(),
            &demo_gt,
            "--out",
            "--trajectory",
        ),
        (
            os![
                "simulate", "--format", "mcap", "--config", &cfg, "--out", &cfg
            ]
            .to_vec(),
            &cfg,
            "--out",
            "--config",
        ),
        (
            os![
                "recall",
                "--trajectories",
                d,
                "--config",
                &cfg,
                "--csv",
                &cfg
            ]
            .to_vec(),
            &cfg,
            "--csv",
            "--config",
        ),
        (
            os![
                "train-refine",
                "--trajectories",
                d,
                "--out",
                &cfg,
                "--config",
                &cfg
            ]
            .to_vec(),
            &cfg,
            "--out",
            "--config",
        ),
    ];
    for (args, input, out_flag, in_flag) in cases {
        let before = std::fs::read(input).unwrap();
        let o = houghlo(&args);
        let err = failed(&o);
        assert!(
            err.contains(out_flag)
                && err.contains(in_flag)
                && err.contains(input.file_name().unwrap().to_str().unwrap()),
            "{args:?}: {err}"
        );
        assert!(err.contains("input"), "{args:?}: {err}");
        assert_eq!(std::fs::read(input).unwrap(), before, "{args:?} changed it");
    }
}

/// `simulate --trajectory R/poses/00.txt --out R` would overwrite the trajectory it drives.
#[test]
fn simulate_refuses_to_overwrite_the_trajectory_it_drives() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("kitti");
    kitti_root(&root, 3);
    let traj = root.join("poses/00.txt");
    let before = snapshot(&root);
    let err = failed(&houghlo(os![
        "simulate",
        "--trajectory",
        &traj,
        "--out",
        &root,
        "--frames",
        "2"
    ]));
    assert!(
        err.contains("--trajectory") && err.contains("00.txt"),
        "{err}"
    );
    assert_eq!(snapshot(&root), before);
    // Another sequence name writes other files: allowed.
    ok(&houghlo(os![
        "simulate",
        "--trajectory",
        &traj,
        "--out",
        &root,
        "--seq",
        "01",
        "--frames",
        "2"
    ]));
}

/// A failing `eval --plot` (pose counts differ) leaves an existing PNG byte-identical and
/// creates none where there was none; no `.partial` file stays behind.
#[test]
fn a_failed_eval_keeps_the_old_plot_and_makes_no_empty_one() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let gt = d.join("gt.txt");
    let est = d.join("est.txt");
    std::fs::write(&gt, poses_text(5)).unwrap();
    std::fs::write(&est, poses_text(4)).unwrap();
    let old = d.join("old.png");
    std::fs::write(&old, b"\x89PNG\r\n\x1a\nthe old plot").unwrap();
    let err = failed(&houghlo(os![
        "eval", "--gt", &gt, "--est", &est, "--plot", &old
    ]));
    assert!(err.contains("est.txt"), "{err}");
    assert_eq!(
        std::fs::read(&old).unwrap(),
        b"\x89PNG\r\n\x1a\nthe old plot"
    );
    let new = d.join("new.png");
    failed(&houghlo(os![
        "eval", "--gt", &gt, "--est", &est, "--plot", &new
    ]));
    assert!(!new.exists(), "a failed eval left {}", new.display());
    let names: Vec<_> = std::fs::read_dir(d)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(
        !names.iter().any(|n| n.contains("partial")),
        "left behind: {names:?}"
    );
    // A successful one replaces the old plot whole.
    std::fs::write(&est, poses_text(5)).unwrap();
    ok(&houghlo(os![
        "eval", "--gt", &gt, "--est", &est, "--plot", &old
    ]));
    let bytes = std::fs::read(&old).unwrap();
    assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n") && bytes.len() > 10_000);
}

/// The replay synopsis of docs/inputs.md on a first run: `--plot` inside the `--out`
/// directory that does not exist yet.
#[test]
fn replay_plots_into_the_out_dir_it_creates() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("kitti");
    kitti_root(&root, 3);
    let out = tmp.path().join("results");
    let png = out.join("00.png");
    ok(&houghlo(os![
        "replay", "--kitti", &root, "--seq", "00", "--out", &out, "--plot", &png
    ]));
    let bytes = std::fs::read(&png).unwrap();
    assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n"), "not a PNG");
    assert!(out.join("00.txt").is_file());
}

/// A replay killed mid-run leaves no plot (not even an empty one) and no bag at the final
/// paths; the bag written so far is in `<name>.partial.mcap` beside it.
#[test]
fn a_killed_replay_leaves_no_plot_and_no_half_bag_at_the_final_paths() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let bag_in = d.join("long.mcap");
    ok(&houghlo(os![
        "simulate", "--format", "mcap", "--frames", "60", "--out", &bag_in
    ]));
    let (png, odo, poses) = (d.join("p.png"), d.join("odo.mcap"), d.join("long.txt"));
    let mut child = std::process::Command::new(common::houghlo_bin())
        .args(["replay", "--mcap"])
        .arg(&bag_in)
        .arg("--out")
        .arg(d)
        .arg("--mcap-out")
        .arg(&odo)
        .arg("--plot")
        .arg(&png)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let lines = || {
        std::fs::read_to_string(&poses)
            .map(|t| t.lines().count())
            .unwrap_or(0)
    };
    let t0 = std::time::Instant::now();
    while lines() < 3 {
        assert!(child.try_wait().unwrap().is_none(), "replay ended first");
        assert!(t0.elapsed().as_secs() < 300, "no poses after 300 s");
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(!png.exists(), "a killed replay left {}", png.display());
    assert!(!odo.exists(), "a killed replay left {}", odo.display());
    assert!(d.join("odo.partial.mcap").is_file());
}

/// A full disk during `replay`, made by a file size limit (`ulimit -f`, with SIGXFSZ
/// ignored so a write past it fails with EFBIG, as a write to a full disk fails with
/// ENOSPC, after writing what fits): the run fails naming the file whose write failed, and
/// the trajectory and the stats CSV each end on a whole line, with every line complete.
#[test]
fn a_full_disk_leaves_whole_lines_and_names_the_file_that_failed() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("kitti");
    kitti_root(&root, 40);
    let out = tmp.path().join("out");
    let o = std::process::Command::new("bash")
        .arg("-c")
        .arg(r#"trap "" XFSZ; ulimit -f 4; exec "$0" "$@""#)
        .arg(common::houghlo_bin())
        .args(os![
            "replay", "--kitti", &root, "--seq", "00", "--out", &out
        ])
        .output()
        .unwrap();
    let err = failed(&o);
    let poses = out.join("00.txt");
    let stats = out.join("00_stats.csv");
    // The pose lines are the longer ones: the trajectory reaches the limit first, and the
    // error names it (not the stats file written after it).
    assert!(
        err.contains(&poses.display().to_string()) && err.contains("too large"),
        "{err}"
    );
    assert!(!err.contains("00_stats.csv"), "{err}");
    let pose_text = std::fs::read_to_string(&poses).unwrap();
    let stats_text = std::fs::read_to_string(&stats).unwrap();
    for (path, text) in [(&poses, &pose_text), (&stats, &stats_text)] {
        assert!(
            text.ends_with('\n'),
            "{}: a torn last line ({} bytes)",
            path.display(),
            text.len()
        );
    }
    assert!(pose_text.lines().count() < 40, "the limit was reached");
    for l in pose_text.lines() {
        let v: Vec<f64> = l.split(' ').map(|x| x.parse().unwrap()).collect();
        assert_eq!(v.len(), 12, "{l}");
    }
    let mut rows = stats_text.lines();
    let columns = rows.next().unwrap().split(',').count();
    let mut n = 0;
    for r in rows {
        assert_eq!(r.split(',').count(), columns, "{r}");
        n += 1;
    }
    // Each sweep's pose is written before its stats row.
    assert!(n <= pose_text.lines().count() && n > 0, "{n} rows");
}
