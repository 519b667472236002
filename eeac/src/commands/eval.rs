//! `eeac eval`: run a controller (the PID, a constant duty or a trained
//! checkpoint) on a target suite and print the metrics, optionally with the
//! first episode's trace and plot. `eeac eval --follow` is the older
//! spelling of `eeac follow`, and runs it.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;
use eeac_common::agent::{Agent, PolicyController};
use eeac_common::eval::{self, ConstantController, Controller, TraceRow};
use eeac_common::metrics::Summary;
use eeac_common::pid::{PidController, PidGains};
use eeac_common::task::TaskConfig;
use eeac_common::validate::Preset;
use eeac_learner::store;
use serde::Serialize;

use super::follow::{FollowArgs, FollowLinkArgs};
use crate::options::{ConfigArgs, ControllerKind, SuiteArg, Switch};
use crate::{plot, table};

/// `eeac eval` flags.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Configuration.
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Controller to run: `pid`, `constant`, `latest` (the newest valid
    /// checkpoint of `--run`) or a checkpoint file. A checkpoint is evaluated
    /// with its deterministic policy (the mean) in its own configuration,
    /// with `--suite` and `--actuator-noise` applied on top.
    #[arg(long, default_value = "pid")]
    pub controller: ControllerKind,
    /// Run directory for `--controller latest`.
    #[arg(long, value_name = "DIR")]
    pub run: Option<PathBuf>,
    /// PID gain preset (`iris`, `gymfc`) overriding the configuration's.
    #[arg(long, value_name = "PRESET")]
    pub pid: Option<String>,
    /// Duty of the constant controller, in [0, 1].
    #[arg(long, default_value_t = 0.5)]
    pub duty: f32,
    /// Target suite (default: the configuration's `task.suite`, `ep` unless
    /// changed).
    #[arg(long, value_enum)]
    pub suite: Option<SuiteArg>,
    /// Fly the default `[task]` (the suites as `configs/default.toml` defines
    /// them, as `eeac sweep` scores every point) instead of the
    /// configuration's: a run trained on other episodes (0.5 s `ep`, say) is
    /// then scored on the same episodes as every other.
    #[arg(long)]
    pub default_task: bool,
    /// Number of episodes.
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u32).range(1..=100_000))]
    pub episodes: u32,
    /// Evaluation seed: the same seed gives every controller the same targets
    /// and noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Actuator (OU) noise on or off (overrides `actuator_noise.enabled`).
    #[arg(long, value_enum)]
    pub actuator_noise: Option<Switch>,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Write the first episode's per-step trace to this CSV file.
    #[arg(long, value_name = "FILE.csv")]
    pub trace: Option<PathBuf>,
    /// Plot the first episode's rates against the targets to this PNG file
    /// (an SVG is written beside it).
    #[arg(long, value_name = "FILE.png")]
    pub plot: Option<PathBuf>,
    /// Follow a training run: evaluate every checkpoint the learner at
    /// `--learner` announces, as `eeac report` does, into `--out`, until the
    /// run has finished (see docs/guide/watching.md). The same as
    /// `eeac follow`.
    #[arg(long, requires_all = ["learner", "out"],
          conflicts_with_all = ["controller", "run", "pid", "duty", "json", "trace", "plot"])]
    pub follow: bool,
    /// Learner URL to follow.
    #[arg(long, value_name = "URL", requires = "follow")]
    pub learner: Option<String>,
    /// Directory of a followed evaluation (`checkpoints.csv`, figures, the
    /// downloaded checkpoints); an existing one is resumed.
    #[arg(long, value_name = "DIR", requires = "follow")]
    pub out: Option<PathBuf>,
    /// A followed evaluation's figures, token and TLS.
    #[command(flatten)]
    pub link: FollowLinkArgs,
}

/// What `eeac eval --json` prints.
#[derive(Serialize)]
struct EvalReport<'a> {
    /// Controller that ran (`pid:iris`, `constant:0.5`, ...).
    controller: &'a str,
    /// Suite name.
    suite: &'a str,
    /// Evaluation seed.
    seed: u64,
    /// Whether actuator noise was on.
    actuator_noise: bool,
    /// Averaged metrics.
    summary: &'a Summary,
}

/// Runs `eeac eval`; with `--follow`, `eeac follow`.
pub fn exec(args: EvalArgs) -> Result<()> {
    if args.follow {
        return super::follow::exec(FollowArgs::try_from(args)?);
    }
    let checkpoint = match &args.controller {
        ControllerKind::Checkpoint(path) => Some((path.clone(), store::load(path)?)),
        ControllerKind::Latest => {
            let run = args.run.as_ref().context("--controller latest needs --run DIR")?;
            let dir = run.join("checkpoints");
            Some(store::latest_valid(&dir)?.with_context(|| format!("no valid checkpoint in {}", dir.display()))?)
        }
        _ => None,
    };
    let mut config = match (&checkpoint, &args.config.config) {
        (Some((_, c)), None) => Agent::from_checkpoint(c)?.1,
        _ => args.config.load()?,
    };
    if args.default_task {
        config.task = TaskConfig::default();
    }
    if let Some(suite) = args.suite {
        config.task.suite = suite.suite();
    }
    if let Some(switch) = args.actuator_noise {
        config.actuator_noise.set_for_evaluation(switch.is_on());
    }
    if let Some(name) = &args.pid {
        config.pid = PidGains::preset(name)?;
    }
    let (label, mut controller): (String, Box<dyn Controller>) = match &args.controller {
        ControllerKind::Pid => {
            (format!("pid:{}", config.pid.name), Box::new(PidController::new(config.pid.clone(), config.sim.dt_s)))
        }
        ControllerKind::Constant => {
            if !(0.0..=1.0).contains(&args.duty) {
                bail!("--duty must lie in [0, 1], got {}", args.duty);
            }
            (format!("constant:{}", args.duty), Box::new(ConstantController { duty: args.duty }))
        }
        ControllerKind::Checkpoint(_) | ControllerKind::Latest => {
            let (path, c) = checkpoint.as_ref().expect("a checkpoint was loaded for this controller");
            let (agent, trained) = Agent::from_checkpoint(c)?;
            let name =
                path.file_name().map_or_else(|| path.display().to_string(), |n| n.to_string_lossy().into_owned());
            (format!("policy:{name}"), Box::new(PolicyController::trained_with(&agent, &trained)))
        }
    };
    let want_trace = args.trace.is_some() || args.plot.is_some();
    let mut rows = Vec::new();
    let metrics = eval::evaluate(
        &config,
        controller.as_mut(),
        args.episodes as usize,
        args.seed,
        want_trace.then_some(&mut rows),
    )?;
    let summary = Summary::of(&metrics);
    if let Some(path) = &args.trace {
        write_trace(path, &rows)?;
    }
    if let Some(path) = &args.plot {
        let title = format!("{label}, {} suite, seed {}", config.task.suite.name(), args.seed);
        plot::trace(path, &rows, &title)?;
    }
    let suite = config.task.suite.name();
    if args.json {
        let report = EvalReport {
            controller: &label,
            suite,
            seed: args.seed,
            actuator_noise: config.actuator_noise.enabled,
            summary: &summary,
        };
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "{label} on the {suite} suite: {} episodes, seed {}, actuator noise {}",
            summary.episodes,
            args.seed,
            if config.actuator_noise.enabled { "on" } else { "off" }
        );
        print!("{}", table::summary(&summary));
    }
    Ok(())
}

/// Writes trace rows as CSV, atomically.
fn write_trace(path: &Path, rows: &[TraceRow]) -> Result<()> {
    let obs_dim = rows.first().map_or(0, |r| r.obs.len());
    let mut text = eval::trace_header(obs_dim) + "\n";
    for row in rows {
        text.push_str(&row.to_csv());
        text.push('\n');
    }
    store::write_bytes_atomic(path, text.as_bytes())?;
    Ok(())
}

impl TryFrom<EvalArgs> for FollowArgs {
    type Error = anyhow::Error;

    /// `eeac eval --follow`'s flags as `eeac follow`'s.
    fn try_from(args: EvalArgs) -> Result<FollowArgs> {
        Ok(FollowArgs {
            config: args.config,
            learner: args.learner.context("--follow needs --learner URL")?,
            out: args.out.context("--follow needs --out DIR")?,
            suite: args.suite,
            episodes: args.episodes,
            seed: args.seed,
            actuator_noise: args.actuator_noise,
            link: args.link,
        })
    }
}
