//! `results.csv`: its columns, its rows, and the file itself, which rows
//! are appended to run by run (see [`super`]).

use std::collections::{BTreeMap, BTreeSet};
use std::fs;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use eeac_common::task::Suite;
use eeac_learner::store;

use crate::columns::{self, Column};

/// One metric of a row of `results.csv`: its column, and how
/// `summary.md` shows it.
pub(super) struct Metric {
    /// The column (its name and its field of a [`eeac_common::metrics::Summary`]).
    pub(super) column: Column,
    /// Label in `summary.md`.
    pub(super) label: &'static str,
    /// Decimals shown in `summary.md`.
    pub(super) decimals: usize,
    /// Whether the policy/PID ratio means something (not for rewards,
    /// which are negative penalties).
    pub(super) ratio: bool,
}

/// A [`Metric`], on one line.
const fn metric(column: Column, label: &'static str, decimals: usize) -> Metric {
    Metric { column, label, decimals, ratio: true }
}

/// The metrics of `results.csv`, in column order.
pub(super) const METRICS: [Metric; 11] = [
    metric(columns::MAE, "MAE (rad/s)", 3),
    metric(columns::MAE_ROLL, "MAE roll (rad/s)", 3),
    metric(columns::MAE_PITCH, "MAE pitch (rad/s)", 3),
    metric(columns::MAE_YAW, "MAE yaw (rad/s)", 3),
    metric(columns::MOTOR, "mean motor speed (RPM)", 0),
    metric(columns::MOTOR_DELTA, "mean motor change (RPM/step)", 2),
    metric(columns::ENERGY_MECH, "shaft energy (J/episode)", 1),
    metric(columns::ENERGY_PAPER, "paper eq. 10 energy (J/episode)", 4),
    metric(columns::ENERGY_PAPER_SUM, "paper eq. 10, summed over steps", 1),
    // Rewards are negative penalties: a ratio of two would read backwards.
    Metric { column: columns::REWARD, label: "mean reward (the point's kind)", decimals: 4, ratio: false },
    metric(columns::MECH_POWER, "mean shaft power (W)", 1),
];

/// Columns of `results.csv` before the metrics.
const KEY_COLUMNS: [&str; 9] =
    ["point", "name", "seed", "select", "step", "suite", "actuator_noise", "controller", "episodes"];

/// The header of `results.csv`: [`KEY_COLUMNS`], then the [`METRICS`].
/// `step` is the evaluated checkpoint's step (on the PID rows too: the
/// checkpoint the PID was compared with), `select` is `final` or `best`,
/// `actuator_noise` is `on` or `off`, `controller` is `policy` or `pid`.
pub(super) fn header() -> String {
    let metrics: Vec<Column> = METRICS.iter().map(|m| m.column).collect();
    format!("{},{}", KEY_COLUMNS.join(","), columns::header(&metrics))
}

/// The controllers of every evaluation, as written in `results.csv`.
pub(super) const CONTROLLERS: [&str; 2] = ["policy", "pid"];

/// Position of a column in [`METRICS`].
pub(super) fn metric_index(column: Column) -> usize {
    METRICS.iter().position(|m| m.column.name == column.name).expect("a metric of METRICS")
}

/// One CSV field, quoted when it holds a comma, a quote or a line break.
pub(super) fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) { format!("\"{}\"", s.replace('"', "\"\"")) } else { s.to_owned() }
}

/// Splits one CSV line into fields (RFC 4180 quoting); `None` if a quote is
/// left open (a torn line).
pub(super) fn csv_split(line: &str) -> Option<Vec<String>> {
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
pub(super) struct ResultRow {
    /// Point index.
    pub(super) point: usize,
    /// Point name.
    pub(super) name: String,
    /// Run seed.
    pub(super) seed: u64,
    /// `final` or `best`.
    pub(super) select: String,
    /// Step of the evaluated checkpoint.
    pub(super) step: u64,
    /// Suite name.
    pub(super) suite: String,
    /// Whether actuator noise was on.
    pub(super) actuator_noise: bool,
    /// `policy` or `pid`.
    pub(super) controller: String,
    /// Episodes averaged.
    pub(super) episodes: usize,
    /// The [`METRICS`], in order.
    pub(super) values: Vec<f64>,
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
pub(super) fn read_results(path: &Path) -> Result<Vec<ResultRow>> {
    let text = match fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(e).with_context(|| format!("cannot read {}", path.display())),
    };
    let mut lines = text.lines();
    let Some(header) = lines.next() else { return Ok(Vec::new()) };
    let header = csv_split(header).unwrap_or_default();
    let names: Vec<&str> = KEY_COLUMNS.iter().copied().chain(METRICS.iter().map(|m| m.column.name)).collect();
    let col = names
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
pub(super) struct ResultsFile {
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
    pub(super) fn open(path: &Path) -> Result<ResultsFile> {
        if !path.exists() {
            let name = path.file_name().map_or_else(|| "results.csv".into(), |n| n.to_string_lossy().into_owned());
            let tmp = path.with_file_name(format!(".{name}.{}.tmp", std::process::id()));
            fs::write(&tmp, format!("{}\n", header())).with_context(|| format!("cannot write {}", tmp.display()))?;
            let linked = fs::hard_link(&tmp, path);
            let _ = fs::remove_file(&tmp);
            match linked {
                Ok(()) => return Ok(ResultsFile { path: path.to_owned() }),
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
                Err(e) => return Err(e).with_context(|| format!("cannot create {}", path.display())),
            }
        }
        let text = fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
        if text.lines().next() != Some(header().as_str()) {
            bail!("{} has other columns than this version of eeac writes", path.display());
        }
        store::cut_torn_line(path)?;
        Ok(ResultsFile { path: path.to_owned() })
    }

    /// Appends one run's rows in a single write.
    pub(super) fn append(&self, rows: &[ResultRow]) -> Result<()> {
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
pub(super) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    if fs::read(path).is_ok_and(|old| old == bytes) {
        return Ok(());
    }
    Ok(store::write_bytes_atomic(path, bytes)?)
}

/// Whether `rows` hold every row of one point × seed.
pub(super) fn is_complete(rows: &[ResultRow], point: usize, seed: u64) -> bool {
    let have: BTreeSet<(&str, bool, &str)> = rows
        .iter()
        .filter(|r| r.point == point && r.seed == seed)
        .map(|r| (r.suite.as_str(), r.actuator_noise, r.controller.as_str()))
        .collect();
    Suite::ALL
        .iter()
        .all(|s| [false, true].iter().all(|&noise| CONTROLLERS.iter().all(|c| have.contains(&(s.name(), noise, *c)))))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_fields_round_trip() {
        let fields = ["plain", "a,b", "say \"hi\"", ""];
        let line = fields.iter().map(|f| csv_field(f)).collect::<Vec<_>>().join(",");
        assert_eq!(csv_split(&line).expect("closed quotes"), fields);
        assert_eq!(csv_split("\"open,x"), None);
    }

    #[test]
    fn result_rows_round_trip_and_completeness_counts_every_cell() {
        assert_eq!(
            header(),
            "point,name,seed,select,step,suite,actuator_noise,controller,episodes,mae_rad_s,mae_roll_rad_s,\
             mae_pitch_rad_s,mae_yaw_rad_s,mean_motor_rpm,mean_motor_delta_rpm,energy_mech_j,energy_paper_j,\
             energy_paper_sum,mean_reward,mean_mech_power_w",
            "the header of existing files"
        );
        let columns = csv_split(&header()).expect("header");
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
}
