//! A sweep's `summary.md` and its MAE–energy figure, built from
//! `results.csv` (see [`super`]): the mean ± sample standard deviation over
//! seeds per point, the PID beside it, the ratios, and a ranking.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::fs;
use std::path::Path;

use anyhow::{Result, anyhow, bail};
use eeac_common::task::Suite;
use plotters::coord::Shift;
use plotters::prelude::*;

use super::grid::{Grid, check_same_grid};
use super::results::{METRICS, ResultRow, csv_split, metric_index, read_results, write_atomic};
use super::{BEST_OF_LAST, EVAL_SEED, VALIDATION_SEED};
use crate::columns::{self, mean_std};
use crate::plot;

/// `eeac sweep --collect`: only (re)builds `summary.md` and the figure
/// from the `results.csv` in `out`, after checking, if `grid` is given,
/// that the sweep in `out` is that grid's.
pub fn collect(out: &Path, grid: Option<&Path>) -> Result<()> {
    if let Some(grid) = grid {
        check_same_grid(out, &Grid::load(grid)?)?;
    }
    if !out.join("results.csv").exists() {
        bail!("{} has no results.csv to collect", out.display());
    }
    build_outputs(out, true)
}

/// `0.690 ± 0.021`, or the mean alone for one seed.
fn pm(values: &[f64], decimals: usize) -> String {
    match mean_std(values) {
        (m, Some(s)) => format!("{m:.decimals$} ± {s:.decimals$}"),
        (m, None) => format!("{m:.decimals$}"),
    }
}

/// The rows of one point, gathered per (suite, noise, controller): each
/// metric's values over seeds.
struct PointRows {
    /// Point index.
    index: usize,
    /// Point name.
    name: String,
    /// Seeds with rows.
    seeds: BTreeSet<u64>,
    /// `(suite, noise, controller)` → per metric, the values over seeds.
    cells: BTreeMap<(String, bool, String), Vec<Vec<f64>>>,
}

impl PointRows {
    /// A metric's values over seeds, or none.
    fn values(&self, suite: &str, noise: bool, controller: &str, metric: usize) -> &[f64] {
        self.cells.get(&(suite.to_owned(), noise, controller.to_owned())).map_or(&[], |v| v[metric].as_slice())
    }

    /// A metric's mean over seeds.
    fn mean(&self, suite: &str, noise: bool, controller: &str, metric: usize) -> f64 {
        mean_std(self.values(suite, noise, controller, metric)).0
    }
}

/// Groups rows by point.
fn group(rows: &[ResultRow]) -> Vec<PointRows> {
    let mut points: BTreeMap<usize, PointRows> = BTreeMap::new();
    for r in rows {
        let p = points.entry(r.point).or_insert_with(|| PointRows {
            index: r.point,
            name: r.name.clone(),
            seeds: BTreeSet::new(),
            cells: BTreeMap::new(),
        });
        p.seeds.insert(r.seed);
        let cell = p
            .cells
            .entry((r.suite.clone(), r.actuator_noise, r.controller.clone()))
            .or_insert_with(|| vec![Vec::new(); METRICS.len()]);
        for (m, v) in r.values.iter().enumerate() {
            cell[m].push(*v);
        }
    }
    points.into_values().collect()
}

/// Suites present in the rows: those of `Suite::ALL` first, in its order,
/// then any others (from an older or newer eeac) by name.
fn suites_of(rows: &[ResultRow]) -> Vec<String> {
    let present: BTreeSet<&str> = rows.iter().map(|r| r.suite.as_str()).collect();
    let mut out: Vec<String> =
        Suite::ALL.iter().map(|s| s.name()).filter(|n| present.contains(n)).map(str::to_owned).collect();
    let others: Vec<String> =
        present.iter().filter(|n| !out.iter().any(|o| o == *n)).map(|n| (*n).to_owned()).collect();
    out.extend(others);
    out
}

/// Writes `summary.md` and the figure from `results.csv`, and prints the
/// ranking if asked to.
pub(super) fn build_outputs(out: &Path, print_ranking: bool) -> Result<()> {
    let rows = read_results(&out.join("results.csv"))?;
    if rows.is_empty() {
        eprintln!("no results yet in {}: nothing to summarise", out.join("results.csv").display());
        return Ok(());
    }
    let keys = read_point_keys(&out.join("points.csv"));
    let points = group(&rows);
    let title = out.file_name().map_or_else(|| out.display().to_string(), |n| n.to_string_lossy().into_owned());
    let (md, ranking) = summary_markdown(&title, &rows, &points, &keys);
    write_atomic(&out.join("summary.md"), md.as_bytes())?;
    draw_mae_energy(&out.join("mae-energy.png"), &points)?;
    if print_ranking {
        print!("{ranking}");
    }
    if print_ranking {
        eprintln!("summary written to {}", out.join("summary.md").display());
    }
    Ok(())
}

/// Each point's keys column of `points.csv`, by index (empty if missing).
fn read_point_keys(path: &Path) -> BTreeMap<usize, String> {
    let text = fs::read_to_string(path).unwrap_or_default();
    text.lines()
        .skip(1)
        .filter_map(csv_split)
        .filter_map(|f| Some((f.first()?.parse().ok()?, f.get(3)?.clone())))
        .collect()
}

/// The ranking table: points by mean `ep` MAE without actuator noise.
fn ranking_markdown(points: &[PointRows]) -> String {
    let (mae, energy) = (metric_index(columns::MAE), metric_index(columns::ENERGY_MECH));
    let ep = Suite::Ep.name();
    let mut order: Vec<&PointRows> = points.iter().collect();
    order.sort_by(|a, b| a.mean(ep, false, "policy", mae).total_cmp(&b.mean(ep, false, "policy", mae)));
    let mut md = String::from(
        "| rank | point | name | seeds | MAE (rad/s) | MAE / PID | shaft energy (J) | energy / PID | MAE, noise on (rad/s) |\n\
         |---|---|---|---|---|---|---|---|---|\n",
    );
    for (rank, p) in order.iter().enumerate() {
        let ratio = |m: usize| p.mean(ep, false, "policy", m) / p.mean(ep, false, "pid", m);
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {:.2} | {} | {:.2} | {} |",
            rank + 1,
            p.index,
            p.name,
            p.seeds.len(),
            pm(p.values(ep, false, "policy", mae), 3),
            ratio(mae),
            pm(p.values(ep, false, "policy", energy), 1),
            ratio(energy),
            pm(p.values(ep, true, "policy", mae), 3),
        );
    }
    md
}

/// `summary.md` and, separately, its ranking table.
fn summary_markdown(
    title: &str,
    rows: &[ResultRow],
    points: &[PointRows],
    keys: &BTreeMap<usize, String>,
) -> (String, String) {
    let episodes: BTreeSet<usize> = rows.iter().map(|r| r.episodes).collect();
    let select: BTreeSet<&str> = rows.iter().map(|r| r.select.as_str()).collect();
    let episodes = episodes.iter().map(usize::to_string).collect::<Vec<_>>().join(", ");
    let select = select.into_iter().collect::<Vec<_>>().join(", ");
    let mut md = String::new();
    let _ = writeln!(
        md,
        "# Sweep {title}\n\n{} points; {episodes} evaluation episodes per suite and actuator noise (seed {EVAL_SEED}), \
         the same for the policy and the PID and for every point (the base configuration's `[task]`: task keys of \
         the grid shape training only); checkpoint selection `{select}` (`best`: lowest MAE over the last \
         {BEST_OF_LAST} checkpoints on validation episodes of seed {VALIDATION_SEED}). Policy values are the mean ± \
         sample standard deviation over seeds; the PID does not depend on the seed.\n",
        points.len()
    );
    let ranking = ranking_markdown(points);
    let _ = writeln!(md, "## Ranking (`ep` suite, actuator noise off)\n\n{ranking}");
    md.push_str("![MAE against shaft energy](mae-energy.png)\n\n");
    let suites = suites_of(rows);
    for p in points {
        let _ = writeln!(md, "## Point {}: {}\n", p.index, p.name);
        let seeds: Vec<String> = p.seeds.iter().map(u64::to_string).collect();
        let _ = write!(md, "Seeds {}", seeds.join(", "));
        match keys.get(&p.index) {
            Some(k) if k != "{}" => {
                let _ = writeln!(md, "; keys `{k}`.\n");
            }
            _ => md.push_str(".\n\n"),
        }
        for suite in &suites {
            for noise in [false, true] {
                if p.values(suite, noise, "policy", 0).is_empty() && p.values(suite, noise, "pid", 0).is_empty() {
                    continue;
                }
                let _ = writeln!(
                    md,
                    "### `{suite}` suite, actuator noise {}\n\n| metric | policy ({} seeds) | PID | policy / PID |\n|---|---|---|---|",
                    if noise { "on" } else { "off" },
                    p.values(suite, noise, "policy", 0).len()
                );
                for (m, metric) in METRICS.iter().enumerate() {
                    let policy = p.values(suite, noise, "policy", m);
                    let pid = p.mean(suite, noise, "pid", m);
                    let ratio =
                        if metric.ratio { format!("{:.2}", mean_std(policy).0 / pid) } else { "–".to_owned() };
                    let d = metric.decimals;
                    let _ = writeln!(md, "| {} | {} | {pid:.d$} | {ratio} |", metric.label, pm(policy, d));
                }
                md.push('\n');
            }
        }
    }
    (md, ranking)
}

/// Draws MAE against shaft energy per point (mean over seeds with ±1 std
/// bars) and the PID, on the `ep` suite without actuator noise, to `png`
/// and an SVG beside it.
fn draw_mae_energy(png: &Path, points: &[PointRows]) -> Result<()> {
    let (mae, energy) = (metric_index(columns::MAE), metric_index(columns::ENERGY_MECH));
    let ep = Suite::Ep.name();
    // (label, x, x std, y, y std) per point.
    let policy: Vec<(String, f64, f64, f64, f64)> = points
        .iter()
        .filter(|p| !p.values(ep, false, "policy", mae).is_empty())
        .map(|p| {
            let (x, sx) = mean_std(p.values(ep, false, "policy", energy));
            let (y, sy) = mean_std(p.values(ep, false, "policy", mae));
            (p.index.to_string(), x, sx.unwrap_or(0.0), y, sy.unwrap_or(0.0))
        })
        .collect();
    // The PID differs between points only if their PID, airframe or task
    // does: one marker per distinct result, labelled with its points when
    // there are several.
    let mut pid: Vec<(Vec<usize>, f64, f64)> = Vec::new();
    for p in points {
        let (x, y) = (p.mean(ep, false, "pid", energy), p.mean(ep, false, "pid", mae));
        if !(x.is_finite() && y.is_finite()) {
            continue;
        }
        match pid.iter_mut().find(|q| q.1 == x && q.2 == y) {
            Some(q) => q.0.push(p.index),
            None => pid.push((vec![p.index], x, y)),
        }
    }
    let several = pid.len() > 1;
    let pid: Vec<(String, f64, f64)> = pid
        .into_iter()
        .map(|(idx, x, y)| {
            let label = if several {
                format!("PID ({})", idx.iter().map(usize::to_string).collect::<Vec<_>>().join(","))
            } else {
                "PID".to_owned()
            };
            (label, x, y)
        })
        .collect();
    if policy.is_empty() && pid.is_empty() {
        return Ok(());
    }
    plot::register_font()?;
    let size = (1000, 720);
    {
        let root = BitMapBackend::new(png, size).into_drawing_area();
        draw_scatter(&root, &policy, &pid)?;
        root.present().map_err(|e| anyhow!("cannot write {}: {e}", png.display()))?;
    }
    let svg = png.with_extension("svg");
    let root = SVGBackend::new(&svg, size).into_drawing_area();
    draw_scatter(&root, &policy, &pid)?;
    root.present().map_err(|e| anyhow!("cannot write {}: {e}", svg.display()))?;
    Ok(())
}

fn draw_scatter<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    policy: &[(String, f64, f64, f64, f64)],
    pid: &[(String, f64, f64)],
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("plotting failed: {e}");
    root.fill(&WHITE).map_err(err)?;
    let xs = policy.iter().flat_map(|p| [p.1 - p.2, p.1 + p.2]).chain(pid.iter().map(|p| p.1));
    let ys = policy.iter().flat_map(|p| [p.3 - p.4, p.3 + p.4]).chain(pid.iter().map(|p| p.2));
    let (x_lo, x_hi) = plot::bounds(xs.filter(|v| v.is_finite()), 0.08);
    let (y_lo, y_hi) = plot::bounds(ys.filter(|v| v.is_finite()), 0.08);
    let mut chart = ChartBuilder::on(root)
        .caption("MAE against shaft energy, ep suite, actuator noise off", ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(x_lo..x_hi, y_lo..y_hi)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("shaft energy (J/episode)")
        .y_desc("MAE (rad/s)")
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(err)?;
    let blue = plot::RUN_COLOURS[0];
    let bars = policy.iter().flat_map(|&(_, x, sx, y, sy)| {
        [
            PathElement::new(vec![(x - sx, y), (x + sx, y)], blue.mix(0.6).stroke_width(1)),
            PathElement::new(vec![(x, y - sy), (x, y + sy)], blue.mix(0.6).stroke_width(1)),
        ]
    });
    chart.draw_series(bars).map_err(err)?;
    chart
        .draw_series(policy.iter().map(|(label, x, _, y, _)| {
            EmptyElement::at((*x, *y))
                + Circle::new((0, 0), 5, blue.filled())
                + Text::new(label.clone(), (7, -18), ("sans-serif", 15))
        }))
        .map_err(err)?
        .label("points (mean ± 1 std over seeds), labelled by index")
        .legend(move |(x, y)| Circle::new((x + 10, y), 5, blue.filled()));
    chart
        .draw_series(pid.iter().map(|(label, x, y)| {
            EmptyElement::at((*x, *y))
                + Cross::new((0, 0), 7, RED.stroke_width(3))
                + Text::new(label.clone(), (9, -18), ("sans-serif", 15).into_font().color(&RED))
        }))
        .map_err(err)?
        .label("PID, same episodes")
        .legend(|(x, y)| Cross::new((x + 10, y), 6, RED.stroke_width(3)));
    crate::plot::draw_legend(&mut chart)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cell_shows_its_mean_and_sample_std() {
        assert_eq!(pm(&[1.0, 3.0], 2), "2.00 ± 1.41");
        assert_eq!(pm(&[2.0], 1), "2.0");
        assert_eq!(pm(&[], 1), "NaN");
    }
}
