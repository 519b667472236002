//! The thread that receives shm actors' chunks and tends the plane (see the
//! service's module docs).

use super::*;

/// [`shm_loop`], and if it ends by a panic while training goes on, a
/// failure for the training loop (which would otherwise wait for shm chunks
/// forever).
pub(super) fn shm_thread(shared: &Shared, plane: &eeac_shm::LearnerPlane, stop: &AtomicBool) {
    let ran = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| shm_loop(shared, plane, stop)));
    if ran.is_err() && !stop.load(Ordering::SeqCst) {
        let error = "the shared-memory receiving thread panicked".to_owned();
        let _ = shared.inbound.send(Inbound::Failed { actor: u32::MAX, error });
    }
}

/// Receives shm chunks into the training queue and tends the plane until
/// `stop` is set or the queue closes.
fn shm_loop(shared: &Shared, plane: &eeac_shm::LearnerPlane, stop: &AtomicBool) {
    let mut tended: Option<Instant> = None;
    let mut closed = false;
    while !stop.load(Ordering::SeqCst) && !closed {
        if tended.is_none_or(|t| t.elapsed() >= TEND_EVERY) {
            tended = Some(Instant::now());
            match plane.tend() {
                Ok(peers) => shared.note_shm_peers(&peers),
                Err(e) => tracing::warn!("{e}"),
            }
        }
        let received = plane.receive(TEND_EVERY, &mut |header, words| {
            if closed {
                return;
            }
            let actor = header.actor_id;
            let admitted = shared
                .admit_shm_header(header)
                .and_then(|()| {
                    eeac_shm::layout::decode(header, words)
                        .map_err(|e| shared.reject(e.kind, format!("chunk from actor {actor}: {e}")))
                })
                .and_then(|c| shared.admit_chunk(c));
            match admitted {
                Ok(chunk) => closed = shared.inbound.send(Inbound::Chunk(Box::new(chunk))).is_err(),
                Err(status) => tracing::warn!("refused a shared-memory chunk: {}", status.message()),
            }
        });
        match received {
            Ok(r) if r.lost > 0 => {
                shared.state().dropped += r.lost;
                tracing::debug!("{} shm chunks were overwritten before the learner read them", r.lost);
            }
            Ok(_) => {}
            Err(e) => {
                tracing::warn!("{e}");
                std::thread::sleep(TEND_EVERY);
            }
        }
    }
}
