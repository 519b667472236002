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

use eeac_common::Config;
use eeac_common::agent::Agent;
use eeac_common::checkpoint::{Checkpoint, CheckpointMeta};
use eeac_common::env::ACT_DIM;
use std::sync::atomic::{AtomicUsize, Ordering};

use eeac_common::nn::{
    Adam, CapsBatch, CapsCoefs, CapsLoss, CapsStats, Minibatch, Policy, PpoCoefs, PpoLoss, PpoLossStats, Real,
    Sequences, Value, clip_grad_norm,
};
use eeac_common::rollout::{PolicySnapshot, TrajectoryChunk};
use eeac_common::seed;
use eeac_common::train::{AdvNormScope, Recurrent};
use rand::seq::SliceRandom;

use crate::error::{LearnerError, Result};
use crate::gae::{self, GaeInput};

mod split;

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

/// Rollout values are taken on two threads (with [`Learner::threads`] 2)
/// for chunks of at least twice this many samples.
const MIN_HALF_ROWS: usize = 128;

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

/// The flattened rollout batch.
#[derive(Debug, Default)]
struct Batch {
    b_obs: Vec<f32>,
    b_actions: Vec<f32>,
    b_logprobs: Vec<f32>,
    b_advantages: Vec<f32>,
    b_returns: Vec<f32>,
    b_values: Vec<f32>,
    /// A recurrent policy's training segments; `None` for a feed-forward
    /// policy.
    segments: Option<Segments>,
    /// The observation after each sample's step, for the CAPS temporal
    /// term (empty when it is off).
    b_next_obs: Vec<f32>,
    /// 1 where `b_next_obs` is a state of the same episode, 0 where the
    /// episode ended at the sample's step (empty when the term is off).
    b_next_valid: Vec<f32>,
    /// Gathered minibatch.
    mb: MinibatchBuffers,
}

/// The training segments of a recurrent policy's batch: `steps`
/// consecutive steps of one environment each, in chunk order, then
/// segment-major, then environment order (the chunks' `initial_states`
/// order).
#[derive(Debug, Default)]
struct Segments {
    /// Steps per segment (`ppo.bptt_steps`).
    steps: usize,
    /// Values of the state.
    state_dim: usize,
    /// The batch index of each segment's first sample.
    first: Vec<usize>,
    /// The distance in the batch between two steps of a segment (its
    /// chunk's environment count).
    stride: Vec<usize>,
    /// Each segment's initial state, `[segment][state_dim]`.
    h0: Vec<f32>,
    /// Per sample: the state is zeroed before this step (an episode ended
    /// at the step before, inside the segment).
    resets: Vec<bool>,
    /// Per sample: its segment.
    segment_of: Vec<u32>,
}

impl Segments {
    /// The samples of the segments `mb_segs`, time-major (`[t][s]`), as
    /// the loss takes a minibatch of sequences.
    fn samples(&self, mb_segs: &[usize], out: &mut Vec<usize>) {
        out.clear();
        for t in 0..self.steps {
            out.extend(mb_segs.iter().map(|&s| self.first[s] + t * self.stride[s]));
        }
    }
}

/// One gathered minibatch (`b_obs[mb_inds]`, ...), owned.
#[derive(Debug, Default)]
struct MinibatchBuffers {
    obs: Vec<f32>,
    actions: Vec<f32>,
    logprobs: Vec<f32>,
    advantages: Vec<f32>,
    returns: Vec<f32>,
    values: Vec<f32>,
    /// A recurrent policy's minibatch: the initial states of its
    /// sequences, `[s][state_dim]`, ...
    h0: Vec<f32>,
    /// ... and the resets of its samples.
    resets: Vec<bool>,
    /// Whether the minibatch is made of sequences.
    sequences: bool,
    /// CAPS: `b_next_obs[mb_inds]` (empty when the temporal term is off).
    next_obs: Vec<f32>,
    /// CAPS: `b_next_valid[mb_inds]`.
    next_valid: Vec<f32>,
    /// CAPS: the observations plus their perturbation (empty when the
    /// spatial term is off).
    noisy_obs: Vec<f32>,
}

impl MinibatchBuffers {
    /// Copies the samples `mb_inds` of `b` (observations `obs_dim` wide).
    fn gather(&mut self, b: &Batch, obs_dim: usize, mb_inds: &[usize]) {
        for v in [
            &mut self.obs,
            &mut self.actions,
            &mut self.logprobs,
            &mut self.advantages,
            &mut self.returns,
            &mut self.values,
        ] {
            v.clear();
        }
        let d = obs_dim;
        for &i in mb_inds {
            self.obs.extend_from_slice(&b.b_obs[i * d..(i + 1) * d]);
            self.actions.extend_from_slice(&b.b_actions[i * ACT_DIM..(i + 1) * ACT_DIM]);
            self.logprobs.push(b.b_logprobs[i]);
            self.advantages.push(b.b_advantages[i]);
            self.returns.push(b.b_returns[i]);
            self.values.push(b.b_values[i]);
        }
        self.sequences = b.segments.is_some();
        self.h0.clear();
        self.resets.clear();
        if let Some(seg) = &b.segments {
            // Time-major: the first row of samples are the segments' first steps.
            let seqs = mb_inds.len() / seg.steps;
            for &i in &mb_inds[..seqs] {
                let s = seg.segment_of[i] as usize;
                self.h0.extend_from_slice(&seg.h0[s * seg.state_dim..(s + 1) * seg.state_dim]);
            }
            self.resets.extend(mb_inds.iter().map(|&i| seg.resets[i]));
        }
    }

    /// The CAPS inputs of the samples `mb_inds`, after [`Self::gather`]:
    /// their next observations, and their observations perturbed by
    /// `N(0, caps.spatial_std²)` drawn from `caps.rng` in sample order.
    fn gather_caps(&mut self, b: &Batch, obs_dim: usize, mb_inds: &[usize], caps: &mut Caps<'_>) {
        for v in [&mut self.next_obs, &mut self.next_valid, &mut self.noisy_obs] {
            v.clear();
        }
        let d = obs_dim;
        if caps.coefs.temporal_weight > 0.0 {
            for &i in mb_inds {
                self.next_obs.extend_from_slice(&b.b_next_obs[i * d..(i + 1) * d]);
                self.next_valid.push(b.b_next_valid[i]);
            }
        }
        if caps.coefs.spatial_weight > 0.0 {
            let std = caps.spatial_std;
            self.noisy_obs.extend(self.obs.iter().map(|&x| x + std * f32::sample_standard_normal(&mut caps.rng)));
        }
    }

    /// The CAPS regulariser's view of the gathered minibatch.
    fn caps_view(&self) -> CapsBatch<'_> {
        CapsBatch {
            b_obs: &self.obs,
            b_next_obs: &self.next_obs,
            b_next_valid: &self.next_valid,
            b_noisy_obs: &self.noisy_obs,
        }
    }

    /// The minibatch as the loss takes it.
    fn view(&self) -> Minibatch<'_> {
        Minibatch {
            b_obs: &self.obs,
            b_actions: &self.actions,
            b_logprobs: &self.logprobs,
            b_advantages: &self.advantages,
            b_returns: &self.returns,
            b_values: &self.values,
            seq: self.sequences.then_some(Sequences { h0: &self.h0, resets: &self.resets }),
        }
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
        stats.policy_version = self.version;
        stats.global_step = self.global_step;
        stats.mean_std = self.agent.policy.log_std().iter().map(|s| f64::from(s.exp())).sum::<f64>() / ACT_DIM as f64;
        Ok(stats)
    }

    /// The epochs of one update (CleanRL's inner loops), on one thread or,
    /// with [`Learner::threads`] ≥ 2 and no back-off pending, with the
    /// value net on a second thread for the whole update (`split`), which
    /// may hand it back part-way. All give the same bits: the two
    /// networks' losses, gradients and Adam steps are independent, and the
    /// global gradient norm is `sqrt(0 + s_pi + s_v)` from each network's
    /// own sum of squares on every path.
    #[allow(clippy::too_many_arguments)]
    fn epochs(
        &mut self,
        ppo: &eeac_common::train::PpoConfig,
        coefs: &PpoCoefs,
        lr: f64,
        rng: &mut seed::Rng,
        b_inds: &mut [usize],
        stats: &mut UpdateStats,
        minibatches: &mut usize,
    ) -> Result<()> {
        let obs_dim = self.agent.policy.obs_dim();
        let critic_inputs = self.config.obs.critic_inputs();
        let caps_rng = seed::rng(self.config.run.seed, &[CAPS_STREAM, self.updates]);
        let Learner {
            agent,
            loss,
            caps_loss,
            grad_pi,
            grad_v,
            batch,
            threads,
            split_backoff,
            split_failures,
            split_updates,
            split_max_sleeps,
            split_fallback_at,
            ..
        } = self;
        let Agent { policy, value, adam_policy, adam_value, .. } = agent;
        let mut mb = std::mem::take(&mut batch.mb);
        let caps = Caps {
            coefs: CapsCoefs { temporal_weight: ppo.caps_temporal_weight, spatial_weight: ppo.caps_spatial_weight },
            spatial_std: ppo.caps_spatial_std as f32,
            rng: caps_rng,
            loss: caps_loss,
            sums: CapsStats::default(),
        };
        let mut policy_side = PolicySide { policy, adam: adam_policy, grad: grad_pi, loss, critic_inputs, caps };
        let mut value_side = ValueSide { value, adam: adam_value, grad: grad_v, loss: PpoLoss::new() };
        let outcome = if *threads >= 2 && *split_backoff == 0 {
            let exchange = split::Exchange::default();
            let batch = &*batch;
            let (outcome, fell_back, caps_sums) = std::thread::scope(|scope| {
                let x = &exchange;
                let max_grad_norm = ppo.max_grad_norm;
                let worker = scope.spawn(move || {
                    split::value_thread(x, &mut value_side, batch, obs_dim, coefs, max_grad_norm, lr);
                    value_side
                });
                // Stops the value thread if this one leaves early.
                let guard = split::StopOnDrop::new(x);
                let mut main = split::MainSide {
                    x,
                    pi: policy_side,
                    mb: std::mem::take(&mut mb),
                    batch,
                    obs_dim,
                    max_grad_norm,
                    log_std_min: ppo.log_std_min,
                    lr,
                    sent: 0,
                    pending: None,
                };
                let mut worker = Some(worker);
                // The value net, once handed back.
                let mut alone: Option<ValueSide<'_>> = None;
                let mut done = 0usize;
                let mut step = |mb_inds: &[usize]| -> StepResult {
                    let forced = *split_fallback_at == Some(done);
                    done += 1;
                    if alone.is_none() && (x.sleeps() > *split_max_sleeps || forced) {
                        // The partner keeps losing its core: finish on this
                        // thread, with the same bits.
                        main.finish();
                        let handle = worker.take().expect("the value thread runs until handed back");
                        alone = Some(handle.join().unwrap_or_else(|panic| std::panic::resume_unwind(panic)));
                    }
                    match alone.as_mut() {
                        None => main.step(mb_inds, coefs),
                        Some(v) => {
                            gather_policy(&mut main.mb, batch, obs_dim, mb_inds, &mut main.pi.caps);
                            one_thread_step(ppo, coefs, lr, &main.mb, &mut main.pi, v)
                        }
                    }
                };
                let outcome = epoch_loop(ppo, rng, b_inds, batch.segments.as_ref(), stats, minibatches, &mut step);
                let fell_back = alone.is_some();
                if outcome.is_ok() {
                    if !fell_back {
                        main.finish();
                    }
                    guard.disarm();
                }
                mb = main.mb;
                (outcome, fell_back, main.pi.caps.sums)
            });
            // After a fallback, one thread for 2, 4, ... 64 updates before
            // two are tried again.
            if fell_back {
                *split_failures = (*split_failures + 1).min(6);
                *split_backoff = 1 << *split_failures;
            } else {
                *split_failures = 0;
            }
            *split_updates += u64::from(!fell_back);
            (outcome, caps_sums)
        } else {
            *split_backoff = split_backoff.saturating_sub(1);
            let mut step = |mb_inds: &[usize]| -> StepResult {
                gather_policy(&mut mb, batch, obs_dim, mb_inds, &mut policy_side.caps);
                one_thread_step(ppo, coefs, lr, &mb, &mut policy_side, &mut value_side)
            };
            let segments = batch.segments.as_ref();
            (epoch_loop(ppo, rng, b_inds, segments, stats, minibatches, &mut step), policy_side.caps.sums)
        };
        let (outcome, caps_sums) = outcome;
        stats.caps_temporal += caps_sums.temporal;
        stats.caps_spatial += caps_sums.spatial;
        batch.mb = mb;
        outcome
    }

    /// Values, GAE and the flat batch from `chunks`.
    fn assemble(&mut self, chunks: &[TrajectoryChunk], gamma: f32, lambda: f32, reward_scale: f32) {
        let b = &mut self.batch;
        for v in
            [&mut b.b_obs, &mut b.b_actions, &mut b.b_logprobs, &mut b.b_advantages, &mut b.b_returns, &mut b.b_values]
        {
            v.clear();
        }
        b.b_next_obs.clear();
        b.b_next_valid.clear();
        let caps_temporal = self.config.ppo.caps_temporal_weight > 0.0;
        let two = self.threads >= 2;
        let ppo = &self.config.ppo;
        b.segments = (ppo.recurrent == Recurrent::Gru).then(|| Segments {
            steps: ppo.bptt_steps,
            state_dim: ppo.gru_hidden,
            ..Segments::default()
        });
        for c in chunks {
            if let Some(seg) = b.segments.as_mut() {
                // Checked by `check_chunk`: the chunk's states are the run's
                // width and its segments `num_steps / bptt_steps`.
                let offset = b.b_obs.len() / c.obs_dim;
                let (n, len) = (c.num_envs, seg.steps);
                for k in 0..c.num_steps / len {
                    for e in 0..n {
                        seg.first.push(offset + k * len * n + e);
                        seg.stride.push(n);
                    }
                }
                seg.h0.extend_from_slice(&c.initial_states);
                let base = seg.first.len() - c.segments() * n;
                for t in 0..c.num_steps {
                    for e in 0..n {
                        let before = t.checked_sub(1).map(|p| p * n + e);
                        let ended = before.is_some_and(|i| c.terminated[i] || c.truncated[i]);
                        seg.resets.push(t % len != 0 && ended);
                        seg.segment_of.push((base + (t / len) * n + e) as u32);
                    }
                }
            }
            let (n, t_max) = (c.num_envs, c.num_steps);
            let steps = c.steps();
            let mut values = vec![0.0f32; steps];
            if two && steps >= 2 * MIN_HALF_ROWS {
                // Each value depends on its own observation only (the
                // forward pass gives the same bits in any batch), so the
                // two halves can be taken apart.
                let value = &mut self.agent.value;
                let twin = self.value_twin.get_or_insert_with(|| value.clone());
                twin.params_mut().copy_from_slice(value.params());
                let half = steps / 2;
                let (obs_a, obs_b) = c.obs.split_at(half * c.obs_dim);
                let (values_a, values_b) = values.split_at_mut(half);
                std::thread::scope(|scope| {
                    scope.spawn(|| twin.forward(obs_b, values_b));
                    value.forward(obs_a, values_a);
                });
            } else {
                self.agent.value.forward(&c.obs, &mut values);
            }
            let mut next_values = vec![0.0f32; steps];
            let mut boot = vec![0.0f32; n];
            self.agent.value.forward(&c.next_obs, &mut boot);
            for t in 0..t_max {
                for e in 0..n {
                    next_values[t * n + e] = if t + 1 < t_max { values[(t + 1) * n + e] } else { boot[e] };
                }
            }
            if !c.final_obs.is_empty() {
                let fin: Vec<f32> = c.final_obs.iter().flat_map(|(_, o)| o.iter().copied()).collect();
                let mut fin_values = vec![0.0f32; c.final_obs.len()];
                self.agent.value.forward(&fin, &mut fin_values);
                for ((i, _), v) in c.final_obs.iter().zip(fin_values) {
                    next_values[*i as usize] = v;
                }
            }
            let rewards: Vec<f32> = c.rewards.iter().map(|r| r * reward_scale).collect();
            let (mut adv, mut ret) = (vec![0.0f32; steps], vec![0.0f32; steps]);
            let input = GaeInput {
                num_envs: n,
                num_steps: t_max,
                rewards: &rewards,
                values: &values,
                next_values: &next_values,
                terminated: &c.terminated,
                truncated: &c.truncated,
            };
            gae::compute(&input, gamma, lambda, &mut adv, &mut ret);
            b.b_obs.extend_from_slice(&c.obs);
            b.b_actions.extend_from_slice(&c.actions);
            b.b_logprobs.extend_from_slice(&c.logprobs);
            b.b_advantages.extend_from_slice(&adv);
            b.b_returns.extend_from_slice(&ret);
            b.b_values.extend_from_slice(&values);
            if caps_temporal {
                // The state after step (t, e) is row (t + 1, e), or the
                // chunk's next observation after its last step; a step that
                // ended its episode has none the policy acted in.
                let d = c.obs_dim;
                for t in 0..t_max {
                    for e in 0..n {
                        let i = t * n + e;
                        let next = if t + 1 < t_max {
                            &c.obs[(i + n) * d..(i + n + 1) * d]
                        } else {
                            &c.next_obs[e * d..(e + 1) * d]
                        };
                        b.b_next_obs.extend_from_slice(next);
                        b.b_next_valid.push(if c.terminated[i] || c.truncated[i] { 0.0 } else { 1.0 });
                    }
                }
            }
        }
    }
}

/// One minibatch step's stats and gradient norm, or what diverged.
type StepResult = std::result::Result<(PpoLossStats, f64), &'static str>;

/// The policy's state during an update.
struct PolicySide<'a> {
    policy: &'a mut Policy<f32>,
    adam: &'a mut Adam<f32>,
    grad: &'a mut [f32],
    loss: &'a mut PpoLoss<f32>,
    /// Inputs the policy must not read (`obs.critic_actuator_noise`).
    critic_inputs: std::ops::Range<usize>,
    /// The CAPS regulariser of the policy loss.
    caps: Caps<'a>,
}

/// The CAPS regulariser during an update: its settings, its perturbation
/// stream and its running sums.
struct Caps<'a> {
    coefs: CapsCoefs,
    /// `ppo.caps_spatial_std`.
    spatial_std: f32,
    /// Perturbations of the spatial term, drawn on the policy's thread in
    /// minibatch order, so one thread and two draw the same.
    rng: seed::Rng,
    loss: &'a mut CapsLoss<f32>,
    /// The terms summed over the update's minibatches.
    sums: CapsStats,
}

/// Gathers the samples `mb_inds` for the policy's side: the PPO inputs and,
/// when the regulariser is on, its inputs.
fn gather_policy(mb: &mut MinibatchBuffers, b: &Batch, obs_dim: usize, mb_inds: &[usize], caps: &mut Caps<'_>) {
    mb.gather(b, obs_dim, mb_inds);
    if caps.coefs.is_on() {
        mb.gather_caps(b, obs_dim, mb_inds, caps);
    }
}

/// The policy's part of one minibatch's loss: the PPO surrogate and entropy
/// (`PpoLoss::policy_part`), then the CAPS terms, whose gradient is added to
/// the policy's and whose weighted sum is added to the loss.
fn policy_loss(pi: &mut PolicySide<'_>, mb: &MinibatchBuffers, coefs: &PpoCoefs) -> PpoLossStats {
    let mut s = pi.loss.policy_part(pi.policy, &mb.view(), coefs, pi.grad);
    if pi.caps.coefs.is_on() {
        let caps = pi.caps.loss.add_gradient(pi.policy, &mb.caps_view(), &pi.caps.coefs, pi.grad);
        s.loss += caps.weighted(&pi.caps.coefs);
        pi.caps.sums.temporal += caps.temporal;
        pi.caps.sums.spatial += caps.spatial;
    }
    s
}

/// The value net's state during an update (the second thread's, if any).
struct ValueSide<'a> {
    value: &'a mut Value<f32>,
    adam: &'a mut Adam<f32>,
    grad: &'a mut [f32],
    loss: PpoLoss<f32>,
}

/// One minibatch step on this thread, both networks, on the gathered `mb`.
fn one_thread_step(
    ppo: &eeac_common::train::PpoConfig,
    coefs: &PpoCoefs,
    lr: f64,
    mb: &MinibatchBuffers,
    pi: &mut PolicySide<'_>,
    v: &mut ValueSide<'_>,
) -> StepResult {
    let s = policy_loss(pi, mb, coefs);
    let v_loss = v.loss.value_part(v.value, &mb.view(), coefs, v.grad);
    finish_step(ppo, lr, pi, v, s.with_value_loss(v_loss, coefs))
}

/// The rest of one minibatch step once both halves of the loss are in:
/// the global gradient-norm clip and Adam on both networks. Returns the
/// stats and the gradient norm before clipping, or what diverged.
fn finish_step(
    ppo: &eeac_common::train::PpoConfig,
    lr: f64,
    pi: &mut PolicySide<'_>,
    v: &mut ValueSide<'_>,
    s: PpoLossStats,
) -> StepResult {
    if !s.loss.is_finite() {
        return Err("the loss");
    }
    // Critic-only inputs stay invisible to the policy: no gradient reaches
    // their weights (and the norm clip does not count one).
    pi.policy.mask_input_grads(pi.grad, pi.critic_inputs.clone());
    let norm = clip_grad_norm(&mut [&mut pi.grad[..], &mut v.grad[..]], ppo.max_grad_norm);
    if !norm.is_finite() {
        return Err("the gradient norm");
    }
    policy_adam_step(pi, ppo.log_std_min, lr);
    v.adam.step(v.value.params_mut(), v.grad, lr);
    Ok((s, norm))
}

/// The policy's Adam step on its (clipped) gradient, with the projections
/// that follow it.
fn policy_adam_step(pi: &mut PolicySide<'_>, log_std_min: Option<f64>, lr: f64) {
    pi.adam.step(pi.policy.params_mut(), pi.grad, lr);
    if let Some(floor) = log_std_min {
        // Projected step: `log_std` never falls below the floor.
        let range = pi.policy.log_std_range();
        let floor = floor as f32;
        for s in &mut pi.policy.params_mut()[range] {
            *s = s.max(floor);
        }
    }
    // Projection: Adam's update of a zero-gradient weight is zero, but the
    // invariant should not rest on that.
    pi.policy.blind_inputs(pi.critic_inputs.clone());
}

/// The epochs and minibatches of one update around `step`, which runs one
/// minibatch (its indices) and returns its stats and gradient norm, or what
/// diverged. With `segments`, `b_inds` are segments, drawn
/// `minibatch_size / bptt_steps` at a time and handed to `step` as their
/// samples, time-major.
fn epoch_loop(
    ppo: &eeac_common::train::PpoConfig,
    rng: &mut seed::Rng,
    b_inds: &mut [usize],
    segments: Option<&Segments>,
    stats: &mut UpdateStats,
    minibatches: &mut usize,
    step: &mut dyn FnMut(&[usize]) -> StepResult,
) -> Result<()> {
    let per_minibatch = segments.map_or(ppo.minibatch_size, |s| (ppo.minibatch_size / s.steps).max(1));
    let mut samples = Vec::new();
    for epoch in 0..ppo.update_epochs {
        b_inds.shuffle(rng);
        let mut epoch_kl = 0.0;
        let mut epoch_mbs = 0usize;
        for (m, mb_draws) in b_inds.chunks(per_minibatch).enumerate() {
            let mb_inds = match segments {
                None => mb_draws,
                Some(seg) => {
                    seg.samples(mb_draws, &mut samples);
                    &samples[..]
                }
            };
            let (s, norm) = step(mb_inds).map_err(|what| LearnerError::Diverged { epoch, minibatch: m, what })?;
            stats.value_loss += s.v_loss;
            stats.policy_loss += s.pg_loss;
            stats.entropy += s.entropy_loss;
            stats.old_approx_kl += s.old_approx_kl;
            stats.approx_kl += s.approx_kl;
            stats.clipfrac += s.clipfrac;
            stats.grad_norm += norm;
            epoch_kl += s.approx_kl;
            epoch_mbs += 1;
            *minibatches += 1;
        }
        stats.epochs = epoch + 1;
        if let Some(target) = ppo.target_kl
            && epoch_kl / epoch_mbs.max(1) as f64 > target
        {
            break;
        }
    }
    Ok(())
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
