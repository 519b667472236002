//! Conversions between wire messages and `eeac-common` domain types. Every
//! conversion from the wire checks sizes and shapes; the domain types'
//! own validation (finite values, consistency) runs after it.

use eeac_common::env::ACT_DIM;
use eeac_common::obs_norm::{ObsNormalizer, ObsStats};
use eeac_common::observation::MAX_OBS_DIM;
use eeac_common::rollout::{EpisodeStat, PolicySnapshot, TrajectoryChunk};
use eeac_common::train::MAX_GRU_HIDDEN;

use crate::v1;

/// A wire message that does not describe a valid domain value.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{field}: {reason}")]
pub struct WireError {
    /// The offending field.
    pub field: String,
    /// What is wrong.
    pub reason: String,
    /// Short machine-readable category for rejection counters
    /// (`bad_shape`, `non_finite`, ...).
    pub kind: &'static str,
}

impl WireError {
    /// A size, shape or layout error (`bad_shape`).
    pub fn shape(field: &str, reason: String) -> WireError {
        WireError { field: field.to_owned(), reason, kind: "bad_shape" }
    }

    /// A NaN or infinity where a finite number belongs (`non_finite`).
    pub fn non_finite(field: &str, reason: String) -> WireError {
        WireError { field: field.to_owned(), reason, kind: "non_finite" }
    }
}

/// Runs the chunk's own validation (finite values, consistency), as every
/// wire format must after decoding, and categorises its error.
pub fn validated(chunk: TrajectoryChunk) -> Result<TrajectoryChunk, WireError> {
    chunk.validate().map_err(|e| {
        let text = e.to_string();
        let kind = if text.contains("not finite") { "non_finite" } else { "bad_shape" };
        WireError { field: "chunk".into(), reason: text, kind }
    })?;
    Ok(chunk)
}

impl From<WireError> for tonic::Status {
    fn from(e: WireError) -> Self {
        tonic::Status::invalid_argument(e.to_string())
    }
}

/// A tensor of little-endian f32 values with `shape`.
pub fn tensor(values: &[f32], shape: &[usize]) -> v1::Tensor {
    let mut data = Vec::with_capacity(values.len() * 4);
    for v in values {
        data.extend_from_slice(&v.to_le_bytes());
    }
    v1::Tensor { shape: shape.iter().map(|d| *d as u64).collect(), data }
}

/// The values of `t`, which must have exactly `shape`.
pub fn values(field: &str, t: Option<&v1::Tensor>, shape: &[usize]) -> Result<Vec<f32>, WireError> {
    let t = t.ok_or_else(|| WireError::shape(field, "missing".into()))?;
    let want: Vec<u64> = shape.iter().map(|d| *d as u64).collect();
    if t.shape != want {
        return Err(WireError::shape(field, format!("shape {:?}, expected {:?}", t.shape, want)));
    }
    // The shape comes from the sender's counts: a product or byte count
    // that overflows is a refusal, not a wrapped length check.
    let n = shape
        .iter()
        .try_fold(1usize, |acc, d| acc.checked_mul(*d))
        .filter(|n| n.checked_mul(4).is_some())
        .ok_or_else(|| WireError::shape(field, format!("shape {want:?} is too large")))?;
    if t.data.len() != n * 4 {
        return Err(WireError::shape(field, format!("{} bytes for {n} f32 values", t.data.len())));
    }
    Ok(t.data.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect())
}

fn flags(field: &str, bytes: &[u8], n: usize) -> Result<Vec<bool>, WireError> {
    if bytes.len() != n {
        return Err(WireError::shape(field, format!("{} flags, expected {n}", bytes.len())));
    }
    bytes
        .iter()
        .map(|b| match b {
            0 => Ok(false),
            1 => Ok(true),
            other => Err(WireError::shape(field, format!("flag byte {other} is neither 0 nor 1"))),
        })
        .collect()
}

impl From<&ObsStats> for v1::ObsStats {
    fn from(s: &ObsStats) -> Self {
        v1::ObsStats { count: s.count, mean: s.mean.to_vec(), m2: s.m2.to_vec() }
    }
}

/// Statistics of observations of `obs_dim` values.
fn obs_stats(field: &str, s: Option<&v1::ObsStats>, obs_dim: usize) -> Result<ObsStats, WireError> {
    let s = s.ok_or_else(|| WireError::shape(field, "missing".into()))?;
    let arr = |name: &str, v: &[f64]| -> Result<Vec<f64>, WireError> {
        if v.len() == obs_dim {
            Ok(v.to_vec())
        } else {
            Err(WireError::shape(&format!("{field}.{name}"), format!("{} values, expected {obs_dim}", v.len())))
        }
    };
    let stats = ObsStats { count: s.count, mean: arr("mean", &s.mean)?, m2: arr("m2", &s.m2)? };
    let finite = stats.count.is_finite()
        && stats.count >= 0.0
        && stats.mean.iter().chain(&stats.m2).all(|v| v.is_finite())
        && stats.m2.iter().all(|v| *v >= 0.0);
    if !finite {
        return Err(WireError {
            field: field.to_owned(),
            reason: "non-finite or negative statistics".into(),
            kind: "non_finite",
        });
    }
    Ok(stats)
}

impl From<&TrajectoryChunk> for v1::TrajectoryChunk {
    fn from(c: &TrajectoryChunk) -> Self {
        let n = c.steps();
        let finals: Vec<f32> = c.final_obs.iter().flat_map(|(_, o)| o.iter().copied()).collect();
        v1::TrajectoryChunk {
            actor_id: c.actor_id,
            policy_version: c.policy_version,
            num_envs: c.num_envs as u32,
            num_steps: c.num_steps as u32,
            obs: Some(tensor(&c.obs, &[n, c.obs_dim])),
            actions: Some(tensor(&c.actions, &[n, ACT_DIM])),
            logprobs: Some(tensor(&c.logprobs, &[n])),
            rewards: Some(tensor(&c.rewards, &[n])),
            terminated: c.terminated.iter().map(|b| u8::from(*b)).collect(),
            truncated: c.truncated.iter().map(|b| u8::from(*b)).collect(),
            next_obs: Some(tensor(&c.next_obs, &[c.num_envs, c.obs_dim])),
            final_obs_index: c.final_obs.iter().map(|(i, _)| *i).collect(),
            final_obs: Some(tensor(&finals, &[c.final_obs.len(), c.obs_dim])),
            obs_stats: Some((&c.obs_stats).into()),
            episodes: c
                .episodes
                .iter()
                .map(|e| v1::EpisodeStat {
                    episode_return: e.episode_return,
                    length: e.length,
                    mean_abs_rate_error_rad_s: e.mean_abs_rate_error_rad_s,
                })
                .collect(),
            state_dim: c.state_dim as u32,
            initial_states: (c.state_dim > 0)
                .then(|| tensor(&c.initial_states, &[c.segments(), c.num_envs, c.state_dim])),
        }
    }
}

impl TryFrom<v1::TrajectoryChunk> for TrajectoryChunk {
    type Error = WireError;

    fn try_from(m: v1::TrajectoryChunk) -> Result<Self, WireError> {
        let (envs, steps) = (m.num_envs as usize, m.num_steps as usize);
        if envs == 0 || steps == 0 {
            return Err(WireError::shape("num_envs/num_steps", format!("{envs} x {steps} is empty")));
        }
        let n = envs.checked_mul(steps).ok_or_else(|| WireError::shape("num_envs", "overflow".into()))?;
        // The observation width is the `obs` tensor's inner dimension; the
        // learner checks that it is the run's.
        let obs_dim = m.obs.as_ref().and_then(|t| t.shape.get(1)).map_or(0, |d| *d as usize);
        if obs_dim == 0 || obs_dim > MAX_OBS_DIM {
            return Err(WireError::shape("obs", format!("observation width {obs_dim}, expected 1 to {MAX_OBS_DIM}")));
        }
        let finals = m.final_obs_index.len();
        let final_values = values("final_obs", m.final_obs.as_ref(), &[finals, obs_dim])?;
        let state_dim = m.state_dim as usize;
        let initial_states = match (state_dim, m.initial_states.as_ref()) {
            (0, None) => Vec::new(),
            (0, Some(_)) => {
                return Err(WireError::shape("initial_states", "present without a state_dim".into()));
            }
            (_, t) => {
                // The segment count is the sender's: the shape must be
                // [segments, num_envs, state_dim] for some segments.
                let segments = t.and_then(|t| t.shape.first()).copied().unwrap_or(0) as usize;
                values("initial_states", t, &[segments, envs, state_dim])?
            }
        };
        let chunk = TrajectoryChunk {
            actor_id: m.actor_id,
            policy_version: m.policy_version,
            num_envs: envs,
            num_steps: steps,
            obs_dim,
            obs: values("obs", m.obs.as_ref(), &[n, obs_dim])?,
            actions: values("actions", m.actions.as_ref(), &[n, ACT_DIM])?,
            logprobs: values("logprobs", m.logprobs.as_ref(), &[n])?,
            rewards: values("rewards", m.rewards.as_ref(), &[n])?,
            terminated: flags("terminated", &m.terminated, n)?,
            truncated: flags("truncated", &m.truncated, n)?,
            next_obs: values("next_obs", m.next_obs.as_ref(), &[envs, obs_dim])?,
            final_obs: m
                .final_obs_index
                .iter()
                .zip(final_values.chunks_exact(obs_dim))
                .map(|(i, o)| (*i, o.to_vec()))
                .collect(),
            obs_stats: obs_stats("obs_stats", m.obs_stats.as_ref(), obs_dim)?,
            episodes: m
                .episodes
                .iter()
                .map(|e| EpisodeStat {
                    episode_return: e.episode_return,
                    length: e.length,
                    mean_abs_rate_error_rad_s: e.mean_abs_rate_error_rad_s,
                })
                .collect(),
            state_dim,
            initial_states,
        };
        validated(chunk)
    }
}

impl From<&PolicySnapshot> for v1::PolicyParameters {
    fn from(s: &PolicySnapshot) -> Self {
        v1::PolicyParameters {
            version: s.version,
            policy: Some(tensor(&s.policy_params, &[s.policy_params.len()])),
            obs_norm: Some(v1::ObsNormalizer { enabled: s.obs_norm.enabled, stats: Some((&s.obs_norm.stats).into()) }),
        }
    }
}

impl TryFrom<&v1::PolicyParameters> for PolicySnapshot {
    type Error = WireError;

    fn try_from(m: &v1::PolicyParameters) -> Result<Self, WireError> {
        // Any observation width a configuration allows; the actor checks the
        // length against its own policy when it installs the parameters.
        let n = m.policy.as_ref().and_then(|t| t.shape.first()).map_or(0, |d| *d as usize);
        let norm = m.obs_norm.as_ref().ok_or_else(|| WireError::shape("obs_norm", "missing".into()))?;
        // A feed-forward policy's length gives its width; a recurrent one's
        // must fit the normaliser's width with some GRU.
        let width = norm.stats.as_ref().map_or(0, |s| s.mean.len());
        let recurrent = (1..=MAX_OBS_DIM).contains(&width)
            && (1..=MAX_GRU_HIDDEN).any(|h| eeac_common::nn::recurrent_policy_num_params(width, h) == n);
        let obs_dim = eeac_common::nn::obs_dim_of_policy(n).or(recurrent.then_some(width)).ok_or_else(|| {
            WireError::shape(
                "policy",
                format!(
                    "{n} parameters fit no policy of 1 to {MAX_OBS_DIM} inputs, feed-forward or with a GRU of 1 to \
                     {MAX_GRU_HIDDEN} units"
                ),
            )
        })?;
        let policy_params = values("policy", m.policy.as_ref(), &[n])?;
        if policy_params.iter().any(|v| !v.is_finite()) {
            return Err(WireError::non_finite("policy", "non-finite parameter".into()));
        }
        Ok(PolicySnapshot {
            version: m.version,
            policy_params,
            obs_norm: ObsNormalizer {
                enabled: norm.enabled,
                stats: obs_stats("obs_norm.stats", norm.stats.as_ref(), obs_dim)?,
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const OBS_DIM: usize = eeac_common::observation::BASE_OBS_DIM;

    fn chunk() -> TrajectoryChunk {
        let (n, t) = (2, 3);
        let mut stats = ObsStats::new(OBS_DIM);
        for _ in 0..n * t {
            stats.push(&[0.5; OBS_DIM]);
        }
        TrajectoryChunk {
            actor_id: 4,
            policy_version: 7,
            num_envs: n,
            num_steps: t,
            obs_dim: OBS_DIM,
            obs: (0..n * t * OBS_DIM).map(|k| k as f32 * 0.1).collect(),
            actions: (0..n * t * ACT_DIM).map(|k| k as f32 * 0.01).collect(),
            logprobs: vec![-1.5; n * t],
            rewards: vec![-0.25; n * t],
            terminated: vec![false; n * t],
            truncated: vec![false, false, false, false, true, false],
            next_obs: vec![0.3; n * OBS_DIM],
            final_obs: vec![(4, vec![0.9; OBS_DIM])],
            obs_stats: stats,
            episodes: vec![EpisodeStat { episode_return: -3.0, length: 3, mean_abs_rate_error_rad_s: 0.4 }],
            state_dim: 0,
            initial_states: Vec::new(),
        }
    }

    /// [`chunk`] of a recurrent policy with 5 state values, three segments
    /// of one step each.
    fn recurrent_chunk() -> TrajectoryChunk {
        TrajectoryChunk { state_dim: 5, initial_states: (0..3 * 2 * 5).map(|k| k as f32 * -0.125).collect(), ..chunk() }
    }

    #[test]
    fn a_recurrent_chunk_round_trips_with_its_states() {
        let c = recurrent_chunk();
        let wire = v1::TrajectoryChunk::from(&c);
        assert_eq!(wire.initial_states.as_ref().expect("states").shape, vec![3, 2, 5]);
        assert_eq!(TrajectoryChunk::try_from(wire).expect("valid"), c);
        // A feed-forward chunk sends none.
        assert!(v1::TrajectoryChunk::from(&chunk()).initial_states.is_none());
        // States without a width, a width without states, a shape that is
        // not [segments, envs, width], a NaN: each refused, naming the field.
        let mut wire = v1::TrajectoryChunk::from(&c);
        wire.state_dim = 0;
        assert!(TrajectoryChunk::try_from(wire).expect_err("no width").to_string().contains("initial_states"));
        let mut wire = v1::TrajectoryChunk::from(&c);
        wire.initial_states = None;
        assert!(TrajectoryChunk::try_from(wire).expect_err("no states").to_string().contains("initial_states"));
        let mut wire = v1::TrajectoryChunk::from(&c);
        wire.initial_states.as_mut().expect("states").shape = vec![3, 5, 2];
        assert!(TrajectoryChunk::try_from(wire).expect_err("bad shape").to_string().contains("initial_states"));
        let mut wire = v1::TrajectoryChunk::from(&c);
        wire.state_dim = 4;
        assert!(TrajectoryChunk::try_from(wire).expect_err("wrong width").to_string().contains("initial_states"));
        let mut bad = c.clone();
        bad.initial_states[7] = f32::INFINITY;
        let err = TrajectoryChunk::try_from(v1::TrajectoryChunk::from(&bad)).expect_err("infinite state");
        assert!(err.to_string().contains("initial_states"), "{err}");
    }

    #[test]
    fn a_recurrent_snapshot_round_trips() {
        let mut config = eeac_common::Config::default();
        config.ppo.recurrent = eeac_common::train::Recurrent::Gru;
        config.ppo.gru_hidden = 12;
        let s = eeac_common::agent::Agent::new(&config).snapshot(3);
        let wire = v1::PolicyParameters::from(&s);
        assert_eq!(PolicySnapshot::try_from(&wire).expect("valid"), s);
        let mut off = wire;
        let n = s.policy_params.len() + 1;
        off.policy = Some(tensor(&vec![0.0; n], &[n]));
        assert!(PolicySnapshot::try_from(&off).is_err(), "a length no GRU gives");
    }

    #[test]
    fn chunk_round_trips_exactly() {
        let c = chunk();
        let wire = v1::TrajectoryChunk::from(&c);
        assert_eq!(TrajectoryChunk::try_from(wire).expect("valid"), c);
    }

    #[test]
    fn malformed_chunks_are_refused_with_the_field_named() {
        let mut wire = v1::TrajectoryChunk::from(&chunk());
        wire.obs.as_mut().expect("obs").data.pop();
        assert!(TrajectoryChunk::try_from(wire).expect_err("short").to_string().contains("obs"));

        let mut wire = v1::TrajectoryChunk::from(&chunk());
        wire.actions.as_mut().expect("actions").shape = vec![6, 3];
        assert!(TrajectoryChunk::try_from(wire).expect_err("bad shape").to_string().contains("actions"));

        let mut wire = v1::TrajectoryChunk::from(&chunk());
        wire.rewards = Some(tensor(&[f32::NAN, 0.0, 0.0, 0.0, 0.0, 0.0], &[6]));
        let err = TrajectoryChunk::try_from(wire).expect_err("NaN");
        assert_eq!(err.kind, "non_finite");

        let mut wire = v1::TrajectoryChunk::from(&chunk());
        wire.truncated[0] = 2;
        assert!(TrajectoryChunk::try_from(wire).expect_err("bad flag").to_string().contains("truncated"));

        let mut wire = v1::TrajectoryChunk::from(&chunk());
        wire.final_obs_index = vec![0];
        assert!(TrajectoryChunk::try_from(wire).is_err(), "final obs must point at a truncated step");

        let mut wire = v1::TrajectoryChunk::from(&chunk());
        wire.num_envs = 0;
        assert!(TrajectoryChunk::try_from(wire).is_err());

        let mut wire = v1::TrajectoryChunk::from(&chunk());
        wire.obs_stats.as_mut().expect("stats").mean.pop();
        assert!(TrajectoryChunk::try_from(wire).expect_err("stats").to_string().contains("obs_stats.mean"));
    }

    #[test]
    fn snapshot_round_trips_and_bad_parameters_are_refused() {
        let config = eeac_common::Config::default();
        let s = eeac_common::agent::Agent::new(&config).snapshot(3);
        let wire = v1::PolicyParameters::from(&s);
        assert_eq!(PolicySnapshot::try_from(&wire).expect("valid"), s);
        let mut short = wire.clone();
        short.policy = Some(tensor(&[0.0; 10], &[10]));
        assert!(PolicySnapshot::try_from(&short).is_err());
        let mut nan = wire;
        let mut p = s.policy_params.clone();
        p[0] = f32::INFINITY;
        nan.policy = Some(tensor(&p, &[p.len()]));
        assert!(PolicySnapshot::try_from(&nan).is_err());
    }
}

#[cfg(test)]
mod hostile_sizes {
    use super::*;

    /// Counts whose products overflow `usize` (2³² − 1 environments and
    /// steps, a tensor claiming that many rows) are refused, not a panic or
    /// a wrapped length check.
    #[test]
    fn overflowing_tensor_sizes_are_refused() {
        let big = u32::MAX;
        let n = u64::from(big) * u64::from(big);
        for dim in [1u64, 7] {
            let m = v1::TrajectoryChunk {
                num_envs: big,
                num_steps: big,
                obs: Some(v1::Tensor { shape: vec![n, dim], data: vec![0; 16] }),
                final_obs: Some(v1::Tensor { shape: vec![0, dim], data: vec![] }),
                ..Default::default()
            };
            let e = TrajectoryChunk::try_from(m).expect_err("refused");
            assert_eq!(e.field, "obs", "{e:?}");
            assert!(e.reason.contains("too large"), "{e:?}");
        }
        let e = values("t", Some(&v1::Tensor { shape: vec![u64::MAX / 2], data: vec![] }), &[usize::MAX / 2])
            .expect_err("refused");
        assert!(e.reason.contains("too large"), "{e:?}");
    }
}
