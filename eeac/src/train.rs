//! `eeac train`: a whole training run on one box. This module only
//! dispatches: with `--transport shm` (the default) or `grpc` to the process
//! launcher ([`crate::service::launch`]), with `inproc` to the in-process
//! loop here: actor threads step their environments and send chunks over
//! channels; this thread runs the learner, writes `progress.csv` and the
//! checkpoints, and shows progress. The plumbing both share (the run
//! directory, progress, Ctrl-C, the final report) is in [`crate::run`]. All three train bit-identically in sync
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

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::sync::mpsc;
use std::thread;
use std::time::Duration;

use anyhow::{Context, Result};
use eeac_actor::{RolloutWorker, SnapshotBoard};
use eeac_common::Config;
use eeac_common::rollout::{PolicySnapshot, TrajectoryChunk};
use eeac_common::train::SyncMode;
use eeac_learner::driver::{self, Inbound, LoopSummary, RecvError, Transport};
use eeac_learner::{Learner, store};

use crate::cli::{TrainArgs, Transport as TransportArg};
use crate::run::{self, Progress};

/// Runs `eeac train`.
pub fn run(args: TrainArgs) -> Result<()> {
    let follow = args.eval_follow.then_some(args.eval_out);
    match args.transport {
        TransportArg::Shm => return crate::service::launch(args.run, true, follow),
        TransportArg::Grpc => return crate::service::launch(args.run, false, follow),
        TransportArg::Inproc if follow.is_some() => {
            anyhow::bail!("--eval-follow needs a learner to follow: use --transport shm or grpc, not inproc")
        }
        TransportArg::Inproc => {}
    }
    let args = args.run;
    let (config, out, resumed) = run::prepare(&args)?;
    let run_id = run::create_run_dir(&config, &out)?;

    let stop = run::stop_on_interrupt("finishing this update and writing a final checkpoint")?;

    let mut learner = resumed.unwrap_or_else(|| Learner::new(&config));
    let outcome = train_inproc(&config, &mut learner, &out, &run_id, &stop, args.quiet);
    // Whatever happened, keep the learner's state; but the loop's error
    // comes first, since it says why the run stopped.
    let written = store::write_atomic(&out.join("checkpoints"), &learner.checkpoint(&run_id));
    if let (Err(_), Err(e)) = (&outcome, &written) {
        eprintln!("warning: no final checkpoint: {e}");
    }
    let summary = outcome?;
    let final_path = written?;
    eprintln!(
        "trained {} steps in {:.1} s ({:.0} steps/s), policy version {}; final checkpoint {}",
        summary.steps,
        summary.seconds,
        summary.steps as f64 / summary.seconds.max(1e-9),
        learner.version(),
        final_path.display()
    );
    run::report_final(&config, learner.agent())?;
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

    let mut progress = Progress::new(run.total_steps, learner.global_step(), quiet);
    let mut transport = Inproc { rx: chunk_rx, board: board.clone(), actors: run.actors as u32 };
    let result = driver::run(config, learner, &mut transport, out, run_id, stop, &mut |r| {
        let ret = r.episodic_return.map_or_else(|| "-".to_owned(), |v| format!("{v:.2}"));
        let err = r.rate_error_rad_s.map_or_else(|| "-".to_owned(), |v| format!("{v:.3}"));
        let writes = run::write_failures_note(r.writes.in_a_row, r.writes.total);
        progress.update(r.stats.global_step, r.steps_per_s, &format!("return {ret}  rate error {err} rad/s{writes}"));
    });
    progress.finish();
    board.close();
    drop(transport);
    for a in actors {
        let _ = a.join();
    }
    Ok(result?)
}
