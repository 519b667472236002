//! The checkpoints a running service offers: `ListCheckpoints`,
//! `GetCheckpoint` (download in chunks, never a corrupt file) and
//! `WatchCheckpoints` (announcements from an append-only [`Ledger`] that
//! every subscriber walks in order, then the run's end).

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::Ordering;

use eeac_proto::v1;
use sha2::{Digest, Sha256};
use tonic::Status;

use super::{BoxStream, Shared};
use crate::error::{LearnerError, Result};
use crate::store;

/// Checkpoint download chunk size, bytes.
const CHECKPOINT_CHUNK: usize = 256 << 10;

/// The checkpoints announced so far, for `WatchCheckpoints`: append-only,
/// so every subscriber can send each entry exactly once, in order.
#[derive(Clone, Debug, Default)]
pub(super) struct Ledger {
    /// Every checkpoint announced, oldest first (a step appears again only
    /// if its file was rewritten with other bytes).
    pub(super) checkpoints: Vec<v1::CheckpointInfo>,
    /// Set once training is over.
    pub(super) end: Option<v1::RunEnd>,
    /// Set when the server shuts down: open streams end.
    pub(super) closing: bool,
}

impl Ledger {
    /// The ledger of a run whose checkpoint directory is `dir`: every file
    /// there that verifies, oldest first (the backlog of a resumed run).
    pub(super) fn of(dir: &Path) -> Result<Ledger> {
        let mut checkpoints = Vec::new();
        for (step, path) in store::list(dir)? {
            checkpoints.extend(announceable(step, &path));
        }
        Ok(Ledger { checkpoints, ..Ledger::default() })
    }
}

impl Shared {
    /// Announces the checkpoint file at `step` to `WatchCheckpoints`
    /// subscribers, unless the same bytes were announced already. A file
    /// that cannot be read or does not verify is not announced (and
    /// logged): followers are only ever pointed at good files.
    pub(super) fn announce(&self, step: u64) {
        let path = self.out.join("checkpoints").join(eeac_common::checkpoint::file_name(step));
        if let Some(info) = announceable(step, &path) {
            self.ledger.send_if_modified(|l| {
                let known =
                    l.checkpoints.iter().rev().find(|c| c.step == step).is_some_and(|c| c.sha256 == info.sha256);
                if !known {
                    l.checkpoints.push(info);
                }
                !known
            });
        }
    }

    /// Announces the run's end to `WatchCheckpoints` subscribers.
    pub(super) fn announce_end(&self, final_step: u64, completed: bool) {
        self.ledger.send_modify(|l| l.end = Some(v1::RunEnd { final_step, completed }));
    }

    /// Ends every open `WatchCheckpoints` stream (the server is going).
    pub(super) fn close_ledger(&self) {
        self.ledger.send_modify(|l| l.closing = true);
    }

    /// `ListCheckpoints`: every checkpoint file on disk, oldest first.
    pub(super) async fn list_checkpoints(&self) -> std::result::Result<v1::CheckpointList, Status> {
        // From the per-file cache, one call at a time ([`super::listing`]).
        let list = self.listing.list_async(self.out.join("checkpoints")).await;
        Ok(v1::CheckpointList { checkpoints: list.map_err(|e| Status::internal(e.to_string()))? })
    }

    /// `GetCheckpoint`: the file at a step (or the newest that verifies) in
    /// chunks of [`CHECKPOINT_CHUNK`], the first carrying its SHA-256.
    pub(super) async fn get_checkpoint(
        &self,
        which: Option<v1::get_checkpoint_request::Which>,
    ) -> std::result::Result<BoxStream<v1::CheckpointChunk>, Status> {
        let dir = self.out.join("checkpoints");
        let (step, bytes) = tokio::task::spawn_blocking(move || -> std::result::Result<(u64, Vec<u8>), Status> {
            let path = match which {
                Some(v1::get_checkpoint_request::Which::Step(step)) => {
                    let list = store::list(&dir).map_err(|e| Status::internal(e.to_string()))?;
                    list.into_iter()
                        .find(|(s, _)| *s == step)
                        .map(|(_, p)| p)
                        .ok_or_else(|| Status::not_found(format!("no checkpoint at step {step}")))?
                }
                Some(v1::get_checkpoint_request::Which::Latest(_)) | None => {
                    store::latest_valid(&dir)
                        .map_err(|e| Status::internal(e.to_string()))?
                        .ok_or_else(|| Status::not_found("no checkpoint yet"))?
                        .0
                }
            };
            // Never serve a corrupt file.
            let checkpoint = store::load(&path).map_err(|e| Status::data_loss(e.to_string()))?;
            let bytes = std::fs::read(&path).map_err(|e| Status::internal(e.to_string()))?;
            Ok((checkpoint.meta.step, bytes))
        })
        .await
        .map_err(|e| Status::internal(e.to_string()))??;
        let sha = sha256_hex(&bytes);
        let total = bytes.len() as u64;
        let chunks: Vec<std::result::Result<v1::CheckpointChunk, Status>> = bytes
            .chunks(CHECKPOINT_CHUNK)
            .enumerate()
            .map(|(i, data)| {
                Ok(v1::CheckpointChunk {
                    step,
                    offset: (i * CHECKPOINT_CHUNK) as u64,
                    total_size: total,
                    sha256: if i == 0 { sha.clone() } else { String::new() },
                    data: data.to_vec(),
                })
            })
            .collect();
        Ok(Box::pin(tokio_stream::iter(chunks)))
    }
}

/// `WatchCheckpoints`: a stream of every announcement after step `after`,
/// then the run's end, fed by [`announce_to`] while the client listens.
pub(super) fn watch_checkpoints(shared: &Arc<Shared>, after: u64) -> BoxStream<v1::CheckpointEvent> {
    let (tx, rx) = tokio::sync::mpsc::channel(16);
    let ledger = shared.ledger.subscribe();
    let follower = FollowerGuard::new(shared.clone());
    tokio::spawn(announce_to(ledger, tx, after, shared.run_id.clone(), follower));
    Box::pin(tokio_stream::wrappers::ReceiverStream::new(rx))
}

/// Counts an open `WatchCheckpoints` stream while it lives.
struct FollowerGuard(Arc<Shared>);

impl FollowerGuard {
    fn new(shared: Arc<Shared>) -> FollowerGuard {
        shared.followers.fetch_add(1, Ordering::SeqCst);
        FollowerGuard(shared)
    }
}

impl Drop for FollowerGuard {
    fn drop(&mut self) {
        self.0.followers.fetch_sub(1, Ordering::SeqCst);
    }
}

/// Feeds one `WatchCheckpoints` stream: every ledger entry after step
/// `after`, in order, then the run's end; then waits for the client to
/// close the stream (or the server to shut down). `follower` is held as
/// long as the stream is fed.
async fn announce_to<G: Send>(
    mut ledger: tokio::sync::watch::Receiver<Ledger>,
    tx: tokio::sync::mpsc::Sender<std::result::Result<v1::CheckpointEvent, Status>>,
    after: u64,
    run_id: String,
    follower: G,
) {
    let _follower = follower;
    let event = |e: v1::checkpoint_event::Event| Ok(v1::CheckpointEvent { run_id: run_id.clone(), event: Some(e) });
    // Ledger entries already handled.
    let mut seen = 0;
    let mut ended = false;
    loop {
        let (new, end, closing) = {
            let l = ledger.borrow_and_update();
            (l.checkpoints[seen.min(l.checkpoints.len())..].to_vec(), l.end, l.closing)
        };
        if closing {
            return;
        }
        seen += new.len();
        for c in new.into_iter().filter(|c| c.step > after) {
            if tx.send(event(v1::checkpoint_event::Event::Checkpoint(c))).await.is_err() {
                return;
            }
        }
        if let (Some(end), false) = (end, ended) {
            ended = true;
            if tx.send(event(v1::checkpoint_event::Event::RunEnd(end))).await.is_err() {
                return;
            }
        }
        tokio::select! {
            changed = ledger.changed() => if changed.is_err() { return },
            () = tx.closed() => return,
        }
    }
}

/// What announcing the checkpoint file at `path` says of it, or `None`
/// (logged) if it cannot be read or does not verify.
fn announceable(step: u64, path: &Path) -> Option<v1::CheckpointInfo> {
    checkpoint_info(step, path).map_err(|e| tracing::warn!("checkpoint at step {step} not announced: {e}")).ok()
}

/// Size, SHA-256, policy version and write time of the checkpoint file at
/// `path`, which must verify.
fn checkpoint_info(step: u64, path: &Path) -> Result<v1::CheckpointInfo> {
    let bytes = std::fs::read(path).map_err(LearnerError::io("cannot read", path))?;
    let checkpoint = eeac_common::checkpoint::Checkpoint::from_bytes(&bytes)?;
    Ok(v1::CheckpointInfo { policy_version: checkpoint.meta.policy_version, ..file_info(step, path, &bytes) })
}

/// What `ListCheckpoints` says of a file with `bytes` at `path` (policy
/// version 0: not read).
pub(super) fn file_info(step: u64, path: &Path, bytes: &[u8]) -> v1::CheckpointInfo {
    let written = std::fs::metadata(path)
        .and_then(|m| m.modified())
        .ok()
        .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
        .map_or(0.0, |d| d.as_secs_f64());
    v1::CheckpointInfo {
        step,
        name: path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(),
        size_bytes: bytes.len() as u64,
        sha256: sha256_hex(bytes),
        policy_version: 0,
        written_unix_s: written,
    }
}

/// Hex SHA-256 of `bytes`.
pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::*;

    fn info(step: u64, sha: &str) -> v1::CheckpointInfo {
        v1::CheckpointInfo { step, sha256: sha.into(), ..v1::CheckpointInfo::default() }
    }

    type Events = tokio::sync::mpsc::Receiver<std::result::Result<v1::CheckpointEvent, Status>>;

    /// The next event's step, or `None` for the run's end.
    async fn next(rx: &mut Events) -> Option<u64> {
        let e = rx.recv().await.expect("an event").expect("not an error");
        assert_eq!(e.run_id, "r");
        match e.event.expect("set") {
            v1::checkpoint_event::Event::Checkpoint(c) => Some(c.step),
            v1::checkpoint_event::Event::RunEnd(_) => None,
        }
    }

    #[test]
    fn a_subscriber_gets_the_backlog_after_its_step_then_each_new_entry_once_then_the_end() {
        let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().expect("runtime");
        rt.block_on(async {
            let backlog = vec![info(100, "a"), info(200, "b"), info(300, "c")];
            let (ledger, _) = tokio::sync::watch::channel(Ledger { checkpoints: backlog, ..Ledger::default() });
            let held = Arc::new(());
            let (tx, mut rx) = tokio::sync::mpsc::channel(1);
            let task = tokio::spawn(announce_to(ledger.subscribe(), tx, 100, "r".into(), held.clone()));
            assert_eq!(next(&mut rx).await, Some(200));
            assert_eq!(next(&mut rx).await, Some(300));
            // Several entries while the subscriber is not reading (its
            // buffer holds one): none is lost.
            for step in [400, 500, 600] {
                ledger.send_modify(|l| l.checkpoints.push(info(step, "x")));
            }
            ledger.send_modify(|l| l.end = Some(v1::RunEnd { final_step: 600, completed: true }));
            for step in [400, 500, 600] {
                assert_eq!(next(&mut rx).await, Some(step));
            }
            assert_eq!(next(&mut rx).await, None);
            // After the end the stream stays open (the follower is still
            // counted) until the server closes.
            tokio::time::sleep(Duration::from_millis(50)).await;
            assert!(!task.is_finished());
            assert_eq!(Arc::strong_count(&held), 2);
            ledger.send_modify(|l| l.closing = true);
            task.await.expect("the feeder ends");
            assert!(rx.recv().await.is_none(), "the stream ends");
            assert_eq!(Arc::strong_count(&held), 1, "the follower is no longer counted");
        });
    }

    #[test]
    fn a_subscriber_that_goes_away_stops_its_feeder() {
        let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().expect("runtime");
        rt.block_on(async {
            let (ledger, _) = tokio::sync::watch::channel(Ledger::default());
            let held = Arc::new(());
            let (tx, rx) = tokio::sync::mpsc::channel(4);
            let task = tokio::spawn(announce_to(ledger.subscribe(), tx, 0, "r".into(), held.clone()));
            tokio::time::sleep(Duration::from_millis(20)).await;
            drop(rx);
            tokio::time::timeout(Duration::from_secs(5), task).await.expect("stops").expect("no panic");
            assert_eq!(Arc::strong_count(&held), 1);
        });
    }
}
