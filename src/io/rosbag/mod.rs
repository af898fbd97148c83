//! ROS 2 bags (MCAP): sweeps from a `sensor_msgs/msg/PointCloud2` topic ([`McapSource`]),
//! ground truth from a `geometry_msgs/msg/PoseStamped` or `nav_msgs/msg/Odometry` topic,
//! and the estimate written back as `nav_msgs/msg/Odometry` plus `/tf`
//! ([`OdometryWriter`]), so Foxglove or RViz shows the track over the points.
//!
//! The container is the `mcap` crate (Foxglove's reference implementation: indexed reading,
//! zstd and lz4 chunks, the writer). The messages are decoded by a small CDR parser of their
//! fixed layouts ([`cdr`], [`msg`]) rather than a generic CDR or ROS-IDL crate: these four
//! messages are a few primitives, strings and sequences whose alignment rule (each primitive
//! on a multiple of its size, counted from the end of the 4-byte encapsulation header) is one
//! line, while a generic decoder would copy the point data into owned values and need the
//! schema parsed at run time; decoding in place lets a sweep go straight from the chunk buffer
//! into the caller's point buffer.

pub mod cdr;
pub mod msg;
mod source;
mod write;

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{Read, Seek};
use std::path::{Path, PathBuf};

use mcap::sans_io::{SummaryReadEvent, SummaryReader, SummaryReaderOptions};

pub use source::{GroundTruth, McapOptions, McapSource};
pub use write::{OdometryWriter, SweepWriter};

use crate::{Error, Result};

/// A chunk whose CRC check failed ([`Bag::take_bad_chunks`]).
#[derive(Clone, Debug)]
pub(crate) struct BadChunk {
    /// Its position among the file's chunks (0-based, file order).
    pub index: usize,
    /// Byte offset of the chunk record.
    pub offset: u64,
    pub reason: String,
    /// Log times of the cloud messages it held.
    pub log_times: Vec<u64>,
}

/// The cloud topic read when none is given (and the file has it).
pub const DEFAULT_TOPIC: &str = "/points";

/// An open MCAP file and its summary (schemas, channels, chunk indexes).
pub(crate) struct Bag {
    pub path: PathBuf,
    file: File,
    size: u64,
    pub summary: mcap::Summary,
}

impl Bag {
    pub fn open(path: &Path) -> Result<Bag> {
        let (mut file, size) = crate::io::files::open_regular(path, u64::MAX)?;
        let fmt = |m: String| Error::format(path, None, m);
        let mut reader =
            SummaryReader::new_with_options(SummaryReaderOptions::default().with_file_size(size));
        while let Some(ev) = reader.next_event() {
            let ev = match ev {
                Ok(ev) => ev,
                Err(e) => return Err(fmt(Self::unreadable(&mut file, e))),
            };
            match ev {
                SummaryReadEvent::ReadRequest(n) => {
                    let got = file
                        .read(reader.insert(n))
                        .map_err(|e| Error::io(path, e))?;
                    reader.notify_read(got);
                }
                SummaryReadEvent::SeekRequest(to) => {
                    let at = file.seek(to).map_err(|e| Error::io(path, e))?;
                    reader.notify_seeked(at);
                }
            }
        }
        let summary = reader.finish().ok_or_else(|| {
            fmt(
                "has no summary section (an unfinished recording? `mcap recover` rewrites it \
                 with one)"
                    .into(),
            )
        })?;
        if summary.chunk_indexes.is_empty()
            && summary.stats.as_ref().is_some_and(|s| s.message_count > 0)
        {
            return Err(fmt(
                "its messages are not in indexed chunks, which houghlo needs \
                 (`mcap convert` rewrites it chunked)"
                    .into(),
            ));
        }
        Ok(Bag {
            path: path.to_path_buf(),
            file,
            size,
            summary,
        })
    }

    /// Why the summary could not be read: a file with MCAP's magic but no footer was cut
    /// short (or is still being written); one without it is not MCAP.
    fn unreadable(file: &mut File, e: mcap::McapError) -> String {
        let mut magic = [0u8; 8];
        let starts = file.seek(std::io::SeekFrom::Start(0)).is_ok()
            && file.read_exact(&mut magic).is_ok()
            && magic == mcap::MAGIC;
        if starts {
            format!(
                "an MCAP file without a readable end ({e}): truncated, or still being \
                 recorded? (`mcap recover` repairs it)"
            )
        } else {
            format!("not a readable MCAP file: {e}")
        }
    }

    /// Checks the CRC of every chunk (the `mcap` crate's indexed reader does not): a chunk
    /// whose data does not decompress or whose CRC differs is taken out of the summary,
    /// so no reader ever decodes it, and returned with the log times of the messages of
    /// `channel` it held (from its message index, which lies outside the chunk) and the
    /// reason. A chunk written without a CRC (0) is taken as it is. One more decompression
    /// of every chunk when a bag opens is the price of never decoding a corrupt one.
    pub fn take_bad_chunks(&mut self, channel: Option<u16>) -> Result<Vec<BadChunk>> {
        let mut bad = Vec::new();
        let mut data = Vec::new();
        let indexes = std::mem::take(&mut self.summary.chunk_indexes);
        let mut kept = Vec::with_capacity(indexes.len());
        for (k, ci) in indexes.into_iter().enumerate() {
            match self.chunk_fault(&ci, &mut data)? {
                None => kept.push(ci),
                Some(reason) => {
                    let log_times = match channel.and_then(|c| ci.message_index_offsets.get(&c)) {
                        Some(&at) => self.message_index(at)?,
                        None => Vec::new(),
                    };
                    bad.push(BadChunk {
                        index: k,
                        offset: ci.chunk_start_offset,
                        reason,
                        log_times,
                    });
                }
            }
        }
        self.summary.chunk_indexes = kept;
        Ok(bad)
    }

    /// Why chunk `ci` is corrupt, or `None` when its CRC matches (or it has none).
    fn chunk_fault(
        &mut self,
        ci: &mcap::records::ChunkIndex,
        buf: &mut Vec<u8>,
    ) -> Result<Option<String>> {
        // Chunk record: opcode, length (u64), start, end, uncompressed size (u64 each), CRC.
        self.read_at(ci.chunk_start_offset, 1 + 8 + 24 + 4, buf)?;
        if buf[0] != 0x06 {
            return Ok(Some(format!(
                "no chunk record at byte {}",
                ci.chunk_start_offset
            )));
        }
        let crc = u32::from_le_bytes(buf[33..37].try_into().expect("4 bytes"));
        if crc == 0 {
            return Ok(None);
        }
        let at = ci
            .compressed_data_offset()
            .map_err(|e| self.err(e.to_string()))?;
        self.read_at(at, ci.compressed_size as usize, buf)?;
        let header = mcap::records::ChunkHeader {
            message_start_time: ci.message_start_time,
            message_end_time: ci.message_end_time,
            uncompressed_size: ci.uncompressed_size,
            uncompressed_crc: crc,
            compression: ci.compression.clone(),
            compressed_size: ci.compressed_size,
        };
        // The reader checks the CRC over the decompressed records as it reaches their end.
        let reader = match mcap::read::ChunkReader::new(header, buf) {
            Ok(r) => r,
            Err(e) => return Ok(Some(e.to_string())),
        };
        for r in reader {
            if let Err(e) = r {
                return Ok(Some(e.to_string()));
            }
        }
        Ok(None)
    }

    /// The log times of a message index record at `at` (opcode 0x07, length, channel id,
    /// then (log time, offset) pairs).
    fn message_index(&mut self, at: u64) -> Result<Vec<u64>> {
        let mut buf = Vec::new();
        self.read_at(at, 1 + 8 + 2 + 4, &mut buf)?;
        if buf[0] != 0x07 {
            return Err(self.err(format!("no message index record at byte {at}")));
        }
        let n = u32::from_le_bytes(buf[11..15].try_into().expect("4 bytes")) as usize;
        if !n.is_multiple_of(16) || at.saturating_add(15 + n as u64) > self.size {
            return Err(self.err(format!("the message index at byte {at} is malformed")));
        }
        self.read_at(at + 15, n, &mut buf)?;
        Ok(buf
            .chunks_exact(16)
            .map(|e| u64::from_le_bytes(e[..8].try_into().expect("8 bytes")))
            .collect())
    }

    /// An error about this file.
    pub fn err(&self, msg: String) -> Error {
        Error::format(&self.path, None, msg)
    }

    /// Every topic with its schema name, sorted.
    fn topic_schemas(&self) -> BTreeMap<&str, &str> {
        self.summary
            .channels
            .values()
            .map(|c| {
                let schema = c.schema.as_ref().map_or("(no schema)", |s| s.name.as_str());
                (c.topic.as_str(), schema)
            })
            .collect()
    }

    pub fn topics(&self) -> Vec<String> {
        self.topic_schemas()
            .into_iter()
            .map(|(t, s)| format!("{t} ({s})"))
            .collect()
    }

    pub fn schema_of(&self, topic: &str) -> Option<&str> {
        self.topic_schemas().get(topic).copied()
    }

    pub fn channel_id(&self, topic: &str) -> Option<u16> {
        self.summary
            .channels
            .values()
            .find(|c| c.topic == topic)
            .map(|c| c.id)
    }

    /// The cloud topic: `topic` when given (it must be a CDR `PointCloud2`), else `/points`
    /// when present, else the only `PointCloud2` topic.
    pub fn cloud_topic(&self, topic: Option<&str>) -> Result<String> {
        let all = self.topic_schemas();
        let clouds: Vec<&str> = all
            .iter()
            .filter(|(_, s)| **s == msg::POINT_CLOUD2)
            .map(|(t, _)| *t)
            .collect();
        let list = |v: &[&str]| match v.len() {
            0 => "none".to_string(),
            _ => v.join(", "),
        };
        let t = match topic {
            Some(t) => t,
            None if all.contains_key(DEFAULT_TOPIC) => DEFAULT_TOPIC,
            None if clouds.len() == 1 => clouds[0],
            None => {
                return Err(self.err(format!(
                    "no {DEFAULT_TOPIC} topic and {} {} topics ({}): choose one with --topic",
                    if clouds.is_empty() { "no" } else { "several" },
                    msg::POINT_CLOUD2,
                    list(&clouds)
                )));
            }
        };
        let Some(schema) = all.get(t) else {
            return Err(self.err(format!(
                "no topic {t} ({} topics: {})",
                msg::POINT_CLOUD2,
                list(&clouds)
            )));
        };
        if *schema != msg::POINT_CLOUD2 {
            return Err(self.err(format!(
                "topic {t} is {schema}, not {} ({} topics: {})",
                msg::POINT_CLOUD2,
                msg::POINT_CLOUD2,
                list(&clouds)
            )));
        }
        let channel = self.summary.channels.values().find(|c| c.topic == t);
        if let Some(c) = channel.filter(|c| c.message_encoding != "cdr") {
            return Err(self.err(format!(
                "topic {t} is encoded as {:?}, not cdr",
                c.message_encoding
            )));
        }
        Ok(t.to_string())
    }
}
