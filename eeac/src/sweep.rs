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
//! * the run seeds are 1..=[`MAX_SEEDS`], never either constant, and the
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
//! | `results.csv` | one row per point, seed, suite, actuator noise and controller (the columns of `columns.rs`) |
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

use clap::ValueEnum;

mod grid;
mod progress;
mod results;
mod runner;
mod summary;

pub use runner::{Options, run};
pub use summary::collect;

/// Seed of the evaluation episodes (`eval::evaluate`'s `seed`); see the
/// module documentation for why it meets no training or validation episode.
pub const EVAL_SEED: u64 = 1_000_003;

/// Seed of the validation episodes that `--select best` picks a checkpoint
/// on.
pub const VALIDATION_SEED: u64 = 2_000_003;

/// `--select best` considers this many of a run's newest checkpoints.
pub const BEST_OF_LAST: usize = 10;

/// Largest `--seeds`: run seeds stay far below [`EVAL_SEED`] and
/// [`VALIDATION_SEED`].
pub const MAX_SEEDS: u64 = 1000;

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

/// How `eeac sweep` picks the checkpoint of a run to evaluate.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Select {
    /// The newest valid checkpoint.
    Final,
    /// Of the last 10 checkpoints, the one with the lowest MAE on validation
    /// episodes of the run's own suite and actuator noise.
    Best,
}

impl Select {
    /// The name used on the command line and in `results.csv`.
    pub fn name(self) -> &'static str {
        match self {
            Select::Final => "final",
            Select::Best => "best",
        }
    }
}
