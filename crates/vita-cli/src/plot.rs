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

/// One curve of a plot.
pub struct Curve<'a> {
    /// Legend label.
    pub label: &'a str,
    /// Values per frame.
    pub values: &'a [f64],
}

/// Draws value curves against the frame index into the PNG `path`; values are in [0, 1].
pub fn value_curves(path: &Path, title: &str, curves: &[Curve]) -> Result<()> {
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
    let frames = curves
        .iter()
        .map(|c| c.values.len())
        .max()
        .unwrap_or(1)
        .max(2);
    let draw = || -> Result<(), Box<dyn std::error::Error>> {
        let root = BitMapBackend::new(&tmp, (800, 500)).into_drawing_area();
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 22))
            .margin(15)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(0f64..(frames - 1) as f64, 0f64..1f64)?;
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
        root.present()?;
        Ok(())
    };
    draw().map_err(|e| anyhow!("{}: cannot draw the plot: {e}", path.display()))?;
    std::fs::rename(&tmp, path).with_context(|| path.display().to_string())
}
