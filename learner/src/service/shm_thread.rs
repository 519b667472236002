//! The thread that receives shm actors' chunks and tends the plane, and
//! what tending tells about shm actors: whether each is still attached (see
//! the service's module docs).

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use super::{Shared, TEND_EVERY};
use crate::driver::Inbound;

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

/// An shm actor whose node has not appeared this long after it registered
/// counts as gone.
const SHM_JOIN_GRACE: Duration = Duration::from_secs(10);

impl Shared {
    /// Marks shm actors connected while their node is attached and
    /// disconnected once it is gone (see the service's module docs; a fresh
    /// registration has [`SHM_JOIN_GRACE`] to appear).
    fn note_shm_peers(&self, peers: &eeac_shm::Peers) {
        let mut s = self.state();
        let now = Instant::now();
        for (id, a) in s.actors.iter_mut() {
            if !a.is_shm() {
                continue;
            }
            if peers.alive.contains(id) {
                // Its node is there, so it is connected (again, if a partial
                // listing or a slow start had counted it out).
                a.shm_seen = true;
                a.connected = true;
                continue;
            }
            if !a.connected {
                continue;
            }
            // Listed dead only counts for this registration once its node
            // was seen alive (a killed predecessor with the same id shows as
            // dead too); absent counts only if every node was identified.
            let dead = a.shm_seen && peers.dead.contains(id);
            let absent = peers.complete && (a.shm_seen || now.duration_since(a.registered) > SHM_JOIN_GRACE);
            if dead || absent {
                a.connected = false;
                let how = if peers.dead.contains(id) { "its process died" } else { "it left" };
                tracing::info!("shm actor {id} is gone: {how}");
            }
        }
    }
}
