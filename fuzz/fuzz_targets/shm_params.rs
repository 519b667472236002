//! A parameter sample as an shm actor sees it: any field values.
#![no_main]

use eeac_fuzz::{Reader, read_params};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let msg = read_params(&mut Reader::new(data));
    let Ok(snapshot) = msg.snapshot() else { return };
    let back = eeac_shm::ParamsMessage::new(&snapshot, msg.finished == 1).snapshot().expect("re-encodes");
    assert_eq!(format!("{back:?}"), format!("{snapshot:?}"));
});
