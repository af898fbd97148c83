//! ROS 2 bags (MCAP): the shared sample bags of an independent writer decode and track, raw
//! simulated sweeps read back from a bag track exactly as in memory, hand-made edge cases
//! (f64 fields, padding, big-endian, organised clouds, Ouster and Hesai times, lz4 chunks)
//! decode or fail with a clear error, and the odometry bag `replay --mcap-out` writes reads
//! back.
#![cfg(feature = "mcap")]

use std::collections::BTreeMap;
use std::path::Path;

use houghlo::rosbag::msg::{self, Datatype, FieldSpec};
use houghlo::rosbag::{GroundTruth, McapOptions, McapSource};
use houghlo::source::{SweepSource, Window};
use houghlo::{Config, Error, RawPoint, pipeline};

use crate::common;

/// Every sweep of a source: points and per-point times.
fn read_all(src: &mut McapSource) -> Vec<(Vec<RawPoint>, Option<Vec<f32>>)> {
    (0..src.len())
        .map(|i| {
            let n = src.points_in(i).unwrap();
            let mut pts = vec![[0.0f32; 4]; n];
            let f = src.fill(i, &mut pts).unwrap();
            pts.truncate(f.kept);
            let mut t = vec![0.0f32; n];
            let k = src.fill_times(i, &mut t).unwrap();
            let t = k.map(|k| t[..k].to_vec());
            (pts, t)
        })
        .collect()
}

fn samples() -> Option<std::path::PathBuf> {
    Some(common::shared_data()?.join("mcap-samples"))
}

fn gt_topic() -> McapOptions {
    McapOptions {
        gt: GroundTruth::Topic("/ground_truth".into()),
        ..McapOptions::default()
    }
}

/// The two layouts of the independent writer (packed, point_step 22; PCL-aligned,
/// point_step 32) give the same 20 sweeps, points and times, with times within the turn
/// and ground truth starting at the identity.
#[test]
fn shared_sample_bags_decode_to_the_same_sweeps_in_both_layouts() {
    let Some(dir) = samples() else { return };
    let mut packed = McapSource::open(&dir.join("vlp16_raw_20.mcap"), &gt_topic()).unwrap();
    let mut pcl = McapSource::open(&dir.join("vlp16_raw_20_pcl_layout.mcap"), &gt_topic()).unwrap();
    assert_eq!((packed.len(), pcl.len()), (20, 20));
    assert_eq!(packed.frame_id(), Some("velodyne"));
    assert!(
        packed.describe().contains("per-point time `time`"),
        "{}",
        packed.describe()
    );
    let (a, b) = (read_all(&mut packed), read_all(&mut pcl));
    assert_eq!(a, b, "both layouts decode to identical points and times");
    for (i, (pts, times)) in a.iter().enumerate() {
        let t = times.as_ref().expect("per-point time");
        assert_eq!(t.len(), pts.len());
        assert!(pts.len() > 5000, "sweep {i}: {} points", pts.len());
        let (lo, hi) = t
            .iter()
            .fold((f32::MAX, f32::MIN), |(l, h), &v| (l.min(v), h.max(v)));
        assert!(
            lo >= -0.051 && hi <= 0.051 && hi - lo > 0.09,
            "sweep {i}: {lo}..{hi}"
        );
        assert_eq!(
            packed.stamp_ns(i),
            1_700_000_000_000_000_000 + i as u64 * 100_000_000
        );
    }
    assert_eq!(packed.gt_cam(0), Some(nalgebra::Matrix4::identity()));
    let last = packed.gt_cam(19).unwrap();
    let dist = last.fixed_view::<3, 1>(0, 3).norm();
    assert!(
        (15.0..25.0).contains(&dist),
        "ground truth moves ~18 m, got {dist}"
    );
    assert_eq!(packed.tr(), nalgebra::Matrix4::identity());
}

/// `replay --mcap` on the sample bags tracks the 18 m drive: ATE RMSE 0.026 m and
/// consecutive-frame RPE 7.6 mm / 0.22 deg (measured; deskew off: 0.032 m and 11.3 mm), the
/// same on both layouts.
#[cfg(feature = "cli")]
#[test]
fn replay_mcap_tracks_the_sample_bags() {
    let Some(dir) = samples() else { return };
    let out = tempfile::tempdir().unwrap();
    let mut reports = Vec::new();
    for f in ["vlp16_raw_20.mcap", "vlp16_raw_20_pcl_layout.mcap"] {
        let o = common::ok(&common::houghlo(os![
            "replay",
            "--json",
            "--gt-topic",
            "/ground_truth",
            "--mcap",
            &dir.join(f),
            "--out",
            out.path()
        ]));
        let r: serde_json::Value = serde_json::from_str(&o).unwrap();
        let ate = r["ate_rmse_m"].as_f64().unwrap();
        let rpe = r["rpe"]["t_m"].as_f64().unwrap();
        assert!(ate < 0.05, "{f}: ATE {ate} m");
        assert!(rpe < 0.012, "{f}: RPE {rpe} m");
        assert_eq!(r["status_counts"]["ok"], 20, "{r}");
        reports.push((ate, rpe));
        let stem = f.trim_end_matches(".mcap");
        assert!(out.path().join(format!("{stem}.txt")).is_file());
    }
    assert_eq!(reports[0], reports[1], "identical sweeps track identically");
}

/// Raw simulated sweeps written by `simulate --format mcap` (per-point `time`) and read
/// back with `McapSource` give bit-identical poses to the same sweeps from the in-memory
/// `SimSource` (the only other way per-point times reach the odometry: KITTI `.bin` has
/// none), and the bag's ground truth is the simulator's.
#[cfg(feature = "cli")]
#[test]
fn simulated_raw_bag_tracks_exactly_as_the_in_memory_sweeps() {
    use houghlo::odometry::Odometry;
    use houghlo::sim::SimSpec;
    use houghlo::source::SimSource;
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("raw.mcap");
    let frames = 12;
    common::ok(&common::houghlo(os![
        "simulate",
        "--format",
        "mcap",
        "--motion-distortion",
        "--frames",
        &frames.to_string(),
        "--out",
        &bag
    ]));
    let spec = SimSpec {
        frames: Some(frames),
        ..SimSpec::default()
    }
    .raw(true);
    let mut sim = SimSource::from_spec(&spec).unwrap();
    let mut mc = McapSource::open(&bag, &gt_topic()).unwrap();
    assert_eq!(mc.len(), frames);
    let cfg = Config::default();
    let run = |src: &mut dyn SweepSource| {
        let mut odo = Odometry::new(&cfg).unwrap();
        let mut buf = vec![[0.0f32; 4]; cfg.capacity.max_points];
        pipeline::run(&mut odo, src, &mut buf, &mut |_, _, _| Ok(())).unwrap()
    };
    let (a, b) = (run(&mut sim), run(&mut mc));
    for (i, (x, y)) in a.estimates.iter().zip(&b.estimates).enumerate() {
        assert_eq!(x.pose, y.pose, "sweep {i}");
        assert_eq!(x.health.deskew, y.health.deskew, "sweep {i}");
        assert_eq!(x.stamp_ns, y.stamp_ns);
    }
    assert_ne!(b.estimates[5].health.deskew, houghlo::deskew::Deskewed::No);
    // Ground truth: the simulator's sensor poses (the bag's tr is the identity).
    let tr_inv = a.tr.try_inverse().unwrap();
    for i in 0..frames {
        let velo = tr_inv * a.gt_cam.as_ref().unwrap()[i] * a.tr;
        let d = (velo - b.gt_cam.as_ref().unwrap()[i]).abs().max();
        assert!(d < 1e-9, "frame {i}: {d}");
    }
    let rb = b.report(&b.est_cam()).unwrap();
    let ate = rb.metrics.unwrap().ate_rmse_m;
    assert!(ate < 0.01, "ATE {ate} m");
}

/// Writes a bag with the given topics (schema name, CDR messages stamped by their index).
fn bag(
    path: &Path,
    compression: Option<::mcap::Compression>,
    topics: &[(&str, &str, Vec<Vec<u8>>)],
) {
    let f = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut w = ::mcap::WriteOptions::new()
        .compression(compression)
        .create(f)
        .unwrap();
    for (topic, schema, msgs) in topics {
        let text = msg::schema(schema).unwrap_or_default();
        let sid = w.add_schema(schema, "ros2msg", text.as_bytes()).unwrap();
        let ch = w.add_channel(sid, topic, "cdr", &BTreeMap::new()).unwrap();
        for (k, m) in msgs.iter().enumerate() {
            let h = ::mcap::records::MessageHeader {
                channel_id: ch,
                sequence: k as u32,
                log_time: k as u64 * 100_000_000,
                publish_time: k as u64 * 100_000_000,
            };
            w.write_to_known_channel(&h, m).unwrap();
        }
    }
    w.finish().unwrap();
}

/// A cloud of `pts` (x, y, z, intensity, time) in the given layout: each field written as
/// its datatype at its offset, `row_step` = `width * point_step + pad`.
fn cloud(
    stamp_ns: u64,
    (height, width): (usize, usize),
    fields: &[FieldSpec],
    be: bool,
    point_step: usize,
    pad: usize,
    pts: &[[f64; 5]],
) -> Vec<u8> {
    let row_step = width * point_step + pad;
    let mut buf = Vec::new();
    msg::point_cloud2(
        &mut buf,
        stamp_ns,
        "lidar",
        (height, width),
        fields,
        be,
        (point_step, row_step),
        |d| {
            for (k, p) in pts.iter().enumerate() {
                let base = (k / width) * row_step + (k % width) * point_step;
                for (j, &(_, off, dt)) in fields.iter().enumerate() {
                    let v = p[j];
                    let o = base + off;
                    macro_rules! put {
                        ($t:ty) => {{
                            let x = v as $t;
                            let b = if be { x.to_be_bytes() } else { x.to_le_bytes() };
                            d[o..o + b.len()].copy_from_slice(&b);
                        }};
                    }
                    match dt {
                        Datatype::I8 => put!(i8),
                        Datatype::U8 => put!(u8),
                        Datatype::I16 => put!(i16),
                        Datatype::U16 => put!(u16),
                        Datatype::I32 => put!(i32),
                        Datatype::U32 => put!(u32),
                        Datatype::F32 => put!(f32),
                        Datatype::F64 => put!(f64),
                    }
                }
            }
        },
    );
    buf
}

const PTS: [[f64; 5]; 4] = [
    [1.5, -2.25, 0.5, 7.0, -0.05],
    [10.0, 0.0, -1.0, 200.0, -0.01],
    [-3.0, 4.0, 2.0, 0.0, 0.02],
    [0.25, 8.0, 1.0, 55.0, 0.049],
];

fn expect_points(src: &mut McapSource, times: Option<[f32; 4]>) {
    let got = read_all(src);
    assert_eq!(got.len(), 2);
    for (pts, t) in got {
        let want: Vec<RawPoint> = PTS
            .iter()
            .map(|p| [p[0] as f32, p[1] as f32, p[2] as f32, p[3] as f32])
            .collect();
        assert_eq!(pts, want);
        match (t, times) {
            (Some(t), Some(w)) => {
                for (a, b) in t.iter().zip(w) {
                    assert!((a - b).abs() < 1e-6, "{t:?} vs {w:?}");
                }
            }
            (None, None) => {}
            (t, w) => panic!("times {t:?}, expected {w:?}"),
        }
    }
}

fn open(path: &Path, topic: Option<&str>) -> houghlo::Result<McapSource> {
    let opts = McapOptions {
        topic: topic.map(String::from),
        ..McapOptions::default()
    };
    McapSource::open(path, &opts)
}

/// f64 xyz with padding inside the point and after each row, an organised 2x2 cloud,
/// big-endian, u16 `reflectivity` and Ouster's u32 ns `t`, in lz4 chunks; and Hesai's
/// absolute f64 `timestamp` and Livox's `offset_time` in zstd chunks.
#[test]
fn unusual_layouts_decode() {
    use Datatype::*;
    let dir = tempfile::tempdir().unwrap();
    let stamp = 1_600_000_000_000_000_000u64;
    let ouster = [
        ("x", 0, F64),
        ("y", 8, F64),
        ("z", 16, F64),
        ("reflectivity", 28, U16),
        ("t", 32, U32),
    ];
    let ns: Vec<[f64; 5]> = PTS
        .iter()
        .map(|p| [p[0], p[1], p[2], p[3], (p[4] + 0.05) * 1e9])
        .collect();
    for be in [false, true] {
        let path = dir.path().join(format!("ouster_{be}.mcap"));
        let m = cloud(stamp, (2, 2), &ouster, be, 40, 24, &ns);
        bag(
            &path,
            Some(::mcap::Compression::Lz4),
            &[("/os/points", msg::POINT_CLOUD2, vec![m.clone(), m])],
        );
        let mut src = open(&path, None).unwrap();
        assert_eq!(src.topic(), "/os/points", "the only PointCloud2 topic");
        let t = PTS.map(|p| (p[4] + 0.05) as f32);
        expect_points(&mut src, Some([t[0], t[1], t[2], t[3]]));
    }
    // Hesai: absolute seconds, intensity u8, x/y/z f32 with a gap before intensity.
    let hesai = [
        ("x", 0, F32),
        ("y", 4, F32),
        ("z", 8, F32),
        ("intensity", 16, U8),
        ("timestamp", 24, F64),
    ];
    let abs: Vec<[f64; 5]> = PTS
        .iter()
        .map(|p| [p[0], p[1], p[2], p[3], 1_600_000_000.0 + p[4]])
        .collect();
    let path = dir.path().join("hesai.mcap");
    let m = cloud(stamp, (1, 4), &hesai, false, 32, 0, &abs);
    bag(
        &path,
        Some(::mcap::Compression::Zstd),
        &[("/points", msg::POINT_CLOUD2, vec![m.clone(), m])],
    );
    let t = PTS.map(|p| p[4] as f32);
    expect_points(&mut open(&path, None).unwrap(), Some(t));
    // Livox: u32 ns offsets, intensity f32, no padding, uncompressed chunks.
    let livox = [
        ("x", 0, F32),
        ("y", 4, F32),
        ("z", 8, F32),
        ("intensity", 12, F32),
        ("offset_time", 16, U32),
    ];
    let off: Vec<[f64; 5]> = PTS
        .iter()
        .map(|p| [p[0], p[1], p[2], p[3], (p[4] + 0.05) * 1e9])
        .collect();
    let path = dir.path().join("livox.mcap");
    let m = cloud(stamp, (1, 4), &livox, false, 20, 0, &off);
    bag(
        &path,
        None,
        &[("/livox/lidar", msg::POINT_CLOUD2, vec![m.clone(), m])],
    );
    let t = PTS.map(|p| (p[4] + 0.05) as f32);
    expect_points(&mut open(&path, Some("/livox/lidar")).unwrap(), Some(t));
}

/// A cloud without a time field decodes, reports no per-point time (so the sweep is not
/// deskewed) and says so; the odometry's stats agree.
#[test]
fn a_cloud_without_time_is_not_deskewed_and_says_so() {
    use Datatype::*;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("untimed.mcap");
    let f = [
        ("x", 0, F32),
        ("y", 4, F32),
        ("z", 8, F32),
        ("intensity", 12, F32),
    ];
    let m = cloud(5, (1, 4), &f, false, 16, 0, &PTS);
    bag(
        &path,
        Some(::mcap::Compression::Zstd),
        &[("/points", msg::POINT_CLOUD2, vec![m.clone(), m])],
    );
    let mut src = open(&path, None).unwrap();
    assert_eq!(src.time_field(), None);
    assert!(
        src.describe().contains("no per-point time (not deskewed)"),
        "{}",
        src.describe()
    );
    expect_points(&mut src, None);
    let cfg = Config::default();
    let mut odo = houghlo::Odometry::new(&cfg).unwrap();
    let mut buf = vec![[0.0f32; 4]; 16];
    let run = pipeline::run(&mut odo, &mut src, &mut buf, &mut |_, _, _| Ok(())).unwrap();
    assert!(
        run.estimates
            .iter()
            .all(|e| e.health.deskew == houghlo::deskew::Deskewed::No)
    );
}

/// Bad inputs: a topic that is not PointCloud2, a missing topic, truncated point data, a
/// truncated file, a file that is not MCAP: each a one-line error naming the file and why.
#[test]
fn bad_bags_give_clear_errors() {
    use Datatype::*;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.mcap");
    let f = [("x", 0, F32), ("y", 4, F32), ("z", 8, F32)];
    let good = cloud(5, (1, 4), &f, false, 12, 0, &PTS);
    let mut short = good.clone();
    // width 4 * point_step 12 = 48 bytes of data; keep the header, claim 48, give 20.
    let n = short.len();
    short.truncate(n - 1 - 28); // drop is_dense and 28 data bytes
    let len_at = short.len() - 20 - 4;
    short[len_at..len_at + 4].copy_from_slice(&20u32.to_le_bytes());
    short.push(0);
    let mut pose = Vec::new();
    msg::pose_stamped(&mut pose, 5, "map", &nalgebra::Isometry3::identity());
    bag(
        &path,
        Some(::mcap::Compression::Zstd),
        &[
            (
                "/points",
                msg::POINT_CLOUD2,
                vec![good.clone(), short, good],
            ),
            ("/pose", msg::POSE_STAMPED, vec![pose]),
        ],
    );
    let text_of = |p: &Path, e: Error| {
        let s = e.to_string();
        assert!(
            !s.contains('\n') && s.starts_with(&p.display().to_string()),
            "{s}"
        );
        s
    };
    let text = |e: Error| text_of(&path, e);
    let e = text(open(&path, Some("/pose")).err().unwrap());
    assert!(e.ends_with("topic /pose is geometry_msgs/msg/PoseStamped, not sensor_msgs/msg/PointCloud2 (sensor_msgs/msg/PointCloud2 topics: /points)"), "{e}");
    let e = text(open(&path, Some("/scan")).err().unwrap());
    assert!(e.contains("no topic /scan"), "{e}");
    let opts = McapOptions {
        gt: GroundTruth::Topic("/points".into()),
        ..McapOptions::default()
    };
    let e = text(McapSource::open(&path, &opts).err().unwrap());
    assert!(
        e.contains("/points is sensor_msgs/msg/PointCloud2, not geometry_msgs/msg/PoseStamped"),
        "{e}"
    );
    let mut src = open(&path, None).unwrap();
    let mut buf = [[0.0f32; 4]; 8];
    assert_eq!(src.fill(0, &mut buf).unwrap().kept, 4);
    let e = text(src.fill(1, &mut buf).err().unwrap());
    assert!(
        e.ends_with("/points message 1: data holds 20 bytes, width*height*point_step needs 48"),
        "{e}"
    );
    assert_eq!(
        src.fill(2, &mut buf).unwrap().kept,
        4,
        "the next message reads"
    );
    // Through the offline pipeline the bad sweep is rejected and the run goes on.
    let mut odo = houghlo::Odometry::new(&Config::default()).unwrap();
    let run = pipeline::run(&mut odo, &mut src, &mut buf, &mut |_, _, _| Ok(())).unwrap();
    assert_eq!(run.rejected, vec![false, true, false]);
    // A file cut short has no summary; random bytes are no MCAP.
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let e = text_of(&cut, open(&cut, None).err().unwrap());
    assert!(
        e.contains("without a readable end") && e.contains("truncated"),
        "{e}"
    );
    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, b"not an mcap file at all, just text").unwrap();
    let e = text_of(&junk, open(&junk, None).err().unwrap());
    assert!(e.contains("not a readable MCAP file"), "{e}");
}

/// `--gt POSES` (a KITTI file of sensor poses, one per message) is windowed and re-based
/// like the KITTI source's; too few poses is an error.
#[test]
fn kitti_poses_file_as_ground_truth() {
    use Datatype::*;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("gt.mcap");
    let f = [("x", 0, F32), ("y", 4, F32), ("z", 8, F32)];
    let msgs: Vec<Vec<u8>> = (0..5)
        .map(|k| cloud(k * 100_000_000, (1, 4), &f, false, 12, 0, &PTS))
        .collect();
    bag(&path, None, &[("/points", msg::POINT_CLOUD2, msgs)]);
    let poses: Vec<_> = (0..5)
        .map(|k| {
            let mut m = nalgebra::Matrix4::identity();
            m[(0, 3)] = k as f64;
            m
        })
        .collect();
    let gt = dir.path().join("poses.txt");
    houghlo::kitti::write_poses(&gt, &poses).unwrap();
    let opts = McapOptions {
        gt: GroundTruth::Poses(gt.clone()),
        window: Window {
            start: 1,
            frames: Some(2),
            step: 2,
        },
        ..McapOptions::default()
    };
    let src = McapSource::open(&path, &opts).unwrap();
    assert_eq!((src.len(), src.frame_index(1)), (2, 3));
    assert_eq!(src.gt_cam(0), Some(nalgebra::Matrix4::identity()));
    assert_eq!(src.gt_cam(1).unwrap()[(0, 3)], 2.0);
    houghlo::kitti::write_poses(&gt, &poses[..3]).unwrap();
    let e = McapSource::open(&path, &opts).err().unwrap().to_string();
    assert!(e.contains("3 poses") && e.contains("5 messages"), "{e}");
}

/// `replay --mcap-out` writes one Odometry on /houghlo/odometry and one TFMessage on /tf
/// per sweep, with ros2msg schemas; the poses read back equal the KITTI-format estimate.
#[cfg(feature = "cli")]
#[test]
fn odometry_bag_reads_back() {
    let dir = tempfile::tempdir().unwrap();
    let bag_in = dir.path().join("in.mcap");
    common::ok(&common::houghlo(os![
        "simulate",
        "--format",
        "mcap",
        "--motion-distortion",
        "--frames",
        "6",
        "--out",
        &bag_in
    ]));
    let odo = dir.path().join("odo.mcap");
    common::ok(&common::houghlo(os![
        "replay",
        "--mcap",
        &bag_in,
        "--out",
        dir.path(),
        "--mcap-out",
        &odo
    ]));
    let est = houghlo::kitti::read_poses(&dir.path().join("in.txt")).unwrap();
    assert_eq!(est.len(), 6);
    let bytes = std::fs::read(&odo).unwrap();
    let (mut odoms, mut tfs) = (Vec::new(), 0);
    for m in ::mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let schema = m.channel.schema.as_ref().unwrap();
        assert_eq!(schema.encoding, "ros2msg");
        assert_eq!(m.channel.message_encoding, "cdr");
        match m.channel.topic.as_str() {
            "/houghlo/odometry" => {
                assert_eq!(schema.name, msg::ODOMETRY);
                let (stamp, pose) = msg::parse_pose(msg::ODOMETRY, &m.data).unwrap();
                assert_eq!(stamp, m.log_time);
                odoms.push(pose.to_homogeneous());
            }
            "/tf" => {
                assert_eq!(schema.name, msg::TF_MESSAGE);
                let mut r = houghlo::rosbag::cdr::Reader::new(&m.data).unwrap();
                assert_eq!(r.u32("n").unwrap(), 1);
                r.i32("sec").unwrap();
                r.u32("nsec").unwrap();
                assert_eq!(r.string("frame").unwrap(), "odom");
                assert_eq!(r.string("child").unwrap(), "velodyne");
                let x = r.f64("x").unwrap();
                assert!((x - est[tfs][(0, 3)]).abs() < 1e-6);
                tfs += 1;
            }
            t => panic!("unexpected topic {t}"),
        }
    }
    assert_eq!((odoms.len(), tfs), (6, 6));
    for (a, b) in odoms.iter().zip(&est) {
        assert!((a - b).abs().max() < 1e-6, "{a} vs {b}");
    }
}

/// `replay --mcap-out` writes each sweep's messages as its pose is computed: a replay
/// killed mid-run leaves a bag that streams every pose it had written to the poses file
/// (the last one may be cut between the two files), equal to those poses, in the partial
/// file beside the bag's path (the path itself only ever gets a complete bag).
#[cfg(feature = "cli")]
#[test]
fn killed_replay_leaves_its_poses_in_the_bag() {
    let dir = tempfile::tempdir().unwrap();
    let bag_in = dir.path().join("long.mcap");
    let frames = 60;
    common::ok(&common::houghlo(os![
        "simulate",
        "--format",
        "mcap",
        "--frames",
        &frames.to_string(),
        "--out",
        &bag_in
    ]));
    let odo = dir.path().join("odo.mcap");
    let poses = dir.path().join("long.txt");
    let mut child = std::process::Command::new(common::houghlo_bin())
        .args(["replay", "--mcap"])
        .arg(&bag_in)
        .arg("--out")
        .arg(dir.path())
        .arg("--mcap-out")
        .arg(&odo)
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
    while lines() < 5 {
        assert!(
            child.try_wait().unwrap().is_none(),
            "replay ended before the kill"
        );
        assert!(t0.elapsed().as_secs() < 300, "no poses after 300 s");
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    child.kill().unwrap(); // SIGKILL: nothing is finished
    child.wait().unwrap();
    let est = houghlo::kitti::read_poses(&poses).unwrap();
    assert!(est.len() >= 5 && est.len() < frames, "{} poses", est.len());
    assert!(!odo.exists(), "a killed replay left a half bag at its path");
    let bytes = std::fs::read(dir.path().join("odo.partial.mcap")).unwrap();
    let opts = ::mcap::read::Options::IgnoreEndMagic.into();
    let mut odoms = Vec::new();
    for m in ::mcap::MessageStream::new_with_options(&bytes, opts).unwrap() {
        // The stream ends where the killed writer stopped (no summary, no end magic).
        let Ok(m) = m else { break };
        if m.channel.topic == "/houghlo/odometry" {
            let (_, pose) = msg::parse_pose(msg::ODOMETRY, &m.data).unwrap();
            odoms.push(pose.to_homogeneous());
        }
    }
    assert!(
        odoms.len() + 1 >= est.len() && odoms.len() <= est.len(),
        "{} poses in the bag, {} in the poses file",
        odoms.len(),
        est.len()
    );
    for (a, b) in odoms.iter().zip(&est) {
        assert!((a - b).abs().max() < 1e-6, "{a} vs {b}");
    }
}

/// Five sweeps, each in its own uncompressed chunk (stamps 0.1 s apart); returns the file.
fn chunked_bag(path: &Path, compression: Option<::mcap::Compression>) -> Vec<u8> {
    use Datatype::*;
    let f = [
        ("x", 0, F32),
        ("y", 4, F32),
        ("z", 8, F32),
        ("intensity", 12, F32),
    ];
    let file = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut w = ::mcap::WriteOptions::new()
        .compression(compression)
        .chunk_size(Some(1))
        .create(file)
        .unwrap();
    let text = msg::schema(msg::POINT_CLOUD2).unwrap();
    let sid = w
        .add_schema(msg::POINT_CLOUD2, "ros2msg", text.as_bytes())
        .unwrap();
    let ch = w
        .add_channel(sid, "/points", "cdr", &BTreeMap::new())
        .unwrap();
    for k in 0..5u64 {
        let mut pts = PTS;
        pts[0][0] += k as f64;
        let m = cloud(k * 100_000_000, (1, 4), &f, false, 16, 0, &pts);
        let h = ::mcap::records::MessageHeader {
            channel_id: ch,
            sequence: k as u32,
            log_time: k * 100_000_000,
            publish_time: k * 100_000_000,
        };
        w.write_to_known_channel(&h, &m).unwrap();
    }
    w.finish().unwrap();
    drop(w);
    std::fs::read(path).unwrap()
}

/// A chunk whose bytes changed (its CRC no longer matches): its sweep is rejected with the
/// chunk named, the others read as before, and a replay goes on past it.
#[test]
fn a_chunk_failing_its_crc_rejects_its_sweeps_and_the_run_goes_on() {
    for (name, compression) in [("plain", None), ("zstd", Some(::mcap::Compression::Zstd))] {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(format!("{name}.mcap"));
        let mut bytes = chunked_bag(&path, compression);
        let summary = ::mcap::Summary::read(&bytes).unwrap().unwrap();
        // The chunks holding a sweep each (the writer may put the schema and channel
        // records in one of their own): the third sweep's.
        let sweeps: Vec<usize> = (0..summary.chunk_indexes.len())
            .filter(|&k| !summary.chunk_indexes[k].message_index_offsets.is_empty())
            .collect();
        assert_eq!(sweeps.len(), 5, "{name}: one chunk a sweep");
        let k = sweeps[2];
        let c = &summary.chunk_indexes[k];
        let at = c.compressed_data_offset().unwrap() as usize + c.compressed_size as usize / 2;
        for b in &mut bytes[at..at + 8] {
            *b ^= 0x5a;
        }
        std::fs::write(&path, &bytes).unwrap();

        let mut src = open(&path, None).unwrap();
        assert_eq!(
            src.len(),
            5,
            "{name}: frame numbers stay those of the recording"
        );
        let mut buf = vec![[0.0f32; 4]; 8];
        for i in [0, 1, 3, 4] {
            assert_eq!(src.fill(i, &mut buf).unwrap().kept, 4, "{name} {i}");
            assert_eq!(buf[0][0], 1.5 + i as f32, "{name} {i}");
        }
        let e = src.fill(2, &mut buf).unwrap_err().to_string();
        assert!(
            e.contains("/points message 2")
                && e.contains(&format!("chunk {k} "))
                && e.contains("rejected"),
            "{name}: {e}"
        );

        let out = dir.path().join("out");
        let o = common::houghlo(os!["replay", "--mcap", &path, "--out", &out]);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(o.status.success(), "{name}: {stderr}");
        assert!(stderr.contains(&format!("chunk {k} ")), "{name}: {stderr}");
        let stats = std::fs::read_to_string(out.join(format!("{name}_stats.csv"))).unwrap();
        let rejected: Vec<usize> = stats
            .lines()
            .skip(1)
            .enumerate()
            .filter(|(_, l)| l.contains("rejected"))
            .map(|(i, _)| i)
            .collect();
        assert_eq!(rejected, [2], "{name}: {stats}");
    }
}
