//! docs/WIRE.md, the wire format a LiDAR process in another language implements, against
//! the Rust wire types (sizes, alignments, `offset_of!` offsets), the services `houghlo`
//! really creates (type names, sizes, QoS, attributes, names), the flag and code
//! constants, and the ctypes types of `python/houghlo_publisher.py`: the doc cannot drift.
#![cfg(feature = "ipc")]

mod common;

use std::collections::BTreeMap;
use std::mem::{align_of, offset_of, size_of, size_of_val};

use houghlo::ipc::messages::{
    SWEEP_CLEANED, SWEEP_DISCONTINUITY, SWEEP_TRUNCATED, SWEEP_UNREADABLE, status_name,
};
use houghlo::ipc::{Endpoints, PoseMsg, Reject, ServiceNames, SweepHeader};
use houghlo::{Config, RawPoint};
use iceoryx2::prelude::*;

/// A markdown table and the heading it stands under.
struct Table {
    heading: String,
    header: Vec<String>,
    rows: Vec<Vec<String>>,
}

impl Table {
    fn col(&self, name: &str) -> usize {
        self.header
            .iter()
            .position(|h| h == name)
            .unwrap_or_else(|| panic!("table `{}` has no column `{name}`", self.heading))
    }
}

fn cells(line: &str) -> Vec<String> {
    let inner = line.trim().trim_start_matches('|').trim_end_matches('|');
    inner.split('|').map(|c| c.trim().to_string()).collect()
}

fn tables(doc: &str) -> Vec<Table> {
    let mut out: Vec<Table> = Vec::new();
    let mut heading = String::new();
    let mut in_table = false;
    for line in doc.lines() {
        let t = line.trim();
        if t.starts_with('#') {
            heading = t.trim_start_matches('#').trim().to_string();
            in_table = false;
        } else if t.starts_with('|') {
            if !in_table {
                out.push(Table {
                    heading: heading.clone(),
                    header: cells(t),
                    rows: Vec::new(),
                });
                in_table = true;
            } else if !t.starts_with("|---") {
                out.last_mut().unwrap().rows.push(cells(t));
            }
        } else {
            in_table = false;
        }
    }
    out
}

fn doc() -> Vec<Table> {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/docs/WIRE.md");
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e}"));
    tables(&text)
}

/// The one table under a heading that starts with `heading`.
fn table<'a>(doc: &'a [Table], heading: &str) -> &'a Table {
    let found: Vec<&Table> = doc
        .iter()
        .filter(|t| t.heading.starts_with(heading))
        .collect();
    assert_eq!(found.len(), 1, "docs/WIRE.md: tables under `{heading}`");
    found[0]
}

fn unquote(s: &str) -> &str {
    s.trim_matches('`')
}

/// Bytes of a type written as in the tables (`u64`, `f32`, `[f64; 16]`, `[u8; 3]`).
fn type_size(t: &str) -> usize {
    if let Some(inner) = t.strip_prefix('[').and_then(|s| s.strip_suffix(']')) {
        let (elem, n) = inner.split_once(';').expect("array type `[T; N]`");
        return type_size(elem.trim()) * n.trim().parse::<usize>().unwrap();
    }
    match t {
        "u8" => 1,
        "u32" | "f32" => 4,
        "u64" | "f64" => 8,
        _ => panic!("docs/WIRE.md: unknown type `{t}`"),
    }
}

/// A struct's layout table: (type name, size, alignment) from its heading
/// "`NAME` (size S, align A)" and (field, offset, size, type) of each row. Checks that the type
/// column agrees with the size column and that the rows tile the struct without a gap.
struct Layout {
    name: String,
    size: usize,
    align: usize,
    fields: Vec<(String, usize, usize, String)>,
}

fn layout(doc: &[Table], name: &str) -> Layout {
    let t = table(doc, &format!("`{name}`"));
    let rest = t.heading[name.len() + 2..].trim();
    let nums: Vec<usize> = rest
        .trim_start_matches("(size ")
        .trim_end_matches(')')
        .split(", align ")
        .map(|n| n.parse().unwrap())
        .collect();
    let (c_off, c_size, c_type, c_field) = (
        t.col("offset"),
        t.col("size"),
        t.col("type"),
        t.col("field"),
    );
    let mut fields = Vec::new();
    let mut end = 0;
    for r in &t.rows {
        let (off, size): (usize, usize) = (r[c_off].parse().unwrap(), r[c_size].parse().unwrap());
        assert_eq!(
            type_size(&r[c_type]),
            size,
            "`{name}`.{}: type and size",
            r[c_field]
        );
        assert_eq!(
            off, end,
            "`{name}`.{}: gap or overlap before it",
            r[c_field]
        );
        end = off + size;
        fields.push((r[c_field].clone(), off, size, r[c_type].clone()));
    }
    assert_eq!(end, nums[0], "`{name}`: the rows do not fill its size");
    Layout {
        name: name.to_string(),
        size: nums[0],
        align: nums[1],
        fields,
    }
}

/// (field, offset, size, type) of the Rust struct, in declaration order.
macro_rules! rust_fields {
    ($t:ty, $v:expr; $($f:ident),* $(,)?) => {
        vec![$((
            stringify!($f).to_string(),
            offset_of!($t, $f),
            size_of_val(&$v.$f),
            std::any::type_name_of_val(&$v.$f).to_string(),
        )),*]
    };
}

fn sweep_header_fields() -> Vec<(String, usize, usize, String)> {
    let h = SweepHeader::default();
    rust_fields!(SweepHeader, h; seq, stamp_ns, sent_ns, point_count, sensor_id, flags,
        time_count, times_at, reserved)
}

fn pose_fields() -> Vec<(String, usize, usize, String)> {
    let p = PoseMsg::default();
    rust_fields!(PoseMsg, p; seq, stamp_ns, segment, sweep_sent_ns, pose_sent_ns,
        skipped_total, rejected_total, transform, odometry_ms, peak_votes, peak_ratio,
        inliers, icp_residual, dropped_votes, points, cleaned_points, skipped_before,
        status, reject, flags, deskew, weak_axis, weak_source, reserved)
}

/// Services of the default config on a prefix of this test process.
fn endpoints(test: &str) -> (Config, Endpoints) {
    let mut cfg = Config::default();
    cfg.ipc.prefix = format!("houghlo-test/{}/wire-{test}", std::process::id());
    let ep = Endpoints::open("wire-test", &cfg).unwrap();
    (cfg, ep)
}

#[test]
fn struct_tables_match_the_rust_types() {
    let doc = doc();
    let h = layout(&doc, "houghlo::SweepHeaderV2");
    assert_eq!(h.fields, sweep_header_fields());
    assert_eq!(
        (h.size, h.align),
        (size_of::<SweepHeader>(), align_of::<SweepHeader>())
    );
    let p = layout(&doc, "houghlo::PoseV3");
    assert_eq!(p.fields, pose_fields());
    assert_eq!(
        (p.size, p.align),
        (size_of::<PoseMsg>(), align_of::<PoseMsg>())
    );
    let e = layout(&doc, "[f32; 4]");
    assert_eq!(
        (e.size, e.align),
        (size_of::<RawPoint>(), align_of::<RawPoint>())
    );
    assert_eq!(e.fields.len(), 4, "x, y, z, reflectance");
}

#[test]
fn type_names_sizes_and_alignments_are_the_services_own() {
    // What iceoryx2 compares when another process opens the service.
    let doc = doc();
    let (_, ep) = endpoints("types");
    let sweeps = ep.sweeps.static_config().message_type_details();
    let poses = ep.poses.static_config().message_type_details();
    let detail = |d: &iceoryx2::service::static_config::message_type_details::TypeDetail| {
        (d.type_name().to_string(), d.size(), d.alignment())
    };
    let of = |l: Layout| (l.name, l.size, l.align);
    assert_eq!(detail(&sweeps.payload), of(layout(&doc, "[f32; 4]")));
    assert_eq!(
        detail(&sweeps.user_header),
        of(layout(&doc, "houghlo::SweepHeaderV2"))
    );
    assert_eq!(detail(&poses.payload), of(layout(&doc, "houghlo::PoseV3")));
    assert_eq!(detail(&poses.user_header), ("()".to_string(), 0, 1));

    // The services table names the same types.
    let t = table(&doc, "Services");
    let (c_name, c_pay, c_hdr) = (t.col("service"), t.col("payload"), t.col("user header"));
    let row = |name: &str| {
        t.rows
            .iter()
            .find(|r| unquote(&r[c_name]) == name)
            .unwrap_or_else(|| panic!("no service `{name}` in the services table"))
    };
    let s = row("<prefix>/sweeps");
    assert_eq!(
        (s[c_pay].as_str(), unquote(&s[c_hdr])),
        ("slice of `[f32; 4]`", "houghlo::SweepHeaderV2")
    );
    let p = row("<prefix>/poses");
    assert_eq!(
        (unquote(&p[c_pay]), unquote(&p[c_hdr])),
        ("houghlo::PoseV3", "()")
    );
}

#[test]
fn service_names_are_those_of_the_prefix() {
    let doc = doc();
    let t = table(&doc, "Services");
    let c = t.col("service");
    let mut listed: Vec<String> = t
        .rows
        .iter()
        .map(|r| unquote(&r[c]).replace("<prefix>", "P"))
        .collect();
    listed.sort();
    let n = ServiceNames::new("P");
    let mut ours = vec![
        n.sweeps,
        n.sweep_event,
        n.poses,
        n.pose_event,
        n.pose_latest,
    ];
    ours.sort();
    assert_eq!(listed, ours);
    // The default prefix the doc names.
    assert_eq!(Config::default().ipc.prefix, "houghlo/v3");
}

#[test]
fn attribute_table_is_what_the_services_carry() {
    let doc = doc();
    let (_, ep) = endpoints("attrs");
    let t = table(&doc, "Service attributes");
    let (c_key, c_def, c_on) = (t.col("key"), t.col("default"), t.col("on services"));
    let documented = |service: &str| -> BTreeMap<String, String> {
        t.rows
            .iter()
            .filter(|r| r[c_on].split(", ").any(|s| s == service))
            .map(|r| {
                (
                    unquote(&r[c_key]).to_string(),
                    unquote(&r[c_def]).to_string(),
                )
            })
            .collect()
    };
    let actual = |set: &AttributeSet| -> BTreeMap<String, String> {
        set.iter()
            .map(|a| (a.key().to_string(), a.value().to_string()))
            .collect()
    };
    assert_eq!(documented("sweeps"), actual(ep.sweeps.attributes()));
    assert_eq!(documented("poses"), actual(ep.poses.attributes()));
}

#[test]
fn qos_table_is_what_the_services_use() {
    let doc = doc();
    let (cfg, ep) = endpoints("qos");
    let q = &cfg.ipc;
    let value = |cell: &str| -> usize {
        match unquote(cell) {
            "ipc.subscriber_buffer" => q.subscriber_buffer,
            "ipc.max_subscribers" => q.max_subscribers,
            "ipc.max_publishers" => q.max_publishers,
            "ipc.pose_buffer" => q.pose_buffer,
            "ipc.max_pose_subscribers" => q.max_pose_subscribers,
            n => n.parse().unwrap_or_else(|_| panic!("QoS cell `{cell}`")),
        }
    };
    let t = table(&doc, "Quality of service");
    let c = |n| t.col(n);
    assert_eq!(t.rows.len(), 2);
    for r in &t.rows {
        let s = match unquote(&r[c("service")]) {
            "<prefix>/sweeps" => ep.sweeps.static_config(),
            "<prefix>/poses" => ep.poses.static_config(),
            other => panic!("QoS of unknown service `{other}`"),
        };
        let name = &r[c("service")];
        assert_eq!(
            s.has_safe_overflow(),
            r[c("safe overflow")] == "yes",
            "{name}"
        );
        assert_eq!(
            s.subscriber_max_buffer_size(),
            value(&r[c("subscriber buffer")]),
            "{name}"
        );
        assert_eq!(
            s.subscriber_max_borrowed_samples(),
            value(&r[c("borrowed samples")]),
            "{name}"
        );
        assert_eq!(s.history_size(), value(&r[c("history")]), "{name}");
        assert_eq!(s.max_subscribers(), value(&r[c("subscribers")]), "{name}");
        assert_eq!(s.max_publishers(), value(&r[c("publishers")]), "{name}");
    }
}

#[test]
fn flag_and_code_tables_match_the_constants() {
    let doc = doc();
    let flags = table(&doc, "Sweep flags");
    let consts = [
        ("SWEEP_TRUNCATED", SWEEP_TRUNCATED),
        ("SWEEP_CLEANED", SWEEP_CLEANED),
        ("SWEEP_DISCONTINUITY", SWEEP_DISCONTINUITY),
        ("SWEEP_UNREADABLE", SWEEP_UNREADABLE),
    ];
    let listed: Vec<(String, u32)> = flags
        .rows
        .iter()
        .map(|r| {
            (
                r[flags.col("name")].clone(),
                r[flags.col("bit")].parse().unwrap(),
            )
        })
        .collect();
    let ours: Vec<(String, u32)> = consts.iter().map(|(n, v)| (n.to_string(), *v)).collect();
    assert_eq!(listed, ours);

    for (heading, name_of) in [
        ("Status codes", status_name as fn(u8) -> &'static str),
        ("Reject codes", Reject::name),
    ] {
        let t = table(&doc, heading);
        assert!(!t.rows.is_empty(), "{heading}");
        for r in &t.rows {
            let code: u8 = r[t.col("code")].parse().unwrap();
            assert_eq!(r[t.col("name")], name_of(code), "{heading}: code {code}");
        }
        // Every code the Rust side names is in the table.
        let listed: Vec<u8> = t.rows.iter().map(|r| r[0].parse().unwrap()).collect();
        for code in 0..=255u8 {
            if name_of(code) != "unknown" {
                assert!(listed.contains(&code), "{heading}: code {code} not listed");
            }
        }
    }
}

#[test]
fn python_ctypes_types_match_the_doc() {
    let Some(python) = common::python() else {
        return;
    };
    let out = std::process::Command::new(&python)
        .arg(common::python_publisher())
        .arg("--print-layout")
        .output()
        .unwrap_or_else(|e| panic!("run {}: {e}", python.display()));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "--print-layout failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    // Lines `TYPE FIELD OFFSET SIZE` and `TYPE size SIZE align ALIGN`; type names may
    // contain spaces (`[f32; 4]`), so fields are taken from the end.
    let mut py: BTreeMap<String, Layout> = BTreeMap::new();
    for line in text.lines() {
        let w: Vec<&str> = line.split(' ').collect();
        let n = w.len();
        if n >= 5 && w[n - 4] == "size" && w[n - 2] == "align" {
            let name = w[..n - 4].join(" ");
            let l = py.entry(name.clone()).or_insert(Layout {
                name,
                size: 0,
                align: 0,
                fields: Vec::new(),
            });
            (l.size, l.align) = (w[n - 3].parse().unwrap(), w[n - 1].parse().unwrap());
        } else {
            let name = w[..n - 3].join(" ");
            let l = py.entry(name.clone()).or_insert(Layout {
                name,
                size: 0,
                align: 0,
                fields: Vec::new(),
            });
            l.fields.push((
                w[n - 3].to_string(),
                w[n - 2].parse().unwrap(),
                w[n - 1].parse().unwrap(),
                String::new(),
            ));
        }
    }
    let doc = doc();
    for name in ["[f32; 4]", "houghlo::SweepHeaderV2", "houghlo::PoseV3"] {
        let d = layout(&doc, name);
        let p = py
            .get(name)
            .unwrap_or_else(|| panic!("the Python publisher has no type `{name}`:\n{text}"));
        assert_eq!((p.size, p.align), (d.size, d.align), "{name}");
        let untyped = |l: &Layout| -> Vec<(String, usize, usize)> {
            l.fields
                .iter()
                .map(|(f, o, s, _)| (f.clone(), *o, *s))
                .collect()
        };
        assert_eq!(untyped(p), untyped(&d), "{name}");
    }
    assert_eq!(py.len(), 3, "{text}");
}
