//! PNG plots (value curves), drawn with plotters on a bitmap and the bundled DejaVu Sans
//! (assets/, its licence beside it), so no system font library is needed. Written to a
//! temporary file in the target's folder, then renamed.

use std::path::Path;
use std::sync::Once;

use anyhow::{anyhow, Context, Result};
use plotters::prelude::*;

static FONT: Once = Once::new();

fn register_font() {
    FONT.call_once(|| {
        let bytes: &'static [u8] = include_bytes!("../assets/DejaVuSans.ttf");
        // Fails only for a font file that does not parse, which the bundled one does.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, bytes);
    });
}

/// `vita <version>` in the bottom-right corner, so a plot says what made it.
fn stamp(root: &Area, width: u32, height: u32) -> DrawResult {
    let text = format!("vita {}", env!("CARGO_PKG_VERSION"));
    let (x, y) = (width as i32 - 80, height as i32 - 16);
    root.draw(&Text::new(
        text,
        (x, y),
        ("sans-serif", 11).into_font().color(&BLACK.mix(0.6)),
    ))?;
    Ok(())
}

/// One curve of a plot.
pub struct Curve<'a> {
    /// Legend label.
    pub label: &'a str,
    /// Values per frame.
    pub values: &'a [f64],
}

/// The drawing area of a plot.
type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;

/// What draws a plot's contents onto its (white, stamped) area.
type DrawResult = Result<(), Box<dyn std::error::Error>>;

/// Draws a `width × height` PNG with `draw` into a temporary file beside `path` (white
/// background, the version stamp), then renames it to `path`.
fn write_png(
    path: &Path,
    (width, height): (u32, u32),
    draw: impl FnOnce(&Area) -> DrawResult,
) -> Result<()> {
    register_font();
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .and_then(|n| n.to_str())
        .unwrap_or("plot.png");
    let tmp = dir.join(format!(".tmp-{}-{name}", std::process::id()));
    let render = || -> DrawResult {
        let root = BitMapBackend::new(&tmp, (width, height)).into_drawing_area();
        root.fill(&WHITE)?;
        stamp(&root, width, height)?;
        draw(&root)?;
        root.present()?;
        Ok(())
    };
    render().map_err(|e| anyhow!("{}: cannot draw the plot: {e}", path.display()))?;
    std::fs::rename(&tmp, path).with_context(|| path.display().to_string())
}

/// Draws value curves against the frame index into the PNG `path`. The value axis spans
/// [0, 1], widened to hold every value (VLM-CL and VLM-RM are not in (0, 1)).
pub fn value_curves(path: &Path, title: &str, curves: &[Curve]) -> Result<()> {
    let (lo, hi) = curves
        .iter()
        .flat_map(|c| c.values.iter().copied())
        .filter(|v| v.is_finite())
        .fold((0f64, 1f64), |(lo, hi), v| (lo.min(v), hi.max(v)));
    let frames = curves
        .iter()
        .map(|c| c.values.len())
        .max()
        .unwrap_or(1)
        .max(2);
    write_png(path, (800, 500), |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(title, ("sans-serif", 22))
            .margin(15)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(0f64..(frames - 1) as f64, lo..hi)?;
        chart
            .configure_mesh()
            .x_desc("frame")
            .y_desc("value")
            .label_style(("sans-serif", 14))
            .draw()?;
        for (i, c) in curves.iter().enumerate() {
            let color = Palette99::pick(i).to_rgba();
            chart
                .draw_series(LineSeries::new(
                    c.values.iter().enumerate().map(|(t, &v)| (t as f64, v)),
                    color.stroke_width(2),
                ))?
                .label(c.label)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()?;
        Ok(())
    })
}

/// One method's bars: per group, (value, interval lower, interval upper).
pub struct Bars {
    /// Legend label.
    pub label: String,
    /// One triple per group.
    pub values: Vec<(f64, f64, f64)>,
}

/// A grouped bar chart with interval whiskers into the PNG `path`: one group per entry of
/// `groups` (e.g. datasets), one bar per series (e.g. methods) in each; the value axis spans
/// [−1, 1] like a correlation's range, or wider.
pub fn bar_chart(path: &Path, title: &str, groups: &[String], series: &[Bars]) -> Result<()> {
    let (lo, hi) = series
        .iter()
        .flat_map(|s| s.values.iter().flat_map(|&(v, a, b)| [v, a, b]))
        .filter(|v| v.is_finite())
        .fold((-1f64, 1f64), |(lo, hi), v| (lo.min(v), hi.max(v)));
    let n = groups.len().max(1) as f64;
    let per = series.len().max(1) as f64;
    let width = (220 * groups.len().max(1) as u32).clamp(800, 2400);
    write_png(path, (width, 560), |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(title, ("sans-serif", 22))
            .margin(15)
            .x_label_area_size(10)
            .y_label_area_size(50)
            .build_cartesian_2d(0f64..n, (lo - 0.25)..hi)?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(0)
            .y_desc("VOC")
            .label_style(("sans-serif", 14))
            .draw()?;
        chart.draw_series(std::iter::once(PathElement::new(
            vec![(0.0, 0.0), (n, 0.0)],
            BLACK.stroke_width(1),
        )))?;
        for (si, s) in series.iter().enumerate() {
            let color = Palette99::pick(si).to_rgba();
            let x0 = |g: usize| g as f64 + 0.1 + 0.8 * si as f64 / per;
            let x1 = |g: usize| g as f64 + 0.1 + 0.8 * (si + 1) as f64 / per;
            chart
                .draw_series(s.values.iter().enumerate().map(|(g, &(v, _, _))| {
                    Rectangle::new([(x0(g), 0.0), (x1(g), v)], color.filled())
                }))?
                .label(s.label.as_str())
                .legend(move |(x, y)| {
                    Rectangle::new([(x, y - 5), (x + 15, y + 5)], color.filled())
                });
            chart.draw_series(s.values.iter().enumerate().map(|(g, &(_, a, b))| {
                let mid = (x0(g) + x1(g)) / 2.0;
                PathElement::new(vec![(mid, a), (mid, b)], BLACK.stroke_width(2))
            }))?;
        }
        chart.draw_series(groups.iter().enumerate().map(|(g, name)| {
            Text::new(
                name.clone(),
                (g as f64 + 0.1, lo - 0.1),
                ("sans-serif", 14).into_font(),
            )
        }))?;
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()?;
        Ok(())
    })
}
