//! PNG plots (feature `plot`): value curves, filmstrips (frames over their value curves)
//! and the VOC bar chart, drawn with plotters on a bitmap and the bundled DejaVu Sans
//! (assets/, its licence beside it), so no system font library is needed. Each is written
//! through the crate's atomic writer.

use std::path::Path;
use std::sync::Once;

use image::{imageops, RgbImage};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::EvalReport;
use vita_core::{Error, Result};

static FONT: Once = Once::new();

/// The family the bundled font is registered under (a name of its own, so that a program
/// drawing its own plots keeps its "sans-serif").
pub(crate) const FONT_FAMILY: &str = "vita-dejavu-sans";

/// Pixel size of legend labels. At 14 px DejaVu Sans rendered "clip-ft" so that it read as
/// "dlip-ft"; at 18 px the c and l stand apart.
const LEGEND_FONT: u32 = 18;

/// Registers the bundled font under [`FONT_FAMILY`] (once per process).
pub(crate) fn register_font() {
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
        // Drawn into memory, then encoded by the `image` crate the rest of the project uses
        // (plotters' own encoder would build a second, older `image`).
        let mut pixels = vec![0u8; width as usize * height as usize * 3];
        let render = |pixels: &mut [u8]| -> DrawResult {
            let root = BitMapBackend::with_buffer(pixels, (width, height)).into_drawing_area();
            root.fill(&WHITE)?;
            stamp(&root, width, height)?;
            draw(&root)?;
            root.present()?;
            Ok(())
        };
        render(&mut pixels).map_err(|e| {
            failure = Some(e.to_string());
            std::io::Error::other("cannot draw the plot")
        })?;
        image::save_buffer_with_format(
            tmp,
            &pixels,
            width,
            height,
            image::ExtendedColorType::Rgb8,
            image::ImageFormat::Png,
        )
        .map_err(std::io::Error::other)
    });
    match (written, failure) {
        (_, Some(reason)) => Err(Error::invalid(
            path.display(),
            format!("cannot draw the plot: {reason}"),
        )),
        (result, None) => Ok(result?),
    }
}

/// Narrowest legend column right of the plotting area, in pixels.
const LEGEND_WIDTH: u32 = 200;

/// Widest legend column, as a share of the plot's width: a label longer than that is cut
/// rather than squeezing the plot away.
const LEGEND_MOST_SHARE: f64 = 0.4;

/// Width of the legend column for `labels` in a plot `width` pixels wide: room for the swatch
/// and the longest label as the bundled font renders it, at least [`LEGEND_WIDTH`].
fn legend_width(labels: &[&str], width: u32) -> u32 {
    register_font();
    let font = (FONT_FAMILY, LEGEND_FONT).into_font();
    let longest = labels
        .iter()
        .filter_map(|l| font.box_size(l).ok())
        .map(|(w, _)| w)
        .max()
        .unwrap_or(0);
    // 10 px before the swatch, 30 for it, 15 after the text.
    let need = longest + 55;
    let most = (width as f64 * LEGEND_MOST_SHARE) as u32;
    need.clamp(LEGEND_WIDTH, most.max(LEGEND_WIDTH))
}

/// What a legend entry shows beside its label.
#[derive(Clone, Copy)]
enum Swatch {
    Line,
    Box,
}

/// Draws a legend in the column right of the plotting area: one entry per label, in its
/// palette color, from the top of the plotting area down.
fn side_legend(root: &Area, width: u32, labels: &[&str], swatch: Swatch) -> DrawResult {
    let x = (width - legend_width(labels, width) + 10) as i32;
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

/// The value axis of `values`: [0, 1], widened to hold every finite value (VLM-CL and
/// VLM-RM are not in (0, 1)).
pub(crate) fn value_range(values: impl IntoIterator<Item = f64>) -> (f64, f64) {
    values
        .into_iter()
        .filter(|v| v.is_finite())
        .fold((0f64, 1f64), |(lo, hi), v| (lo.min(v), hi.max(v)))
}

/// A frame axis's label: frames are whole numbers, so none between them ("4", not "4.0").
pub(crate) fn frame_label(x: &f64) -> String {
    match x.fract() == 0.0 {
        true => format!("{x:.0}"),
        false => String::new(),
    }
}

/// A chart of values against the frame index.
type CurveChart<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Draws the mesh (frame and value axes), a vertical guide line at each frame of `guides`
/// (across `lo..hi`, the value axis) and one line per curve in its palette color.
fn draw_curves(
    chart: &mut CurveChart,
    curves: &[Curve],
    guides: &[usize],
    (lo, hi): (f64, f64),
) -> DrawResult {
    chart
        .configure_mesh()
        .x_desc("frame")
        .y_desc("value")
        .x_label_formatter(&frame_label)
        .label_style((FONT_FAMILY, 14))
        .draw()?;
    // Guides in a color of their own: the mesh's lines often fall on the same frames.
    let guide = RGBColor(60, 100, 200).mix(0.4).stroke_width(2);
    let line = |t: usize| PathElement::new(vec![(t as f64, lo), (t as f64, hi)], guide);
    chart.draw_series(guides.iter().map(|&t| line(t)))?;
    for (i, c) in curves.iter().enumerate() {
        let color = Palette99::pick(i).to_rgba();
        let points = c.values.iter().enumerate().map(|(t, &v)| (t as f64, v));
        chart.draw_series(LineSeries::new(points, color.stroke_width(2)))?;
    }
    Ok(())
}

/// Draws value curves against the frame index into the PNG `path`, the legend beside them.
/// The value axis spans [0, 1], widened to hold every value (VLM-CL and VLM-RM are not in
/// (0, 1)).
pub fn value_curves(path: &Path, title: &str, curves: &[Curve]) -> Result<()> {
    let (lo, hi) = value_range(curves.iter().flat_map(|c| c.values.iter().copied()));
    let frames = curves
        .iter()
        .map(|c| c.values.len())
        .max()
        .unwrap_or(1)
        .max(2);
    let width = 1000;
    let labels: Vec<&str> = curves.iter().map(|c| c.label).collect();
    write_png(path, (width, 500), |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(title, (FONT_FAMILY, 22))
            .margin(15)
            .margin_right(legend_width(&labels, width))
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(0f64..(frames - 1) as f64, lo..hi)?;
        draw_curves(&mut chart, curves, &[], (lo, hi))?;
        side_legend(root, width, &labels, Swatch::Line)
    })
}

/// Most frames a [`filmstrip`] shows.
pub const FILMSTRIP_FRAMES: usize = 8;

/// Width of a [`filmstrip`] PNG, in pixels.
pub const FILMSTRIP_WIDTH: u32 = 1200;

/// Height of a [`filmstrip`] PNG, in pixels.
pub const FILMSTRIP_HEIGHT: u32 = 640;

/// Tallest thumbnail of a filmstrip, and the widest.
const THUMB_HEIGHT: u32 = 120;
const THUMB_WIDTH: u32 = 160;

/// Height of the row of thumbnails and their labels.
const STRIP_HEIGHT: u32 = THUMB_HEIGHT + 32;

/// `most` frames of `0..len` (all of them if fewer), evenly spaced, the first and the last
/// among them.
pub(crate) fn spaced_frames(len: usize, most: usize) -> Vec<usize> {
    let n = len.min(most.max(1));
    match n {
        0 => Vec::new(),
        1 => vec![0],
        _ => (0..n)
            .map(|i| ((i * (len - 1)) as f64 / (n - 1) as f64).round() as usize)
            .collect(),
    }
}

/// A filmstrip of a trajectory into the PNG `path` ([`FILMSTRIP_WIDTH`] ×
/// [`FILMSTRIP_HEIGHT`]): up to [`FILMSTRIP_FRAMES`] of `frames`, evenly spaced (the first and
/// the last among them), in a row across the top, each labelled `t = k`; under them the value
/// curves of every method as [`value_curves`] draws them (same palette, legend beside, value
/// axis [0, 1] widened to hold every value) over the frame axis, each thumbnail centred above
/// its frame on that axis, with a faint guide line at each of those frames.
///
/// `frames` are the trajectory's `T` frames (of any sizes); every curve has `T` values.
pub fn filmstrip(path: &Path, title: &str, frames: &[RgbImage], curves: &[Curve]) -> Result<()> {
    let bad = |reason: String| Error::invalid(path.display(), reason);
    let len = frames.len();
    if len == 0 {
        return Err(bad("a filmstrip needs at least one frame".to_string()));
    }
    if let Some(c) = curves.iter().find(|c| c.values.len() != len) {
        return Err(bad(format!(
            "curve '{}' has {} values for {len} frames; give one value per frame",
            c.label,
            c.values.len()
        )));
    }
    if let Some(t) = frames
        .iter()
        .position(|f| f.width() == 0 || f.height() == 0)
    {
        return Err(bad(format!("frame {t} has no pixels")));
    }
    let (lo, hi) = value_range(curves.iter().flat_map(|c| c.values.iter().copied()));
    let shown = spaced_frames(len, FILMSTRIP_FRAMES);
    let width = FILMSTRIP_WIDTH;
    let labels: Vec<&str> = curves.iter().map(|c| c.label).collect();
    write_png(path, (width, FILMSTRIP_HEIGHT), |root| {
        let body = root.titled(title, (FONT_FAMILY, 22))?;
        let (strip, lower) = body.split_vertically(STRIP_HEIGHT);
        // The left margin holds half of the first thumbnail, which sits over frame 0.
        let mut chart = ChartBuilder::on(&lower)
            .margin(15)
            .margin_left(40)
            .margin_right(legend_width(&labels, width))
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(0f64..(len.max(2) - 1) as f64, lo..hi)?;
        draw_curves(&mut chart, curves, &shown, (lo, hi))?;
        // The strip spans the whole width, so its x is the chart's backend x.
        let xs: Vec<i32> = shown
            .iter()
            .map(|&t| chart.backend_coord(&(t as f64, lo)).0)
            .collect();
        let gap = xs.windows(2).map(|w| w[1] - w[0]).min().unwrap_or(i32::MAX);
        let most_wide = (gap.saturating_sub(8).max(16) as u32).min(THUMB_WIDTH);
        for (&t, &x) in shown.iter().zip(&xs) {
            thumbnail(&strip, &frames[t], t, x, most_wide, width)?;
        }
        side_legend(&lower, width, &labels, Swatch::Line)
    })
}

/// Draws `frame` scaled into `most_wide × THUMB_HEIGHT` (its aspect kept), centred on `x`
/// (kept inside `width`), bottom-aligned in `strip`, framed, with `t = k` under it.
fn thumbnail(
    strip: &Area,
    frame: &RgbImage,
    t: usize,
    x: i32,
    most_wide: u32,
    width: u32,
) -> DrawResult {
    let (w, h) = (frame.width() as f64, frame.height() as f64);
    let scale = (most_wide as f64 / w).min(THUMB_HEIGHT as f64 / h);
    let (tw, th) = (
        ((w * scale).round() as u32).max(1),
        ((h * scale).round() as u32).max(1),
    );
    let thumb = imageops::resize(frame, tw, th, imageops::FilterType::Triangle);
    let x0 = (x - tw as i32 / 2).clamp(0, (width - tw) as i32);
    let y0 = 4 + (THUMB_HEIGHT - th) as i32;
    let bitmap = BitMapElement::with_owned_buffer((x0, y0), (tw, th), thumb.into_raw())
        .ok_or("thumbnail buffer of the wrong size")?;
    strip.draw(&bitmap)?;
    strip.draw(&Rectangle::new(
        [(x0 - 1, y0 - 1), (x0 + tw as i32, y0 + th as i32)],
        BLACK.mix(0.5).stroke_width(1),
    ))?;
    let font = (FONT_FAMILY, 15)
        .into_font()
        .color(&BLACK)
        .pos(Pos::new(HPos::Center, VPos::Top));
    strip.draw(&Text::new(
        format!("t = {t}"),
        (x, y0 + th as i32 + 6),
        font,
    ))?;
    Ok(())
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
    let labels: Vec<&str> = series.iter().map(|s| s.label.as_str()).collect();
    let width = (220 * groups.len().max(1) as u32 + LEGEND_WIDTH).clamp(1000, 2600);
    write_png(path, (width, 560), |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(title, (FONT_FAMILY, 22))
            .margin(15)
            .margin_right(legend_width(&labels, width))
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
        side_legend(root, width, &labels, Swatch::Box)
    })
}

/// Each method's legend entry for trajectory `id` of dataset `di`: "label (VOC x.xx)".
pub fn curve_labels(report: &EvalReport, di: usize, id: &str) -> Vec<String> {
    report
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
        .collect()
}

/// Every method's value curve of the `k`-th plotted trajectory of dataset `di`, under
/// `labels` ([`curve_labels`]).
pub fn curves_of<'a>(
    report: &'a EvalReport,
    di: usize,
    k: usize,
    labels: &'a [String],
) -> Vec<Curve<'a>> {
    labels
        .iter()
        .enumerate()
        .map(|(mi, label)| Curve {
            label,
            values: &report.curves[mi][di][k],
        })
        .collect()
}

/// Draws the report's plots into `out/plots/`: the value curves of the first trajectories of
/// every dataset (every method on one axes, each one's VOC in its legend) and the VOC per
/// dataset × method as grouped bars with the intervals. Returns the files, relative to `out`.
pub fn write_plots(report: &EvalReport, out: &Path) -> Result<Vec<String>> {
    let dir = out.join("plots");
    std::fs::create_dir_all(&dir).map_err(|source| Error::Io { path: dir, source })?;
    let mut plots = Vec::new();
    // Features of another precision than fp32 say so on every plot, as the demo's report
    // does (the stores' precisions when they differ: a plot does not tell its store).
    let mut kinds: Vec<&str> = Vec::new();
    for p in report.stores.iter().map(|s| s.precision) {
        if !kinds.contains(&p.name()) {
            kinds.push(p.name());
        }
    }
    let precision = match kinds.as_slice() {
        [] | ["fp32"] => String::new(),
        [one] => format!(", {one} features"),
        many => format!(", features of {} stores", many.join(" and ")),
    };
    for (di, ds) in report.datasets.iter().enumerate() {
        for (k, (id, task)) in ds.plotted.iter().enumerate() {
            let labelled = curve_labels(report, di, id);
            let series = curves_of(report, di, k, &labelled);
            let name = format!("plots/curves_{}_{k}.png", safe_name(&ds.name));
            value_curves(
                &out.join(&name),
                &format!("{}: \"{task}\"{precision}", ds.name),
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
        "VOC per dataset (vita {}, {:.0} % CI{precision})",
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spaced_frames_keep_the_ends_and_never_repeat() {
        assert_eq!(spaced_frames(0, 8), Vec::<usize>::new());
        assert_eq!(spaced_frames(1, 8), [0]);
        assert_eq!(spaced_frames(3, 8), [0, 1, 2]);
        assert_eq!(spaced_frames(9, 8), [0, 1, 2, 3, 5, 6, 7, 8]);
        assert_eq!(spaced_frames(50, 8), [0, 7, 14, 21, 28, 35, 42, 49]);
        for len in 1..40 {
            let shown = spaced_frames(len, FILMSTRIP_FRAMES);
            assert_eq!(shown.len(), len.min(FILMSTRIP_FRAMES));
            assert_eq!((shown[0], *shown.last().unwrap()), (0, len - 1));
            assert!(shown.windows(2).all(|w| w[0] < w[1]), "{len}: {shown:?}");
        }
    }

    /// A `w × h` frame of one color, brighter for a later `t`.
    fn frame(w: u32, h: u32, t: usize) -> RgbImage {
        RgbImage::from_pixel(w, h, image::Rgb([200, (20 * t) as u8, 40]))
    }

    #[test]
    fn filmstrip_writes_frames_over_their_curves() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("strip.png");
        let frames: Vec<RgbImage> = (0..12).map(|t| frame(64, 48, t)).collect();
        let rising: Vec<f64> = (0..12).map(|t| t as f64 / 11.0).collect();
        // A VLM-RM-like curve outside [0, 1] widens the axis instead of being cut off.
        let wide: Vec<f64> = (0..12).map(|t| 1.4 - 0.2 * t as f64).collect();
        let curves = [
            Curve {
                label: "vita",
                values: &rising,
            },
            Curve {
                label: "vlm-rm",
                values: &wide,
            },
        ];
        filmstrip(&path, "a trajectory", &frames, &curves).unwrap();
        let png = image::open(&path).unwrap().to_rgb8();
        assert_eq!(
            (png.width(), png.height()),
            (FILMSTRIP_WIDTH, FILMSTRIP_HEIGHT)
        );
        // The thumbnails are in the strip: their color is there, and nowhere in the chart.
        let near = |a: u8, b: u8| a.abs_diff(b) <= 1;
        let is_frame = |p: &image::Rgb<u8>| near(p[0], 200) && near(p[2], 40);
        let (strip, chart): (Vec<_>, Vec<_>) = png
            .enumerate_pixels()
            .filter(|(_, _, p)| is_frame(p))
            .partition(|(_, y, _)| *y < 40 + STRIP_HEIGHT);
        assert!(strip.len() > 8 * 40 * 30, "{} frame pixels", strip.len());
        assert!(
            chart.is_empty(),
            "{} frame pixels in the chart",
            chart.len()
        );
        // The first frame's thumbnail is the leftmost, the last frame's the rightmost.
        let first = frames[0].get_pixel(0, 0);
        let last = frames[11].get_pixel(0, 0);
        let xs = |want: &image::Rgb<u8>| {
            let xs: Vec<u32> = strip
                .iter()
                .filter(|(_, _, p)| near(p[1], want[1]))
                .map(|(x, _, _)| *x)
                .collect();
            (*xs.iter().min().unwrap(), *xs.iter().max().unwrap())
        };
        let ((first_lo, _), (_, last_hi)) = (xs(first), xs(last));
        assert!(first_lo < 120 && last_hi > FILMSTRIP_WIDTH - LEGEND_WIDTH - 100);
        assert!(!std::fs::read_dir(dir.path()).unwrap().any(|e| e
            .unwrap()
            .file_name()
            .to_string_lossy()
            .starts_with(".tmp")));
    }

    #[test]
    fn legend_column_holds_the_longest_label() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("curves.png");
        let values: Vec<f64> = (0..10).map(|t| t as f64 / 9.0).collect();
        let long = "vita-shuffle (VOC -0.61)";
        let curves = [
            Curve {
                label: "clock (VOC 1.00)",
                values: &values,
            },
            Curve {
                label: long,
                values: &values,
            },
        ];
        let font = (FONT_FAMILY, LEGEND_FONT).into_font();
        let text = font.box_size(long).unwrap().0;
        assert!(
            legend_width(&[long], 1000) >= text + 40,
            "{text} px of text"
        );
        assert_eq!(legend_width(&["vita"], 1000), LEGEND_WIDTH);
        value_curves(&path, "long labels", &curves).unwrap();
        // Nothing is drawn in the last columns above the version stamp: no label runs off
        // the edge (the old fixed 200-px column cut this one at "(VOC -0.6").
        let png = image::open(&path).unwrap().to_rgb8();
        let inked = (png.width() - 8..png.width())
            .flat_map(|x| (0..png.height() - 20).map(move |y| (x, y)))
            .filter(|&(x, y)| png.get_pixel(x, y).0.iter().any(|&c| c < 200))
            .count();
        assert_eq!(inked, 0);
    }

    #[test]
    fn filmstrip_refuses_curves_of_another_length() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("strip.png");
        let frames: Vec<RgbImage> = (0..3).map(|t| frame(8, 8, t)).collect();
        let values = [0.1, 0.2];
        let curve = Curve {
            label: "vita",
            values: &values,
        };
        let err = filmstrip(&path, "t", &frames, &[curve]).unwrap_err();
        assert!(err.to_string().contains("2 values for 3 frames"), "{err}");
        let err = filmstrip(&path, "t", &[], &[]).unwrap_err();
        assert!(err.to_string().contains("at least one frame"), "{err}");
        assert!(!path.exists());
        // One frame is a filmstrip too.
        filmstrip(&path, "one", &frames[..1], &[]).unwrap();
        assert!(path.is_file());
    }
}
