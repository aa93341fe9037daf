//! PNG plots (feature `plot`): value curves and the VOC bar chart, drawn with plotters on a
//! bitmap and the bundled DejaVu Sans (assets/, its licence beside it), so no system font
//! library is needed. Each is written through the crate's atomic writer.

use std::path::Path;
use std::sync::Once;

use plotters::prelude::*;

use super::EvalReport;
use crate::error::{Error, Result};

static FONT: Once = Once::new();

/// The family the bundled font is registered under (a name of its own, so that a program
/// drawing its own plots keeps its "sans-serif").
const FONT_FAMILY: &str = "vita-dejavu-sans";

/// Pixel size of legend labels. At 14 px DejaVu Sans rendered "clip-ft" so that it read as
/// "dlip-ft"; at 18 px the c and l stand apart.
const LEGEND_FONT: u32 = 18;

fn register_font() {
    FONT.call_once(|| {
        let bytes: &'static [u8] = include_bytes!("../../assets/DejaVuSans.ttf");
        // Fails only for a font file that does not parse, which the bundled one does.
        let _ = plotters::style::register_font(FONT_FAMILY, FontStyle::Normal, bytes);
    });
}

/// `vita <version>` in the bottom-right corner, so a plot says what made it.
fn stamp(root: &Area, width: u32, height: u32) -> DrawResult {
    let text = format!("vita {}", env!("CARGO_PKG_VERSION"));
    let (x, y) = (width as i32 - 80, height as i32 - 16);
    root.draw(&Text::new(
        text,
        (x, y),
        (FONT_FAMILY, 11).into_font().color(&BLACK.mix(0.6)),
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
type DrawResult = std::result::Result<(), Box<dyn std::error::Error>>;

/// Draws a `width × height` PNG with `draw` (white background, the version stamp) and
/// writes it to `path` atomically.
fn write_png(
    path: &Path,
    (width, height): (u32, u32),
    draw: impl FnOnce(&Area) -> DrawResult,
) -> Result<()> {
    register_font();
    let mut failure = None;
    let written = vita_artifacts::write_atomic_with(path, |tmp| {
        let render = || -> DrawResult {
            let root = BitMapBackend::new(tmp, (width, height)).into_drawing_area();
            root.fill(&WHITE)?;
            stamp(&root, width, height)?;
            draw(&root)?;
            root.present()?;
            Ok(())
        };
        render().map_err(|e| {
            failure = Some(e.to_string());
            std::io::Error::other("cannot draw the plot")
        })
    });
    match (written, failure) {
        (_, Some(reason)) => Err(Error::invalid(
            path.display(),
            format!("cannot draw the plot: {reason}"),
        )),
        (result, None) => Ok(result?),
    }
}

/// Width of the legend column right of the plotting area, in pixels.
const LEGEND_WIDTH: u32 = 200;

/// What a legend entry shows beside its label.
#[derive(Clone, Copy)]
enum Swatch {
    Line,
    Box,
}

/// Draws a legend in the column right of the plotting area: one entry per label, in its
/// palette color, from the top of the plotting area down.
fn side_legend(root: &Area, width: u32, labels: &[&str], swatch: Swatch) -> DrawResult {
    let x = (width - LEGEND_WIDTH + 10) as i32;
    for (i, label) in labels.iter().enumerate() {
        let color = Palette99::pick(i).to_rgba();
        let y = 60 + 26 * i as i32;
        match swatch {
            Swatch::Line => root.draw(&PathElement::new(
                vec![(x, y), (x + 22, y)],
                color.stroke_width(3),
            ))?,
            Swatch::Box => root.draw(&Rectangle::new(
                [(x, y - 7), (x + 18, y + 7)],
                color.filled(),
            ))?,
        }
        let font = (FONT_FAMILY, LEGEND_FONT).into_font().color(&BLACK);
        root.draw(&Text::new(label.to_string(), (x + 30, y - 9), font))?;
    }
    Ok(())
}

/// Draws value curves against the frame index into the PNG `path`, the legend beside them.
/// The value axis spans [0, 1], widened to hold every value (VLM-CL and VLM-RM are not in
/// (0, 1)).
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
    let width = 1000;
    write_png(path, (width, 500), |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(title, (FONT_FAMILY, 22))
            .margin(15)
            .margin_right(LEGEND_WIDTH)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(0f64..(frames - 1) as f64, lo..hi)?;
        chart
            .configure_mesh()
            .x_desc("frame")
            .y_desc("value")
            .label_style((FONT_FAMILY, 14))
            .draw()?;
        for (i, c) in curves.iter().enumerate() {
            let color = Palette99::pick(i).to_rgba();
            let points = c.values.iter().enumerate().map(|(t, &v)| (t as f64, v));
            chart.draw_series(LineSeries::new(points, color.stroke_width(2)))?;
        }
        let labels: Vec<&str> = curves.iter().map(|c| c.label).collect();
        side_legend(root, width, &labels, Swatch::Line)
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
/// `groups` (e.g. datasets, named under the axis), one bar per series (e.g. methods) in
/// each, the legend beside the plot; the value axis spans [−1, 1] like a correlation's
/// range, or wider.
pub fn bar_chart(path: &Path, title: &str, groups: &[String], series: &[Bars]) -> Result<()> {
    let (lo, hi) = series
        .iter()
        .flat_map(|s| s.values.iter().flat_map(|&(v, a, b)| [v, a, b]))
        .filter(|v| v.is_finite())
        .fold((-1f64, 1f64), |(lo, hi), v| (lo.min(v), hi.max(v)));
    let n = groups.len().max(1) as f64;
    let per = series.len().max(1) as f64;
    let width = (220 * groups.len().max(1) as u32 + LEGEND_WIDTH).clamp(1000, 2600);
    write_png(path, (width, 560), |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(title, (FONT_FAMILY, 22))
            .margin(15)
            .margin_right(LEGEND_WIDTH)
            .x_label_area_size(30)
            .y_label_area_size(50)
            .build_cartesian_2d(0f64..n, (lo - 0.05)..hi)?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(0)
            .y_desc("VOC")
            .label_style((FONT_FAMILY, 14))
            .draw()?;
        chart.draw_series(std::iter::once(PathElement::new(
            vec![(0.0, 0.0), (n, 0.0)],
            BLACK.stroke_width(1),
        )))?;
        for (si, s) in series.iter().enumerate() {
            let color = Palette99::pick(si).to_rgba();
            let x0 = |g: usize| g as f64 + 0.1 + 0.8 * si as f64 / per;
            let x1 = |g: usize| g as f64 + 0.1 + 0.8 * (si + 1) as f64 / per;
            chart.draw_series(s.values.iter().enumerate().map(|(g, &(v, _, _))| {
                Rectangle::new([(x0(g), 0.0), (x1(g), v)], color.filled())
            }))?;
            chart.draw_series(s.values.iter().enumerate().map(|(g, &(_, a, b))| {
                let mid = (x0(g) + x1(g)) / 2.0;
                PathElement::new(vec![(mid, a), (mid, b)], BLACK.stroke_width(2))
            }))?;
        }
        // Each group's name under the axis, from its first bar.
        for (g, name) in groups.iter().enumerate() {
            let (x, y) = chart.backend_coord(&(g as f64 + 0.1, lo - 0.05));
            root.draw(&Text::new(
                name.clone(),
                (x, y + 8),
                (FONT_FAMILY, 14).into_font(),
            ))?;
        }
        let labels: Vec<&str> = series.iter().map(|s| s.label.as_str()).collect();
        side_legend(root, width, &labels, Swatch::Box)
    })
}

/// Draws the report's plots into `out/plots/`: the value curves of the first trajectories of
/// every dataset (every method on one axes, each one's VOC in its legend) and the VOC per
/// dataset × method as grouped bars with the intervals. Returns the files, relative to `out`.
pub fn write_plots(report: &EvalReport, out: &Path) -> Result<Vec<String>> {
    let dir = out.join("plots");
    std::fs::create_dir_all(&dir).map_err(|source| Error::Io { path: dir, source })?;
    let mut plots = Vec::new();
    for (di, ds) in report.datasets.iter().enumerate() {
        for (k, (id, task)) in ds.plotted.iter().enumerate() {
            let labelled: Vec<String> = report
                .methods
                .iter()
                .enumerate()
                .map(|(mi, m)| {
                    let v = report.voc[mi][di]
                        .per_trajectory
                        .get(id)
                        .copied()
                        .unwrap_or(0.0);
                    format!("{} (VOC {v:.2})", m.label)
                })
                .collect();
            let series: Vec<Curve> = labelled
                .iter()
                .enumerate()
                .map(|(mi, label)| Curve {
                    label,
                    values: &report.curves[mi][di][k],
                })
                .collect();
            let name = format!("plots/curves_{}_{k}.png", safe_name(&ds.name));
            value_curves(
                &out.join(&name),
                &format!("{}: \"{task}\"", ds.name),
                &series,
            )?;
            plots.push(name);
        }
    }
    let groups: Vec<String> = report.datasets.iter().map(|d| d.name.clone()).collect();
    let bars: Vec<Bars> = report
        .methods
        .iter()
        .zip(&report.voc)
        .map(|(m, cells)| Bars {
            label: m.label.clone(),
            values: cells
                .iter()
                .map(|c| (c.voc, c.ci_lower, c.ci_upper))
                .collect(),
        })
        .collect();
    let title = format!(
        "VOC per dataset (vita {}, {:.0} % CI)",
        env!("CARGO_PKG_VERSION"),
        report.bootstrap.confidence * 100.0
    );
    bar_chart(&out.join("plots/voc.png"), &title, &groups, &bars)?;
    plots.push("plots/voc.png".to_string());
    Ok(plots)
}

/// `text` with every character but ASCII letters, digits, `-` and `_` as `_`.
fn safe_name(text: &str) -> String {
    text.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}
