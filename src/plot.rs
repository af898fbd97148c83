//! Trajectory plots (PNG) of ground truth and estimate: a top view and a side view.
//!
//! The top view is x (right) against z (forward) of the KITTI camera frame: looking down
//! from above (camera y points down). Both axes use the same metres-per-pixel scale, so
//! turns and drift look as they are. The side view beside it is the height (-y in each
//! trajectory's own first frame, as `eval`'s vertical drift takes it) against the distance
//! travelled along the ground truth, so vertical drift shows. The ground
//! truth is drawn wide and light underneath, the estimate thin on top. The font is embedded (Ubuntu Light, from the `epaint_default_fonts`
//! crate) and registered with plotters' ab_glyph backend: no system fonts are needed.

use std::path::Path;
use std::sync::Once;

use nalgebra::Matrix4;
use plotters::drawing::DrawingAreaErrorKind;
use plotters::prelude::*;
use plotters_bitmap::BitMapBackendError;

use crate::error::{Error, Result};

const WIDTH: u32 = 1800;
const HEIGHT: u32 = 900;
/// Pixels of the top view (left); the side view takes the rest.
const TOP_VIEW_WIDTH: u32 = 860;
const MARGIN: u32 = 20;
const X_LABEL_AREA: u32 = 50;
const Y_LABEL_AREA: u32 = 70;
const FONT: &str = "sans-serif";

static FONT_INIT: Once = Once::new();

fn register_font() {
    FONT_INIT.call_once(|| {
        // The bytes are a valid TrueType font shipped by the crate; registration can only
        // fail on invalid data, in which case text is not drawn and the caller gets the
        // plotters error when drawing.
        for family in ["sans-serif", "serif", "monospace"] {
            let _ = plotters::style::register_font(
                family,
                FontStyle::Normal,
                epaint_default_fonts::UBUNTU_LIGHT,
            );
        }
    });
}

/// Checks that a plot can be written at `path` without touching it: not a directory, and
/// its directory takes a new file (the partial file beside it is created and removed), so
/// a run that ends in a plot fails at its start, not after its work, and an existing plot
/// stays as it is until the new one is complete.
pub fn check_writable(path: &Path) -> Result<()> {
    if path.is_dir() {
        return Err(Error::Input(format!(
            "{}: plot not written: it is a directory (give a .png file name)",
            path.display()
        )));
    }
    let tmp = crate::io::atomic::partial_path(path);
    std::fs::File::create(&tmp).map(drop).map_err(|e| {
        let why = format!("plot not written: {e}");
        Error::io(path, std::io::Error::other(why))
    })?;
    let _ = std::fs::remove_file(&tmp);
    Ok(())
}

/// Draws ground truth (`gt`) and estimate (`est`) seen from above and from the side into a
/// PNG at `path`, whole or not at all ([`crate::io::atomic`]).
/// `title` may hold several lines (`\n`); put the metric there (see
/// [`crate::eval::metric::Metrics::headline`]). Either trajectory may be empty, not both.
pub fn trajectory_png(
    path: &Path,
    gt: &[Matrix4<f64>],
    est: &[Matrix4<f64>],
    title: &str,
) -> Result<()> {
    if gt.is_empty() && est.is_empty() {
        return Err(Error::Input(format!(
            "{}: nothing to plot (no poses)",
            path.display()
        )));
    }
    check_writable(path)?;
    register_font();
    // Drawn into the partial file (same directory, same extension for the encoder) and
    // renamed into place when complete: a failure leaves no half PNG at `path` and an old
    // plot there as it was.
    let tmp = crate::io::atomic::partial_path(path);
    let drawn = draw(&tmp, gt, est, title).map_err(|e| {
        let why = format!("plot not written: {}", describe(&e));
        Error::io(path, std::io::Error::other(why))
    });
    let done = drawn.and_then(|()| std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e)));
    if done.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    done
}

/// The reason inside a plotters error, in words: plotters prints its backend errors as
/// debug structs (`ImageError(IoError(Os { .. }))`), so the I/O or encoding error is taken
/// out and shown with its own message.
fn describe(e: &DrawingAreaErrorKind<BitMapBackendError>) -> String {
    use plotters::drawing::DrawingAreaErrorKind as Area;
    use plotters_backend::DrawingErrorKind as Backend;
    match e {
        Area::BackendError(Backend::DrawingError(b)) => match b {
            BitMapBackendError::IOError(io) => io.to_string(),
            BitMapBackendError::ImageError(img) => img.to_string(),
            BitMapBackendError::InvalidBuffer => "invalid pixel buffer".to_string(),
            // Variants behind plotters-bitmap features this crate does not enable (gif).
            #[allow(unreachable_patterns)]
            other => other.to_string(),
        },
        Area::BackendError(Backend::FontError(f)) => format!("font: {f}"),
        other => other.to_string(),
    }
}

fn xz(p: &Matrix4<f64>) -> (f64, f64) {
    (p[(0, 3)], p[(2, 3)])
}

/// Axis ranges with equal scale for a plotting area of `w` x `h` pixels.
fn equal_ranges(
    points: impl Iterator<Item = (f64, f64)>,
    w: u32,
    h: u32,
) -> ((f64, f64), (f64, f64)) {
    let (mut x0, mut x1, mut z0, mut z1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (x, z) in points {
        x0 = x0.min(x);
        x1 = x1.max(x);
        z0 = z0.min(z);
        z1 = z1.max(z);
    }
    // 5 % padding, at least 1 m of span so a standing-still trajectory is drawable.
    let pad = 0.05 * (x1 - x0).max(z1 - z0).max(1.0);
    let (cx, cz) = (0.5 * (x0 + x1), 0.5 * (z0 + z1));
    let (mut hx, mut hz) = (0.5 * (x1 - x0) + pad, 0.5 * (z1 - z0) + pad);
    // Metres per pixel must agree: widen the axis that has spare room.
    let (wf, hf) = (w.max(1) as f64, h.max(1) as f64);
    if hx / wf > hz / hf {
        hz = hx / wf * hf;
    } else {
        hx = hz / hf * wf;
    }
    ((cx - hx, cx + hx), (cz - hz, cz + hz))
}

/// Ground truth: wide and light, drawn first, so an estimate on top of it stays visible.
const GT_COLOR: RGBColor = RGBColor(150, 150, 150);
const GT_WIDTH: u32 = 6;
/// Estimate: thin and dark red, drawn over the ground truth.
const EST_COLOR: RGBColor = RGBColor(210, 30, 20);
const EST_WIDTH: u32 = 2;
const LEGEND_FONT: u32 = 16;
const MARKER_SIZE: i32 = 9;

type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;
type DrawResult = std::result::Result<(), DrawingAreaErrorKind<BitMapBackendError>>;

fn draw(path: &Path, gt: &[Matrix4<f64>], est: &[Matrix4<f64>], title: &str) -> DrawResult {
    let root = BitMapBackend::new(path, (WIDTH, HEIGHT)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut area = root.margin(8, 0, 0, 0);
    for (i, line) in title.lines().enumerate() {
        let size = if i == 0 { 26 } else { 20 };
        area = area.titled(line, (FONT, size))?;
    }
    let (top, side) = area.split_horizontally(TOP_VIEW_WIDTH);
    draw_top_view(&top, gt, est)?;
    draw_side_view(&side, gt, est)?;
    root.present()?;
    Ok(())
}

/// The top view (x right, z forward): both trajectories, start and end markers, a legend
/// in the corner that covers the fewest of them.
fn draw_top_view(area: &Area, gt: &[Matrix4<f64>], est: &[Matrix4<f64>]) -> DrawResult {
    let area = area.titled("top view", (FONT, 20))?;
    let (aw, ah) = area.dim_in_pixel();
    let pw = aw.saturating_sub(2 * MARGIN + Y_LABEL_AREA);
    let ph = ah.saturating_sub(2 * MARGIN + X_LABEL_AREA);
    let ((x0, x1), (z0, z1)) = equal_ranges(gt.iter().chain(est).map(xz), pw, ph);

    let mut chart = ChartBuilder::on(&area)
        .margin(MARGIN)
        .x_label_area_size(X_LABEL_AREA)
        .y_label_area_size(Y_LABEL_AREA)
        .build_cartesian_2d(x0..x1, z0..z1)?;
    chart
        .configure_mesh()
        .x_desc("x [m] (camera right)")
        .y_desc("z [m] (camera forward)")
        .label_style((FONT, 16))
        .axis_desc_style((FONT, 18))
        .draw()?;

    let gt_xz: Vec<_> = gt.iter().map(xz).collect();
    let est_xz: Vec<_> = est.iter().map(xz).collect();
    draw_lines(&mut chart, &gt_xz, &est_xz)?;
    let start = *gt_xz.first().or(est_xz.first()).expect("one is non-empty");
    chart
        .draw_series(std::iter::once(Circle::new(start, 8, GREEN.filled())))?
        .label("start")
        .legend(|(x, y)| Circle::new((x + 10, y), 6, GREEN.filled()));
    // End markers in each trajectory's colour; one legend entry.
    let ends: Vec<_> = [(&gt_xz, GT_COLOR), (&est_xz, EST_COLOR)]
        .into_iter()
        .filter_map(|(p, c)| p.last().map(|&e| (e, c)))
        .collect();
    chart
        .draw_series(
            ends.iter()
                .map(|&(e, c)| TriangleMarker::new(e, MARKER_SIZE, c.filled())),
        )?
        .label("end")
        .legend(|(x, y)| TriangleMarker::new((x + 10, y), 7, BLACK.filled()));
    let markers: Vec<_> = std::iter::once(start)
        .chain(ends.iter().map(|e| e.0))
        .collect();
    let entries = 2 + usize::from(!gt.is_empty()) + usize::from(!est.is_empty());
    let corner = legend_corner(&chart, &area, &[&gt_xz, &est_xz], &markers, entries);
    draw_legend(&mut chart, corner)
}

/// The side view: height (-y, camera y points down, in each trajectory's first frame)
/// against the distance travelled along the ground truth, so both trajectories line up
/// frame by frame and vertical drift shows.
fn draw_side_view(area: &Area, gt: &[Matrix4<f64>], est: &[Matrix4<f64>]) -> DrawResult {
    let area = area.titled("side view", (FONT, 20))?;
    let gt_dist = crate::eval::trajectory_distances(gt);
    // The estimate at the ground truth's distance of the same frame; its own distance when
    // there is no ground truth for every frame.
    let (est_dist, x_desc) = if !gt.is_empty() && est.len() <= gt.len() {
        (
            gt_dist[..est.len()].to_vec(),
            "distance along the ground truth [m]",
        )
    } else if gt.is_empty() {
        (
            crate::eval::trajectory_distances(est),
            "distance travelled [m]",
        )
    } else {
        (
            crate::eval::trajectory_distances(est),
            "distance travelled (each its own) [m]",
        )
    };
    // Heights as the metric's `vertical_m_per_100m` takes them: -y in each trajectory's own
    // first frame, so both start at 0 and an initial tilt of the ground truth's first pose
    // does not pass for drift.
    let side = |poses: &[Matrix4<f64>], dist: &[f64]| -> Vec<(f64, f64)> {
        let inv0 = poses
            .first()
            .and_then(|p| p.try_inverse())
            .unwrap_or_else(Matrix4::identity);
        dist.iter()
            .zip(poses)
            .map(|(&d, p)| (d, -(inv0 * p)[(1, 3)]))
            .collect()
    };
    let gt_side = side(gt, &gt_dist);
    let est_side = side(est, &est_dist);

    let all = || gt_side.iter().chain(&est_side);
    let d1 = all().map(|p| p.0).fold(0.0_f64, f64::max).max(1.0);
    let (h0, h1) = all().fold((f64::MAX, f64::MIN), |(lo, hi), p| {
        (lo.min(p.1), hi.max(p.1))
    });
    // A floor on the height span and a margin around it: a flat drive is still drawable,
    // and a drift of decimetres stays readable against it.
    let (hc, hh) = (0.5 * (h0 + h1), (0.5 * (h1 - h0)).max(1.0) * 1.1);
    let mut chart = ChartBuilder::on(&area)
        .margin(MARGIN)
        .x_label_area_size(X_LABEL_AREA)
        .y_label_area_size(Y_LABEL_AREA)
        .build_cartesian_2d(-0.02 * d1..1.02 * d1, hc - hh..hc + hh)?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc("height above the start [m] (-y in the first frame)")
        .label_style((FONT, 16))
        .axis_desc_style((FONT, 18))
        .draw()?;
    draw_lines(&mut chart, &gt_side, &est_side)?;
    let entries = usize::from(!gt.is_empty()) + usize::from(!est.is_empty());
    let corner = legend_corner(&chart, &area, &[&gt_side, &est_side], &[], entries);
    draw_legend(&mut chart, corner)
}

type Chart<'a, 'b> = ChartContext<
    'a,
    BitMapBackend<'b>,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

/// The ground truth wide and light underneath, the estimate thin on top.
fn draw_lines(chart: &mut Chart, gt: &[(f64, f64)], est: &[(f64, f64)]) -> DrawResult {
    let series = [
        (gt, GT_COLOR, GT_WIDTH, "ground truth"),
        (est, EST_COLOR, EST_WIDTH, "estimate"),
    ];
    for (points, color, width, name) in series {
        if !points.is_empty() {
            chart
                .draw_series(LineSeries::new(
                    points.iter().copied(),
                    color.stroke_width(width),
                ))?
                .label(name)
                .legend(move |(x, y)| {
                    PathElement::new([(x, y), (x + 20, y)], color.stroke_width(width))
                });
        }
    }
    Ok(())
}

fn draw_legend<'a, 'b: 'a>(chart: &mut Chart<'a, 'b>, corner: SeriesLabelPosition) -> DrawResult {
    chart
        .configure_series_labels()
        .position(corner)
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .label_font((FONT, LEGEND_FONT))
        .draw()
}

/// The corner of the plotting area where the legend box (`entries` lines) covers the
/// fewest line points, and no marker if any corner allows it; upper left on a tie.
fn legend_corner(
    chart: &Chart,
    area: &Area,
    lines: &[&[(f64, f64)]],
    markers: &[(f64, f64)],
    entries: usize,
) -> SeriesLabelPosition {
    use SeriesLabelPosition::*;
    let plot = chart.plotting_area();
    let (pw, ph) = plot.dim_in_pixel();
    let (pw, ph) = (pw as i32, ph as i32);
    let (x0, y0) = plot.get_base_pixel();
    let font: TextStyle = (FONT, LEGEND_FONT).into();
    let text_w = ["ground truth", "estimate", "start", "end"]
        .iter()
        .map(|t| {
            area.estimate_text_size(t, &font)
                .map_or(100, |(w, _)| w as i32)
        })
        .max()
        .unwrap_or(100);
    // The box as plotters lays it out: 30 px of legend glyphs, 10 px margins, lines of
    // 1.25 font heights, 5 px from the corner; a few pixels more to be safe.
    let (bw, bh) = (
        5 + text_w + 30 + 20 + 4,
        5 + (entries as f64 * 1.25 * LEGEND_FONT as f64) as i32 + 20 + 4,
    );
    let to_px = |p: &(f64, f64)| {
        let (x, y) = chart.backend_coord(p);
        (x - x0, y - y0)
    };
    let corners = [UpperLeft, UpperRight, LowerLeft, LowerRight];
    let inside = |c: &SeriesLabelPosition, (x, y): (i32, i32), pad: i32| {
        let in_x = match c {
            UpperLeft | LowerLeft => x <= bw + pad,
            _ => x >= pw - bw - pad,
        };
        let in_y = match c {
            UpperLeft | UpperRight => y <= bh + pad,
            _ => y >= ph - bh - pad,
        };
        in_x && in_y
    };
    let score = |c: &SeriesLabelPosition| {
        let hidden_markers = markers
            .iter()
            .filter(|m| inside(c, to_px(m), MARKER_SIZE + 2))
            .count();
        let covered = lines
            .iter()
            .flat_map(|l| l.iter())
            .filter(|p| inside(c, to_px(p), 3))
            .count();
        (hidden_markers, covered)
    };
    corners.into_iter().min_by_key(score).unwrap_or(UpperLeft)
}
