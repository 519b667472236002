//! `eeac train --transport inproc`: training in one process. Actor threads
//! step their environments and send chunks over channels; this thread runs
//! the learner through [`driver::run`], which writes `progress.csv` and the
//! checkpoints, and shows progress. The plumbing it shares with the
//! launcher (the run directory, progress, Ctrl-C, the final report) is in
//! [`crate::run`].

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

use crate::options::RunArgs;
use crate::run::{self, Progress};

/// Trains the run `args` defines in this process (`eeac train --transport
/// inproc`), writes its final checkpoint and reports it against the PID.
pub fn train(args: &RunArgs) -> Result<()> {
    let (config, out, resumed) = run::prepare(args)?;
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
pub fn measure(config: &Config, scratch: &Path) -> Result<f64> {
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
