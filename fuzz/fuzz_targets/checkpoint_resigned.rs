//! Past the digest: the input is read as safetensors as-is, rebuilt into a
//! checkpoint and signed again, so mutated metadata, shapes and tensors
//! reach the resume path that the SHA-256 check keeps random bytes from.
//! A signed checkpoint must load back unchanged.
#![no_main]

use std::collections::BTreeMap;

use eeac_common::checkpoint::{Checkpoint, CheckpointMeta, Tensor};
use libfuzzer_sys::fuzz_target;
use safetensors::{Dtype, SafeTensors};

fuzz_target!(|data: &[u8]| {
    let Ok((_, header)) = SafeTensors::read_metadata(data) else { return };
    let Ok(st) = SafeTensors::deserialize(data) else { return };
    let meta = header.metadata().clone().unwrap_or_default();
    let text = |k: &str| meta.get(k).cloned().unwrap_or_default();
    let number = |k: &str| meta.get(k).and_then(|v| v.parse().ok()).unwrap_or(0);
    let mut tensors = BTreeMap::new();
    for (name, view) in st.tensors() {
        let raw = view.data();
        let tensor = match view.dtype() {
            Dtype::F32 => Tensor::f32(
                view.shape(),
                raw.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect(),
            ),
            Dtype::F64 => Tensor::f64(
                view.shape(),
                raw.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes"))).collect(),
            ),
            _ => return,
        };
        tensors.insert(name, tensor);
    }
    let checkpoint = Checkpoint {
        meta: CheckpointMeta {
            step: number("step"),
            policy_version: number("policy_version"),
            updates: number("updates"),
            run_id: text("run_id"),
            config_toml: text("config"),
        },
        tensors,
    };
    let Ok(bytes) = checkpoint.to_bytes() else { return };
    let back = Checkpoint::from_bytes(&bytes).expect("a signed checkpoint loads");
    assert_eq!(back.to_bytes().ok(), Some(bytes));
    let _ = eeac_learner::Learner::from_checkpoint(&back);
});
