//! `eeac train`: a whole training run on one box. With `--transport shm`
//! (the default) or `grpc` it launches a learner process and actor
//! processes ([`crate::service::launch`]); with `inproc` it runs in one
//! process: actor threads step their environments and send chunks over
//! channels; this thread runs the learner, writes `progress.csv` and the
//! checkpoints, and shows progress. All three train bit-identically in sync
//! mode.
//!
//! Run directory (`--out`, default `runs/<preset>-s<seed>`):
//!
//! | path | what |
//! |---|---|
//! | `config.toml` | the full configuration of the run |
//! | `progress.csv` | one row per update, CleanRL metric names |
//! | `checkpoints/step-XXXXXXXXX.safetensors` | every `run.checkpoint_every_steps`, and at the end |
//!
//! Checkpoints are written at the first update boundary at or after each
//! multiple of `run.checkpoint_every_steps` and named by the step actually
//! reached (the defaults, 2 actors × 10 envs × 500 steps = 10 000 steps per
//! update, land exactly on the multiples). Ctrl-C (or SIGTERM) finishes the
//! update in progress, writes a final checkpoint and exits 0; a second
//! Ctrl-C exits at once.

use std::fs;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::thread;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use eeac_actor::{RolloutWorker, SnapshotBoard};
use eeac_common::Config;
use eeac_common::agent::{Agent, PolicyController};
use eeac_common::eval;
use eeac_common::metrics::Summary;
use eeac_common::pid::PidController;
use eeac_common::rollout::{PolicySnapshot, TrajectoryChunk};
use eeac_common::train::SyncMode;
use eeac_common::validate::Validate;
use eeac_learner::driver::{self, Inbound, LoopSummary, RecvError, Transport};
use eeac_learner::{Learner, store};
use indicatif::{ProgressBar, ProgressStyle};

use crate::cli::{RunArgs, TrainArgs, Transport as TransportArg};

/// Resolves flags and files into the run's configuration and directory.
pub fn prepare(args: &RunArgs) -> Result<(Config, PathBuf, Option<Learner>)> {
    if args.resume
        && (args.seed.is_some() || args.actors.is_some() || args.envs.is_some() || args.config.config.is_some())
    {
        bail!(
            "--resume keeps the run's own configuration: only --steps may change (drop --seed/--actors/--envs/--config)"
        );
    }
    let mut config = match &args.config.config {
        Some(path) => crate::eval::load_config(&args.config).with_context(|| format!("loading {}", path.display()))?,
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
    let learner = if args.resume {
        let (path, checkpoint) = store::latest_valid(&ckpt_dir)?
            .with_context(|| format!("--resume: no valid checkpoint in {}", ckpt_dir.display()))?;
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
            bail!(
                "{} already holds checkpoints: pass --resume to continue that run, or choose another --out",
                out.display()
            );
        }
        None
    };
    Ok((config, out, learner))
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

/// Runs `eeac train`.
pub fn run(args: TrainArgs) -> Result<()> {
    match args.transport {
        TransportArg::Shm => return crate::service::launch(args.run, true),
        TransportArg::Grpc => return crate::service::launch(args.run, false),
        TransportArg::Inproc => {}
    }
    let args = args.run;
    let (config, out, resumed) = prepare(&args)?;
    fs::create_dir_all(out.join("checkpoints")).with_context(|| format!("cannot create {}", out.display()))?;
    store::write_bytes_atomic(&out.join("config.toml"), config.to_toml_string().as_bytes())?;
    let run_id = out.file_name().map_or_else(|| "run".to_owned(), |n| n.to_string_lossy().into_owned());

    let stop = stop_on_interrupt("finishing this update and writing a final checkpoint")?;

    let mut learner = resumed.unwrap_or_else(|| Learner::new(&config));
    let outcome = train_inproc(&config, &mut learner, &out, &run_id, &stop, args.quiet);
    // Whatever happened, keep the learner's state.
    let final_path = store::write_atomic(&out.join("checkpoints"), &learner.checkpoint(&run_id))?;
    let summary = outcome?;
    eprintln!(
        "trained {} steps in {:.1} s ({:.0} steps/s), policy version {}; final checkpoint {}",
        summary.steps,
        summary.seconds,
        summary.steps as f64 / summary.seconds.max(1e-9),
        learner.version(),
        final_path.display()
    );
    report_final(&config, learner.agent())?;
    Ok(())
}

/// Trains `config` for its `run.total_steps` in a scratch directory and
/// returns the end-to-end environment steps per second (for `eeac bench`).
pub fn measure_inproc(config: &Config, scratch: &Path) -> Result<f64> {
    let mut learner = Learner::new(config);
    let stop = AtomicBool::new(false);
    let summary = train_inproc(config, &mut learner, scratch, "bench", &stop, true)?;
    Ok(summary.steps as f64 / summary.seconds)
}

/// Actor threads over channels: the `inproc` transport.
struct Inproc {
    /// Chunks (or an actor's failure) from the actor threads.
    rx: mpsc::Receiver<(u32, Result<TrajectoryChunk, String>)>,
    /// Where snapshots are published.
    board: Arc<SnapshotBoard>,
    /// Actor count.
    actors: u32,
}

impl Transport for Inproc {
    fn recv(&mut self, timeout: Duration) -> Result<Inbound, RecvError> {
        match self.rx.recv_timeout(timeout) {
            Ok((_, Ok(chunk))) => Ok(Inbound::Chunk(Box::new(chunk))),
            Ok((actor, Err(error))) => Ok(Inbound::Failed { actor, error }),
            Err(mpsc::RecvTimeoutError::Timeout) => Err(RecvError::Timeout),
            Err(mpsc::RecvTimeoutError::Disconnected) => Err(RecvError::Closed),
        }
    }

    fn publish(&mut self, snapshot: PolicySnapshot) {
        self.board.publish(snapshot);
    }

    fn participants(&self) -> Vec<u32> {
        (0..self.actors).collect()
    }

    fn left_out(&mut self, _actors: &[u32]) {}
}

fn train_inproc(
    config: &Config,
    learner: &mut Learner,
    out: &Path,
    run_id: &str,
    stop: &AtomicBool,
    quiet: bool,
) -> Result<LoopSummary> {
    let run = &config.run;
    let board = Arc::new(SnapshotBoard::with(learner.snapshot()));
    let (chunk_tx, chunk_rx) = mpsc::sync_channel::<(u32, Result<TrajectoryChunk, String>)>(run.actors * 2);
    let sync = run.mode == SyncMode::Sync;
    let mut actors = Vec::new();
    for id in 0..run.actors as u32 {
        let (board, tx, config) = (board.clone(), chunk_tx.clone(), config.clone());
        let first = learner.snapshot();
        let generation = learner.version();
        let handle = thread::Builder::new()
            .name(format!("actor-{id}"))
            .spawn(move || {
                let mut worker = match RolloutWorker::new(&config, id, config.run.envs_per_actor, generation, &first) {
                    Ok(w) => w,
                    Err(e) => {
                        let _ = tx.send((id, Err(e.to_string())));
                        return;
                    }
                };
                let mut seen = None;
                let never = AtomicBool::new(false);
                while let Some(snapshot) = board.next(seen, sync, &never) {
                    seen = Some(snapshot.version);
                    let chunk = worker.set_policy(&snapshot).and_then(|()| worker.collect()).map_err(|e| e.to_string());
                    let failed = chunk.is_err();
                    if tx.send((id, chunk)).is_err() || failed {
                        return;
                    }
                }
            })
            .context("cannot start an actor thread")?;
        actors.push(handle);
    }
    drop(chunk_tx);

    let bar = progress_bar(run.total_steps, learner.global_step(), quiet);
    let mut last_line = Instant::now();
    let mut transport = Inproc { rx: chunk_rx, board: board.clone(), actors: run.actors as u32 };
    let total = run.total_steps;
    let result = driver::run(config, learner, &mut transport, out, run_id, stop, &mut |r| {
        bar.set_position(r.stats.global_step);
        let ret = r.episodic_return.map_or_else(|| "-".to_owned(), |v| format!("{v:.2}"));
        let err = r.rate_error_rad_s.map_or_else(|| "-".to_owned(), |v| format!("{v:.3}"));
        bar.set_message(format!("return {ret}  rate error {err} rad/s"));
        if bar.is_hidden() && !quiet && last_line.elapsed() > Duration::from_secs(10) {
            eprintln!(
                "step {:>10} / {total}  {:>7.0} steps/s  return {ret}  rate error {err} rad/s",
                r.stats.global_step, r.steps_per_s
            );
            last_line = Instant::now();
        }
    });
    bar.finish_and_clear();
    board.close();
    drop(transport);
    for a in actors {
        let _ = a.join();
    }
    Ok(result?)
}

pub fn progress_bar(total: u64, at: u64, quiet: bool) -> ProgressBar {
    if quiet || !std::io::stderr().is_terminal() {
        return ProgressBar::hidden();
    }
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
}

/// Evaluates the final policy beside the PID on the same episodes.
pub fn report_final(config: &Config, agent: &Agent) -> Result<()> {
    let episodes = 20;
    let seed = 12345;
    let mut policy = PolicyController::new(agent);
    let trained = Summary::of(&eval::evaluate(config, &mut policy, episodes, seed, None)?);
    let mut pid = PidController::new(config.pid.clone(), config.sim.dt_s);
    let baseline = Summary::of(&eval::evaluate(config, &mut pid, episodes, seed, None)?);
    eprintln!(
        "final policy on {episodes} ep-suite episodes (actuator noise {}): MAE {:.3} rad/s, motor change {:.2} RPM/step; \
         PID on the same episodes: MAE {:.3} rad/s, motor change {:.2} RPM/step",
        if config.actuator_noise.enabled { "on" } else { "off" },
        trained.mae_rad_s,
        trained.mean_motor_delta_rpm,
        baseline.mae_rad_s,
        baseline.mean_motor_delta_rpm
    );
    Ok(())
}
