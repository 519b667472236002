//! Byte encodings shared by the fuzz targets and the seed generator.
//!
//! The shared-memory plane hands the learner a `#[repr(C)]` header and a
//! slice of `f32` words; a fuzzer hands out bytes. These functions map one
//! to the other field by field (little-endian, no padding), so every bit
//! pattern of every header field is reachable without `unsafe`.

use eeac_common::nn::MAX_POLICY_NUM_PARAMS;
use eeac_common::observation::MAX_OBS_DIM;
use eeac_shm::{ChunkHeader, ParamsMessage};

/// Reads fixed-width little-endian fields; past the end it yields zeros.
pub struct Reader<'a> {
    bytes: &'a [u8],
}

impl<'a> Reader<'a> {
    /// A reader over `bytes`.
    pub fn new(bytes: &'a [u8]) -> Reader<'a> {
        Reader { bytes }
    }

    fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut out = [0u8; N];
        let n = N.min(self.bytes.len());
        out[..n].copy_from_slice(&self.bytes[..n]);
        self.bytes = &self.bytes[n..];
        out
    }

    /// The next `u32`.
    pub fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }

    /// The next `u64`.
    pub fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.take())
    }

    /// The next `f64`.
    pub fn f64(&mut self) -> f64 {
        f64::from_le_bytes(self.take())
    }

    /// The next `f32`.
    pub fn f32(&mut self) -> f32 {
        f32::from_le_bytes(self.take())
    }

    /// What is left.
    pub fn rest(&self) -> &'a [u8] {
        self.bytes
    }
}

/// Bytes of a chunk header's fields, in declaration order.
pub const CHUNK_HEADER_BYTES: usize = 4 * 2 + 8 * 2 + 4 * 8 + 8 + 8 * 2 * MAX_OBS_DIM;

/// A chunk header from the first [`CHUNK_HEADER_BYTES`] of `r`.
pub fn read_chunk_header(r: &mut Reader<'_>) -> ChunkHeader {
    let mut h = ChunkHeader {
        layout_version: r.u32(),
        actor_id: r.u32(),
        policy_version: r.u64(),
        seq: r.u64(),
        num_envs: r.u32(),
        num_steps: r.u32(),
        num_final: r.u32(),
        num_episodes: r.u32(),
        obs_dim: r.u32(),
        state_dim: r.u32(),
        num_segments: r.u32(),
        reserved: r.u32(),
        obs_count: r.f64(),
        ..ChunkHeader::default()
    };
    for v in &mut h.obs_mean {
        *v = r.f64();
    }
    for v in &mut h.obs_m2 {
        *v = r.f64();
    }
    h
}

/// The bytes [`read_chunk_header`] reads back as `h`.
pub fn write_chunk_header(h: &ChunkHeader, out: &mut Vec<u8>) {
    out.extend_from_slice(&h.layout_version.to_le_bytes());
    out.extend_from_slice(&h.actor_id.to_le_bytes());
    out.extend_from_slice(&h.policy_version.to_le_bytes());
    out.extend_from_slice(&h.seq.to_le_bytes());
    for v in [h.num_envs, h.num_steps, h.num_final, h.num_episodes, h.obs_dim, h.state_dim, h.num_segments, h.reserved] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(&h.obs_count.to_le_bytes());
    for v in h.obs_mean.iter().chain(&h.obs_m2) {
        out.extend_from_slice(&v.to_le_bytes());
    }
}

/// A parameter message from `r` (fields in declaration order; the policy
/// array takes as many words as are left, the rest stay zero).
pub fn read_params(r: &mut Reader<'_>) -> ParamsMessage {
    let mut m = ParamsMessage {
        layout_version: r.u32(),
        finished: r.u32(),
        version: r.u64(),
        norm_enabled: r.u32(),
        obs_dim: r.u32(),
        num_params: r.u32(),
        reserved: r.u32(),
        norm_count: r.f64(),
        norm_mean: [0.0; MAX_OBS_DIM],
        norm_m2: [0.0; MAX_OBS_DIM],
        policy: [0.0; MAX_POLICY_NUM_PARAMS],
    };
    for v in &mut m.norm_mean {
        *v = r.f64();
    }
    for v in &mut m.norm_m2 {
        *v = r.f64();
    }
    let words = r.rest().len() / 4;
    for v in m.policy.iter_mut().take(words) {
        *v = r.f32();
    }
    m
}

/// The bytes [`read_params`] reads back as `m`, trailing zero words of the
/// policy left out.
pub fn write_params(m: &ParamsMessage, out: &mut Vec<u8>) {
    out.extend_from_slice(&m.layout_version.to_le_bytes());
    out.extend_from_slice(&m.finished.to_le_bytes());
    out.extend_from_slice(&m.version.to_le_bytes());
    out.extend_from_slice(&m.norm_enabled.to_le_bytes());
    out.extend_from_slice(&m.obs_dim.to_le_bytes());
    out.extend_from_slice(&m.num_params.to_le_bytes());
    out.extend_from_slice(&m.reserved.to_le_bytes());
    out.extend_from_slice(&m.norm_count.to_le_bytes());
    for v in m.norm_mean.iter().chain(&m.norm_m2) {
        out.extend_from_slice(&v.to_le_bytes());
    }
    let used = m.policy.iter().rposition(|v| v.to_bits() != 0).map_or(0, |i| i + 1);
    for v in &m.policy[..used] {
        out.extend_from_slice(&v.to_le_bytes());
    }
}

/// A learner of the default configuration, shared by every run of a target
/// (its checks are what a chunk must pass after the decoders).
pub fn learner() -> &'static eeac_learner::Learner {
    static LEARNER: std::sync::OnceLock<eeac_learner::Learner> = std::sync::OnceLock::new();
    LEARNER.get_or_init(|| eeac_learner::Learner::new(&eeac_common::Config::default()))
}
