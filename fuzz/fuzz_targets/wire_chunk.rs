//! Bytes off a `PushTrajectories` stream: prost decode, the wire-to-domain
//! conversion, then the learner's own checks against its run. Any outcome
//! but a panic is fine; an accepted chunk must survive a round trip.
#![no_main]

use eeac_common::rollout::TrajectoryChunk;
use eeac_proto::v1;
use libfuzzer_sys::fuzz_target;
use prost::Message;

fuzz_target!(|data: &[u8]| {
    let Ok(msg) = v1::TrajectoryChunk::decode(data) else { return };
    let Ok(chunk) = TrajectoryChunk::try_from(msg) else { return };
    let _ = eeac_fuzz::learner().check_chunk(&chunk);
    let back = TrajectoryChunk::try_from(v1::TrajectoryChunk::from(&chunk)).expect("an accepted chunk re-encodes");
    assert_eq!(format!("{back:?}"), format!("{chunk:?}"));
});
