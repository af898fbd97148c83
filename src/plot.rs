//! Top-down trajectory plots (PNG) of ground truth and estimate.
//!
//! The view is x (right) against z (forward) of the KITTI camera frame: looking down from
//! above (camera y points down). Both axes use the same metres-per-pixel scale, so turns
//! and drift look as they are. The font is embedded (Ubuntu Light, from the `epaint_default_fonts`
//! crate) and registered with plotters' ab_glyph backend: no system fonts are needed.

use std::path::Path;
use std::sync::Once;

use nalgebra::Matrix4;
use plotters::drawing::DrawingAreaErrorKind;
use plotters::prelude::*;
use plotters_bitmap::BitMapBackendError;

use crate::error::{Error, Result};

const WIDTH: u32 = 1000;
const HEIGHT: u32 = 1000;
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

/// Checks that a plot can be written at `path` by creating it (empty until the plot is
/// drawn), so a run that ends in a plot fails at its start, not after its work.
pub fn check_writable(path: &Path) -> Result<()> {
    if path.is_dir() {
        return Err(Error::Input(format!(
            "{}: plot not written: it is a directory (give a .png file name)",
            path.display()
        )));
    }
    std::fs::File::create(path).map(drop).map_err(|e| {
        let why = format!("plot not written: {e}");
        Error::io(path, std::io::Error::other(why))
    })
}

/// Draws ground truth (`gt`) and estimate (`est`) seen from above into a PNG at `path`.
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
    draw(path, gt, est, title).map_err(|e| {
        let why = format!("plot not written: {}", describe(&e));
        Error::io(path, std::io::Error::other(why))
    })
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

fn draw(
    path: &Path,
    gt: &[Matrix4<f64>],
    est: &[Matrix4<f64>],
    title: &str,
) -> std::result::Result<(), DrawingAreaErrorKind<BitMapBackendError>> {
    let root = BitMapBackend::new(path, (WIDTH, HEIGHT)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut area = root.margin(8, 0, 0, 0);
    for (i, line) in title.lines().enumerate() {
        let size = if i == 0 { 26 } else { 20 };
        area = area.titled(line, (FONT, size))?;
    }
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

    let gt_color = RGBColor(40, 40, 40);
    let est_color = RGBColor(220, 40, 30);
    let series = [(gt, gt_color, "ground truth"), (est, est_color, "estimate")];
    for (poses, color, name) in series {
        if !poses.is_empty() {
            chart
                .draw_series(LineSeries::new(poses.iter().map(xz), color.stroke_width(2)))?
                .label(name)
                .legend(move |(x, y)| {
                    PathElement::new([(x, y), (x + 20, y)], color.stroke_width(3))
                });
        }
    }
    let start = xz(gt.first().or(est.first()).expect("one is non-empty"));
    chart
        .draw_series(std::iter::once(Circle::new(start, 8, GREEN.filled())))?
        .label("start")
        .legend(|(x, y)| Circle::new((x + 10, y), 6, GREEN.filled()));
    // End markers in each trajectory's colour; one legend entry.
    let ends = series
        .iter()
        .filter_map(|(p, c, _)| p.last().map(|e| TriangleMarker::new(xz(e), 9, c.filled())));
    chart
        .draw_series(ends)?
        .label("end")
        .legend(|(x, y)| TriangleMarker::new((x + 10, y), 7, BLACK.filled()));
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font((FONT, 16))
        .draw()?;
    root.present()?;
    Ok(())
}
