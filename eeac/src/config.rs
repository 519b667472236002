//! Where a command's configuration comes from: a TOML file given with
//! `--config`, a shipped preset, the embedded defaults, or a file eeac wrote
//! itself (a run's `config.toml`). Every command reads configurations
//! through here, so each is parsed and validated once, in the same way, and
//! every error names the file.

use std::fs;
use std::path::Path;

use anyhow::{Context, Result};
use eeac_common::Config;

/// Reads and validates the configuration file at `path` (keys left out
/// take the defaults of `configs/default.toml`).
pub fn load(path: &Path) -> Result<Config> {
    let text = fs::read_to_string(path).with_context(|| format!("cannot read configuration {}", path.display()))?;
    parse(&text, path)
}

/// The configuration file at `path`, or the embedded defaults without one.
pub fn load_or_default(path: Option<&Path>) -> Result<Config> {
    path.map_or_else(|| Ok(Config::default()), load)
}

/// Reads a configuration eeac wrote itself: a run's or a followed
/// evaluation's `config.toml`, a sweep point's.
pub fn load_saved(path: &Path) -> Result<Config> {
    let text = fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    parse(&text, path)
}

/// Parses and validates configuration `text` read from `path`.
pub fn parse(text: &str, path: &Path) -> Result<Config> {
    Config::from_toml_str(text).with_context(|| format!("in {}", path.display()))
}
