//! What a run of the odometry leaves behind besides poses: the per-sweep stats CSV, latency
//! percentiles and status counts (shared by `replay`, `demo` and the benches).

use std::io::{BufWriter, Write};
use std::path::Path;

use nalgebra::Matrix4;

use super::{PoseEstimate, Status};
use crate::error::{Error, Result};
use crate::eval::metric::{self as eval, Metrics};

/// Latency percentiles (ms), nearest-rank.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Percentiles {
    /// Median (ms).
    pub p50: f64,
    /// 95th percentile (ms).
    pub p95: f64,
    /// 99th percentile (ms).
    pub p99: f64,
    /// Largest value (ms).
    pub max: f64,
}

impl Percentiles {
    /// Nearest-rank percentiles of `values` (all zero when empty).
    pub fn of(values: &[f64]) -> Percentiles {
        if values.is_empty() {
            return Percentiles::default();
        }
        let mut v = values.to_vec();
        v.sort_by(f64::total_cmp);
        let rank = |q: f64| v[((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
        Percentiles {
            p50: rank(0.50),
            p95: rank(0.95),
            p99: rank(0.99),
            max: v[v.len() - 1],
        }
    }
}

/// Sweeps per status.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct StatusCounts {
    /// Sweeps with [`Status::Ok`].
    pub ok: usize,
    /// Sweeps with [`Status::Recovered`].
    pub recovered: usize,
    /// Sweeps with [`Status::Degenerate`].
    pub degenerate: usize,
    /// Sweeps with [`Status::Fallback`].
    pub fallback: usize,
}

impl StatusCounts {
    /// Counts the statuses of `estimates`.
    pub fn of(estimates: &[PoseEstimate]) -> StatusCounts {
        let mut c = StatusCounts::default();
        for e in estimates {
            match e.status {
                Status::Ok => c.ok += 1,
                Status::Recovered => c.recovered += 1,
                Status::Degenerate => c.degenerate += 1,
                Status::Fallback => c.fallback += 1,
            }
        }
        c
    }
}

/// End-to-end latency percentiles of a run.
pub fn latency(estimates: &[PoseEstimate]) -> Percentiles {
    let v: Vec<f64> = estimates.iter().map(|e| e.latency_ms).collect();
    Percentiles::of(&v)
}

/// Header of the stats CSV; one row per sweep follows (see [`write_stats_csv`]).
pub const CSV_HEADER: &str = "frame,seq,stamp_ns,status,total_ms,prepare_ms,vote_ms,\
icp_ms,map_ms,points,peak_votes,peak_ratio,inliers,icp_inlier_ratio,icp_residual,\
degeneracy,dropped_votes,global_vote,dx,dy,dz,droll,dpitch,dyaw,deskew,deskew_ms,weak_x,weak_y,weak_z,weak_source";

/// Writes one CSV row per sweep. `frames[i]` is the dataset frame index of `estimates[i]`.
pub fn write_stats_csv(path: &Path, frames: &[usize], estimates: &[PoseEstimate]) -> Result<()> {
    let f = std::fs::File::create(path).map_err(|e| Error::io(path, e))?;
    let mut w = BufWriter::new(f);
    let io = |e| Error::io(path, e);
    writeln!(w, "{CSV_HEADER}").map_err(io)?;
    for (frame, e) in frames.iter().zip(estimates) {
        write_stats_row(&mut w, *frame, e, None).map_err(io)?;
    }
    w.flush().map_err(io)
}

/// One row of the stats CSV; `status` overrides the estimate's (`"rejected"`: the sweep
/// could not be read and the estimate is the prediction).
pub fn write_stats_row(
    w: &mut impl Write,
    frame: usize,
    e: &PoseEstimate,
    status: Option<&str>,
) -> std::io::Result<()> {
    let h = &e.health;
    let s = &e.stages;
    let t = e.delta.translation.vector;
    let (r, p, y) = e.delta.rotation.euler_angles();
    writeln!(
        w,
        "{frame},{},{},{},{:.3},{:.3},{:.3},{:.3},{:.3},{},{},{:.3},{},{:.3},{:.4},{:.5},{},{},{:.5},{:.5},{:.5},{:.6},{:.6},{:.6},{},{:.3},{:.3},{:.3},{:.3},{}",
        e.seq,
        e.stamp_ns,
        status.unwrap_or(e.status.as_str()),
        e.latency_ms,
        s.prepare_ms,
        s.vote_ms,
        s.icp_ms,
        s.map_ms,
        h.points,
        h.peak_votes,
        h.peak_ratio,
        h.inliers,
        h.icp_inlier_ratio,
        h.icp_residual,
        h.degeneracy,
        h.dropped_votes,
        u8::from(h.global_vote),
        t.x,
        t.y,
        t.z,
        r.to_degrees(),
        p.to_degrees(),
        y.to_degrees(),
        h.deskew.as_str(),
        s.deskew_ms,
        h.weak_axis[0],
        h.weak_axis[1],
        h.weak_axis[2],
        h.weak_source.as_str(),
    )
}

/// Summary of a run: the `eval` metrics (when ground truth exists), latency percentiles
/// of `push` and the status counts.
#[derive(Clone, Debug)]
pub struct Report {
    /// The `eval` metrics, `None` without ground truth.
    pub metrics: Option<Metrics>,
    /// Latency percentiles of `push` (ms).
    pub latency_ms: Percentiles,
    /// Sweeps per status.
    pub status_counts: StatusCounts,
    /// Sweeps the run pushed.
    pub sweeps: usize,
}

impl Report {
    /// `gt` and `est_cam` are cam0-frame poses of the same frames (`est_cam` from
    /// [`PoseEstimate::pose`] through `kitti::velo_to_cam`).
    pub fn new(
        gt: Option<&[Matrix4<f64>]>,
        est_cam: &[Matrix4<f64>],
        estimates: &[PoseEstimate],
    ) -> Result<Report> {
        let metrics = match gt {
            Some(gt) => Some(eval::evaluate(gt, est_cam)?),
            None => None,
        };
        Ok(Report {
            metrics,
            latency_ms: latency(estimates),
            status_counts: StatusCounts::of(estimates),
            sweeps: estimates.len(),
        })
    }

    /// The `eval` JSON object plus `"latency_ms": {"p50", "p95", "p99", "max"}`,
    /// `"status_counts"` and `"sweeps"`. Without ground truth only the last three.
    pub fn json(&self) -> Result<String> {
        let err = |e: serde_json::Error| Error::Input(format!("serialising the report: {e}"));
        let mut v = match &self.metrics {
            Some(m) => serde_json::to_value(m).map_err(err)?,
            None => serde_json::Value::Object(Default::default()),
        };
        if let serde_json::Value::Object(o) = &mut v {
            o.insert("sweeps".into(), self.sweeps.into());
            o.insert(
                "latency_ms".into(),
                serde_json::to_value(self.latency_ms).map_err(err)?,
            );
            o.insert(
                "status_counts".into(),
                serde_json::to_value(self.status_counts).map_err(err)?,
            );
        }
        serde_json::to_string(&v).map_err(err)
    }

    /// Human-readable: the metric table (when any), latency and status lines.
    pub fn table(&self) -> String {
        let mut s = String::new();
        if let Some(m) = &self.metrics {
            s.push_str(&m.table());
        }
        let l = &self.latency_ms;
        let c = &self.status_counts;
        s.push_str(&format!(
            "latency per sweep (push): p50 {:.1} ms, p95 {:.1} ms, p99 {:.1} ms, max {:.1} ms\n\
             status: {} ok, {} recovered, {} degenerate, {} fallback (of {} sweeps)\n",
            l.p50, l.p95, l.p99, l.max, c.ok, c.recovered, c.degenerate, c.fallback, self.sweeps
        ));
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_percentiles() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        let p = Percentiles::of(&v);
        assert_eq!((p.p50, p.p95, p.p99, p.max), (50.0, 95.0, 99.0, 100.0));
        assert_eq!(Percentiles::of(&[]), Percentiles::default());
        assert_eq!(Percentiles::of(&[3.0]).p99, 3.0);
    }
}
