//! The rollout worker: a vectorised environment, the policy in force, and
//! the buffers of one chunk.
//!
//! Seeds: environment `e` of actor `a` in a run with seed `s` is seeded with
//! `seed::derive(s, &[ENV_STREAM, a, e])`; the actor's action noise comes
//! from `seed::derive(s, &[SAMPLE_STREAM, a])`. With the same snapshots, a
//! worker produces the same chunks bit for bit. A worker started later in a
//! run (a resumed run, a restarted actor) passes the policy version it
//! starts at as its *generation*, appended to both paths, so it draws new
//! episodes instead of replaying the run's first ones; generation 0 is the
//! plain paths above.
//!
//! A recurrent policy keeps a state per environment: it carries over from
//! step to step and from chunk to chunk, and is zeroed when the
//! environment's episode ends (terminated or truncated), so the episode the
//! environment auto-resets into starts from zero, as `eeac eval` starts
//! one. At the first step of every training segment (`ppo.bptt_steps`
//! steps) the worker stores the state it acts from in the chunk's
//! `initial_states`, for the learner to replay the segment from.

use eeac_common::Config;
use eeac_common::env::{ACT_DIM, VecEnv};
use eeac_common::error::Result;
use eeac_common::nn::Policy;
use eeac_common::obs_norm::{ObsStats, apply_with};
use eeac_common::reward::RewardConfig;
use eeac_common::rollout::{EpisodeStat, PolicySnapshot, TrajectoryChunk};
use eeac_common::seed;
use eeac_common::train::Recurrent;

/// Stream index of environment seeds.
pub const ENV_STREAM: u64 = 0xE4F;
/// Stream index of action-sampling noise.
pub const SAMPLE_STREAM: u64 = 0x5A3;

/// Running totals of one environment's current episode.
#[derive(Clone, Copy, Debug, Default)]
struct EpisodeAcc {
    /// Sum of rewards.
    episode_return: f64,
    /// Steps so far.
    length: u32,
    /// Sum over steps of the mean |measured rate error|, rad/s.
    abs_error: f64,
}

/// Steps `num_envs` environments with the policy of the last snapshot.
#[derive(Debug)]
pub struct RolloutWorker {
    /// Actor id, stamped on chunks.
    actor_id: u32,
    /// The environments.
    env: VecEnv,
    /// The policy in force.
    policy: Policy<f32>,
    /// Its version.
    policy_version: u64,
    /// Normaliser coefficients of the snapshot: mean and 1/std per component.
    norm: (Vec<f32>, Vec<f32>),
    /// Values per observation.
    obs_dim: usize,
    /// Whether observations are normalised at all.
    normalise: bool,
    /// Action-sampling generator.
    rng: seed::Rng,
    /// Steps per environment per chunk.
    num_steps: usize,
    /// Scratch: one step's normalised observations.
    norm_obs: Vec<f32>,
    /// Scratch: one step's sampled actions.
    actions: Vec<f32>,
    /// Scratch: one step's log-probabilities.
    logprobs: Vec<f32>,
    /// Episode totals per environment.
    episodes: Vec<EpisodeAcc>,
    /// A recurrent policy's state per environment, `[e][state_dim]`
    /// (empty for a feed-forward policy).
    state: Vec<f32>,
    /// Steps per training segment whose initial states the chunk carries
    /// (a recurrent policy's `ppo.bptt_steps`).
    segment_steps: usize,
    /// `ppo.exploration_correlation`: 0 draws white exploration noise.
    correlation: f32,
    /// With a correlated exploration noise, each environment's current
    /// standard-normal draws, `[e][ACT_DIM]` (empty for white noise).
    noise: Vec<f32>,
    /// Per environment, whether its next draw starts afresh (an episode
    /// start).
    noise_fresh: Vec<bool>,
    /// The first policy version whose rollouts carry the change charges
    /// (`reward.change_charges_from_step`).
    charges_from_version: u64,
    /// The reward's weights, for the command-change charge the worker adds.
    reward: RewardConfig,
    /// Whether the actions are corrections to a `[residual]` PID (the
    /// command-change charge then clips them to [−1, 1]).
    residual: bool,
    /// With a command-change charge (`reward.command_change_weight` > 0):
    /// one step's mean duties, `[e][ACT_DIM]` (empty without the charge).
    means: Vec<f32>,
    /// The mean duties of each environment's previous step, `[e][ACT_DIM]`.
    prev_means: Vec<f32>,
    /// Per environment, whether its next step is the first of an episode,
    /// which has no previous command to charge a change from.
    episode_start: Vec<bool>,
    /// Scratch: one step's rewards with the worker's charge.
    rewards: Vec<f32>,
}

/// Zeroes the state (`[e][state_dim]`) of every environment whose episode
/// ended at this step, terminated or truncated: the episode it resets into
/// starts from zero.
fn reset_finished(state: &mut [f32], state_dim: usize, terminated: &[bool], truncated: &[bool]) {
    for (e, (&term, &trunc)) in terminated.iter().zip(truncated).enumerate() {
        if term || trunc {
            state[e * state_dim..(e + 1) * state_dim].fill(0.0);
        }
    }
}

impl RolloutWorker {
    /// A worker for actor `actor_id` with `num_envs` environments, its
    /// policy initialised from `snapshot`.
    pub fn new(
        config: &Config,
        actor_id: u32,
        num_envs: usize,
        generation: u64,
        snapshot: &PolicySnapshot,
    ) -> Result<RolloutWorker> {
        let s = config.run.seed;
        let a = u64::from(actor_id);
        let path = |head: &[u64]| -> Vec<u64> {
            let mut p = head.to_vec();
            if generation > 0 {
                p.push(generation);
            }
            p
        };
        let seeds: Vec<u64> = (0..num_envs as u64).map(|e| seed::derive(s, &path(&[ENV_STREAM, a, e]))).collect();
        let mut env = VecEnv::new(config, &seeds);
        env.set_record_info(false);
        let obs_dim = env.obs_dim();
        if snapshot.obs_norm.stats.dim() != obs_dim {
            return Err(eeac_common::Error::InvalidChunk {
                what: "obs_norm".into(),
                detail: format!("statistics of {} values for observations of {obs_dim}", snapshot.obs_norm.stats.dim()),
            });
        }
        let ppo = &config.ppo;
        let params = snapshot.policy_params.clone();
        let policy = match ppo.recurrent {
            Recurrent::None => Policy::from_params(ppo.head, obs_dim, params),
            Recurrent::Gru => Policy::from_params_gru(ppo.head, obs_dim, ppo.gru_hidden, params),
        }
        .map_err(|e| eeac_common::Error::InvalidChunk { what: "policy".into(), detail: e.to_string() })?;
        let state = vec![0.0; num_envs * policy.state_dim()];
        let commands = config.reward.command_change_weight > 0.0;
        let mut worker = RolloutWorker {
            actor_id,
            env,
            policy,
            policy_version: snapshot.version,
            norm: snapshot.obs_norm.coefficients(),
            obs_dim,
            normalise: snapshot.obs_norm.enabled,
            rng: seed::rng(s, &path(&[SAMPLE_STREAM, a])),
            num_steps: config.ppo.num_steps,
            norm_obs: vec![0.0; num_envs * obs_dim],
            actions: vec![0.0; num_envs * ACT_DIM],
            logprobs: vec![0.0; num_envs],
            episodes: vec![EpisodeAcc::default(); num_envs],
            state,
            segment_steps: ppo.bptt_steps,
            correlation: ppo.exploration_correlation as f32,
            noise: if ppo.exploration_correlation > 0.0 { vec![0.0; num_envs * ACT_DIM] } else { Vec::new() },
            noise_fresh: vec![true; num_envs],
            charges_from_version: config.reward.change_charges_from_version(config.steps_per_update()),
            reward: config.reward.clone(),
            residual: config.residual.enabled,
            means: if commands { vec![0.0; num_envs * ACT_DIM] } else { Vec::new() },
            prev_means: if commands { vec![0.0; num_envs * ACT_DIM] } else { Vec::new() },
            episode_start: vec![true; num_envs],
            rewards: vec![0.0; num_envs],
        };
        worker.set_policy(snapshot)?;
        Ok(worker)
    }

    /// Adopts a new policy version; refuses one for another observation
    /// width.
    pub fn set_policy(&mut self, snapshot: &PolicySnapshot) -> Result<()> {
        if snapshot.obs_norm.stats.dim() != self.obs_dim {
            return Err(eeac_common::Error::InvalidChunk {
                what: "obs_norm".into(),
                detail: format!(
                    "statistics of {} values for observations of {}",
                    snapshot.obs_norm.stats.dim(),
                    self.obs_dim
                ),
            });
        }
        self.policy
            .set_params(&snapshot.policy_params)
            .map_err(|e| eeac_common::Error::InvalidChunk { what: "policy".into(), detail: e.to_string() })?;
        self.policy_version = snapshot.version;
        self.norm = snapshot.obs_norm.coefficients();
        self.normalise = snapshot.obs_norm.enabled;
        Ok(())
    }

    /// Version of the policy in force.
    pub fn policy_version(&self) -> u64 {
        self.policy_version
    }

    /// Environments stepped per call.
    pub fn num_envs(&self) -> usize {
        self.env.len()
    }

    fn normalise_into(&self, raw: &[f32], out: &mut [f32]) {
        if self.normalise {
            apply_with(&self.norm.0, &self.norm.1, raw, out);
        } else {
            out.copy_from_slice(raw);
        }
    }

    /// Runs `num_steps` steps of every environment and returns the chunk.
    pub fn collect(&mut self) -> Result<TrajectoryChunk> {
        let (n, t_max) = (self.env.len(), self.num_steps);
        let mut chunk = TrajectoryChunk {
            actor_id: self.actor_id,
            policy_version: self.policy_version,
            num_envs: n,
            num_steps: t_max,
            obs_dim: self.obs_dim,
            obs: Vec::with_capacity(n * t_max * self.obs_dim),
            actions: Vec::with_capacity(n * t_max * ACT_DIM),
            logprobs: Vec::with_capacity(n * t_max),
            rewards: Vec::with_capacity(n * t_max),
            terminated: Vec::with_capacity(n * t_max),
            truncated: Vec::with_capacity(n * t_max),
            next_obs: vec![0.0; n * self.obs_dim],
            final_obs: Vec::new(),
            obs_stats: ObsStats::new(self.obs_dim),
            episodes: Vec::new(),
            state_dim: self.policy.state_dim(),
            initial_states: Vec::with_capacity(self.state.len() * t_max.div_ceil(self.segment_steps)),
        };
        let charged = self.policy_version >= self.charges_from_version;
        self.env.set_change_charges(charged);
        let mut norm_obs = std::mem::take(&mut self.norm_obs);
        for t in 0..t_max {
            let raw = self.env.obs();
            for (e, o) in raw.chunks_exact(self.obs_dim).enumerate() {
                chunk.obs_stats.push(o);
                let acc = &mut self.episodes[e];
                acc.abs_error += f64::from(o[0].abs() + o[1].abs() + o[2].abs()) / 3.0;
            }
            self.normalise_into(raw, &mut norm_obs);
            if !self.state.is_empty() && t % self.segment_steps == 0 {
                chunk.initial_states.extend_from_slice(&self.state);
            }
            self.policy.mean_step(&norm_obs, &mut self.state, &mut self.actions);
            let kept = self.means.len();
            self.means.copy_from_slice(&self.actions[..kept]);
            if self.noise.is_empty() {
                self.policy.add_noise(&mut self.rng, &mut self.actions, &mut self.logprobs);
            } else {
                self.policy.add_correlated_noise(
                    self.correlation,
                    &mut self.noise,
                    &mut self.noise_fresh,
                    &mut self.rng,
                    &mut self.actions,
                    &mut self.logprobs,
                );
            }
            chunk.obs.extend_from_slice(&norm_obs);
            chunk.actions.extend_from_slice(&self.actions);
            chunk.logprobs.extend_from_slice(&self.logprobs);
            self.env.step(&self.actions)?;
            self.rewards.copy_from_slice(self.env.rewards());
            self.charge_command_changes(charged);
            chunk.rewards.extend_from_slice(&self.rewards);
            chunk.terminated.extend_from_slice(self.env.terminated());
            chunk.truncated.extend_from_slice(self.env.truncated());
            let state_dim = chunk.state_dim;
            reset_finished(&mut self.state, state_dim, self.env.terminated(), self.env.truncated());
            for e in 0..n {
                let (term, trunc) = (self.env.terminated()[e], self.env.truncated()[e]);
                // The episode it resets into draws its exploration afresh.
                self.noise_fresh[e] |= term || trunc;
                if trunc {
                    let d = self.obs_dim;
                    let mut fin = vec![0.0f32; d];
                    self.normalise_into(&self.env.final_obs()[e * d..(e + 1) * d], &mut fin);
                    chunk.final_obs.push(((t * n + e) as u32, fin));
                }
                let acc = &mut self.episodes[e];
                acc.episode_return += f64::from(self.rewards[e]);
                acc.length += 1;
                if term || trunc {
                    chunk.episodes.push(EpisodeStat {
                        episode_return: acc.episode_return,
                        length: acc.length,
                        mean_abs_rate_error_rad_s: acc.abs_error / f64::from(acc.length),
                    });
                    *acc = EpisodeAcc::default();
                }
            }
        }
        let raw = self.env.obs().to_vec();
        self.normalise_into(&raw, &mut chunk.next_obs);
        self.norm_obs = norm_obs;
        Ok(chunk)
    }

    /// With a command-change charge, subtracts it (when `charged`) from the
    /// step's rewards of every environment past its episode's first step,
    /// and keeps the step's mean duties for the next; the step after an
    /// episode end is the first of the next episode.
    fn charge_command_changes(&mut self, charged: bool) {
        if self.means.is_empty() {
            return;
        }
        let ends = self.env.terminated().iter().zip(self.env.truncated());
        for (e, (&term, &trunc)) in ends.enumerate() {
            let k = e * ACT_DIM..(e + 1) * ACT_DIM;
            if charged && !self.episode_start[e] {
                self.rewards[e] -= self.reward.command_change_charge(
                    &self.prev_means[k.clone()],
                    &self.means[k.clone()],
                    self.residual,
                );
            }
            self.prev_means[k.clone()].copy_from_slice(&self.means[k]);
            self.episode_start[e] = term || trunc;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use eeac_common::agent::Agent;

    fn small_config() -> Config {
        let mut c = Config::default();
        c.ppo.num_steps = 300;
        c.task.ep_episode_s = 0.25;
        c
    }

    /// `reward.command_change_weight` takes `c·mean_i |clip(μ_i) −
    /// clip(μ'_i)|` of the policy's mean duties of consecutive steps off each
    /// reward, from the second step of every episode on (across chunk
    /// boundaries too), and changes nothing else: checked against the means
    /// recomputed from the chunk's observations in a reference loop.
    #[test]
    fn the_command_change_charge_is_paid_on_the_policys_mean_duties() {
        command_change_charge_against_a_reference_loop(false);
    }

    /// The same for a `[residual]` policy (linear head), whose corrections
    /// are clipped to [−1, 1].
    #[test]
    fn the_command_change_charge_of_a_residual_policy_is_paid_on_its_corrections() {
        command_change_charge_against_a_reference_loop(true);
    }

    fn command_change_charge_against_a_reference_loop(residual: bool) {
        let mut plain = small_config();
        plain.reward.kind = eeac_common::reward::RewardKind::Gymfc;
        plain.residual.enabled = residual;
        plain.residual.throttle = 0.3;
        if residual {
            plain.ppo.head = eeac_common::nn::Head::Linear;
        }
        let lo = if residual { -1.0 } else { 0.0 };
        let mut below_zero = 0;
        let mut charged = plain.clone();
        charged.reward.command_change_weight = 2.0;
        // A policy whose means move from step to step: a fresh policy's
        // output layer (gain 0.01) keeps them almost still.
        let mut agent = Agent::new(&plain);
        let params = agent.policy.params_mut();
        let weights = params.len() - ACT_DIM;
        for (k, p) in params[..weights].iter_mut().enumerate() {
            *p += 0.5 * (k as f32 * 0.7).sin();
        }
        let n = 3;
        let worker = |config: &Config| RolloutWorker::new(config, 0, n, 0, &agent.snapshot(0)).expect("worker");
        let (mut a, mut b) = (worker(&plain), worker(&charged));
        let mut policy = agent.policy.clone();
        let mut prev: Vec<Option<Vec<f32>>> = vec![None; n];
        let (mut charged_steps, mut largest) = (0, 0.0f32);
        for _ in 0..2 {
            let (without, with) = (a.collect().expect("collects"), b.collect().expect("collects"));
            assert_eq!(without.actions, with.actions);
            assert_eq!(without.obs, with.obs);
            let mut mean = vec![0.0; with.steps() * ACT_DIM];
            policy.act_deterministic(&with.obs, &mut mean);
            for t in 0..with.num_steps {
                for e in 0..n {
                    let i = t * n + e;
                    let m = mean[i * ACT_DIM..(i + 1) * ACT_DIM].to_vec();
                    below_zero += m.iter().filter(|&&v| v < 0.0 && v > -1.0).count();
                    let want = prev[e].as_ref().map_or(0.0, |p| {
                        2.0 * (0..ACT_DIM).map(|d| (m[d].clamp(lo, 1.0) - p[d].clamp(lo, 1.0)).abs()).sum::<f32>()
                            / ACT_DIM as f32
                    });
                    let got = without.rewards[i] - with.rewards[i];
                    assert!((got - want).abs() < 1e-6, "step {t} env {e}: charged {got}, expected {want}");
                    charged_steps += usize::from(got > 0.0);
                    largest = largest.max(got);
                    let ended = with.terminated[i] || with.truncated[i];
                    prev[e] = if ended { None } else { Some(m) };
                }
            }
            let returns = |c: &TrajectoryChunk| c.episodes.iter().map(|s| s.episode_return).sum::<f64>();
            assert!(returns(&with) < returns(&without), "the episode returns do not carry the charge");
        }
        assert!(charged_steps > 1000, "only {charged_steps} charged steps");
        assert!(largest > 0.01, "the means hardly moved: {largest}");
        if residual {
            assert!(below_zero > 100, "only {below_zero} corrections in (-1, 0): the residual clip is not exercised");
        }
    }

    /// `reward.change_charges_from_step` leaves the rotor-change charge out
    /// of the rollouts of policy versions trained on fewer steps, whose
    /// chunks equal those of a run without the charge, and puts it in from
    /// the first version trained on enough.
    #[test]
    fn the_change_charges_start_with_the_policy_version_that_reaches_their_step() {
        let mut plain = small_config();
        plain.run.actors = 2;
        plain.run.envs_per_actor = 3;
        let mut charged = plain.clone();
        charged.reward.rotor_change_weight = 40.0;
        // 2 actors x 3 envs x 300 steps: 1 800 steps per update, so
        // version 2 (3 600 steps) is the first at or past 3 000.
        charged.reward.change_charges_from_step = 3000;
        let agent = Agent::new(&plain);
        for version in 0..4 {
            let collect = |config: &Config| {
                let mut worker = RolloutWorker::new(config, 1, 3, 0, &agent.snapshot(version)).expect("worker");
                worker.collect().expect("collects")
            };
            let (without, with) = (collect(&plain), collect(&charged));
            assert_eq!(without.actions, with.actions, "version {version}");
            if version < 2 {
                assert_eq!(without.rewards, with.rewards, "version {version} was charged");
            } else {
                let less = without.rewards.iter().zip(&with.rewards).filter(|(a, b)| b < a).count();
                assert!(less > with.rewards.len() / 2, "version {version}: {less} charged steps");
            }
        }
    }

    /// With `ppo.exploration_correlation` the sampled actions' noise runs
    /// on from step to step within each environment's episode (consecutive
    /// standardised draws at ρ = 0.999 differ by about sqrt(2(1 − ρ)) of a
    /// draw) and starts afresh at each episode end (a jump of a whole draw);
    /// the chunk's log-probabilities are the one-step Gaussian's.
    #[test]
    fn a_correlated_exploration_runs_on_within_episodes_and_restarts_at_their_ends() {
        let mut config = small_config();
        config.ppo.exploration_correlation = 0.999;
        let agent = Agent::new(&config);
        let n = 5;
        let mut worker = RolloutWorker::new(&config, 0, n, 0, &agent.snapshot(0)).expect("worker");
        let chunks = [worker.collect().expect("collects"), worker.collect().expect("collects")];
        let mut policy = agent.policy.clone();
        let log_std = policy.log_std().to_vec();
        let sigma: Vec<f32> = log_std.iter().map(|s| s.exp()).collect();
        let (mut within, mut across) = (Vec::new(), Vec::new());
        let mut prev: Vec<Option<[f32; ACT_DIM]>> = vec![None; n];
        let mut ended = vec![false; n];
        for c in &chunks {
            c.validate().expect("valid chunk");
            let mut mean = vec![0.0; c.steps() * ACT_DIM];
            policy.act_deterministic(&c.obs, &mut mean);
            for t in 0..c.num_steps {
                for e in 0..n {
                    let i = t * n + e;
                    let (a, m) = (&c.actions[i * ACT_DIM..(i + 1) * ACT_DIM], &mean[i * ACT_DIM..(i + 1) * ACT_DIM]);
                    assert_eq!(c.logprobs[i], eeac_common::nn::gaussian_log_prob(a, m, &log_std), "step {t} env {e}");
                    let draw: [f32; ACT_DIM] = std::array::from_fn(|d| (a[d] - m[d]) / sigma[d]);
                    if let Some(p) = prev[e] {
                        let jump = (0..ACT_DIM).map(|d| (draw[d] - p[d]).abs()).sum::<f32>() / ACT_DIM as f32;
                        if ended[e] { across.push(jump) } else { within.push(jump) }
                    }
                    prev[e] = Some(draw);
                    ended[e] = c.terminated[i] || c.truncated[i];
                }
            }
        }
        let mean_of = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
        // 600 steps of 250-step episodes: two restarts per environment.
        assert_eq!(across.len(), 2 * n);
        // E|n' − n| is 0.8 · sqrt(2(1 − ρ)) = 0.036 within an episode and
        // 0.8 · √2 = 1.13 across a restart.
        assert!(mean_of(&within) < 0.06, "within episodes: {}", mean_of(&within));
        assert!(mean_of(&across) > 0.6, "across restarts: {}", mean_of(&across));
    }

    #[test]
    fn chunks_are_valid_and_reproducible() {
        let config = small_config();
        let snapshot = Agent::new(&config).snapshot(0);
        let mut a = RolloutWorker::new(&config, 3, 5, 0, &snapshot).expect("worker");
        let mut b = RolloutWorker::new(&config, 3, 5, 0, &snapshot).expect("worker");
        let (ca, cb) = (a.collect().expect("collects"), b.collect().expect("collects"));
        ca.validate().expect("valid chunk");
        assert_eq!(ca, cb);
        assert_eq!(ca.actor_id, 3);
        assert_eq!(ca.steps(), 1500);
        // 300 steps of 250-step episodes: one truncation per env, at t = 249.
        assert_eq!(ca.final_obs.len(), 5);
        assert!(ca.final_obs.iter().all(|(i, _)| (*i as usize) / 5 == 249));
        assert_eq!(ca.episodes.len(), 5);
        assert!(ca.episodes.iter().all(|e| e.length == 250 && e.episode_return < 0.0));
        assert_eq!(ca.obs_stats.count, 1500.0);
        // A later generation draws other episodes, not a replay.
        let mut later = RolloutWorker::new(&config, 3, 5, 7, &snapshot).expect("worker");
        assert_ne!(later.collect().expect("collects").rewards, ca.rewards);
        // Another actor id draws other environments.
        let mut c = RolloutWorker::new(&config, 4, 5, 0, &snapshot).expect("worker");
        assert_ne!(c.collect().expect("collects").rewards, ca.rewards);
    }

    /// A recurrent policy of 8 units on 25-step episodes, 60-step chunks
    /// cut into segments of 10.
    fn recurrent_config() -> Config {
        let mut c = small_config();
        c.ppo.num_steps = 60;
        c.task.ep_episode_s = 0.025;
        c.ppo.recurrent = Recurrent::Gru;
        c.ppo.gru_hidden = 8;
        c.ppo.bptt_steps = 10;
        c
    }

    #[test]
    fn a_recurrent_policy_keeps_each_envs_state_and_zeroes_it_at_episode_ends() {
        let config = recurrent_config();
        let agent = Agent::new(&config);
        let (n, h, dim) = (3, 8, config.obs.dim());
        let mut worker = RolloutWorker::new(&config, 0, n, 0, &agent.snapshot(0)).expect("worker");
        let first = worker.collect().expect("collects");
        let second = worker.collect().expect("collects");
        for c in [&first, &second] {
            c.validate().expect("valid chunk");
            assert_eq!((c.state_dim, c.segments()), (h, 6));
        }
        // Replay every environment one step at a time from a zero state,
        // zeroing it where the chunk says an episode ended: the same
        // actions' log-probabilities and the same stored states, bit for bit.
        let mut policy = agent.policy.clone();
        let log_std = policy.log_std().to_vec();
        let mut state = vec![0.0f32; n * h];
        let mut ends = 0;
        for c in [&first, &second] {
            for t in 0..c.num_steps {
                if t % 10 == 0 {
                    assert_eq!(&c.initial_states[(t / 10) * n * h..(t / 10 + 1) * n * h], &state[..], "segment at {t}");
                }
                let mut mean = vec![0.0; n * ACT_DIM];
                policy.act_deterministic_step(&c.obs[t * n * dim..(t + 1) * n * dim], &mut state, &mut mean);
                for e in 0..n {
                    let i = t * n + e;
                    let action = &c.actions[i * ACT_DIM..(i + 1) * ACT_DIM];
                    let lp =
                        eeac_common::nn::gaussian_log_prob(action, &mean[e * ACT_DIM..(e + 1) * ACT_DIM], &log_std);
                    assert_eq!(lp, c.logprobs[i], "step {t} env {e}");
                    if c.terminated[i] || c.truncated[i] {
                        state[e * h..(e + 1) * h].fill(0.0);
                        ends += 1;
                    }
                }
            }
        }
        // Episodes of 25 steps: ends at steps 24, 49 (first chunk) and 14,
        // 39 (second), of every environment, each auto-reset into the next.
        assert_eq!(ends, 4 * n);
        // The segment at step 50 starts right after an episode end: zero.
        assert!(first.initial_states[5 * n * h..6 * n * h].iter().all(|v| *v == 0.0));
        // The state runs on across the chunk boundary (mid-episode) and
        // through segments inside an episode.
        assert!(second.initial_states[..n * h].iter().all(|v| *v != 0.0));
        assert!(first.initial_states[n * h..2 * n * h].iter().all(|v| *v != 0.0));
        // A feed-forward policy's chunks carry no state.
        let mut mlp =
            RolloutWorker::new(&small_config(), 0, 2, 0, &Agent::new(&small_config()).snapshot(0)).expect("worker");
        let c = mlp.collect().expect("collects");
        assert_eq!((c.state_dim, c.initial_states.len()), (0, 0));
    }

    #[test]
    fn terminated_and_truncated_episodes_both_zero_the_state() {
        let mut state = vec![1.0f32; 4 * 2];
        reset_finished(&mut state, 2, &[true, false, false, false], &[false, false, true, false]);
        assert_eq!(state, [0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 1.0, 1.0]);
        // A feed-forward policy keeps no state: nothing to zero.
        reset_finished(&mut [], 0, &[true, true], &[false, true]);
    }

    #[test]
    fn logprobs_match_the_policy_on_stored_observations() {
        let config = small_config();
        let agent = Agent::new(&config);
        let mut worker = RolloutWorker::new(&config, 0, 2, 0, &agent.snapshot(0)).expect("worker");
        let chunk = worker.collect().expect("collects");
        let mut policy = agent.policy.clone();
        let mut lp = vec![0.0; chunk.steps()];
        policy.log_prob(&chunk.obs, &chunk.actions, &mut lp);
        for (a, b) in lp.iter().zip(&chunk.logprobs) {
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }
    }
}
