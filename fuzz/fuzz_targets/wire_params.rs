//! Bytes off a `WatchParameters` stream: prost decode, then the conversion
//! an actor makes before installing the policy.
#![no_main]

use eeac_common::rollout::PolicySnapshot;
use eeac_proto::v1;
use libfuzzer_sys::fuzz_target;
use prost::Message;

fuzz_target!(|data: &[u8]| {
    let Ok(msg) = v1::PolicyParameters::decode(data) else { return };
    let Ok(snapshot) = PolicySnapshot::try_from(&msg) else { return };
    let back =
        PolicySnapshot::try_from(&v1::PolicyParameters::from(&snapshot)).expect("an accepted snapshot re-encodes");
    assert_eq!(format!("{back:?}"), format!("{snapshot:?}"));
});
