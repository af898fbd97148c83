//! The ROS 2 messages houghlo reads and writes, decoded from and encoded to CDR by hand:
//! `sensor_msgs/msg/PointCloud2` (any field layout), `geometry_msgs/msg/PoseStamped`,
//! `nav_msgs/msg/Odometry` and `tf2_msgs/msg/TFMessage`, with their `ros2msg` schema texts.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};

use super::cdr::{self, CdrResult};
use crate::RawPoint;

/// The schema name of a point cloud message.
pub const POINT_CLOUD2: &str = "sensor_msgs/msg/PointCloud2";
/// The schema name of a stamped pose message.
pub const POSE_STAMPED: &str = "geometry_msgs/msg/PoseStamped";
/// The schema name of an odometry message.
pub const ODOMETRY: &str = "nav_msgs/msg/Odometry";
/// The schema name of a transform (tf) message.
pub const TF_MESSAGE: &str = "tf2_msgs/msg/TFMessage";

/// `sensor_msgs/PointField` datatypes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Datatype {
    /// `INT8`.
    I8 = 1,
    /// `UINT8`.
    U8 = 2,
    /// `INT16`.
    I16 = 3,
    /// `UINT16`.
    U16 = 4,
    /// `INT32`.
    I32 = 5,
    /// `UINT32`.
    U32 = 6,
    /// `FLOAT32`.
    F32 = 7,
    /// `FLOAT64`.
    F64 = 8,
}

impl Datatype {
    /// The datatype of a `PointField.datatype` code, `None` for an unknown code.
    pub fn from_code(c: u8) -> Option<Datatype> {
        use Datatype::*;
        Some(match c {
            1 => I8,
            2 => U8,
            3 => I16,
            4 => U16,
            5 => I32,
            6 => U32,
            7 => F32,
            8 => F64,
            _ => return None,
        })
    }
    /// Bytes of one value of this type.
    pub fn size(self) -> usize {
        use Datatype::*;
        match self {
            I8 | U8 => 1,
            I16 | U16 => 2,
            I32 | U32 | F32 => 4,
            F64 => 8,
        }
    }
}

/// One field of a point: where it lies in the point and its type.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Field {
    /// Byte offset of the field within a point's record.
    pub offset: usize,
    /// The field's value type.
    pub datatype: Datatype,
}

/// What a per-point time field holds, by the name its driver gives it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TimeField {
    /// `time`: seconds from the header stamp (ROS 2 velodyne driver, FLOAT32).
    Seconds,
    /// `t`: nanoseconds from the header stamp (Ouster driver, UINT32).
    Nanos,
    /// `timestamp`: absolute seconds (Hesai driver, FLOAT64): the stamp is subtracted.
    AbsoluteSeconds,
    /// `offset_time`: nanoseconds from the header stamp (Livox driver, UINT32).
    OffsetNanos,
}

impl TimeField {
    /// The field names in the order they are looked for.
    pub const NAMES: [(&'static str, TimeField); 4] = [
        ("time", TimeField::Seconds),
        ("t", TimeField::Nanos),
        ("timestamp", TimeField::AbsoluteSeconds),
        ("offset_time", TimeField::OffsetNanos),
    ];
    /// The field name a driver gives this kind of time.
    pub fn name(self) -> &'static str {
        Self::NAMES
            .iter()
            .find(|(_, t)| *t == self)
            .map(|(n, _)| *n)
            .expect("every kind is named")
    }
}

/// The fields houghlo uses, resolved from a cloud's `PointField` list.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Layout {
    /// The `x` coordinate (m).
    pub x: Field,
    /// The `y` coordinate (m).
    pub y: Field,
    /// The `z` coordinate (m).
    pub z: Field,
    /// `intensity`, else `reflectivity`; 0 when neither is there.
    pub intensity: Option<Field>,
    /// The per-point time field and what it holds, `None` when the cloud has none.
    pub time: Option<(Field, TimeField)>,
}

/// A decoded `PointCloud2` header and layout; the point data borrowed in place.
#[derive(Clone, Copy, Debug)]
pub struct Cloud<'a> {
    /// The header stamp (ns since the epoch).
    pub stamp_ns: u64,
    /// The header's frame id.
    pub frame_id: &'a str,
    /// Rows of the cloud (1 for an unorganised cloud).
    pub height: usize,
    /// Points per row.
    pub width: usize,
    /// Where the fields houghlo uses lie in a point.
    pub layout: Layout,
    /// Whether the point data is big-endian.
    pub big_endian: bool,
    /// Bytes of one point's record.
    pub point_step: usize,
    /// Bytes of one row.
    pub row_step: usize,
    /// The point data, borrowed from the message.
    pub data: &'a [u8],
}

/// A ROS `builtin_interfaces/Time` as ns since the epoch (negative times are refused).
fn stamp(r: &mut cdr::Reader) -> CdrResult<u64> {
    let sec = r.i32("header.stamp.sec")?;
    let nsec = r.u32("header.stamp.nanosec")?;
    if sec < 0 || nsec >= 1_000_000_000 {
        return Err(format!(
            "header.stamp {sec} s {nsec} ns is not a valid time"
        ));
    }
    Ok(sec as u64 * 1_000_000_000 + nsec as u64)
}

/// The `header.stamp` (ns) of a stamped message, without decoding the rest.
pub fn header_stamp(msg: &[u8]) -> CdrResult<u64> {
    stamp(&mut cdr::Reader::new(msg)?)
}

fn header<'a>(r: &mut cdr::Reader<'a>) -> CdrResult<(u64, &'a str)> {
    let s = stamp(r)?;
    Ok((s, r.string("header.frame_id")?))
}

impl<'a> Cloud<'a> {
    /// Decodes a CDR `PointCloud2` and checks everything the point loop relies on: x, y, z
    /// present and numeric, every used field inside `point_step`, `row_step` holding a row,
    /// and `data` holding every point, before any point is read.
    pub fn parse(msg: &'a [u8]) -> CdrResult<Cloud<'a>> {
        let mut r = cdr::Reader::new(msg)?;
        let (stamp_ns, frame_id) = header(&mut r)?;
        let height = r.u32("height")? as usize;
        let width = r.u32("width")? as usize;
        let n_fields = r.seq_len(13, "fields")?;
        let (mut x, mut y, mut z, mut intensity, mut reflectivity) = (None, None, None, None, None);
        let mut time: Option<(Field, TimeField)> = None;
        for _ in 0..n_fields {
            let name = r.string("fields.name")?;
            let offset = r.u32("fields.offset")? as usize;
            let code = r.u8("fields.datatype")?;
            let count = r.u32("fields.count")?;
            let used = matches!(name, "x" | "y" | "z" | "intensity" | "reflectivity")
                || TimeField::NAMES.iter().any(|(n, _)| *n == name);
            if !used {
                continue;
            }
            let Some(datatype) = Datatype::from_code(code) else {
                return Err(format!("field {name} has unknown datatype {code}"));
            };
            if count == 0 {
                return Err(format!("field {name} has count 0"));
            }
            let f = Some(Field { offset, datatype });
            match name {
                "x" => x = f,
                "y" => y = f,
                "z" => z = f,
                "intensity" => intensity = f,
                "reflectivity" => reflectivity = f,
                _ => {
                    let (_, kind) = *TimeField::NAMES
                        .iter()
                        .find(|(n, _)| *n == name)
                        .expect("a time name");
                    let rank = |k: TimeField| TimeField::NAMES.iter().position(|(_, t)| *t == k);
                    if time.is_none_or(|(_, t)| rank(kind) < rank(t)) {
                        time = Some((Field { offset, datatype }, kind));
                    }
                }
            }
        }
        let big_endian = r.bool("is_bigendian")?;
        let point_step = r.u32("point_step")? as usize;
        let row_step = r.u32("row_step")? as usize;
        let data = r.bytes("data")?;
        let (Some(x), Some(y), Some(z)) = (x, y, z) else {
            return Err("no x, y and z fields".into());
        };
        let layout = Layout {
            x,
            y,
            z,
            intensity: intensity.or(reflectivity),
            time,
        };
        let used = [Some(("x", x)), Some(("y", y)), Some(("z", z))]
            .into_iter()
            .chain([layout.intensity.map(|f| ("intensity", f))])
            .chain([layout.time.map(|(f, k)| (k.name(), f))])
            .flatten();
        for (name, f) in used {
            if f.offset + f.datatype.size() > point_step {
                return Err(format!(
                    "field {name} at offset {} ({} bytes) lies past point_step {point_step}",
                    f.offset,
                    f.datatype.size()
                ));
            }
        }
        if height > 1 && row_step < width.saturating_mul(point_step) {
            return Err(format!(
                "row_step {row_step} is shorter than width*point_step = {width}*{point_step}"
            ));
        }
        // The last row needs only its points, not a whole row_step.
        let need = match height {
            0 => Some(0),
            h => (h - 1).checked_mul(row_step).and_then(|rows| {
                width
                    .checked_mul(point_step)
                    .and_then(|w| rows.checked_add(w))
            }),
        };
        match need {
            Some(n) if n <= data.len() => {}
            _ => {
                let need = need.map_or("more than 2^64".to_string(), |n| n.to_string());
                return Err(if height <= 1 || row_step == width * point_step {
                    format!(
                        "data holds {} bytes, width*height*point_step needs {need}",
                        data.len()
                    )
                } else {
                    format!(
                        "data holds {} bytes, {height} rows of row_step {row_step} need {need}",
                        data.len()
                    )
                });
            }
        }
        Ok(Cloud {
            stamp_ns,
            frame_id,
            height,
            width,
            layout,
            big_endian,
            point_step,
            row_step,
            data,
        })
    }

    /// Points in the cloud (width x height), including non-finite ones.
    pub fn len(&self) -> usize {
        self.width * self.height
    }
    /// Whether the cloud has no points.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn at(&self, point: usize, f: Field) -> f64 {
        let o = point + f.offset;
        macro_rules! num {
            ($t:ty, $n:literal) => {{
                let b: [u8; $n] = self.data[o..o + $n].try_into().expect("bounds checked");
                if self.big_endian {
                    <$t>::from_be_bytes(b) as f64
                } else {
                    <$t>::from_le_bytes(b) as f64
                }
            }};
        }
        match f.datatype {
            Datatype::I8 => self.data[o] as i8 as f64,
            Datatype::U8 => self.data[o] as f64,
            Datatype::I16 => num!(i16, 2),
            Datatype::U16 => num!(u16, 2),
            Datatype::I32 => num!(i32, 4),
            Datatype::U32 => num!(u32, 4),
            Datatype::F32 => num!(f32, 4),
            Datatype::F64 => num!(f64, 8),
        }
    }

    /// Byte offsets of the points in row-major order.
    fn offsets(&self) -> impl Iterator<Item = usize> + '_ {
        (0..self.height).flat_map(move |r| {
            (0..self.width).map(move |c| r * self.row_step + c * self.point_step)
        })
    }

    fn finite_xyz(&self, o: usize) -> Option<[f32; 3]> {
        let l = &self.layout;
        let p = [
            self.at(o, l.x) as f32,
            self.at(o, l.y) as f32,
            self.at(o, l.z) as f32,
        ];
        p.iter().all(|v| v.is_finite()).then_some(p)
    }

    /// Writes the finite points (x, y, z, intensity) to the front of `out`, in row-major
    /// order; returns (written, non-finite dropped, finite ones that did not fit).
    pub fn points_into(&self, out: &mut [RawPoint]) -> (usize, usize, usize) {
        let (mut n, mut dropped, mut over) = (0, 0, 0);
        for o in self.offsets() {
            let Some([x, y, z]) = self.finite_xyz(o) else {
                dropped += 1;
                continue;
            };
            if n == out.len() {
                over += 1;
                continue;
            }
            let i = self.layout.intensity.map_or(0.0, |f| self.at(o, f) as f32);
            out[n] = [x, y, z, i];
            n += 1;
        }
        (n, dropped, over)
    }

    /// Per-point time (s from the stamp) of each point [`points_into`](Self::points_into)
    /// keeps, to the front of `out`; `None` without a time field.
    pub fn times_into(&self, out: &mut [f32]) -> Option<usize> {
        let (f, kind) = self.layout.time?;
        let stamp_s = self.stamp_ns as f64 * 1e-9;
        let mut n = 0;
        for o in self.offsets() {
            if n == out.len() {
                break;
            }
            if self.finite_xyz(o).is_none() {
                continue;
            }
            let v = self.at(o, f);
            out[n] = match kind {
                TimeField::Seconds => v,
                TimeField::Nanos | TimeField::OffsetNanos => v * 1e-9,
                TimeField::AbsoluteSeconds => v - stamp_s,
            } as f32;
            n += 1;
        }
        Some(n)
    }
}

/// The stamp of a `PoseStamped` or `Odometry` and its pose.
pub fn parse_pose(schema: &str, msg: &[u8]) -> CdrResult<(u64, Isometry3<f64>)> {
    let mut r = cdr::Reader::new(msg)?;
    let (stamp_ns, _) = header(&mut r)?;
    match schema {
        POSE_STAMPED => {}
        ODOMETRY => {
            r.string("child_frame_id")?;
        }
        other => return Err(format!("{other} is not {POSE_STAMPED} or {ODOMETRY}")),
    }
    let mut v = [0.0; 7];
    for x in v.iter_mut() {
        *x = r.f64("pose")?;
    }
    let q = Quaternion::new(v[6], v[3], v[4], v[5]);
    if !(q.norm() > 0.5 && v.iter().all(|x| x.is_finite())) {
        return Err(format!("pose {v:?} is not finite with a unit quaternion"));
    }
    let pose = Isometry3::from_parts(
        Translation3::new(v[0], v[1], v[2]),
        UnitQuaternion::from_quaternion(q),
    );
    Ok((stamp_ns, pose))
}

fn put_stamp(w: &mut cdr::Writer, stamp_ns: u64, frame_id: &str) {
    w.i32((stamp_ns / 1_000_000_000) as i32);
    w.u32((stamp_ns % 1_000_000_000) as u32);
    w.string(frame_id);
}

fn put_pose(w: &mut cdr::Writer, pose: &Isometry3<f64>) {
    let t = pose.translation.vector;
    let q = pose.rotation.quaternion();
    for v in [t.x, t.y, t.z, q.i, q.j, q.k, q.w] {
        w.f64(v);
    }
}

/// Encodes a `PoseStamped` into `buf`.
pub fn pose_stamped(buf: &mut Vec<u8>, stamp_ns: u64, frame_id: &str, pose: &Isometry3<f64>) {
    let mut w = cdr::Writer::new(buf, false);
    put_stamp(&mut w, stamp_ns, frame_id);
    put_pose(&mut w, pose);
}

/// Encodes an `Odometry` (pose of `child` in `frame_id`, twist in `child`, covariances 0:
/// unknown) into `buf`.
pub fn odometry(
    buf: &mut Vec<u8>,
    stamp_ns: u64,
    frame_id: &str,
    child: &str,
    pose: &Isometry3<f64>,
    linear: [f64; 3],
    angular: [f64; 3],
) {
    let mut w = cdr::Writer::new(buf, false);
    put_stamp(&mut w, stamp_ns, frame_id);
    w.string(child);
    put_pose(&mut w, pose);
    for _ in 0..36 {
        w.f64(0.0);
    }
    for v in linear.into_iter().chain(angular) {
        w.f64(v);
    }
    for _ in 0..36 {
        w.f64(0.0);
    }
}

/// Encodes a `TFMessage` with one transform (`child` in `frame_id`) into `buf`.
pub fn tf_message(
    buf: &mut Vec<u8>,
    stamp_ns: u64,
    frame_id: &str,
    child: &str,
    pose: &Isometry3<f64>,
) {
    let mut w = cdr::Writer::new(buf, false);
    w.u32(1);
    put_stamp(&mut w, stamp_ns, frame_id);
    w.string(child);
    put_pose(&mut w, pose);
}

/// A field of a cloud to encode: name, offset, datatype.
pub type FieldSpec<'a> = (&'a str, usize, Datatype);

/// Encodes a `PointCloud2` of `height` rows of `width` points with the given fields;
/// `fill(data)` writes the point bytes (`row_step * height` of them, zeroed).
#[allow(clippy::too_many_arguments)]
pub fn point_cloud2(
    buf: &mut Vec<u8>,
    stamp_ns: u64,
    frame_id: &str,
    (height, width): (usize, usize),
    fields: &[FieldSpec],
    big_endian: bool,
    (point_step, row_step): (usize, usize),
    fill: impl FnOnce(&mut [u8]),
) {
    let mut w = cdr::Writer::new(buf, big_endian);
    put_stamp(&mut w, stamp_ns, frame_id);
    w.u32(height as u32);
    w.u32(width as u32);
    w.u32(fields.len() as u32);
    for &(name, offset, dt) in fields {
        w.string(name);
        w.u32(offset as u32);
        w.u8(dt as u8);
        w.u32(1);
    }
    w.bool(big_endian);
    w.u32(point_step as u32);
    w.u32(row_step as u32);
    fill(w.bytes(row_step * height));
    w.bool(false);
}

const SEP: &str =
    "================================================================================\n";

const HEADER: &str = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n";
const TIME: &str = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n";
const POSE: &str = "MSG: geometry_msgs/Pose\nPoint position\nQuaternion orientation\n";
const POINT: &str = "MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n";
const QUAT: &str =
    "MSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n";
const VECTOR3: &str = "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n";

/// The `ros2msg` schema text of one of the four messages (its definition, then each
/// message it uses after a separator line, as rosbag2 writes them).
pub fn schema(name: &str) -> Option<String> {
    let parts: &[&str] = match name {
        POINT_CLOUD2 => &[
            "std_msgs/Header header\nuint32 height\nuint32 width\nPointField[] fields\n\
             bool    is_bigendian\nuint32  point_step\nuint32  row_step\nuint8[] data\n\
             bool is_dense\n",
            HEADER,
            TIME,
            "MSG: sensor_msgs/PointField\nuint8 INT8    = 1\nuint8 UINT8   = 2\n\
             uint8 INT16   = 3\nuint8 UINT16  = 4\nuint8 INT32   = 5\nuint8 UINT32  = 6\n\
             uint8 FLOAT32 = 7\nuint8 FLOAT64 = 8\nstring name\nuint32 offset\n\
             uint8  datatype\nuint32 count\n",
        ],
        POSE_STAMPED => &[
            "std_msgs/Header header\nPose pose\n",
            HEADER,
            TIME,
            POSE,
            POINT,
            QUAT,
        ],
        ODOMETRY => &[
            "std_msgs/Header header\nstring child_frame_id\n\
             geometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist\n",
            HEADER,
            TIME,
            "MSG: geometry_msgs/PoseWithCovariance\nPose pose\nfloat64[36] covariance\n",
            POSE,
            POINT,
            QUAT,
            "MSG: geometry_msgs/TwistWithCovariance\nTwist twist\nfloat64[36] covariance\n",
            "MSG: geometry_msgs/Twist\nVector3  linear\nVector3  angular\n",
            VECTOR3,
        ],
        TF_MESSAGE => &[
            "geometry_msgs/TransformStamped[] transforms\n",
            "MSG: geometry_msgs/TransformStamped\nstd_msgs/Header header\n\
             string child_frame_id\nTransform transform\n",
            HEADER,
            TIME,
            "MSG: geometry_msgs/Transform\nVector3 translation\nQuaternion rotation\n",
            VECTOR3,
            QUAT,
        ],
        _ => return None,
    };
    Some(parts.join(SEP))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn put(b: &mut [u8], at: usize, v: &[u8]) {
        b[at..at + v.len()].copy_from_slice(v);
    }

    /// Three points, the middle one NaN, in a 2x2 organised cloud with a padded row and
    /// f64 xyz, u16 reflectivity and Ouster's u32 ns `t`, in either byte order.
    fn organised(big_endian: bool) -> Vec<u8> {
        use Datatype::*;
        let fields = [
            ("x", 0, F64),
            ("y", 8, F64),
            ("z", 16, F64),
            ("reflectivity", 24, U16),
            ("t", 28, U32),
        ];
        let pts = [
            [1.0, 2.0, 3.0, 10.0, 1_000_000.0],
            [f64::NAN, 0.0, 0.0, 0.0, 0.0],
            [-1.0, 0.5, 9.0, 20.0, 50_000_000.0],
            [4.0, 4.0, 4.0, 30.0, 99_000_000.0],
        ];
        let mut buf = Vec::new();
        point_cloud2(
            &mut buf,
            5_000_000_123,
            "os_lidar",
            (2, 2),
            &fields,
            big_endian,
            (40, 96),
            |d| {
                for (k, p) in pts.iter().enumerate() {
                    let o = (k / 2) * 96 + (k % 2) * 40;
                    for (j, v) in p[..3].iter().enumerate() {
                        let b = if big_endian {
                            v.to_be_bytes()
                        } else {
                            v.to_le_bytes()
                        };
                        put(d, o + 8 * j, &b);
                    }
                    let r = p[3] as u16;
                    put(
                        d,
                        o + 24,
                        &if big_endian {
                            r.to_be_bytes()
                        } else {
                            r.to_le_bytes()
                        },
                    );
                    let t = p[4] as u32;
                    put(
                        d,
                        o + 28,
                        &if big_endian {
                            t.to_be_bytes()
                        } else {
                            t.to_le_bytes()
                        },
                    );
                }
            },
        );
        buf
    }

    #[test]
    fn organised_f64_padded_clouds_decode_in_both_byte_orders() {
        for be in [false, true] {
            let msg = organised(be);
            let c = Cloud::parse(&msg).unwrap();
            assert_eq!((c.height, c.width, c.len()), (2, 2, 4));
            assert_eq!(
                (c.stamp_ns, c.frame_id, c.big_endian),
                (5_000_000_123, "os_lidar", be)
            );
            assert_eq!(c.layout.time.unwrap().1, TimeField::Nanos);
            let mut pts = [[0.0f32; 4]; 4];
            assert_eq!(c.points_into(&mut pts), (3, 1, 0));
            assert_eq!(pts[0], [1.0, 2.0, 3.0, 10.0]);
            assert_eq!(pts[1], [-1.0, 0.5, 9.0, 20.0]);
            assert_eq!(pts[2], [4.0, 4.0, 4.0, 30.0]);
            let mut t = [0.0f32; 4];
            assert_eq!(c.times_into(&mut t), Some(3));
            assert_eq!(t[..3], [0.001, 0.05, 0.099]);
            // A buffer too small keeps the first points and counts the rest.
            let mut small = [[0.0f32; 4]; 2];
            assert_eq!(c.points_into(&mut small), (2, 1, 1));
        }
    }

    #[test]
    fn hesai_absolute_times_are_made_relative_to_the_stamp() {
        use Datatype::*;
        let mut buf = Vec::new();
        let stamp = 1_700_000_000_500_000_000u64;
        let fields = [
            ("x", 0, F32),
            ("y", 4, F32),
            ("z", 8, F32),
            ("timestamp", 16, F64),
        ];
        point_cloud2(
            &mut buf,
            stamp,
            "hesai",
            (1, 1),
            &fields,
            false,
            (24, 24),
            |d| {
                put(d, 0, &1.0f32.to_le_bytes());
                put(d, 16, &(1_700_000_000.45f64).to_le_bytes());
            },
        );
        let c = Cloud::parse(&buf).unwrap();
        assert_eq!(c.layout.intensity, None);
        let mut t = [0.0f32; 1];
        c.times_into(&mut t).unwrap();
        assert!((t[0] + 0.05).abs() < 1e-6, "{}", t[0]);
        let mut p = [[9.0f32; 4]; 1];
        c.points_into(&mut p);
        assert_eq!(p[0], [1.0, 0.0, 0.0, 0.0], "no intensity field: 0");
    }

    #[test]
    fn bad_clouds_say_why() {
        use Datatype::*;
        let xyz = [("x", 0, F32), ("y", 4, F32), ("z", 8, F32)];
        let cloud = |fields: &[FieldSpec], step: usize, width: usize, data: usize| {
            let mut buf = Vec::new();
            point_cloud2(
                &mut buf,
                0,
                "f",
                (1, width),
                fields,
                false,
                (step, data),
                |_| {},
            );
            Cloud::parse(&buf).err().unwrap()
        };
        let e = cloud(&xyz, 12, 100, 1000);
        assert_eq!(
            e,
            "data holds 1000 bytes, width*height*point_step needs 1200"
        );
        let e = cloud(&xyz[..2], 12, 1, 12);
        assert_eq!(e, "no x, y and z fields");
        let e = cloud(&xyz, 10, 1, 12);
        assert!(
            e.contains("field z at offset 8 (4 bytes) lies past point_step 10"),
            "{e}"
        );
        let mut msg = organised(false);
        msg.truncate(msg.len() - 30);
        let e = Cloud::parse(&msg).err().unwrap();
        assert!(e.contains("inside data"), "{e}");
    }

    #[test]
    fn poses_round_trip_through_pose_stamped_and_odometry() {
        let pose = Isometry3::from_parts(
            Translation3::new(1.0, -2.0, 3.5),
            UnitQuaternion::from_euler_angles(0.1, -0.2, 0.3),
        );
        let mut buf = Vec::new();
        pose_stamped(&mut buf, 42, "map", &pose);
        let (s, p) = parse_pose(POSE_STAMPED, &buf).unwrap();
        assert_eq!(s, 42);
        assert!((p.to_homogeneous() - pose.to_homogeneous()).norm() < 1e-12);
        odometry(
            &mut buf,
            43,
            "odom",
            "velodyne",
            &pose,
            [1.0, 0.0, 0.0],
            [0.0; 3],
        );
        let (s, p) = parse_pose(ODOMETRY, &buf).unwrap();
        assert_eq!(s, 43);
        assert!((p.to_homogeneous() - pose.to_homogeneous()).norm() < 1e-12);
        assert!(parse_pose(POINT_CLOUD2, &buf).is_err());
        for name in [POINT_CLOUD2, POSE_STAMPED, ODOMETRY, TF_MESSAGE] {
            assert!(
                schema(name)
                    .unwrap()
                    .contains("builtin_interfaces/Time stamp")
            );
        }
    }
}
