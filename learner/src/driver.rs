//! The training loop, independent of how chunks arrive: gather a rollout
//! batch, update, publish, log, checkpoint, repeat.
//!
//! A [`Transport`] supplies chunks and publishes snapshots: actor threads
//! over channels (`inproc`), or the gRPC service. The loop is the same for
//! both, so sync-mode runs are reproducible whatever carries the data.
//!
//! * **sync** (default): after publishing version v the loop waits for one
//!   chunk of version v from every actor the transport expects; chunks of
//!   other versions are dropped as stale. An actor whose chunk does not
//!   arrive within `run.straggler_deadline_s` is left out of that update
//!   (reported; it is not waited for again until it sends). Chunks are
//!   merged in actor-id order.
//! * **async**: the loop takes the first `expected` chunks to arrive, drops
//!   those more than `run.max_policy_lag` versions old, and reports the lag.
//!
//! Files in the run directory: `progress.csv` (appended, one row per update,
//! CleanRL names), `tb/` (TensorBoard event files with the same rows: every
//! column but `global_step` is a scalar of that name at step `global_step`,
//! holding the number the CSV shows; empty cells are left out) and
//! `checkpoints/` (atomic, at the first update boundary at or after each
//! multiple of `run.checkpoint_every_steps`). A write of any of them that
//! fails does not stop training until it has failed
//! `run.max_write_failures` times in a row ([`crate::run_files`]).

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use eeac_common::Config;
use eeac_common::rollout::{PolicySnapshot, TrajectoryChunk};
use eeac_common::train::SyncMode;

use crate::error::{LearnerError, Result};
use crate::run_files::RunFiles;
pub use crate::run_files::WriteFailures;
use crate::{Learner, UpdateStats};

/// Column names of `progress.csv`.
pub const PROGRESS_HEADER: &str = "global_step,policy_version,time_s,charts/SPS,charts/episodic_return,\
charts/episodic_length,charts/mean_abs_rate_error_rad_s,charts/learning_rate,charts/policy_std,\
losses/value_loss,losses/policy_loss,losses/entropy,losses/old_approx_kl,losses/approx_kl,losses/clipfrac,\
losses/explained_variance,losses/grad_norm,async/dropped_chunks,async/lag_mean";

/// What a transport hands the loop.
#[derive(Debug)]
pub enum Inbound {
    /// A chunk, already validated at the edge.
    Chunk(Box<TrajectoryChunk>),
    /// An actor failed and will send nothing more (fatal for `inproc`).
    Failed {
        /// The actor.
        actor: u32,
        /// What happened.
        error: String,
    },
}

/// Why [`Transport::recv`] returned nothing.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RecvError {
    /// Nothing arrived in time.
    Timeout,
    /// No chunk can arrive any more.
    Closed,
}

/// What carries chunks in and snapshots out.
pub trait Transport {
    /// The next inbound message, waiting at most `timeout`.
    fn recv(&mut self, timeout: Duration) -> std::result::Result<Inbound, RecvError>;
    /// Makes a new policy version available to every actor.
    fn publish(&mut self, snapshot: PolicySnapshot);
    /// Actors expected to deliver a chunk for this update.
    fn participants(&self) -> Vec<u32>;
    /// Tells the transport which participants missed the deadline of an
    /// update (sync mode), so it can stop waiting for them until they send
    /// again.
    fn left_out(&mut self, actors: &[u32]);
}

/// What one update looked like, for progress displays and status.
#[derive(Clone, Debug, Default)]
pub struct UpdateReport {
    /// The learner's statistics.
    pub stats: UpdateStats,
    /// Mean return of the episodes that ended in the update's chunks.
    pub episodic_return: Option<f64>,
    /// Their mean length.
    pub episodic_length: Option<f64>,
    /// Their mean measured |rate error|, rad/s.
    pub rate_error_rad_s: Option<f64>,
    /// Environment steps per second since the loop started.
    pub steps_per_s: f64,
    /// Chunks dropped while gathering (stale or stragglers' late chunks).
    pub dropped: usize,
    /// Actors left out of this sync update for missing the deadline.
    pub stragglers: Vec<u32>,
    /// Policy lag of the chunks used: min, mean, max.
    pub lag: (u64, f64, u64),
    /// Step of the checkpoint written after this update, if any.
    pub checkpoint_step: Option<u64>,
    /// Wall time of the PPO update itself (not the gathering), s.
    pub update_s: f64,
    /// Failed writes of the run's files so far.
    pub writes: WriteFailures,
}

/// The end of a loop.
#[derive(Clone, Copy, Debug)]
pub struct LoopSummary {
    /// Environment steps trained in this loop.
    pub steps: u64,
    /// Wall time, s.
    pub seconds: f64,
}

/// Runs updates until `run.total_steps` is reached or `stop` is set. The
/// caller writes the final checkpoint (so it is written whatever the loop
/// returns).
pub fn run(
    config: &Config,
    learner: &mut Learner,
    transport: &mut dyn Transport,
    out: &Path,
    run_id: &str,
    stop: &AtomicBool,
    observe: &mut dyn FnMut(&UpdateReport),
) -> Result<LoopSummary> {
    let run = &config.run;
    let mut files = RunFiles::open(out, PROGRESS_HEADER, run.max_write_failures)?;
    let sync = run.mode == SyncMode::Sync;
    let deadline = Duration::from_secs_f64(run.straggler_deadline_s);
    let start = Instant::now();
    let start_step = learner.global_step();
    let every = run.checkpoint_every_steps;
    let mut next_checkpoint = (learner.global_step() / every + 1) * every;
    tracing::info!(
        "updating on {} thread{} (network kernel path {})",
        learner.threads(),
        if learner.threads() == 1 { "" } else { "s" },
        eeac_common::nn::Kernel::active()
    );
    transport.publish(learner.snapshot());

    while learner.global_step() < run.total_steps && !stop.load(Ordering::SeqCst) {
        let version = learner.version();
        let mut chunks: Vec<TrajectoryChunk> = Vec::new();
        let mut dropped = 0usize;
        let mut waiting_since = Instant::now();
        loop {
            let expected = transport.participants().len().max(1);
            if chunks.len() >= expected || stop.load(Ordering::SeqCst) {
                break;
            }
            let left = deadline.saturating_sub(waiting_since.elapsed());
            match transport.recv(left.min(Duration::from_millis(200))) {
                Ok(Inbound::Chunk(c)) => {
                    let lag = version.saturating_sub(c.policy_version);
                    let duplicate = sync && chunks.iter().any(|k| k.actor_id == c.actor_id);
                    if (sync && c.policy_version != version)
                        || (!sync && lag > u64::from(run.max_policy_lag))
                        || duplicate
                    {
                        dropped += 1;
                        continue;
                    }
                    // `Learner::update` validates every chunk it is given.
                    chunks.push(*c);
                }
                Ok(Inbound::Failed { actor, error }) => {
                    return Err(LearnerError::BadChunk { actor, reason: format!("actor failed: {error}") });
                }
                Err(RecvError::Closed) => {
                    if chunks.is_empty() {
                        return Err(LearnerError::BadChunk {
                            actor: u32::MAX,
                            reason: "every actor has stopped".into(),
                        });
                    }
                    break;
                }
                Err(RecvError::Timeout) => {
                    if waiting_since.elapsed() >= deadline {
                        if chunks.is_empty() {
                            // Nobody delivered: keep waiting (actors may be
                            // starting or reconnecting).
                            waiting_since = Instant::now();
                            continue;
                        }
                        break;
                    }
                }
            }
        }
        if stop.load(Ordering::SeqCst) && chunks.is_empty() {
            break;
        }
        if chunks.is_empty() {
            continue;
        }
        chunks.sort_by_key(|c| c.actor_id);
        let stragglers: Vec<u32> =
            transport.participants().into_iter().filter(|a| !chunks.iter().any(|c| c.actor_id == *a)).collect();
        if sync && !stragglers.is_empty() {
            tracing::warn!("actors {stragglers:?} missed the straggler deadline: left out of update {version}");
            transport.left_out(&stragglers);
        }
        let lags: Vec<u64> = chunks.iter().map(|c| version.saturating_sub(c.policy_version)).collect();
        let update_start = Instant::now();
        let stats = learner.update(&chunks)?;
        let update_s = update_start.elapsed().as_secs_f64();
        transport.publish(learner.snapshot());

        let episodes: Vec<_> = chunks.iter().flat_map(|c| c.episodes.iter()).collect();
        let mean = |f: &dyn Fn(&eeac_common::rollout::EpisodeStat) -> f64| {
            (!episodes.is_empty()).then(|| episodes.iter().map(|e| f(e)).sum::<f64>() / episodes.len() as f64)
        };
        let elapsed = start.elapsed().as_secs_f64();
        let mut report = UpdateReport {
            stats,
            episodic_return: mean(&|e| e.episode_return),
            episodic_length: mean(&|e| f64::from(e.length)),
            rate_error_rad_s: mean(&|e| e.mean_abs_rate_error_rad_s),
            steps_per_s: (learner.global_step() - start_step) as f64 / elapsed.max(1e-9),
            dropped,
            stragglers,
            lag: (
                lags.iter().copied().min().unwrap_or(0),
                lags.iter().sum::<u64>() as f64 / lags.len().max(1) as f64,
                lags.iter().copied().max().unwrap_or(0),
            ),
            checkpoint_step: None,
            update_s,
            writes: WriteFailures::default(),
        };
        let row = progress_row(&report, elapsed);
        files.log(&row, learner.global_step(), &scalars_of_row(&row))?;
        if learner.global_step() >= next_checkpoint {
            // Written or not, the next one is due at the next multiple.
            if files.checkpoint(&learner.checkpoint(run_id))?.is_some() {
                report.checkpoint_step = Some(learner.global_step());
            }
            next_checkpoint = (learner.global_step() / every + 1) * every;
        }
        report.writes = files.failures();
        observe(&report);
    }
    Ok(LoopSummary { steps: learner.global_step() - start_step, seconds: start.elapsed().as_secs_f64() })
}

/// The TensorBoard scalars of a `progress.csv` row: each column but
/// `global_step` by its header name, parsed from the text the CSV holds (so
/// both show the same numbers); empty cells are left out.
fn scalars_of_row(row: &str) -> Vec<(&'static str, f64)> {
    PROGRESS_HEADER
        .split(',')
        .zip(row.split(','))
        .skip(1)
        .filter_map(|(name, cell)| cell.parse().ok().map(|v| (name, v)))
        .collect()
}

/// One `progress.csv` row, without the newline.
fn progress_row(r: &UpdateReport, elapsed: f64) -> String {
    let s = &r.stats;
    let opt = |v: Option<f64>| v.map_or_else(String::new, |v| v.to_string());
    format!(
        "{},{},{elapsed:.3},{:.1},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
        s.global_step,
        s.policy_version,
        r.steps_per_s,
        opt(r.episodic_return),
        opt(r.episodic_length),
        opt(r.rate_error_rad_s),
        s.learning_rate,
        s.mean_std,
        s.value_loss,
        s.policy_loss,
        s.entropy,
        s.old_approx_kl,
        s.approx_kl,
        s.clipfrac,
        s.explained_variance,
        s.grad_norm,
        r.dropped,
        r.lag.1
    )
}
