//! What actors and the learner exchange: trajectory chunks one way, policy
//! snapshots the other. Transport-neutral domain types; the wire formats
//! (channels, gRPC, shared memory) convert to and from these.

use serde::{Deserialize, Serialize};

use crate::env::ACT_DIM;
use crate::error::{Error, Result};
use crate::obs_norm::{ObsNormalizer, ObsStats};

/// A finished episode, as the actor saw it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeStat {
    /// Sum of the (unscaled) rewards.
    pub episode_return: f64,
    /// Steps in the episode.
    pub length: u32,
    /// Mean over steps and axes of the measured |rate error|, rad/s.
    pub mean_abs_rate_error_rad_s: f64,
}

/// `num_steps` consecutive steps of each of an actor's `num_envs`
/// environments, laid out time-major: index `t * num_envs + e`.
///
/// Observations are stored as the networks saw them (normalised with the
/// snapshot of `policy_version`), so the learner can recompute exactly the
/// log-probabilities the actor sampled with. `obs_stats` summarises the raw
/// observations for the learner's running normaliser.
///
/// A recurrent policy's chunk also carries the state its policy had at the
/// start of every training segment (`ppo.bptt_steps` steps of one
/// environment): the learner replays each segment from it. A feed-forward
/// policy's chunk has `state_dim` 0 and no states.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryChunk {
    /// Actor that produced the chunk.
    pub actor_id: u32,
    /// Policy version that chose the actions.
    pub policy_version: u64,
    /// Environments per step.
    pub num_envs: usize,
    /// Steps per environment.
    pub num_steps: usize,
    /// Values per observation (7 plus the run's `[obs]` extensions).
    pub obs_dim: usize,
    /// Observation before each step, normalised, `[t][e][obs_dim]`.
    pub obs: Vec<f32>,
    /// Sampled (unclipped) actions, `[t][e][ACT_DIM]`.
    pub actions: Vec<f32>,
    /// Log-probability of each action under the policy, `[t][e]`.
    pub logprobs: Vec<f32>,
    /// Reward of each step, `[t][e]`.
    pub rewards: Vec<f32>,
    /// The step ended its episode by termination, `[t][e]`.
    pub terminated: Vec<bool>,
    /// The step ended its episode at the time limit, `[t][e]`.
    pub truncated: Vec<bool>,
    /// Normalised observation after the last step, `[e][obs_dim]`.
    pub next_obs: Vec<f32>,
    /// Normalised last observation of every truncated step: `(t * num_envs
    /// + e, obs)`, for the bootstrap value.
    pub final_obs: Vec<(u32, Vec<f32>)>,
    /// Summary of the raw observations of the chunk.
    pub obs_stats: ObsStats,
    /// Episodes that ended inside the chunk.
    pub episodes: Vec<EpisodeStat>,
    /// Values of a recurrent policy's state per environment (its GRU's
    /// units); 0 for a feed-forward policy.
    #[serde(default)]
    pub state_dim: usize,
    /// The state each environment's policy started each segment with,
    /// `[k][e][state_dim]` for segment `k` (steps `k · L ..` with
    /// `L = num_steps / segments`), after any reset at its first step;
    /// empty for a feed-forward policy.
    #[serde(default)]
    pub initial_states: Vec<f32>,
}

impl TrajectoryChunk {
    /// Environment steps in the chunk.
    pub fn steps(&self) -> usize {
        self.num_envs * self.num_steps
    }

    /// Training segments per environment whose initial states the chunk
    /// carries (0 for a feed-forward policy's chunk).
    pub fn segments(&self) -> usize {
        match self.num_envs * self.state_dim {
            0 => 0,
            per_segment => self.initial_states.len() / per_segment,
        }
    }

    /// Checks shapes and values: at least one environment and step, every
    /// array has its length, every number is finite, no step is both
    /// terminated and truncated, final observations cover exactly the
    /// truncated steps (in increasing order), and the observation statistics
    /// are finite, non-negative and count exactly the chunk's steps. A
    /// chunk whose `obs_dim` is not the run's is refused by the learner;
    /// here it need only be positive and no larger than any configuration
    /// allows.
    pub fn validate(&self) -> Result<()> {
        let bad = |what: &str, detail: String| Error::InvalidChunk { what: what.to_owned(), detail };
        if self.num_envs == 0 || self.num_steps == 0 {
            return Err(bad("num_envs", format!("{} envs x {} steps is empty", self.num_envs, self.num_steps)));
        }
        let dim = self.obs_dim;
        if dim == 0 || dim > crate::observation::MAX_OBS_DIM {
            return Err(bad(
                "obs_dim",
                format!("{dim} is not an observation width (1 to {})", crate::observation::MAX_OBS_DIM),
            ));
        }
        let n = self.steps();
        let expect = |what: &str, got: usize, want: usize| {
            if got == want { Ok(()) } else { Err(bad(what, format!("length {got}, expected {want}"))) }
        };
        expect("obs", self.obs.len(), n * dim)?;
        expect("actions", self.actions.len(), n * ACT_DIM)?;
        expect("logprobs", self.logprobs.len(), n)?;
        expect("rewards", self.rewards.len(), n)?;
        expect("terminated", self.terminated.len(), n)?;
        expect("truncated", self.truncated.len(), n)?;
        expect("next_obs", self.next_obs.len(), self.num_envs * dim)?;
        for (what, values) in [
            ("obs", &self.obs),
            ("actions", &self.actions),
            ("logprobs", &self.logprobs),
            ("rewards", &self.rewards),
            ("next_obs", &self.next_obs),
        ] {
            if let Some(i) = values.iter().position(|v| !v.is_finite()) {
                return Err(bad(what, format!("value {} at index {i} is not finite", values[i])));
            }
        }
        if self.state_dim > crate::train::MAX_GRU_HIDDEN {
            return Err(bad(
                "state_dim",
                format!("{} is not a state width (0 to {})", self.state_dim, crate::train::MAX_GRU_HIDDEN),
            ));
        }
        let per_segment = self.num_envs * self.state_dim;
        let whole = match per_segment {
            0 => self.initial_states.is_empty(),
            _ => {
                let k = self.initial_states.len() / per_segment;
                self.initial_states.len().is_multiple_of(per_segment) && k > 0 && self.num_steps.is_multiple_of(k)
            }
        };
        if !whole {
            return Err(bad(
                "initial_states",
                format!(
                    "{} values are not whole segments of {} environments x {} state values that divide {} steps",
                    self.initial_states.len(),
                    self.num_envs,
                    self.state_dim,
                    self.num_steps
                ),
            ));
        }
        if let Some(i) = self.initial_states.iter().position(|v| !v.is_finite()) {
            return Err(bad("initial_states", format!("value {} at index {i} is not finite", self.initial_states[i])));
        }
        if let Some(i) = (0..n).find(|&i| self.terminated[i] && self.truncated[i]) {
            return Err(bad("terminated", format!("step {i} is both terminated and truncated")));
        }
        let truncated: Vec<u32> = (0..n).filter(|&i| self.truncated[i]).map(|i| i as u32).collect();
        let indices: Vec<u32> = self.final_obs.iter().map(|(i, _)| *i).collect();
        if indices != truncated {
            return Err(bad(
                "final_obs",
                format!("indices {indices:?} do not match the truncated steps {truncated:?} one to one, in order"),
            ));
        }
        if let Some((i, o)) = self.final_obs.iter().find(|(_, o)| o.len() != dim) {
            return Err(bad("final_obs", format!("observation at index {i} has {} values, expected {dim}", o.len())));
        }
        if let Some((i, _)) = self.final_obs.iter().find(|(_, o)| o.iter().any(|v| !v.is_finite())) {
            return Err(bad("final_obs", format!("observation at index {i} is not finite")));
        }
        let s = &self.obs_stats;
        if s.dim() != dim || s.m2.len() != dim {
            return Err(bad("obs_stats", format!("{} means and {} M2 values, expected {dim}", s.dim(), s.m2.len())));
        }
        let stats_ok = s.count == n as f64
            && s.mean.iter().all(|v| v.is_finite())
            && s.m2.iter().all(|v| v.is_finite() && *v >= 0.0);
        if !stats_ok {
            return Err(bad(
                "obs_stats",
                format!("count {} (expected {n}) or a mean/M2 value is not finite and non-negative", s.count),
            ));
        }
        for e in &self.episodes {
            if !e.episode_return.is_finite() || !e.mean_abs_rate_error_rad_s.is_finite() || e.length == 0 {
                return Err(bad("episodes", format!("episode statistics {e:?} are not usable")));
            }
        }
        Ok(())
    }
}

/// A policy version as actors receive it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicySnapshot {
    /// Monotonic version; chunks carry the version that produced them.
    pub version: u64,
    /// Flat policy parameters (see [`crate::nn`] for the layout).
    pub policy_params: Vec<f32>,
    /// Normaliser to apply to observations before the policy.
    pub obs_norm: ObsNormalizer,
}

#[cfg(test)]
mod tests {
    use super::*;

    const OBS_DIM: usize = crate::observation::BASE_OBS_DIM;

    fn valid() -> TrajectoryChunk {
        let (n, t) = (2, 3);
        let mut obs_stats = ObsStats::new(OBS_DIM);
        for _ in 0..n * t {
            obs_stats.push(&[0.5; OBS_DIM]);
        }
        TrajectoryChunk {
            actor_id: 0,
            policy_version: 0,
            num_envs: n,
            num_steps: t,
            obs_dim: OBS_DIM,
            obs: vec![0.1; n * t * OBS_DIM],
            actions: vec![0.5; n * t * ACT_DIM],
            logprobs: vec![1.0; n * t],
            rewards: vec![-0.1; n * t],
            terminated: vec![false; n * t],
            truncated: vec![false, true, false, false, true, false],
            next_obs: vec![0.0; n * OBS_DIM],
            final_obs: vec![(1, vec![0.2; OBS_DIM]), (4, vec![0.3; OBS_DIM])],
            obs_stats,
            episodes: vec![EpisodeStat { episode_return: -1.0, length: 2, mean_abs_rate_error_rad_s: 0.5 }],
            state_dim: 0,
            initial_states: Vec::new(),
        }
    }

    #[test]
    fn recurrent_states_must_be_whole_finite_segments() {
        // 2 envs x 3 steps: one segment of 3 steps, or three of 1.
        let with =
            |dim: usize, len: usize| TrajectoryChunk { state_dim: dim, initial_states: vec![0.25; len], ..valid() };
        for (dim, len) in [(4, 8), (4, 24), (1, 2)] {
            let c = with(dim, len);
            c.validate().expect("whole segments");
            assert_eq!(c.segments(), len / (2 * dim));
        }
        // Not whole, two segments of 1.5 steps, none, no width, too wide.
        for (dim, len) in [(4, 7), (4, 16), (4, 0), (0, 8), (crate::train::MAX_GRU_HIDDEN + 1, 0)] {
            assert!(with(dim, len).validate().is_err(), "{dim} x {len} accepted");
        }
        let mut c = with(4, 8);
        c.initial_states[5] = f32::NAN;
        assert!(c.validate().expect_err("NaN state").to_string().contains("initial_states"));
    }

    #[test]
    fn every_inconsistency_is_refused() {
        valid().validate().expect("valid");
        type Breaker = Box<dyn Fn(&mut TrajectoryChunk)>;
        let cases: Vec<(&str, Breaker)> = vec![
            ("empty", Box::new(|c| c.num_envs = 0)),
            (
                "short rewards",
                Box::new(|c| {
                    c.rewards.pop();
                }),
            ),
            ("NaN obs", Box::new(|c| c.obs[3] = f32::NAN)),
            ("both flags", Box::new(|c| c.terminated[1] = true)),
            ("duplicate final index", Box::new(|c| c.final_obs[1].0 = 1)),
            (
                "missing final obs",
                Box::new(|c| {
                    c.final_obs.pop();
                }),
            ),
            ("final obs of a live step", Box::new(|c| c.final_obs[0].0 = 0)),
            ("NaN final obs", Box::new(|c| c.final_obs[0].1[2] = f32::INFINITY)),
            (
                "short final obs",
                Box::new(|c| {
                    c.final_obs[1].1.pop();
                }),
            ),
            ("wider obs than its arrays", Box::new(|c| c.obs_dim = 8)),
            ("zero obs width", Box::new(|c| c.obs_dim = 0)),
            ("NaN stats", Box::new(|c| c.obs_stats.mean[0] = f64::NAN)),
            ("negative M2", Box::new(|c| c.obs_stats.m2[0] = -1.0)),
            ("wrong count", Box::new(|c| c.obs_stats.count = 5.0)),
            ("NaN episode", Box::new(|c| c.episodes[0].episode_return = f64::NAN)),
        ];
        for (name, break_it) in cases {
            let mut c = valid();
            break_it(&mut c);
            assert!(c.validate().is_err(), "{name} was accepted");
        }
    }
}
