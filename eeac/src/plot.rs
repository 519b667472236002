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

fn register_font() -> Result<()> {
    static ONCE: Once = Once::new();
    let mut result = Ok(());
    ONCE.call_once(|| {
        result = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT)
            .map_err(|_| anyhow!("the embedded DejaVu Sans font did not parse"));
    });
    result
}

/// Plots a trace (roll, pitch and yaw rate against target, and the rotor
/// speeds) to `png` and to the same path with an `.svg` extension.
pub fn trace(png: &Path, rows: &[TraceRow], title: &str) -> Result<()> {
    register_font()?;
    if rows.is_empty() {
        return Err(anyhow!("nothing to plot: the trace is empty"));
    }
    let size = (1200, 1000);
    {
        let root = BitMapBackend::new(png, size).into_drawing_area();
        draw_trace(&root, rows, title)?;
        root.present().map_err(|e| anyhow!("cannot write {}: {e}", png.display()))?;
    }
    let svg = png.with_extension("svg");
    let root = SVGBackend::new(&svg, size).into_drawing_area();
    draw_trace(&root, rows, title)?;
    root.present().map_err(|e| anyhow!("cannot write {}: {e}", svg.display()))?;
    Ok(())
}

fn draw_trace<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, rows: &[TraceRow], title: &str) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("plotting failed: {e}");
    root.fill(&WHITE).map_err(err)?;
    let root = root.titled(title, ("sans-serif", 24)).map_err(err)?;
    let panels = root.split_evenly((4, 1));
    let t_end = rows.last().map_or(1.0, |r| r.t_s);
    let names = ["roll", "pitch", "yaw"];
    for (axis, panel) in panels.iter().take(3).enumerate() {
        let values = rows.iter().flat_map(|r| [r.target_rad_s[axis], r.omega_rad_s[axis]]);
        let (lo, hi) = bounds(values);
        let mut chart = ChartBuilder::on(panel)
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..t_end, lo..hi)
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("time (s)")
            .y_desc(format!("{} rate (rad/s)", names[axis]))
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(err)?;
        chart
            .draw_series(LineSeries::new(rows.iter().map(|r| (r.t_s, r.target_rad_s[axis])), BLACK.stroke_width(2)))
            .map_err(err)?
            .label("target")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLACK.stroke_width(2)));
        chart
            .draw_series(LineSeries::new(rows.iter().map(|r| (r.t_s, r.omega_rad_s[axis])), BLUE.stroke_width(2)))
            .map_err(err)?
            .label("rate")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLUE.stroke_width(2)));
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()
            .map_err(err)?;
    }
    let (lo, hi) = bounds(rows.iter().flat_map(|r| r.rotor_rad_s.map(rad_s_to_rpm)));
    let mut chart = ChartBuilder::on(&panels[3])
        .margin(8)
        .x_label_area_size(30)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..t_end, lo.min(0.0)..hi)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("time (s)")
        .y_desc("rotor speed (RPM)")
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(err)?;
    for (i, colour) in [RED, GREEN, MAGENTA, CYAN].into_iter().enumerate() {
        chart
            .draw_series(LineSeries::new(rows.iter().map(|r| (r.t_s, rad_s_to_rpm(r.rotor_rad_s[i]))), colour))
            .map_err(err)?
            .label(format!("motor {}", i + 1))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], colour));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()
        .map_err(err)?;
    Ok(())
}

/// A padded value range that is never empty.
fn bounds(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
    if !lo.is_finite() || !hi.is_finite() {
        return (-1.0, 1.0);
    }
    let pad = ((hi - lo) * 0.08).max(0.1);
    (lo - pad, hi + pad)
}
