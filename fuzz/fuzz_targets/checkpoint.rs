//! A checkpoint file's bytes: the verified loader, then the resume path
//! (configuration, tensor shapes, optimiser state).
#![no_main]

use eeac_common::checkpoint::Checkpoint;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(checkpoint) = Checkpoint::from_bytes(data) else { return };
    let _ = eeac_learner::Learner::from_checkpoint(&checkpoint);
});
