//! [`McapSource`]: the sweeps of one `PointCloud2` topic of an MCAP file.

use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use mcap::sans_io::indexed_reader::ReadOrder;
use mcap::sans_io::{IndexedReadEvent, IndexedReader, IndexedReaderOptions};
use nalgebra::{Isometry3, Matrix4};

use super::msg::{self, Cloud, TimeField};
use super::{BadChunk, Bag};
use crate::io::kitti;
use crate::io::source::{Filled, SweepSource, Window};
use crate::{Error, RawPoint, Result};

/// Where ground truth comes from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum GroundTruth {
    /// No ground truth.
    None,
    /// A `PoseStamped` or `Odometry` topic of the same file, matched to sweeps by stamp.
    Topic(String),
    /// A KITTI poses file (3x4 rows) of sensor poses, one per message of the cloud topic.
    Poses(PathBuf),
}

/// How to open an MCAP file as a sweep source.
#[derive(Clone, Debug)]
pub struct McapOptions {
    /// The `PointCloud2` topic; `None`: `/points`, else the file's only `PointCloud2` topic.
    pub topic: Option<String>,
    /// Where the ground truth comes from.
    pub gt: GroundTruth,
    /// The frames of the topic to read.
    pub window: Window,
}

impl Default for McapOptions {
    fn default() -> Self {
        McapOptions {
            topic: None,
            gt: GroundTruth::None,
            window: Window::default(),
        }
    }
}

/// A ground-truth stamp may differ from its sweep's by this much and still match exactly;
/// beyond it the pose is interpolated between its neighbours.
const STAMP_TOLERANCE_NS: u64 = 1_000_000;
/// Ground truth is interpolated only between poses at most this far apart.
const MAX_GT_GAP_NS: u64 = 500_000_000;

/// The sweeps of a `PointCloud2` topic. Opening indexes the topic (one pass over its
/// chunks: log time and stamp of each message); [`SweepSource::fill`] then decodes one message
/// straight into the caller's buffer. Messages are read in log-time order by one
/// `mcap` indexed reader that is kept between calls, so reading frames in order decompresses
/// each chunk once, and the chunk and message buffers are reused (no allocation per sweep
/// once they have grown to the largest); a jump back or ahead starts a new reader at that
/// message's log time.
///
/// Ground truth is the sensor pose in the frame of the window's first sweep, so
/// [`SweepSource::tr`] is the identity: the estimate and the ground truth are both sensor
/// poses (KITTI's cam0 conversion does not apply to a ROS bag).
pub struct McapSource {
    bag: Bag,
    topic: String,
    /// Log time and header stamp of every message on the topic, in log-time order (a
    /// message of a bad chunk has its log time as its stamp).
    messages: Vec<(u64, u64)>,
    /// Per message: the bad chunk ([`BadChunk`], index into `bad_chunks`) that held it.
    bad: Vec<Option<usize>>,
    /// Per message: how many readable messages come before it (the position a reader of
    /// the readable chunks yields it at).
    rank: Vec<usize>,
    bad_chunks: Vec<BadChunk>,
    /// Message index of each window frame.
    frames: Vec<usize>,
    window: Window,
    gt: Option<Vec<Matrix4<f64>>>,
    /// The live reader and the index of the message it yields next.
    reader: Option<(IndexedReader, usize)>,
    chunk: Vec<u8>,
    /// The loaded message's CDR bytes, and its index.
    msg: Vec<u8>,
    loaded: Option<usize>,
    frame_id: String,
    time_field: Option<TimeField>,
}

impl McapSource {
    /// Opens the bag at `path` and indexes its cloud topic and, when asked, its ground truth.
    pub fn open(path: &Path, opts: &McapOptions) -> Result<McapSource> {
        let mut bag = Bag::open(path)?;
        let topic = bag.cloud_topic(opts.topic.as_deref())?;
        let bad_chunks = bag.take_bad_chunks(bag.channel_id(&topic))?;
        for b in &bad_chunks {
            tracing::warn!(
                "{}: chunk {} (byte {}) fails its check ({}): its {} sweep(s) on {topic} are \
                 rejected, the run goes on",
                bag.path.display(),
                b.index,
                b.offset,
                b.reason,
                b.log_times.len()
            );
        }
        let gt_topic = match &opts.gt {
            GroundTruth::Topic(t) => {
                let schema = bag.schema_of(t).ok_or_else(|| {
                    bag.err(format!(
                        "no topic {t} (topics: {})",
                        bag.topics().join(", ")
                    ))
                })?;
                if schema != msg::POSE_STAMPED && schema != msg::ODOMETRY {
                    return Err(bag.err(format!(
                        "{t} is {schema}, not {} or {}",
                        msg::POSE_STAMPED,
                        msg::ODOMETRY
                    )));
                }
                Some((t.clone(), schema.to_string()))
            }
            _ => None,
        };
        let mut src = McapSource {
            topic,
            messages: Vec::new(),
            bad: Vec::new(),
            rank: Vec::new(),
            bad_chunks,
            frames: Vec::new(),
            window: opts.window,
            gt: None,
            reader: None,
            chunk: Vec::new(),
            msg: Vec::new(),
            loaded: None,
            frame_id: String::new(),
            time_field: None,
            bag,
        };
        let poses = src.index(gt_topic.as_ref())?;
        src.merge_bad_chunks();
        let n = src.messages.len();
        if n == 0 {
            return Err(src.bag.err(format!("{} has no messages", src.topic)));
        }
        let w = opts.window;
        src.frames = (w.start..n)
            .step_by(w.step.max(1))
            .take(w.frames.unwrap_or(usize::MAX))
            .collect();
        if src.frames.is_empty() {
            return Err(src.bag.err(format!(
                "no frames selected ({} has {n} messages, start {} is past its end)",
                src.topic, w.start
            )));
        }
        src.gt = match &opts.gt {
            GroundTruth::None => None,
            GroundTruth::Topic(t) => Some(src.match_poses(t, &poses)?),
            GroundTruth::Poses(p) => Some(src.file_poses(p)?),
        };
        // The first readable frame's layout names the time field (describe() and the
        // deskew warning).
        let Some(&first) = src.frames.iter().find(|&&m| src.bad[m].is_none()) else {
            return Err(src.bag.err(format!(
                "every selected sweep of {} lies in a chunk that fails its CRC check",
                src.topic
            )));
        };
        src.load(first)?;
        let cloud = src.cloud(first)?;
        let (frame_id, time_field) = (
            cloud.frame_id.to_string(),
            cloud.layout.time.map(|(_, k)| k),
        );
        (src.frame_id, src.time_field) = (frame_id, time_field);
        if src.time_field.is_none() {
            tracing::warn!(
                "{}: {} has no per-point time field ({}): its sweeps are not deskewed \
                 (--deskew azimuth estimates the times from the azimuth)",
                src.bag.path.display(),
                src.topic,
                TimeField::NAMES.map(|(n, _)| n).join(", ")
            );
        }
        Ok(src)
    }

    /// Puts the messages of the bad chunks among the readable ones by log time (each a
    /// sweep that is rejected when read, so frame numbers stay those of the recording),
    /// and ranks the readable ones.
    fn merge_bad_chunks(&mut self) {
        let mut all: Vec<(u64, u64, Option<usize>)> =
            self.messages.iter().map(|&(l, s)| (l, s, None)).collect();
        for (b, chunk) in self.bad_chunks.iter().enumerate() {
            all.extend(chunk.log_times.iter().map(|&l| (l, l, Some(b))));
        }
        // Stable: readable messages keep their order among equal log times.
        all.sort_by_key(|m| m.0);
        let mut good = 0;
        self.rank = Vec::with_capacity(all.len());
        for m in &all {
            self.rank.push(good);
            good += m.2.is_none() as usize;
        }
        self.messages = all.iter().map(|m| (m.0, m.1)).collect();
        self.bad = all.iter().map(|m| m.2).collect();
    }

    /// The cloud topic read.
    pub fn topic(&self) -> &str {
        &self.topic
    }
    /// The per-point time field of the first sweep, when it has one.
    pub fn time_field(&self) -> Option<TimeField> {
        self.time_field
    }

    /// One pass over the topic (and the ground-truth topic): the log time and stamp of each
    /// cloud, the stamped poses.
    fn index(&mut self, gt: Option<&(String, String)>) -> Result<Vec<(u64, Isometry3<f64>)>> {
        let mut topics = vec![self.topic.clone()];
        topics.extend(gt.map(|(t, _)| t.clone()));
        let cloud_ch = self.bag.channel_id(&self.topic);
        // In file order: the order the recorder wrote, in which log times must not go
        // back (checked below), so that it is also the log-time order `load` reads in.
        let opts = IndexedReaderOptions::new()
            .include_topics(topics)
            .with_order(ReadOrder::File);
        let mut reader = IndexedReader::new_with_options(&self.bag.summary, opts)
            .map_err(|e| self.bag.err(e.to_string()))?;
        let mut poses = Vec::new();
        let mut gt_count = 0usize;
        let (bag, chunk) = (&mut self.bag, &mut self.chunk);
        while let Some(ev) = reader.next_event() {
            match ev.map_err(|e| bag.err(e.to_string()))? {
                IndexedReadEvent::ReadChunkRequest { offset, length } => {
                    bag.read_at(offset, length, chunk)?;
                    reader
                        .insert_chunk_record_data(offset, chunk)
                        .map_err(|e| bag.err(e.to_string()))?;
                }
                IndexedReadEvent::Message { header, data } => {
                    if Some(header.channel_id) == cloud_ch {
                        // A message whose header does not decode keeps its log time as its
                        // stamp; reading it reports why (that sweep is rejected, not the bag).
                        let stamp = msg::header_stamp(data).unwrap_or(header.log_time);
                        if let Some(&(prev, _)) = self.messages.last()
                            && header.log_time < prev
                        {
                            return Err(bag.err(format!(
                                "{} message {}: log time {} ns is before the previous \
                                 message's ({prev} ns): the order of the sweeps is ambiguous",
                                self.topic,
                                self.messages.len(),
                                header.log_time
                            )));
                        }
                        self.messages.push((header.log_time, stamp));
                    } else if let Some((t, schema)) = gt {
                        let p = msg::parse_pose(schema, data)
                            .map_err(|e| bag.err(format!("{t} message {gt_count}: {e}")))?;
                        poses.push(p);
                        gt_count += 1;
                    }
                }
            }
        }
        poses.sort_by_key(|p| p.0);
        Ok(poses)
    }

    /// Ground truth from stamped poses: each window frame's pose at its stamp (the pose
    /// stamped with it, else interpolated between the poses around it), re-based on the
    /// first.
    fn match_poses(
        &self,
        topic: &str,
        poses: &[(u64, Isometry3<f64>)],
    ) -> Result<Vec<Matrix4<f64>>> {
        let mut out = Vec::with_capacity(self.frames.len());
        for (i, &m) in self.frames.iter().enumerate() {
            let s = self.messages[m].1;
            let k = poses.partition_point(|p| p.0 < s);
            let near = |j: usize| {
                poses
                    .get(j)
                    .filter(|p| p.0.abs_diff(s) <= STAMP_TOLERANCE_NS)
            };
            let pose = match (near(k), k.checked_sub(1).and_then(near)) {
                (Some(p), _) | (None, Some(p)) => p.1,
                _ => match (k.checked_sub(1).map(|j| poses[j]), poses.get(k)) {
                    (Some(a), Some(b)) if b.0 - a.0 <= MAX_GT_GAP_NS => {
                        let f = (s - a.0) as f64 / (b.0 - a.0) as f64;
                        a.1.lerp_slerp(&b.1, f)
                    }
                    _ => {
                        return Err(self.bag.err(format!(
                            "{topic} has no pose at the stamp of sweep {i} ({} message {m}, \
                             stamp {s} ns) nor two within {} ms around it",
                            self.topic,
                            MAX_GT_GAP_NS / 1_000_000
                        )));
                    }
                },
            };
            out.push(pose.to_homogeneous());
        }
        Ok(rebase(out))
    }

    /// Ground truth from a KITTI poses file with one pose per message of the topic.
    fn file_poses(&self, path: &Path) -> Result<Vec<Matrix4<f64>>> {
        let poses = kitti::read_poses(path)?;
        if poses.len() < self.messages.len() {
            return Err(Error::Mismatch(format!(
                "{}: {} poses, {} has {} messages on {}",
                path.display(),
                poses.len(),
                self.bag.path.display(),
                self.messages.len(),
                self.topic
            )));
        }
        Ok(rebase(self.frames.iter().map(|&m| poses[m]).collect()))
    }

    /// Reads message `m` of the topic into `self.msg`.
    fn load(&mut self, m: usize) -> Result<()> {
        if self.loaded == Some(m) {
            return Ok(());
        }
        self.loaded = None;
        if let Some(b) = self.bad[m] {
            let c = &self.bad_chunks[b];
            return Err(self.bag.err(format!(
                "{} message {m}: it lies in chunk {} (byte {}), which fails its check ({}): \
                 this sweep is rejected",
                self.topic, c.index, c.offset, c.reason
            )));
        }
        let rank = self.rank[m];
        if self.reader.as_ref().is_none_or(|r| r.1 != rank) {
            let log_time = self.messages[m].0;
            // Readable messages with the same log time before `m` come out of the reader
            // first.
            let first = self.rank[self.messages[..m].partition_point(|x| x.0 < log_time)];
            let opts = IndexedReaderOptions::new()
                .include_topics([self.topic.clone()])
                .starting_at(log_time);
            let r = IndexedReader::new_with_options(&self.bag.summary, opts)
                .map_err(|e| self.bag.err(e.to_string()))?;
            self.reader = Some((r, first));
        }
        let (bag, chunk, out) = (&mut self.bag, &mut self.chunk, &mut self.msg);
        let (reader, next) = self.reader.as_mut().expect("set above");
        let topic = &self.topic;
        let fail = |bag: &Bag, e: String| bag.err(format!("{topic} message {m}: {e}"));
        loop {
            let Some(ev) = reader.next_event() else {
                return Err(fail(bag, "the file ends before it".into()));
            };
            match ev.map_err(|e| fail(bag, e.to_string()))? {
                IndexedReadEvent::ReadChunkRequest { offset, length } => {
                    bag.read_at(offset, length, chunk)
                        .map_err(|e| fail(bag, e.to_string()))?;
                    reader
                        .insert_chunk_record_data(offset, chunk)
                        .map_err(|e| fail(bag, e.to_string()))?;
                }
                IndexedReadEvent::Message { data, .. } => {
                    *next += 1;
                    if *next == rank + 1 {
                        out.clear();
                        out.extend_from_slice(data);
                        break;
                    }
                }
            }
        }
        self.loaded = Some(m);
        Ok(())
    }

    /// The loaded message `m` decoded (its layout checked against its data).
    fn cloud(&self, m: usize) -> Result<Cloud<'_>> {
        Cloud::parse(&self.msg)
            .map_err(|e| self.bag.err(format!("{} message {m}: {e}", self.topic)))
    }
}

/// Poses relative to the first (`P_0 = I`).
fn rebase(mut poses: Vec<Matrix4<f64>>) -> Vec<Matrix4<f64>> {
    if let Some(inv) = poses.first().and_then(|p| p.try_inverse()) {
        for p in poses.iter_mut() {
            *p = inv * *p;
        }
    }
    poses
}

impl SweepSource for McapSource {
    fn len(&self) -> usize {
        self.frames.len()
    }
    fn points_in(&mut self, i: usize) -> Result<usize> {
        let m = self.frames[i];
        self.load(m)?;
        Ok(self.cloud(m)?.len())
    }
    fn fill(&mut self, i: usize, buf: &mut [RawPoint]) -> Result<Filled> {
        let m = self.frames[i];
        self.load(m)?;
        let (kept, dropped, truncated) = self.cloud(m)?.points_into(buf);
        Ok(Filled {
            kept,
            cleaned: dropped > 0,
            truncated,
        })
    }
    fn fill_times(&mut self, i: usize, times: &mut [f32]) -> Result<Option<usize>> {
        let m = self.frames[i];
        self.load(m)?;
        Ok(self.cloud(m)?.times_into(times))
    }
    fn stamp_ns(&self, i: usize) -> u64 {
        self.messages[self.frames[i]].1
    }
    fn gt_cam(&self, i: usize) -> Option<Matrix4<f64>> {
        self.gt.as_ref().map(|g| g[i])
    }
    fn tr(&self) -> Matrix4<f64> {
        Matrix4::identity()
    }
    fn frame_index(&self, i: usize) -> usize {
        self.frames[i]
    }
    fn frame_id(&self) -> Option<&str> {
        Some(&self.frame_id)
    }
    fn stamp_origin(&self, i: usize) -> String {
        let m = self.frames[i];
        format!(
            "{}: {} message {m} (log time {} ns)",
            self.bag.path.display(),
            self.topic,
            self.messages[m].0
        )
    }
    fn describe(&self) -> String {
        let time = match self.time_field {
            Some(k) => format!("per-point time `{}`", k.name()),
            None => "no per-point time (not deskewed)".to_string(),
        };
        format!(
            "mcap {} {}: {} sweeps from {} step {}, {time}",
            self.bag.path.display(),
            self.topic,
            self.frames.len(),
            self.window.start,
            self.window.step
        )
    }
}

impl Bag {
    /// Reads `length` bytes at `offset` into `buf` (reused).
    pub(super) fn read_at(&mut self, offset: u64, length: usize, buf: &mut Vec<u8>) -> Result<()> {
        if offset.saturating_add(length as u64) > self.size {
            return Err(self.err(format!(
                "a chunk at byte {offset} of {length} bytes runs past the end ({} bytes): \
                 truncated file?",
                self.size
            )));
        }
        buf.resize(length, 0);
        let path = &self.path;
        self.file
            .seek(SeekFrom::Start(offset))
            .and_then(|_| self.file.read_exact(buf))
            .map_err(|e| Error::io(path, e))
    }
}
