//! The fixed layouts of the two shared-memory payloads, and their
//! conversions to and from the domain types.
//!
//! **Trajectory chunk**: a [`ChunkHeader`] (iceoryx2 user header) and a
//! slice of `f32` words, in this order (`n = num_envs * num_steps`,
//! `k` truncated steps, `m` finished episodes):
//!
//! | section | words | content |
//! |---|---|---|
//! | obs | `n * d` | normalised observations, time-major (`d = obs_dim`: 7 plus the run's `[obs]` extensions) |
//! | actions | `n * 4` | sampled actions |
//! | logprobs | `n` | |
//! | rewards | `n` | |
//! | flags | `n` | `0.0` running, `1.0` terminated, `2.0` truncated |
//! | next_obs | `num_envs * d` | |
//! | final index | `k` | `u32` step indices, stored as the word's bits |
//! | final obs | `k * d` | |
//! | episodes | `m * 5` | return (f64: low word, high word), length (u32 bits), rate error (f64: low, high) |
//! | initial states | `s * num_envs * h` | a recurrent policy's state at the start of each of `s` training segments (`h = state_dim`; none for a feed-forward policy) |
//!
//! Integers and `f64`s are carried bit for bit (`f32::from_bits`), so a
//! round trip is exact. The big arrays are plain `f32` runs: writing them is
//! a `memcpy`, and so is reading them out.
//!
//! **Policy parameters**: one fixed-size [`ParamsMessage`], sized for the
//! widest observation and the widest recurrent policy a configuration
//! allows ([`MAX_OBS_DIM`], [`MAX_POLICY_NUM_PARAMS`]); its `obs_dim` and
//! `num_params` say how much of each array is in use.
//!
//! Decoding trusts nothing: every length is computed from the header and
//! must match the slice exactly, flags must be one of the three values,
//! and the chunk's own validation (finite values, final observations that
//! match the truncated steps, statistics) runs last. Errors are
//! [`WireError`]s with the same categories as on the gRPC edge.

use eeac_common::env::ACT_DIM;
use eeac_common::nn::{MAX_GRU_HIDDEN, MAX_POLICY_NUM_PARAMS, policy_num_params, recurrent_policy_num_params};
use eeac_common::obs_norm::{ObsNormalizer, ObsStats};
use eeac_common::observation::MAX_OBS_DIM;
use eeac_common::rollout::{EpisodeStat, PolicySnapshot, TrajectoryChunk};
use eeac_proto::convert::{WireError, validated};
use iceoryx2::prelude::ZeroCopySend;

/// Layout revision, first field of both headers; a reader refuses any other.
pub const LAYOUT_VERSION: u32 = 3;
/// Words per finished episode.
const EPISODE_WORDS: usize = 5;

/// Fixed part of a trajectory chunk (the iceoryx2 user header).
#[derive(Clone, Copy, Debug, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("eeac.shm.v4.ChunkHeader")]
pub struct ChunkHeader {
    /// [`LAYOUT_VERSION`].
    pub layout_version: u32,
    /// Sender.
    pub actor_id: u32,
    /// Policy version that chose the actions.
    pub policy_version: u64,
    /// The sender's count of chunks sent before this one (gaps are chunks
    /// that were overwritten unread).
    pub seq: u64,
    /// Environments per step.
    pub num_envs: u32,
    /// Steps per environment.
    pub num_steps: u32,
    /// Truncated steps (final observations).
    pub num_final: u32,
    /// Episodes that ended in the chunk.
    pub num_episodes: u32,
    /// Values per observation (the first `obs_dim` of `obs_mean`/`obs_m2`
    /// are in use, the rest are zero).
    pub obs_dim: u32,
    /// Values of a recurrent policy's state per environment (0: a
    /// feed-forward policy).
    pub state_dim: u32,
    /// Training segments per environment whose initial states follow the
    /// episodes (0 for a feed-forward policy).
    pub num_segments: u32,
    /// Explicit padding (kept zero).
    pub reserved: u32,
    /// Observation statistics: count.
    pub obs_count: f64,
    /// Observation statistics: mean per component.
    pub obs_mean: [f64; MAX_OBS_DIM],
    /// Observation statistics: M2 per component.
    pub obs_m2: [f64; MAX_OBS_DIM],
}

impl Default for ChunkHeader {
    fn default() -> Self {
        ChunkHeader {
            layout_version: LAYOUT_VERSION,
            actor_id: 0,
            policy_version: 0,
            seq: 0,
            num_envs: 0,
            num_steps: 0,
            num_final: 0,
            num_episodes: 0,
            obs_dim: 0,
            state_dim: 0,
            num_segments: 0,
            reserved: 0,
            obs_count: 0.0,
            obs_mean: [0.0; MAX_OBS_DIM],
            obs_m2: [0.0; MAX_OBS_DIM],
        }
    }
}

impl ChunkHeader {
    /// Words of the payload slice this header describes (`None` when the
    /// counts overflow).
    pub fn payload_words(&self) -> Option<usize> {
        payload_words(
            self.obs_dim as usize,
            self.num_envs as usize,
            self.num_steps as usize,
            self.num_final as usize,
            self.num_episodes as usize,
        )?
        .checked_add(
            (self.num_segments as usize).checked_mul(self.num_envs as usize)?.checked_mul(self.state_dim as usize)?,
        )
    }
}

/// Payload words of a chunk with these counts, for observations of
/// `obs_dim` values, before any initial states.
pub fn payload_words(
    obs_dim: usize,
    num_envs: usize,
    num_steps: usize,
    num_final: usize,
    num_episodes: usize,
) -> Option<usize> {
    let n = num_envs.checked_mul(num_steps)?;
    let per_step = obs_dim + ACT_DIM + 3;
    n.checked_mul(per_step)?
        .checked_add(num_envs.checked_mul(obs_dim)?)?
        .checked_add(num_final.checked_mul(1 + obs_dim)?)?
        .checked_add(num_episodes.checked_mul(EPISODE_WORDS)?)
}

/// The first `dim` values of `stats`' arrays as a fixed-size header array.
fn padded(values: &[f64]) -> [f64; MAX_OBS_DIM] {
    let mut out = [0.0; MAX_OBS_DIM];
    let n = values.len().min(MAX_OBS_DIM);
    out[..n].copy_from_slice(&values[..n]);
    out
}

/// Checks an observation width read from shared memory.
fn obs_dim(field: &str, dim: u32) -> Result<usize, WireError> {
    let dim = dim as usize;
    if dim == 0 || dim > MAX_OBS_DIM {
        return Err(WireError::shape(field, format!("observation width {dim}, expected 1 to {MAX_OBS_DIM}")));
    }
    Ok(dim)
}

/// The policy parameters and normaliser of one version (fixed size).
#[derive(Clone, Copy, Debug, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("eeac.shm.v4.ParamsMessage")]
pub struct ParamsMessage {
    /// [`LAYOUT_VERSION`].
    pub layout_version: u32,
    /// 1 when training is over (the parameters are the final ones); actors
    /// then stop.
    pub finished: u32,
    /// Monotonic version.
    pub version: u64,
    /// 1 when observations are normalised.
    pub norm_enabled: u32,
    /// Values per observation: the first `obs_dim` normaliser values are
    /// in use.
    pub obs_dim: u32,
    /// Policy values in use: `policy_num_params(obs_dim)` for a
    /// feed-forward policy, `recurrent_policy_num_params(obs_dim, h)` for
    /// one with a GRU of `h` units.
    pub num_params: u32,
    /// Explicit padding (kept zero).
    pub reserved: u32,
    /// Normaliser statistics: count.
    pub norm_count: f64,
    /// Normaliser statistics: mean.
    pub norm_mean: [f64; MAX_OBS_DIM],
    /// Normaliser statistics: M2.
    pub norm_m2: [f64; MAX_OBS_DIM],
    /// Flat policy parameters (layout of `eeac_common::nn`), zero-padded.
    pub policy: [f32; MAX_POLICY_NUM_PARAMS],
}

impl ParamsMessage {
    /// The message for `snapshot`.
    pub fn new(snapshot: &PolicySnapshot, finished: bool) -> ParamsMessage {
        let mut policy = [0.0; MAX_POLICY_NUM_PARAMS];
        let n = snapshot.policy_params.len().min(MAX_POLICY_NUM_PARAMS);
        policy[..n].copy_from_slice(&snapshot.policy_params[..n]);
        let stats = &snapshot.obs_norm.stats;
        ParamsMessage {
            layout_version: LAYOUT_VERSION,
            finished: u32::from(finished),
            version: snapshot.version,
            norm_enabled: u32::from(snapshot.obs_norm.enabled),
            obs_dim: stats.dim() as u32,
            num_params: n as u32,
            reserved: 0,
            norm_count: stats.count,
            norm_mean: padded(&stats.mean),
            norm_m2: padded(&stats.m2),
            policy,
        }
    }

    /// The snapshot it carries, checked: layout version, flags, finite
    /// parameters and statistics.
    pub fn snapshot(&self) -> Result<PolicySnapshot, WireError> {
        if self.layout_version != LAYOUT_VERSION {
            return Err(WireError::shape(
                "layout_version",
                format!("{}, this build reads {LAYOUT_VERSION}", self.layout_version),
            ));
        }
        if self.norm_enabled > 1 || self.finished > 1 {
            return Err(WireError::shape("flags", format!("{} / {}", self.norm_enabled, self.finished)));
        }
        let dim = obs_dim("obs_dim", self.obs_dim)?;
        let n = self.num_params as usize;
        let fits =
            n == policy_num_params(dim) || (1..=MAX_GRU_HIDDEN).any(|h| recurrent_policy_num_params(dim, h) == n);
        if !fits || n > MAX_POLICY_NUM_PARAMS {
            return Err(WireError::shape(
                "num_params",
                format!(
                    "{n} parameters fit no policy of {dim} inputs, feed-forward or with a GRU of 1 to {MAX_GRU_HIDDEN} units"
                ),
            ));
        }
        let policy = &self.policy[..n];
        if policy.iter().any(|v| !v.is_finite()) {
            return Err(WireError::non_finite("policy", "non-finite parameter".into()));
        }
        let stats =
            ObsStats { count: self.norm_count, mean: self.norm_mean[..dim].to_vec(), m2: self.norm_m2[..dim].to_vec() };
        let finite = stats.count.is_finite()
            && stats.count >= 0.0
            && stats.mean.iter().all(|v| v.is_finite())
            && stats.m2.iter().all(|v| v.is_finite() && *v >= 0.0);
        if !finite {
            return Err(WireError::non_finite("obs_norm", "non-finite or negative statistics".into()));
        }
        Ok(PolicySnapshot {
            version: self.version,
            policy_params: policy.to_vec(),
            obs_norm: ObsNormalizer { enabled: self.norm_enabled == 1, stats },
        })
    }
}

/// Flag words.
const RUNNING: f32 = 0.0;
const TERMINATED: f32 = 1.0;
const TRUNCATED: f32 = 2.0;

fn split(v: f64) -> [f32; 2] {
    let bits = v.to_bits();
    [f32::from_bits(bits as u32), f32::from_bits((bits >> 32) as u32)]
}

fn join(lo: f32, hi: f32) -> f64 {
    f64::from_bits(u64::from(lo.to_bits()) | (u64::from(hi.to_bits()) << 32))
}

/// Header and payload words of `chunk`; the words are written into `out`
/// (cleared first, so one buffer serves every chunk without allocating).
pub fn encode(chunk: &TrajectoryChunk, out: &mut Vec<f32>) -> ChunkHeader {
    out.clear();
    out.extend_from_slice(&chunk.obs);
    out.extend_from_slice(&chunk.actions);
    out.extend_from_slice(&chunk.logprobs);
    out.extend_from_slice(&chunk.rewards);
    out.extend(chunk.terminated.iter().zip(&chunk.truncated).map(|(&term, &trunc)| {
        if term {
            TERMINATED
        } else if trunc {
            TRUNCATED
        } else {
            RUNNING
        }
    }));
    out.extend_from_slice(&chunk.next_obs);
    out.extend(chunk.final_obs.iter().map(|(i, _)| f32::from_bits(*i)));
    for (_, o) in &chunk.final_obs {
        out.extend_from_slice(o);
    }
    for e in &chunk.episodes {
        out.extend_from_slice(&split(e.episode_return));
        out.push(f32::from_bits(e.length));
        out.extend_from_slice(&split(e.mean_abs_rate_error_rad_s));
    }
    out.extend_from_slice(&chunk.initial_states);
    ChunkHeader {
        layout_version: LAYOUT_VERSION,
        actor_id: chunk.actor_id,
        policy_version: chunk.policy_version,
        seq: 0,
        num_envs: chunk.num_envs as u32,
        num_steps: chunk.num_steps as u32,
        num_final: chunk.final_obs.len() as u32,
        num_episodes: chunk.episodes.len() as u32,
        obs_dim: chunk.obs_dim as u32,
        state_dim: chunk.state_dim as u32,
        num_segments: chunk.segments() as u32,
        reserved: 0,
        obs_count: chunk.obs_stats.count,
        obs_mean: padded(&chunk.obs_stats.mean),
        obs_m2: padded(&chunk.obs_stats.m2),
    }
}

/// The chunk described by `header` and `words`, checked (see the module
/// docs).
pub fn decode(header: &ChunkHeader, words: &[f32]) -> Result<TrajectoryChunk, WireError> {
    if header.layout_version != LAYOUT_VERSION {
        return Err(WireError::shape(
            "layout_version",
            format!("{}, this build reads {LAYOUT_VERSION}", header.layout_version),
        ));
    }
    let dim = obs_dim("obs_dim", header.obs_dim)?;
    let (envs, steps) = (header.num_envs as usize, header.num_steps as usize);
    if envs == 0 || steps == 0 {
        return Err(WireError::shape("num_envs/num_steps", format!("{envs} x {steps} is empty")));
    }
    let want = header.payload_words().ok_or_else(|| WireError::shape("header", "counts overflow".into()))?;
    if words.len() != want {
        return Err(WireError::shape("payload", format!("{} words; the header describes {want}", words.len())));
    }
    let n = envs * steps;
    let (k, m) = (header.num_final as usize, header.num_episodes as usize);
    if k > n || m > n {
        return Err(WireError::shape("header", format!("{k} final observations and {m} episodes in {n} steps")));
    }
    let (segments, state_dim) = (header.num_segments as usize, header.state_dim as usize);
    if (segments == 0) != (state_dim == 0) || segments > steps || state_dim > MAX_GRU_HIDDEN {
        return Err(WireError::shape(
            "initial_states",
            format!("{segments} segments of a {state_dim}-value state in {steps} steps"),
        ));
    }
    let mut rest = words;
    let mut take = |len: usize| {
        let (head, tail) = rest.split_at(len);
        rest = tail;
        head
    };
    let obs = take(n * dim).to_vec();
    let actions = take(n * ACT_DIM).to_vec();
    let logprobs = take(n).to_vec();
    let rewards = take(n).to_vec();
    let flags = take(n);
    if let Some(i) = flags.iter().position(|f| ![RUNNING, TERMINATED, TRUNCATED].contains(f)) {
        return Err(WireError::shape("flags", format!("word {} at step {i} is not 0, 1 or 2", flags[i])));
    }
    let next_obs = take(envs * dim).to_vec();
    let index = take(k);
    let final_values = take(k * dim);
    let final_obs = index.iter().zip(final_values.chunks_exact(dim)).map(|(i, o)| (i.to_bits(), o.to_vec())).collect();
    let episodes = take(m * EPISODE_WORDS)
        .chunks_exact(EPISODE_WORDS)
        .map(|w| EpisodeStat {
            episode_return: join(w[0], w[1]),
            length: w[2].to_bits(),
            mean_abs_rate_error_rad_s: join(w[3], w[4]),
        })
        .collect();
    validated(TrajectoryChunk {
        actor_id: header.actor_id,
        policy_version: header.policy_version,
        num_envs: envs,
        num_steps: steps,
        obs_dim: dim,
        obs,
        actions,
        logprobs,
        rewards,
        terminated: flags.iter().map(|f| *f == TERMINATED).collect(),
        truncated: flags.iter().map(|f| *f == TRUNCATED).collect(),
        next_obs,
        final_obs,
        obs_stats: ObsStats {
            count: header.obs_count,
            mean: header.obs_mean[..dim].to_vec(),
            m2: header.obs_m2[..dim].to_vec(),
        },
        episodes,
        state_dim: header.state_dim as usize,
        initial_states: take(segments * envs * state_dim).to_vec(),
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use eeac_common::nn::POLICY_NUM_PARAMS;

    /// The paper's observation width.
    const OBS_DIM: usize = eeac_common::observation::BASE_OBS_DIM;

    /// A valid chunk with truncations, a termination and two episodes, and
    /// values whose bits matter (negative zero, tiny and large numbers).
    pub(crate) fn chunk() -> TrajectoryChunk {
        let (e, t) = (3, 4);
        let n = e * t;
        let mut stats = ObsStats::new(OBS_DIM);
        for k in 0..n {
            stats.push(&[k as f32 * 0.25; OBS_DIM]);
        }
        let mut truncated = vec![false; n];
        let mut terminated = vec![false; n];
        truncated[4] = true;
        truncated[10] = true;
        terminated[7] = true;
        TrajectoryChunk {
            actor_id: 5,
            policy_version: 9,
            num_envs: e,
            num_steps: t,
            obs_dim: OBS_DIM,
            obs: (0..n * OBS_DIM).map(|k| (k as f32 - 20.0) * 0.37).collect(),
            actions: (0..n * ACT_DIM).map(|k| if k == 3 { -0.0 } else { k as f32 * 1e-30 }).collect(),
            logprobs: (0..n).map(|k| -(k as f32) * 1.5).collect(),
            rewards: (0..n).map(|k| -(k as f32) * 3e7).collect(),
            terminated,
            truncated,
            next_obs: (0..e * OBS_DIM).map(|k| k as f32 * 0.5).collect(),
            final_obs: vec![(4, vec![1.25; OBS_DIM]), (10, vec![-2.5; OBS_DIM])],
            obs_stats: stats,
            episodes: vec![
                EpisodeStat { episode_return: -123.456_789_012_345, length: 1000, mean_abs_rate_error_rad_s: 0.1 },
                EpisodeStat { episode_return: f64::MIN_POSITIVE, length: 1, mean_abs_rate_error_rad_s: 1e300 },
            ],
            state_dim: 0,
            initial_states: Vec::new(),
        }
    }

    fn bits(v: &[f32]) -> Vec<u32> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    #[test]
    fn a_chunk_survives_the_round_trip_bit_for_bit() {
        let c = chunk();
        let mut words = Vec::new();
        let header = encode(&c, &mut words);
        assert_eq!(words.len(), header.payload_words().expect("small counts"));
        assert_eq!(words.len(), c.steps() * 14 + 3 * 7 + 2 * 8 + 2 * 5);
        let back = decode(&header, &words).expect("valid");
        assert!(back == c);
        assert_eq!(bits(&back.actions), bits(&c.actions), "negative zero and subnormals keep their bits");
        for (a, b) in back.episodes.iter().zip(&c.episodes) {
            assert_eq!(a.episode_return.to_bits(), b.episode_return.to_bits());
            assert_eq!(a.mean_abs_rate_error_rad_s.to_bits(), b.mean_abs_rate_error_rad_s.to_bits());
        }
    }

    #[test]
    fn the_encoder_reuses_its_buffer() {
        let mut words = vec![7.0; 3];
        encode(&chunk(), &mut words);
        let first = words.clone();
        encode(&chunk(), &mut words);
        assert_eq!(bits(&words), bits(&first));
    }

    #[test]
    fn malformed_payloads_are_refused_with_their_category() {
        let c = chunk();
        let mut words = Vec::new();
        let header = encode(&c, &mut words);
        let n = c.steps();
        let flags_at = n * (OBS_DIM + ACT_DIM + 2);
        let cases: Vec<(&str, ChunkHeader, Vec<f32>, &str)> = vec![
            ("short payload", header, words[..words.len() - 1].to_vec(), "bad_shape"),
            ("long payload", header, [words.clone(), vec![0.0]].concat(), "bad_shape"),
            ("wrong layout", ChunkHeader { layout_version: 1, ..header }, words.clone(), "bad_shape"),
            ("no observation width", ChunkHeader { obs_dim: 0, ..header }, words.clone(), "bad_shape"),
            ("too wide an observation", ChunkHeader { obs_dim: 43, ..header }, words.clone(), "bad_shape"),
            ("another observation width", ChunkHeader { obs_dim: 8, ..header }, words.clone(), "bad_shape"),
            ("no envs", ChunkHeader { num_envs: 0, ..header }, words.clone(), "bad_shape"),
            ("more finals than steps", ChunkHeader { num_final: 13, ..header }, words.clone(), "bad_shape"),
            (
                "a third final observation where two steps were truncated",
                ChunkHeader { num_final: 3, num_episodes: 0, ..header },
                {
                    // A consistent length: one more index and observation,
                    // no episode words.
                    let finals_end = flags_at + n + c.num_envs * OBS_DIM + 2 * (1 + OBS_DIM);
                    let mut w = words[..flags_at + n + c.num_envs * OBS_DIM + 2].to_vec();
                    w.push(f32::from_bits(11));
                    w.extend_from_slice(&words[flags_at + n + c.num_envs * OBS_DIM + 2..finals_end]);
                    w.extend_from_slice(&[0.5; OBS_DIM]);
                    w
                },
                "bad_shape",
            ),
            (
                "NaN observation",
                header,
                {
                    let mut w = words.clone();
                    w[5] = f32::NAN;
                    w
                },
                "non_finite",
            ),
            (
                "infinite reward",
                header,
                {
                    let mut w = words.clone();
                    w[n * (OBS_DIM + ACT_DIM + 1)] = f32::INFINITY;
                    w
                },
                "non_finite",
            ),
            (
                "flag 3",
                header,
                {
                    let mut w = words.clone();
                    w[flags_at] = 3.0;
                    w
                },
                "bad_shape",
            ),
            (
                "final index that is not a truncated step",
                header,
                {
                    let mut w = words.clone();
                    w[flags_at + n + c.num_envs * OBS_DIM] = f32::from_bits(5);
                    w
                },
                "bad_shape",
            ),
            ("statistics over the wrong count", ChunkHeader { obs_count: 3.0, ..header }, words.clone(), "non_finite"),
            (
                "NaN in the statistics",
                ChunkHeader { obs_mean: [f64::NAN; MAX_OBS_DIM], ..header },
                words.clone(),
                "non_finite",
            ),
        ];
        for (what, h, w, kind) in cases {
            let err = decode(&h, &w).expect_err(what);
            assert_eq!(err.kind, kind, "{what}: {err}");
        }
        let huge = ChunkHeader { num_envs: u32::MAX, num_steps: u32::MAX, ..header };
        assert_eq!(huge.payload_words(), None, "(2^32 - 1)^2 steps of 14 words overflow");
        let err = decode(&huge, &words).expect_err("overflow");
        assert!(err.to_string().contains("overflow"), "{err}");
    }

    #[test]
    fn parameters_survive_the_round_trip_and_bad_ones_are_refused() {
        let mut stats = ObsStats::new(OBS_DIM);
        stats.push(&[0.5; OBS_DIM]);
        stats.push(&[1.5; OBS_DIM]);
        let snapshot = PolicySnapshot {
            version: 42,
            policy_params: (0..POLICY_NUM_PARAMS).map(|k| k as f32 * -0.001).collect(),
            obs_norm: ObsNormalizer { enabled: true, stats },
        };
        let m = ParamsMessage::new(&snapshot, false);
        assert_eq!(m.snapshot().expect("valid"), snapshot);
        assert_eq!(ParamsMessage::new(&snapshot, true).finished, 1);

        let mut nan = m;
        nan.policy[100] = f32::NAN;
        assert_eq!(nan.snapshot().expect_err("NaN parameter").kind, "non_finite");
        let mut negative = m;
        negative.norm_m2[2] = -1.0;
        assert_eq!(negative.snapshot().expect_err("negative M2").kind, "non_finite");
        let mut flag = m;
        flag.norm_enabled = 2;
        assert_eq!(flag.snapshot().expect_err("bad flag").kind, "bad_shape");
        let mut layout = m;
        layout.layout_version = 0;
        assert_eq!(layout.snapshot().expect_err("old layout").kind, "bad_shape");
        let mut wide = m;
        wide.obs_dim = MAX_OBS_DIM as u32 + 1;
        assert_eq!(wide.snapshot().expect_err("too wide").kind, "bad_shape");
    }

    #[test]
    fn a_recurrent_chunk_and_its_parameters_round_trip_with_their_states() {
        // 3 envs x 4 steps: two segments of 2 steps, a 6-value state.
        let c = TrajectoryChunk {
            state_dim: 6,
            initial_states: (0..2 * 3 * 6).map(|k| if k == 5 { -0.0 } else { k as f32 * -1e-3 }).collect(),
            ..chunk()
        };
        let mut words = Vec::new();
        let header = encode(&c, &mut words);
        assert_eq!((header.state_dim, header.num_segments), (6, 2));
        assert_eq!(header.payload_words(), Some(words.len()));
        let back = decode(&header, &words).expect("valid");
        assert_eq!(bits(&back.initial_states), bits(&c.initial_states));
        assert_eq!(back, c);
        // A header whose state does not match its payload, or the run's
        // segments, is refused.
        for (what, h) in [
            ("segments without a state", ChunkHeader { state_dim: 0, ..header }),
            ("a state without segments", ChunkHeader { num_segments: 0, ..header }),
            ("three segments of 4 steps", ChunkHeader { num_segments: 3, ..header }),
            ("too wide a state", ChunkHeader { state_dim: MAX_GRU_HIDDEN as u32 + 1, ..header }),
        ] {
            let err = decode(&h, &words).expect_err(what);
            assert_eq!(err.kind, "bad_shape", "{what}: {err}");
        }
        let mut nan = words.clone();
        *nan.last_mut().expect("states") = f32::NAN;
        assert_eq!(decode(&header, &nan).expect_err("NaN state").kind, "non_finite");

        // The widest recurrent policy fits the fixed-size parameter message.
        let mut stats = ObsStats::new(MAX_OBS_DIM);
        stats.push(&[0.5; MAX_OBS_DIM]);
        let n = recurrent_policy_num_params(MAX_OBS_DIM, MAX_GRU_HIDDEN);
        let snapshot = PolicySnapshot {
            version: 3,
            policy_params: (0..n).map(|k| k as f32 * 1e-4).collect(),
            obs_norm: ObsNormalizer { enabled: true, stats },
        };
        let m = ParamsMessage::new(&snapshot, false);
        assert_eq!(m.num_params as usize, n);
        assert_eq!(m.snapshot().expect("valid"), snapshot);
        let mut odd = m;
        odd.num_params += 1;
        assert_eq!(odd.snapshot().expect_err("no policy has that length").kind, "bad_shape");
    }

    #[test]
    fn an_extended_observation_round_trips_through_both_payloads() {
        let dim = 14;
        let mut c = chunk();
        c.obs_dim = dim;
        c.obs = (0..c.steps() * dim).map(|k| k as f32 * 0.01).collect();
        c.next_obs = vec![0.5; c.num_envs * dim];
        c.final_obs = vec![(4, vec![1.25; dim]), (10, vec![-2.5; dim])];
        c.obs_stats = ObsStats::new(dim);
        for k in 0..c.steps() {
            c.obs_stats.push(&vec![k as f32; dim]);
        }
        let mut words = Vec::new();
        let header = encode(&c, &mut words);
        assert_eq!(words.len(), c.steps() * (dim + 7) + 3 * dim + 2 * (dim + 1) + 2 * 5);
        assert_eq!(decode(&header, &words).expect("valid"), c);
        let snapshot = PolicySnapshot {
            version: 3,
            policy_params: (0..policy_num_params(dim)).map(|k| k as f32 * 1e-3).collect(),
            obs_norm: ObsNormalizer { enabled: true, stats: c.obs_stats.clone() },
        };
        assert_eq!(ParamsMessage::new(&snapshot, false).snapshot().expect("valid"), snapshot);
    }
}
