//! A trajectory sample as the learner's shm thread sees it: any header
//! (field by field from the input) and any payload words (the rest), then
//! the learner's own checks against its run.
#![no_main]

use eeac_fuzz::{Reader, read_chunk_header};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let mut r = Reader::new(data);
    let header = read_chunk_header(&mut r);
    let words: Vec<f32> = r.rest().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
    let Ok(chunk) = eeac_shm::layout::decode(&header, &words) else { return };
    let _ = eeac_fuzz::learner().check_chunk(&chunk);
    let mut again = Vec::new();
    let h2 = eeac_shm::layout::encode(&chunk, &mut again);
    let back = eeac_shm::layout::decode(&h2, &again).expect("an accepted chunk re-encodes");
    assert_eq!(format!("{back:?}"), format!("{chunk:?}"));
});
