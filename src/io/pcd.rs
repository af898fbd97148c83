//! PCD (the Point Cloud Library's format) sweeps: a reader into a caller-owned point buffer
//! and a writer, for `ascii`, `binary` and `binary_compressed` (LZF) data.
//!
//! Written here rather than taken from a crate: `pcd-rs` (0.13) reads all three data kinds,
//! but into a record per point (`DynRecord(Vec<Field>)`, a heap allocation each), where a
//! [`crate::SweepSource`] fills the caller's buffer and allocates nothing per sweep; the
//! format is a text header over a block of numbers, and LZF decompression is a short loop,
//! tested here with the compressor the writer uses.
//!
//! What is read: `FIELDS` in any order with their `SIZE`, `TYPE` and `COUNT`; `x`, `y`, `z`
//! as `F` 4 or 8 (an `F 8` coordinate is rounded to `f32`); `intensity` of any type (`F`,
//! `U`, `I`), converted to `f32` as it is (no scaling; 0 when the file has none); an
//! optional per-point time (`time`: seconds from the sweep's stamp, as the Velodyne driver
//! writes it; `t`: from the stamp, nanoseconds when an integer type, as Ouster's;
//! `timestamp`: absolute, seconds (nanoseconds when an integer type), as Hesai's); every
//! other field (`rgb`, `normal_x`, a `COUNT` 33 histogram, PCL's `_` padding) is skipped.
//! `WIDTH` x `HEIGHT` must equal `POINTS` (organised clouds are read row by row);
//! `VIEWPOINT` is ignored: the points are taken in the sensor frame as stored. Binary data
//! is little-endian (PCL writes the host's order; every platform it runs on in practice is
//! little-endian). Header lines, comments (`#`) and unknown keys as PCL allows them.
//!
//! Checks come before any allocation: the header's point count against the bytes the file
//! holds (binary: `POINTS` x point size; compressed: the sizes of the compressed block and
//! the most LZF can expand it; ascii: two characters a value at least). A bad header is an
//! error naming the file and the line; a bad body names the file and the reason (ascii: the
//! line). Points with a non-finite coordinate are dropped and counted, as
//! [`crate::io::kitti::read_bin_into`] does.

use std::io::{Read, Seek, SeekFrom, Write};
use std::path::Path;

use crate::RawPoint;
use crate::error::{Error, Result};
use crate::io::kitti::BinStats;

/// The `DATA` kind of a PCD file.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Format {
    /// One line of text a point.
    Ascii,
    /// The points' records back to back.
    #[default]
    Binary,
    /// The records split into one block a field, LZF compressed.
    BinaryCompressed,
}

impl Format {
    /// The kind as written after `DATA` (`ascii`, `binary`, `binary_compressed`).
    pub fn as_str(self) -> &'static str {
        match self {
            Format::Ascii => "ascii",
            Format::Binary => "binary",
            Format::BinaryCompressed => "binary_compressed",
        }
    }
}

impl std::str::FromStr for Format {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "ascii" => Ok(Format::Ascii),
            "binary" => Ok(Format::Binary),
            "binary_compressed" => Ok(Format::BinaryCompressed),
            _ => Err(format!(
                "unknown PCD DATA kind {s:?} (ascii, binary, binary_compressed)"
            )),
        }
    }
}

/// How many bytes of a file are searched for the `DATA` line. PCL headers are a few hundred
/// bytes; the limit keeps a file that is not PCD from being read whole as a header.
pub const MAX_HEADER_BYTES: usize = 64 * 1024;

/// Bound on how much an LZF stream expands: a back-reference of 3 bytes yields at most 264
/// (88x), a literal run never more than its own size.
const LZF_MAX_RATIO: usize = 88;

/// A value's type (`TYPE` letter and `SIZE`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Ty {
    I8,
    I16,
    I32,
    I64,
    U8,
    U16,
    U32,
    U64,
    F32,
    F64,
}

impl Ty {
    fn of(letter: &str, size: usize) -> Option<Ty> {
        Some(match (letter, size) {
            ("I", 1) => Ty::I8,
            ("I", 2) => Ty::I16,
            ("I", 4) => Ty::I32,
            ("I", 8) => Ty::I64,
            ("U", 1) => Ty::U8,
            ("U", 2) => Ty::U16,
            ("U", 4) => Ty::U32,
            ("U", 8) => Ty::U64,
            ("F", 4) => Ty::F32,
            ("F", 8) => Ty::F64,
            _ => return None,
        })
    }

    fn is_float(self) -> bool {
        matches!(self, Ty::F32 | Ty::F64)
    }

    /// The little-endian value at the front of `b` (which holds at least its size).
    fn read(self, b: &[u8]) -> f64 {
        fn a<const N: usize>(b: &[u8]) -> [u8; N] {
            b[..N]
                .try_into()
                .expect("the caller passes the value's bytes")
        }
        match self {
            Ty::I8 => b[0] as i8 as f64,
            Ty::I16 => i16::from_le_bytes(a(b)) as f64,
            Ty::I32 => i32::from_le_bytes(a(b)) as f64,
            Ty::I64 => i64::from_le_bytes(a(b)) as f64,
            Ty::U8 => b[0] as f64,
            Ty::U16 => u16::from_le_bytes(a(b)) as f64,
            Ty::U32 => u32::from_le_bytes(a(b)) as f64,
            Ty::U64 => u64::from_le_bytes(a(b)) as f64,
            Ty::F32 => f32::from_le_bytes(a(b)) as f64,
            Ty::F64 => f64::from_le_bytes(a(b)),
        }
    }

    /// An ascii token as this type; `F 4` is parsed as `f32` directly (parsing as `f64`
    /// and rounding could differ from the value written in the last bit).
    fn parse(self, tok: &str) -> Option<f64> {
        match self {
            Ty::F32 => tok.parse::<f32>().ok().map(f64::from),
            Ty::F64 => tok.parse::<f64>().ok(),
            Ty::U8 | Ty::U16 | Ty::U32 | Ty::U64 => tok.parse::<u64>().ok().map(|v| v as f64),
            Ty::I8 | Ty::I16 | Ty::I32 | Ty::I64 => tok.parse::<i64>().ok().map(|v| v as f64),
        }
    }
}

/// What a field is to the reader.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Role {
    X,
    Y,
    Z,
    Intensity,
    /// Per-point time from the sweep's stamp (`time`, `t`).
    RelTime,
    /// Per-point absolute time (`timestamp`).
    AbsTime,
    Skip,
}

impl Role {
    fn of(name: &str) -> Role {
        match name {
            "x" => Role::X,
            "y" => Role::Y,
            "z" => Role::Z,
            "intensity" => Role::Intensity,
            "time" | "t" => Role::RelTime,
            "timestamp" => Role::AbsTime,
            _ => Role::Skip,
        }
    }
}

#[derive(Clone, Copy, Debug)]
struct Field {
    role: Role,
    size: usize,
    ty: Option<Ty>,
    count: usize,
}

/// Where the reader finds one of the fields it reads.
#[derive(Clone, Copy, Debug)]
struct Slot {
    ty: Ty,
    /// Byte offset in a binary record (its field block's offset per point in compressed
    /// data).
    offset: usize,
    /// Value index in an ascii line.
    column: usize,
}

/// A parsed PCD header.
#[derive(Clone, Debug, Default)]
pub struct Header {
    /// The `WIDTH` of the header (points per row).
    pub width: usize,
    /// The `HEIGHT` of the header (rows; 1 for an unorganised cloud).
    pub height: usize,
    /// `WIDTH` x `HEIGHT` (= `POINTS`).
    pub points: usize,
    /// How the body is stored (the `DATA` line).
    pub data: Format,
    /// Bytes of one binary record.
    pub point_bytes: usize,
    /// Values in one ascii line.
    pub values_per_point: usize,
    /// Byte offset of the body, just after the `DATA` line.
    pub body: usize,
    /// The file has a per-point time field (`time`, `t` or `timestamp`).
    pub timed: bool,
    /// That field is absolute (`timestamp`): its offsets need the sweep's real stamp.
    pub absolute_time: bool,
    /// Lines up to and including `DATA` (numbers the ascii body's lines in errors).
    header_lines: usize,
    fields: Vec<Field>,
    xyz: [Option<Slot>; 3],
    intensity: Option<Slot>,
    time: Option<(Slot, Role)>,
}

/// Reads PCD files one after the other into caller buffers, keeping its scratch (the file's
/// bytes, the decompressed block, the per-point times) between files: after the largest
/// sweep it allocates nothing.
#[derive(Debug, Default)]
pub struct PcdReader {
    header: Header,
    file: Option<std::fs::File>,
    /// Size of the open file.
    len: usize,
    /// The open file's first `loaded` bytes.
    bytes: Vec<u8>,
    loaded: usize,
    unpacked: Vec<u8>,
    times: Vec<f32>,
    /// Points the last read kept, when its file has a time field.
    timed: Option<usize>,
}

impl PcdReader {
    /// A reader with empty scratch buffers.
    pub fn new() -> PcdReader {
        PcdReader::default()
    }

    /// Opens `path` and reads its header, checking its counts against the file's size.
    pub fn open(&mut self, path: &Path) -> Result<&Header> {
        self.file = None;
        self.timed = None;
        let (mut f, len) = crate::io::files::open_regular(path, u64::MAX)?;
        let len = usize::try_from(len)
            .map_err(|_| Error::format(path, None, format!("{len} bytes: too large")))?;
        let head = len.min(MAX_HEADER_BYTES);
        grow(&mut self.bytes, head);
        f.read_exact(&mut self.bytes[..head])
            .map_err(|e| Error::io(path, e))?;
        self.loaded = head;
        self.len = len;
        parse_header(path, &self.bytes[..head], &mut self.header)?;
        self.file = Some(f);
        self.check_body(path)?;
        Ok(&self.header)
    }

    /// The header of the file opened last.
    pub fn header(&self) -> &Header {
        &self.header
    }

    /// Reads `path` into `buf` (see [`PcdReader::read_opened`]).
    pub fn read_into(
        &mut self,
        path: &Path,
        buf: &mut [RawPoint],
        stamp_s: f64,
    ) -> Result<BinStats> {
        self.open(path)?;
        self.read_opened(path, buf, stamp_s)
    }

    /// Decodes the body of the file [`open`](Self::open) read the header of (`path` names
    /// it in errors) into `buf`: the first `buf.len()` points, the finite ones compacted to
    /// the front; the rest is counted as truncated. With a time field, the kept points'
    /// times (s from `stamp_s`, the sweep's stamp) are then in [`PcdReader::times`].
    pub fn read_opened(
        &mut self,
        path: &Path,
        buf: &mut [RawPoint],
        stamp_s: f64,
    ) -> Result<BinStats> {
        if self.file.is_none() {
            return Err(Error::Input(format!(
                "{}: read before its header was opened",
                path.display()
            )));
        }
        let h = &self.header;
        let n = h.points;
        let take = n.min(buf.len());
        if h.timed {
            grow_f32(&mut self.times, take);
        }
        match h.data {
            Format::Binary => {
                let end = h.body + take * h.point_bytes;
                self.load(path, end)?;
                let h = &self.header;
                let rec = &self.bytes[h.body..end];
                decode_records(
                    h,
                    rec,
                    h.point_bytes,
                    |f| f.offset,
                    take,
                    buf,
                    &mut self.times,
                    stamp_s,
                );
            }
            Format::BinaryCompressed => {
                let csize = self.compressed_size(path)?;
                let start = self.header.body + 8;
                self.load(path, start + csize)?;
                let h = &self.header;
                let raw = n * h.point_bytes;
                grow(&mut self.unpacked, raw);
                lzf_decompress(&self.bytes[start..start + csize], &mut self.unpacked[..raw])
                    .map_err(|why| {
                        Error::format(path, None, format!("binary_compressed data: {why}"))
                    })?;
                // Field blocks: a point's value of a field sits at the field's record
                // offset times the point count, plus the point's index times its size.
                decode_records(
                    h,
                    &self.unpacked[..raw],
                    0,
                    |f| f.offset * n,
                    take,
                    buf,
                    &mut self.times,
                    stamp_s,
                );
            }
            Format::Ascii => {
                self.load(path, self.len)?;
                let h = &self.header;
                decode_ascii(
                    path,
                    h,
                    &self.bytes[h.body..self.len],
                    take,
                    buf,
                    &mut self.times,
                    stamp_s,
                )?;
            }
        }
        self.file = None;
        let times = if self.header.timed {
            Some(&mut self.times[..take])
        } else {
            None
        };
        let (kept, non_finite) = compact(&mut buf[..take], times);
        self.timed = self.header.timed.then_some(kept);
        Ok(BinStats {
            kept,
            non_finite,
            truncated: n - take,
        })
    }

    /// Per-point times (s from the stamp) of the points the last read kept, when its file
    /// has a time field.
    pub fn times(&self) -> Option<&[f32]> {
        self.timed.map(|kept| &self.times[..kept])
    }

    /// Makes sure the first `end` bytes of the open file are in `bytes`.
    fn load(&mut self, path: &Path, end: usize) -> Result<()> {
        if end <= self.loaded {
            return Ok(());
        }
        let f = self.file.as_mut().expect("load follows open");
        grow(&mut self.bytes, end);
        f.seek(SeekFrom::Start(self.loaded as u64))
            .and_then(|_| f.read_exact(&mut self.bytes[self.loaded..end]))
            .map_err(|e| Error::io(path, e))?;
        self.loaded = end;
        Ok(())
    }

    /// The compressed block's size, checked against the header and the file.
    fn compressed_size(&mut self, path: &Path) -> Result<usize> {
        let body = self.header.body;
        let have = self.len - body;
        if have < 8 {
            return Err(Error::format(
                path,
                None,
                format!(
                    "truncated binary_compressed body: {have} bytes after the header, the two \
                     sizes alone take 8"
                ),
            ));
        }
        self.load(path, body + 8)?;
        let word = |o: usize| u32::from_le_bytes(self.bytes[o..o + 4].try_into().unwrap()) as usize;
        let (csize, usize_) = (word(body), word(body + 4));
        let h = &self.header;
        let raw = h.points * h.point_bytes;
        if usize_ != raw {
            return Err(Error::format(
                path,
                None,
                format!(
                    "binary_compressed block says {usize_} bytes uncompressed, the header's \
                     {} points of {} bytes are {raw}",
                    h.points, h.point_bytes
                ),
            ));
        }
        if csize > have - 8 {
            return Err(Error::format(
                path,
                None,
                format!(
                    "truncated binary_compressed body: the block says {csize} compressed bytes, \
                     the file has {} after the sizes",
                    have - 8
                ),
            ));
        }
        if raw > csize.saturating_mul(LZF_MAX_RATIO) {
            return Err(Error::format(
                path,
                None,
                format!(
                    "binary_compressed block of {csize} bytes cannot hold the header's {} points \
                     ({raw} bytes; LZF expands at most {LZF_MAX_RATIO}x)",
                    h.points
                ),
            ));
        }
        Ok(csize)
    }

    /// The header's point count against the bytes after it, before anything is sized by it.
    fn check_body(&mut self, path: &Path) -> Result<()> {
        let h = &self.header;
        let have = self.len - h.body;
        let too_many = |need: String| {
            Error::format(
                path,
                None,
                format!(
                    "truncated body: the header's {} points need {need}, the file has {have} \
                     bytes after the header",
                    h.points
                ),
            )
        };
        match h.data {
            Format::Binary => {
                let need = h.points.checked_mul(h.point_bytes);
                if need.is_none_or(|need| need > have) {
                    return Err(too_many(format!("{} bytes each", h.point_bytes)));
                }
            }
            Format::Ascii => {
                // A value is at least one character and one separator (the last may have
                // none).
                let need = h
                    .points
                    .checked_mul(h.values_per_point * 2)
                    .map(|b| b.saturating_sub(1));
                if need.is_none_or(|need| need > have) {
                    return Err(too_many(format!(
                        "at least {} characters each",
                        h.values_per_point * 2
                    )));
                }
            }
            Format::BinaryCompressed => {
                let raw = h.points.checked_mul(h.point_bytes);
                if raw.is_none_or(|raw| raw > have.saturating_mul(LZF_MAX_RATIO)) {
                    return Err(too_many(format!(
                        "{} bytes each uncompressed, more than LZF expands the rest of the file to",
                        h.point_bytes
                    )));
                }
                self.compressed_size(path)?;
            }
        }
        Ok(())
    }
}

/// Grows `v` to at least `n` elements (never shrinks: its capacity is the scratch).
fn grow(v: &mut Vec<u8>, n: usize) {
    if v.len() < n {
        v.resize(n, 0);
    }
}

fn grow_f32(v: &mut Vec<f32>, n: usize) {
    if v.len() < n {
        v.resize(n, 0.0);
    }
}

/// Writes the first `take` records of `data` into `buf` (and the times into `times`). A
/// field's value of point `i` is at `start(slot) + i * stride` where `stride` is the record
/// size (binary) or, when 0, the field's own size (compressed field blocks).
#[allow(clippy::too_many_arguments)]
fn decode_records(
    h: &Header,
    data: &[u8],
    stride: usize,
    start: impl Fn(&Slot) -> usize,
    take: usize,
    buf: &mut [RawPoint],
    times: &mut [f32],
    stamp_s: f64,
) {
    let step = |s: &Slot| if stride == 0 { s.ty_size() } else { stride };
    let [sx, sy, sz] = h.xyz.map(|s| s.expect("the header check requires x, y, z"));
    let coords = [sx, sy, sz].map(|s| (s.ty, start(&s), step(&s)));
    let inten = h.intensity.map(|s| (s.ty, start(&s), step(&s)));
    for (i, p) in buf[..take].iter_mut().enumerate() {
        for (k, &(ty, o, st)) in coords.iter().enumerate() {
            p[k] = ty.read(&data[o + i * st..]) as f32;
        }
        p[3] = inten.map_or(0.0, |(ty, o, st)| ty.read(&data[o + i * st..]) as f32);
    }
    if let Some((s, role)) = h.time {
        let (o, st) = (start(&s), step(&s));
        for (i, t) in times[..take].iter_mut().enumerate() {
            *t = to_offset(s.ty, role, s.ty.read(&data[o + i * st..]), stamp_s);
        }
    }
}

impl Slot {
    fn ty_size(&self) -> usize {
        match self.ty {
            Ty::I8 | Ty::U8 => 1,
            Ty::I16 | Ty::U16 => 2,
            Ty::I32 | Ty::U32 | Ty::F32 => 4,
            Ty::I64 | Ty::U64 | Ty::F64 => 8,
        }
    }
}

/// A time field's value as seconds from the sweep's stamp.
fn to_offset(ty: Ty, role: Role, v: f64, stamp_s: f64) -> f32 {
    let s = if ty.is_float() { v } else { v * 1e-9 };
    match role {
        Role::AbsTime => (s - stamp_s) as f32,
        _ => s as f32,
    }
}

/// Parses the first `take` point lines of an ascii body into `buf` and checks the body has
/// exactly the header's number of point lines.
fn decode_ascii(
    path: &Path,
    h: &Header,
    body: &[u8],
    take: usize,
    buf: &mut [RawPoint],
    times: &mut [f32],
    stamp_s: f64,
) -> Result<()> {
    let text = std::str::from_utf8(body)
        .map_err(|e| Error::format(path, None, format!("ascii body is not text: {e}")))?;
    // Header lines: the body's first line number.
    let first_line = h.header_lines + 1;
    let slots: [Option<Slot>; 5] = [
        h.xyz[0],
        h.xyz[1],
        h.xyz[2],
        h.intensity,
        h.time.map(|(s, _)| s),
    ];
    let mut i = 0;
    for (k, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let lineno = first_line + k;
        if i >= h.points {
            return Err(Error::format(
                path,
                Some(lineno),
                format!("more point lines than the header's {} points", h.points),
            ));
        }
        if i < take {
            let mut vals = [0.0f64; 5];
            let mut n = 0;
            for (col, tok) in line.split_ascii_whitespace().enumerate() {
                n = col + 1;
                for (slot, v) in slots.iter().zip(vals.iter_mut()) {
                    if let Some(s) = slot
                        && s.column == col
                    {
                        *v = s.ty.parse(tok).ok_or_else(|| {
                            Error::format(
                                path,
                                Some(lineno),
                                format!("`{tok}` is not a {} value", s.ty.name()),
                            )
                        })?;
                    }
                }
            }
            if n != h.values_per_point {
                return Err(Error::format(
                    path,
                    Some(lineno),
                    format!("expected {} values, found {n}", h.values_per_point),
                ));
            }
            buf[i] = [
                vals[0] as f32,
                vals[1] as f32,
                vals[2] as f32,
                vals[3] as f32,
            ];
            if let Some((s, role)) = h.time {
                times[i] = to_offset(s.ty, role, vals[4], stamp_s);
            }
        }
        i += 1;
    }
    if i < h.points {
        return Err(Error::format(
            path,
            None,
            format!(
                "truncated body: {i} point lines, the header says {} points",
                h.points
            ),
        ));
    }
    Ok(())
}

impl Ty {
    fn name(self) -> &'static str {
        match self {
            Ty::I8 => "I 1",
            Ty::I16 => "I 2",
            Ty::I32 => "I 4",
            Ty::I64 => "I 8",
            Ty::U8 => "U 1",
            Ty::U16 => "U 2",
            Ty::U32 => "U 4",
            Ty::U64 => "U 8",
            Ty::F32 => "F 4",
            Ty::F64 => "F 8",
        }
    }
}

/// Moves the points with finite coordinates (and their times) to the front; returns
/// (kept, dropped).
fn compact(points: &mut [RawPoint], mut times: Option<&mut [f32]>) -> (usize, usize) {
    let mut kept = 0;
    for i in 0..points.len() {
        let p = points[i];
        if p[0].is_finite() && p[1].is_finite() && p[2].is_finite() {
            points[kept] = p;
            if let Some(t) = times.as_deref_mut() {
                t[kept] = t[i];
            }
            kept += 1;
        }
    }
    (kept, points.len() - kept)
}

/// Parses the header at the front of `bytes` into `h` (its field list reused).
fn parse_header(path: &Path, bytes: &[u8], h: &mut Header) -> Result<()> {
    let bad = |line: usize, msg: String| Error::format(path, Some(line), msg);
    h.fields.clear();
    let (mut width, mut height, mut points) = (None, None, None);
    // Line of the SIZE, TYPE and COUNT lines (0: not seen) and of FIELDS.
    let mut have = [0usize; 3];
    let mut fields_line = 0;
    let mut pos = 0;
    let mut lineno = 0;
    let data = loop {
        let Some(nl) = bytes[pos..].iter().position(|&c| c == b'\n').or_else(|| {
            // The DATA line of a file with an empty body may end the file.
            (bytes.len() < MAX_HEADER_BYTES && pos < bytes.len()).then_some(bytes.len() - pos)
        }) else {
            return Err(Error::format(
                path,
                None,
                if bytes.len() >= MAX_HEADER_BYTES {
                    format!("no DATA line in the first {MAX_HEADER_BYTES} bytes: not a PCD file")
                } else {
                    "no DATA line: not a PCD file (or its header is cut short)".to_string()
                },
            ));
        };
        let raw = &bytes[pos..pos + nl];
        pos = (pos + nl + 1).min(bytes.len());
        lineno += 1;
        let line = std::str::from_utf8(raw)
            .map_err(|_| bad(lineno, "header line is not text: not a PCD file".into()))?
            .trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut toks = line.split_ascii_whitespace();
        let key = toks.next().expect("a non-empty line has a token");
        match key {
            "FIELDS" | "COLUMNS" => {
                if !h.fields.is_empty() {
                    return Err(bad(lineno, format!("second {key} line")));
                }
                for name in toks {
                    let role = Role::of(name);
                    if role != Role::Skip && h.fields.iter().any(|f| f.role == role) {
                        return Err(bad(
                            lineno,
                            format!(
                                "field `{name}` given twice (or `time`, `t` and `timestamp` together)"
                            ),
                        ));
                    }
                    h.fields.push(Field {
                        role,
                        size: 0,
                        ty: None,
                        count: 1,
                    });
                }
                if h.fields.is_empty() {
                    return Err(bad(lineno, "FIELDS names no field".into()));
                }
                fields_line = lineno;
            }
            "SIZE" | "TYPE" | "COUNT" => {
                if h.fields.is_empty() {
                    return Err(bad(lineno, format!("{key} before FIELDS")));
                }
                let which = ["SIZE", "TYPE", "COUNT"]
                    .iter()
                    .position(|k| *k == key)
                    .unwrap();
                let mut n = 0;
                for (k, tok) in toks.enumerate() {
                    n = k + 1;
                    let Some(f) = h.fields.get_mut(k) else {
                        continue;
                    };
                    match which {
                        0 | 2 => {
                            let v: usize = tok.parse().map_err(|_| {
                                bad(lineno, format!("{key} `{tok}` is not a count"))
                            })?;
                            if which == 0 {
                                f.size = v;
                            } else {
                                if v == 0 {
                                    return Err(bad(
                                        lineno,
                                        "COUNT 0: a field needs at least one value".into(),
                                    ));
                                }
                                f.count = v;
                            }
                        }
                        _ => {
                            if !matches!(tok, "F" | "U" | "I") {
                                return Err(bad(lineno, format!("TYPE `{tok}` is not F, U or I")));
                            }
                            // The letter is kept as a size-less placeholder until both are known.
                            f.ty = Some(match tok {
                                "F" => Ty::F32,
                                "U" => Ty::U8,
                                _ => Ty::I8,
                            });
                        }
                    }
                }
                if n != h.fields.len() {
                    return Err(bad(
                        lineno,
                        format!("{key} has {n} values for {} fields", h.fields.len()),
                    ));
                }
                have[which] = lineno;
            }
            "WIDTH" | "HEIGHT" | "POINTS" => {
                let v = toks
                    .next()
                    .and_then(|t| t.parse::<usize>().ok())
                    .ok_or_else(|| bad(lineno, format!("{key} needs a count")))?;
                *match key {
                    "WIDTH" => &mut width,
                    "HEIGHT" => &mut height,
                    _ => &mut points,
                } = Some((v, lineno));
            }
            "DATA" => {
                let kind = toks.next().unwrap_or("");
                break kind.parse::<Format>().map_err(|_| {
                    bad(lineno, format!("unknown DATA kind `{kind}` (expected ascii, binary or binary_compressed)"))
                })?;
            }
            // VERSION and VIEWPOINT are not needed; PCL skips keys it does not know.
            _ => {}
        }
    };
    let data_line = lineno;
    h.header_lines = lineno;
    h.body = pos;
    h.data = data;
    if h.fields.is_empty() {
        return Err(bad(data_line, "no FIELDS line before DATA".into()));
    }
    for (k, key) in ["SIZE", "TYPE"].iter().enumerate() {
        if have[k] == 0 {
            return Err(bad(data_line, format!("no {key} line before DATA")));
        }
    }
    let (Some((w, _)), Some((hh, hline))) = (width, height) else {
        return Err(bad(
            data_line,
            "WIDTH and HEIGHT are required before DATA".into(),
        ));
    };
    let n = w
        .checked_mul(hh)
        .ok_or_else(|| bad(hline, format!("WIDTH {w} x HEIGHT {hh} overflows")))?;
    if let Some((p, pline)) = points
        && p != n
    {
        return Err(bad(
            pline,
            format!("POINTS {p} is not WIDTH {w} x HEIGHT {hh} = {n}"),
        ));
    }
    h.width = w;
    h.height = hh;
    h.points = n;
    let (mut offset, mut column) = (0usize, 0usize);
    h.xyz = [None; 3];
    h.intensity = None;
    h.time = None;
    for f in h.fields.iter_mut() {
        let letter = match f.ty {
            Some(Ty::F32) => "F",
            Some(Ty::U8) => "U",
            _ => "I",
        };
        let ty = Ty::of(letter, f.size).ok_or_else(|| {
            bad(
                have[0].max(have[1]),
                format!(
                    "a field of TYPE {letter} cannot have SIZE {} (F: 4 or 8; U, I: 1, 2, 4 or 8)",
                    f.size
                ),
            )
        })?;
        f.ty = Some(ty);
        let name = match f.role {
            Role::X => "x",
            Role::Y => "y",
            Role::Z => "z",
            Role::Intensity => "intensity",
            Role::RelTime | Role::AbsTime => "time",
            Role::Skip => "",
        };
        if f.role != Role::Skip && f.count != 1 {
            return Err(bad(
                have[2],
                format!("field `{name}` has COUNT {} (it must be 1)", f.count),
            ));
        }
        if matches!(f.role, Role::X | Role::Y | Role::Z) && !ty.is_float() {
            return Err(bad(
                have[1],
                format!(
                    "field `{name}` is {} (coordinates must be F 4 or F 8)",
                    ty.name()
                ),
            ));
        }
        let slot = Slot { ty, offset, column };
        match f.role {
            Role::X => h.xyz[0] = Some(slot),
            Role::Y => h.xyz[1] = Some(slot),
            Role::Z => h.xyz[2] = Some(slot),
            Role::Intensity => h.intensity = Some(slot),
            Role::RelTime | Role::AbsTime => h.time = Some((slot, f.role)),
            Role::Skip => {}
        }
        offset = f
            .size
            .checked_mul(f.count)
            .and_then(|b| b.checked_add(offset))
            .ok_or_else(|| bad(data_line, "record size overflows".into()))?;
        column = column
            .checked_add(f.count)
            .ok_or_else(|| bad(data_line, "value count overflows".into()))?;
    }
    if let Some(k) = h.xyz.iter().position(Option::is_none) {
        return Err(bad(
            fields_line,
            format!(
                "no `{}` field (x, y and z are required)",
                ["x", "y", "z"][k]
            ),
        ));
    }
    h.point_bytes = offset;
    h.values_per_point = column;
    h.timed = h.time.is_some();
    h.absolute_time = matches!(h.time, Some((_, Role::AbsTime)));
    Ok(())
}

/// Number of points the header of `path` gives (checked against the file's size).
pub fn pcd_len(path: &Path) -> Result<usize> {
    Ok(PcdReader::new().open(path)?.points)
}

/// Reads a PCD sweep into `buf` (see [`PcdReader::read_opened`]), with a reader of its own.
pub fn read_pcd_into(path: &Path, buf: &mut [RawPoint]) -> Result<BinStats> {
    PcdReader::new().read_into(path, buf, 0.0)
}

/// Reads a whole PCD sweep into a new vector (convenience for tools and tests).
pub fn read_pcd(path: &Path) -> Result<(Vec<RawPoint>, BinStats)> {
    let mut r = PcdReader::new();
    let n = r.open(path)?.points;
    let mut buf = vec![[0.0f32; 4]; n];
    let stats = r.read_opened(path, &mut buf, 0.0)?;
    buf.truncate(stats.kept);
    Ok((buf, stats))
}

/// Writes `points` as PCD (fields `x y z intensity`, `F 4`).
pub fn write_pcd(path: &Path, points: &[RawPoint], format: Format) -> Result<()> {
    write_pcd_timed(path, points, None, format)
}

/// Writes `points` as PCD, with a `time` field (`F 4`, s from the sweep's stamp) when
/// `times` is given (one per point). Ascii values are printed in the shortest form that
/// reads back to the same `f32`.
pub fn write_pcd_timed(
    path: &Path,
    points: &[RawPoint],
    times: Option<&[f32]>,
    format: Format,
) -> Result<()> {
    if let Some(t) = times
        && t.len() != points.len()
    {
        return Err(Error::Input(format!(
            "{}: {} times for {} points",
            path.display(),
            t.len(),
            points.len()
        )));
    }
    let n = points.len();
    let nf = if times.is_some() { 5 } else { 4 };
    let (fields, sizes, types, counts) = if times.is_some() {
        (
            "x y z intensity time",
            "4 4 4 4 4",
            "F F F F F",
            "1 1 1 1 1",
        )
    } else {
        ("x y z intensity", "4 4 4 4", "F F F F", "1 1 1 1")
    };
    let mut out = format!(
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS {fields}\nSIZE {sizes}\n\
         TYPE {types}\nCOUNT {counts}\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\n\
         DATA {}\n",
        format.as_str()
    )
    .into_bytes();
    let value = |i: usize, k: usize| {
        if k < 4 {
            points[i][k]
        } else {
            times.unwrap()[i]
        }
    };
    match format {
        Format::Ascii => {
            for i in 0..n {
                for k in 0..nf {
                    if k > 0 {
                        out.push(b' ');
                    }
                    write!(out, "{}", value(i, k)).expect("writing to a Vec cannot fail");
                }
                out.push(b'\n');
            }
        }
        Format::Binary => {
            out.reserve(n * nf * 4);
            for i in 0..n {
                for k in 0..nf {
                    out.extend_from_slice(&value(i, k).to_le_bytes());
                }
            }
        }
        Format::BinaryCompressed => {
            let mut raw = Vec::with_capacity(n * nf * 4);
            for k in 0..nf {
                for i in 0..n {
                    raw.extend_from_slice(&value(i, k).to_le_bytes());
                }
            }
            let mut packed = Vec::with_capacity(raw.len() / 2 + 64);
            lzf_compress(&raw, &mut packed);
            let size = |v: usize| {
                u32::try_from(v).map_err(|_| {
                    Error::Input(format!(
                        "{}: {v} bytes do not fit binary_compressed's 32-bit sizes",
                        path.display()
                    ))
                })
            };
            out.extend_from_slice(&size(packed.len())?.to_le_bytes());
            out.extend_from_slice(&size(raw.len())?.to_le_bytes());
            out.extend_from_slice(&packed);
        }
    }
    std::fs::write(path, out).map_err(|e| Error::io(path, e))
}

/// Decompresses an LZF stream (liblzf's format, as PCL writes it) into exactly `out`.
/// A control byte below 32 starts a run of that many plus one literal bytes; any other
/// is a back-reference: length in its top 3 bits (7: plus the next byte) plus 2, distance
/// in its low 5 bits and the next byte, plus 1.
pub fn lzf_decompress(input: &[u8], out: &mut [u8]) -> std::result::Result<(), String> {
    let (mut ip, mut op) = (0usize, 0usize);
    let short = |what: &str| format!("LZF stream ends inside {what}: corrupt");
    while ip < input.len() {
        let ctrl = input[ip] as usize;
        ip += 1;
        if ctrl < 32 {
            let len = ctrl + 1;
            if ip + len > input.len() {
                return Err(short("a literal run"));
            }
            if op + len > out.len() {
                return Err(format!(
                    "LZF stream decodes to more than the {} bytes expected: corrupt",
                    out.len()
                ));
            }
            out[op..op + len].copy_from_slice(&input[ip..ip + len]);
            ip += len;
            op += len;
        } else {
            let mut len = ctrl >> 5;
            if len == 7 {
                len += *input.get(ip).ok_or_else(|| short("a back-reference"))? as usize;
                ip += 1;
            }
            len += 2;
            let dist = ((ctrl & 0x1f) << 8)
                + *input.get(ip).ok_or_else(|| short("a back-reference"))? as usize
                + 1;
            ip += 1;
            if dist > op {
                return Err(format!(
                    "LZF back-reference {dist} bytes back at output byte {op}: corrupt"
                ));
            }
            if op + len > out.len() {
                return Err(format!(
                    "LZF stream decodes to more than the {} bytes expected: corrupt",
                    out.len()
                ));
            }
            // Byte by byte: a reference may overlap the bytes it produces (a run).
            for k in 0..len {
                out[op + k] = out[op - dist + k];
            }
            op += len;
        }
    }
    if op != out.len() {
        return Err(format!(
            "LZF stream decodes to {op} bytes, {} expected: corrupt or truncated",
            out.len()
        ));
    }
    Ok(())
}

/// Compresses `input` as an LZF stream (appended to `out`) that [`lzf_decompress`] and
/// liblzf read: a hash of the next 3 bytes finds an earlier occurrence within 8 KiB, a match
/// of 3 to 264 bytes becomes a back-reference, the rest literal runs of up to 32 bytes.
pub fn lzf_compress(input: &[u8], out: &mut Vec<u8>) {
    const HLOG: u32 = 14;
    const MAX_DIST: usize = 1 << 13;
    const MAX_LEN: usize = 264;
    let mut table = vec![0usize; 1 << HLOG];
    let hash = |b: &[u8]| {
        let v = (b[0] as u32) << 16 | (b[1] as u32) << 8 | b[2] as u32;
        (v.wrapping_mul(2_654_435_761) >> (32 - HLOG)) as usize
    };
    let literals = |lit: &[u8], out: &mut Vec<u8>| {
        for run in lit.chunks(32) {
            out.push((run.len() - 1) as u8);
            out.extend_from_slice(run);
        }
    };
    let n = input.len();
    let (mut i, mut lit_start) = (0usize, 0usize);
    while i + 3 <= n {
        let h = hash(&input[i..]);
        let cand = table[h];
        table[h] = i + 1;
        if cand > 0 {
            let r = cand - 1;
            let dist = i - r;
            if dist <= MAX_DIST && input[r..r + 3] == input[i..i + 3] {
                let max = (n - i).min(MAX_LEN);
                let mut len = 3;
                while len < max && input[r + len] == input[i + len] {
                    len += 1;
                }
                literals(&input[lit_start..i], out);
                let (l, d) = (len - 2, dist - 1);
                if l < 7 {
                    out.push((l << 5 | d >> 8) as u8);
                } else {
                    out.push((7 << 5 | d >> 8) as u8);
                    out.push((l - 7) as u8);
                }
                out.push((d & 0xff) as u8);
                i += len;
                lit_start = i;
                continue;
            }
        }
        i += 1;
    }
    literals(&input[lit_start..], out);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn roundtrip(data: &[u8]) {
        let mut packed = Vec::new();
        lzf_compress(data, &mut packed);
        let mut back = vec![0u8; data.len()];
        lzf_decompress(&packed, &mut back).unwrap();
        assert_eq!(back, data);
    }

    #[test]
    fn lzf_round_trips_runs_repeats_and_noise() {
        roundtrip(&[]);
        roundtrip(&[7]);
        roundtrip(&[1, 2]);
        roundtrip(&[0u8; 10_000]);
        let pattern: Vec<u8> = (0..50_000u32).map(|i| (i % 251) as u8).collect();
        roundtrip(&pattern);
        let mut x = 0x1234_5678u32;
        let noise: Vec<u8> = (0..20_000)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 17;
                x ^= x << 5;
                (x >> 24) as u8
            })
            .collect();
        roundtrip(&noise);
        // Repeats farther apart than the 8 KiB window and longer than one reference.
        let mut far = noise[..9000].to_vec();
        far.extend_from_slice(&noise[..9000]);
        roundtrip(&far);
    }

    #[test]
    fn lzf_compresses_repetitive_data() {
        let mut packed = Vec::new();
        lzf_compress(&[5u8; 100_000], &mut packed);
        assert!(packed.len() < 100_000 / 50, "{}", packed.len());
    }

    #[test]
    fn liblzf_stream_decodes() {
        // "abcabcabcabc" as liblzf encodes it: a run of 3 literals, then a 9-byte reference
        // 3 bytes back (length field 7 + extension 0, distance - 1 = 2).
        let stream = [2, b'a', b'b', b'c', (7 << 5) as u8, 0, 2];
        let mut out = [0u8; 12];
        lzf_decompress(&stream, &mut out).unwrap();
        assert_eq!(&out, b"abcabcabcabc");
    }

    #[test]
    fn corrupt_lzf_streams_are_errors() {
        let mut out = [0u8; 8];
        // A reference before the start of the output.
        let e = lzf_decompress(&[1 << 5, 0], &mut out).unwrap_err();
        assert!(e.contains("back-reference"), "{e}");
        // A literal run past the end of the stream.
        let e = lzf_decompress(&[5, 1, 2], &mut out).unwrap_err();
        assert!(e.contains("literal run"), "{e}");
        // Too little output.
        let e = lzf_decompress(&[1, 1, 2], &mut out).unwrap_err();
        assert!(e.contains("2 bytes, 8 expected"), "{e}");
        // Too much output.
        let e = lzf_decompress(&[9, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0], &mut out).unwrap_err();
        assert!(e.contains("more than the 8"), "{e}");
        // A reference cut short.
        let e = lzf_decompress(&[0, 1, 7 << 5], &mut out).unwrap_err();
        assert!(e.contains("ends inside a back-reference"), "{e}");
    }

    #[test]
    fn format_names_round_trip() {
        for f in [Format::Ascii, Format::Binary, Format::BinaryCompressed] {
            assert_eq!(f.as_str().parse::<Format>().unwrap(), f);
        }
        assert!("binary_lz4".parse::<Format>().is_err());
    }
}
