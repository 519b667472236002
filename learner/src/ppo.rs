//! The PPO update (docs/reference/ppo.md §3), read top to bottom like CleanRL's
//! `ppo_continuous_action.py`: values and GAE per chunk, then
//! `update_epochs` passes of shuffled minibatches with the clipped
//! surrogate, value loss, global gradient-norm clip and Adam with a linearly
//! annealed step size.
//!
//! A recurrent policy (`ppo.recurrent = "gru"`) is trained with truncated
//! backpropagation through time: each environment's rollout is cut into
//! segments of `ppo.bptt_steps` steps, each replayed from the state the
//! actor's policy had at its start (carried in the chunk), and a
//! minibatch is `minibatch_size / bptt_steps` whole segments drawn by the
//! same shuffle, laid out time-major for the loss. The value net stays
//! feed-forward and sees the same samples. A feed-forward policy's update
//! is untouched by any of this.
//!
//! Determinism: chunks are taken in the order given (the caller sorts them
//! by actor id), minibatch order comes from
//! `seed::derive(run_seed, &[SHUFFLE_STREAM, update])`, and every reduction
//! runs in a fixed order, so the same chunks give the same parameters bit
//! for bit, on one thread or on two (`split`: the value net on the second,
//! the default on a machine with two cores; see [`set_default_threads`]).
//!
//! This file holds the learner and the update as a whole; its parts, in
//! the order an update runs them: `batch` (values, GAE, the flat batch,
//! its segments and minibatches), `epochs` (the shuffled passes), `step`
//! (one minibatch) and `split` (the epochs on two threads).

use eeac_common::Config;
use eeac_common::agent::Agent;
use eeac_common::checkpoint::{Checkpoint, CheckpointMeta};
use eeac_common::env::ACT_DIM;
use std::sync::atomic::{AtomicUsize, Ordering};

use eeac_common::nn::{CapsLoss, PpoCoefs, PpoLoss, Value};
use eeac_common::rollout::{PolicySnapshot, TrajectoryChunk};
use eeac_common::seed;
use eeac_common::train::{AdvNormScope, Recurrent};

use crate::error::{LearnerError, Result};

mod batch;
mod epochs;
mod split;
mod step;

use batch::Batch;

#[cfg(test)]
mod caps_tests;

/// Stream index of the minibatch shuffles.
pub const SHUFFLE_STREAM: u64 = 0x5BF1;

/// Stream index of the CAPS spatial term's perturbations.
pub const CAPS_STREAM: u64 = 0xCA95;

/// What one update did, named as CleanRL logs it.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct UpdateStats {
    /// Policy version after the update.
    pub policy_version: u64,
    /// Environment steps trained on so far.
    pub global_step: u64,
    /// Samples in the update's batch.
    pub batch_size: usize,
    /// `charts/learning_rate`.
    pub learning_rate: f64,
    /// `losses/value_loss`, mean over minibatches.
    pub value_loss: f64,
    /// `losses/policy_loss`, mean over minibatches.
    pub policy_loss: f64,
    /// `losses/entropy`.
    pub entropy: f64,
    /// `losses/old_approx_kl`, mean over minibatches.
    pub old_approx_kl: f64,
    /// `losses/approx_kl`, mean over minibatches.
    pub approx_kl: f64,
    /// `losses/clipfrac`, mean over minibatches.
    pub clipfrac: f64,
    /// `losses/explained_variance` of the rollout values.
    pub explained_variance: f64,
    /// Mean global gradient norm before clipping.
    pub grad_norm: f64,
    /// Epochs actually run (fewer when `target_kl` stopped early).
    pub epochs: usize,
    /// Mean policy standard deviation after the update.
    pub mean_std: f64,
    /// `losses/caps_temporal`: the CAPS temporal term `L_T`, mean over
    /// minibatches (0 when off).
    pub caps_temporal: f64,
    /// `losses/caps_spatial`: the CAPS spatial term `L_S`, mean over
    /// minibatches (0 when off).
    pub caps_spatial: f64,
}

/// Why a valid chunk does not fit the run at the current policy version.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Misfit {
    /// Not the run's `ppo.num_steps`.
    Steps {
        /// Steps per environment in the chunk.
        got: usize,
        /// The run's.
        want: usize,
    },
    /// Observations of another width than the run's (`[obs]` section).
    ObsDim {
        /// Values per observation in the chunk.
        got: usize,
        /// The run's.
        want: usize,
    },
    /// A recurrent policy's state of another width than the run's policy
    /// keeps (0 for a feed-forward policy).
    StateWidth {
        /// State values per environment in the chunk.
        got: usize,
        /// The run's.
        want: usize,
    },
    /// Another number of training segments per environment than the
    /// run's `num_steps / bptt_steps`.
    Segments {
        /// Segments whose initial states the chunk carries.
        got: usize,
        /// The run's.
        want: usize,
    },
    /// Made by a policy version the learner has not published yet.
    FutureVersion {
        /// The chunk's version.
        got: u64,
        /// The learner's.
        current: u64,
    },
}

impl std::fmt::Display for Misfit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Misfit::Steps { got, want } => write!(f, "{got} steps per env, the run uses {want}"),
            Misfit::ObsDim { got, want } => write!(f, "observations of {got} values, the run's have {want}"),
            Misfit::StateWidth { got, want } => {
                write!(f, "a policy state of {got} values per environment, the run's policy keeps {want}")
            }
            Misfit::Segments { got, want } => {
                write!(f, "initial states of {got} segments per environment, the run's rollouts have {want}")
            }
            Misfit::FutureVersion { got, current } => {
                write!(f, "policy version {got} is from the future (current {current})")
            }
        }
    }
}

/// Whether a (validated) chunk fits the run of `config` whose current
/// policy version is `version`: the one rule the learner and the gRPC edge
/// both apply.
pub fn misfit(chunk: &TrajectoryChunk, config: &Config, version: u64) -> Option<Misfit> {
    let (num_steps, obs_dim) = (config.ppo.num_steps, config.obs.dim());
    let (state_dim, segments) = match config.ppo.recurrent {
        Recurrent::None => (0, 0),
        Recurrent::Gru => (config.ppo.gru_hidden, num_steps / config.ppo.bptt_steps),
    };
    if chunk.num_steps != num_steps {
        Some(Misfit::Steps { got: chunk.num_steps, want: num_steps })
    } else if chunk.obs_dim != obs_dim {
        Some(Misfit::ObsDim { got: chunk.obs_dim, want: obs_dim })
    } else if chunk.state_dim != state_dim {
        Some(Misfit::StateWidth { got: chunk.state_dim, want: state_dim })
    } else if chunk.segments() != segments {
        Some(Misfit::Segments { got: chunk.segments(), want: segments })
    } else if chunk.policy_version > version {
        Some(Misfit::FutureVersion { got: chunk.policy_version, current: version })
    } else {
        None
    }
}

/// The learner's state: the agent and its counters.
#[derive(Debug)]
pub struct Learner {
    /// The run's configuration.
    config: Config,
    /// Networks, normaliser and optimisers.
    agent: Agent,
    /// Loss scratch space.
    loss: PpoLoss<f32>,
    /// CAPS regulariser scratch space.
    caps_loss: CapsLoss<f32>,
    /// Policy gradient buffer.
    grad_pi: Vec<f32>,
    /// Value gradient buffer.
    grad_v: Vec<f32>,
    /// Current policy version (number of updates + the version at start).
    version: u64,
    /// Environment steps trained on.
    global_step: u64,
    /// Updates done.
    updates: u64,
    /// Batch buffers (`b_obs`, ...), reused between updates.
    batch: Batch,
    /// Threads of the update: 1, or 2 with the value net on the second.
    threads: usize,
    /// Updates to run on one thread before two are tried again (after an
    /// update that had to fall back to one, see `split`).
    split_backoff: u32,
    /// Fallbacks in a row.
    split_failures: u32,
    /// Updates that ran on two threads from start to end.
    split_updates: u64,
    /// Slept waits after which an update falls back to one thread
    /// ([`split::MAX_SLEEPS`]; tests change it).
    split_max_sleeps: u32,
    /// Tests: fall back to one thread at this minibatch of every update.
    split_fallback_at: Option<usize>,
    /// A copy of the value net for the second thread's half of the
    /// rollout values (parameters refreshed at each update; its own
    /// activation buffers).
    value_twin: Option<Value<f32>>,
}

/// The process-wide default of [`Learner::threads`]; 0 until set or first
/// read.
static DEFAULT_THREADS: AtomicUsize = AtomicUsize::new(0);

/// Sets the number of threads new learners update with: 1, or 2, with the
/// value net on a second thread (`split`). The result is the same bit for
/// bit either way.
///
/// Unless set, it is 2 on a machine with two or more cores and 1 on one
/// core. Two pay when the second core is free during the update, as it is
/// in a sync run, whose actors wait for the new policy meanwhile: 1.4×
/// end to end on the 2-core machine of docs/performance.md, "How far one learner
/// goes". When the second core is busy, two threads would cost a wake-up
/// per minibatch (two runs side by side on 2 cores, each on two threads,
/// trained 12× slower), so an update that finds its partner thread off its
/// core finishes on one thread, and the learner stays on one for a while.
/// `eeac sweep` runs its trainings on one thread each when it runs several
/// at once. `EEAC_LEARNER_THREADS=1|2` sets it for a process.
pub fn set_default_threads(threads: usize) {
    DEFAULT_THREADS.store(threads.clamp(1, 2), Ordering::Relaxed);
}

/// The number of threads new learners update with (see
/// [`set_default_threads`]).
pub fn default_threads() -> usize {
    match DEFAULT_THREADS.load(Ordering::Relaxed) {
        0 => {
            let cores = std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get);
            let threads = cores.clamp(1, 2);
            // A concurrent `set_default_threads` wins.
            let _ = DEFAULT_THREADS.compare_exchange(0, threads, Ordering::Relaxed, Ordering::Relaxed);
            DEFAULT_THREADS.load(Ordering::Relaxed)
        }
        n => n,
    }
}

impl Learner {
    /// A fresh learner for `config`.
    pub fn new(config: &Config) -> Learner {
        Learner::with_agent(config, Agent::new(config), 0, 0, 0)
    }

    /// A learner resumed from a checkpoint (its configuration is the
    /// checkpoint's).
    pub fn from_checkpoint(checkpoint: &Checkpoint) -> Result<Learner> {
        let (agent, config) = Agent::from_checkpoint(checkpoint)?;
        let m = &checkpoint.meta;
        Ok(Learner::with_agent(&config, agent, m.policy_version, m.step, m.updates))
    }

    fn with_agent(config: &Config, agent: Agent, version: u64, global_step: u64, updates: u64) -> Learner {
        Learner {
            config: config.clone(),
            grad_pi: vec![0.0; agent.policy.params().len()],
            grad_v: vec![0.0; agent.value.params().len()],
            agent,
            loss: PpoLoss::new(),
            caps_loss: CapsLoss::new(),
            version,
            global_step,
            updates,
            batch: Batch::default(),
            threads: default_threads(),
            split_backoff: 0,
            split_failures: 0,
            split_updates: 0,
            split_max_sleeps: split::MAX_SLEEPS,
            split_fallback_at: None,
            value_twin: None,
        }
    }

    /// Threads of the update (see [`set_default_threads`]).
    pub fn threads(&self) -> usize {
        self.threads
    }

    /// Updates with `threads` threads from now on (1 or 2; more count as 2).
    pub fn set_threads(&mut self, threads: usize) {
        self.threads = threads.clamp(1, 2);
    }

    /// Updates so far that ran on two threads from start to end (the rest
    /// ran on one, or fell back to one part-way, see [`set_default_threads`]).
    pub fn split_updates(&self) -> u64 {
        self.split_updates
    }

    /// Tests: whether an update on two threads may fall back to one
    /// (timing decides, so a test that counts two-thread updates turns it
    /// off), and a minibatch at which every update falls back.
    #[cfg(test)]
    fn set_split_fallback(&mut self, on_sleeps: bool, at: Option<usize>) {
        self.split_max_sleeps = if on_sleeps { split::MAX_SLEEPS } else { u32::MAX };
        self.split_fallback_at = at;
    }

    /// The configuration of the run.
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// The agent.
    pub fn agent(&self) -> &Agent {
        &self.agent
    }

    /// Current policy version.
    pub fn version(&self) -> u64 {
        self.version
    }

    /// Environment steps trained on.
    pub fn global_step(&self) -> u64 {
        self.global_step
    }

    /// Updates done.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// What actors need to act with the current version.
    pub fn snapshot(&self) -> PolicySnapshot {
        self.agent.snapshot(self.version)
    }

    /// A checkpoint of the current state.
    pub fn checkpoint(&self, run_id: &str) -> Checkpoint {
        self.agent.to_checkpoint(CheckpointMeta {
            step: self.global_step,
            policy_version: self.version,
            updates: self.updates,
            run_id: run_id.to_owned(),
            config_toml: self.config.to_toml_string(),
        })
    }

    /// Checks that a chunk can be trained on now.
    pub fn check_chunk(&self, chunk: &TrajectoryChunk) -> Result<()> {
        chunk.validate()?;
        match misfit(chunk, &self.config, self.version) {
            Some(m) => Err(LearnerError::BadChunk { actor: chunk.actor_id, reason: m.to_string() }),
            None => Ok(()),
        }
    }

    /// One PPO update on `chunks` (in actor-id order), then the normaliser
    /// absorbs their observation statistics and the version advances.
    pub fn update(&mut self, chunks: &[TrajectoryChunk]) -> Result<UpdateStats> {
        for c in chunks {
            self.check_chunk(c)?;
        }
        let ppo = self.config.ppo.clone();
        let batch_size: usize = chunks.iter().map(TrajectoryChunk::steps).sum();
        self.assemble(chunks, ppo.gamma as f32, ppo.gae_lambda as f32, ppo.reward_scale as f32);

        // Annealing as CleanRL (frac = 1 − (iteration − 1) / num_iterations),
        // measured in environment steps so that a smaller batch (an actor
        // left out of a sync update) does not raise the step size.
        let frac = if ppo.anneal_lr { 1.0 - self.global_step as f64 / self.config.run.total_steps as f64 } else { 1.0 };
        let lr = ppo.learning_rate * frac.max(0.0);
        let coefs = PpoCoefs {
            clip_coef: ppo.clip_coef,
            vf_coef: ppo.vf_coef,
            ent_coef: ppo.ent_coef,
            // Whole-batch normalisation happens here, once; the loss then
            // takes the advantages as they are.
            norm_adv: ppo.norm_adv && ppo.adv_norm_scope == AdvNormScope::Minibatch,
            clip_vloss: ppo.clip_vloss,
        };
        if ppo.norm_adv && ppo.adv_norm_scope == AdvNormScope::Batch {
            normalize_advantages(&mut self.batch.b_advantages);
        }
        let mut rng = seed::rng(self.config.run.seed, &[SHUFFLE_STREAM, self.updates]);
        // A recurrent policy's minibatches are drawn as whole segments.
        let draws = self.batch.segments.as_ref().map_or(batch_size, |s| s.first.len());
        let mut b_inds: Vec<usize> = (0..draws).collect();
        let mut stats = UpdateStats { batch_size, learning_rate: lr, ..UpdateStats::default() };
        let mut minibatches = 0usize;
        // A failed update must leave nothing behind: keep what it changes.
        let backup = (
            self.agent.policy.params().to_vec(),
            self.agent.value.params().to_vec(),
            self.agent.adam_policy.clone(),
            self.agent.adam_value.clone(),
        );
        let outcome = self.epochs(&ppo, &coefs, lr, &mut rng, &mut b_inds, &mut stats, &mut minibatches);
        if let Err(e) = outcome {
            let (policy, value, adam_policy, adam_value) = backup;
            self.agent.policy.params_mut().copy_from_slice(&policy);
            self.agent.value.params_mut().copy_from_slice(&value);
            self.agent.adam_policy = adam_policy;
            self.agent.adam_value = adam_value;
            return Err(e);
        }
        let k = minibatches.max(1) as f64;
        for v in [
            &mut stats.value_loss,
            &mut stats.policy_loss,
            &mut stats.entropy,
            &mut stats.old_approx_kl,
            &mut stats.approx_kl,
            &mut stats.clipfrac,
            &mut stats.grad_norm,
            &mut stats.caps_temporal,
            &mut stats.caps_spatial,
        ] {
            *v /= k;
        }
        stats.explained_variance = explained_variance(&self.batch.b_values, &self.batch.b_returns);
        for c in chunks {
            self.agent.obs_norm.stats.merge(&c.obs_stats);
        }
        self.version += 1;
        self.updates += 1;
        self.global_step += batch_size as u64;
        // A scheduled exploration std (`ppo.log_std_final`) moves here, after
        // the update, so the next rollout explores with it and the next
        // update trains at the std its data was drawn with.
        if let Some(log_std) = ppo.scheduled_log_std(self.global_step, self.config.run.total_steps) {
            self.agent.policy.set_log_std(log_std as f32);
        }
        stats.policy_version = self.version;
        stats.global_step = self.global_step;
        stats.mean_std = self.agent.policy.log_std().iter().map(|s| f64::from(s.exp())).sum::<f64>() / ACT_DIM as f64;
        Ok(stats)
    }
}

/// `1 − Var(returns − values) / Var(returns)` (NaN when the returns are
/// constant), as CleanRL's `explained_var`.
pub fn explained_variance(values: &[f32], returns: &[f32]) -> f64 {
    let n = returns.len() as f64;
    let var = |xs: &[f64]| {
        let m = xs.iter().sum::<f64>() / n;
        xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n
    };
    let r: Vec<f64> = returns.iter().map(|x| f64::from(*x)).collect();
    let diff: Vec<f64> = returns.iter().zip(values).map(|(r, v)| f64::from(r - v)).collect();
    let var_r = var(&r);
    if var_r == 0.0 { f64::NAN } else { 1.0 - var(&diff) / var_r }
}

/// Normalises `adv` in place to mean 0 and unit sample std, as the loss
/// does per minibatch (std + 1e-8 in the denominator; a single sample
/// becomes 0). Sums run in `f64` over the whole batch.
fn normalize_advantages(adv: &mut [f32]) {
    let n = adv.len();
    if n == 0 {
        return;
    }
    let mean = adv.iter().map(|&a| f64::from(a)).sum::<f64>() / n as f64;
    let sq = adv.iter().map(|&a| (f64::from(a) - mean).powi(2)).sum::<f64>();
    let std = if n > 1 { (sq / (n - 1) as f64).sqrt() } else { 0.0 };
    let scale = 1.0 / (std + 1e-8);
    for a in adv {
        *a = ((f64::from(*a) - mean) * scale) as f32;
    }
}

#[cfg(test)]
mod tests;
