//! `eeac sweep`: trains every point of a hyperparameter grid with several
//! seeds, evaluates each run's checkpoint beside the PID on every target
//! suite, and tabulates and plots the results.
//!
//! # The grid file
//!
//! ```toml
//! base = "eeac"                 # a shipped preset, or a config TOML relative to this file
//! steps = 3000000               # optional: run.total_steps of every point
//! [set]                         # optional: dotted keys set on the base for every point
//! "run.envs_per_actor" = 10
//! [axes]                        # optional: cartesian product over dotted keys
//! "ppo.learning_rate" = [1e-4, 3e-4]
//! "reward.alpha" = [5.0, 10.0]
//! [[point]]                     # optional: named points, each a set of dotted keys
//! name = "no-ou"
//! set = { "actuator_noise.enabled" = false }
//! ```
//!
//! A point's configuration is the base written out in full as a TOML table,
//! with `steps`, then `[set]`, then the point's own keys applied as value
//! edits at their dotted paths (tables are created as needed; a table value
//! is merged into an existing table key by key, anything else replaces). The
//! result goes through `Config::from_toml_str`, so every point is validated
//! before anything runs, and a key that does not exist is refused with its
//! dotted name. Named points come first, numbered from 0 in file order; then
//! the axis points, in lexicographic order of the product (axes sorted by
//! key, the first key varying slowest, values in the order listed), named
//! like `ppo.learning_rate=0.0003,reward.alpha=5`. With neither axes nor
//! points the one point is `base`.
//!
//! # Runs and evaluation
//!
//! Each point × seed (seeds `1..=--seeds`) is a child process
//! `eeac train --transport inproc --config <point>/config.toml --seed S
//! --out <out>/runs/<index>-<slug>/sS --quiet`, at most `--jobs` at a time;
//! its output goes to `train.log` in its run directory. The same worker then
//! evaluates the run in this process: the selected checkpoint (`final`: the
//! newest valid one; `best`: of the last [`BEST_OF_LAST`], the one with the
//! lowest MAE on the validation episodes, on the run's own suite with its
//! own actuator noise) runs in its own configuration with each suite of
//! `Suite::ALL` and actuator noise off and on set on top, and the point's PID
//! runs on exactly the same episodes.
//!
//! The evaluation episodes are the **base configuration's** `[task]`, for
//! every point: a grid key under `task.` (in `[set]` or a point) shapes the
//! training task only. A point trained on 0.5 s `ep` episodes, or on a `cont`
//! suite with other holds, is therefore compared with the others, and with
//! the PID, on the same 1 s `ep` episodes and the same `cont` episodes,
//! rather than on its own. The point's other sections (airframe, gyro,
//! actuator noise parameters, ...) stay its own: they describe the vehicle
//! the controller is for.
//!
//! Seeds: evaluation episodes come from `eval::evaluate` with seed
//! [`EVAL_SEED`], validation episodes with [`VALIDATION_SEED`]; episode `i`
//! is seeded with `seed::derive(seed, &[EVAL_STREAM, i])`. Training seeds
//! its environments with `seed::derive(run_seed, &[ENV_STREAM, actor, env])`
//! (a generation appended after a resume), and its other draws through
//! `SAMPLE_STREAM`, `INIT_STREAM` and `SHUFFLE_STREAM`. The three sets of
//! episodes are disjoint:
//!
//! * validation and evaluation episode `i` share the path and differ in the
//!   base seed, and for a fixed path `derive` is a bijection of the base
//!   seed (each step is SplitMix64 of the state xor a constant), so they
//!   never coincide;
//! * the run seeds are 1..=[`crate::cli::MAX_SEEDS`], never either constant, and the
//!   training paths start with another stream tag (`0xE4F`, not `0xE7A1`)
//!   and are longer; any other pair of episodes (training against
//!   evaluation, or validation `i` against evaluation `j ≠ i`) could share
//!   a seed only by a coincidence of two 64-bit SplitMix64 outputs, about
//!   2⁻⁶⁴ per pair.
//!
//! # Output directory
//!
//! | path | what |
//! |---|---|
//! | `sweep.toml` | a copy of the grid file |
//! | `points.csv` | `point,name,dir,keys`: index, name, run directory, the point's own keys as an inline TOML table |
//! | `runs/<index>-<slug>/config.toml` | the point's full configuration |
//! | `runs/<index>-<slug>/s<S>/` | one training run (see `eeac train`), with its `train.log` |
//! | `results.csv` | one row per point, seed, suite, actuator noise and controller ([`RESULTS_HEADER`]) |
//! | `summary.md` | mean ± sample std over seeds per point, the PID beside it, the ratios, and a ranking |
//! | `mae-energy.png`, `.svg` | MAE against shaft energy on the `ep` suite without actuator noise |
//!
//! Rows are appended to `results.csv` as runs finish, each run's rows in one
//! write, so a crash loses nothing finished.
//!
//! # Resume
//!
//! Running the same command again skips every point × seed whose rows are
//! all in `results.csv`, evaluates a finished training run (its newest valid
//! checkpoint has reached `run.total_steps`) without retraining it, and
//! restarts an unfinished run from scratch. An unfinished run is restarted
//! rather than continued with `eeac train --resume` because a resumed run
//! draws new episodes and is not bit-identical to an uninterrupted one: this
//! way every number in a sweep is a function of the grid and the seed alone,
//! whether or not the sweep was interrupted, and `eeac train --config ...
//! --seed S` reproduces any run. The cost is at most one partial run per
//! job. A different grid in the same directory is refused, as is a base
//! configuration file that changed since (a point's `config.toml` no longer
//! matches), and `--episodes` or `--select` other than the rows already
//! written.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::fmt::Write as _;
use std::fs;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Mutex, mpsc};
use std::thread;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use eeac_common::Config;
use eeac_common::agent::{Agent, PolicyController};
use eeac_common::config::PRESETS;
use eeac_common::eval::{self, Controller};
use eeac_common::metrics::Summary;
use eeac_common::pid::PidController;
use eeac_common::task::{Suite, TaskConfig};
use eeac_learner::store;
use indicatif::{ProgressBar, ProgressStyle};
use plotters::coord::Shift;
use plotters::prelude::*;
use serde::Deserialize;
use toml::{Table, Value};

use crate::cli::{Select, SweepArgs};
use crate::plot;

/// Seed of the evaluation episodes (`eval::evaluate`'s `seed`); see the
/// module documentation for why it meets no training or validation episode.
pub const EVAL_SEED: u64 = 1_000_003;

/// Seed of the validation episodes that `--select best` picks a checkpoint
/// on.
pub const VALIDATION_SEED: u64 = 2_000_003;

/// `--select best` considers this many of a run's newest checkpoints.
pub const BEST_OF_LAST: usize = 10;

/// Lines of a failed run's `train.log` shown with the failure.
const LOG_TAIL_LINES: usize = 15;

/// One metric of a row of `results.csv`, with how to read it off a
/// [`Summary`] and how to show it.
struct Metric {
    /// Column name in `results.csv`.
    column: &'static str,
    /// Label in `summary.md`.
    label: &'static str,
    /// Reads the metric off a summary.
    get: fn(&Summary) -> f64,
    /// Decimals shown in `summary.md`.
    decimals: usize,
    /// Whether the policy/PID ratio means something (not for rewards,
    /// which are negative penalties).
    ratio: bool,
}

/// A [`Metric`], on one line.
const fn metric(column: &'static str, label: &'static str, get: fn(&Summary) -> f64, decimals: usize) -> Metric {
    Metric { column, label, get, decimals, ratio: true }
}

/// The metrics of `results.csv`, in column order.
const METRICS: [Metric; 11] = [
    metric("mae_rad_s", "MAE (rad/s)", |s| s.mae_rad_s, 3),
    metric("mae_roll_rad_s", "MAE roll (rad/s)", |s| s.mae_axis_rad_s[0], 3),
    metric("mae_pitch_rad_s", "MAE pitch (rad/s)", |s| s.mae_axis_rad_s[1], 3),
    metric("mae_yaw_rad_s", "MAE yaw (rad/s)", |s| s.mae_axis_rad_s[2], 3),
    metric("mean_motor_rpm", "mean motor speed (RPM)", |s| s.mean_motor_rpm, 0),
    metric("mean_motor_delta_rpm", "mean motor change (RPM/step)", |s| s.mean_motor_delta_rpm, 2),
    metric("energy_mech_j", "shaft energy (J/episode)", |s| s.energy_mech_j, 1),
    metric("energy_paper_j", "paper eq. 10 energy (J/episode)", |s| s.energy_paper_j, 4),
    metric("energy_paper_sum", "paper eq. 10, summed over steps", |s| s.energy_paper_sum, 1),
    // Rewards are negative penalties: a ratio of two would read backwards.
    Metric {
        column: "mean_reward",
        label: "mean reward (the point's kind)",
        get: |s| s.mean_reward,
        decimals: 4,
        ratio: false,
    },
    metric("mean_mech_power_w", "mean shaft power (W)", |s| s.mean_mech_power_w, 1),
];

/// Columns of `results.csv` before the metrics.
const KEY_COLUMNS: [&str; 9] =
    ["point", "name", "seed", "select", "step", "suite", "actuator_noise", "controller", "episodes"];

/// The header of `results.csv`: [`KEY_COLUMNS`], then the [`METRICS`].
/// `step` is the evaluated checkpoint's step (on the PID rows too: the
/// checkpoint the PID was compared with), `select` is `final` or `best`,
/// `actuator_noise` is `on` or `off`, `controller` is `policy` or `pid`.
pub const RESULTS_HEADER: &str = "point,name,seed,select,step,suite,actuator_noise,controller,episodes,\
mae_rad_s,mae_roll_rad_s,mae_pitch_rad_s,mae_yaw_rad_s,mean_motor_rpm,mean_motor_delta_rpm,\
energy_mech_j,energy_paper_j,energy_paper_sum,mean_reward,mean_mech_power_w";

/// The controllers of every evaluation, as written in `results.csv`.
const CONTROLLERS: [&str; 2] = ["policy", "pid"];

/// Position of a metric in [`METRICS`].
fn metric_index(column: &str) -> usize {
    METRICS.iter().position(|m| m.column == column).expect("a metric of METRICS")
}

// ---------------------------------------------------------------------------
// The grid.

/// The grid file as written.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct GridFile {
    /// A preset name or a configuration file relative to the grid file.
    base: String,
    /// `run.total_steps` of every point.
    steps: Option<u64>,
    /// Dotted keys set on the base for every point.
    #[serde(default)]
    set: Table,
    /// Dotted keys and the values each takes in the cartesian product.
    #[serde(default)]
    axes: Table,
    /// Named points.
    #[serde(default)]
    point: Vec<PointFile>,
}

/// One `[[point]]` of the grid file.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PointFile {
    /// The point's name.
    name: String,
    /// Its dotted keys.
    #[serde(default)]
    set: Table,
}

/// A point before its configuration is built: a name and its own keys.
#[derive(Clone, Debug, PartialEq)]
struct PointSpec {
    /// Name (given, or built from the axis values).
    name: String,
    /// The point's own dotted keys and values, in application order.
    keys: Vec<(String, Value)>,
}

/// One point of the sweep.
#[derive(Clone, Debug)]
struct Point {
    /// Index, from 0, in the fixed order.
    index: usize,
    /// Name.
    name: String,
    /// The point's own keys (not the grid's `steps` and `[set]`).
    keys: Vec<(String, Value)>,
    /// Its full, validated configuration.
    config: Config,
}

impl Point {
    /// The point's directory below the sweep's `--out`.
    fn dir(&self) -> PathBuf {
        PathBuf::from("runs").join(format!("{}-{}", self.index, slug(&self.name)))
    }

    /// `point N (name)`, for messages.
    fn label(&self) -> String {
        format!("point {} ({})", self.index, self.name)
    }
}

/// A resolved grid: its text, its parsed table (to compare with another
/// grid), and its points.
#[derive(Debug)]
struct Grid {
    /// The file's text, copied to `sweep.toml`.
    text: String,
    /// The file parsed, so that grids compare without regard to layout or
    /// comments.
    table: Table,
    /// Every point, numbered.
    points: Vec<Point>,
    /// The base configuration's task: what every point is evaluated on.
    eval_task: TaskConfig,
}

impl Grid {
    /// Reads, resolves and validates the grid file at `path`.
    fn load(path: &Path) -> Result<Grid> {
        let text = fs::read_to_string(path).with_context(|| format!("cannot read grid {}", path.display()))?;
        let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
        Grid::parse(&text, dir).with_context(|| format!("in grid {}", path.display()))
    }

    /// Resolves grid `text`, reading a base configuration file relative to
    /// `dir`.
    fn parse(text: &str, dir: &Path) -> Result<Grid> {
        let table: Table = toml::from_str(text).map_err(|e| anyhow!("{e}"))?;
        let file: GridFile = toml::from_str(text).map_err(|e| anyhow!("{e}"))?;
        let base = base_table(&file.base, dir)?;
        let mut common: Vec<(String, Value)> = Vec::new();
        if let Some(steps) = file.steps {
            let steps = i64::try_from(steps).map_err(|_| anyhow!("`steps` = {steps} is too large"))?;
            common.push(("run.total_steps".to_owned(), Value::Integer(steps)));
        }
        common.extend(sorted(&file.set));
        let specs = enumerate_points(&file)?;
        if file.steps.is_some() && file.set.contains_key("run.total_steps") {
            bail!("`run.total_steps` is set twice: by `steps` and in [set]");
        }
        if specs.iter().flat_map(|s| s.keys.iter()).chain(&common).any(|(key, _)| key == "run.seed") {
            bail!("`run.seed` is the sweep's seed (--seeds): remove it from the grid");
        }
        // Each key alone on the base first, so that a key that does not
        // exist, or a value of the wrong type, is reported by its name.
        for (key, value) in &common {
            check_key(&base, key, value).context("in [set]")?;
        }
        for (key, values) in sorted(&file.axes) {
            for value in values.as_array().map(Vec::as_slice).unwrap_or_default() {
                check_key(&base, &key, value).context("in [axes]")?;
            }
        }
        for p in &file.point {
            for (key, value) in sorted(&p.set) {
                check_key(&base, &key, &value).with_context(|| format!("in point `{}`", p.name))?;
            }
        }
        let mut points = Vec::with_capacity(specs.len());
        for (index, spec) in specs.into_iter().enumerate() {
            let keys: Vec<(String, Value)> = common.iter().chain(&spec.keys).cloned().collect();
            let config = point_config(&base, &keys)
                .with_context(|| format!("point {index} ({}) is not a valid configuration", spec.name))?;
            points.push(Point { index, name: spec.name, keys: spec.keys, config });
        }
        let eval_task = point_config(&base, &[]).context("the base is not a valid configuration")?.task;
        Ok(Grid { text: text.to_owned(), table, points, eval_task })
    }
}

/// The base configuration written out in full, as a table: every key is
/// there, so a point's keys edit existing values and only a misspelt key
/// creates a new one (which the configuration then refuses).
fn base_table(base: &str, dir: &Path) -> Result<Table> {
    let config = if PRESETS.iter().any(|(name, _)| *name == base) {
        Config::preset(base)?
    } else {
        let path = dir.join(base);
        let text = fs::read_to_string(&path).with_context(|| {
            let known: Vec<&str> = PRESETS.iter().map(|(n, _)| *n).collect();
            format!(
                "`base` = {base:?} is neither a preset ({}) nor a readable file {}",
                known.join(", "),
                path.display()
            )
        })?;
        Config::from_toml_str(&text).with_context(|| format!("in base configuration {}", path.display()))?
    };
    toml::from_str(&config.to_toml_string()).context("the base configuration does not read back as a table")
}

/// The entries of a table sorted by key (whatever the map's own order).
fn sorted(table: &Table) -> Vec<(String, Value)> {
    let mut v: Vec<(String, Value)> = table.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

/// The points of a grid, in their fixed order: named points in file order,
/// then the axes' cartesian product in lexicographic order (axes sorted by
/// key, the first varying slowest). Names are unique.
fn enumerate_points(file: &GridFile) -> Result<Vec<PointSpec>> {
    let mut specs: Vec<PointSpec> =
        file.point.iter().map(|p| PointSpec { name: p.name.clone(), keys: sorted(&p.set) }).collect();
    let axes: Vec<(String, Vec<Value>)> = sorted(&file.axes)
        .into_iter()
        .map(|(key, values)| match values {
            Value::Array(v) if !v.is_empty() => Ok((key, v)),
            Value::Array(_) => Err(anyhow!("axis `{key}` has no values")),
            other => Err(anyhow!("axis `{key}` must be an array of values, got a {}", other.type_str())),
        })
        .collect::<Result<_>>()?;
    if !axes.is_empty() {
        let total: usize = axes.iter().map(|(_, v)| v.len()).product();
        for n in 0..total {
            // Mixed-radix digits of n, the last axis fastest.
            let mut rest = n;
            let mut choice = vec![0; axes.len()];
            for (a, (_, values)) in axes.iter().enumerate().rev() {
                choice[a] = rest % values.len();
                rest /= values.len();
            }
            let keys: Vec<(String, Value)> =
                axes.iter().zip(&choice).map(|((k, values), &c)| (k.clone(), values[c].clone())).collect();
            let name = keys.iter().map(|(k, v)| format!("{k}={}", render(v))).collect::<Vec<_>>().join(",");
            specs.push(PointSpec { name, keys });
        }
    }
    if specs.is_empty() {
        specs.push(PointSpec { name: "base".to_owned(), keys: Vec::new() });
    }
    let mut seen = BTreeSet::new();
    for s in &specs {
        if s.name.trim().is_empty() {
            bail!("a [[point]] has an empty name");
        }
        if !seen.insert(s.name.as_str()) {
            bail!("two points are named `{}`", s.name);
        }
    }
    Ok(specs)
}

/// Sets `value` at the dotted path `key` of `table`, creating tables on the
/// way. A table value is merged key by key into an existing table; any other
/// value replaces what was there.
fn set_dotted(table: &mut Table, key: &str, value: Value) -> Result<()> {
    let parts: Vec<&str> = key.split('.').collect();
    if parts.iter().any(|p| p.is_empty()) {
        bail!("`{key}` is not a dotted key (a part is empty)");
    }
    let (last, parents) = parts.split_last().expect("split yields at least one part");
    let mut here = table;
    for (i, part) in parents.iter().enumerate() {
        let entry = here.entry(part.to_string()).or_insert_with(|| Value::Table(Table::new()));
        here = match entry {
            Value::Table(t) => t,
            other => bail!("`{key}`: `{}` is a {}, not a table", parts[..=i].join("."), other.type_str()),
        };
    }
    match (here.get_mut(*last), value) {
        (Some(Value::Table(old)), Value::Table(new)) => merge(old, new),
        (_, value) => {
            here.insert(last.to_string(), value);
        }
    }
    Ok(())
}

/// Merges `from` into `into`, recursively for tables present in both.
fn merge(into: &mut Table, from: Table) {
    for (k, v) in from {
        match (into.get_mut(&k), v) {
            (Some(Value::Table(a)), Value::Table(b)) => merge(a, b),
            (_, v) => {
                into.insert(k, v);
            }
        }
    }
}

/// Fails, naming `key`, if setting it alone on `base` does not deserialise
/// as a configuration (an unknown key or a value of the wrong type).
fn check_key(base: &Table, key: &str, value: &Value) -> Result<()> {
    let mut table = base.clone();
    set_dotted(&mut table, key, value.clone())?;
    let text = toml::to_string(&table).with_context(|| format!("grid key `{key}` does not serialise"))?;
    toml::from_str::<Config>(&text).map_err(|e| anyhow!("grid key `{key}` = {value}: {}", e.message().trim()))?;
    Ok(())
}

/// The validated configuration of `base` with `keys` applied in order.
fn point_config(base: &Table, keys: &[(String, Value)]) -> Result<Config> {
    let mut table = base.clone();
    for (key, value) in keys {
        set_dotted(&mut table, key, value.clone())?;
    }
    let text = toml::to_string(&table).context("the configuration does not serialise")?;
    Ok(Config::from_toml_str(&text)?)
}

/// A value as it appears in a point's name: strings bare, numbers in their
/// shortest form (`0.0003`, `5`).
fn render(value: &Value) -> String {
    match value {
        Value::String(s) => s.clone(),
        Value::Float(f) => format!("{f}"),
        Value::Integer(i) => i.to_string(),
        Value::Boolean(b) => b.to_string(),
        other => other.to_string(),
    }
}

/// A point's keys as an inline TOML table (for `points.csv`).
fn keys_toml(keys: &[(String, Value)]) -> String {
    let inner: Vec<String> = keys.iter().map(|(k, v)| format!("\"{k}\" = {v}")).collect();
    if inner.is_empty() { "{}".to_owned() } else { format!("{{ {} }}", inner.join(", ")) }
}

/// A file-name-safe form of a point name: letters, digits, `.`, `-` and `_`
/// kept, anything else `_`, at most 80 characters.
fn slug(name: &str) -> String {
    let s: String = name
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() || matches!(c, '.' | '-' | '_') { c } else { '_' })
        .take(80)
        .collect();
    if s.is_empty() { "point".to_owned() } else { s }
}

// ---------------------------------------------------------------------------
// CSV.

/// One CSV field, quoted when it holds a comma, a quote or a line break.
fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) { format!("\"{}\"", s.replace('"', "\"\"")) } else { s.to_owned() }
}

/// Splits one CSV line into fields (RFC 4180 quoting); `None` if a quote is
/// left open (a torn line).
fn csv_split(line: &str) -> Option<Vec<String>> {
    let mut fields = Vec::new();
    let mut field = String::new();
    let mut chars = line.chars().peekable();
    let mut quoted = false;
    while let Some(c) = chars.next() {
        match (quoted, c) {
            (true, '"') if chars.peek() == Some(&'"') => {
                field.push('"');
                chars.next();
            }
            (true, '"') => quoted = false,
            (false, '"') if field.is_empty() => quoted = true,
            (false, ',') => fields.push(std::mem::take(&mut field)),
            (_, c) => field.push(c),
        }
    }
    if quoted {
        return None;
    }
    fields.push(field);
    Some(fields)
}

/// One row of `results.csv`.
#[derive(Clone, Debug, PartialEq)]
struct ResultRow {
    /// Point index.
    point: usize,
    /// Point name.
    name: String,
    /// Run seed.
    seed: u64,
    /// `final` or `best`.
    select: String,
    /// Step of the evaluated checkpoint.
    step: u64,
    /// Suite name.
    suite: String,
    /// Whether actuator noise was on.
    actuator_noise: bool,
    /// `policy` or `pid`.
    controller: String,
    /// Episodes averaged.
    episodes: usize,
    /// The [`METRICS`], in order.
    values: Vec<f64>,
}

impl ResultRow {
    /// The row as a line of `results.csv`, without the line break.
    fn to_csv(&self) -> String {
        let mut fields = vec![
            self.point.to_string(),
            csv_field(&self.name),
            self.seed.to_string(),
            self.select.clone(),
            self.step.to_string(),
            csv_field(&self.suite),
            if self.actuator_noise { "on" } else { "off" }.to_owned(),
            self.controller.clone(),
            self.episodes.to_string(),
        ];
        fields.extend(self.values.iter().map(|v| v.to_string()));
        fields.join(",")
    }

    /// Reads a row from its fields, found by the header's column positions.
    fn from_fields(fields: &[String], col: &[usize]) -> Option<ResultRow> {
        let get = |i: usize| fields.get(col[i]).map(String::as_str);
        let actuator_noise = match get(6)? {
            "on" => true,
            "off" => false,
            _ => return None,
        };
        let values = (0..METRICS.len())
            .map(|m| get(KEY_COLUMNS.len() + m).and_then(|v| v.parse::<f64>().ok()))
            .collect::<Option<Vec<f64>>>()?;
        Some(ResultRow {
            point: get(0)?.parse().ok()?,
            name: get(1)?.to_owned(),
            seed: get(2)?.parse().ok()?,
            select: get(3)?.to_owned(),
            step: get(4)?.parse().ok()?,
            suite: get(5)?.to_owned(),
            actuator_noise,
            controller: get(7)?.to_owned(),
            episodes: get(8)?.parse().ok()?,
            values,
        })
    }

    /// The row's identity: a later row with the same key replaces it.
    fn key(&self) -> (usize, u64, String, bool, String) {
        (self.point, self.seed, self.suite.clone(), self.actuator_noise, self.controller.clone())
    }
}

/// Reads `results.csv` (none if it does not exist), skipping lines that do
/// not parse (a line torn by a crash) with a warning, and keeping the last
/// of rows with the same key.
fn read_results(path: &Path) -> Result<Vec<ResultRow>> {
    let text = match fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(e).with_context(|| format!("cannot read {}", path.display())),
    };
    let mut lines = text.lines();
    let Some(header) = lines.next() else { return Ok(Vec::new()) };
    let header = csv_split(header).unwrap_or_default();
    let columns: Vec<&str> = KEY_COLUMNS.iter().copied().chain(METRICS.iter().map(|m| m.column)).collect();
    let col = columns
        .iter()
        .map(|c| header.iter().position(|h| h == c).with_context(|| format!("{} has no column {c}", path.display())))
        .collect::<Result<Vec<usize>>>()?;
    let mut rows: Vec<ResultRow> = Vec::new();
    let mut index: BTreeMap<(usize, u64, String, bool, String), usize> = BTreeMap::new();
    for (n, line) in lines.enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let Some(row) = csv_split(line).and_then(|f| ResultRow::from_fields(&f, &col)) else {
            eprintln!("warning: {} line {} does not parse; ignored", path.display(), n + 2);
            continue;
        };
        match index.get(&row.key()) {
            Some(&i) => rows[i] = row,
            None => {
                index.insert(row.key(), rows.len());
                rows.push(row);
            }
        }
    }
    Ok(rows)
}

/// `results.csv`, open for appending whole runs.
struct ResultsFile {
    /// Its path.
    path: PathBuf,
}

impl ResultsFile {
    /// Creates the file with its header, or checks the header of an
    /// existing one and cuts off a torn last line
    /// ([`store::cut_torn_line`]) so that new rows start on their own line. The header is written to a temporary file that is
    /// then hard-linked into place, which fails if the file exists: of
    /// several concurrent `--point` jobs one creates the file, and none can
    /// ever see it without its header.
    fn open(path: &Path) -> Result<ResultsFile> {
        if !path.exists() {
            let name = path.file_name().map_or_else(|| "results.csv".into(), |n| n.to_string_lossy().into_owned());
            let tmp = path.with_file_name(format!(".{name}.{}.tmp", std::process::id()));
            fs::write(&tmp, format!("{RESULTS_HEADER}\n"))
                .with_context(|| format!("cannot write {}", tmp.display()))?;
            let linked = fs::hard_link(&tmp, path);
            let _ = fs::remove_file(&tmp);
            match linked {
                Ok(()) => return Ok(ResultsFile { path: path.to_owned() }),
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
                Err(e) => return Err(e).with_context(|| format!("cannot create {}", path.display())),
            }
        }
        let text = fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
        if text.lines().next() != Some(RESULTS_HEADER) {
            bail!("{} has other columns than this version of eeac writes", path.display());
        }
        store::cut_torn_line(path)?;
        Ok(ResultsFile { path: path.to_owned() })
    }

    /// Appends one run's rows in a single write.
    fn append(&self, rows: &[ResultRow]) -> Result<()> {
        let text: String = rows.iter().map(|r| r.to_csv() + "\n").collect();
        Self::append_text(&self.path, &text)
    }

    fn append_text(path: &Path, text: &str) -> Result<()> {
        let mut f = fs::OpenOptions::new()
            .append(true)
            .open(path)
            .with_context(|| format!("cannot open {} to append", path.display()))?;
        store::append_lines(&mut f, text.as_bytes(), true)
            .with_context(|| format!("cannot append to {}", path.display()))
    }
}

/// Writes `bytes` to `path` unless it already holds them (so a resumed
/// sweep leaves its files untouched), atomically
/// ([`store::write_bytes_atomic`], whose temporary file is named after this
/// process, so concurrent `--point` jobs never share one).
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    if fs::read(path).is_ok_and(|old| old == bytes) {
        return Ok(());
    }
    Ok(store::write_bytes_atomic(path, bytes)?)
}

// ---------------------------------------------------------------------------
// The command.

/// One point × seed of this invocation.
#[derive(Clone, Copy, Debug)]
struct Task {
    /// 1-based position among this invocation's tasks.
    number: usize,
    /// Index into the grid's points.
    point: usize,
    /// Run seed.
    seed: u64,
}

/// What a worker tells the main thread.
enum Event {
    /// Something worth a progress line.
    Note(Task, String),
    /// A run's rows, to append.
    Done {
        /// Which run.
        task: Task,
        /// Its rows.
        rows: Vec<ResultRow>,
        /// What was evaluated, for the progress line.
        what: String,
        /// Seconds the evaluation took.
        seconds: f64,
    },
    /// A run that failed; the sweep goes on without it.
    Failed(Task, String),
    /// A run abandoned because of an interrupt.
    Interrupted(Task),
}

/// What the workers share.
struct Shared<'a> {
    /// The sweep's output directory.
    out: &'a Path,
    /// The `eeac` binary to train with.
    exe: PathBuf,
    /// The points.
    points: &'a [Point],
    /// The task every point is evaluated on (the base's).
    eval_task: &'a TaskConfig,
    /// Checkpoint selection.
    select: Select,
    /// Episodes per evaluation.
    episodes: usize,
    /// Set by Ctrl-C: take no new task, kill training children.
    stop: &'a AtomicBool,
    /// Learner threads of each training: 1 when several run at once (each
    /// then has a core, and a second learner thread would only compete),
    /// else the process default.
    learner_threads: usize,
}

/// Runs `eeac sweep`.
pub fn run(args: SweepArgs) -> Result<()> {
    if args.collect {
        if let Some(grid) = &args.grid {
            check_same_grid(&args.out, &Grid::load(grid)?)?;
        }
        return collect(&args.out);
    }
    let grid_path = args.grid.as_ref().context("--grid FILE is needed (unless --collect)")?;
    let seeds = args.seeds.context("--seeds N is needed (unless --collect)")?;
    // Everything is resolved and validated before anything is written.
    let grid = Grid::load(grid_path)?;
    let points: Vec<usize> = match args.point {
        Some(p) if p < grid.points.len() => vec![p],
        Some(p) => bail!("--point {p}: the grid has points 0..={}", grid.points.len() - 1),
        None => (0..grid.points.len()).collect(),
    };
    let run_seeds: Vec<u64> = match args.seed {
        Some(s) if (1..=seeds).contains(&s) => vec![s],
        Some(s) => bail!("--seed {s}: the sweep's seeds are 1..={seeds}"),
        None => (1..=seeds).collect(),
    };
    let out = &args.out;
    check_same_grid(out, &grid)?;
    let results_path = out.join("results.csv");
    let existing = read_results(&results_path)?;
    let select = args.select.name();
    let episodes = args.episodes as usize;
    if let Some(r) = existing.iter().find(|r| r.select != select || r.episodes != episodes) {
        bail!(
            "{} holds rows made with --episodes {} --select {}: run with those, or choose another --out",
            results_path.display(),
            r.episodes,
            r.select
        );
    }

    write_layout(out, &grid)?;
    let results = ResultsFile::open(&results_path)?;

    let mut tasks = Vec::new();
    for &point in &points {
        for &seed in &run_seeds {
            tasks.push(Task { number: tasks.len() + 1, point, seed });
        }
    }
    let total = tasks.len();
    let mut progress = Progress::new(total, args.quiet);
    let mut queue = VecDeque::new();
    for task in tasks {
        if is_complete(&existing, task.point, task.seed) {
            progress.note(&grid.points, task, "already in results.csv, skipped");
            progress.bar.inc(1);
        } else {
            queue.push_back(task);
        }
    }
    progress.to_run = queue.len();

    let stop = crate::run::stop_flag("stopping the sweep: finished results are kept")?;
    let jobs = args.jobs.unwrap_or_else(|| thread::available_parallelism().map_or(1, |n| n.get())).max(1);
    let shared = Shared {
        out,
        exe: std::env::current_exe().context("cannot find the eeac binary to train with")?,
        points: &grid.points,
        eval_task: &grid.eval_task,
        select: args.select,
        episodes,
        stop: &stop,
        learner_threads: if jobs > 1 { 1 } else { eeac_learner::ppo::default_threads() },
    };
    let mut failures: Vec<String> = Vec::new();
    let mut interrupted = 0usize;
    let mut write_error = None;
    let queue = Mutex::new(queue);
    thread::scope(|scope| {
        let (tx, rx) = mpsc::channel::<Event>();
        for _ in 0..jobs.min(progress.to_run) {
            let (tx, queue, shared) = (tx.clone(), &queue, &shared);
            scope.spawn(move || {
                loop {
                    let task = queue.lock().map(|mut q| q.pop_front()).ok().flatten();
                    let Some(task) = task else { break };
                    // After an interrupt the rest of the queue is left for
                    // the next invocation.
                    if shared.stop.load(Ordering::SeqCst) {
                        break;
                    }
                    let event = run_task(shared, task, &tx);
                    if tx.send(event).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        loop {
            // Wake up now and then to print the heartbeat: a training run
            // can take minutes between two events.
            let event = match rx.recv_timeout(Duration::from_millis(200)) {
                Ok(event) => event,
                Err(mpsc::RecvTimeoutError::Timeout) => {
                    progress.heartbeat();
                    continue;
                }
                Err(mpsc::RecvTimeoutError::Disconnected) => break,
            };
            match event {
                Event::Note(task, text) => progress.note(&grid.points, task, &text),
                Event::Done { task, rows, what, seconds } => {
                    if let Err(e) = results.append(&rows) {
                        // Without a results file the sweep cannot go on.
                        stop.store(true, Ordering::SeqCst);
                        write_error.get_or_insert(e);
                        continue;
                    }
                    progress.finished += 1;
                    progress.bar.inc(1);
                    let ep = rows
                        .iter()
                        .filter(|r| r.suite == Suite::Ep.name() && !r.actuator_noise)
                        .map(|r| (r.controller.as_str(), r.values[metric_index("mae_rad_s")]))
                        .collect::<BTreeMap<_, _>>();
                    let mae = match (ep.get("policy"), ep.get("pid")) {
                        (Some(p), Some(q)) => format!(": ep MAE {p:.3} rad/s (PID {q:.3})"),
                        _ => String::new(),
                    };
                    let text = format!("evaluated {what} in {}{mae}; {}", duration(seconds), progress.eta());
                    progress.note(&grid.points, task, &text);
                }
                Event::Failed(task, reason) => {
                    progress.failed += 1;
                    progress.bar.inc(1);
                    progress.failure(&grid.points, task, &reason);
                    failures.push(format!("{} seed {}", grid.points[task.point].label(), task.seed));
                }
                Event::Interrupted(task) => {
                    interrupted += 1;
                    progress.note(&grid.points, task, "interrupted: not evaluated (it runs next time)");
                }
            }
        }
    });
    progress.bar.finish_and_clear();
    if let Some(e) = write_error {
        return Err(e);
    }
    if args.point.is_none() && args.seed.is_none() {
        build_outputs(out, !args.quiet)?;
    } else if !args.quiet {
        eprintln!(
            "rows appended to {}; `eeac sweep --collect --out {}` builds the summary",
            results_path.display(),
            out.display()
        );
    }
    if interrupted > 0 || stop.load(Ordering::SeqCst) {
        bail!("interrupted: run the same command again to continue (finished runs are kept, unfinished ones restart)");
    }
    if !failures.is_empty() {
        bail!("{} of {total} runs failed: {}", failures.len(), failures.join(", "));
    }
    Ok(())
}

/// Writes the sweep's files that do not depend on results: `sweep.toml`
/// (once), `points.csv` and each point's `config.toml` (unchanged files are
/// not rewritten).
fn write_layout(out: &Path, grid: &Grid) -> Result<()> {
    fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    // An existing copy holds the same grid (checked above), perhaps laid out
    // differently: it stays as it is. It is written before `runs/`, so a
    // concurrent `--point` job never finds runs without the grid.
    if !out.join("sweep.toml").exists() {
        write_atomic(&out.join("sweep.toml"), grid.text.as_bytes())?;
    }
    fs::create_dir_all(out.join("runs")).with_context(|| format!("cannot create {}", out.display()))?;
    let mut points_csv = String::from("point,name,dir,keys\n");
    for p in &grid.points {
        let dir = p.dir().display().to_string();
        let _ = writeln!(
            points_csv,
            "{},{},{},{}",
            p.index,
            csv_field(&p.name),
            csv_field(&dir),
            csv_field(&keys_toml(&p.keys))
        );
        fs::create_dir_all(out.join(p.dir()))
            .with_context(|| format!("cannot create {}", out.join(p.dir()).display()))?;
        write_atomic(&out.join(p.dir()).join("config.toml"), p.config.to_toml_string().as_bytes())?;
    }
    write_atomic(&out.join("points.csv"), points_csv.as_bytes())?;
    Ok(())
}

/// Refuses a `--out` that holds another grid's sweep, or points whose
/// configuration changed since (a base file edited), or that is not a
/// sweep directory at all.
fn check_same_grid(out: &Path, grid: &Grid) -> Result<()> {
    let copy = out.join("sweep.toml");
    match fs::read_to_string(&copy) {
        Ok(text) => {
            let old: Table = toml::from_str(&text).with_context(|| format!("cannot read {}", copy.display()))?;
            if old != grid.table {
                bail!(
                    "{} holds a different grid: to resume, give the same grid; to start another sweep, choose another --out",
                    copy.display()
                );
            }
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            if out.join("results.csv").exists() || out.join("runs").exists() {
                bail!("{} holds results or runs but no sweep.toml: choose another --out", out.display());
            }
            return Ok(());
        }
        Err(e) => return Err(e).with_context(|| format!("cannot read {}", copy.display())),
    }
    for p in &grid.points {
        let path = out.join(p.dir()).join("config.toml");
        if let Ok(text) = fs::read_to_string(&path) {
            let old = Config::from_toml_str(&text).with_context(|| format!("in {}", path.display()))?;
            if old != p.config {
                bail!(
                    "{}'s configuration differs from {} (was the base configuration edited?): choose another --out",
                    p.label(),
                    path.display()
                );
            }
        }
    }
    Ok(())
}

/// Whether `rows` hold every row of one point × seed.
fn is_complete(rows: &[ResultRow], point: usize, seed: u64) -> bool {
    let have: BTreeSet<(&str, bool, &str)> = rows
        .iter()
        .filter(|r| r.point == point && r.seed == seed)
        .map(|r| (r.suite.as_str(), r.actuator_noise, r.controller.as_str()))
        .collect();
    Suite::ALL
        .iter()
        .all(|s| [false, true].iter().all(|&noise| CONTROLLERS.iter().all(|c| have.contains(&(s.name(), noise, *c)))))
}

/// Trains (if needed) and evaluates one run; the returned event is its
/// outcome.
fn run_task(shared: &Shared, task: Task, tx: &mpsc::Sender<Event>) -> Event {
    let point = &shared.points[task.point];
    let run_dir = shared.out.join(point.dir()).join(format!("s{}", task.seed));
    let total_steps = point.config.run.total_steps;
    let note = |text: String| {
        let _ = tx.send(Event::Note(task, text));
    };
    let newest = match store::latest_valid(&run_dir.join("checkpoints")) {
        Ok(c) => c.map(|(_, c)| c.meta.step),
        Err(e) => return Event::Failed(task, format!("cannot read its checkpoints: {e}")),
    };
    match newest {
        Some(step) if step >= total_steps => note(format!("reusing the finished training run (step {step})")),
        _ => {
            if run_dir.exists() {
                let reached = newest.map_or_else(|| "no checkpoint".to_owned(), |s| format!("step {s}"));
                note(format!("restarting an unfinished run from scratch (it had reached {reached} of {total_steps})"));
                if let Err(e) = fs::remove_dir_all(&run_dir) {
                    return Event::Failed(task, format!("cannot remove the unfinished run {}: {e}", run_dir.display()));
                }
            }
            let started = Instant::now();
            match train(shared, point, task.seed, &run_dir) {
                Ok(true) => {}
                Ok(false) => return Event::Interrupted(task),
                Err(e) => return Event::Failed(task, format!("{e:#}")),
            }
            match store::latest_valid(&run_dir.join("checkpoints")) {
                Ok(Some((_, c))) if c.meta.step >= total_steps => note(format!(
                    "trained {} steps in {}",
                    steps(c.meta.step),
                    duration(started.elapsed().as_secs_f64())
                )),
                Ok(c) => {
                    let reached = c.map_or(0, |(_, c)| c.meta.step);
                    return Event::Failed(
                        task,
                        format!("training stopped at step {reached} of {total_steps}{}", log_tail(&run_dir)),
                    );
                }
                Err(e) => return Event::Failed(task, format!("cannot read its checkpoints: {e}")),
            }
        }
    }
    if shared.stop.load(Ordering::SeqCst) {
        return Event::Interrupted(task);
    }
    let started = Instant::now();
    match evaluate_run(shared, point, task.seed, &run_dir) {
        Ok((rows, what)) => Event::Done { task, rows, what, seconds: started.elapsed().as_secs_f64() },
        Err(e) => Event::Failed(task, format!("evaluation failed: {e:#}")),
    }
}

/// Trains one run in a child `eeac train`. `Ok(false)` when interrupted
/// (the child is killed: its run restarts next time anyway).
fn train(shared: &Shared, point: &Point, seed: u64, run_dir: &Path) -> Result<bool> {
    fs::create_dir_all(run_dir).with_context(|| format!("cannot create {}", run_dir.display()))?;
    let log_path = run_dir.join("train.log");
    let log = fs::File::create(&log_path).with_context(|| format!("cannot create {}", log_path.display()))?;
    let config = shared.out.join(point.dir()).join("config.toml");
    let mut child = Command::new(&shared.exe)
        .arg("train")
        .args(["--transport", "inproc", "--quiet", "--seed", &seed.to_string()])
        .env("EEAC_LEARNER_THREADS", shared.learner_threads.to_string())
        .arg("--config")
        .arg(&config)
        .arg("--out")
        .arg(run_dir)
        .stdin(Stdio::null())
        .stdout(log.try_clone().context("cannot share the log file")?)
        .stderr(log)
        .spawn()
        .with_context(|| format!("cannot start {}", shared.exe.display()))?;
    let status = loop {
        if let Some(status) = child.try_wait().context("cannot wait for the training process")? {
            break status;
        }
        if shared.stop.load(Ordering::SeqCst) {
            let _ = child.kill();
            let _ = child.wait();
            return Ok(false);
        }
        thread::sleep(Duration::from_millis(100));
    };
    // A Ctrl-C on the terminal reaches the child too, which then stops
    // early with success: that is an interruption, not a finished run.
    if shared.stop.load(Ordering::SeqCst) {
        return Ok(false);
    }
    if !status.success() {
        bail!("training exited with {status}{}", log_tail(run_dir));
    }
    Ok(true)
}

/// The last lines of a run's `train.log`, indented, for a failure message.
fn log_tail(run_dir: &Path) -> String {
    let path = run_dir.join("train.log");
    let text = fs::read_to_string(&path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    let tail = &lines[lines.len().saturating_sub(LOG_TAIL_LINES)..];
    if tail.is_empty() {
        return format!(" ({} is empty)", path.display());
    }
    let mut s = format!("; last lines of {}:", path.display());
    for l in tail {
        s.push_str("\n    ");
        s.push_str(l);
    }
    s
}

/// Selects a run's checkpoint and evaluates it and the PID on every suite,
/// with actuator noise off and on. Returns the rows and what was evaluated.
fn evaluate_run(shared: &Shared, point: &Point, seed: u64, run_dir: &Path) -> Result<(Vec<ResultRow>, String)> {
    let dir = run_dir.join("checkpoints");
    let episodes = shared.episodes;
    let (step, agent, config, what) = match shared.select {
        Select::Final => {
            let (_, c) =
                store::latest_valid(&dir)?.with_context(|| format!("no valid checkpoint in {}", dir.display()))?;
            let (agent, config) = Agent::from_checkpoint(&c)?;
            (c.meta.step, agent, config, format!("step {} (final)", c.meta.step))
        }
        Select::Best => {
            let all = store::list(&dir)?;
            let mut best: Option<(f64, u64, Agent, Config)> = None;
            let mut considered = 0;
            for (_, path) in &all[all.len().saturating_sub(BEST_OF_LAST)..] {
                let checkpoint = match store::load(path) {
                    Ok(c) => c,
                    Err(e) => {
                        tracing::warn!("skipping {}: {e}", path.display());
                        continue;
                    }
                };
                let (agent, config) = Agent::from_checkpoint(&checkpoint)?;
                // Validation: the run's own suite and actuator noise.
                let mut policy = PolicyController::new(&agent);
                let mae =
                    Summary::of(&eval::evaluate(&config, &mut policy, episodes, VALIDATION_SEED, None)?).mae_rad_s;
                considered += 1;
                if mae.is_finite() && best.as_ref().is_none_or(|b| mae <= b.0) {
                    best = Some((mae, checkpoint.meta.step, agent, config));
                }
            }
            let (mae, step, agent, config) =
                best.with_context(|| format!("no valid checkpoint with a finite MAE in {}", dir.display()))?;
            (step, agent, config, format!("step {step} (best of {considered}, validation MAE {mae:.3} rad/s)"))
        }
    };
    let mut policy = PolicyController::new(&agent);
    let mut rows = Vec::new();
    for &suite in Suite::ALL.iter() {
        for noise in [false, true] {
            let mut on = config.clone();
            on.task = shared.eval_task.clone();
            on.task.suite = suite;
            on.actuator_noise.set_for_evaluation(noise);
            let mut pid = PidController::new(on.pid.clone(), on.sim.dt_s);
            let controllers: [&mut dyn Controller; 2] = [&mut policy, &mut pid];
            for (name, controller) in CONTROLLERS.iter().zip(controllers) {
                let summary = Summary::of(&eval::evaluate(&on, controller, episodes, EVAL_SEED, None)?);
                rows.push(ResultRow {
                    point: point.index,
                    name: point.name.clone(),
                    seed,
                    select: shared.select.name().to_owned(),
                    step,
                    suite: suite.name().to_owned(),
                    actuator_noise: noise,
                    controller: (*name).to_owned(),
                    episodes,
                    values: METRICS.iter().map(|m| (m.get)(&summary)).collect(),
                });
            }
        }
    }
    Ok((rows, what))
}

/// Progress output: a line per event, or an indicatif bar with the lines
/// above it on a terminal (as `eeac train` and `eeac report` do).
struct Progress {
    /// The bar (hidden without a terminal or with `--quiet`).
    bar: ProgressBar,
    /// No lines but failures.
    quiet: bool,
    /// Tasks of this invocation.
    total: usize,
    /// Tasks that need training or evaluation.
    to_run: usize,
    /// Of those, evaluated so far.
    finished: usize,
    /// Of those, failed so far.
    failed: usize,
    /// When the work started.
    started: Instant,
    /// When the next heartbeat line is due.
    cadence: crate::run::Cadence,
}

impl Progress {
    fn new(total: usize, quiet: bool) -> Progress {
        let bar = if quiet || !std::io::stderr().is_terminal() {
            ProgressBar::hidden()
        } else {
            let bar = ProgressBar::new(total as u64);
            bar.set_style(
                ProgressStyle::with_template("{elapsed_precise} [{wide_bar}] {pos}/{len} runs  {msg}")
                    .expect("the template is valid")
                    .progress_chars("=> "),
            );
            bar
        };
        Progress {
            bar,
            quiet,
            total,
            to_run: 0,
            finished: 0,
            failed: 0,
            started: Instant::now(),
            cadence: crate::run::Cadence::new(),
        }
    }

    /// A line per progress interval between events when there is no bar,
    /// so a log shows the sweep working while its runs train.
    fn heartbeat(&mut self) {
        if self.quiet || !self.bar.is_hidden() || !self.cadence.due() {
            return;
        }
        eprintln!(
            "[sweep] {} of {} runs evaluated, {} failed, {} elapsed; {}",
            self.finished,
            self.to_run,
            self.failed,
            duration(self.started.elapsed().as_secs_f64()),
            self.eta()
        );
    }

    fn prefix(&self, points: &[Point], task: Task) -> String {
        format!("[sweep {}/{}] {} seed {}", task.number, self.total, points[task.point].label(), task.seed)
    }

    fn print(&self, text: &str) {
        if self.bar.is_hidden() {
            eprintln!("{text}");
        } else {
            self.bar.println(text);
        }
    }

    /// One progress line.
    fn note(&self, points: &[Point], task: Task, text: &str) {
        if !self.quiet {
            self.print(&format!("{}: {text}", self.prefix(points, task)));
            self.bar.set_message(self.eta());
        }
    }

    /// A failure, shown even with `--quiet`.
    fn failure(&self, points: &[Point], task: Task, reason: &str) {
        self.print(&format!("{}: FAILED: {reason}", self.prefix(points, task)));
    }

    /// The estimated time to the end of the sweep, from the pace so far.
    fn eta(&self) -> String {
        let done = self.finished + self.failed;
        if done == 0 {
            return "ETA unknown".to_owned();
        }
        let left = self.to_run.saturating_sub(done);
        if left == 0 {
            return "all runs done".to_owned();
        }
        let per_run = self.started.elapsed().as_secs_f64() / done as f64;
        format!("ETA {} ({left} of {} runs left)", duration(per_run * left as f64), self.to_run)
    }
}

/// `52 s`, `3 min 20 s`, `2 h 05 min`.
fn duration(seconds: f64) -> String {
    let s = seconds.max(0.0).round() as u64;
    match s {
        0..60 => format!("{s} s"),
        60..3600 => format!("{} min {} s", s / 60, s % 60),
        _ => format!("{} h {:02} min", s / 3600, (s % 3600) / 60),
    }
}

/// `4000`, `250.0 k`, `3.0 M`.
fn steps(n: u64) -> String {
    match n {
        0..10_000 => n.to_string(),
        10_000..1_000_000 => format!("{:.1} k", n as f64 / 1e3),
        _ => format!("{:.1} M", n as f64 / 1e6),
    }
}

// ---------------------------------------------------------------------------
// Summary and figure.

/// `eeac sweep --collect`: only (re)builds `summary.md` and the figure.
fn collect(out: &Path) -> Result<()> {
    if !out.join("results.csv").exists() {
        bail!("{} has no results.csv to collect", out.display());
    }
    build_outputs(out, true)
}

/// Mean and sample standard deviation (`None` below two values).
fn mean_std(values: &[f64]) -> (f64, Option<f64>) {
    let n = values.len();
    if n == 0 {
        return (f64::NAN, None);
    }
    let mean = values.iter().sum::<f64>() / n as f64;
    if n < 2 {
        return (mean, None);
    }
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    (mean, Some(var.sqrt()))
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
fn build_outputs(out: &Path, print_ranking: bool) -> Result<()> {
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
    let (mae, energy) = (metric_index("mae_rad_s"), metric_index("energy_mech_j"));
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
    let (mae, energy) = (metric_index("mae_rad_s"), metric_index("energy_mech_j"));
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

    fn grid(text: &str) -> GridFile {
        toml::from_str(text).expect("a valid grid file")
    }

    fn names(specs: &[PointSpec]) -> Vec<&str> {
        specs.iter().map(|s| s.name.as_str()).collect()
    }

    #[test]
    fn every_shipped_grid_loads() {
        // The grids behind the README's numbers must keep naming keys the
        // configuration has, with values it accepts.
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments");
        let mut loaded = 0;
        for entry in fs::read_dir(&dir).expect("experiments exists") {
            let path = entry.expect("directory entry").path().join("grid.toml");
            if path.is_file() {
                let grid = Grid::load(&path).unwrap_or_else(|e| panic!("{}: {e:#}", path.display()));
                assert!(!grid.points.is_empty(), "{} has no points", path.display());
                loaded += 1;
            }
        }
        assert!(loaded >= 10, "only {loaded} grids in {}", dir.display());
    }

    #[test]
    fn dotted_keys_create_tables_merge_and_replace() {
        let mut t: Table = toml::from_str("[ppo]\nlearning_rate = 0.1\nnum_steps = 5\npid = \"iris\"\n").expect("toml");
        set_dotted(&mut t, "ppo.learning_rate", Value::Float(3e-4)).expect("set");
        set_dotted(&mut t, "a.b.c", Value::Integer(1)).expect("creates tables");
        set_dotted(&mut t, "ppo", toml::from_str::<Table>("num_steps = 7").map(Value::Table).expect("toml"))
            .expect("merge");
        assert_eq!(t["ppo"]["learning_rate"].as_float(), Some(3e-4), "a merged table keeps other keys");
        assert_eq!(t["ppo"]["num_steps"].as_integer(), Some(7));
        assert_eq!(t["a"]["b"]["c"].as_integer(), Some(1));
        let err = set_dotted(&mut t, "ppo.pid.roll", Value::Integer(1)).unwrap_err().to_string();
        assert!(err.contains("`ppo.pid` is a string"), "{err}");
        assert!(set_dotted(&mut t, "ppo..x", Value::Integer(1)).is_err());
        assert!(set_dotted(&mut t, "", Value::Integer(1)).is_err());
    }

    #[test]
    fn axes_enumerate_in_lexicographic_order_after_named_points() {
        let g = grid(
            "base = 'eeac'\n[axes]\n'reward.alpha' = [5.0, 10.0]\n'ppo.learning_rate' = [1e-4, 3e-4, 0.001]\n\
             [[point]]\nname = 'no-ou'\nset = { 'actuator_noise.enabled' = false }\n",
        );
        let specs = enumerate_points(&g).expect("points");
        assert_eq!(
            names(&specs),
            [
                "no-ou",
                "ppo.learning_rate=0.0001,reward.alpha=5",
                "ppo.learning_rate=0.0001,reward.alpha=10",
                "ppo.learning_rate=0.0003,reward.alpha=5",
                "ppo.learning_rate=0.0003,reward.alpha=10",
                "ppo.learning_rate=0.001,reward.alpha=5",
                "ppo.learning_rate=0.001,reward.alpha=10",
            ]
        );
        assert_eq!(specs[0].keys, [("actuator_noise.enabled".to_owned(), Value::Boolean(false))]);
        assert_eq!(specs[4].keys[0], ("ppo.learning_rate".to_owned(), Value::Float(3e-4)));
        assert_eq!(specs[4].keys[1], ("reward.alpha".to_owned(), Value::Float(10.0)));
    }

    #[test]
    fn no_axes_and_no_points_is_the_base() {
        let specs = enumerate_points(&grid("base = 'eeac'\n")).expect("points");
        assert_eq!(specs, [PointSpec { name: "base".into(), keys: vec![] }]);
    }

    #[test]
    fn bad_axes_and_duplicate_names_are_refused() {
        let err = enumerate_points(&grid("base = 'eeac'\n[axes]\n'reward.alpha' = 5.0\n")).unwrap_err().to_string();
        assert!(err.contains("`reward.alpha` must be an array"), "{err}");
        let err = enumerate_points(&grid("base = 'eeac'\n[axes]\n'reward.alpha' = []\n")).unwrap_err().to_string();
        assert!(err.contains("no values"), "{err}");
        let err = enumerate_points(&grid("base = 'eeac'\n[[point]]\nname = 'a'\n[[point]]\nname = 'a'\n"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("two points are named `a`"), "{err}");
        assert!(toml::from_str::<GridFile>("base = 'eeac'\n[axis]\n").unwrap_err().to_string().contains("axis"));
    }

    #[test]
    fn points_get_validated_configurations() {
        let text = "base = 'eeac'\nsteps = 4000\n[set]\n'run.envs_per_actor' = 2\n[axes]\n'reward.alpha' = [5.0, 7.5]\n\
                    [[point]]\nname = 'gymfc reward'\nset = { 'reward.kind' = 'gymfc' }\n";
        let g = Grid::parse(text, Path::new(".")).expect("grid");
        assert_eq!(g.points.len(), 3);
        let eeac = Config::preset("eeac").expect("preset");
        for p in &g.points {
            assert_eq!(p.config.run.total_steps, 4000);
            assert_eq!(p.config.run.envs_per_actor, 2);
            assert_eq!(p.config.ppo.head, eeac.ppo.head, "the base preset is kept");
        }
        assert_eq!(g.points[0].config.reward.kind, eeac_common::reward::RewardKind::Gymfc);
        assert_eq!(g.points[2].config.reward.alpha, 7.5);
        assert_eq!(g.points[2].name, "reward.alpha=7.5");
        assert_eq!(g.points[0].dir(), Path::new("runs/0-gymfc_reward"));
    }

    #[test]
    fn an_unknown_or_mistyped_key_is_named() {
        for (text, key) in [
            ("base = 'eeac'\n[axes]\n'ppo.learnin_rate' = [1e-4]\n", "ppo.learnin_rate"),
            ("base = 'eeac'\n[set]\n'ppo.learning_rate' = 'fast'\n", "ppo.learning_rate"),
            ("base = 'eeac'\n[[point]]\nname = 'x'\nset = { 'sim.airframe.mas_kg' = 1.0 }\n", "sim.airframe.mas_kg"),
        ] {
            let err = format!("{:#}", Grid::parse(text, Path::new(".")).unwrap_err());
            assert!(err.contains(key), "{err}");
        }
        let err = format!("{:#}", Grid::parse("base = 'eeac'\n[set]\n'run.seed' = 3\n", Path::new(".")).unwrap_err());
        assert!(err.contains("run.seed"), "{err}");
        // A value that parses but is out of range names its key too.
        let err =
            format!("{:#}", Grid::parse("base = 'eeac'\n[set]\n'reward.alpha' = -1.0\n", Path::new(".")).unwrap_err());
        assert!(err.contains("reward.alpha") && err.contains("point 0 (base)"), "{err}");
        let err = format!("{:#}", Grid::parse("base = 'nope'\n", Path::new(".")).unwrap_err());
        assert!(err.contains("eeac, paper, gymfc-ppo"), "{err}");
    }

    #[test]
    fn values_render_briefly_and_slugs_are_file_names() {
        assert_eq!(render(&Value::Float(3e-4)), "0.0003");
        assert_eq!(render(&Value::Float(5.0)), "5");
        assert_eq!(render(&Value::String("gymfc".into())), "gymfc");
        assert_eq!(slug("ppo.learning_rate=0.0003,reward.alpha=5"), "ppo.learning_rate_0.0003_reward.alpha_5");
        assert_eq!(slug(""), "point");
        assert_eq!(
            keys_toml(&[("a.b".into(), Value::Float(5.0)), ("c".into(), Value::String("x".into()))]),
            "{ \"a.b\" = 5.0, \"c\" = \"x\" }"
        );
    }

    #[test]
    fn csv_fields_round_trip() {
        let fields = ["plain", "a,b", "say \"hi\"", ""];
        let line = fields.iter().map(|f| csv_field(f)).collect::<Vec<_>>().join(",");
        assert_eq!(csv_split(&line).expect("closed quotes"), fields);
        assert_eq!(csv_split("\"open,x"), None);
    }

    #[test]
    fn result_rows_round_trip_and_completeness_counts_every_cell() {
        let header = csv_split(RESULTS_HEADER).expect("header");
        let columns: Vec<&str> = KEY_COLUMNS.iter().copied().chain(METRICS.iter().map(|m| m.column)).collect();
        assert_eq!(header, columns, "RESULTS_HEADER lists KEY_COLUMNS then METRICS");
        let col: Vec<usize> = (0..columns.len()).collect();
        let mut rows = Vec::new();
        for &suite in Suite::ALL.iter() {
            for noise in [false, true] {
                for c in CONTROLLERS {
                    rows.push(ResultRow {
                        point: 1,
                        name: "a=1,b=2".into(),
                        seed: 2,
                        select: "best".into(),
                        step: 4000,
                        suite: suite.name().into(),
                        actuator_noise: noise,
                        controller: c.into(),
                        episodes: 3,
                        values: (0..METRICS.len()).map(|m| m as f64 * 0.1 + 1e-17).collect(),
                    });
                }
            }
        }
        for r in &rows {
            let back = ResultRow::from_fields(&csv_split(&r.to_csv()).expect("line"), &col).expect("parses");
            assert_eq!(&back, r);
        }
        assert!(is_complete(&rows, 1, 2));
        assert!(!is_complete(&rows[1..], 1, 2));
        assert!(!is_complete(&rows, 1, 3));
    }

    #[test]
    fn mean_and_sample_std() {
        let (m, s) = mean_std(&[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(m, 2.5);
        assert!((s.expect("four values") - (5.0f64 / 3.0).sqrt()).abs() < 1e-15);
        assert_eq!(mean_std(&[2.0]), (2.0, None));
        assert_eq!(pm(&[1.0, 3.0], 2), "2.00 ± 1.41");
        assert_eq!(duration(52.4), "52 s");
        assert_eq!(duration(200.0), "3 min 20 s");
        assert_eq!(steps(3_000_000), "3.0 M");
        assert_eq!(steps(4000), "4000");
    }
}
