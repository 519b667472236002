//! `eeac eval` and `eeac tune-pid`: run controllers on the task.

use std::fs;
use std::path::Path;

use anyhow::{Context, Result, bail};
use eeac_common::Config;
use eeac_common::agent::{Agent, PolicyController};
use eeac_common::eval::{self, ConstantController, Controller, TraceRow};
use eeac_common::metrics::Summary;
use eeac_common::pid::{PidController, PidGains};
use eeac_common::task::TaskConfig;
use eeac_common::validate::Preset;
use eeac_learner::store;
use serde::Serialize;

use crate::cli::{ConfigArgs, ControllerKind, EvalArgs, Switch, TuneArgs};
use crate::{plot, table};

/// Reads the configuration file, or the embedded defaults.
pub fn load_config(args: &ConfigArgs) -> Result<Config> {
    match &args.config {
        None => Ok(Config::default()),
        Some(path) => {
            let text =
                fs::read_to_string(path).with_context(|| format!("cannot read configuration {}", path.display()))?;
            Config::from_toml_str(&text).with_context(|| format!("in {}", path.display()))
        }
    }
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

/// Runs `eeac eval`.
pub fn run(args: EvalArgs) -> Result<()> {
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
        _ => load_config(&args.config)?,
    };
    if args.default_task {
        config.task = TaskConfig::default();
    }
    if let Some(suite) = args.suite {
        config.task.suite = suite.suite();
    }
    if let Some(switch) = args.actuator_noise {
        config.actuator_noise.set_for_evaluation(switch == Switch::On);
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

/// Runs `eeac tune-pid`.
pub fn tune(args: TuneArgs) -> Result<()> {
    let config = load_config(&args.config)?;
    let start = PidGains::preset(&args.start)?;
    eprintln!(
        "tuning from `{}` on the step suite: {} episodes per evaluation, seed {}, {} rounds",
        start.name, args.episodes, args.seed, args.rounds
    );
    let mut last_best = f64::INFINITY;
    let report =
        eval::tune_pid(&config, start, args.episodes as usize, args.seed, args.rounds as usize, &mut |n, best| {
            if best < last_best {
                eprintln!("  evaluation {n:4}: best MAE {best:.4} rad/s");
                last_best = best;
            }
        })?;
    let g = &report.gains;
    eprintln!(
        "MAE {:.4} -> {:.4} rad/s after {} evaluations",
        report.start_mae_rad_s, report.best_mae_rad_s, report.evaluations
    );
    println!("[pid]");
    println!("name = \"tuned\"");
    for (axis, gains) in [("roll", g.roll), ("pitch", g.pitch), ("yaw", g.yaw)] {
        println!("{axis} = [{:.6}, {:.6}, {:.6}]", gains[0], gains[1], gains[2]);
    }
    println!("output_scale = {}", g.output_scale);
    println!("throttle = {}", g.throttle);
    println!("integral_limit = {}", g.integral_limit);
    Ok(())
}
