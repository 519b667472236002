//! The grid file of a sweep (see [`super`]): read, its points enumerated
//! in their fixed order, and each point's configuration built from the
//! base by dotted-key edits and validated before anything runs.

use std::collections::BTreeSet;
use std::fs;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};
use eeac_common::Config;
use eeac_common::config::PRESETS;
use eeac_common::task::TaskConfig;
use serde::Deserialize;
use toml::{Table, Value};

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
pub(super) struct Point {
    /// Index, from 0, in the fixed order.
    pub(super) index: usize,
    /// Name.
    pub(super) name: String,
    /// The point's own keys (not the grid's `steps` and `[set]`).
    pub(super) keys: Vec<(String, Value)>,
    /// Its full, validated configuration.
    pub(super) config: Config,
}

impl Point {
    /// The point's directory below the sweep's `--out`.
    pub(super) fn dir(&self) -> PathBuf {
        PathBuf::from("runs").join(format!("{}-{}", self.index, slug(&self.name)))
    }

    /// `point N (name)`, for messages.
    pub(super) fn label(&self) -> String {
        format!("point {} ({})", self.index, self.name)
    }
}

/// A resolved grid: its text, its parsed table (to compare with another
/// grid), and its points.
#[derive(Debug)]
pub(super) struct Grid {
    /// The file's text, copied to `sweep.toml`.
    pub(super) text: String,
    /// The file parsed, so that grids compare without regard to layout or
    /// comments.
    pub(super) table: Table,
    /// Every point, numbered.
    pub(super) points: Vec<Point>,
    /// The base configuration's task: what every point is evaluated on.
    pub(super) eval_task: TaskConfig,
}

impl Grid {
    /// Reads, resolves and validates the grid file at `path`.
    pub(super) fn load(path: &Path) -> Result<Grid> {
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
pub(super) fn keys_toml(keys: &[(String, Value)]) -> String {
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

/// Refuses a `--out` that holds another grid's sweep, or points whose
/// configuration changed since (a base file edited), or that is not a
/// sweep directory at all.
pub(super) fn check_same_grid(out: &Path, grid: &Grid) -> Result<()> {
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
            let old = crate::config::parse(&text, &path)?;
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
        // The grids behind the research log's numbers must keep naming keys
        // the configuration has, with values it accepts: every `grid.toml`
        // under experiments/, at any depth.
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments");
        let mut loaded = 0;
        let mut pending = vec![dir.clone()];
        while let Some(d) = pending.pop() {
            for entry in fs::read_dir(&d).expect("experiments exists") {
                let path = entry.expect("directory entry").path();
                if path.is_dir() {
                    pending.push(path);
                } else if path.file_name().is_some_and(|n| n == "grid.toml") {
                    let grid = Grid::load(&path).unwrap_or_else(|e| panic!("{}: {e:#}", path.display()));
                    assert!(!grid.points.is_empty(), "{} has no points", path.display());
                    loaded += 1;
                }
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
}
