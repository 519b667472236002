//! The latest policy snapshot, shared between whoever receives versions
//! (the learner in-process, or a gRPC watch stream) and a rollout thread.
//! Latest value wins: a slow reader skips to the newest version.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

use eeac_common::rollout::PolicySnapshot;

/// A one-value board with a close flag.
#[derive(Debug, Default)]
pub struct SnapshotBoard {
    /// Latest snapshot (none before the first publish), and whether the
    /// board is closed.
    state: Mutex<(Option<Arc<PolicySnapshot>>, bool)>,
    /// Signalled on every publish and on close.
    changed: Condvar,
}

impl SnapshotBoard {
    /// A board already holding `snapshot`.
    pub fn with(snapshot: PolicySnapshot) -> SnapshotBoard {
        SnapshotBoard { state: Mutex::new((Some(Arc::new(snapshot)), false)), changed: Condvar::new() }
    }

    /// Makes `snapshot` the latest.
    pub fn publish(&self, snapshot: PolicySnapshot) {
        self.state.lock().expect("no thread panics while holding the board").0 = Some(Arc::new(snapshot));
        self.changed.notify_all();
    }

    /// No more snapshots: readers get `None`.
    pub fn close(&self) {
        self.state.lock().expect("no thread panics while holding the board").1 = true;
        self.changed.notify_all();
    }

    /// The latest snapshot newer than `seen` — waiting for one when `wait`
    /// (sync mode), otherwise any snapshot there is — or `None` once the
    /// board is closed or `stop` is set (checked every 200 ms while waiting).
    pub fn next(&self, seen: Option<u64>, wait: bool, stop: &AtomicBool) -> Option<Arc<PolicySnapshot>> {
        let mut s = self.state.lock().expect("no thread panics while holding the board");
        loop {
            if s.1 || stop.load(Ordering::SeqCst) {
                return None;
            }
            if let Some(snap) = &s.0
                && (!wait || seen.is_none_or(|v| snap.version > v))
            {
                return Some(snap.clone());
            }
            s = self
                .changed
                .wait_timeout(s, Duration::from_millis(200))
                .expect("no thread panics while holding the board")
                .0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use eeac_common::obs_norm::ObsNormalizer;

    fn snap(version: u64) -> PolicySnapshot {
        PolicySnapshot { version, policy_params: Vec::new(), obs_norm: ObsNormalizer::new(false, 0) }
    }

    #[test]
    fn waits_for_a_newer_version_or_the_close() {
        let board = Arc::new(SnapshotBoard::with(snap(0)));
        let never = AtomicBool::new(false);
        assert_eq!(board.next(None, true, &never).map(|s| s.version), Some(0));
        // Async readers take what is there, even if seen.
        assert_eq!(board.next(Some(0), false, &never).map(|s| s.version), Some(0));
        let writer = {
            let board = board.clone();
            std::thread::spawn(move || {
                std::thread::sleep(Duration::from_millis(50));
                board.publish(snap(1));
                board.publish(snap(2));
                std::thread::sleep(Duration::from_millis(50));
                board.close();
            })
        };
        // Sync readers wait for something newer; latest value wins.
        let got = board.next(Some(0), true, &never).map(|s| s.version);
        assert!(matches!(got, Some(1) | Some(2)), "{got:?}");
        assert_eq!(board.next(Some(2), true, &never).map(|s| s.version), None, "closed");
        writer.join().expect("writer");
        let stop = AtomicBool::new(true);
        assert!(SnapshotBoard::with(snap(0)).next(None, true, &stop).is_none(), "stop is honoured");
        // An empty board has nothing to give until something is published.
        let empty = Arc::new(SnapshotBoard::default());
        let publisher = {
            let empty = empty.clone();
            std::thread::spawn(move || {
                std::thread::sleep(Duration::from_millis(30));
                empty.publish(snap(5));
            })
        };
        assert_eq!(empty.next(None, false, &never).map(|s| s.version), Some(5));
        publisher.join().expect("publisher");
    }
}
