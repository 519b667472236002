//! Figures, as PNG and SVG, drawn with plotters and an embedded DejaVu Sans
//! (so no system font or fontconfig is needed).

use std::path::Path;
use std::sync::Once;

use anyhow::{Result, anyhow};
use eeac_common::eval::TraceRow;
use eeac_common::units::rad_s_to_rpm;
use plotters::coord::Shift;
use plotters::prelude::*;

/// DejaVu Sans (Bitstream Vera licence, see assets/fonts/DejaVu-LICENSE.txt).
static FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

/// Colours for successive runs; the PID is red, targets black.
pub const RUN_COLOURS: [RGBColor; 6] =
    [BLUE, RGBColor(0, 150, 0), MAGENTA, RGBColor(230, 140, 0), CYAN, RGBColor(120, 70, 20)];

/// Registers the embedded font as `sans-serif` (once per process).
pub(crate) fn register_font() -> Result<()> {
    static ONCE: Once = Once::new();
    let mut result = Ok(());
    ONCE.call_once(|| {
        result = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT)
            .map_err(|_| anyhow!("the embedded DejaVu Sans font did not parse"));
    });
    result
}

/// One line of a panel.
#[derive(Clone, Debug)]
pub struct Series {
    /// Legend entry.
    pub name: String,
    /// Line colour.
    pub colour: RGBColor,
    /// Points `(x, y)`; non-finite ones are skipped.
    pub points: Vec<(f64, f64)>,
}

/// One chart of a figure.
#[derive(Clone, Debug)]
pub struct Panel {
    /// Y-axis label.
    pub y_label: String,
    /// Lines to draw.
    pub series: Vec<Series>,
}

/// Draws `panels` stacked vertically, sharing the x axis, to `png` and to the
/// same path with an `.svg` extension.
pub fn figure(png: &Path, title: &str, x_label: &str, panels: &[Panel]) -> Result<()> {
    register_font()?;
    if panels.iter().all(|p| p.series.iter().all(|s| s.points.is_empty())) {
        return Err(anyhow!("nothing to plot for {}", png.display()));
    }
    let size = (1200, 260 * panels.len() as u32 + 40);
    {
        let root = BitMapBackend::new(png, size).into_drawing_area();
        draw(&root, title, x_label, panels)?;
        root.present().map_err(|e| anyhow!("cannot write {}: {e}", png.display()))?;
    }
    let svg = png.with_extension("svg");
    let root = SVGBackend::new(&svg, size).into_drawing_area();
    draw(&root, title, x_label, panels)?;
    root.present().map_err(|e| anyhow!("cannot write {}: {e}", svg.display()))?;
    Ok(())
}

fn draw<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, title: &str, x_label: &str, panels: &[Panel]) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("plotting failed: {e}");
    root.fill(&WHITE).map_err(err)?;
    let root = root.titled(title, ("sans-serif", 24)).map_err(err)?;
    let areas = root.split_evenly((panels.len(), 1));
    let finite = |p: &&(f64, f64)| p.0.is_finite() && p.1.is_finite();
    let xs = panels.iter().flat_map(|p| p.series.iter().flat_map(|s| s.points.iter().filter(finite).map(|p| p.0)));
    let (x_lo, x_hi) = bounds(xs, 0.0);
    for (panel, area) in panels.iter().zip(areas.iter()) {
        let ys = panel.series.iter().flat_map(|s| s.points.iter().filter(finite).map(|p| p.1));
        let (lo, hi) = bounds(ys, 0.08);
        let mut chart = ChartBuilder::on(area)
            .margin(8)
            .x_label_area_size(32)
            .y_label_area_size(70)
            .build_cartesian_2d(x_lo..x_hi, lo..hi)
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc(panel.y_label.as_str())
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(err)?;
        for s in &panel.series {
            let colour = s.colour;
            chart
                .draw_series(LineSeries::new(s.points.iter().filter(finite).copied(), colour.stroke_width(2)))
                .map_err(err)?
                .label(s.name.as_str())
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], colour.stroke_width(2)));
        }
        draw_legend(&mut chart)?;
    }
    Ok(())
}

/// Draws the series labels of `chart` in its upper right corner, in the
/// one legend style of every figure.
pub(crate) fn draw_legend<'a, DB: DrawingBackend + 'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
) -> Result<()> {
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()
        .map_err(|e| anyhow!("plotting failed: {e}"))
}

/// Plots a trace: roll, pitch and yaw rate against target, and the rotor
/// speeds.
pub fn trace(png: &Path, rows: &[TraceRow], title: &str) -> Result<()> {
    if rows.is_empty() {
        return Err(anyhow!("nothing to plot: the trace is empty"));
    }
    let mut panels: Vec<Panel> = ["roll", "pitch", "yaw"]
        .iter()
        .enumerate()
        .map(|(a, name)| Panel {
            y_label: format!("{name} rate (rad/s)"),
            series: vec![
                Series {
                    name: "target".into(),
                    colour: BLACK,
                    points: rows.iter().map(|r| (r.t_s, r.target_rad_s[a])).collect(),
                },
                Series {
                    name: "rate".into(),
                    colour: BLUE,
                    points: rows.iter().map(|r| (r.t_s, r.omega_rad_s[a])).collect(),
                },
            ],
        })
        .collect();
    panels.push(Panel {
        y_label: "rotor speed (RPM)".into(),
        series: (0..4)
            .map(|i| Series {
                name: format!("motor {}", i + 1),
                colour: [RED, RGBColor(0, 150, 0), MAGENTA, CYAN][i],
                points: rows.iter().map(|r| (r.t_s, rad_s_to_rpm(r.rotor_rad_s[i]))).collect(),
            })
            .collect(),
    });
    figure(png, title, "time (s)", &panels)
}

/// A padded value range that is never empty (`pad` as a fraction of the
/// span).
pub(crate) fn bounds(values: impl Iterator<Item = f64>, pad: f64) -> (f64, f64) {
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
    if !lo.is_finite() || !hi.is_finite() {
        return (-1.0, 1.0);
    }
    let margin = ((hi - lo) * pad).max(if pad > 0.0 { 1e-3 } else { 0.0 });
    if hi - lo < 1e-12 { (lo - 1.0, hi + 1.0) } else { (lo - margin, hi + margin) }
}
