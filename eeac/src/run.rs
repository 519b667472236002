//! The plumbing every training command shares: resolving flags into a
//! configuration and a run directory, the Ctrl-C stop flag, progress output
//! (a bar on a terminal, log lines at a steady cadence otherwise) and the
//! final evaluation against the PID. The training commands, the process
//! launcher, `report`, `sweep`, `follow` and `bench` use it; it uses none
//! of them.

use std::fs;
use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use eeac_common::Config;
use eeac_common::agent::{Agent, PolicyController};
use eeac_common::eval;
use eeac_common::metrics::Summary;
use eeac_common::pid::PidController;
use eeac_common::task::TaskConfig;
use eeac_common::validate::Validate;
use eeac_learner::{Learner, store};
use indicatif::{ProgressBar, ProgressStyle};

use crate::options::RunArgs;

/// The environment variable that sets the cadence of progress lines, in
/// seconds (tests shorten it).
pub const PROGRESS_INTERVAL_VAR: &str = "EEAC_PROGRESS_INTERVAL_S";

/// The cadence of progress lines when [`PROGRESS_INTERVAL_VAR`] is unset.
pub const DEFAULT_PROGRESS_INTERVAL: Duration = Duration::from_secs(10);

/// Resolves flags and files into the run's configuration and directory,
/// and the learner to resume, if any. Says once (unless `--quiet`) when the
/// step count will be rounded up to whole updates.
pub fn prepare(args: &RunArgs) -> Result<(Config, PathBuf, Option<Learner>)> {
    if args.resume
        && (args.seed.is_some() || args.actors.is_some() || args.envs.is_some() || args.config.config.is_some())
    {
        bail!(
            "--resume keeps the run's own configuration: only --steps may change (drop --seed/--actors/--envs/--config)"
        );
    }
    let mut config = match &args.config.config {
        Some(path) => crate::config::load(path).with_context(|| format!("loading {}", path.display()))?,
        None => Config::preset(&args.preset)?,
    };
    if let Some(s) = args.seed {
        config.run.seed = s;
    }
    if let Some(s) = args.steps {
        config.run.total_steps = s;
    }
    if let Some(a) = args.actors {
        config.run.actors = a;
    }
    if let Some(e) = args.envs {
        config.run.envs_per_actor = e;
    }
    config.validate("").context("invalid run configuration")?;
    // Default run directory: named after the preset, or the config file.
    let name = match &args.config.config {
        Some(path) => path.file_stem().map_or_else(|| "run".to_owned(), |s| s.to_string_lossy().into_owned()),
        None => args.preset.clone(),
    };
    let out = args.out.clone().unwrap_or_else(|| PathBuf::from(format!("runs/{name}-s{}", config.run.seed)));
    let ckpt_dir = out.join("checkpoints");
    let existing = store::list(&ckpt_dir)?;
    let found = if args.resume_if_any { store::latest_valid(&ckpt_dir)? } else { None };
    if let Some((_, checkpoint)) = &found {
        // The flags describe the run a restarted workload expects to find:
        // anything but its length differing means another run lives here.
        let theirs = Learner::from_checkpoint(checkpoint)?;
        let mut ours = config.clone();
        ours.run.total_steps = theirs.config().run.total_steps;
        if ours.to_toml_string() != theirs.config().to_toml_string() {
            bail!(
                "--resume-if-any: the run in {} has another configuration than these flags give; \
                 choose another --out, or pass the run's own configuration",
                out.display()
            );
        }
    }
    let learner = if args.resume || found.is_some() {
        let (path, checkpoint) = match found {
            Some(f) => f,
            None => store::latest_valid(&ckpt_dir)?
                .with_context(|| format!("--resume: no valid checkpoint in {}", ckpt_dir.display()))?,
        };
        let mut learner = Learner::from_checkpoint(&checkpoint)?;
        eprintln!("resuming from {} (step {})", path.display(), checkpoint.meta.step);
        // The run keeps its own configuration; only its length may change.
        config = learner.config().clone();
        if let Some(s) = args.steps {
            config.run.total_steps = s;
            learner = Learner::from_checkpoint(&{
                let mut c = checkpoint.clone();
                c.meta.config_toml = config.to_toml_string();
                c
            })?;
        }
        Some(learner)
    } else {
        if !existing.is_empty() {
            // With --resume-if-any this means none of them is valid.
            bail!(
                "{} already holds checkpoints: pass --resume to continue that run, or choose another --out",
                out.display()
            );
        }
        None
    };
    if !args.quiet
        && let Some(note) = rounding_note(&config, learner.as_ref().map_or(0, Learner::global_step))
    {
        eprintln!("{note}");
    }
    Ok((config, out, learner))
}

/// The note printed when `run.total_steps` is not reached by whole updates
/// from `start_step`: training only stops at an update boundary, so it runs
/// to the next one. Any change is reported, however small, because the
/// step count names the final checkpoint.
pub fn rounding_note(config: &Config, start_step: u64) -> Option<String> {
    let run = &config.run;
    let per_update = config.steps_per_update();
    if per_update == 0 || start_step >= run.total_steps {
        return None;
    }
    let updates = (run.total_steps - start_step).div_ceil(per_update);
    let trained = start_step + updates * per_update;
    (trained != run.total_steps).then(|| {
        format!(
            "note: training runs in whole updates of {per_update} steps ({} actors x {} envs x {} steps), \
             so {} steps become {trained}",
            run.actors, run.envs_per_actor, config.ppo.num_steps, run.total_steps
        )
    })
}

/// Creates the run directory with its `checkpoints/` folder, writes
/// `config.toml`, and returns the run id (the directory's name).
pub fn create_run_dir(config: &Config, out: &std::path::Path) -> Result<String> {
    fs::create_dir_all(out.join("checkpoints")).with_context(|| format!("cannot create {}", out.display()))?;
    store::write_bytes_atomic(&out.join("config.toml"), config.to_toml_string().as_bytes())?;
    Ok(out.file_name().map_or_else(|| "run".to_owned(), |n| n.to_string_lossy().into_owned()))
}

/// A stop flag wired to Ctrl-C once per process: later callers (a benchmark
/// launching several runs) share the first handler's flag.
pub fn stop_flag(what: &'static str) -> Result<Arc<AtomicBool>> {
    static FLAG: std::sync::OnceLock<Arc<AtomicBool>> = std::sync::OnceLock::new();
    if let Some(f) = FLAG.get() {
        return Ok(f.clone());
    }
    let f = stop_on_interrupt(what)?;
    Ok(FLAG.get_or_init(|| f).clone())
}

/// A flag set by the first Ctrl-C (or SIGTERM); the second exits at once.
pub fn stop_on_interrupt(what: &'static str) -> Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || {
        if flag.swap(true, Ordering::SeqCst) {
            eprintln!("\nsecond interrupt: exiting now");
            std::process::exit(130);
        }
        eprintln!("\ninterrupted: {what} (Ctrl-C again to abort)");
    })
    .context("cannot install the Ctrl-C handler")?;
    Ok(stop)
}

/// The cadence of progress lines: [`PROGRESS_INTERVAL_VAR`] in seconds if
/// it holds a positive number, else [`DEFAULT_PROGRESS_INTERVAL`].
pub fn progress_interval() -> Duration {
    std::env::var(PROGRESS_INTERVAL_VAR)
        .ok()
        .and_then(|v| v.trim().parse::<f64>().ok())
        .filter(|s| s.is_finite() && *s > 0.0)
        .map_or(DEFAULT_PROGRESS_INTERVAL, Duration::from_secs_f64)
}

/// Says when the next progress line is due.
pub struct Cadence {
    /// Time between lines.
    interval: Duration,
    /// When the last line was printed (or the cadence started).
    last: Instant,
}

impl Cadence {
    /// A cadence of [`progress_interval`] starting now.
    pub fn new() -> Cadence {
        Cadence { interval: progress_interval(), last: Instant::now() }
    }

    /// Whether a line is due; if so, the next one is due an interval from
    /// now.
    pub fn due(&mut self) -> bool {
        if self.last.elapsed() >= self.interval {
            self.last = Instant::now();
            true
        } else {
            false
        }
    }
}

/// Progress of a training run: an indicatif bar on a terminal, otherwise a
/// log line per [`progress_interval`] (nothing with `--quiet`).
pub struct Progress {
    /// The bar (hidden without a terminal or with `--quiet`).
    bar: ProgressBar,
    /// Whether to print lines (no terminal and not `--quiet`).
    lines: bool,
    /// When the next line is due.
    cadence: Cadence,
    /// The run's step target, for the lines.
    total: u64,
}

impl Progress {
    /// Progress towards `total` steps, starting at step `at`.
    pub fn new(total: u64, at: u64, quiet: bool) -> Progress {
        let terminal = std::io::stderr().is_terminal();
        let bar = if quiet || !terminal {
            ProgressBar::hidden()
        } else {
            let bar = ProgressBar::new(total);
            bar.set_style(
                ProgressStyle::with_template(
                    "{elapsed_precise} [{wide_bar}] {human_pos}/{human_len} steps  {per_sec}  ETA {eta}  {msg}",
                )
                .expect("the template is valid")
                .progress_chars("=> "),
            );
            bar.set_position(at);
            bar
        };
        Progress { bar, lines: !quiet && !terminal, cadence: Cadence::new(), total }
    }

    /// Shows the run at `step`, trained at `steps_per_s`, with `message`
    /// (return, rate error, ...): moves the bar, or prints a line when one
    /// is due.
    pub fn update(&mut self, step: u64, steps_per_s: f64, message: &str) {
        self.bar.set_position(step);
        self.bar.set_message(message.to_owned());
        if self.lines && self.cadence.due() {
            eprintln!("step {step:>10} / {}  {steps_per_s:>7.0} steps/s  {message}", self.total);
        }
    }

    /// Prints `text` on a line of its own, above the bar if there is one.
    pub fn println(&self, text: &str) {
        if self.bar.is_hidden() {
            eprintln!("{text}");
        } else {
            self.bar.println(text);
        }
    }

    /// Removes the bar.
    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

/// What the progress line adds once the learner has failed a write of a
/// run file: "  write failures N in a row, M in all" (empty before).
pub fn write_failures_note(in_a_row: u32, total: u64) -> String {
    if total == 0 { String::new() } else { format!("  write failures {in_a_row} in a row, {total} in all") }
}

/// Evaluates the final policy beside the PID on the same episodes: on the
/// run's own `[task]`, and, when that differs from the default one, on the
/// default `[task]` too — the episodes `eeac sweep` and `eeac eval
/// --default-task` score every controller on, so that a run trained on
/// other episodes (0.5 s `ep` episodes, say) is also reported on the common
/// benchmark.
pub fn report_final(config: &Config, agent: &Agent) -> Result<()> {
    let episodes = 20;
    let seed = 12345;
    let noise = if config.actuator_noise.enabled { "on" } else { "off" };
    let default_task = TaskConfig::default();
    let mut tasks = vec![(config.task.clone(), "the run's [task]")];
    if config.task != default_task {
        tasks.push((default_task, "the default [task], as eeac sweep and eeac eval --default-task score it"));
    }
    for (task, which) in tasks {
        let flown = Config { task, ..config.clone() };
        let mut policy = PolicyController::new(agent);
        let trained = Summary::of(&eval::evaluate(&flown, &mut policy, episodes, seed, None)?);
        let mut pid = PidController::new(flown.pid.clone(), flown.sim.dt_s);
        let baseline = Summary::of(&eval::evaluate(&flown, &mut pid, episodes, seed, None)?);
        eprintln!(
            "final policy on {episodes} `{}` episodes of {} s ({which}; actuator noise {noise}): MAE {:.3} rad/s, \
             motor change {:.2} RPM/step; PID on the same episodes: MAE {:.3} rad/s, motor change {:.2} RPM/step",
            flown.task.suite.name(),
            flown.task.episode_s(),
            trained.mae_rad_s,
            trained.mean_motor_delta_rpm,
            baseline.mae_rad_s,
            baseline.mean_motor_delta_rpm
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(total: u64) -> Config {
        let mut c = Config::default();
        c.run.actors = 2;
        c.run.envs_per_actor = 10;
        c.ppo.num_steps = 500;
        c.run.total_steps = total;
        c
    }

    #[test]
    fn rounding_is_reported_whenever_the_step_count_changes() {
        assert_eq!(rounding_note(&config(20_000), 0), None);
        let note = rounding_note(&config(12), 0).expect("12 steps round up");
        assert!(note.contains("12 steps become 10000"), "{note}");
        assert!(rounding_note(&config(10_001), 0).expect("one step over").contains("become 20000"));
        // A resumed run counts from its step.
        assert_eq!(rounding_note(&config(25_000), 5_000), None);
        assert_eq!(rounding_note(&config(5_000), 5_000), None);
    }
}
