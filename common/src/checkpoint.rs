//! The checkpoint format: safetensors with eeac metadata, verified on load.
//!
//! A checkpoint is a standard `.safetensors` file (loadable with Python's
//! `safetensors` package) holding named little-endian tensors and, in the
//! header's `__metadata__`, string entries:
//!
//! | key | value |
//! |---|---|
//! | `format` | `eeac-checkpoint` |
//! | `format_version` | `1` |
//! | `step` | environment steps trained |
//! | `policy_version` | parameter version |
//! | `updates` | PPO updates done |
//! | `run_id` | the run's name |
//! | `config` | the run's full configuration, TOML |
//! | `tensors_sha256` | SHA-256 of every other metadata entry and every tensor, see [`Checkpoint::digest`] |
//!
//! The digest makes a corrupt or truncated file fail to load instead of
//! loading wrong numbers, and covers the metadata too (a resumed run takes
//! its configuration and step from it). The file is written canonically —
//! header keys sorted, tensors in name order, the header padded with spaces
//! to 8 bytes — so the same checkpoint always gives the same bytes and two
//! identical runs give files with the same SHA-256. This module is pure:
//! bytes in, bytes out; the learner does the atomic file write.

use std::collections::BTreeMap;

use safetensors::tensor::{Dtype, SafeTensors};
use sha2::{Digest, Sha256};

use crate::error::{Error, Result};

/// Value of the `format` metadata entry.
pub const FORMAT: &str = "eeac-checkpoint";
/// Current format version.
pub const FORMAT_VERSION: u32 = 1;

/// File name of the checkpoint at `step` (`step-000100000.safetensors`).
pub fn file_name(step: u64) -> String {
    format!("step-{step:09}.safetensors")
}

/// Parses a checkpoint file name back into its step.
pub fn step_of_file_name(name: &str) -> Option<u64> {
    name.strip_prefix("step-")?.strip_suffix(".safetensors")?.parse().ok()
}

/// Elements of a tensor.
#[derive(Clone, Debug, PartialEq)]
pub enum TensorData {
    /// 32-bit floats (weights, Adam moments).
    F32(Vec<f32>),
    /// 64-bit floats (normaliser statistics).
    F64(Vec<f64>),
}

/// A named tensor's shape and data.
#[derive(Clone, Debug, PartialEq)]
pub struct Tensor {
    /// Dimensions, outermost first (row-major).
    pub shape: Vec<usize>,
    /// Elements, row-major.
    pub data: TensorData,
}

impl Tensor {
    /// A 32-bit tensor.
    pub fn f32(shape: &[usize], data: Vec<f32>) -> Tensor {
        Tensor { shape: shape.to_vec(), data: TensorData::F32(data) }
    }

    /// A 64-bit tensor.
    pub fn f64(shape: &[usize], data: Vec<f64>) -> Tensor {
        Tensor { shape: shape.to_vec(), data: TensorData::F64(data) }
    }

    fn bytes(&self) -> Vec<u8> {
        match &self.data {
            TensorData::F32(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            TensorData::F64(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
        }
    }

    fn len(&self) -> usize {
        match &self.data {
            TensorData::F32(v) => v.len(),
            TensorData::F64(v) => v.len(),
        }
    }
}

/// What a checkpoint says about itself.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CheckpointMeta {
    /// Environment steps trained.
    pub step: u64,
    /// Policy parameter version.
    pub policy_version: u64,
    /// PPO updates done.
    pub updates: u64,
    /// Name of the run.
    pub run_id: String,
    /// Full configuration of the run, TOML.
    pub config_toml: String,
}

/// A checkpoint in memory.
#[derive(Clone, Debug, PartialEq)]
pub struct Checkpoint {
    /// Metadata.
    pub meta: CheckpointMeta,
    /// Tensors by name.
    pub tensors: BTreeMap<String, Tensor>,
}

impl Checkpoint {
    /// The metadata entries other than the digest, by key.
    fn metadata_entries(&self) -> BTreeMap<String, String> {
        let m = &self.meta;
        [
            ("format", FORMAT.to_owned()),
            ("format_version", FORMAT_VERSION.to_string()),
            ("step", m.step.to_string()),
            ("policy_version", m.policy_version.to_string()),
            ("updates", m.updates.to_string()),
            ("run_id", m.run_id.clone()),
            ("config", m.config_toml.clone()),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_owned(), v))
        .collect()
    }

    /// SHA-256 over every metadata entry but the digest (key, zero byte,
    /// value, zero byte, in key order), then every tensor in name order: the
    /// name, a zero byte, the dtype (`F32`/`F64`), each dimension as u64
    /// little-endian, then the data bytes.
    pub fn digest(&self) -> String {
        let mut h = Sha256::new();
        for (k, v) in self.metadata_entries() {
            h.update(k.as_bytes());
            h.update([0u8]);
            h.update(v.as_bytes());
            h.update([0u8]);
        }
        for (name, t) in &self.tensors {
            h.update(name.as_bytes());
            h.update([0u8]);
            h.update(match t.data {
                TensorData::F32(_) => b"F32",
                TensorData::F64(_) => b"F64",
            });
            for d in &t.shape {
                h.update((*d as u64).to_le_bytes());
            }
            h.update(t.bytes());
        }
        h.finalize().iter().map(|b| format!("{b:02x}")).collect()
    }

    /// Serialises to canonical safetensors bytes.
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        let mut header = serde_json::Map::new();
        let mut metadata = self.metadata_entries();
        metadata.insert("tensors_sha256".into(), self.digest());
        header.insert("__metadata__".into(), serde_json::to_value(&metadata).expect("strings serialise"));
        let mut data = Vec::new();
        for (name, t) in &self.tensors {
            if t.shape.iter().product::<usize>() != t.len() {
                return Err(Error::InvalidCheckpoint(format!(
                    "tensor `{name}` has shape {:?} but {} elements",
                    t.shape,
                    t.len()
                )));
            }
            let bytes = t.bytes();
            let dtype = match t.data {
                TensorData::F32(_) => "F32",
                TensorData::F64(_) => "F64",
            };
            header.insert(
                name.clone(),
                serde_json::json!({"dtype": dtype, "shape": t.shape, "data_offsets": [data.len(), data.len() + bytes.len()]}),
            );
            data.extend_from_slice(&bytes);
        }
        // serde_json's default map is ordered by key, which makes the header
        // canonical ("__metadata__" sorts first).
        let mut json = serde_json::to_string(&header).expect("the header serialises");
        while !json.len().is_multiple_of(8) {
            json.push(' ');
        }
        let mut out = Vec::with_capacity(8 + json.len() + data.len());
        out.extend_from_slice(&(json.len() as u64).to_le_bytes());
        out.extend_from_slice(json.as_bytes());
        out.extend_from_slice(&data);
        Ok(out)
    }

    /// Parses and verifies safetensors bytes: the format, its version, every
    /// tensor's dtype, and the digest.
    pub fn from_bytes(bytes: &[u8]) -> Result<Checkpoint> {
        let bad = |msg: String| Error::InvalidCheckpoint(msg);
        let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| bad(format!("not a safetensors file: {e}")))?;
        let meta = header.metadata().clone().ok_or_else(|| bad("no __metadata__ header".into()))?;
        let get = |key: &str| meta.get(key).ok_or_else(|| bad(format!("metadata has no `{key}`")));
        if get("format")? != FORMAT {
            return Err(bad(format!("format is `{}`, not `{FORMAT}`", get("format")?)));
        }
        let version: u32 = get("format_version")?.parse().map_err(|_| bad("format_version is not a number".into()))?;
        if version != FORMAT_VERSION {
            return Err(bad(format!("format version {version}, this build reads {FORMAT_VERSION}")));
        }
        let number = |key: &str| -> Result<u64> {
            get(key)?.parse().map_err(|_| bad(format!("metadata `{key}` is not a number")))
        };
        let st = SafeTensors::deserialize(bytes).map_err(|e| bad(format!("corrupt tensor data: {e}")))?;
        let mut tensors = BTreeMap::new();
        for (name, view) in st.tensors() {
            let raw = view.data();
            let data = match view.dtype() {
                Dtype::F32 => TensorData::F32(
                    raw.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().expect("4-byte chunk"))).collect(),
                ),
                Dtype::F64 => TensorData::F64(
                    raw.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().expect("8-byte chunk"))).collect(),
                ),
                other => return Err(bad(format!("tensor `{name}` has dtype {other:?}; only F32 and F64 are used"))),
            };
            tensors.insert(name, Tensor { shape: view.shape().to_vec(), data });
        }
        let checkpoint = Checkpoint {
            meta: CheckpointMeta {
                step: number("step")?,
                policy_version: number("policy_version")?,
                updates: number("updates")?,
                run_id: get("run_id")?.clone(),
                config_toml: get("config")?.clone(),
            },
            tensors,
        };
        let stored = get("tensors_sha256")?;
        let actual = checkpoint.digest();
        if *stored != actual {
            return Err(bad(format!("checksum mismatch (stored {stored}, computed {actual}): the file is corrupt")));
        }
        Ok(checkpoint)
    }

    /// The f32 tensor `name`, which must have `shape`.
    pub fn f32(&self, name: &str, shape: &[usize]) -> Result<&[f32]> {
        match self.tensors.get(name) {
            Some(Tensor { shape: s, data: TensorData::F32(v) }) if s == shape => Ok(v),
            Some(t) => Err(Error::InvalidCheckpoint(format!(
                "tensor `{name}` has shape {:?} ({}), expected F32 {shape:?}",
                t.shape,
                if matches!(t.data, TensorData::F32(_)) { "F32" } else { "F64" }
            ))),
            None => Err(Error::InvalidCheckpoint(format!("tensor `{name}` is missing"))),
        }
    }

    /// The f64 tensor `name`, which must have `shape`.
    pub fn f64(&self, name: &str, shape: &[usize]) -> Result<&[f64]> {
        match self.tensors.get(name) {
            Some(Tensor { shape: s, data: TensorData::F64(v) }) if s == shape => Ok(v),
            Some(t) => Err(Error::InvalidCheckpoint(format!(
                "tensor `{name}` has shape {:?}, expected F64 {shape:?}",
                t.shape
            ))),
            None => Err(Error::InvalidCheckpoint(format!("tensor `{name}` is missing"))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Checkpoint {
        let mut tensors = BTreeMap::new();
        tensors.insert("a.weight".into(), Tensor::f32(&[2, 3], vec![1.0, -2.0, 3.5, 0.0, 1e-7, -0.25]));
        tensors.insert("b.count".into(), Tensor::f64(&[1], vec![12345.678]));
        Checkpoint {
            meta: CheckpointMeta {
                step: 100_000,
                policy_version: 12,
                updates: 12,
                run_id: "test-run".into(),
                config_toml: "[run]\nseed = 3\n".into(),
            },
            tensors,
        }
    }

    #[test]
    fn round_trips_exactly() {
        let c = sample();
        let bytes = c.to_bytes().expect("serialises");
        assert_eq!(Checkpoint::from_bytes(&bytes).expect("parses"), c);
        assert_eq!(c.f32("a.weight", &[2, 3]).expect("present")[2], 3.5);
        assert!(c.f32("a.weight", &[3, 2]).is_err());
        assert!(c.f32("missing", &[1]).is_err());
    }

    #[test]
    fn any_flipped_data_byte_is_caught() {
        let bytes = sample().to_bytes().expect("serialises");
        // The data section is the last 6·4 + 8 bytes.
        for back in 1..=32 {
            let mut corrupt = bytes.clone();
            let i = corrupt.len() - back;
            corrupt[i] ^= 0x10;
            let err = Checkpoint::from_bytes(&corrupt).expect_err("corruption detected");
            assert!(err.to_string().contains("checksum mismatch"), "{err}");
        }
    }

    #[test]
    fn metadata_changes_are_caught_and_bytes_are_canonical() {
        let c = sample();
        let bytes = c.to_bytes().expect("serialises");
        assert_eq!(bytes, c.to_bytes().expect("serialises"), "same checkpoint, same bytes");
        let len = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes")) as usize;
        let header = std::str::from_utf8(&bytes[8..8 + len]).expect("the header is UTF-8");
        for (from, to) in [("seed = 3", "seed = 4"), ("\"step\":\"100000\"", "\"step\":\"100001\"")] {
            assert!(header.contains(from), "{from} not in {header}");
            let tampered = header.replacen(from, to, 1);
            assert_eq!(tampered.len(), len);
            let mut raw = bytes.clone();
            raw[8..8 + len].copy_from_slice(tampered.as_bytes());
            let err = Checkpoint::from_bytes(&raw).expect_err("tampered metadata refused").to_string();
            assert!(err.contains("checksum mismatch"), "{err}");
        }
    }

    #[test]
    fn truncated_or_foreign_files_are_refused() {
        let bytes = sample().to_bytes().expect("serialises");
        for len in [0, 7, 8, 100, bytes.len() - 1] {
            assert!(Checkpoint::from_bytes(&bytes[..len]).is_err(), "length {len} accepted");
        }
        // A valid safetensors file that is not ours.
        let data = [0u8; 4];
        let view = safetensors::tensor::TensorView::new(Dtype::F32, vec![1], &data).expect("valid view");
        let foreign = safetensors::serialize([("x", view)], None).expect("serialises");
        let err = Checkpoint::from_bytes(&foreign).expect_err("foreign file refused").to_string();
        assert!(err.contains("__metadata__"), "{err}");
    }

    #[test]
    fn file_names_sort_by_step() {
        assert_eq!(file_name(100_000), "step-000100000.safetensors");
        assert_eq!(step_of_file_name(&file_name(1_234_567)), Some(1_234_567));
        assert_eq!(step_of_file_name("step-12.tmp"), None);
        assert!(file_name(99_999) < file_name(100_000));
    }
}
