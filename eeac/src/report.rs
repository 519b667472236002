//! `eeac report`: evaluates the checkpoints of any number of runs and
//! sweeps, draws the paper's figures and the learning curves, and ranks
//! everything on every metric in a Markdown summary.
//!
//! All runs and the PID are evaluated in one environment, so their numbers
//! compare: the configuration of the first run (or `--config`), on the `ep`
//! suite, with `--actuator-noise` applied, over the same seeded episodes.
//!
//! A `--run` directory that holds a `sweep.toml` is an `eeac sweep` output:
//! each of its points (`runs/<index>-<name>/`) becomes one entry of the
//! ranking, `<sweep>/<point>`, whose metrics are the mean ± sample standard
//! deviation over the point's seed runs (`s1`, `s2`, ...); of those only the
//! newest checkpoint is evaluated. Of a plain run every checkpoint is (or
//! every `--every`-th), and the newest is what it is ranked on.
//!
//! | file | what |
//! |---|---|
//! | `learning.png` | episodic return and measured rate error while training (from `progress.csv`) |
//! | `fig7.png` | MAE, mean motor speed, mean motor-speed change, mean reward per checkpoint (paper Fig. 7a–d) |
//! | `fig8.png` | energy per checkpoint, the paper's eq. (10) and shaft energy (paper Fig. 8) |
//! | `fig9.png` | step-suite response of each run's last checkpoint against the PID (paper Fig. 9) |
//! | `checkpoints.csv` | every evaluated checkpoint's metrics |
//! | `summary.md` | last checkpoints against the PID, and the ranking of every run, sweep point and the PID on each metric |
//! | `tb/` | TensorBoard: `tb/runs/<run>/` and `tb/PID/` the metrics of `checkpoints.csv` as `eval/<column>` scalars at each checkpoint's step, `tb/figures/` the figures as images (rewritten on each report) |
//!
//! Every figure is also written as SVG.

use std::fmt::Write as _;
use std::fs;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use eeac_common::Config;
use eeac_common::agent::{Agent, PolicyController};
use eeac_common::eval::{self, Controller, TraceRow};
use eeac_common::metrics::Summary;
use eeac_common::pid::PidController;
use eeac_common::task::Suite;
use eeac_learner::store;
use eeac_learner::tensorboard::EventWriter;
use indicatif::{ProgressBar, ProgressStyle};
use plotters::style::{BLACK, RED, RGBColor};

use crate::columns::{self, Column, mean_std};
use crate::plot::{self, Panel, RUN_COLOURS, Series};

/// What the ranking compares: a run, or a sweep point with its seed runs.
#[derive(Clone, Debug, PartialEq, Eq)]
struct Entry {
    /// Label: the run's directory name, or `<sweep>/<point>`.
    name: String,
    /// Run directories.
    runs: Vec<PathBuf>,
    /// Whether it comes from a sweep (then only the newest checkpoint of
    /// each run is evaluated).
    sweep: bool,
}

/// The final path component of `dir`, or the whole path.
fn dir_name(dir: &Path) -> String {
    dir.file_name().map_or_else(|| dir.display().to_string(), |n| n.to_string_lossy().into_owned())
}

/// Subdirectories of `dir`, sorted by name with numeric prefixes in number
/// order (`2-x` before `10-y`).
fn subdirs(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut dirs: Vec<PathBuf> = fs::read_dir(dir)
        .with_context(|| format!("cannot read {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_dir())
        .collect();
    let key = |p: &PathBuf| {
        let name = dir_name(p);
        let digits: String =
            name.chars().skip_while(|c| !c.is_ascii_digit()).take_while(char::is_ascii_digit).collect();
        (digits.parse::<u64>().unwrap_or(u64::MAX), name)
    };
    dirs.sort_by_key(key);
    Ok(dirs)
}

/// The entries a `--run` directory stands for: itself, or every point of a
/// sweep.
fn expand(dir: &Path) -> Result<Vec<Entry>> {
    if !dir.join("sweep.toml").is_file() {
        return Ok(vec![Entry { name: dir_name(dir), runs: vec![dir.to_path_buf()], sweep: false }]);
    }
    let sweep = dir_name(dir);
    let mut entries = Vec::new();
    for point in subdirs(&dir.join("runs"))? {
        let runs: Vec<PathBuf> = subdirs(&point)?.into_iter().filter(|r| r.join("checkpoints").is_dir()).collect();
        if !runs.is_empty() {
            entries.push(Entry { name: format!("{sweep}/{}", dir_name(&point)), runs, sweep: true });
        }
    }
    if entries.is_empty() {
        bail!("sweep {} has no trained runs yet", dir.display());
    }
    Ok(entries)
}

/// One run's evaluated checkpoints.
struct RunReport {
    /// Label (the directory name).
    name: String,
    /// `(step, summary)` per evaluated checkpoint.
    checkpoints: Vec<(u64, Summary)>,
    /// `(step, episodic return, rate error)` from `progress.csv`.
    progress: Vec<(f64, f64, f64)>,
    /// Controller of the last checkpoint, for the step-response figure.
    last: Option<PolicyController>,
    /// Index of the entry it belongs to.
    entry: usize,
}

/// Reads `(global_step, charts/episodic_return, charts/mean_abs_rate_error_rad_s)`
/// rows of a `progress.csv`, skipping updates in which no episode ended.
fn read_progress(path: &Path) -> Result<Vec<(f64, f64, f64)>> {
    let text = fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().context("progress.csv is empty")?.split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).with_context(|| format!("no column {name}"));
    let (s, r, e) = (col("global_step")?, col("charts/episodic_return")?, col("charts/mean_abs_rate_error_rad_s")?);
    let len = col("charts/episodic_length")?;
    let mut out = Vec::new();
    for line in lines {
        let f: Vec<&str> = line.split(',').collect();
        let num = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok());
        // Rows of updates in which no episode ended have empty fields (or,
        // in older files, zeros with length 0): skip them.
        if let (Some(step), Some(ret), Some(err), Some(length)) = (num(s), num(r), num(e), num(len))
            && ret.is_finite()
            && length > 0.0
        {
            out.push((step, ret, err));
        }
    }
    Ok(out)
}

/// What a report evaluates, and how: the flags of `eeac report`.
pub struct Request {
    /// The evaluation configuration (`None`: the first run's
    /// `config.toml`).
    pub config: Option<Config>,
    /// Run directories and sweep output directories.
    pub runs: Vec<PathBuf>,
    /// Output directory for figures, CSV and summary.
    pub out: PathBuf,
    /// Episodes per checkpoint.
    pub episodes: usize,
    /// Evaluation seed.
    pub seed: u64,
    /// Actuator noise on or off (`None`: the configuration's).
    pub actuator_noise: Option<bool>,
    /// Evaluate every this many checkpoints of a run (the last one always).
    pub every: u64,
}

/// Writes the report `request` asks for into its `out` directory, and
/// prints its summary.
pub fn write(request: &Request) -> Result<()> {
    if request.runs.is_empty() {
        bail!("give at least one --run DIR");
    }
    let mut entries = Vec::new();
    for dir in &request.runs {
        entries.extend(expand(dir)?);
    }
    let mut config = match &request.config {
        Some(config) => config.clone(),
        None => crate::config::load_saved(&entries[0].runs[0].join("config.toml"))?,
    };
    config.task.suite = Suite::Ep;
    if let Some(on) = request.actuator_noise {
        config.actuator_noise.set_for_evaluation(on);
    }
    fs::create_dir_all(&request.out).with_context(|| format!("cannot create {}", request.out.display()))?;

    // (entry index, run label, run directory, checkpoints to evaluate).
    type Planned = (usize, String, PathBuf, Vec<(u64, PathBuf)>);
    let mut plan: Vec<Planned> = Vec::new();
    for (e, entry) in entries.iter().enumerate() {
        for dir in &entry.runs {
            let all = store::list(&dir.join("checkpoints"))?;
            if all.is_empty() {
                bail!("{} has no checkpoints", dir.display());
            }
            let n = all.len();
            let chosen: Vec<(u64, PathBuf)> = all
                .into_iter()
                .enumerate()
                .filter(|(i, _)| (!entry.sweep && (*i as u64).is_multiple_of(request.every)) || *i == n - 1)
                .map(|(_, c)| c)
                .collect();
            let name = if entry.sweep { format!("{}/{}", entry.name, dir_name(dir)) } else { entry.name.clone() };
            plan.push((e, name, dir.clone(), chosen));
        }
    }
    let total: usize = plan.iter().map(|(_, _, _, c)| c.len()).sum();
    let bar = if std::io::stderr().is_terminal() { ProgressBar::new(total as u64) } else { ProgressBar::hidden() };
    bar.set_style(
        ProgressStyle::with_template("evaluating checkpoints [{wide_bar}] {pos}/{len}  ETA {eta}  {msg}")
            .expect("the template is valid"),
    );

    // Without a terminal the bar is hidden: a line per progress interval
    // shows the evaluation moving instead.
    let mut cadence = crate::run::Cadence::new();
    if bar.is_hidden() {
        eprintln!("evaluating {total} checkpoints of {} runs", plan.len());
    }

    let episodes = request.episodes;
    let pid_summary = evaluate_pid(&config, episodes, request.seed)?;
    let mut reports = Vec::new();
    for (entry, name, dir, checkpoints) in plan {
        let mut rows = Vec::new();
        let mut last = None;
        for (step, path) in checkpoints {
            bar.set_message(format!("{name} step {step}"));
            let checkpoint = match store::load(&path) {
                Ok(c) => c,
                Err(e) => {
                    bar.suspend(|| eprintln!("skipping {}: {e}", path.display()));
                    bar.inc(1);
                    continue;
                }
            };
            let (summary, controller) = evaluate_checkpoint(&config, &checkpoint, episodes, request.seed)?;
            rows.push((step, summary));
            last = Some(controller);
            bar.inc(1);
            if bar.is_hidden() && cadence.due() {
                eprintln!("evaluated {} / {total} checkpoints (last: {name} step {step})", bar.position());
            }
        }
        let progress = read_progress(&dir.join("progress.csv")).unwrap_or_default();
        reports.push(RunReport { name, checkpoints: rows, progress, last, entry });
    }
    bar.finish_and_clear();

    write_checkpoints_csv(&request.out.join("checkpoints.csv"), &reports)?;
    draw_learning(&request.out, &reports)?;
    let curves: Vec<(String, Vec<(u64, Summary)>)> =
        reports.iter().map(|r| (r.name.clone(), r.checkpoints.clone())).collect();
    draw_fig7_fig8(&request.out, &curves, &pid_summary)?;
    draw_fig9(&request.out, &config, &mut reports, request.seed)?;
    write_tensorboard(&request.out, &reports, &pid_summary)?;
    let mut md = summary_markdown(&config, episodes, request.seed, &reports, &pid_summary);
    md.push_str(&ranking_markdown(&rank_entries(&entries, &reports, &pid_summary)));
    fs::write(request.out.join("summary.md"), &md).context("cannot write summary.md")?;
    print!("{md}");
    eprintln!("report written to {}", request.out.display());
    Ok(())
}

fn colour(i: usize) -> RGBColor {
    RUN_COLOURS[i % RUN_COLOURS.len()]
}

/// The metric columns of `checkpoints.csv`, in order, after `run` and
/// `step`; the TensorBoard scalars are `eval/<column>`.
const CHECKPOINT_COLUMNS: [Column; 12] = [
    columns::MAE,
    columns::MAE_ROLL,
    columns::MAE_PITCH,
    columns::MAE_YAW,
    columns::MOTOR,
    columns::MOTOR_DELTA,
    columns::REWARD_EEAC,
    columns::REWARD_GYMFC,
    columns::ENERGY_PAPER,
    columns::ENERGY_PAPER_SUM,
    columns::ENERGY_MECH,
    columns::MECH_POWER,
];

/// Evaluates one checkpoint as every checkpoint of a report is evaluated:
/// its deterministic policy with the normaliser and observation layout it
/// was trained with, in `config` (the report's evaluation environment),
/// over `episodes` episodes of `seed`. Returns the summary and the
/// controller. `eeac follow` calls this too, so its numbers are the
/// report's.
pub fn evaluate_checkpoint(
    config: &Config,
    checkpoint: &eeac_common::checkpoint::Checkpoint,
    episodes: usize,
    seed: u64,
) -> Result<(Summary, PolicyController)> {
    let (agent, trained) = Agent::from_checkpoint(checkpoint)?;
    let mut controller = PolicyController::trained_with(&agent, &trained);
    let summary = Summary::of(&eval::evaluate(config, &mut controller, episodes, seed, None)?);
    Ok((summary, controller))
}

/// Evaluates the PID as a report does, on the same episodes as the
/// checkpoints.
pub fn evaluate_pid(config: &Config, episodes: usize, seed: u64) -> Result<Summary> {
    let mut pid = PidController::new(config.pid.clone(), config.sim.dt_s);
    Ok(Summary::of(&eval::evaluate(config, &mut pid, episodes, seed, None)?))
}

/// The header line of `checkpoints.csv` (without the newline).
pub fn checkpoints_header() -> String {
    format!("run,step,{}", columns::header(&CHECKPOINT_COLUMNS))
}

/// One row of `checkpoints.csv` (without the newline). Numbers are written
/// in Rust's shortest round-trip form, so [`parse_checkpoint_row`] reads
/// back the same bits.
pub fn checkpoint_row(run: &str, step: u64, s: &Summary) -> String {
    let mut row = format!("{run},{step}");
    for c in CHECKPOINT_COLUMNS {
        row.push(',');
        row.push_str(&(c.get)(s).to_string());
    }
    row
}

/// Reads a row written by [`checkpoint_row`] back: the run, the step and
/// the summary's columns (the fields the CSV does not hold keep their
/// defaults).
pub fn parse_checkpoint_row(line: &str) -> Result<(String, u64, Summary)> {
    let fields: Vec<&str> = line.split(',').collect();
    let expected = 2 + CHECKPOINT_COLUMNS.len();
    if fields.len() != expected {
        bail!("a checkpoints.csv row has {} fields, not {expected}: `{line}`", fields.len());
    }
    let step: u64 = fields[1].parse().with_context(|| format!("bad step `{}` in `{line}`", fields[1]))?;
    let mut summary = Summary::default();
    for (c, field) in CHECKPOINT_COLUMNS.iter().zip(&fields[2..]) {
        (c.set)(&mut summary, field.parse().with_context(|| format!("bad number `{field}` in `{line}`"))?);
    }
    Ok((fields[0].to_owned(), step, summary))
}

fn write_checkpoints_csv(path: &Path, reports: &[RunReport]) -> Result<()> {
    let mut text = format!("{}\n", checkpoints_header());
    for r in reports {
        for (step, s) in &r.checkpoints {
            writeln!(text, "{}", checkpoint_row(&r.name, *step, s))?;
        }
    }
    fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))
}

/// Width and height of a PNG, from its `IHDR` chunk.
fn png_size(png: &[u8]) -> Option<(u32, u32)> {
    if png.get(..8)? != b"\x89PNG\r\n\x1a\n" || png.get(12..16)? != b"IHDR" {
        return None;
    }
    let be = |at: usize| png.get(at..at + 4).map(|b| u32::from_be_bytes(b.try_into().expect("4 bytes")));
    Some((be(16)?, be(20)?))
}

/// The report's TensorBoard files under `out/tb/` (replaced each time, so a
/// report run twice shows each point once): every run's evaluated
/// checkpoints and the PID (at the first and last step, a flat reference
/// line) as `eval/<metric>` scalars, and the figures as images.
fn write_tensorboard(out: &Path, reports: &[RunReport], pid: &Summary) -> Result<()> {
    let tb = out.join("tb");
    if tb.exists() {
        fs::remove_dir_all(&tb).with_context(|| format!("cannot replace {}", tb.display()))?;
    }
    let scalars = |s: &Summary| -> Vec<(String, f64)> {
        CHECKPOINT_COLUMNS.iter().map(|c| (format!("eval/{}", c.name), (c.get)(s))).collect()
    };
    let write = |w: &mut EventWriter, step: u64, s: &Summary| -> Result<()> {
        let values = scalars(s);
        let refs: Vec<(&str, f64)> = values.iter().map(|(n, v)| (n.as_str(), *v)).collect();
        Ok(w.scalars(step, &refs)?)
    };
    let mut last_step = 0;
    for r in reports {
        let mut w = EventWriter::create(&tb.join("runs").join(&r.name))?;
        for (step, s) in &r.checkpoints {
            write(&mut w, *step, s)?;
            last_step = last_step.max(*step);
        }
    }
    let mut w = EventWriter::create(&tb.join("PID"))?;
    write(&mut w, 0, pid)?;
    if last_step > 0 {
        write(&mut w, last_step, pid)?;
    }
    let mut w = EventWriter::create(&tb.join("figures"))?;
    for name in ["learning", "fig7", "fig8", "fig9"] {
        let path = out.join(format!("{name}.png"));
        let Ok(png) = fs::read(&path) else { continue };
        let (width, height) = png_size(&png).with_context(|| format!("{} is not a PNG", path.display()))?;
        w.image(last_step, &format!("figures/{name}"), &png, width, height)?;
    }
    Ok(())
}

/// Number of updates the learning curves average over.
const SMOOTHING: usize = 25;

/// Trailing mean over `window` points.
fn smooth(points: &[(f64, f64)], window: usize) -> Vec<(f64, f64)> {
    let mut sum = 0.0;
    points
        .iter()
        .enumerate()
        .map(|(i, &(x, y))| {
            sum += y;
            if i >= window {
                sum -= points[i - window].1;
            }
            (x, sum / (i + 1).min(window) as f64)
        })
        .collect()
}

fn draw_learning(out: &Path, reports: &[RunReport]) -> Result<()> {
    let series = |f: fn(&(f64, f64, f64)) -> f64| -> Vec<Series> {
        reports
            .iter()
            .enumerate()
            .map(|(i, r)| {
                let raw: Vec<(f64, f64)> = r.progress.iter().map(|p| (p.0 / 1e6, f(p))).collect();
                Series { name: r.name.clone(), colour: colour(i), points: smooth(&raw, SMOOTHING) }
            })
            .collect()
    };
    if reports.iter().all(|r| r.progress.is_empty()) {
        return Ok(());
    }
    plot::figure(
        &out.join("learning.png"),
        "Learning curves (training episodes with each run's own reward and noise; mean of 25 updates)",
        "environment steps (millions)",
        &[
            Panel { y_label: "episodic return".into(), series: series(|p| p.1) },
            Panel { y_label: "measured |rate error| (rad/s)".into(), series: series(|p| p.2) },
        ],
    )
}

/// Draws `fig7` and `fig8` (PNG and SVG) into `out`: one curve per
/// `(run name, (step, summary) per checkpoint)`, and the PID as a flat
/// line.
pub fn draw_fig7_fig8(out: &Path, runs: &[(String, Vec<(u64, Summary)>)], pid: &Summary) -> Result<()> {
    let x_max = runs.iter().flat_map(|r| r.1.iter().map(|c| c.0)).max().unwrap_or(1) as f64 / 1e6;
    let panel = |label: &str, f: fn(&Summary) -> f64| -> Panel {
        let mut series: Vec<Series> = runs
            .iter()
            .enumerate()
            .map(|(i, (name, checkpoints))| Series {
                name: name.clone(),
                colour: colour(i),
                points: checkpoints.iter().map(|(s, m)| (*s as f64 / 1e6, f(m))).collect(),
            })
            .collect();
        series.push(Series { name: "PID".into(), colour: RED, points: vec![(0.0, f(pid)), (x_max, f(pid))] });
        Panel { y_label: label.into(), series }
    };
    plot::figure(
        &out.join("fig7.png"),
        "Checkpoints against the PID (paper Fig. 7)",
        "environment steps (millions)",
        &[
            panel("MAE (rad/s)", |s| s.mae_rad_s),
            panel("mean motor speed (RPM)", |s| s.mean_motor_rpm),
            panel("mean motor change (RPM/step)", |s| s.mean_motor_delta_rpm),
            panel("mean eeac reward", |s| s.mean_reward_eeac),
        ],
    )?;
    plot::figure(
        &out.join("fig8.png"),
        "Energy per episode (paper Fig. 8)",
        "environment steps (millions)",
        &[
            panel("paper eq. (10), summed over steps", |s| s.energy_paper_sum),
            panel("shaft energy (J)", |s| s.energy_mech_j),
        ],
    )
}

fn draw_fig9(out: &Path, config: &Config, reports: &mut [RunReport], seed: u64) -> Result<()> {
    let mut step = config.clone();
    step.task.suite = Suite::Step;
    let trace = |c: &mut dyn Controller| -> Result<Vec<TraceRow>> {
        let mut rows = Vec::new();
        eval::evaluate(&step, c, 1, seed, Some(&mut rows))?;
        Ok(rows)
    };
    let mut pid = PidController::new(config.pid.clone(), config.sim.dt_s);
    let pid_rows = trace(&mut pid)?;
    let mut runs = Vec::new();
    for (i, r) in reports.iter_mut().enumerate() {
        if let Some(c) = r.last.as_mut() {
            runs.push((r.name.clone(), colour(i), trace(c)?));
        }
    }
    let panels: Vec<Panel> = ["roll", "pitch", "yaw"]
        .iter()
        .enumerate()
        .map(|(a, name)| {
            let pts = |rows: &[TraceRow]| rows.iter().map(|r| (r.t_s, r.omega_rad_s[a])).collect();
            let mut series = vec![Series {
                name: "target".into(),
                colour: BLACK,
                points: pid_rows.iter().map(|r| (r.t_s, r.target_rad_s[a])).collect(),
            }];
            series.push(Series { name: "PID".into(), colour: RED, points: pts(&pid_rows) });
            for (n, c, rows) in &runs {
                series.push(Series { name: n.clone(), colour: *c, points: pts(rows) });
            }
            Panel { y_label: format!("{name} rate (rad/s)"), series }
        })
        .collect();
    plot::figure(
        &out.join("fig9.png"),
        "Step response: last checkpoints against the PID (paper Fig. 9)",
        "time (s)",
        &panels,
    )
}

fn summary_markdown(config: &Config, episodes: usize, seed: u64, reports: &[RunReport], pid: &Summary) -> String {
    let mut md = String::new();
    let _ = writeln!(
        md,
        "# eeac report\n\n{episodes} `ep`-suite episodes per controller, seed {seed}, actuator noise {}; \
         the eeac reward column uses α = {}.\n",
        if config.actuator_noise.enabled { "on" } else { "off" },
        config.reward.alpha
    );
    let _ = writeln!(
        md,
        "| controller | MAE (rad/s) | roll / pitch / yaw | motor (RPM) | motor change (RPM/step) | reward eeac | reward gymfc | energy eq. 10 (sum) | shaft energy (J) |\n|---|---|---|---|---|---|---|---|---|"
    );
    let row = |md: &mut String, name: &str, s: &Summary| {
        let a = s.mae_axis_rad_s;
        let _ = writeln!(
            md,
            "| {name} | {:.3} | {:.3} / {:.3} / {:.3} | {:.0} | {:.2} | {:.4} | {:.4} | {:.1} | {:.1} |",
            s.mae_rad_s,
            a[0],
            a[1],
            a[2],
            s.mean_motor_rpm,
            s.mean_motor_delta_rpm,
            s.mean_reward_eeac,
            s.mean_reward_gymfc,
            s.energy_paper_sum,
            s.energy_mech_j
        );
    };
    row(&mut md, "PID", pid);
    for r in reports {
        if let Some((step, s)) = r.checkpoints.last() {
            row(&mut md, &format!("{} @ {step}", r.name), s);
        }
    }
    md.push_str("\n![learning](learning.png)\n![fig7](fig7.png)\n![fig8](fig8.png)\n![fig9](fig9.png)\n");
    md
}

/// The metrics the ranking orders on: column title, value, and whether
/// higher is better (the rewards; for everything else lower is).
const RANKED: [(&str, Column, bool); 7] = [
    ("MAE (rad/s)", columns::MAE, false),
    ("motor change (RPM/step)", columns::MOTOR_DELTA, false),
    ("shaft energy (J)", columns::ENERGY_MECH, false),
    ("energy eq. 10 (sum)", columns::ENERGY_PAPER_SUM, false),
    ("motor (RPM)", columns::MOTOR, false),
    ("reward eeac", columns::REWARD_EEAC, true),
    ("reward gymfc", columns::REWARD_GYMFC, true),
];

/// One row of the ranking: an entry's (or the PID's) metrics.
#[derive(Clone, Debug, PartialEq)]
struct Ranked {
    /// Entry name.
    name: String,
    /// Runs averaged (0 for the PID).
    seeds: usize,
    /// Per [`RANKED`] metric: the mean over the runs' newest checkpoints
    /// and the sample standard deviation when there are several.
    values: Vec<(f64, Option<f64>)>,
}

/// The PID and every entry with an evaluated checkpoint, each on its runs'
/// newest evaluated checkpoints.
fn rank_entries(entries: &[Entry], reports: &[RunReport], pid: &Summary) -> Vec<Ranked> {
    let mut rows =
        vec![Ranked { name: "PID".into(), seeds: 0, values: RANKED.iter().map(|m| ((m.1.get)(pid), None)).collect() }];
    for (e, entry) in entries.iter().enumerate() {
        let finals: Vec<&Summary> =
            reports.iter().filter(|r| r.entry == e).filter_map(|r| r.checkpoints.last().map(|c| &c.1)).collect();
        if finals.is_empty() {
            continue;
        }
        let values =
            RANKED.iter().map(|m| mean_std(&finals.iter().map(|s| (m.1.get)(s)).collect::<Vec<_>>())).collect();
        rows.push(Ranked { name: entry.name.clone(), seeds: finals.len(), values });
    }
    rows
}

/// Competition ranks (1 = best; ties share a rank, the next is skipped);
/// a NaN ranks after every number.
fn ranks(values: &[f64], higher_is_better: bool) -> Vec<usize> {
    let better = |a: f64, b: f64| {
        if a.is_nan() {
            false
        } else if b.is_nan() {
            true
        } else if higher_is_better {
            a > b
        } else {
            a < b
        }
    };
    values.iter().map(|&v| 1 + values.iter().filter(|&&o| better(o, v)).count()).collect()
}

/// The ranking table of `summary.md`, ordered by MAE rank.
fn ranking_markdown(rows: &[Ranked]) -> String {
    let rank_of: Vec<Vec<usize>> = RANKED
        .iter()
        .enumerate()
        .map(|(m, metric)| ranks(&rows.iter().map(|r| r.values[m].0).collect::<Vec<_>>(), metric.2))
        .collect();
    let mut order: Vec<usize> = (0..rows.len()).collect();
    order.sort_by_key(|&i| (rank_of[0][i], i));
    let mut md = String::from(
        "\n## Ranking\n\nEvery run, sweep point (mean ± sample std over its seeds) and the PID, on the newest \
         evaluated checkpoint, ranked on each metric: (1) is best, lower is better (↓) except for the rewards \
         (↑); rows are in order of MAE.\n\n| controller | runs |",
    );
    for (title, _, higher) in RANKED {
        let _ = write!(md, " {title} {} |", if higher { "↑" } else { "↓" });
    }
    md.push_str("\n|---|---|");
    md.push_str(&"---|".repeat(RANKED.len()));
    md.push('\n');
    for &i in &order {
        let r = &rows[i];
        let runs = if r.seeds == 0 { "–".to_owned() } else { r.seeds.to_string() };
        let _ = write!(md, "| {} | {runs} |", r.name);
        for (m, &(mean, std)) in r.values.iter().enumerate() {
            let digits = if mean.abs() >= 100.0 { 1 } else { 3 };
            match std {
                Some(sd) => {
                    let _ = write!(md, " {mean:.digits$} ± {sd:.digits$} ({}) |", rank_of[m][i]);
                }
                None => {
                    let _ = write!(md, " {mean:.digits$} ({}) |", rank_of[m][i]);
                }
            }
        }
        md.push('\n');
    }
    md
}

#[cfg(test)]
mod tests;
