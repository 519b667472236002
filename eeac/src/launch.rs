//! `eeac train --transport shm|grpc`: the process launcher. One learner
//! process and `run.actors` actor processes of this same binary on this
//! host, whose data goes over shared memory or loopback gRPC, with an
//! optional `eeac follow` process evaluating each checkpoint beside the
//! run; one progress bar, and the final report. A crashed actor is
//! restarted by [`crate::supervise`].

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use eeac_actor::remote::Plane;
use eeac_learner::store;
use eeac_proto::v1;

use crate::client::{client, runtime};
use crate::options::RunArgs;
use crate::run::{Progress, prepare, report_final, stop_flag, write_failures_note};
use crate::supervise::{self, Supervisor};

/// Whether an `eeac follow` process evaluates the run's checkpoints beside
/// it (`eeac train --eval-follow`), and where it writes.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Evaluation {
    /// No evaluator.
    Off,
    /// An evaluator writing to `evals/<run directory name>`.
    InEvals,
    /// An evaluator writing to this directory (`--eval-out`).
    Into(PathBuf),
}

/// Removes the TLS environment variables from a child's environment.
fn plaintext_env(cmd: &mut Command) {
    for var in ["EEAC_TLS_CERT", "EEAC_TLS_KEY", "EEAC_TLS_CA"] {
        cmd.env_remove(var);
    }
}

/// The `eeac follow` process of `eeac train --eval-follow`, and its
/// standard error read line by line on a thread.
struct Evaluator {
    child: Child,
    /// Lines of its standard error, for the launcher to print above its bar.
    lines: std::sync::mpsc::Receiver<String>,
    reader: Option<std::thread::JoinHandle<()>>,
    /// `--quiet`: its lines are read and dropped.
    quiet: bool,
}

impl Evaluator {
    /// Prints the lines that have arrived.
    fn show(&self, progress: &Progress) {
        while let Ok(line) = self.lines.try_recv() {
            if !self.quiet {
                progress.println(&format!("eval: {line}"));
            }
        }
    }
}

/// Starts `eeac follow` for the learner at `url` into `out`.
fn start_evaluator(exe: &Path, url: &str, out: &Path, quiet: bool) -> Result<Evaluator> {
    let mut cmd = Command::new(exe);
    cmd.args(["follow", "--learner", url, "--out"]).arg(out);
    plaintext_env(&mut cmd);
    let mut child =
        cmd.stdout(Stdio::null()).stderr(Stdio::piped()).spawn().context("cannot start the evaluator process")?;
    let stderr = child.stderr.take().context("the evaluator has no stderr")?;
    let (tx, lines) = std::sync::mpsc::channel();
    let reader = std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines() {
            let Ok(line) = line else { break };
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    Ok(Evaluator { child, lines, reader: Some(reader), quiet })
}

/// Sends SIGINT to a child (std has no signal API; `kill` is everywhere).
/// The signal goes in `-s` and the pid after `--`, the one form every
/// kill(1) reads alike (procps-ng 4.0 misreads `-INT -<n>` forms).
fn interrupt(child: &Child) {
    let _ = Command::new("kill").args(["-s", "INT", "--", &child.id().to_string()]).status();
}

/// Trains the run `args` defines with one learner process and
/// `run.actors` actor processes of this binary on this host, whose data
/// goes over `plane`; one progress bar. With an [`Evaluation`] an `eeac
/// follow` process evaluates each checkpoint beside the run; its lines are
/// shown above the bar and the launcher waits for it to finish.
pub fn launch(args: RunArgs, plane: Plane, evaluation: Evaluation) -> Result<()> {
    launch_beside(args, plane, evaluation, |_| {})
}

/// [`launch`], calling `started` once with the learner's URL when its
/// actors (and evaluator) have been started: a benchmark puts its own load
/// beside the run there.
pub fn launch_beside(args: RunArgs, plane: Plane, evaluation: Evaluation, started: impl FnOnce(&str)) -> Result<()> {
    let shm = matches!(plane, Plane::Shm);
    let (config, out, _) = prepare(&args)?;
    let exe = std::env::current_exe().context("cannot find the eeac binary")?;
    let mut learner_cmd = Command::new(&exe);
    // The processes meet over loopback plaintext: TLS settings exported for
    // other commands must not reach them.
    plaintext_env(&mut learner_cmd);
    learner_cmd.arg("learner").arg("--listen").arg("127.0.0.1:0").arg("--out").arg(&out).arg("--quiet");
    match &args.config.config {
        Some(path) => {
            learner_cmd.arg("--config").arg(path);
        }
        None => {
            learner_cmd.arg("--preset").arg(&args.preset);
        }
    }
    for (flag, value) in [
        ("--steps", args.steps.map(|v| v.to_string())),
        ("--seed", args.seed.map(|v| v.to_string())),
        ("--actors", args.actors.map(|v| v.to_string())),
        ("--envs", args.envs.map(|v| v.to_string())),
    ] {
        if let Some(v) = value {
            learner_cmd.arg(flag).arg(v);
        }
    }
    if args.resume {
        learner_cmd.arg("--resume");
    }
    if args.resume_if_any {
        learner_cmd.arg("--resume-if-any");
    }
    let mut learner = learner_cmd.stdout(Stdio::piped()).spawn().context("cannot start the learner process")?;
    let stdout = learner.stdout.take().context("the learner has no stdout")?;
    let mut line = String::new();
    BufReader::new(stdout).read_line(&mut line).context("cannot read the learner's address")?;
    let Some(addr) = line.trim().strip_prefix("listening on ") else {
        let status = learner.wait()?;
        bail!("the learner did not start ({status}); see its message above");
    };
    let url = format!("http://{addr}");
    let mut spawn_actor = |id: usize| {
        let mut actor_cmd = Command::new(&exe);
        plaintext_env(&mut actor_cmd);
        actor_cmd
            .args([
                "actor",
                "--learner",
                &url,
                "--transport",
                match plane {
                    Plane::Shm => "shm",
                    Plane::Grpc => "grpc",
                },
                "--id",
                &id.to_string(),
                "--quiet",
            ])
            .stdout(Stdio::null())
            .spawn()
    };
    let mut actors = Vec::new();
    for id in 0..config.run.actors {
        match spawn_actor(id) {
            Ok(c) => actors.push(c),
            Err(e) => {
                interrupt(&learner);
                for a in &mut actors {
                    let _ = a.kill();
                }
                let _ = learner.wait();
                bail!("cannot start actor process {id}: {e}");
            }
        }
    }
    let eval_out = match evaluation {
        Evaluation::Off => None,
        Evaluation::InEvals => {
            let name = out.file_name().map_or_else(|| "run".into(), |n| n.to_string_lossy().into_owned());
            Some(Path::new("evals").join(name))
        }
        Evaluation::Into(dir) => Some(dir),
    };
    let mut evaluator = match eval_out {
        Some(eval_out) => match start_evaluator(&exe, &url, &eval_out, args.quiet) {
            Ok(e) => Some(e),
            Err(e) => {
                interrupt(&learner);
                for a in &mut actors {
                    let _ = a.kill();
                }
                let _ = learner.wait();
                return Err(e);
            }
        },
        None => None,
    };
    started(&url);
    let stop = stop_flag("stopping the learner and the actors")?;
    let mut progress = Progress::new(config.run.total_steps, 0, args.quiet);
    let rt = runtime()?;
    let plaintext = eeac_proto::client::ClientTls::default();
    let mut status_client = rt.block_on(client(&url, None, &plaintext)).ok();
    let mut forwarded = false;
    let mut actors = Supervisor::new(actors);
    let learner_status = loop {
        if let Some(status) = learner.try_wait()? {
            break status;
        }
        if stop.load(Ordering::SeqCst) && !forwarded {
            actors.stop_restarting();
            interrupt(&learner);
            for a in actors.running() {
                interrupt(a);
            }
            if let Some(e) = &evaluator {
                interrupt(&e.child);
            }
            forwarded = true;
        }
        if let Some(e) = &evaluator {
            e.show(&progress);
        }
        if !forwarded {
            // A crashed actor is restarted with backoff, up to a cap
            // (`supervise`); each event is said once.
            for event in actors.poll(Instant::now(), &mut spawn_actor)? {
                progress.println(&supervise::describe(&event));
            }
        }
        if !forwarded && !actors.any_left() && actors.given_up() > 0 {
            // Nobody is left to train with (for example shm refused by the
            // learner): stop instead of waiting for actors forever.
            progress.finish();
            interrupt(&learner);
            let _ = learner.wait();
            let hint = if shm { "; --transport grpc avoids shared memory" } else { "" };
            bail!("every actor process failed (their messages are above){hint}");
        }
        if let Some(c) = status_client.as_mut()
            && let Ok(s) = rt.block_on(c.get_status(v1::StatusRequest {}))
        {
            let s = s.into_inner();
            let message = format!(
                "{}  {} actors  return {:.2}  rate error {:.3} rad/s{}",
                s.phase,
                s.actors.iter().filter(|a| a.connected).count(),
                s.recent_episode_return,
                s.recent_rate_error_rad_s,
                write_failures_note(s.write_failures_in_a_row, s.write_failures_total)
            );
            progress.update(s.env_steps, s.trained_steps_per_s, &message);
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    progress.finish();
    // The actors exit when the learner's parameter stream ends; give them a
    // moment, then make sure.
    let deadline = Instant::now() + Duration::from_secs(5);
    for a in actors.running() {
        while a.try_wait()?.is_none() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(50));
        }
        if a.try_wait()?.is_none() {
            let _ = a.kill();
            let _ = a.wait();
        }
    }
    if let Some(e) = evaluator.as_mut() {
        // It has every checkpoint (the learner waited for its downloads)
        // and finishes evaluating them.
        let status = loop {
            e.show(&progress);
            if let Some(s) = e.child.try_wait()? {
                break s;
            }
            // Interrupted, or the learner failed (it would wait for the
            // learner's return forever): stop it.
            if (stop.load(Ordering::SeqCst) || !learner_status.success()) && !forwarded {
                interrupt(&e.child);
                forwarded = true;
            }
            std::thread::sleep(Duration::from_millis(100));
        };
        if let Some(reader) = e.reader.take() {
            let _ = reader.join();
        }
        e.show(&progress);
        if !status.success() && !forwarded {
            progress.println(&format!("the evaluator exited with {status}"));
        }
    }
    if !learner_status.success() {
        bail!("the learner exited with {learner_status}");
    }
    if args.quiet {
        return Ok(());
    }
    if let Some((_, checkpoint)) = store::latest_valid(&out.join("checkpoints"))? {
        let (agent, cfg) = eeac_common::agent::Agent::from_checkpoint(&checkpoint)?;
        let over = if shm { "shared memory" } else { "gRPC" };
        eprintln!("trained to step {} over {over} with {} actor processes", checkpoint.meta.step, config.run.actors);
        report_final(&cfg, &agent)?;
    }
    Ok(())
}
