//! Running a sweep: its layout on disk written, each point × seed trained
//! in a child `eeac train` and evaluated in this process by a pool of
//! workers, their rows appended to `results.csv` as they finish, and the
//! summary built at the end (see [`super`]).

use std::collections::{BTreeMap, VecDeque};
use std::fmt::Write as _;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Mutex, mpsc};
use std::thread;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use eeac_common::Config;
use eeac_common::agent::{Agent, PolicyController};
use eeac_common::eval::{self, Controller};
use eeac_common::metrics::Summary;
use eeac_common::pid::PidController;
use eeac_common::task::{Suite, TaskConfig};
use eeac_learner::store;

use super::grid::{Grid, Point, check_same_grid, keys_toml};
use super::progress::{Progress, duration, steps};
use super::results::{
    CONTROLLERS, METRICS, ResultRow, ResultsFile, csv_field, is_complete, metric_index, read_results, write_atomic,
};
use super::summary::build_outputs;
use super::{BEST_OF_LAST, EVAL_SEED, Select, Task, VALIDATION_SEED};
use crate::columns;

/// Lines of a failed run's `train.log` shown with the failure.
const LOG_TAIL_LINES: usize = 15;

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
/// How a sweep runs: the flags of `eeac sweep` beside the grid, the seed
/// count and the output directory.
#[derive(Clone, Debug)]
pub struct Options {
    /// Runs trained or evaluated at once (`None`: the number of CPUs).
    pub jobs: Option<usize>,
    /// Episodes per evaluation (and per validation of `--select best`).
    pub episodes: u32,
    /// Which checkpoint of a run to evaluate.
    pub select: Select,
    /// Run only this point.
    pub point: Option<usize>,
    /// Run only this seed.
    pub seed: Option<u64>,
    /// Print failures only.
    pub quiet: bool,
}

/// Runs (or resumes) the sweep of the grid file `grid_path` with `seeds`
/// seeds per point into `out`.
pub fn run(grid_path: &Path, seeds: u64, out: &Path, args: &Options) -> Result<()> {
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
                        .map(|r| (r.controller.as_str(), r.values[metric_index(columns::MAE)]))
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
                    values: METRICS.iter().map(|m| (m.column.get)(&summary)).collect(),
                });
            }
        }
    }
    Ok((rows, what))
}
