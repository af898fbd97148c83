//! Writing MCAP files: the odometry's estimate ([`OdometryWriter`]) and simulated sweeps
//! ([`SweepWriter`]), CDR messages with `ros2msg` schemas as rosbag2 writes them.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use mcap::records::MessageHeader;
use nalgebra::Isometry3;

use super::msg::{self, Datatype};
use crate::io::atomic::AtomicFile;
use crate::{Error, RawPoint, Result};

/// A chunked (zstd) MCAP file being written, with its channels by topic. It is written at
/// its partial path (`<stem>.partial.mcap`, [`crate::io::atomic`]) and renamed onto its path
/// by [`Out::finish`]: a failed or killed run leaves no half bag at the path (and an old bag
/// there as it was); what it wrote stays readable in the partial file.
struct Out {
    path: PathBuf,
    file: AtomicFile,
    w: mcap::Writer<BufWriter<File>>,
    buf: Vec<u8>,
    seq: u32,
}

impl Out {
    fn create(path: &Path) -> Result<Out> {
        let mut file = AtomicFile::create(path)?;
        file.keep_partial();
        let f = file.take_file();
        let w = mcap::WriteOptions::new()
            .profile("ros2")
            .create(BufWriter::new(f))
            .map_err(|e| Error::format(path, None, e.to_string()))?;
        Ok(Out {
            path: path.to_path_buf(),
            file,
            w,
            buf: Vec::new(),
            seq: 0,
        })
    }

    fn err(&self, e: mcap::McapError) -> Error {
        Error::format(&self.path, None, format!("writing MCAP: {e}"))
    }

    fn channel(&mut self, topic: &str, schema: &str) -> Result<u16> {
        let text = msg::schema(schema).expect("a known message");
        let id = self
            .w
            .add_schema(schema, "ros2msg", text.as_bytes())
            .map_err(|e| self.err(e))?;
        self.w
            .add_channel(id, topic, "cdr", &BTreeMap::new())
            .map_err(|e| self.err(e))
    }

    /// Writes `self.buf` on `channel` at `stamp_ns` (log and publish time).
    fn write(&mut self, channel: u16, stamp_ns: u64) -> Result<()> {
        let header = MessageHeader {
            channel_id: channel,
            sequence: self.seq,
            log_time: stamp_ns,
            publish_time: stamp_ns,
        };
        self.seq = self.seq.wrapping_add(1);
        let r = self.w.write_to_known_channel(&header, &self.buf);
        r.map_err(|e| self.err(e))
    }

    fn flush(&mut self) -> Result<()> {
        self.w.flush().map_err(|e| self.err(e))
    }

    /// Writes the summary, flushes and renames the file onto its path.
    fn finish(mut self) -> Result<()> {
        self.w.finish().map_err(|e| self.err(e))?;
        let f = self
            .w
            .into_inner()
            .into_inner()
            .map_err(|e| Error::io(&self.path, e.into_error()))?;
        self.file.commit_file(f)
    }
}

/// The estimate as `nav_msgs/msg/Odometry` on `/houghlo/odometry` and the same pose as
/// `tf2_msgs/msg/TFMessage` on `/tf` (`odom` -> the sensor frame), one of each per sweep.
pub struct OdometryWriter {
    out: Out,
    odom: u16,
    tf: u16,
    child: String,
}

/// Topics and the fixed frame of [`OdometryWriter`].
pub const ODOMETRY_TOPIC: &str = "/houghlo/odometry";
pub const TF_TOPIC: &str = "/tf";
pub const ODOM_FRAME: &str = "odom";

impl OdometryWriter {
    /// Starts the bag of `path` (written at its partial path until [`finish`](Self::finish)
    /// renames it there); `child` is the sensor frame (the clouds' `frame_id`).
    pub fn create(path: &Path, child: &str) -> Result<OdometryWriter> {
        let mut out = Out::create(path)?;
        let odom = out.channel(ODOMETRY_TOPIC, msg::ODOMETRY)?;
        let tf = out.channel(TF_TOPIC, msg::TF_MESSAGE)?;
        Ok(OdometryWriter {
            out,
            odom,
            tf,
            child: child.to_string(),
        })
    }

    /// One sweep's pose (sensor frame of the first sweep = `odom`) and its velocity in
    /// the sensor frame (m/s, rad/s).
    pub fn push(
        &mut self,
        stamp_ns: u64,
        pose: &Isometry3<f64>,
        linear: [f64; 3],
        angular: [f64; 3],
    ) -> Result<()> {
        let o = &mut self.out;
        msg::odometry(
            &mut o.buf,
            stamp_ns,
            ODOM_FRAME,
            &self.child,
            pose,
            linear,
            angular,
        );
        o.write(self.odom, stamp_ns)?;
        msg::tf_message(&mut o.buf, stamp_ns, ODOM_FRAME, &self.child, pose);
        o.write(self.tf, stamp_ns)
    }

    /// Closes the current chunk and flushes the file: what was pushed so far reads back
    /// from the partial file even if the process dies before [`finish`](Self::finish) (a
    /// reader streaming it meets its end after the last complete chunk).
    pub fn flush(&mut self) -> Result<()> {
        self.out.flush()
    }

    /// Writes the summary, closes the file and renames it onto its path.
    pub fn finish(self) -> Result<()> {
        self.out.finish()
    }
}

/// Sweeps as `sensor_msgs/msg/PointCloud2` on `/points` (x, y, z, intensity FLOAT32, and
/// `time` FLOAT32 s from the stamp when the sweep has per-point times: the ROS 2 velodyne
/// driver's fields without `ring`) and the sensor poses as `geometry_msgs/msg/PoseStamped`
/// on `/ground_truth`.
pub struct SweepWriter {
    out: Out,
    points: u16,
    gt: u16,
    frame_id: String,
    gt_frame: String,
}

impl SweepWriter {
    /// Starts the bag of `path` (at its partial path until `finish`); clouds get `frame_id`, poses `<frame_id>_0` (the first sweep's
    /// sensor frame).
    pub fn create(path: &Path, frame_id: &str) -> Result<SweepWriter> {
        let mut out = Out::create(path)?;
        let points = out.channel(super::DEFAULT_TOPIC, msg::POINT_CLOUD2)?;
        let gt = out.channel("/ground_truth", msg::POSE_STAMPED)?;
        Ok(SweepWriter {
            out,
            points,
            gt,
            frame_id: frame_id.to_string(),
            gt_frame: format!("{frame_id}_0"),
        })
    }

    /// One sweep (`times`: one per point, or `None`) and its ground-truth pose.
    pub fn push(
        &mut self,
        stamp_ns: u64,
        points: &[RawPoint],
        times: Option<&[f32]>,
        pose: &Isometry3<f64>,
    ) -> Result<()> {
        let times = times.filter(|t| t.len() == points.len());
        let mut fields = vec![
            ("x", 0, Datatype::F32),
            ("y", 4, Datatype::F32),
            ("z", 8, Datatype::F32),
            ("intensity", 12, Datatype::F32),
        ];
        if times.is_some() {
            fields.push(("time", 16, Datatype::F32));
        }
        let step = 4 * fields.len();
        let o = &mut self.out;
        msg::point_cloud2(
            &mut o.buf,
            stamp_ns,
            &self.frame_id,
            (1, points.len()),
            &fields,
            false,
            (step, step * points.len()),
            |d| {
                for (k, (p, c)) in points.iter().zip(d.chunks_exact_mut(step)).enumerate() {
                    for (v, b) in p.iter().zip(c.chunks_exact_mut(4)) {
                        b.copy_from_slice(&v.to_le_bytes());
                    }
                    if let Some(t) = times {
                        c[16..20].copy_from_slice(&t[k].to_le_bytes());
                    }
                }
            },
        );
        o.write(self.points, stamp_ns)?;
        msg::pose_stamped(&mut o.buf, stamp_ns, &self.gt_frame, pose);
        o.write(self.gt, stamp_ns)
    }

    /// Writes the summary, closes the file and renames it onto its path.
    pub fn finish(self) -> Result<()> {
        self.out.finish()
    }
}
