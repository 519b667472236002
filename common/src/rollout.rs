//! What actors and the learner exchange: trajectory chunks one way, policy
//! snapshots the other. Transport-neutral domain types; the wire formats
//! (channels, gRPC, shared memory) convert to and from these.

use serde::{Deserialize, Serialize};

use crate::env::{ACT_DIM, OBS_DIM};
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
    /// Observation before each step, normalised, `[t][e][OBS_DIM]`.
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
    /// Normalised observation after the last step, `[e][OBS_DIM]`.
    pub next_obs: Vec<f32>,
    /// Normalised last observation of every truncated step: `(t * num_envs
    /// + e, obs)`, for the bootstrap value.
    pub final_obs: Vec<(u32, [f32; OBS_DIM])>,
    /// Summary of the raw observations of the chunk.
    pub obs_stats: ObsStats,
    /// Episodes that ended inside the chunk.
    pub episodes: Vec<EpisodeStat>,
}

impl TrajectoryChunk {
    /// Environment steps in the chunk.
    pub fn steps(&self) -> usize {
        self.num_envs * self.num_steps
    }

    /// Checks shapes and values: every array has its length, every number is
    /// finite, final observations point at truncated steps.
    pub fn validate(&self) -> Result<()> {
        let n = self.steps();
        let bad = |what: &str, detail: String| Error::InvalidChunk { what: what.to_owned(), detail };
        let expect = |what: &str, got: usize, want: usize| {
            if got == want { Ok(()) } else { Err(bad(what, format!("length {got}, expected {want}"))) }
        };
        expect("obs", self.obs.len(), n * OBS_DIM)?;
        expect("actions", self.actions.len(), n * ACT_DIM)?;
        expect("logprobs", self.logprobs.len(), n)?;
        expect("rewards", self.rewards.len(), n)?;
        expect("terminated", self.terminated.len(), n)?;
        expect("truncated", self.truncated.len(), n)?;
        expect("next_obs", self.next_obs.len(), self.num_envs * OBS_DIM)?;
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
        for (index, obs) in &self.final_obs {
            let i = *index as usize;
            if i >= n || !self.truncated[i] {
                return Err(bad("final_obs", format!("index {i} is not a truncated step")));
            }
            if obs.iter().any(|v| !v.is_finite()) {
                return Err(bad("final_obs", format!("observation at index {i} is not finite")));
            }
        }
        let truncations = self.truncated.iter().filter(|t| **t).count();
        if truncations != self.final_obs.len() {
            return Err(bad(
                "final_obs",
                format!("{} entries for {truncations} truncated steps", self.final_obs.len()),
            ));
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
