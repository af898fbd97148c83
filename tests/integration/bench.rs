//! `houghlo bench --json` on a short simulated drive: the JSON contract, a verified thread
//! count, and zero allocations per sweep in `Odometry::push` after warm-up (the binary
//! installs the counting allocator).
// Runs the `houghlo` binary.
#![cfg(feature = "cli")]

use crate::common;

use std::process::Command;

fn bench_json(args: &[&str]) -> serde_json::Value {
    let out = Command::new(common::houghlo_bin())
        .arg("bench")
        .args(args)
        .arg("--json")
        .output()
        .expect("running houghlo bench");
    assert!(
        out.status.success(),
        "houghlo bench failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("bench --json prints one JSON object")
}

fn num(v: &serde_json::Value, path: &[&str]) -> f64 {
    let mut x = v;
    for k in path {
        x = &x[*k];
    }
    x.as_f64()
        .unwrap_or_else(|| panic!("{} is not a number in {v}", path.join(".")))
}

#[test]
fn sim_bench_reports_contract_and_allocates_nothing_after_warmup() {
    // 40 sweeps: enough pool jobs that an allocation recurring every few dozen jobs (rayon's
    // injector blocks) shows up; 5 warm-up sweeps fill the buffers and start the pool.
    let v = bench_json(&[
        "--sim",
        "--frames",
        "40",
        "--warmup",
        "5",
        "--threads",
        "2",
        "--rss-every",
        "10",
    ]);
    assert_eq!(v["sweeps"].as_u64(), Some(35));
    assert_eq!(v["threads"].as_u64(), Some(2));
    let pool = v["process_threads"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|n| n.as_str().unwrap().starts_with("houghlo-reg-"))
        .count();
    assert_eq!(pool, 2, "odometry pool threads: {}", v["process_threads"]);
    let lat = ["p50", "p95", "p99", "max"].map(|k| num(&v, &["latency_ms", k]));
    assert!(lat[0] > 0.0, "latency {lat:?}");
    assert!(
        lat.windows(2).all(|w| w[0] <= w[1]),
        "percentiles not ordered: {lat:?}"
    );
    for stage in ["prepare", "vote", "icp", "map"] {
        let p50 = num(&v, &["stages_ms", stage, "p50"]);
        assert!(p50 >= 0.0 && p50 <= lat[3], "stage {stage} p50 {p50}");
    }
    assert!(num(&v, &["peak_rss_mb"]) > 1.0);
    assert_eq!(v["rss_curve"].as_array().unwrap().len(), 4);
    // Ground truth exists for simulated sweeps: accuracy is reported.
    assert!(num(&v, &["metrics", "ate_rmse_m"]).is_finite());
    assert_eq!(
        num(&v, &["allocs_per_sweep"]),
        0.0,
        "Odometry::push allocated after warm-up: {} allocations ({} bytes/sweep) in {} \
         sweeps, first at sweep {}",
        v["allocs_total"],
        v["alloc_bytes_per_sweep"],
        v["sweeps_allocating"],
        v["first_allocating_sweep"]
    );
}

#[test]
fn bench_rejects_missing_kitti_root_with_its_path() {
    let out = Command::new(common::houghlo_bin())
        .args(["bench", "--kitti", "/nonexistent/kitti", "--seq", "00"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("/nonexistent/kitti"),
        "error names the path: {err}"
    );
}

/// Every `capacity.*` key of `configs/kitti.toml` documents its memory ("# Memory: N B per
/// ..." right above it), and `houghlo bench --memory` measures the same within 15 %: the
/// documentation cannot drift from the code. `max_points` costs the odometry its deskew
/// buffers; the caller's sweep buffer (16 B a point) is reported as `sweep_buffer_mb`.
#[test]
fn capacity_memory_is_documented_and_measured() {
    let v = bench_json(&["--memory"]);
    let toml_path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/kitti.toml");
    let text = std::fs::read_to_string(&toml_path).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let documented = |key: &str| -> f64 {
        let at = lines
            .iter()
            .position(|l| l.starts_with(&format!("{key} = ")))
            .unwrap_or_else(|| panic!("no `{key}` in {}", toml_path.display()));
        // The comment block right above the key.
        let block = lines[..at]
            .iter()
            .rev()
            .take_while(|l| l.starts_with('#'))
            .find_map(|l| l.split("Memory: ").nth(1))
            .unwrap_or_else(|| panic!("`{key}` has no `# Memory:` line"));
        block
            .split_whitespace()
            .next()
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("`{key}`: cannot read a number in `{block}`"))
    };
    let keys = v["keys"].as_array().unwrap();
    assert_eq!(keys.len(), 7, "{v}");
    for k in keys {
        let key = k["key"].as_str().unwrap();
        let measured = k["bytes_per_unit"].as_f64().unwrap();
        let doc = documented(key);
        if key == "max_points" {
            // The caller's sweep buffer comes on top of the odometry's deskew buffers.
            assert!((num(&v, &["sweep_buffer_mb"]) - 3.2).abs() < 1e-9, "{v}");
        }
        assert!(
            (measured - doc).abs() <= 0.15 * doc,
            "capacity.{key}: documented {doc} B, measured {measured:.1} B per unit"
        );
    }
    // Nothing big escapes the keys.
    assert!(num(&v, &["fixed_mb"]).abs() < 5.0, "{v}");
}

/// The heap estimate the budget is checked against (`Config::heap_estimate`) follows the
/// measured heap within 10 % where threads and points per voxel scale the per-unit costs,
/// and a config over `capacity.max_heap_mb` is refused before anything is allocated (a
/// process that tried would be killed or abort, not print this).
#[test]
fn heap_estimate_follows_the_measurement_and_the_budget_refuses_before_allocating() {
    let tmp = tempfile::tempdir().unwrap();
    for (name, toml) in [
        ("default", ""),
        (
            "threads8",
            "threads = 8\n[odometry.map]\npoints_per_voxel = 40\n",
        ),
        (
            "pair20",
            "[icp.pair]\npoints_per_voxel = 20\nmax_points = 200000\n",
        ),
        (
            "small",
            "[capacity]\nmax_voxels = 20000\nmap_voxels = 50000\nhough_bins = 16384\n",
        ),
    ] {
        let path = tmp.path().join(format!("{name}.toml"));
        std::fs::write(&path, toml).unwrap();
        let v = bench_json(&["--memory", "--config", path.to_str().unwrap()]);
        let measured = num(&v, &["total_mb"]) + num(&v, &["sweep_buffer_mb"]);
        let est = num(&v, &["estimate_mb"]);
        assert!(
            (est - measured).abs() <= 0.1 * measured,
            "{name}: estimate {est:.1} MB, measured {measured:.1} MB"
        );
    }
    // Ranges pass one by one; together (or with many threads) they would take hundreds of
    // GB.
    for (toml, key, needs) in [
        (
            "threads = 256\n[capacity]\nhough_bins = 33554432\n",
            "capacity.hough_bins",
            "needs ~309775 MB of heap",
        ),
        (
            "[capacity]\nmap_voxels = 64000000\n",
            "capacity.map_voxels",
            "needs ~35456 MB of heap",
        ),
        (
            "[capacity]\nmax_heap_mb = 100\n",
            "capacity.map_voxels",
            "more than the budget of 100 MB (capacity.max_heap_mb)",
        ),
    ] {
        let path = tmp.path().join("big.toml");
        std::fs::write(&path, toml).unwrap();
        let o = std::process::Command::new(common::houghlo_bin())
            .args(["bench", "--memory", "--config", path.to_str().unwrap()])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{toml}");
        assert!(
            err.contains(&format!("big.toml: config key `{key}`")) && err.contains(needs),
            "{toml}: {err}"
        );
        assert_eq!(err.trim().lines().count(), 1, "{err}");
    }
}

/// `--threads` overrides the config's `threads` only when it is given (its default used to
/// win over the file), and when both are given the output says which won.
#[test]
fn the_config_threads_key_holds_unless_threads_is_given() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tmp.path().join("one.toml");
    std::fs::write(&cfg, "threads = 1\n").unwrap();
    let cfg = cfg.to_str().unwrap();
    let short = ["--sim", "--frames", "7", "--warmup", "5", "--config", cfg];
    let v = bench_json(&short);
    assert_eq!(v["threads"].as_u64(), Some(1), "the config's threads");
    let out = Command::new(common::houghlo_bin())
        .arg("bench")
        .args(short)
        .args(["--threads", "2", "--json"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["threads"].as_u64(), Some(2), "--threads given");
    assert!(
        err.contains("--threads 2 overrides `threads = 1`") && err.contains("one.toml"),
        "{err}"
    );
}
