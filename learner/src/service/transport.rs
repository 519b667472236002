//! The driver's view of the service ([`Transport`]): chunks from the
//! queue both data planes feed, each new version broadcast over both
//! planes, and which actors a sync update waits for.

use std::sync::{Arc, mpsc};
use std::time::{Duration, Instant};

use eeac_common::rollout::PolicySnapshot;
use eeac_proto::v1;

use super::{Published, QUIET_AFTER, Shared};
use crate::driver::{Inbound, RecvError, Transport};

/// The driver's view of the service.
pub(super) struct Grpc {
    pub(super) shared: Arc<Shared>,
    pub(super) rx: mpsc::Receiver<Inbound>,
}

impl Transport for Grpc {
    fn recv(&mut self, timeout: Duration) -> std::result::Result<Inbound, RecvError> {
        match self.rx.recv_timeout(timeout) {
            Ok(m) => Ok(m),
            Err(mpsc::RecvTimeoutError::Timeout) => Err(RecvError::Timeout),
            Err(mpsc::RecvTimeoutError::Disconnected) => Err(RecvError::Closed),
        }
    }

    fn publish(&mut self, snapshot: PolicySnapshot) {
        self.shared.state().version = snapshot.version;
        self.shared.params.send_replace(Published::Version(Arc::new(v1::PolicyParameters::from(&snapshot))));
        if let Ok(plane) = &self.shared.shm
            && let Err(e) = plane.publish(&snapshot, false)
        {
            // Its shm actors will not see this version: stop waiting for
            // them rather than hang the sync update.
            tracing::error!("cannot publish version {} over shared memory: {e}", snapshot.version);
            for a in self.shared.state().actors.values_mut().filter(|a| a.is_shm()) {
                a.connected = false;
            }
        }
        *self.shared.last.lock().expect("no panics while holding the snapshot") = Some(snapshot);
    }

    fn participants(&self) -> Vec<u32> {
        let s = self.shared.state();
        let now = Instant::now();
        s.actors
            .iter()
            .filter(|(_, a)| a.connected && a.participating && now.duration_since(a.last_seen) < QUIET_AFTER)
            .map(|(id, _)| *id)
            .collect()
    }

    fn left_out(&mut self, actors: &[u32]) {
        let mut s = self.shared.state();
        for id in actors {
            if let Some(a) = s.actors.get_mut(id) {
                a.participating = false;
            }
        }
    }
}
