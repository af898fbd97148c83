//! Minimal PLY point reader (`houghlo register` input besides KITTI `.bin`): the `vertex`
//! element's `x`, `y`, `z` (float or double) and, when present, `intensity` /
//! `reflectance`; `ascii` and `binary_little_endian` formats. Points at exactly (0, 0, 0)
//! (no return) are skipped. Anything else (big-endian, a vertex element that is not the
//! first element, list properties in the vertex element) is a clear error naming the file.

use std::io::Read;
use std::path::Path;

use crate::RawPoint;
use crate::error::{Error, Result};

#[derive(Clone, Copy, PartialEq)]
enum Kind {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Kind {
    fn parse(s: &str) -> Option<Kind> {
        Some(match s {
            "char" | "int8" => Kind::I8,
            "uchar" | "uint8" => Kind::U8,
            "short" | "int16" => Kind::I16,
            "ushort" | "uint16" => Kind::U16,
            "int" | "int32" => Kind::I32,
            "uint" | "uint32" => Kind::U32,
            "float" | "float32" => Kind::F32,
            "double" | "float64" => Kind::F64,
            _ => return None,
        })
    }
    fn size(self) -> usize {
        match self {
            Kind::I8 | Kind::U8 => 1,
            Kind::I16 | Kind::U16 => 2,
            Kind::I32 | Kind::U32 | Kind::F32 => 4,
            Kind::F64 => 8,
        }
    }
    fn read_le(self, b: &[u8]) -> f64 {
        match self {
            Kind::I8 => b[0] as i8 as f64,
            Kind::U8 => b[0] as f64,
            Kind::I16 => i16::from_le_bytes([b[0], b[1]]) as f64,
            Kind::U16 => u16::from_le_bytes([b[0], b[1]]) as f64,
            Kind::I32 => i32::from_le_bytes(b[..4].try_into().unwrap()) as f64,
            Kind::U32 => u32::from_le_bytes(b[..4].try_into().unwrap()) as f64,
            Kind::F32 => f32::from_le_bytes(b[..4].try_into().unwrap()) as f64,
            Kind::F64 => f64::from_le_bytes(b[..8].try_into().unwrap()),
        }
    }
}

/// Largest PLY read (the whole file is read into memory): 1 GiB, 16M points of 64 bytes,
/// past the largest sweep `capacity.max_points` allows.
pub const MAX_PLY_BYTES: u64 = 1 << 30;

/// Reads the points of a PLY file (see the module documentation).
pub fn read_ply(path: &Path) -> Result<Vec<RawPoint>> {
    let (mut f, len) = crate::io::files::open_regular(path, MAX_PLY_BYTES)?;
    let mut bytes = Vec::with_capacity(len as usize);
    f.read_to_end(&mut bytes).map_err(|e| Error::io(path, e))?;
    let bad = |line: Option<usize>, msg: String| Error::format(path, line, msg);
    // Header: lines up to "end_header".
    let mut pos = 0;
    let mut lines = Vec::new();
    loop {
        let Some(nl) = bytes[pos..].iter().position(|&c| c == b'\n') else {
            return Err(bad(None, "no `end_header` line: not a PLY file".into()));
        };
        let line = String::from_utf8_lossy(&bytes[pos..pos + nl])
            .trim()
            .to_string();
        pos += nl + 1;
        let done = line == "end_header";
        lines.push(line);
        if done {
            break;
        }
    }
    if lines.first().map(String::as_str) != Some("ply") {
        return Err(bad(Some(1), "first line is not `ply`".into()));
    }
    let mut binary = None;
    let mut vertex_count = None;
    let mut props: Vec<(String, Kind)> = Vec::new();
    let mut in_vertex = false;
    let mut seen_element = false;
    for (i, line) in lines.iter().enumerate() {
        let ln = Some(i + 1);
        let w: Vec<&str> = line.split_whitespace().collect();
        match w.as_slice() {
            ["format", "ascii", _] => binary = Some(false),
            ["format", "binary_little_endian", _] => binary = Some(true),
            ["format", other, ..] => {
                return Err(bad(
                    ln,
                    format!("unsupported PLY format `{other}` (use ascii or binary_little_endian)"),
                ));
            }
            ["element", name, n] => {
                if *name == "vertex" {
                    if seen_element {
                        return Err(bad(
                            ln,
                            "unsupported PLY: the vertex element must come first".into(),
                        ));
                    }
                    vertex_count = Some(
                        n.parse::<usize>()
                            .map_err(|_| bad(ln, format!("bad vertex count `{n}`")))?,
                    );
                    in_vertex = true;
                } else {
                    in_vertex = false;
                }
                seen_element = true;
            }
            ["property", "list", ..] if in_vertex => {
                return Err(bad(
                    ln,
                    "unsupported PLY: list property in the vertex element".into(),
                ));
            }
            ["property", ty, name] if in_vertex => {
                let k = Kind::parse(ty)
                    .ok_or_else(|| bad(ln, format!("unknown property type `{ty}`")))?;
                props.push((name.to_string(), k));
            }
            _ => {}
        }
    }
    let binary = binary.ok_or_else(|| bad(None, "no `format` line in the PLY header".into()))?;
    let n =
        vertex_count.ok_or_else(|| bad(None, "no `element vertex` in the PLY header".into()))?;
    let find = |name: &str| props.iter().position(|(p, _)| p == name);
    let (Some(ix), Some(iy), Some(iz)) = (find("x"), find("y"), find("z")) else {
        return Err(bad(
            None,
            "the vertex element has no x, y, z properties".into(),
        ));
    };
    for i in [ix, iy, iz] {
        if !matches!(props[i].1, Kind::F32 | Kind::F64) {
            return Err(bad(
                None,
                format!("vertex property `{}` must be float or double", props[i].0),
            ));
        }
    }
    let ir = find("intensity").or_else(|| find("reflectance"));
    // The header's count is not trusted for the allocation: at most as many vertices as
    // the body can hold (binary: `stride` bytes each; ASCII: a digit and a separator per
    // value), so a corrupt count is a truncation error, not a terabyte allocation.
    let stride: usize = props.iter().map(|(_, k)| k.size()).sum();
    let per_vertex = if binary { stride } else { 2 * props.len() };
    let mut out = Vec::with_capacity(n.min((bytes.len() - pos) / per_vertex.max(1)));
    let mut vals = vec![0.0f64; props.len()];
    let mut push = |vals: &[f64]| {
        let p = [
            vals[ix] as f32,
            vals[iy] as f32,
            vals[iz] as f32,
            ir.map(|i| vals[i] as f32).unwrap_or(0.0),
        ];
        let finite = p[..3].iter().all(|v| v.is_finite());
        if finite && !(p[0] == 0.0 && p[1] == 0.0 && p[2] == 0.0) {
            out.push(p);
        }
    };
    if binary {
        let need = n.checked_mul(stride);
        if need.is_none_or(|need| bytes.len() - pos < need) {
            return Err(bad(
                None,
                format!(
                    "truncated: {n} vertices of {stride} bytes need {} bytes after the header, found {}",
                    need.map_or_else(|| "more than 2^64".to_string(), |b| b.to_string()),
                    bytes.len() - pos
                ),
            ));
        }
        for v in 0..n {
            let mut off = pos + v * stride;
            for (j, (_, k)) in props.iter().enumerate() {
                vals[j] = k.read_le(&bytes[off..off + k.size()]);
                off += k.size();
            }
            push(&vals);
        }
    } else {
        let text = String::from_utf8_lossy(&bytes[pos..]);
        let mut rows = text.lines().filter(|l| !l.trim().is_empty());
        for v in 0..n {
            let line_no = Some(lines.len() + v + 1);
            let row = rows.next().ok_or_else(|| {
                bad(
                    line_no,
                    format!("truncated: expected {n} vertices, found {v}"),
                )
            })?;
            let mut it = row.split_whitespace();
            for (j, val) in vals.iter_mut().enumerate() {
                let tok = it
                    .next()
                    .ok_or_else(|| bad(line_no, format!("expected {} values", props.len())))?;
                *val = tok.parse::<f64>().map_err(|_| {
                    bad(line_no, format!("bad number `{tok}` for `{}`", props[j].0))
                })?;
            }
            push(&vals);
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ascii_and_binary_agree_and_skip_origin() {
        let dir = tempfile::tempdir().unwrap();
        let a = dir.path().join("a.ply");
        std::fs::write(
            &a,
            "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nend_header\n1 2 3 9\n0 0 0 1\n-4.5 5 6e1 0\n",
        )
        .unwrap();
        let pa = read_ply(&a).unwrap();
        assert_eq!(pa, vec![[1.0, 2.0, 3.0, 0.0], [-4.5, 5.0, 60.0, 0.0]]);
        let b = dir.path().join("b.ply");
        let mut bytes = b"ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty double x\nproperty double y\nproperty double z\nproperty float intensity\nend_header\n".to_vec();
        for (p, i) in [([1.0f64, 2.0, 3.0], 0.5f32), ([-4.5, 5.0, 60.0], 0.25)] {
            for v in p {
                bytes.extend_from_slice(&v.to_le_bytes());
            }
            bytes.extend_from_slice(&i.to_le_bytes());
        }
        std::fs::write(&b, &bytes).unwrap();
        let pb = read_ply(&b).unwrap();
        assert_eq!(pb, vec![[1.0, 2.0, 3.0, 0.5], [-4.5, 5.0, 60.0, 0.25]]);
    }

    #[test]
    fn unsupported_formats_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.ply");
        std::fs::write(
            &p,
            "ply\nformat binary_big_endian 1.0\nelement vertex 1\nproperty float x\nend_header\n",
        )
        .unwrap();
        let e = read_ply(&p).unwrap_err().to_string();
        assert!(
            e.contains("c.ply") && e.contains("binary_big_endian"),
            "{e}"
        );
        std::fs::write(&p, "hello\n").unwrap();
        assert!(read_ply(&p).unwrap_err().to_string().contains("end_header"));
    }

    #[test]
    fn a_huge_vertex_count_is_a_truncation_error_not_an_allocation() {
        let dir = tempfile::tempdir().unwrap();
        for (count, format) in [
            ("1000000000000", "binary_little_endian"),
            ("18446744073709551615", "binary_little_endian"),
            ("1000000000000", "ascii"),
        ] {
            let path = dir.path().join("huge.ply");
            let mut bytes = format!(
                "ply\nformat {format} 1.0\nelement vertex {count}\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
            )
            .into_bytes();
            bytes.extend_from_slice(if format == "ascii" {
                b"1 2 3\n"
            } else {
                &[0u8; 12]
            });
            std::fs::write(&path, bytes).unwrap();
            let err = read_ply(&path).unwrap_err().to_string();
            assert!(
                err.contains("truncated") && err.contains("huge.ply"),
                "{err}"
            );
        }
    }
}
